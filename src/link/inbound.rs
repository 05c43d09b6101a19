//! The sans-IO receive pipeline shared by every transport: bytes -> CRC-valid frames ->
//! signing policy -> sequence accounting -> fxtrack messages, with every problem counted in
//! [`LinkStats`] instead of surfacing as an error.

use mavlink::MavlinkVersion;

use crate::link::codec::{self, DecodeError};
use crate::link::frame::{self, Frame, Scan};
use crate::link::messages::{Header, LinkId, Received};
use crate::link::signing::{Verdict, Verifier};
use crate::link::stats::LinkStats;
use crate::link::tap::{self, TapSlot};

/// Per-link receive state: the signature verifier and the unsigned-frame policy.
pub(crate) struct InboundDecoder {
    link: LinkId,
    verifier: Option<Verifier>,
    accept_unsigned: bool,
    /// Where every CRC-valid frame goes, once a tap is attached.
    tap: Option<TapSlot>,
}

impl InboundDecoder {
    pub(crate) fn new(link: LinkId, verifier: Option<Verifier>, accept_unsigned: bool) -> Self {
        Self {
            link,
            verifier,
            accept_unsigned,
            tap: None,
        }
    }

    /// Passes every CRC-valid frame to the tap in `tap` once one is attached there.
    pub(crate) fn with_tap(mut self, tap: TapSlot) -> Self {
        self.tap = Some(tap);
        self
    }

    /// Decodes every frame of one UDP datagram; a truncated frame at its end is dropped.
    pub(crate) fn datagram(
        &mut self,
        bytes: &[u8],
        wall_now: u64,
        stats: &mut LinkStats,
        mut deliver: impl FnMut(Received),
    ) {
        stats.datagrams += 1;
        stats.bytes += bytes.len() as u64;
        let mut rest = bytes;
        loop {
            match frame::scan(rest, true, &mut stats.rejected) {
                Scan::Frame { skipped, len } => {
                    stats.bytes_skipped += skipped as u64;
                    let (frame_bytes, tail) = rest[skipped..].split_at(len);
                    if let Some(f) = frame::frame_at(frame_bytes) {
                        self.frame(f, wall_now, stats, &mut deliver);
                    }
                    rest = tail;
                }
                // Not produced with end_of_input, but if it were the bytes are still lost.
                Scan::Incomplete { .. } | Scan::Exhausted => {
                    stats.bytes_skipped += rest.len() as u64;
                    break;
                }
            }
        }
    }

    /// Applies the signing policy, sequence accounting and payload decoding to one frame.
    pub(crate) fn frame(
        &mut self,
        f: Frame<'_>,
        wall_now: u64,
        stats: &mut LinkStats,
        deliver: &mut impl FnMut(Received),
    ) {
        stats.frames_ok += 1;
        if let Some(slot) = &self.tap {
            tap::record(slot, f.bytes());
        }
        let v1 = f.version() == MavlinkVersion::V1;
        if v1 {
            stats.v1_frames += 1;
        }
        let signed = match (&mut self.verifier, f.is_signed()) {
            (Some(verifier), true) => match verifier.check(f.bytes(), wall_now) {
                Verdict::Valid => {
                    stats.signed_frames += 1;
                    true
                }
                Verdict::BadSignature => {
                    stats.bad_signature += 1;
                    return;
                }
                Verdict::Replay => {
                    stats.replayed += 1;
                    return;
                }
            },
            (Some(_), false) if self.accept_unsigned => {
                stats.unsigned_frames += 1;
                false
            }
            (Some(_), false) => {
                stats.unsigned_dropped += 1;
                return;
            }
            (None, true) => {
                stats.signed_unverified += 1;
                false
            }
            (None, false) => false,
        };
        stats.record_sequence(f.system_id(), f.component_id(), f.sequence());
        match codec::decode_payload(f.version(), f.message_id(), f.payload()) {
            Ok(message) => {
                stats.delivered += 1;
                deliver(Received {
                    link: self.link,
                    header: Header {
                        system_id: f.system_id(),
                        component_id: f.component_id(),
                        sequence: f.sequence(),
                        signed,
                        v1,
                    },
                    message,
                });
            }
            Err(e) => {
                let counts = &mut stats.parse_errors;
                match e {
                    DecodeError::InvalidEnum { .. } => counts.invalid_enum += 1,
                    DecodeError::UnknownMessage(_) => counts.unknown_message += 1,
                    DecodeError::PayloadTooLong { .. } => counts.payload_too_long += 1,
                    DecodeError::Malformed { .. } => counts.malformed += 1,
                    DecodeError::UnsupportedFrame { .. } => counts.unsupported_frame += 1,
                }
                tracing::debug!(
                    link = ?self.link,
                    system = f.system_id(),
                    component = f.component_id(),
                    error = %e,
                    "dropped an undecodable frame"
                );
            }
        }
    }
}

/// Receive buffer for byte streams (TCP): frames may span reads, so a trailing partial frame
/// is kept for the next read.
pub(crate) struct StreamBuffer {
    buf: Box<[u8]>,
    start: usize,
    end: usize,
}

/// Stream buffer size; a pending partial frame is at most 280 bytes, so reads always fit.
const STREAM_BUFFER: usize = 8 * 1024;

impl StreamBuffer {
    pub(crate) fn new() -> Self {
        Self {
            buf: vec![0; STREAM_BUFFER].into_boxed_slice(),
            start: 0,
            end: 0,
        }
    }

    /// Forgets buffered bytes (a new TCP client must not inherit the last one's tail).
    pub(crate) fn clear(&mut self) {
        self.start = 0;
        self.end = 0;
    }

    /// Where the next read goes; never empty.
    pub(crate) fn spare(&mut self) -> &mut [u8] {
        if self.start > 0 {
            self.buf.copy_within(self.start..self.end, 0);
            self.end -= self.start;
            self.start = 0;
        }
        &mut self.buf[self.end..]
    }

    /// Decodes the `n` bytes just read into [`spare`](Self::spare), keeping a partial frame.
    pub(crate) fn commit_and_decode(
        &mut self,
        n: usize,
        decoder: &mut InboundDecoder,
        wall_now: u64,
        stats: &mut LinkStats,
        mut deliver: impl FnMut(Received),
    ) {
        self.end = (self.end + n).min(self.buf.len());
        stats.datagrams += 1;
        stats.bytes += n as u64;
        loop {
            let pending = &self.buf[self.start..self.end];
            match frame::scan(pending, false, &mut stats.rejected) {
                Scan::Frame { skipped, len } => {
                    stats.bytes_skipped += skipped as u64;
                    if let Some(f) = frame::frame_at(&pending[skipped..skipped + len]) {
                        decoder.frame(f, wall_now, stats, &mut deliver);
                    }
                    self.start += skipped + len;
                }
                Scan::Incomplete { skipped } => {
                    stats.bytes_skipped += skipped as u64;
                    self.start += skipped;
                    break;
                }
                Scan::Exhausted => {
                    stats.bytes_skipped += pending.len() as u64;
                    self.start = self.end;
                    break;
                }
            }
        }
        if self.start == self.end {
            self.clear();
        }
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::link::messages::Inbound;
    use crate::link::signing::SigningKey;

    fn frame(seq: u8, sign: Option<(&SigningKey, u64)>) -> Vec<u8> {
        crate::link::fixtures::vehicle_heartbeat(seq, sign)
    }

    fn run(decoder: &mut InboundDecoder, stats: &mut LinkStats, bytes: &[u8]) -> Vec<Received> {
        let mut out = Vec::new();
        decoder.datagram(bytes, 1_000, stats, |r| out.push(r));
        out
    }

    #[test]
    fn stream_keeps_a_frame_split_across_reads() {
        let mut all = Vec::new();
        for seq in 0..3 {
            all.extend(frame(seq, None));
        }
        for chunk in [1, 2, 7, 13, all.len()] {
            let mut decoder = InboundDecoder::new(LinkId::Vehicle, None, true);
            let mut stats = LinkStats::default();
            let mut buf = StreamBuffer::new();
            let mut out = Vec::new();
            for piece in all.chunks(chunk) {
                buf.spare()[..piece.len()].copy_from_slice(piece);
                buf.commit_and_decode(piece.len(), &mut decoder, 0, &mut stats, |r| out.push(r));
            }
            let seqs: Vec<u8> = out.iter().map(|r| r.header.sequence).collect();
            assert_eq!(seqs, [0, 1, 2], "chunk {chunk}");
            assert_eq!(stats.bytes_skipped, 0);
            assert_eq!(stats.sequence_lost, 0);
        }
    }

    #[test]
    fn unsigned_policy() {
        let key = Arc::new(SigningKey::from_bytes([3; 32]));
        let unsigned = frame(0, None);
        let mut stats = LinkStats::default();
        let mut flag = InboundDecoder::new(LinkId::Gcs, Some(Verifier::new(key.clone())), true);
        let out = run(&mut flag, &mut stats, &unsigned);
        assert_eq!(out.len(), 1);
        assert!(!out[0].header.signed);
        assert_eq!(out[0].link, LinkId::Gcs);
        assert_eq!(stats.unsigned_frames, 1);

        let mut drop = InboundDecoder::new(LinkId::Gcs, Some(Verifier::new(key.clone())), false);
        assert!(run(&mut drop, &mut stats, &unsigned).is_empty());
        assert_eq!(stats.unsigned_dropped, 1);

        // Without a key, a signed frame is delivered unverified.
        let mut none = InboundDecoder::new(LinkId::Gcs, None, false);
        let signed = frame(1, Some((&key, 5_000)));
        let out = run(&mut none, &mut stats, &signed);
        assert!(
            matches!(&out[..], [r] if !r.header.signed && matches!(r.message, Inbound::Heartbeat(_)))
        );
        assert_eq!(stats.signed_unverified, 1);
    }

    #[test]
    fn signed_frames_verified_replays_and_wrong_keys_dropped() {
        let key = Arc::new(SigningKey::from_bytes([3; 32]));
        let other = SigningKey::from_bytes([4; 32]);
        let mut decoder =
            InboundDecoder::new(LinkId::Vehicle, Some(Verifier::new(key.clone())), true);
        let mut stats = LinkStats::default();
        let good = frame(0, Some((&key, 5_000)));
        let out = run(&mut decoder, &mut stats, &good);
        assert!(out[0].header.signed);
        assert!(run(&mut decoder, &mut stats, &good).is_empty(), "replay");
        assert_eq!(stats.replayed, 1);
        assert!(run(&mut decoder, &mut stats, &frame(1, Some((&other, 6_000)))).is_empty());
        assert_eq!(stats.bad_signature, 1);
        assert_eq!(
            run(&mut decoder, &mut stats, &frame(2, Some((&key, 5_001)))).len(),
            1
        );
        assert_eq!(stats.signed_frames, 2);
    }
}
