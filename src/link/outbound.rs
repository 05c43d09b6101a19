//! The sans-IO send pipeline, the mirror of [`InboundDecoder`](crate::link::inbound):
//! fxtrack message -> MAVLink 2 frame bytes with fxtrack's system and component id, the
//! link's sequence number and, when signing is configured, a signature. No socket and no
//! clock: the caller passes the wall-clock time and writes the bytes.
//!
//! One encoder per link: a link has one destination at a time (its peer), so it has one
//! sequence stream. The sequence number advances only when the caller says the frame was
//! handed to the transport ([`OutboundEncoder::advance`]), so a frame not sent for lack of a
//! peer does not use up a number while a dropped one does and the receiver sees the loss.

use std::sync::Arc;

use crate::link::codec::{self, EncodedFrame, FrameIdentity, Signature};
use crate::link::io::LinkError;
use crate::link::messages::Outbound;
use crate::link::signing::{SigningConfig, SigningKey, TimestampStore};

/// Outgoing signing state: the key, the link id of the signature trailer and the shared,
/// strictly increasing timestamps.
struct OutSigning {
    key: Arc<SigningKey>,
    link_id: u8,
    timestamps: Arc<TimestampStore>,
}

/// Per-link send state: identity, the next sequence number and the signing state.
pub(crate) struct OutboundEncoder {
    system_id: u8,
    component_id: u8,
    /// The sequence number of the next frame.
    sequence: u8,
    signing: Option<OutSigning>,
}

impl OutboundEncoder {
    /// An encoder starting at sequence 0. Frames are signed when `signing` is given with
    /// `sign_outgoing` set; otherwise they carry no signature.
    pub(crate) fn new(system_id: u8, component_id: u8, signing: Option<&SigningConfig>) -> Self {
        let signing = signing.filter(|s| s.sign_outgoing).map(|s| OutSigning {
            key: Arc::clone(&s.key),
            link_id: s.link_id,
            timestamps: Arc::clone(&s.timestamps),
        });
        Self {
            system_id,
            component_id,
            sequence: 0,
            signing,
        }
    }

    /// The system id of outgoing frames.
    pub(crate) fn system_id(&self) -> u8 {
        self.system_id
    }

    /// Sets the system id of the frames encoded from now on.
    pub(crate) fn set_system_id(&mut self, system_id: u8) {
        self.system_id = system_id;
    }

    /// Whether outgoing frames are signed.
    pub(crate) fn signs(&self) -> bool {
        self.signing.is_some()
    }

    /// Encodes `msg` with the current sequence number, signed with the next timestamp at or
    /// after `wall_now` (a signing timestamp, see [`crate::link::signing::timestamp_now`]) if
    /// signing is on. Does not advance the sequence: call [`advance`](Self::advance) once
    /// the frame went to the transport (sent or dropped). A signing timestamp, once taken,
    /// is used up either way (timestamps only need to increase).
    pub(crate) fn encode(
        &mut self,
        msg: &Outbound,
        wall_now: u64,
    ) -> Result<EncodedFrame, LinkError> {
        let identity = FrameIdentity {
            system_id: self.system_id,
            component_id: self.component_id,
            sequence: self.sequence,
        };
        let frame = match &self.signing {
            Some(s) => {
                let timestamp = s.timestamps.next(wall_now)?;
                let signature = Signature {
                    key: &s.key,
                    link_id: s.link_id,
                    timestamp,
                };
                codec::encode_frame(msg, identity, Some(signature))?
            }
            None => codec::encode_frame(msg, identity, None)?,
        };
        Ok(frame)
    }

    /// Uses up the current sequence number (wrapping 255 -> 0).
    pub(crate) fn advance(&mut self) {
        self.sequence = self.sequence.wrapping_add(1);
    }
}

#[cfg(test)]
mod tests {
    use mavlink::{MavlinkReader, MavlinkVersion};

    use super::*;
    use crate::control::types::Vec3;
    use crate::link::codec::{EncodeError, WireMessage};
    use crate::link::fixtures::{self, fixture};
    use crate::link::frame;
    use crate::link::inbound::InboundDecoder;
    use crate::link::messages::{AccelSetpoint, CompanionHeartbeat, Inbound, LinkId, Target};
    use crate::link::signing::{TICKS_PER_SECOND, Verifier};
    use crate::link::stats::LinkStats;

    fn heartbeat() -> Outbound {
        Outbound::Heartbeat(CompanionHeartbeat { system_status: 4 })
    }

    fn setpoint(time_boot_ms: u32, accel: Vec3) -> Outbound {
        Outbound::Setpoint(AccelSetpoint {
            target: Target {
                system: 1,
                component: 1,
            },
            time_boot_ms,
            accel,
            yaw: None,
        })
    }

    fn signing(name: &str, key: [u8; 32], link_id: u8, wall_now: u64) -> SigningConfig {
        let dir = fixtures::temp_dir(&format!("outbound-{name}"));
        SigningConfig {
            key: Arc::new(SigningKey::from_bytes(key)),
            link_id,
            timestamps: Arc::new(
                TimestampStore::open(dir.join("k.timestamp"), wall_now).expect("store"),
            ),
            sign_outgoing: true,
        }
    }

    fn sequence_of(frame: &EncodedFrame) -> u8 {
        frame::frame_at(frame.as_bytes()).expect("frame").sequence()
    }

    #[test]
    fn sequence_wraps_per_stream_and_advances_only_when_told() {
        let mut a = OutboundEncoder::new(1, 191, None);
        let mut b = OutboundEncoder::new(1, 191, None);
        let mut seen = Vec::new();
        for _ in 0..258 {
            let f = a.encode(&heartbeat(), 0).expect("encodes");
            // Not advanced (no peer): the same number again.
            assert_eq!(
                sequence_of(&a.encode(&heartbeat(), 0).expect("encodes")),
                sequence_of(&f)
            );
            seen.push(sequence_of(&f));
            a.advance();
        }
        let expected: Vec<u8> = (0..=255u8).chain([0, 1]).collect();
        assert_eq!(seen, expected);
        assert_eq!(
            sequence_of(&b.encode(&heartbeat(), 0).expect("encodes")),
            0,
            "another link's stream is untouched"
        );
        b.advance();
        assert_eq!(sequence_of(&b.encode(&heartbeat(), 0).expect("b")), 1);
        assert_eq!(sequence_of(&a.encode(&heartbeat(), 0).expect("a")), 2);
    }

    #[test]
    fn signed_frames_verify_with_the_inbound_decoder() {
        let key = [5; 32];
        let now = 400_000 * TICKS_PER_SECOND;
        let config = signing("roundtrip", key, 3, now);
        let mut encoder = OutboundEncoder::new(1, 191, Some(&config));
        assert!(encoder.signs());
        let verifier = Verifier::new(Arc::new(SigningKey::from_bytes(key)));
        let mut decoder = InboundDecoder::new(LinkId::Gcs, Some(verifier), false);
        let mut wrong = InboundDecoder::new(
            LinkId::Gcs,
            Some(Verifier::new(Arc::new(SigningKey::from_bytes([6; 32])))),
            false,
        );
        let mut stats = LinkStats::default();
        let mut wrong_stats = LinkStats::default();
        let mut frames = Vec::new();
        // A stuck clock: the timestamps still increase, so none is a replay.
        for _ in 0..3 {
            let f = encoder.encode(&heartbeat(), now).expect("encodes");
            encoder.advance();
            let parsed = frame::frame_at(f.as_bytes()).expect("frame");
            assert!(parsed.is_signed());
            let mut out = Vec::new();
            decoder.datagram(f.as_bytes(), now, &mut stats, |r| out.push(r));
            assert!(
                matches!(&out[..], [r] if r.header.signed
                    && r.header.system_id == 1
                    && r.header.component_id == 191
                    && matches!(r.message, Inbound::Heartbeat(_))),
                "{out:?}"
            );
            wrong.datagram(f.as_bytes(), now, &mut wrong_stats, |_| {
                panic!("a wrong key must not verify")
            });
            frames.push(f.as_bytes().to_vec());
        }
        assert_eq!(stats.signed_frames, 3);
        assert_eq!(wrong_stats.bad_signature, 3);
        // Replaying an earlier frame is refused.
        decoder.datagram(&frames[1], now, &mut stats, |_| panic!("replay delivered"));
        assert_eq!(stats.replayed, 1);
    }

    #[test]
    fn unsigned_config_produces_no_signature() {
        let mut off = signing("unsigned", [5; 32], 3, 1_000);
        off.sign_outgoing = false;
        for config in [None, Some(&off)] {
            let mut encoder = OutboundEncoder::new(1, 191, config);
            assert!(!encoder.signs());
            let f = encoder.encode(&heartbeat(), 1_000).expect("encodes");
            let bytes = f.as_bytes();
            let parsed = frame::frame_at(bytes).expect("frame");
            assert!(!parsed.is_signed());
            assert_eq!(bytes[2], 0, "incompat flags: no signature flag");
            // 10 header bytes, the payload, 2 CRC bytes and no 13-byte signature.
            assert_eq!(bytes.len(), 10 + usize::from(bytes[1]) + 2);
        }
    }

    /// Encodes `msg` as the `sequence`-th frame of a fresh encoder.
    fn nth_frame(
        encoder: &mut OutboundEncoder,
        sequence: u8,
        msg: &Outbound,
        wall_now: u64,
    ) -> EncodedFrame {
        for _ in 0..sequence {
            encoder.advance();
        }
        encoder.encode(msg, wall_now).expect("encodes")
    }

    #[test]
    fn mavlink2_framing_byte_exact_and_parsed_by_the_mavlink_crate() {
        let msg = setpoint(9000, Vec3::new(0.5, -0.25, -1.0));
        let mut encoder = OutboundEncoder::new(1, 191, None);
        let f = nth_frame(&mut encoder, 42, &msg, 0);
        // The same bytes pymavlink writes for these fields (tests/fixtures/mavlink).
        assert_eq!(f.as_bytes(), fixture!("fxtrack_setpoint_accel"));
        let (header, parsed) = MavlinkReader::new(f.as_bytes())
            .read_message::<WireMessage>(MavlinkVersion::V2)
            .expect("the mavlink crate parses the frame");
        assert_eq!(
            (header.system_id, header.component_id, header.sequence),
            (1, 191, 42)
        );
        assert_eq!(parsed, codec::encode(&msg).expect("encodes"));

        // Signed: link id 2 and timestamp T0 + 100, as pymavlink signed its fixture.
        let t0 = (1_767_225_600 - 1_420_070_400) * TICKS_PER_SECOND;
        let key: [u8; 32] = std::array::from_fn(|i| 0x20 + i as u8);
        let config = signing("exact", key, 2, t0 + 100);
        let mut encoder = OutboundEncoder::new(1, 191, Some(&config));
        let f = nth_frame(&mut encoder, 7, &msg, t0 + 100);
        assert_eq!(f.as_bytes(), fixture!("fxtrack_setpoint_signed"));
        let (header, parsed) = MavlinkReader::new(f.as_bytes())
            .read_message::<WireMessage>(MavlinkVersion::V2)
            .expect("the mavlink crate parses the signed frame");
        assert_eq!(header.sequence, 7);
        assert_eq!(parsed, codec::encode(&msg).expect("encodes"));
    }

    #[test]
    fn system_id_changes_and_encoding_errors_surface() {
        let mut encoder = OutboundEncoder::new(1, 191, None);
        encoder.set_system_id(9);
        assert_eq!(encoder.system_id(), 9);
        let f = encoder.encode(&heartbeat(), 0).expect("encodes");
        assert_eq!(frame::frame_at(f.as_bytes()).expect("frame").system_id(), 9);
        let bad = setpoint(0, Vec3::new(0.0, f64::INFINITY, 0.0));
        assert!(matches!(
            encoder.encode(&bad, 0),
            Err(LinkError::Encode(EncodeError::NonFinite {
                field: "accel.y"
            }))
        ));
    }
}
