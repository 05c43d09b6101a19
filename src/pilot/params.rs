//! Parameter routing of the session: which requests reach the parameter server, under which
//! rule for structural parameters, and how the server's link to the vehicle follows the
//! vehicle's identity (system id, integer encoding).
//!
//! - On the vehicle link only requests through the vehicle's peer are served (the autopilot
//!   forwards its ground station's); a stranger's are dropped and counted.
//! - With `require_signed`, a PARAM_SET must carry a valid MAVLink 2 signature.
//! - On fxtrack's own ground-station link everyone who passed the link's signing policy is
//!   served.

use std::time::Duration;

use crate::link::messages::{AutopilotKind, Header, LinkId, ParamRequest, Transmit};
use crate::params::Settings;
use crate::params::server::{Change, IntEncoding, ParamServer};

use super::policy::Source;

/// Why a request was not served.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// From a stranger on the vehicle link.
    Untrusted,
    /// A PARAM_SET without a valid signature while signatures are required.
    Unsigned,
}

/// The parameter server with the session's routing rules.
#[derive(Debug)]
pub struct ParamRouting {
    server: ParamServer,
    require_signed: bool,
}

impl ParamRouting {
    /// A server for `settings` answering as `system_id`/`component_id`.
    pub fn new(settings: Settings, system_id: u8, component_id: u8, require_signed: bool) -> Self {
        Self {
            server: ParamServer::new(settings, system_id, component_id),
            require_signed,
        }
    }

    /// A request from `source` with `header` on `link`; `in_control`: structural parameters
    /// are refused. `Ok(Some(change))` for an accepted PARAM_SET that changed a value.
    pub fn route(
        &mut self,
        link: LinkId,
        source: Source,
        header: &Header,
        req: &ParamRequest,
        in_control: bool,
    ) -> Result<Option<Change>, Refusal> {
        if source == Source::Stranger {
            return Err(Refusal::Untrusted);
        }
        if matches!(req, ParamRequest::Set { .. }) && self.require_signed && !header.signed {
            return Err(Refusal::Unsigned);
        }
        Ok(self.server.handle_request(link, req, in_control))
    }

    /// The vehicle was identified: answer as `system_id` (if fxtrack adopts the vehicle's)
    /// and encode integers the way its autopilot does.
    pub fn vehicle_identified(&mut self, system_id: Option<u8>, kind: AutopilotKind) {
        if let Some(id) = system_id {
            self.server.set_system_id(id);
        }
        if let Some(enc) = IntEncoding::for_autopilot(kind) {
            self.server.set_encoding(enc);
        }
    }

    /// Puts `settings` back after a change the controller refused, and announces the
    /// restored value of parameter `index`.
    pub fn restore(&mut self, settings: Settings, index: usize) {
        // `settings` were the server's own, validated, before the change.
        let _ = self.server.replace_settings(settings);
        self.server.announce(index);
    }

    /// The next paced parameter message at flight time `now`.
    pub fn poll_transmit(&mut self, now: Duration) -> Option<Transmit> {
        self.server.poll_transmit(now)
    }

    /// When the next parameter message is due, flight time.
    pub fn poll_timeout(&self) -> Option<Duration> {
        self.server.poll_timeout()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::messages::{ParamId, ParamType, Target};

    fn header(signed: bool) -> Header {
        Header {
            system_id: 255,
            component_id: 190,
            sequence: 0,
            signed,
            v1: false,
        }
    }

    fn set(value: f32) -> ParamRequest {
        ParamRequest::Set {
            target: Target {
                system: 1,
                component: 191,
            },
            id: ParamId::new("FXT_OBS_K1").expect("id"),
            value,
            ty: ParamType::Real32,
        }
    }

    #[test]
    fn strangers_are_refused_and_unsigned_sets_when_signing_is_required() {
        let mut r = ParamRouting::new(Settings::flight(), 1, 191, true);
        let v = LinkId::Vehicle;
        assert_eq!(
            r.route(v, Source::Stranger, &header(true), &set(20.0), false),
            Err(Refusal::Untrusted)
        );
        assert_eq!(
            r.route(
                LinkId::Gcs,
                Source::GroundStation,
                &header(false),
                &set(20.0),
                false
            ),
            Err(Refusal::Unsigned)
        );
        let list = ParamRequest::List {
            target: Target {
                system: 1,
                component: 191,
            },
        };
        assert_eq!(
            r.route(v, Source::VehiclePeer, &header(false), &list, false),
            Ok(None),
            "reads need no signature"
        );
        let change = r
            .route(v, Source::VehiclePeer, &header(true), &set(20.0), false)
            .expect("served")
            .expect("changed");
        assert_eq!(change.id(), "FXT_OBS_K1");
        assert_eq!(change.settings.controller.observer.k1, 20.0);
    }

    #[test]
    fn without_required_signatures_the_ground_station_link_serves_anyone() {
        let mut r = ParamRouting::new(Settings::flight(), 1, 191, false);
        let change = r
            .route(
                LinkId::Gcs,
                Source::GroundStation,
                &header(false),
                &set(20.0),
                false,
            )
            .expect("served");
        assert!(change.is_some());
    }
}
