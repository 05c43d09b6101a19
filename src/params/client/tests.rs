//! Unit tests of the sans-IO push client: discovery, echo matching, refusal with its
//! STATUSTEXT, retries and timeouts, and integer encoding.

use std::time::Duration;

use super::*;
use crate::params::table::by_id;

const SYS: u8 = 7;
const COMP: u8 = FXTRACK_COMPONENT;

fn ms(n: u64) -> Duration {
    Duration::from_millis(n)
}

fn real(id: &str, v: f64) -> Wanted {
    Wanted::new(id, v, WireKind::Real).expect("wanted")
}

fn client(items: Vec<Wanted>) -> PushClient {
    PushClient::new(items, PushConfig::default(), Duration::ZERO)
}

fn heartbeat(c: &mut PushClient, at: Duration) {
    c.handle(
        Event::Heartbeat {
            system: SYS,
            component: COMP,
        },
        at,
    );
}

fn echo(c: &mut PushClient, id: &str, value: f32, ty: WireType, at: Duration) {
    c.handle(
        Event::ParamValue {
            system: SYS,
            component: COMP,
            id,
            value,
            ty,
        },
        at,
    );
}

fn text(c: &mut PushClient, t: &str, id: u16, seq: u8, at: Duration) {
    c.handle(
        Event::StatusText {
            system: SYS,
            component: COMP,
            text: t,
            id,
            chunk_seq: seq,
        },
        at,
    );
}

/// Every message due at `now`.
fn sends(c: &mut PushClient, now: Duration) -> Vec<Transmit> {
    std::iter::from_fn(|| c.poll_transmit(now)).collect()
}

fn sets(ts: &[Transmit]) -> Vec<(String, f32, WireType, u8)> {
    ts.iter()
        .filter_map(|t| match t {
            Transmit::ParamSet {
                id,
                value,
                ty,
                target_system,
                target_component,
            } => {
                assert_eq!(*target_component, COMP);
                Some((id.clone(), *value, *ty, *target_system))
            }
            Transmit::Heartbeat => None,
        })
        .collect()
}

#[test]
fn waits_for_fxtracks_heartbeat_and_sends_its_own_meanwhile() {
    let mut c = client(vec![real("FXT_OBS_K1", 12.0)]);
    assert_eq!(sends(&mut c, ms(0)), vec![Transmit::Heartbeat]);
    assert_eq!(c.poll_timeout(), Some(ms(1000)), "our next heartbeat");
    // The vehicle's own heartbeat (component 1) is not fxtrack's.
    c.handle(
        Event::Heartbeat {
            system: SYS,
            component: 1,
        },
        ms(100),
    );
    assert!(sets(&sends(&mut c, ms(100))).is_empty());
    assert_eq!(c.system_id(), None);
    assert_eq!(sends(&mut c, ms(1000)), vec![Transmit::Heartbeat]);
    heartbeat(&mut c, ms(1200));
    assert_eq!(c.system_id(), Some(SYS));
    assert_eq!(
        sets(&sends(&mut c, ms(1200))),
        vec![("FXT_OBS_K1".into(), 12.0, WireType::Real32, SYS)]
    );
}

#[test]
fn no_heartbeat_fails_the_push_without_sending_a_set() {
    let mut c = client(vec![real("FXT_OBS_K1", 12.0)]);
    let mut all = Vec::new();
    for t in (0..=10_000).step_by(250) {
        all.extend(sends(&mut c, ms(t)));
    }
    assert!(c.is_done());
    assert!(sets(&all).is_empty());
    assert!(matches!(
        c.error(),
        Some(PushError::NoHeartbeat {
            component: 191,
            system: None,
            ..
        })
    ));
    assert!(c.results().is_empty());
    assert_eq!(c.poll_timeout(), None);
}

#[test]
fn a_fixed_system_id_ignores_other_systems() {
    let cfg = PushConfig {
        target_system: Some(3),
        ..PushConfig::default()
    };
    let mut c = PushClient::new(vec![real("FXT_OBS_K1", 1.0)], cfg, Duration::ZERO);
    heartbeat(&mut c, ms(10)); // system 7
    assert_eq!(c.system_id(), None);
    c.handle(
        Event::Heartbeat {
            system: 3,
            component: COMP,
        },
        ms(20),
    );
    assert_eq!(c.system_id(), Some(3));
}

#[test]
fn matching_echoes_apply_each_parameter_in_turn() {
    let mut c = client(vec![real("FXT_OBS_K1", 12.3), real("FXT_KF_DELAY", 0.047)]);
    heartbeat(&mut c, ms(0));
    let s = sets(&sends(&mut c, ms(0)));
    assert_eq!(s.len(), 1, "one at a time: {s:?}");
    assert_eq!(s[0].0, "FXT_OBS_K1");
    // An echo of another id, or from another component, changes nothing.
    echo(&mut c, "FXT_OBS_K2", 12.3, WireType::Real32, ms(5));
    c.handle(
        Event::ParamValue {
            system: SYS,
            component: 1,
            id: "FXT_OBS_K1",
            value: 12.3,
            ty: WireType::Real32,
        },
        ms(6),
    );
    assert!(c.results().is_empty());
    assert!(sets(&sends(&mut c, ms(7))).is_empty(), "still waiting");
    // The echo equals the value sent as f32 (12.3 has no exact f32).
    echo(
        &mut c,
        "FXT_OBS_K1",
        12.3_f64 as f32,
        WireType::Real32,
        ms(10),
    );
    assert!(c.results()[0].applied(), "{:?}", c.results());
    let s = sets(&sends(&mut c, ms(10)));
    assert_eq!(s[0].0, "FXT_KF_DELAY");
    assert_eq!(s[0].1, 0.047_f64 as f32);
    echo(
        &mut c,
        "FXT_KF_DELAY",
        0.047_f64 as f32,
        WireType::Real32,
        ms(20),
    );
    assert!(c.is_done());
    assert_eq!(c.results().len(), 2);
    assert!(c.results().iter().all(ParamResult::applied));
    assert_eq!(c.results()[1].line(), "FXT_KF_DELAY = 0.047: applied");
}

#[test]
fn a_refusal_reports_the_kept_value_and_the_statustext() {
    let mut c = client(vec![real("FXT_OBS_K1", 5000.0), real("FXT_OBS_K2", 3.0)]);
    heartbeat(&mut c, ms(0));
    sends(&mut c, ms(0));
    echo(&mut c, "FXT_OBS_K1", 10.0, WireType::Real32, ms(5));
    assert!(c.results().is_empty(), "waits for the reason");
    assert_eq!(c.poll_timeout(), Some(ms(305)));
    // A warning about another parameter is not the reason.
    text(&mut c, "FXT_OBS_K10 rejected: x", 0, 0, ms(6));
    assert!(c.results().is_empty());
    text(&mut c, "FXT_OBS_K1 rejected: 5000 > max 1000", 0, 0, ms(8));
    let r = &c.results()[0];
    assert_eq!(
        r.outcome,
        Outcome::Refused {
            kept: 10.0,
            texts: vec!["FXT_OBS_K1 rejected: 5000 > max 1000".into()]
        }
    );
    assert_eq!(
        r.line(),
        "FXT_OBS_K1 = 5000: REFUSED, fxtrack kept 10: FXT_OBS_K1 rejected: 5000 > max 1000"
    );
    // The next parameter goes at once.
    assert_eq!(sets(&sends(&mut c, ms(8)))[0].0, "FXT_OBS_K2");
}

#[test]
fn a_refusal_without_a_statustext_ends_after_the_grace() {
    let mut c = client(vec![real("FXT_OBS_K1", 5000.0)]);
    heartbeat(&mut c, ms(0));
    sends(&mut c, ms(0));
    echo(&mut c, "FXT_OBS_K1", 10.0, WireType::Real32, ms(5));
    assert!(sets(&sends(&mut c, ms(200))).is_empty(), "no resend");
    assert!(!c.is_done());
    sends(&mut c, ms(305));
    assert!(c.is_done());
    assert_eq!(
        c.results()[0].outcome,
        Outcome::Refused {
            kept: 10.0,
            texts: vec![]
        }
    );
    assert!(c.results()[0].line().contains("no STATUSTEXT said why"));
}

#[test]
fn a_reason_before_the_echo_and_a_stale_echo_before_the_right_one() {
    // fxtrack's order is echo then text, but another server may warn first.
    let mut c = client(vec![real("FXT_OBS_K1", 5000.0), real("FXT_OBS_K2", 4.0)]);
    heartbeat(&mut c, ms(0));
    sends(&mut c, ms(0));
    text(&mut c, "FXT_OBS_K1 rejected: 5000 > max 1000", 0, 0, ms(3));
    echo(&mut c, "FXT_OBS_K1", 10.0, WireType::Real32, ms(4));
    assert!(matches!(c.results()[0].outcome, Outcome::Refused { .. }));
    // K2: a stale list item with the old value, then the echo of the new one.
    sends(&mut c, ms(4));
    echo(&mut c, "FXT_OBS_K2", 2.0, WireType::Real32, ms(5));
    echo(&mut c, "FXT_OBS_K2", 4.0, WireType::Real32, ms(6));
    assert_eq!(c.results()[1].outcome, Outcome::Applied { echo: 4.0 });
}

#[test]
fn silence_is_retried_then_reported_with_any_warning() {
    let mut c = client(vec![real("FXT_NO_SUCH", 1.0)]);
    heartbeat(&mut c, ms(0));
    let mut all = sets(&sends(&mut c, ms(0)));
    text(&mut c, "FXT_NO_SUCH: unknown parameter", 0, 0, ms(10));
    for t in (100..=5000).step_by(100) {
        all.extend(sets(&sends(&mut c, ms(t))));
    }
    assert_eq!(all.len(), 4, "four attempts, a second apart: {all:?}");
    assert!(c.is_done());
    assert_eq!(
        c.results()[0].outcome,
        Outcome::NoEcho {
            attempts: 4,
            texts: vec!["FXT_NO_SUCH: unknown parameter".into()]
        }
    );
    assert!(c.results()[0].line().contains("NO ECHO after 4 attempts"));
}

#[test]
fn an_echo_after_a_retry_still_applies() {
    let mut c = client(vec![real("FXT_OBS_K1", 12.0)]);
    heartbeat(&mut c, ms(0));
    assert_eq!(sets(&sends(&mut c, ms(0))).len(), 1);
    assert_eq!(c.poll_timeout(), Some(ms(1000)));
    assert_eq!(sets(&sends(&mut c, ms(1000))).len(), 1, "resent");
    echo(&mut c, "FXT_OBS_K1", 12.0, WireType::Real32, ms(1500));
    assert!(c.is_done());
    assert!(c.results()[0].applied());
}

#[test]
fn integers_travel_bytewise_for_px4_and_as_numbers_for_ardupilot() {
    let (_, def) = by_id("FXT_RETRY_N").expect("an integer parameter");
    let w = Wanted::param(def, 10.0).expect("wanted");
    assert_eq!(w.kind, WireKind::Int);
    let mut c = client(vec![w.clone()]);
    heartbeat(&mut c, ms(0));
    let s = sets(&sends(&mut c, ms(0)));
    assert_eq!(s[0].2, WireType::Int32);
    assert_eq!(s[0].1.to_bits(), 10, "PX4: the int32 bits");
    // A C-cast echo of 10 is not PX4's 10.
    echo(&mut c, "FXT_RETRY_N", 10.0, WireType::Int32, ms(1));
    assert!(!c.results().iter().any(ParamResult::applied));
    let mut c = client(vec![w.clone()]);
    heartbeat(&mut c, ms(0));
    sends(&mut c, ms(0));
    echo(
        &mut c,
        "FXT_RETRY_N",
        f32::from_bits(10),
        WireType::Int32,
        ms(1),
    );
    assert_eq!(c.results()[0].outcome, Outcome::Applied { echo: 10.0 });

    let cfg = PushConfig {
        encoding: IntEncoding::CCastArduPilot,
        ..PushConfig::default()
    };
    let mut c = PushClient::new(vec![w], cfg, Duration::ZERO);
    heartbeat(&mut c, ms(0));
    let s = sets(&sends(&mut c, ms(0)));
    assert_eq!(s[0].1, 10.0, "ArduPilot: the number");
    echo(&mut c, "FXT_RETRY_N", 10.0, WireType::Int32, ms(1));
    assert!(c.results()[0].applied());
}

#[test]
fn a_real_echo_of_an_integer_or_an_integer_echo_of_a_real_is_no_match() {
    let mut c = client(vec![real("FXT_OBS_K1", 10.0)]);
    heartbeat(&mut c, ms(0));
    sends(&mut c, ms(0));
    echo(&mut c, "FXT_OBS_K1", 10.0, WireType::Int32, ms(1));
    sends(&mut c, ms(400));
    assert!(matches!(c.results()[0].outcome, Outcome::Refused { .. }));
}

#[test]
fn chunked_statustexts_are_joined_before_matching() {
    let mut c = client(vec![real("FXT_KF_JERK_PSD", 5.0)]);
    heartbeat(&mut c, ms(0));
    sends(&mut c, ms(0));
    echo(&mut c, "FXT_KF_JERK_PSD", 30.0, WireType::Real32, ms(1));
    let first = "x".repeat(43) + " FXT_KF";
    assert_eq!(first.len(), 50);
    text(&mut c, &first, 0x8001, 0, ms(2));
    assert!(c.results().is_empty(), "the id spans two chunks");
    text(&mut c, "_JERK_PSD rejected: why", 0x8001, 1, ms(3));
    match &c.results()[0].outcome {
        Outcome::Refused { texts, .. } => {
            assert_eq!(texts, &vec![format!("{first}_JERK_PSD rejected: why")]);
        }
        o => panic!("{o:?}"),
    }
}

#[test]
fn bad_wanted_values_are_refused_locally() {
    assert!(Wanted::new("", 1.0, WireKind::Real).is_err());
    assert!(Wanted::new("FXT_MUCH_TOO_LONG_ID", 1.0, WireKind::Real).is_err());
    assert!(Wanted::new("FXT_OBS_K1", f64::NAN, WireKind::Real).is_err());
    assert!(Wanted::new("FXT_RETRY_N", 1.5, WireKind::Int).is_err());
    assert!(Wanted::new("FXT_RETRY_N", 3.0e9, WireKind::Int).is_err());
    assert!(Wanted::new("FXT_RETRY_N", -3.0, WireKind::Int).is_ok());
}

#[test]
fn nothing_to_push_is_done_at_once() {
    let c = client(vec![]);
    assert!(c.is_done());
    assert_eq!(c.error(), None);
}

#[test]
fn whole_word_matching_of_ids() {
    assert!(names("FXT_OBS_K1 rejected", "FXT_OBS_K1"));
    assert!(names("x: FXT_OBS_K1: unknown", "FXT_OBS_K1"));
    assert!(!names("FXT_OBS_K10 rejected", "FXT_OBS_K1"));
    assert!(!names("AFXT_OBS_K1 rejected", "FXT_OBS_K1"));
}

#[test]
fn a_new_system_id_in_fxtracks_heartbeat_is_followed() {
    let mut c = client(vec![real("FXT_OBS_K1", 12.0)]);
    c.handle(
        Event::Heartbeat {
            system: 1,
            component: COMP,
        },
        ms(0),
    );
    assert_eq!(sets(&sends(&mut c, ms(0)))[0].3, 1, "the provisional id");
    // fxtrack learned the vehicle (system 7): the retry goes there, its echo counts.
    heartbeat(&mut c, ms(500));
    assert_eq!(sets(&sends(&mut c, ms(1000)))[0].3, SYS);
    echo(&mut c, "FXT_OBS_K1", 12.0, WireType::Real32, ms(1100));
    assert!(c.results()[0].applied());
}
