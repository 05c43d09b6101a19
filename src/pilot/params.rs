//! Parameter routing of the session: which requests reach the parameter server, under which
//! rule for structural parameters, and how the server's link to the vehicle follows the
//! vehicle's identity (system id, integer encoding).
//!
//! - On the vehicle link only requests through the vehicle's peer are served (the autopilot
//!   forwards its ground station's); a stranger's are dropped and counted.
//! - With `require_signed`, a PARAM_SET must carry a valid MAVLink 2 signature.
//! - On fxtrack's own ground-station link everyone who passed the link's signing policy is
//!   served.
//!
//! The server is the one owner of the current settings ([`ParamRouting::settings`]); a
//! PARAM_SET is proposed, validated by the caller (the session: the controller adopts the
//! candidate configuration or refuses it) and only then committed, see
//! [`crate::params::server`].

use std::time::Duration;

use crate::link::messages::{AutopilotKind, Header, LinkId, ParamRequest, Transmit};
use crate::params::Settings;
use crate::params::SettingsError;
use crate::params::server::{IntEncoding, ParamServer, SetOutcome};

use super::outbox::Pacers;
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

    /// The current settings (the server owns them).
    pub fn settings(&self) -> &Settings {
        self.server.settings()
    }

    /// A request from `source` with `header` on `link`; `in_control`: structural parameters
    /// are refused. A PARAM_SET that passes the server's checks goes to `validate` before it
    /// is committed; `Ok(Some(outcome))` says what became of it.
    pub fn route<E>(
        &mut self,
        link: LinkId,
        source: Source,
        header: &Header,
        req: &ParamRequest,
        in_control: bool,
        validate: impl FnOnce(&Settings) -> Result<(), E>,
    ) -> Result<Option<SetOutcome<E>>, Refusal> {
        if source == Source::Stranger {
            return Err(Refusal::Untrusted);
        }
        if matches!(req, ParamRequest::Set { .. }) && self.require_signed && !header.signed {
            return Err(Refusal::Unsigned);
        }
        Ok(self
            .server
            .handle_request_with(link, req, in_control, validate))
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

    /// Replaces the settings (validated) and announces the parameters that changed; returns
    /// how many changed.
    pub fn replace_settings(&mut self, settings: Settings) -> Result<usize, SettingsError> {
        self.server.replace_settings(settings)
    }

    /// The next paced parameter message at flight time `now`, ignoring the links' budgets.
    pub fn poll_transmit(&mut self, now: Duration) -> Option<Transmit> {
        self.server.poll_transmit(now)
    }

    /// The next parameter message at flight time `now` that the links' budgets admit; it is
    /// charged to them.
    pub fn poll_transmit_paced(&mut self, now: Duration, pacers: &mut Pacers) -> Option<Transmit> {
        let open = pacers.open(now);
        let t = self.server.poll_transmit_on(now, |l| open.allows(l))?;
        pacers.charge(t.link, now);
        Some(t)
    }

    /// When the next parameter message is due, flight time: the server's own pacing and the
    /// budget of a link it has something for.
    pub fn poll_timeout(&self, pacers: &Pacers) -> Option<Duration> {
        let server = self.server.poll_timeout()?;
        let link = self
            .server
            .waiting_links()
            .map(|l| pacers.ready_at(l))
            .min()?;
        Some(server.max(link))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::messages::{ParamId, ParamType, Target};

    fn accept(_: &Settings) -> Result<(), String> {
        Ok(())
    }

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
            r.route(
                v,
                Source::Stranger,
                &header(true),
                &set(20.0),
                false,
                accept
            ),
            Err(Refusal::Untrusted)
        );
        assert_eq!(
            r.route(
                LinkId::Gcs,
                Source::GroundStation,
                &header(false),
                &set(20.0),
                false,
                accept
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
            r.route(v, Source::VehiclePeer, &header(false), &list, false, accept),
            Ok(None),
            "reads need no signature"
        );
        let Some(SetOutcome::Committed(change)) = r
            .route(
                v,
                Source::VehiclePeer,
                &header(true),
                &set(20.0),
                false,
                accept,
            )
            .expect("served")
        else {
            panic!("not committed");
        };
        assert_eq!(change.id(), "FXT_OBS_K1");
        assert_eq!(change.settings.controller.observer.k1, 20.0);
        assert_eq!(r.settings().controller.observer.k1, 20.0, "committed");
    }

    #[test]
    fn a_vetoed_candidate_is_never_committed() {
        let mut r = ParamRouting::new(Settings::flight(), 1, 191, false);
        let mut seen = None;
        let outcome = r.route(
            LinkId::Gcs,
            Source::GroundStation,
            &header(false),
            &set(20.0),
            false,
            |candidate: &Settings| {
                seen = Some(candidate.controller.observer.k1);
                Err("no")
            },
        );
        assert_eq!(seen, Some(20.0), "the validator sees the whole candidate");
        assert!(matches!(
            outcome,
            Ok(Some(SetOutcome::Vetoed { error: "no", .. }))
        ));
        assert_eq!(r.settings(), &Settings::flight(), "nothing changed");
        // The unchanged value goes out on every link.
        let Some(Transmit {
            link: None,
            message: crate::link::messages::Outbound::ParamValue(v),
        }) = r.poll_transmit(Duration::ZERO)
        else {
            panic!("no announcement");
        };
        assert_eq!((v.id.as_str(), v.value), (Some("FXT_OBS_K1"), 10.0));
    }

    #[test]
    fn without_required_signatures_the_ground_station_link_serves_anyone() {
        let mut r = ParamRouting::new(Settings::flight(), 1, 191, false);
        let outcome = r
            .route(
                LinkId::Gcs,
                Source::GroundStation,
                &header(false),
                &set(20.0),
                false,
                accept,
            )
            .expect("served");
        assert!(matches!(outcome, Some(SetOutcome::Committed(_))));
    }
}
