//! fxtrack's live telemetry as a ground station sees it: during a SITL flight a pymavlink
//! client (`sitl/clients/gcs_client.py listen`) on the stub's ground-station port (forwarded by the
//! vehicle) and on fxtrack's own `--gcs` link decodes DEBUG_VECT `FXT_DHAT`, the
//! NAMED_VALUE_FLOATs, the phase STATUSTEXTs and fxtrack's HEARTBEAT, and checks rates (in
//! vehicle time: the lockstep simulator runs many times faster than real time), types and
//! values against fxtrack's own records.

use std::collections::BTreeMap;

use serde_json::Value;

use crate::common::{Flight, GcsRoute, Outcome, fly, gcs_client_hook};
use fxtrack::flightlog::LogRecord;
use fxtrack::trajectory::Trajectory;

/// NED force of the stub's constant wind, N, and the point mass, kg: `Delta = F / m`.
const WIND_X: f64 = 1.0;
const MASS: f64 = 2.0;

struct Stream {
    /// (vehicle time s, values)
    samples: Vec<(f64, Vec<f64>)>,
}

impl Stream {
    fn from(v: &Value) -> Stream {
        let samples = v
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|s| {
                        let t = s["vehicle"].as_f64()?;
                        let vals = s["values"]
                            .as_array()?
                            .iter()
                            .map(|x| x.as_f64().unwrap_or(f64::NAN))
                            .collect();
                        Some((t, vals))
                    })
                    .collect()
            })
            .unwrap_or_default();
        Stream { samples }
    }

    fn within(&self, a: f64, b: f64) -> Vec<&(f64, Vec<f64>)> {
        self.samples
            .iter()
            .filter(|(t, _)| *t >= a && *t <= b)
            .collect()
    }
}

/// Messages per vehicle second over `[a, b]` from a list of stamps.
fn rate_in(times: &[f64], a: f64, b: f64) -> f64 {
    let t: Vec<f64> = times
        .iter()
        .copied()
        .filter(|t| *t >= a && *t <= b)
        .collect();
    assert!(t.len() >= 3, "too few samples in [{a}, {b}]: {}", t.len());
    (t.len() - 1) as f64 / (t[t.len() - 1] - t[0])
}

fn telemetry_flight(route: GcsRoute) -> Outcome {
    let name = match route {
        GcsRoute::Forwarded => "telemetry-forwarded",
        GcsRoute::Direct => "telemetry-direct",
    };
    let mut f = Flight::new(name, Trajectory::Hover { altitude: 0.0 }, Some(20.0), 55.0)
        // The blackout keeps fxtrack waiting until the client listens: 5 s of wall time at
        // the stub's 5x pace, enough for Python to start on a loaded machine.
        .stub(&[
            "--blackout",
            "0:25",
            "--disturbance",
            &format!("wind:{WIND_X},0,0"),
            "--mass",
            &MASS.to_string(),
        ]);
    match route {
        GcsRoute::Forwarded => f.stub_gcs = true,
        GcsRoute::Direct => f.fxtrack_gcs = Some("udpin:127.0.0.1:0".into()),
    }
    assert_eq!(f.settings.flight.telemetry_rate, 10.0);
    f.client = Some(gcs_client_hook(
        route,
        [
            "--target-system",
            "1",
            "--target-component",
            "191",
            "listen",
            "40",
            "--until",
            "end of trajectory: vehicle",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect(),
    ));
    fly(f)
}

fn check_telemetry(route: GcsRoute) {
    let o = telemetry_flight(route);
    assert!(o.report.succeeded(), "{:?}", o.report.phases);
    let c = o.client.as_ref().expect("client ran");
    let out = &c["out"];
    assert_eq!(c["exit"], 0, "client: {c}");
    let listen = &out["actions"][0];
    assert_eq!(listen["stopped_by"], "text", "{}", listen["error"]);

    let start = o.tracking_start().expect("tracked");
    let end = o
        .records
        .iter()
        .rev()
        .find(|r| r.phase == "tracking")
        .and_then(|r| r.vehicle_time)
        .expect("tracked");
    // fxtrack's own records by vehicle time (ms), to compare the decoded values with.
    let by_ms: BTreeMap<u64, &LogRecord> = o
        .records
        .iter()
        .filter_map(|r| Some(((r.vehicle_time? * 1000.0).round() as u64, r)))
        .collect();

    // The phase texts a ground station shows, each within one STATUSTEXT, naming PX4's
    // own modes.
    let texts: Vec<&str> = out["texts"]
        .as_array()
        .expect("texts")
        .iter()
        .filter_map(|t| t["text"].as_str())
        .collect();
    println!("{route:?} STATUSTEXTs: {texts:?}");
    for want in [
        "fxtrack: estimates valid; streaming hold setpoints",
        "fxtrack: OFFBOARD control engaged",
        "fxtrack: end of trajectory; requesting HOLD",
        "fxtrack: end of trajectory: vehicle in HOLD",
    ] {
        assert!(
            texts.iter().any(|t| t.starts_with(want)),
            "missing {want:?} in {texts:?}"
        );
    }

    // NAMED_VALUE_FLOATs and DEBUG_VECT at the configured 10 Hz of vehicle time on the direct
    // link; through the vehicle, within the vehicle link's budget (40 messages/s for the
    // five values: 8 Hz each); decoding to exactly what fxtrack computed at the stamped step.
    let samples = &listen["samples"];
    let streams: BTreeMap<&str, Stream> = [
        "FXT_ENORM",
        "FXT_LAMMAX",
        "FXT_WNORM",
        "FXT_COST",
        "FXT_DHAT",
    ]
    .into_iter()
    .map(|n| {
        let key = if n == "FXT_DHAT" {
            format!("DEBUG_VECT/{n}")
        } else {
            format!("NAMED_VALUE_FLOAT/{n}")
        };
        (n, Stream::from(&samples[key.as_str()]))
    })
    .collect();
    let mut rates = Vec::new();
    for (name, s) in &streams {
        let times: Vec<f64> = s.samples.iter().map(|(t, _)| *t).collect();
        let r = rate_in(&times, start, end);
        rates.push(format!("{name} {r:.2} Hz"));
        let want = match route {
            GcsRoute::Direct => 10.0,
            GcsRoute::Forwarded => 8.0,
        };
        assert!(
            (0.8 * want..=1.2 * want).contains(&r),
            "{name}: {r} Hz, want {want} +- 20 %"
        );
        for (t, v) in s.within(start, end) {
            assert!(v.iter().all(|x| x.is_finite()), "{name} at {t}: {v:?}");
            let rec = by_ms
                .get(&((t * 1000.0).round() as u64))
                .unwrap_or_else(|| panic!("{name}: no record at vehicle time {t}"));
            let out = &rec.output;
            let want: Vec<f64> = match *name {
                "FXT_ENORM" => vec![out.e.norm()],
                "FXT_LAMMAX" => vec![out.lambda1.max().max(out.lambda2.max())],
                "FXT_WNORM" => vec![out.w.as_slice().iter().map(|w| w * w).sum::<f64>().sqrt()],
                "FXT_COST" => vec![out.cost],
                _ => vec![out.delta_hat.x, out.delta_hat.y, out.delta_hat.z],
            };
            // Compared as the f32 on the wire: serde_json's default float parsing may be
            // one double ulp off the JSON text.
            for (got, want) in v.iter().zip(&want) {
                assert_eq!(*got as f32, *want as f32, "{name} at {t}");
            }
        }
    }
    println!(
        "{route:?} telemetry rates (vehicle time): {}",
        rates.join(", ")
    );

    // Plausible while tracking: the error small once blended in, the cost accumulating,
    // the observer's estimate close to the wind's acceleration.
    let settle = start + 5.0;
    let enorm_max = streams["FXT_ENORM"]
        .within(settle, end)
        .iter()
        .map(|(_, v)| v[0])
        .fold(0.0, f64::max);
    assert!(enorm_max < 0.2, "FXT_ENORM up to {enorm_max}");
    let cost: Vec<f64> = streams["FXT_COST"]
        .within(start, end)
        .iter()
        .map(|(_, v)| v[0])
        .collect();
    assert!(
        cost.windows(2).all(|w| w[1] >= w[0]),
        "the running cost never decreases"
    );
    assert!(
        streams["FXT_LAMMAX"]
            .within(start, end)
            .iter()
            .all(|(_, v)| v[0] >= 0.0)
    );
    let dhat = streams["FXT_DHAT"].within(end - 5.0, end);
    let want = WIND_X / MASS;
    for (t, v) in &dhat {
        assert!(
            (v[0] - want).abs() < 0.1 && v[1].abs() < 0.1 && v[2].abs() < 0.1,
            "FXT_DHAT at {t}: {v:?}, wind {want} m/s^2 along x"
        );
    }
    println!(
        "{route:?}: FXT_ENORM <= {enorm_max:.4} m after settling, FXT_DHAT last {:?} (true {want})",
        dhat.last().map(|(_, v)| v)
    );

    // fxtrack's HEARTBEAT: an onboard controller (18), autopilot INVALID (8), 1/191, at
    // 1 Hz of vehicle time while the flight clock follows the vehicle's.
    let hbs = listen["heartbeats"].as_array().expect("heartbeats");
    assert!(!hbs.is_empty());
    for hb in hbs {
        assert_eq!(hb["type"], 18, "{hb}");
        assert_eq!(hb["autopilot"], 8, "{hb}");
        assert_eq!(hb["system"], 1, "{hb}");
        assert_eq!(hb["component"], 191, "{hb}");
    }
    let tracking_status: Vec<i64> = hbs
        .iter()
        .filter(|hb| {
            hb["vehicle"]
                .as_f64()
                .is_some_and(|t| t > start + 1.0 && t < end)
        })
        .filter_map(|hb| hb["system_status"].as_i64())
        .collect();
    assert!(
        !tracking_status.is_empty() && tracking_status.iter().all(|s| *s == 4),
        "MAV_STATE_ACTIVE while streaming: {tracking_status:?}"
    );
    let times: Vec<f64> = hbs.iter().filter_map(|hb| hb["vehicle"].as_f64()).collect();
    let hb_rate = rate_in(&times, start, end);
    println!("{route:?}: fxtrack HEARTBEAT {hb_rate:.2} Hz (vehicle time)");
    assert!((0.7..=1.3).contains(&hb_rate), "heartbeat {hb_rate} Hz");
}

#[test]
fn telemetry_reaches_a_ground_station_through_the_vehicle() {
    check_telemetry(GcsRoute::Forwarded);
}

#[test]
fn telemetry_reaches_a_ground_station_on_fxtracks_own_link() {
    check_telemetry(GcsRoute::Direct);
}
