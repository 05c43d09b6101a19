//! The autopilot's own configuration, read over the vehicle link at connect: which
//! parameters matter per autopilot, how their values are decoded, the sans-IO reader that
//! asks for them (PARAM_REQUEST_READ by name, retried, with a deadline) and the writer that
//! sets one and confirms it from the echoed PARAM_VALUE.
//!
//! What is read, and why:
//!
//! | ArduPilot | PX4 | field |
//! |---|---|---|
//! | `GUID_OPTIONS` | | bits 4 and 5 (16 + 32): GUIDED flies acceleration setpoints without stabilising its own path |
//! | `PSC_JERK_XY`, `PSC_JERK_Z` (m/s^3) | `MPC_JERK_MAX` (m/s^3) | the autopilot's jerk shaping |
//! | `ANGLE_MAX` (cdeg) | `MPC_TILTMAX_AIR` (deg) | largest tilt |
//! | `GUID_TIMEOUT` (s) | `COM_OF_LOSS_T` (s) | setpoint loss timeout |
//! | | `MPC_ACC_HOR`, `MPC_ACC_UP_MAX`, `MPC_ACC_DOWN_MAX` (m/s^2) | acceleration limits of PX4's own position control |
//!
//! Values are decoded by the autopilot's convention: REAL32 as is; integers as a C cast on
//! ArduPilot (the float holds the integer's value) and byte-wise on PX4 (the float's bits
//! hold the integer's). A parameter the autopilot never answers for (an older firmware, a
//! stub without it) is reported missing, never an error.

use std::time::Duration;

use serde::Serialize;

use crate::control::autopilot::AutopilotLimits;
use crate::link::messages::{ParamId, ParamRequest, ParamType, ParamValue, Target};

/// Requests per parameter before it counts as missing.
pub const READ_ATTEMPTS: u32 = 4;
/// Time between two rounds of requests for the parameters still unanswered.
pub const READ_RETRY: Duration = Duration::from_millis(500);
/// PARAM_SETs of one value before giving up.
pub const WRITE_ATTEMPTS: u32 = 3;
/// Time to wait for the echo of a PARAM_SET before sending it again.
pub const WRITE_RETRY: Duration = Duration::from_secs(1);
/// `GUID_OPTIONS` bits fxtrack needs on ArduPilot: 16 (do not stabilise position XY) and
/// 32 (do not stabilise velocity XY).
pub const GUID_OPTIONS_NEEDED: u32 = 16 | 32;

/// How an autopilot carries integers in PARAM_VALUE's float.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IntConvention {
    /// ArduPilot: `param_value = (float)value`.
    CCast,
    /// PX4: the integer's bytes copied into the float.
    Bytewise,
}

/// Which field of [`AutopilotConfig`] a parameter fills, and the scale to its SI unit.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Field {
    GuidOptions,
    GuidTimeout,
    JerkXy,
    JerkZ,
    JerkMax,
    TiltMax { to_rad: f64 },
    AccHor,
    AccUp,
    AccDown,
    OffboardLoss,
}

/// One parameter to read.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Wanted {
    id: &'static str,
    field: Field,
}

const ARDUPILOT: &[Wanted] = &[
    Wanted {
        id: "GUID_OPTIONS",
        field: Field::GuidOptions,
    },
    Wanted {
        id: "PSC_JERK_XY",
        field: Field::JerkXy,
    },
    Wanted {
        id: "PSC_JERK_Z",
        field: Field::JerkZ,
    },
    Wanted {
        id: "ANGLE_MAX",
        field: Field::TiltMax {
            to_rad: std::f64::consts::PI / 18_000.0,
        },
    },
    Wanted {
        id: "GUID_TIMEOUT",
        field: Field::GuidTimeout,
    },
];

const PX4: &[Wanted] = &[
    Wanted {
        id: "MPC_TILTMAX_AIR",
        field: Field::TiltMax {
            to_rad: std::f64::consts::PI / 180.0,
        },
    },
    Wanted {
        id: "MPC_ACC_HOR",
        field: Field::AccHor,
    },
    Wanted {
        id: "MPC_ACC_UP_MAX",
        field: Field::AccUp,
    },
    Wanted {
        id: "MPC_ACC_DOWN_MAX",
        field: Field::AccDown,
    },
    Wanted {
        id: "MPC_JERK_MAX",
        field: Field::JerkMax,
    },
    Wanted {
        id: "COM_OF_LOSS_T",
        field: Field::OffboardLoss,
    },
];

/// The autopilot's configuration as far as fxtrack cares, in SI units; `None` where the
/// autopilot did not answer (or is of the other family).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct AutopilotConfig {
    /// ArduPilot `GUID_OPTIONS` bitmask.
    pub guid_options: Option<u32>,
    /// ArduPilot `GUID_TIMEOUT`, s.
    pub guid_timeout: Option<f64>,
    /// ArduPilot `PSC_JERK_XY`, m/s^3: the jerk limit its position controller shapes
    /// GUIDED acceleration targets with.
    pub jerk_xy: Option<f64>,
    /// ArduPilot `PSC_JERK_Z`, m/s^3.
    pub jerk_z: Option<f64>,
    /// PX4 `MPC_JERK_MAX`, m/s^3 (PX4's own position modes; offboard acceleration setpoints
    /// are not shaped by it).
    pub jerk_max: Option<f64>,
    /// ArduPilot `ANGLE_MAX` / PX4 `MPC_TILTMAX_AIR`, rad.
    pub tilt_max_rad: Option<f64>,
    /// PX4 `MPC_ACC_HOR`, m/s^2.
    pub acc_hor: Option<f64>,
    /// PX4 `MPC_ACC_UP_MAX`, m/s^2.
    pub acc_up_max: Option<f64>,
    /// PX4 `MPC_ACC_DOWN_MAX`, m/s^2.
    pub acc_down_max: Option<f64>,
    /// PX4 `COM_OF_LOSS_T`, s.
    pub offboard_loss_timeout: Option<f64>,
    /// The parameters asked for that never came.
    pub missing: Vec<&'static str>,
    /// Each value as received: (id, decoded value in the autopilot's unit).
    pub read: Vec<(&'static str, f64)>,
}

impl AutopilotConfig {
    /// The limits the control core fits fxtrack's own inside (plain numbers, see
    /// [`crate::control::autopilot::apply_autopilot_limits`]).
    pub fn limits(&self) -> AutopilotLimits {
        AutopilotLimits {
            tilt_max: self.tilt_max_rad,
            jerk_xy: self.jerk_xy,
            jerk_z: self.jerk_z,
            acc_hor: self.acc_hor,
        }
    }

    /// One line for the log: `GUID_OPTIONS=48 PSC_JERK_XY=5 ...; missing: ANGLE_MAX`.
    pub fn summary(&self) -> String {
        let mut s = self
            .read
            .iter()
            // Through f32, the wire's precision: 0.1 reads "0.1", not 0.10000000149.
            .map(|(id, v)| format!("{id}={}", *v as f32))
            .collect::<Vec<_>>()
            .join(" ");
        if !self.missing.is_empty() {
            if !s.is_empty() {
                s.push_str("; ");
            }
            s.push_str(&format!(
                "not answered (left alone): {}",
                self.missing.join(", ")
            ));
        }
        s
    }

    fn fill(&mut self, field: Field, v: f64) {
        match field {
            // A bitmask: a negative or fractional value is no GUID_OPTIONS fxtrack knows.
            Field::GuidOptions => {
                self.guid_options =
                    (v >= 0.0 && v.fract() == 0.0 && v <= f64::from(u32::MAX)).then_some(v as u32)
            }
            Field::GuidTimeout => self.guid_timeout = Some(v),
            Field::JerkXy => self.jerk_xy = Some(v),
            Field::JerkZ => self.jerk_z = Some(v),
            Field::JerkMax => self.jerk_max = Some(v),
            Field::TiltMax { to_rad } => self.tilt_max_rad = Some(v * to_rad),
            Field::AccHor => self.acc_hor = Some(v),
            Field::AccUp => self.acc_up_max = Some(v),
            Field::AccDown => self.acc_down_max = Some(v),
            Field::OffboardLoss => self.offboard_loss_timeout = Some(v),
        }
    }
}

/// The value a PARAM_VALUE carries, decoded by `convention`; `None` for a type fxtrack does
/// not decode (64-bit types) or a non-finite float.
pub fn decode(value: f32, ty: ParamType, convention: IntConvention) -> Option<f64> {
    if ty == ParamType::Real32 {
        return value.is_finite().then_some(f64::from(value));
    }
    match convention {
        IntConvention::CCast => {
            if !value.is_finite() || matches!(ty, ParamType::Other(_)) {
                return None;
            }
            Some(f64::from(value).round())
        }
        IntConvention::Bytewise => {
            let bits = value.to_bits();
            Some(match ty {
                ParamType::Uint8 => f64::from(bits as u8),
                ParamType::Int8 => f64::from(bits as u8 as i8),
                ParamType::Uint16 => f64::from(bits as u16),
                ParamType::Int16 => f64::from(bits as u16 as i16),
                ParamType::Uint32 => f64::from(bits),
                ParamType::Int32 => f64::from(bits as i32),
                ParamType::Real32 | ParamType::Other(_) => return None,
            })
        }
    }
}

/// `value` (a whole number) as a PARAM_SET float of type `ty` by `convention`.
pub fn encode_int(value: u32, ty: ParamType, convention: IntConvention) -> f32 {
    match (convention, ty) {
        (_, ParamType::Real32) | (IntConvention::CCast, _) => value as f32,
        (IntConvention::Bytewise, _) => f32::from_bits(value),
    }
}

/// The sans-IO reader of the autopilot's configuration.
#[derive(Debug, Clone)]
pub struct ConfigReader {
    convention: IntConvention,
    target: Target,
    wanted: &'static [Wanted],
    /// Decoded value and wire type per wanted parameter.
    values: Vec<Option<(f64, ParamType)>>,
    rounds: u32,
    next_round: Duration,
    done: bool,
    outbox: Vec<ParamRequest>,
}

impl ConfigReader {
    /// A reader of an ArduPilot's (`ardupilot`) or a PX4's configuration, asking `target`
    /// from `now` on.
    pub fn new(ardupilot: bool, target: Target, now: Duration) -> Self {
        let wanted = if ardupilot { ARDUPILOT } else { PX4 };
        Self {
            convention: if ardupilot {
                IntConvention::CCast
            } else {
                IntConvention::Bytewise
            },
            target,
            wanted,
            values: vec![None; wanted.len()],
            rounds: 0,
            next_round: now,
            done: false,
            outbox: Vec::new(),
        }
    }

    /// The autopilot's integer convention.
    pub fn convention(&self) -> IntConvention {
        self.convention
    }

    /// Whether every parameter was answered or given up on.
    pub fn is_done(&self) -> bool {
        self.done
    }

    /// The wire type the autopilot reported for `id`, if it answered.
    pub fn wire_type(&self, id: &str) -> Option<ParamType> {
        let i = self.wanted.iter().position(|w| w.id == id)?;
        self.values[i].map(|(_, ty)| ty)
    }

    /// A PARAM_VALUE from the autopilot; returns whether it was one asked for.
    pub fn handle_value(&mut self, v: &ParamValue) -> bool {
        let Some(i) = self.wanted.iter().position(|w| Some(w.id) == v.id.as_str()) else {
            return false;
        };
        if let Some(x) = decode(v.value, v.ty, self.convention) {
            self.values[i] = Some((x, v.ty));
        }
        if self.values.iter().all(Option::is_some) {
            self.done = true;
        }
        true
    }

    /// Sends the next round of requests when it is due; after [`READ_ATTEMPTS`] rounds the
    /// parameters still unanswered count as missing.
    pub fn handle_timeout(&mut self, now: Duration) {
        if self.done || now < self.next_round {
            return;
        }
        if self.rounds >= READ_ATTEMPTS {
            self.done = true;
            return;
        }
        for (w, v) in self.wanted.iter().zip(&self.values) {
            if v.is_none()
                && let Some(id) = ParamId::new(w.id)
            {
                self.outbox.push(ParamRequest::ReadById {
                    target: self.target,
                    id,
                });
            }
        }
        self.rounds += 1;
        self.next_round = now + READ_RETRY;
    }

    /// When [`ConfigReader::handle_timeout`] is next due.
    pub fn poll_timeout(&self) -> Option<Duration> {
        (!self.done).then_some(self.next_round)
    }

    /// The next request to send.
    pub fn poll_request(&mut self) -> Option<ParamRequest> {
        (!self.outbox.is_empty()).then(|| self.outbox.remove(0))
    }

    /// What was read so far (complete once [`ConfigReader::is_done`]).
    pub fn config(&self) -> AutopilotConfig {
        let mut c = AutopilotConfig::default();
        for (w, v) in self.wanted.iter().zip(&self.values) {
            match v {
                Some((x, _)) => {
                    c.fill(w.field, *x);
                    c.read.push((w.id, *x));
                }
                None => c.missing.push(w.id),
            }
        }
        c
    }
}

/// How a [`ParamWrite`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WriteOutcome {
    /// Still sending or waiting for the echo.
    Pending,
    /// The echo carried the value.
    Confirmed,
    /// No matching echo after [`WRITE_ATTEMPTS`] PARAM_SETs (`Some(v)`: the last echo
    /// carried `v` instead: refused).
    Failed(Option<u32>),
}

/// One integer parameter being set on the autopilot: PARAM_SET until the echoed
/// PARAM_VALUE carries the value.
#[derive(Debug, Clone)]
pub struct ParamWrite {
    id: &'static str,
    value: u32,
    ty: ParamType,
    convention: IntConvention,
    target: Target,
    attempts: u32,
    next_send: Duration,
    last_echo: Option<u32>,
    outcome: WriteOutcome,
    outbox: Option<ParamRequest>,
}

impl ParamWrite {
    /// Sets `id` (of wire type `ty`, as the autopilot reported it) to `value` from `now`.
    pub fn new(
        id: &'static str,
        value: u32,
        ty: ParamType,
        convention: IntConvention,
        target: Target,
        now: Duration,
    ) -> Self {
        Self {
            id,
            value,
            ty,
            convention,
            target,
            attempts: 0,
            next_send: now,
            last_echo: None,
            outcome: WriteOutcome::Pending,
            outbox: None,
        }
    }

    /// The value being written.
    pub fn value(&self) -> u32 {
        self.value
    }

    /// How it stands.
    pub fn outcome(&self) -> WriteOutcome {
        self.outcome
    }

    /// A PARAM_VALUE from the autopilot.
    pub fn handle_value(&mut self, v: &ParamValue) {
        if self.outcome != WriteOutcome::Pending || v.id.as_str() != Some(self.id) {
            return;
        }
        let Some(x) = decode(v.value, v.ty, self.convention) else {
            return;
        };
        if x == f64::from(self.value) {
            self.outcome = WriteOutcome::Confirmed;
            self.outbox = None;
        } else if x >= 0.0 && x <= f64::from(u32::MAX) {
            // An echo of the old value (a refusal, or a read's answer overtaken by the
            // set): sent again at the next retry.
            self.last_echo = Some(x as u32);
        }
    }

    /// Sends (again) when due.
    pub fn handle_timeout(&mut self, now: Duration) {
        if self.outcome != WriteOutcome::Pending || now < self.next_send {
            return;
        }
        if self.attempts >= WRITE_ATTEMPTS {
            self.outcome = WriteOutcome::Failed(self.last_echo);
            return;
        }
        if let Some(id) = ParamId::new(self.id) {
            self.outbox = Some(ParamRequest::Set {
                target: self.target,
                id,
                value: encode_int(self.value, self.ty, self.convention),
                ty: self.ty,
            });
        }
        self.attempts += 1;
        self.next_send = now + WRITE_RETRY;
    }

    /// When [`ParamWrite::handle_timeout`] is next due.
    pub fn poll_timeout(&self) -> Option<Duration> {
        (self.outcome == WriteOutcome::Pending).then_some(self.next_send)
    }

    /// The PARAM_SET to send, if one is due.
    pub fn poll_request(&mut self) -> Option<ParamRequest> {
        self.outbox.take()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    const AP: Target = Target {
        system: 1,
        component: 1,
    };

    fn value(id: &str, value: f32, ty: ParamType) -> ParamValue {
        ParamValue {
            id: ParamId::new(id).expect("id"),
            value,
            ty,
            count: 100,
            index: 0,
        }
    }

    fn requested(r: &mut ConfigReader) -> Vec<String> {
        std::iter::from_fn(|| r.poll_request())
            .map(|q| match q {
                ParamRequest::ReadById { target, id } => {
                    assert_eq!(target, AP);
                    id.as_str().expect("ascii").to_owned()
                }
                other => panic!("not a read: {other:?}"),
            })
            .collect()
    }

    #[test]
    fn integers_decode_by_the_autopilots_convention() {
        // ArduPilot: the float holds the value.
        assert_eq!(
            decode(48.0, ParamType::Int32, IntConvention::CCast),
            Some(48.0)
        );
        assert_eq!(
            decode(3000.0, ParamType::Int16, IntConvention::CCast),
            Some(3000.0)
        );
        // PX4: the float's bits hold it (48 as bits is a denormal, not 48.0).
        let px4_48 = f32::from_bits(48);
        assert_eq!(
            decode(px4_48, ParamType::Int32, IntConvention::Bytewise),
            Some(48.0)
        );
        assert_eq!(
            decode(
                f32::from_bits((-5i32) as u32),
                ParamType::Int32,
                IntConvention::Bytewise
            ),
            Some(-5.0)
        );
        assert_eq!(
            decode(
                f32::from_bits(0xffff_ff85),
                ParamType::Int8,
                IntConvention::Bytewise
            ),
            Some(-123.0)
        );
        // REAL32 as is, whoever sends it; 64-bit types are not decoded.
        for c in [IntConvention::CCast, IntConvention::Bytewise] {
            assert_eq!(decode(2.5, ParamType::Real32, c), Some(2.5));
            assert_eq!(decode(1.0, ParamType::Other(8), c), None);
            assert_eq!(decode(f32::NAN, ParamType::Real32, c), None);
        }
        assert_eq!(encode_int(48, ParamType::Int32, IntConvention::CCast), 48.0);
        assert_eq!(
            encode_int(48, ParamType::Int32, IntConvention::Bytewise).to_bits(),
            48
        );
    }

    #[test]
    fn reads_by_name_retries_the_unanswered_and_gives_up_on_the_missing() {
        let mut r = ConfigReader::new(true, AP, ms(0));
        r.handle_timeout(ms(0));
        assert_eq!(
            requested(&mut r),
            [
                "GUID_OPTIONS",
                "PSC_JERK_XY",
                "PSC_JERK_Z",
                "ANGLE_MAX",
                "GUID_TIMEOUT"
            ]
        );
        assert!(r.handle_value(&value("GUID_OPTIONS", 0.0, ParamType::Int32)));
        assert!(r.handle_value(&value("ANGLE_MAX", 3000.0, ParamType::Int16)));
        assert!(r.handle_value(&value("GUID_TIMEOUT", 3.0, ParamType::Real32)));
        assert!(!r.handle_value(&value("FXT_OBS_K1", 1.0, ParamType::Real32)));
        r.handle_timeout(ms(499));
        assert!(requested(&mut r).is_empty(), "not due yet");
        // Only the unanswered ones again, every 0.5 s, four rounds in all.
        for t in [500, 1000, 1500] {
            r.handle_timeout(ms(t));
            assert_eq!(requested(&mut r), ["PSC_JERK_XY", "PSC_JERK_Z"], "at {t}");
        }
        assert_eq!(r.poll_timeout(), Some(ms(2000)));
        r.handle_value(&value("PSC_JERK_XY", 5.0, ParamType::Real32));
        r.handle_timeout(ms(2000));
        assert!(r.is_done());
        assert!(requested(&mut r).is_empty());
        assert_eq!(r.poll_timeout(), None);
        let c = r.config();
        assert_eq!(c.guid_options, Some(0));
        assert_eq!(c.jerk_xy, Some(5.0));
        assert_eq!(c.jerk_z, None);
        assert!((c.tilt_max_rad.expect("tilt") - 30f64.to_radians()).abs() < 1e-12);
        assert_eq!(c.guid_timeout, Some(3.0));
        assert_eq!(c.missing, ["PSC_JERK_Z"]);
        assert_eq!(
            c.summary(),
            "GUID_OPTIONS=0 PSC_JERK_XY=5 ANGLE_MAX=3000 GUID_TIMEOUT=3; not answered (left alone): PSC_JERK_Z"
        );
        assert_eq!(c.limits().tilt_max, c.tilt_max_rad);
    }

    #[test]
    fn px4_names_and_byte_wise_integers_and_done_once_all_answered() {
        let mut r = ConfigReader::new(false, AP, ms(0));
        r.handle_timeout(ms(0));
        let asked = requested(&mut r);
        assert_eq!(
            asked,
            [
                "MPC_TILTMAX_AIR",
                "MPC_ACC_HOR",
                "MPC_ACC_UP_MAX",
                "MPC_ACC_DOWN_MAX",
                "MPC_JERK_MAX",
                "COM_OF_LOSS_T"
            ]
        );
        for (id, v) in asked.iter().zip([35.0, 3.0, 4.0, 3.0, 8.0, 1.0]) {
            assert!(!r.is_done());
            r.handle_value(&value(id, v, ParamType::Real32));
        }
        assert!(r.is_done(), "no need to wait for the deadline");
        let c = r.config();
        assert!((c.tilt_max_rad.expect("tilt") - 35f64.to_radians()).abs() < 1e-12);
        assert_eq!(
            (c.acc_hor, c.acc_up_max, c.acc_down_max),
            (Some(3.0), Some(4.0), Some(3.0))
        );
        assert_eq!((c.jerk_max, c.jerk_xy), (Some(8.0), None));
        assert_eq!(c.offboard_loss_timeout, Some(1.0));
        assert!(c.missing.is_empty());
        assert_eq!(r.convention(), IntConvention::Bytewise);
    }

    #[test]
    fn a_write_is_confirmed_by_its_echo_and_fails_after_its_attempts() {
        let mut w = ParamWrite::new(
            "GUID_OPTIONS",
            48,
            ParamType::Int32,
            IntConvention::CCast,
            AP,
            ms(0),
        );
        w.handle_timeout(ms(0));
        match w.poll_request() {
            Some(ParamRequest::Set { id, value, ty, .. }) => {
                assert_eq!(id.as_str(), Some("GUID_OPTIONS"));
                assert_eq!((value, ty), (48.0, ParamType::Int32));
            }
            other => panic!("{other:?}"),
        }
        // An echo of the old value is not a confirmation.
        w.handle_value(&value("GUID_OPTIONS", 0.0, ParamType::Int32));
        assert_eq!(w.outcome(), WriteOutcome::Pending);
        w.handle_timeout(ms(1000));
        assert!(w.poll_request().is_some(), "sent again");
        w.handle_value(&value("GUID_OPTIONS", 48.0, ParamType::Int32));
        assert_eq!(w.outcome(), WriteOutcome::Confirmed);
        assert_eq!(w.poll_timeout(), None);
        // Refused every time: failed with the value the autopilot kept.
        let mut w = ParamWrite::new(
            "GUID_OPTIONS",
            48,
            ParamType::Int32,
            IntConvention::CCast,
            AP,
            ms(0),
        );
        for t in [0, 1000, 2000] {
            w.handle_timeout(ms(t));
            assert!(w.poll_request().is_some());
            w.handle_value(&value("GUID_OPTIONS", 0.0, ParamType::Int32));
        }
        w.handle_timeout(ms(3000));
        assert_eq!(w.outcome(), WriteOutcome::Failed(Some(0)));
        assert!(w.poll_request().is_none());
    }
}
