//! The counters of a link a session reports (and the flight log's sidecar keeps).

use serde::Serialize;

use crate::flightlog::SenderRow;
use crate::link::LinkStats;

/// The counters of a link worth reporting.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct LinkSummary {
    /// Datagrams (or reads) received.
    pub datagrams: u64,
    /// CRC-valid frames.
    pub frames_ok: u64,
    /// Frames handed to the pilot.
    pub delivered: u64,
    /// Bytes that were not part of a valid frame.
    pub bytes_skipped: u64,
    /// Candidates with a bad CRC.
    pub bad_crc: u64,
    /// Candidates of unknown message ids.
    pub unknown_message: u64,
    /// Frames cut short.
    pub truncated: u64,
    /// Valid frames whose payload could not be decoded.
    pub parse_errors: u64,
    /// MAVLink 1 frames.
    pub v1_frames: u64,
    /// Frames with a bad signature.
    pub bad_signature: u64,
    /// Replayed signed frames.
    pub replayed: u64,
    /// Unsigned frames dropped by the signing policy.
    pub unsigned_dropped: u64,
    /// Frames from an address other than the locked peer.
    pub from_unlocked_peer: u64,
    /// Frames lost in transit from the vehicle's own stream (its autopilot's system and
    /// component; `None` if the vehicle was never identified on this link). Other senders'
    /// gaps are in `senders` and are not losses (see [`LinkStats::sequence_lost`]).
    pub lost: Option<u64>,
    /// Frames sent.
    pub sent: u64,
    /// Frames dropped instead of blocking.
    pub send_dropped: u64,
    /// Every sender heard, with its sequence gaps.
    pub senders: Vec<SenderRow>,
}

impl LinkSummary {
    /// The summary of `s`; `vehicle` is the autopilot's `(system, component)`, if known.
    pub fn new(s: &LinkStats, vehicle: Option<(u8, u8)>) -> Self {
        let vehicle = vehicle.map(|(sys, comp)| (u32::from(sys), comp));
        Self {
            datagrams: s.datagrams,
            frames_ok: s.frames_ok,
            delivered: s.delivered,
            bytes_skipped: s.bytes_skipped,
            bad_crc: s.rejected.bad_crc,
            unknown_message: s.rejected.unknown_message,
            truncated: s.rejected.truncated,
            parse_errors: s.parse_errors.total(),
            v1_frames: s.v1_frames,
            bad_signature: s.bad_signature,
            replayed: s.replayed,
            unsigned_dropped: s.unsigned_dropped,
            from_unlocked_peer: s.from_unlocked_peer,
            lost: vehicle.and_then(|(sys, comp)| s.lost_from(sys, comp)),
            sent: s.sent.frames,
            send_dropped: s.sent.dropped_would_block,
            senders: s
                .senders
                .iter()
                .map(|(&(system_id, component_id), st)| SenderRow {
                    system_id,
                    component_id,
                    frames: st.frames,
                    sequence_gaps: st.lost,
                    vehicle: vehicle == Some((system_id, component_id)),
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn link_summary_reports_loss_only_for_the_vehicles_stream() {
        let mut st = LinkStats::default();
        for seq in [0u8, 1, 2, 4] {
            st.record_sequence(1, 1, seq);
        }
        // A ground station the autopilot forwards selectively: big gaps, not losses.
        for seq in [0u8, 100, 200] {
            st.record_sequence(255, 190, seq);
        }
        let s = LinkSummary::new(&st, Some((1, 1)));
        assert_eq!(s.lost, Some(1));
        assert_eq!(s.senders.len(), 2);
        let v = s.senders.iter().find(|r| r.vehicle).expect("vehicle row");
        assert_eq!(
            (v.system_id, v.component_id, v.frames, v.sequence_gaps),
            (1, 1, 4, 1)
        );
        let g = s.senders.iter().find(|r| !r.vehicle).expect("gcs row");
        assert_eq!(
            (g.system_id, g.component_id, g.sequence_gaps),
            (255, 190, 198)
        );
        // Unknown vehicle: no loss figure at all rather than the sum of every sender's gaps.
        assert_eq!(LinkSummary::new(&st, None).lost, None);
        // The table reaches the sidecar JSON and back.
        let mut side = crate::flightlog::Sidecar::new(
            crate::flightlog::Source::Fly,
            crate::flightlog::Frame::Ned,
            "pid",
            serde_json::json!({}),
        );
        side.link_senders = s.senders.clone();
        let json = serde_json::to_string(&side).expect("json");
        assert!(json.contains("\"sequence_gaps\":198"), "{json}");
        let back =
            crate::flightlog::Sidecar::from_reader(json.as_bytes(), std::path::Path::new("s.json"))
                .expect("reads back");
        assert_eq!(back.link_senders, s.senders);
    }
}
