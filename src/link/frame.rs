//! Finding CRC-valid MAVLink 1 and 2 frames in received bytes, without allocating.
//!
//! Every byte that looks like a start marker is a candidate. A candidate is rejected (and the
//! search resumes at the next byte, so a real frame hidden inside garbage or inside a corrupt
//! frame is never lost) when its incompatibility flags are unknown, its message id is unknown
//! to the dialect (its CRC cannot be checked without the id's CRC_EXTRA), or its CRC does not
//! match. A candidate cut short by the end of the input is, on a stream, kept for the next
//! read, and in a UDP datagram rejected (UDP frames never span datagrams), which still lets a
//! frame that starts inside it be found.

use mavlink::consts::v2::{IFLAG_SIGNED, IFLAG_SYSID32, SIGNATURE_SIZE, SUPPORTED_IFLAGS};
use mavlink::{MAV_STX, MAV_STX_V2, MavlinkVersion, calculate_crc};

use crate::link::codec;
use crate::link::stats::Rejected;

/// MAVLink 2 header length after the marker, without and with a 32-bit system id.
const V2_HEADER: usize = 9;
const V2_HEADER_SYSID32: usize = 12;
/// MAVLink 1 header length after the marker.
const V1_HEADER: usize = 5;

/// A CRC-valid frame inside a buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame<'a> {
    bytes: &'a [u8],
    version: MavlinkVersion,
}

impl<'a> Frame<'a> {
    /// The whole frame, marker to CRC or signature.
    pub fn bytes(&self) -> &'a [u8] {
        self.bytes
    }

    /// MAVLink 1 or 2.
    pub fn version(&self) -> MavlinkVersion {
        self.version
    }

    fn sysid32(&self) -> bool {
        self.version == MavlinkVersion::V2 && self.bytes[2] & IFLAG_SYSID32 != 0
    }

    fn header_len(&self) -> usize {
        match self.version {
            MavlinkVersion::V1 => V1_HEADER,
            MavlinkVersion::V2 if self.sysid32() => V2_HEADER_SYSID32,
            MavlinkVersion::V2 => V2_HEADER,
        }
    }

    /// True for a MAVLink 2 frame carrying a signature trailer (not yet verified).
    pub fn is_signed(&self) -> bool {
        self.version == MavlinkVersion::V2 && self.bytes[2] & IFLAG_SIGNED != 0
    }

    /// The sender's sequence number.
    pub fn sequence(&self) -> u8 {
        match self.version {
            MavlinkVersion::V1 => self.bytes[2],
            MavlinkVersion::V2 => self.bytes[4],
        }
    }

    /// The sender's system id.
    pub fn system_id(&self) -> u32 {
        match self.version {
            MavlinkVersion::V1 => u32::from(self.bytes[3]),
            MavlinkVersion::V2 if self.sysid32() => {
                u32::from_le_bytes([self.bytes[5], self.bytes[6], self.bytes[7], self.bytes[8]])
            }
            MavlinkVersion::V2 => u32::from(self.bytes[5]),
        }
    }

    /// The sender's component id.
    pub fn component_id(&self) -> u8 {
        match self.version {
            MavlinkVersion::V1 => self.bytes[4],
            MavlinkVersion::V2 if self.sysid32() => self.bytes[9],
            MavlinkVersion::V2 => self.bytes[6],
        }
    }

    /// The message id.
    pub fn message_id(&self) -> u32 {
        let h = 1 + self.header_len();
        match self.version {
            MavlinkVersion::V1 => u32::from(self.bytes[5]),
            MavlinkVersion::V2 => {
                u32::from_le_bytes([self.bytes[h - 3], self.bytes[h - 2], self.bytes[h - 1], 0])
            }
        }
    }

    /// The payload (MAVLink 2 payloads may be trimmed of trailing zeros).
    pub fn payload(&self) -> &'a [u8] {
        let start = 1 + self.header_len();
        &self.bytes[start..start + usize::from(self.bytes[1])]
    }
}

/// The result of one [`scan`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scan {
    /// A frame at `buf[skipped..skipped + len]`; the `skipped` bytes before it are garbage.
    Frame {
        /// Garbage bytes before the frame.
        skipped: usize,
        /// Frame length.
        len: usize,
    },
    /// A candidate starts at `skipped` but needs more bytes (streams only).
    Incomplete {
        /// Garbage bytes before the candidate.
        skipped: usize,
    },
    /// No frame and no candidate: every byte is garbage.
    Exhausted,
}

enum Candidate {
    Frame(usize, MavlinkVersion),
    Short,
    BadFlags,
    UnknownId,
    BadCrc,
}

/// Finds the first CRC-valid frame in `buf`, counting rejected candidates in `rejected`.
///
/// With `end_of_input` (a UDP datagram) a short candidate is rejected and the search goes on;
/// otherwise (a stream) the search stops there and reports [`Scan::Incomplete`].
pub fn scan(buf: &[u8], end_of_input: bool, rejected: &mut Rejected) -> Scan {
    let mut pos = 0;
    loop {
        let Some(offset) = buf[pos..]
            .iter()
            .position(|&b| b == MAV_STX_V2 || b == MAV_STX)
        else {
            return Scan::Exhausted;
        };
        pos += offset;
        match candidate(&buf[pos..]) {
            Candidate::Frame(len, _) => return Scan::Frame { skipped: pos, len },
            Candidate::Short if !end_of_input => return Scan::Incomplete { skipped: pos },
            Candidate::Short => rejected.truncated += 1,
            Candidate::BadFlags => rejected.bad_flags += 1,
            Candidate::UnknownId => rejected.unknown_message += 1,
            Candidate::BadCrc => rejected.bad_crc += 1,
        }
        pos += 1;
    }
}

/// Views `bytes` (a complete frame found by [`scan`]) as a [`Frame`].
pub fn frame_at(bytes: &[u8]) -> Option<Frame<'_>> {
    match candidate(bytes) {
        Candidate::Frame(len, version) => Some(Frame {
            bytes: &bytes[..len],
            version,
        }),
        _ => None,
    }
}

fn candidate(c: &[u8]) -> Candidate {
    let (version, header_len, trailer) = match c[0] {
        MAV_STX_V2 => {
            let Some(&flags) = c.get(2) else {
                return Candidate::Short;
            };
            if flags & !SUPPORTED_IFLAGS != 0 {
                return Candidate::BadFlags;
            }
            let header = if flags & IFLAG_SYSID32 != 0 {
                V2_HEADER_SYSID32
            } else {
                V2_HEADER
            };
            let trailer = if flags & IFLAG_SIGNED != 0 {
                SIGNATURE_SIZE
            } else {
                0
            };
            (MavlinkVersion::V2, header, trailer)
        }
        _ => (MavlinkVersion::V1, V1_HEADER, 0),
    };
    let Some(header) = c.get(1..1 + header_len) else {
        return Candidate::Short;
    };
    let message_id = match version {
        MavlinkVersion::V1 => u32::from(header[4]),
        MavlinkVersion::V2 => u32::from_le_bytes([
            header[header_len - 3],
            header[header_len - 2],
            header[header_len - 1],
            0,
        ]),
    };
    let Some(extra) = codec::extra_crc(message_id) else {
        return Candidate::UnknownId;
    };
    let crc_at = 1 + header_len + usize::from(header[0]);
    let len = crc_at + 2 + trailer;
    if c.len() < len {
        return Candidate::Short;
    }
    let expected = u16::from_le_bytes([c[crc_at], c[crc_at + 1]]);
    if calculate_crc(&c[1..crc_at], extra) == expected {
        Candidate::Frame(len, version)
    } else {
        Candidate::BadCrc
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::codec::{FrameIdentity, encode_frame};
    use crate::link::messages::{CompanionHeartbeat, Outbound};

    fn heartbeat(seq: u8) -> Vec<u8> {
        encode_frame(
            &Outbound::Heartbeat(CompanionHeartbeat { system_status: 4 }),
            FrameIdentity {
                system_id: 1,
                component_id: 191,
                sequence: seq,
            },
            None,
        )
        .expect("encodes")
        .as_bytes()
        .to_vec()
    }

    fn all_frames(mut buf: &[u8], end: bool) -> (Vec<u8>, usize, Rejected) {
        let mut rejected = Rejected::default();
        let mut seqs = Vec::new();
        let mut skipped_total = 0;
        loop {
            match scan(buf, end, &mut rejected) {
                Scan::Frame { skipped, len } => {
                    skipped_total += skipped;
                    let f = frame_at(&buf[skipped..]).expect("frame");
                    assert_eq!(f.bytes().len(), len);
                    seqs.push(f.sequence());
                    buf = &buf[skipped + len..];
                }
                Scan::Incomplete { skipped } => {
                    skipped_total += skipped;
                    break;
                }
                Scan::Exhausted => {
                    skipped_total += buf.len();
                    break;
                }
            }
        }
        (seqs, skipped_total, rejected)
    }

    #[test]
    fn frames_between_garbage_are_found() {
        let mut buf = vec![0x00, 0xFD, 0x13, 0xFE];
        buf.extend(heartbeat(1));
        buf.extend([0xAA; 5]);
        buf.extend(heartbeat(2));
        let (seqs, skipped, _) = all_frames(&buf, true);
        assert_eq!(seqs, [1, 2]);
        assert_eq!(skipped, 9);
    }

    #[test]
    fn bad_crc_then_embedded_frame() {
        let mut corrupt = heartbeat(7);
        let n = corrupt.len();
        corrupt[n - 1] ^= 0xFF;
        let mut buf = corrupt.clone();
        buf.extend(heartbeat(8));
        let (seqs, skipped, rejected) = all_frames(&buf, true);
        assert_eq!(seqs, [8]);
        assert_eq!(skipped, corrupt.len());
        assert!(rejected.bad_crc >= 1);
    }

    #[test]
    fn truncated_tail_of_a_datagram_is_dropped_but_kept_on_a_stream() {
        let hb = heartbeat(3);
        let mut buf = heartbeat(2);
        buf.extend(&hb[..hb.len() - 4]);
        let (seqs, skipped, rejected) = all_frames(&buf, true);
        assert_eq!(seqs, [2]);
        assert_eq!(skipped, hb.len() - 4);
        assert!(rejected.truncated >= 1);
        // On a stream the partial frame waits for more bytes.
        let mut r = Rejected::default();
        let first = scan(&buf, false, &mut r);
        let Scan::Frame { len, .. } = first else {
            panic!("{first:?}");
        };
        assert_eq!(
            scan(&buf[len..], false, &mut r),
            Scan::Incomplete { skipped: 0 }
        );
    }

    #[test]
    fn a_frame_inside_a_truncated_candidate_is_found() {
        // A false marker announcing a long payload, then a real frame, end of datagram.
        let mut buf = vec![0xFD, 200, 0, 0, 0, 1, 1, 0, 0, 0];
        buf.extend(heartbeat(9));
        let (seqs, _, _) = all_frames(&buf, true);
        assert_eq!(seqs, [9]);
    }

    #[test]
    fn unknown_flags_and_ids_are_rejected() {
        let mut hb = heartbeat(1);
        hb[2] = 0x80;
        let (seqs, _, rejected) = all_frames(&hb, true);
        assert!(seqs.is_empty());
        assert!(rejected.bad_flags >= 1);
        let mut hb = heartbeat(1);
        hb[7] = 0x0F; // message id 9999 is not defined
        hb[8] = 0x27;
        let (seqs, _, rejected) = all_frames(&hb, true);
        assert!(seqs.is_empty());
        assert!(rejected.unknown_message >= 1);
    }

    #[test]
    fn header_accessors() {
        let hb = heartbeat(42);
        let f = frame_at(&hb).expect("frame");
        assert_eq!(f.version(), MavlinkVersion::V2);
        assert_eq!(
            (f.system_id(), f.component_id(), f.sequence()),
            (1, 191, 42)
        );
        assert_eq!(f.message_id(), 0);
        assert!(!f.is_signed());
        assert_eq!(f.payload().len(), usize::from(hb[1]));
    }

    #[test]
    fn random_bytes_never_panic() {
        // A deterministic xorshift stream, salted with markers.
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        let mut buf = Vec::with_capacity(64 * 1024);
        for _ in 0..64 * 1024 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let b = (x >> 24) as u8;
            buf.push(if b.is_multiple_of(7) { MAV_STX_V2 } else { b });
        }
        for end in [true, false] {
            let _ = all_frames(&buf, end);
        }
    }
}
