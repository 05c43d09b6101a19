//! The signature itself: writing it into outgoing frames and checking inbound ones, with
//! per-stream replay protection. A stream is `(link id, system, component)`; a frame must carry
//! a timestamp newer than the last accepted one of its stream, and a new stream is accepted
//! unless it is more than [`NEW_STREAM_WINDOW`] behind the receiver's clock (the max of the
//! wall clock and the newest valid timestamp seen). One [`Verifier`] per link.

use std::collections::HashMap;
use std::sync::Arc;

use mavlink::MAVLinkV2MessageRaw;
use mavlink::consts::MAX_FRAME_SIZE;
use mavlink::consts::v2::{SIGNATURE_TIMESTAMP_SIZE, SIGNATURE_VALUE_SIZE};

use crate::link::signing::key::SigningKey;
use crate::link::signing::timestamps::TICKS_PER_SECOND;

/// A new inbound stream more than this far behind the receiver's clock is refused (MAVLink
/// spec: one minute), in timestamp ticks.
pub const NEW_STREAM_WINDOW: u64 = 60 * TICKS_PER_SECOND;

/// Writes link id, timestamp and signature into a frame serialised with the signed flag.
pub(crate) fn sign(raw: &mut MAVLinkV2MessageRaw, key: &SigningKey, link_id: u8, timestamp: u64) {
    *raw.signature_link_id_mut() = link_id;
    raw.signature_timestamp_bytes_mut()
        .copy_from_slice(&timestamp.to_le_bytes()[..SIGNATURE_TIMESTAMP_SIZE]);
    let mut signature = [0u8; SIGNATURE_VALUE_SIZE];
    raw.calculate_signature(key.as_bytes(), &mut signature);
    raw.signature_value_mut().copy_from_slice(&signature);
}

/// The outcome of checking one signed frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Verdict {
    /// Valid signature, fresh timestamp.
    Valid,
    /// The signature does not match the key.
    BadSignature,
    /// Valid signature but a replayed or too-old timestamp.
    Replay,
}

/// Inbound signature checking with per-stream replay protection.
pub(crate) struct Verifier {
    key: Arc<SigningKey>,
    /// Last accepted timestamp per `(link id, system, component)`.
    streams: HashMap<(u8, u32, u8), u64>,
    /// The receiver's clock: max of the wall clock and the newest valid timestamp.
    now: u64,
}

impl Verifier {
    pub(crate) fn new(key: Arc<SigningKey>) -> Self {
        Self {
            key,
            streams: HashMap::new(),
            now: 0,
        }
    }

    /// Checks a complete, CRC-valid, signed MAVLink 2 frame (`frame.len() <= 280`).
    pub(crate) fn check(&mut self, frame: &[u8], wall_now: u64) -> Verdict {
        let mut bytes = [0u8; MAX_FRAME_SIZE];
        let Some(dst) = bytes.get_mut(..frame.len()) else {
            return Verdict::BadSignature;
        };
        dst.copy_from_slice(frame);
        let raw = MAVLinkV2MessageRaw::from_bytes_unparsed(bytes);
        let mut expected = [0u8; SIGNATURE_VALUE_SIZE];
        raw.calculate_signature(self.key.as_bytes(), &mut expected);
        if expected != raw.signature_value() {
            return Verdict::BadSignature;
        }
        self.now = self.now.max(wall_now);
        let timestamp = raw.signature_timestamp();
        let stream = (raw.signature_link_id(), raw.system_id(), raw.component_id());
        let fresh = match self.streams.get(&stream) {
            Some(&last) => timestamp > last,
            None => timestamp.saturating_add(NEW_STREAM_WINDOW) >= self.now,
        };
        if !fresh {
            return Verdict::Replay;
        }
        self.streams.insert(stream, timestamp);
        self.now = self.now.max(timestamp);
        Verdict::Valid
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::codec::{FrameIdentity, Signature, encode_frame};
    use crate::link::messages::{CompanionHeartbeat, Outbound};

    /// A HEARTBEAT from `(system 1, component)` signed on `link_id` at `timestamp`.
    fn signed(key: &SigningKey, link_id: u8, component: u8, timestamp: u64) -> Vec<u8> {
        encode_frame(
            &Outbound::Heartbeat(CompanionHeartbeat { system_status: 4 }),
            FrameIdentity {
                system_id: 1,
                component_id: component,
                sequence: 0,
            },
            Some(Signature {
                key,
                link_id,
                timestamp,
            }),
        )
        .expect("encodes")
        .as_bytes()
        .to_vec()
    }

    const NOW: u64 = 500_000 * TICKS_PER_SECOND;

    #[test]
    fn each_stream_needs_increasing_timestamps() {
        let key = Arc::new(SigningKey::from_bytes([1; 32]));
        let mut v = Verifier::new(Arc::clone(&key));
        assert_eq!(v.check(&signed(&key, 0, 1, NOW), NOW), Verdict::Valid);
        assert_eq!(v.check(&signed(&key, 0, 1, NOW), NOW), Verdict::Replay);
        assert_eq!(v.check(&signed(&key, 0, 1, NOW - 1), NOW), Verdict::Replay);
        assert_eq!(v.check(&signed(&key, 0, 1, NOW + 1), NOW), Verdict::Valid);
        // Another link id or component is a stream of its own, older timestamps and all.
        assert_eq!(v.check(&signed(&key, 1, 1, NOW - 5), NOW), Verdict::Valid);
        assert_eq!(v.check(&signed(&key, 0, 2, NOW - 5), NOW), Verdict::Valid);
    }

    #[test]
    fn new_streams_must_be_within_the_window_of_the_receivers_clock() {
        let key = Arc::new(SigningKey::from_bytes([1; 32]));
        let mut v = Verifier::new(Arc::clone(&key));
        let oldest = NOW - NEW_STREAM_WINDOW;
        assert_eq!(v.check(&signed(&key, 0, 1, oldest), NOW), Verdict::Valid);
        assert_eq!(
            v.check(&signed(&key, 0, 2, oldest - 1), NOW),
            Verdict::Replay
        );
        // A valid frame from the future moves the receiver's clock: a stream on the wall
        // clock is then too old.
        let future = NOW + 2 * NEW_STREAM_WINDOW;
        assert_eq!(v.check(&signed(&key, 0, 3, future), NOW), Verdict::Valid);
        assert_eq!(v.check(&signed(&key, 0, 4, NOW), NOW), Verdict::Replay);
    }

    #[test]
    fn a_bad_signature_changes_no_state() {
        let key = Arc::new(SigningKey::from_bytes([1; 32]));
        let other = SigningKey::from_bytes([2; 32]);
        let mut v = Verifier::new(Arc::clone(&key));
        let forged = signed(&other, 0, 1, NOW + 10 * NEW_STREAM_WINDOW);
        assert_eq!(v.check(&forged, NOW), Verdict::BadSignature);
        let mut tampered = signed(&key, 0, 1, NOW);
        tampered[4] ^= 1; // the sequence byte: the signature covers the header
        assert_eq!(v.check(&tampered, NOW), Verdict::BadSignature);
        assert_eq!(v.check(&signed(&key, 0, 1, NOW), NOW), Verdict::Valid);
        assert_eq!(v.check(&signed(&key, 0, 2, NOW), NOW), Verdict::Valid);
    }
}
