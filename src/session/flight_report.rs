//! What a flight session did: phases, counters, latency, link figures, and what could not
//! be saved.

use serde::{Serialize, Serializer};

use crate::pilot::PilotCounts;
use crate::session::latency::LatencySummary;
use crate::session::link_summary::LinkSummary;
use crate::vehicle::Phase;

/// What a session did.
#[derive(Debug, Clone, Serialize)]
pub struct FlightReport {
    /// The final phase (serialised by its [`Phase::name`]).
    #[serde(serialize_with = "phase_name")]
    pub phase: Phase,
    /// Every phase change, in order: (seconds since start, phase, reason).
    #[serde(serialize_with = "phase_changes")]
    pub phases: Vec<(f64, Phase, String)>,
    /// Autopilot family, if identified.
    pub autopilot: Option<String>,
    /// The vehicle's last mode.
    pub vehicle_mode: Option<String>,
    /// The estimate stream the flight used and why (`LOCAL_POSITION_NED (the requested
    /// stream; ODOMETRY ignored)`); `None` if no estimate was admitted.
    pub estimate_source: Option<String>,
    /// Pilot counters.
    pub counts: PilotCounts,
    /// Estimate-to-setpoint latency.
    pub latency: LatencySummary,
    /// Vehicle link counters.
    pub vehicle_link: LinkSummary,
    /// Ground-station link counters.
    pub gcs_link: Option<LinkSummary>,
    /// Parameter changes that could not be saved (the change still applies).
    pub persist_errors: Vec<String>,
    /// Flight-log records written by the session's writer (0 without a log).
    pub log_records_written: u64,
    /// Flight-log records lost: the writer's queue was full or the log could not be
    /// written.
    pub log_records_lost: u64,
    /// Why log records were lost, each cause once.
    pub log_errors: Vec<String>,
    /// Wall time of the session, s.
    pub wall_time: f64,
    /// What the session said besides phase changes (the autopilot's configuration and what
    /// fxtrack did about it, a divergence fallback), in order.
    pub notices: Vec<String>,
    /// The autopilot's configuration as read at connect.
    pub autopilot_config: Option<crate::vehicle::AutopilotConfig>,
}

impl FlightReport {
    /// Whether the flight ended normally (trajectory flown, vehicle handed to Hold/Land or
    /// stopped by the operator).
    pub fn succeeded(&self) -> bool {
        self.phase == Phase::Done && self.phases.iter().any(|(_, p, _)| *p == Phase::Tracking)
    }

    /// The phase changes as text: `tracking@1.20s -> ending@21.20s -> ...`.
    pub fn phase_line(&self) -> String {
        self.phases
            .iter()
            .map(|(t, p, _)| format!("{}@{t:.2}s", p.name()))
            .collect::<Vec<_>>()
            .join(" -> ")
    }
}

fn phase_name<S: Serializer>(p: &Phase, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(p.name())
}

fn phase_changes<S: Serializer>(v: &[(f64, Phase, String)], s: S) -> Result<S::Ok, S::Error> {
    s.collect_seq(v.iter().map(|(t, p, why)| (t, p.name(), why)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phases_serialise_by_name_and_decide_success() {
        let mut r = FlightReport {
            phase: Phase::Done,
            phases: vec![
                (1.0, Phase::Tracking, "mode reached".into()),
                (21.5, Phase::Done, "hold".into()),
            ],
            autopilot: None,
            vehicle_mode: None,
            estimate_source: None,
            counts: PilotCounts::default(),
            latency: crate::session::LatencyHistogram::default().summary(),
            vehicle_link: LinkSummary::new(&crate::link::LinkStats::default(), None),
            gcs_link: None,
            persist_errors: Vec::new(),
            log_records_written: 0,
            log_records_lost: 0,
            log_errors: Vec::new(),
            wall_time: 22.0,
            notices: Vec::new(),
            autopilot_config: None,
        };
        let json = serde_json::to_value(&r).expect("json");
        assert_eq!(json["phase"], "done");
        assert_eq!(
            json["phases"],
            serde_json::json!([[1.0, "tracking", "mode reached"], [21.5, "done", "hold"]])
        );
        assert!(r.succeeded());
        assert_eq!(r.phase_line(), "tracking@1.00s -> done@21.50s");
        r.phases.remove(0);
        assert!(!r.succeeded());
        r.phase = Phase::Failsafe;
        assert_eq!(serde_json::to_value(&r).expect("json")["phase"], "failsafe");
    }
}
