//! Who a received frame speaks for, decided from facts alone (which link, the vehicle
//! link's peer lock, the header's ids): pure functions, no IO, unit-tested here.
//!
//! Two decisions, both made once per frame:
//!
//! 1. [`Arrival::admit`], from what the shell knows about the socket: whether the frame may
//!    speak for the vehicle at all ([`Admission::vehicle_peer`]): on the vehicle link,
//!    before the peer is locked every address may introduce the vehicle (first contact),
//!    afterwards only the locked address; and whether replies on fxtrack's own
//!    ground-station link should go to this sender ([`Admission::answer_sender`]). A `udpin`
//!    ground-station link has no peer until someone speaks, so it answers the ground station
//!    that spoke last (as PX4 does on its UDP links), or PARAM_VALUEs and telemetry would
//!    never leave. That only decides where replies go, never what is accepted: requests on
//!    that link are served from anyone who passes its signing policy.
//! 2. [`Source::classify`], in the session, adding the header and the identified vehicle:
//!    only the identified vehicle's own system and component steer the vehicle state
//!    (estimates, acknowledgements); another system behind the vehicle's address (a ground
//!    station the autopilot forwards) may still send heartbeats to the vehicle machine
//!    (which ignores non-autopilots) and parameter requests; a stranger on the vehicle link
//!    is heard by nobody.

use crate::link::messages::{Header, LinkId};

/// What the shell knows about a frame's arrival.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Arrival {
    /// The link (socket) it arrived on.
    pub link: LinkId,
    /// Whether the vehicle link is locked onto a peer address yet.
    pub vehicle_peer_locked: bool,
    /// Whether it came from its own link's locked peer (always true on TCP and serial).
    pub from_locked_peer: bool,
}

/// The decision about an [`Arrival`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Admission {
    /// The frame may speak for the vehicle (vehicle link, first contact or the locked peer).
    pub vehicle_peer: bool,
    /// Lock fxtrack's ground-station link onto this frame's sender, so replies reach it.
    pub answer_sender: bool,
}

impl Arrival {
    /// Decides, see the module docs.
    pub fn admit(&self) -> Admission {
        match self.link {
            LinkId::Vehicle => Admission {
                vehicle_peer: !self.vehicle_peer_locked || self.from_locked_peer,
                answer_sender: false,
            },
            LinkId::Gcs => Admission {
                vehicle_peer: false,
                answer_sender: !self.from_locked_peer,
            },
        }
    }
}

/// Who a frame speaks for, as far as the session is concerned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// The vehicle: its peer and, once identified, its own system and component.
    Vehicle,
    /// Another system or component behind the vehicle's peer address.
    VehiclePeer,
    /// On the vehicle link from an address other than the vehicle's: never acted on.
    Stranger,
    /// On fxtrack's own ground-station link.
    GroundStation,
}

impl Source {
    /// Classifies a frame on `link` with `header`; `vehicle_peer` from [`Admission`];
    /// `vehicle` the identified vehicle's `(system, component)`, `None` before.
    pub fn classify(
        link: LinkId,
        vehicle_peer: bool,
        header: &Header,
        vehicle: Option<(u8, u8)>,
    ) -> Source {
        match (link, vehicle_peer) {
            (LinkId::Gcs, _) => Source::GroundStation,
            (LinkId::Vehicle, false) => Source::Stranger,
            (LinkId::Vehicle, true) => match vehicle {
                Some((sys, comp))
                    if header.system_id != u32::from(sys) || header.component_id != comp =>
                {
                    Source::VehiclePeer
                }
                _ => Source::Vehicle,
            },
        }
    }

    /// Whether the frame came through the vehicle's peer (the vehicle or someone it
    /// forwards).
    pub fn via_vehicle_peer(self) -> bool {
        matches!(self, Source::Vehicle | Source::VehiclePeer)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(system_id: u32, component_id: u8) -> Header {
        Header {
            system_id,
            component_id,
            sequence: 0,
            signed: false,
            v1: false,
        }
    }

    fn admit(link: LinkId, locked: bool, from_locked: bool) -> Admission {
        Arrival {
            link,
            vehicle_peer_locked: locked,
            from_locked_peer: from_locked,
        }
        .admit()
    }

    #[test]
    fn the_vehicle_link_trusts_first_contact_then_only_the_locked_peer() {
        use LinkId::Vehicle;
        assert!(admit(Vehicle, false, false).vehicle_peer, "first contact");
        assert!(admit(Vehicle, true, true).vehicle_peer);
        assert!(!admit(Vehicle, true, false).vehicle_peer, "someone else");
        for (locked, from) in [(false, false), (true, true), (true, false)] {
            assert!(!admit(Vehicle, locked, from).answer_sender);
        }
    }

    #[test]
    fn the_ground_station_link_never_speaks_for_the_vehicle_and_answers_the_last_speaker() {
        use LinkId::Gcs;
        for locked in [false, true] {
            let new_speaker = admit(Gcs, locked, false);
            assert!(!new_speaker.vehicle_peer);
            assert!(new_speaker.answer_sender);
            let same = admit(Gcs, locked, true);
            assert!(!same.vehicle_peer);
            assert!(!same.answer_sender, "already answered there");
        }
    }

    #[test]
    fn only_the_identified_vehicle_speaks_for_it() {
        use LinkId::{Gcs, Vehicle};
        let h = header(1, 1);
        assert_eq!(Source::classify(Vehicle, true, &h, None), Source::Vehicle);
        assert_eq!(
            Source::classify(Vehicle, true, &h, Some((1, 1))),
            Source::Vehicle
        );
        assert_eq!(
            Source::classify(Vehicle, true, &header(255, 190), Some((1, 1))),
            Source::VehiclePeer
        );
        assert_eq!(
            Source::classify(Vehicle, true, &header(1, 2), Some((1, 1))),
            Source::VehiclePeer,
            "another component of the vehicle's system"
        );
        assert_eq!(
            Source::classify(Vehicle, true, &header(257, 1), Some((1, 1))),
            Source::VehiclePeer,
            "a 32-bit system id never matches"
        );
        assert_eq!(Source::classify(Vehicle, false, &h, None), Source::Stranger);
        assert_eq!(
            Source::classify(Vehicle, false, &h, Some((1, 1))),
            Source::Stranger
        );
        assert_eq!(Source::classify(Gcs, true, &h, None), Source::GroundStation);
        assert_eq!(
            Source::classify(Gcs, false, &h, None),
            Source::GroundStation
        );
        assert!(Source::Vehicle.via_vehicle_peer());
        assert!(Source::VehiclePeer.via_vehicle_peer());
        assert!(!Source::Stranger.via_vehicle_peer());
        assert!(!Source::GroundStation.via_vehicle_peer());
    }
}
