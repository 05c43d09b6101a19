//! Link statistics: what arrived, what was thrown away and why, what was lost in transit, and
//! what was sent or dropped. Decode problems are counted here instead of failing the link.

use std::collections::BTreeMap;

/// Most distinct senders tracked for sequence loss; frames from further senders are still
/// delivered but only counted in [`LinkStats::senders_untracked`], so spoofed ids cannot grow
/// the table without bound.
pub const MAX_TRACKED_SENDERS: usize = 64;

/// Frame candidates the framer threw away. A candidate is any byte that looks like a start
/// marker, so garbage containing `0xFD`/`0xFE` bytes raises these too: read them as an upper
/// bound on corrupt frames, and [`LinkStats::bytes_skipped`] as the exact loss.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Rejected {
    /// Complete candidates of a known message id whose CRC did not match.
    pub bad_crc: u64,
    /// Candidates whose message id the compiled dialect does not know (their CRC cannot be
    /// checked without the id's CRC_EXTRA).
    pub unknown_message: u64,
    /// MAVLink 2 candidates with incompatibility flags fxtrack does not understand.
    pub bad_flags: u64,
    /// Candidates cut short by the end of a UDP datagram (UDP frames never span datagrams).
    pub truncated: u64,
}

/// CRC-valid frames whose payload could not be turned into an [`Inbound`] message, by kind.
///
/// [`Inbound`]: crate::link::messages::Inbound
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ParseErrors {
    /// An enum field held a value the compiled dialect does not define (newer firmware, or a
    /// dialect mismatch).
    pub invalid_enum: u64,
    /// The dialect has the CRC_EXTRA but no parser for the id (should not happen).
    pub unknown_message: u64,
    /// The payload was longer than the message definition allows.
    pub payload_too_long: u64,
    /// Any other payload problem.
    pub malformed: u64,
    /// A known message in a coordinate frame fxtrack cannot convert to local NED (for example
    /// ODOMETRY in ENU).
    pub unsupported_frame: u64,
}

impl ParseErrors {
    /// Sum over all kinds.
    pub fn total(&self) -> u64 {
        self.invalid_enum
            + self.unknown_message
            + self.payload_too_long
            + self.malformed
            + self.unsupported_frame
    }
}

/// Per-sender reception, keyed by `(system id, component id)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SenderStats {
    /// Frames accepted from this sender.
    pub frames: u64,
    /// Frames lost in transit, inferred from gaps in the 8-bit `sequence` (pymavlink's rule:
    /// a jump from `s` to `t` loses `(t - s - 1) mod 256` frames; a duplicate or a sender
    /// restart therefore counts as up to 255 losses).
    pub lost: u64,
    /// The last sequence number seen.
    pub last_sequence: u8,
}

/// Outbound counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Sent {
    /// Frames handed to the socket, serial writer or TCP stream.
    pub frames: u64,
    /// Their bytes.
    pub bytes: u64,
    /// Of those, frames carrying a signature.
    pub signed: u64,
    /// Frames dropped because the socket or writer would have blocked (stale setpoints are
    /// dropped, never queued behind newer ones).
    pub dropped_would_block: u64,
    /// Frames not sent because no peer is known yet (`udpin` before `lock_peer`, `tcpin`
    /// without a client).
    pub no_peer: u64,
}

/// A snapshot of a link's counters (see `Link::stats`).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// UDP datagrams received (TCP: reads, serial: frames read).
    pub datagrams: u64,
    /// Bytes received.
    pub bytes: u64,
    /// CRC-valid frames found, before the signing policy and payload decoding.
    pub frames_ok: u64,
    /// Frames handed to the caller.
    pub delivered: u64,
    /// Received bytes that were not part of a CRC-valid frame (garbage, bad CRC, unknown
    /// ids, truncated frames). Not available on serial links, whose framing is the crate's.
    pub bytes_skipped: u64,
    /// Why candidates were thrown away (see [`Rejected`]).
    pub rejected: Rejected,
    /// Payload decoding failures by kind.
    pub parse_errors: ParseErrors,
    /// MAVLink 1 frames among `frames_ok`.
    pub v1_frames: u64,
    /// Frames with a valid signature.
    pub signed_frames: u64,
    /// Unsigned frames delivered flagged `signed: false` while signing is configured.
    pub unsigned_frames: u64,
    /// Unsigned frames (including all MAVLink 1 frames) dropped because the configuration
    /// refuses unsigned frames.
    pub unsigned_dropped: u64,
    /// Signed frames delivered unverified (`signed: false`) because this link has no key.
    pub signed_unverified: u64,
    /// Frames dropped because their signature did not match the key.
    pub bad_signature: u64,
    /// Validly signed frames dropped as replays: a timestamp not newer than the last one of
    /// the same `(link id, system, component)` stream, or a new stream more than 60 s behind.
    pub replayed: u64,
    /// Frames from a source other than the locked peer (all frames before a peer is locked).
    pub from_unlocked_peer: u64,
    /// Sum of [`SenderStats::lost`] over all tracked senders. Only the vehicle's own stream
    /// measures loss in transit: an autopilot forwards other senders' frames (a ground
    /// station's) selectively, so their gaps count frames not forwarded, not frames lost.
    /// Reports use [`LinkStats::lost_from`] for the vehicle and show the rest per sender.
    pub sequence_lost: u64,
    /// Per-sender reception, keyed by `(system id, component id)`.
    pub senders: BTreeMap<(u32, u8), SenderStats>,
    /// Frames from senders beyond [`MAX_TRACKED_SENDERS`].
    pub senders_untracked: u64,
    /// TCP clients that disconnected from a `tcpin` link.
    pub disconnects: u64,
    /// Outbound counters.
    pub sent: Sent,
}

impl LinkStats {
    /// Frames lost from one sender's stream (`None`: nothing received from it).
    pub fn lost_from(&self, system_id: u32, component_id: u8) -> Option<u64> {
        self.senders.get(&(system_id, component_id)).map(|s| s.lost)
    }

    /// Records an accepted frame's sequence number for its sender and accumulates losses.
    pub(crate) fn record_sequence(&mut self, system_id: u32, component_id: u8, sequence: u8) {
        let key = (system_id, component_id);
        if let Some(sender) = self.senders.get_mut(&key) {
            let expected = sender.last_sequence.wrapping_add(1);
            let lost = u64::from(sequence.wrapping_sub(expected));
            sender.lost += lost;
            sender.frames += 1;
            sender.last_sequence = sequence;
            self.sequence_lost += lost;
        } else if self.senders.len() < MAX_TRACKED_SENDERS {
            self.senders.insert(
                key,
                SenderStats {
                    frames: 1,
                    lost: 0,
                    last_sequence: sequence,
                },
            );
        } else {
            self.senders_untracked += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequence_gaps_are_counted_per_sender_and_wrap() {
        let mut s = LinkStats::default();
        for seq in [250u8, 251, 253, 254, 255, 0, 3] {
            s.record_sequence(1, 1, seq);
        }
        // 252 missing, then 1 and 2 missing across the wrap.
        assert_eq!(s.senders[&(1, 1)].lost, 3);
        assert_eq!(s.senders[&(1, 1)].frames, 7);
        s.record_sequence(1, 191, 7);
        s.record_sequence(1, 191, 8);
        assert_eq!(s.senders[&(1, 191)].lost, 0);
        assert_eq!(s.sequence_lost, 3);
    }

    #[test]
    fn loss_is_read_per_sender() {
        let mut s = LinkStats::default();
        // The vehicle's stream loses one frame; a forwarded ground station shows big gaps.
        for seq in [0u8, 1, 3] {
            s.record_sequence(1, 1, seq);
        }
        for seq in [0u8, 40, 90] {
            s.record_sequence(255, 190, seq);
        }
        assert_eq!(s.lost_from(1, 1), Some(1));
        assert_eq!(s.lost_from(255, 190), Some(88));
        assert_eq!(s.lost_from(2, 1), None);
        assert_eq!(s.sequence_lost, 89);
    }

    #[test]
    fn sender_table_is_bounded() {
        let mut s = LinkStats::default();
        for sys in 0..(MAX_TRACKED_SENDERS as u32 + 10) {
            s.record_sequence(sys, 1, 0);
        }
        assert_eq!(s.senders.len(), MAX_TRACKED_SENDERS);
        assert_eq!(s.senders_untracked, 10);
    }
}
