//! What the session has to send, and when each link may carry it.
//!
//! - One slot for the newest setpoint (a stale setpoint is replaced, never queued, and
//!   dropped the moment the stream stops). Never paced.
//! - Heartbeats and TIMESYNC answers: sent at once, never paced (the autopilot's and the
//!   ground station's link monitors and round-trip measurements depend on their timing),
//!   but charged to the links' budgets so the paced traffic after them keeps its spacing.
//! - A bounded queue for commands and status texts, oldest first, commands ahead of texts
//!   (a mode request never waits behind a burst of warnings).
//! - Live telemetry per link as one slot per value name: a value not yet sent is replaced by
//!   the newer one, so a link slower than the telemetry degrades to a lower rate per value
//!   instead of a growing queue; the value sent longest ago goes first, so every value gets
//!   the same share. Sent last, when nothing else waits.
//!
//! # Pacing ([`LinkBudget`])
//!
//! Everything but setpoints and the immediate messages goes out within a per-link budget of
//! messages per second with a small burst (a generic cell rate algorithm: one message per
//! `1 / rate` on average, at most `burst` back to back). The reason is the vehicle link:
//! PX4 forwards only about one queued message per loop between its links and drops the rest
//! of a burst, so a ground station talking to fxtrack through PX4 got 34-37 of 79 parameters
//! from a list sent in 0.19 s, a few of ~1,860 NAMED_VALUE_FLOATs and never the second chunk
//! of a STATUSTEXT. The vehicle link defaults to [`LinkBudget::VEHICLE`] (40 messages/s, one
//! at a time: every message at least 25 ms after the previous paced one); fxtrack's own
//! ground-station link, direct, to [`LinkBudget::GCS`]. The parameter server's messages draw
//! on the same budgets ([`Pacers`] tells the session which links are open now).

use std::collections::VecDeque;
use std::time::Duration;

use crate::link::messages::{LinkId, Outbound, Transmit};

/// Bound of the queue (commands, status texts).
pub const QUEUE_LIMIT: usize = 256;

/// Bound of the telemetry slots of one link (distinct value names).
pub const TELEMETRY_SLOTS: usize = 16;

/// Counters of the outbox.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct OutboxCounts {
    /// Setpoints offered.
    pub setpoints: u64,
    /// Setpoints replaced or dropped before they were taken (never sent).
    pub superseded: u64,
    /// Queued messages dropped because the queue was full.
    pub overflow: u64,
    /// Telemetry values replaced by a newer one before their link could carry them.
    pub telemetry_replaced: u64,
}

/// A link's budget for paced traffic: `rate` messages per second on average, at most
/// `burst` back to back.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkBudget {
    /// Messages per second, > 0.
    pub rate: f64,
    /// Messages that may go back to back after an idle period, >= 1.
    pub burst: u32,
}

impl LinkBudget {
    /// The vehicle link's default: 40 messages/s, one at a time (25 ms apart), within the
    /// 20-50 ms spacing that PX4's forwarding passes. A full parameter list of 79 takes
    /// about 2 s; with the 10 Hz telemetry (five values) waiting as well, telemetry takes
    /// what the list leaves.
    pub const VEHICLE: LinkBudget = LinkBudget {
        rate: 40.0,
        burst: 1,
    };

    /// fxtrack's own ground-station link's default: 500 messages/s, 8 back to back (a
    /// direct UDP link; the parameter server's own pacing, 500/s, is the limit there).
    pub const GCS: LinkBudget = LinkBudget {
        rate: 500.0,
        burst: 8,
    };

    /// A budget of `rate` messages/s (`None` unless finite and > 0) and `burst` (at least 1).
    pub fn new(rate: f64, burst: u32) -> Option<LinkBudget> {
        (rate.is_finite() && rate > 0.0).then_some(LinkBudget {
            rate,
            burst: burst.max(1),
        })
    }

    /// Time between messages at the budget's rate.
    pub fn period(&self) -> Duration {
        // new() keeps the rate finite and positive; from_secs_f64 of a tiny rate saturates.
        Duration::try_from_secs_f64(1.0 / self.rate).unwrap_or(Duration::MAX / 4)
    }
}

/// The pacing state of one link (generic cell rate algorithm: `tat` is the theoretical time
/// of the next message at the budget's rate).
#[derive(Debug, Clone, Copy)]
struct Pacer {
    /// `None`: unpaced.
    budget: Option<LinkBudget>,
    tat: Duration,
}

impl Pacer {
    fn new(budget: Option<LinkBudget>) -> Self {
        Self {
            budget,
            tat: Duration::ZERO,
        }
    }

    /// When the next paced message may go.
    fn ready_at(&self) -> Duration {
        match self.budget {
            Some(b) => self
                .tat
                .saturating_sub(b.period() * (b.burst.saturating_sub(1))),
            None => Duration::ZERO,
        }
    }

    /// A paced message went at `now`. One sent late by less than a period keeps the grid
    /// (the next is due a period after the previous due time, not after `now`): a session
    /// woken only at estimate arrivals, as in lockstep where the flight clock jumps a whole
    /// estimate period at a time, still gets its whole budget; after a longer idle time the
    /// grid restarts at `now`.
    fn charge(&mut self, now: Duration) {
        if let Some(b) = self.budget {
            let period = b.period();
            self.tat = if now < self.tat + period {
                self.tat + period
            } else {
                now + period
            };
        }
    }

    /// An immediate message went at `now`: the next paced one keeps a full period from it.
    fn charge_immediate(&mut self, now: Duration) {
        if let Some(b) = self.budget {
            self.tat = self.tat.max(now) + b.period();
        }
    }
}

/// Which links a message may use now.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct OpenLinks {
    /// The vehicle link has budget.
    pub vehicle: bool,
    /// fxtrack's own ground-station link has budget (always false without one).
    pub gcs: bool,
    /// fxtrack has a ground-station link at all.
    pub has_gcs: bool,
}

impl OpenLinks {
    /// Whether a message for `link` (`None`: every link) may go now.
    pub fn allows(&self, link: Option<LinkId>) -> bool {
        match link {
            Some(LinkId::Vehicle) => self.vehicle,
            // Without a ground-station link such a message goes nowhere: let it pass.
            Some(LinkId::Gcs) => self.gcs || !self.has_gcs,
            None => self.vehicle && (self.gcs || !self.has_gcs),
        }
    }
}

/// The budgets of both links.
#[derive(Debug, Clone, Copy)]
pub struct Pacers {
    vehicle: Pacer,
    gcs: Pacer,
    has_gcs: bool,
}

impl Default for Pacers {
    fn default() -> Self {
        Self {
            vehicle: Pacer::new(Some(LinkBudget::VEHICLE)),
            gcs: Pacer::new(Some(LinkBudget::GCS)),
            has_gcs: false,
        }
    }
}

impl Pacers {
    /// Sets the budget of `link` (`None`: unpaced).
    pub fn set_budget(&mut self, link: LinkId, budget: Option<LinkBudget>) {
        *self.pacer_mut(link) = Pacer::new(budget);
    }

    /// The budget of `link`.
    pub fn budget(&self, link: LinkId) -> Option<LinkBudget> {
        match link {
            LinkId::Vehicle => self.vehicle.budget,
            LinkId::Gcs => self.gcs.budget,
        }
    }

    /// Whether fxtrack has its own ground-station link (messages for every link then need
    /// both budgets).
    pub fn set_has_gcs(&mut self, has: bool) {
        self.has_gcs = has;
    }

    fn pacer_mut(&mut self, link: LinkId) -> &mut Pacer {
        match link {
            LinkId::Vehicle => &mut self.vehicle,
            LinkId::Gcs => &mut self.gcs,
        }
    }

    /// Which links have budget at `now`.
    pub fn open(&self, now: Duration) -> OpenLinks {
        OpenLinks {
            vehicle: self.vehicle.ready_at() <= now,
            gcs: self.has_gcs && self.gcs.ready_at() <= now,
            has_gcs: self.has_gcs,
        }
    }

    /// A paced message went out on `link` (`None`: every link) at `now`.
    pub fn charge(&mut self, link: Option<LinkId>, now: Duration) {
        self.charge_with(link, now, Pacer::charge);
    }

    /// An immediate (unpaced) message went out on `link` at `now`.
    pub fn charge_immediate(&mut self, link: Option<LinkId>, now: Duration) {
        self.charge_with(link, now, Pacer::charge_immediate);
    }

    fn charge_with(&mut self, link: Option<LinkId>, now: Duration, f: fn(&mut Pacer, Duration)) {
        if link != Some(LinkId::Gcs) {
            f(&mut self.vehicle, now);
        }
        if link != Some(LinkId::Vehicle) && self.has_gcs {
            f(&mut self.gcs, now);
        }
    }

    /// When a message waiting for `link` (`None`: every link) may go.
    pub fn ready_at(&self, link: Option<LinkId>) -> Duration {
        let gcs = if self.has_gcs {
            self.gcs.ready_at()
        } else {
            Duration::ZERO
        };
        match link {
            Some(LinkId::Vehicle) => self.vehicle.ready_at(),
            Some(LinkId::Gcs) => gcs,
            None => self.vehicle.ready_at().max(gcs),
        }
    }
}

/// A telemetry slot's key: the message kind and its value name.
fn telemetry_key(m: &Outbound) -> Option<(u8, &'static str)> {
    match m {
        Outbound::NamedValue(v) => Some((0, v.name)),
        Outbound::DebugVect(v) => Some((1, v.name)),
        _ => None,
    }
}

/// The setpoint slot, the immediate messages, the queue, the telemetry slots and the
/// links' budgets.
#[derive(Debug, Default)]
pub struct Outbox {
    setpoint: Option<Transmit>,
    immediate: VecDeque<Transmit>,
    queue: VecDeque<Transmit>,
    /// Per link (vehicle, ground station): telemetry waiting, one per value name.
    telemetry: [VecDeque<Transmit>; 2],
    /// Per link: each value name with the count of telemetry sends when it last went.
    last_sent: [Vec<((u8, &'static str), u64)>; 2],
    /// Telemetry values sent, the clock of `last_sent`.
    telemetry_sent: u64,
    pacers: Pacers,
    counts: OutboxCounts,
}

fn slot(link: LinkId) -> usize {
    match link {
        LinkId::Vehicle => 0,
        LinkId::Gcs => 1,
    }
}

impl Outbox {
    /// Counters so far.
    pub fn counts(&self) -> OutboxCounts {
        self.counts
    }

    /// The links' budgets.
    pub fn pacers(&self) -> &Pacers {
        &self.pacers
    }

    /// The links' budgets, to change them or to charge what the session sent past the
    /// outbox (parameter messages).
    pub fn pacers_mut(&mut self) -> &mut Pacers {
        &mut self.pacers
    }

    /// A new setpoint: replaces the waiting one, if any.
    pub fn offer_setpoint(&mut self, sp: Transmit) {
        if self.setpoint.replace(sp).is_some() {
            self.counts.superseded += 1;
        }
        self.counts.setpoints += 1;
    }

    /// The stream stopped: a setpoint computed before must never go out.
    pub fn drop_setpoint(&mut self) {
        if self.setpoint.take().is_some() {
            self.counts.superseded += 1;
        }
    }

    /// A message that goes at once, unpaced (heartbeat, TIMESYNC answer); a heartbeat not
    /// yet taken is replaced by the newer one.
    pub fn push_immediate(&mut self, t: Transmit) {
        if matches!(t.message, Outbound::Heartbeat(_))
            && let Some(old) = self
                .immediate
                .iter_mut()
                .find(|o| o.link == t.link && matches!(o.message, Outbound::Heartbeat(_)))
        {
            *old = t;
            return;
        }
        if self.immediate.len() >= QUEUE_LIMIT {
            self.immediate.pop_front();
            self.counts.overflow += 1;
        }
        self.immediate.push_back(t);
    }

    /// Queues a paced message (a command, a status text); when full the oldest goes.
    /// Telemetry ([`Outbound::NamedValue`], [`Outbound::DebugVect`]) goes to its slots.
    pub fn push(&mut self, t: Transmit) {
        if telemetry_key(&t.message).is_some() {
            self.push_telemetry(t);
            return;
        }
        if self.queue.len() >= QUEUE_LIMIT {
            self.queue.pop_front();
            self.counts.overflow += 1;
        }
        if matches!(t.message, Outbound::Command(_)) {
            let after_commands = self
                .queue
                .iter()
                .position(|q| !matches!(q.message, Outbound::Command(_)))
                .unwrap_or(self.queue.len());
            self.queue.insert(after_commands, t);
        } else {
            self.queue.push_back(t);
        }
    }

    /// A telemetry value for `t.link` (`None`: every link fxtrack has): replaces the waiting
    /// value of the same name on each link, keeping its turn.
    fn push_telemetry(&mut self, t: Transmit) {
        let links: &[LinkId] = match (t.link, self.pacers.has_gcs) {
            (Some(l), _) => &[l][..],
            (None, true) => &[LinkId::Vehicle, LinkId::Gcs],
            (None, false) => &[LinkId::Vehicle],
        };
        let key = telemetry_key(&t.message);
        for &link in links {
            let lane = &mut self.telemetry[slot(link)];
            let one = Transmit {
                link: Some(link),
                message: t.message.clone(),
            };
            if let Some(waiting) = lane.iter_mut().find(|w| telemetry_key(&w.message) == key) {
                *waiting = one;
                self.counts.telemetry_replaced += 1;
            } else if lane.len() < TELEMETRY_SLOTS {
                lane.push_back(one);
            } else {
                self.counts.overflow += 1;
            }
        }
    }

    /// The next message that may go at `now` ahead of the parameter server's: the setpoint,
    /// then the immediate messages, then the queue's oldest if its links have budget (it is
    /// charged). `None` leaves the links' budget to the parameter server, then telemetry.
    pub fn pop(&mut self, now: Duration) -> Option<Transmit> {
        if let Some(sp) = self.setpoint.take() {
            return Some(sp);
        }
        if let Some(t) = self.immediate.pop_front() {
            self.pacers.charge_immediate(t.link, now);
            return Some(t);
        }
        let front = self.queue.front()?;
        if !self.pacers.open(now).allows(front.link) {
            return None;
        }
        let t = self.queue.pop_front()?;
        self.pacers.charge(t.link, now);
        Some(t)
    }

    /// The next telemetry value a link with budget at `now` can carry (charged): of the
    /// values waiting for it, the one whose name was sent longest ago (never sent first).
    pub fn pop_telemetry(&mut self, now: Duration) -> Option<Transmit> {
        let open = self.pacers.open(now);
        for link in [LinkId::Vehicle, LinkId::Gcs] {
            if !open.allows(Some(link)) {
                continue;
            }
            let (lane, sent) = (&self.telemetry[slot(link)], &self.last_sent[slot(link)]);
            let last = |t: &Transmit| {
                let key = telemetry_key(&t.message);
                sent.iter()
                    .find(|(k, _)| Some(*k) == key)
                    .map_or(0, |(_, n)| n + 1)
            };
            let Some(i) = (0..lane.len()).min_by_key(|i| last(&lane[*i])) else {
                continue;
            };
            let Some(t) = self.telemetry[slot(link)].remove(i) else {
                continue;
            };
            self.telemetry_sent += 1;
            if let Some(key) = telemetry_key(&t.message) {
                let sent = &mut self.last_sent[slot(link)];
                match sent.iter_mut().find(|(k, _)| *k == key) {
                    Some(entry) => entry.1 = self.telemetry_sent,
                    None => sent.push((key, self.telemetry_sent)),
                }
            }
            self.pacers.charge(t.link, now);
            return Some(t);
        }
        None
    }

    /// Whether commands or texts still wait for their link's budget (telemetry, which is
    /// replaced by newer values, does not count).
    pub fn has_queued(&self) -> bool {
        !self.queue.is_empty() || !self.immediate.is_empty()
    }

    /// When something paced waiting here may go (possibly past); `None` when only
    /// the setpoint or nothing waits. Immediate messages are due at once.
    pub fn deadline(&self) -> Option<Duration> {
        if self.setpoint.is_some() || !self.immediate.is_empty() {
            return Some(Duration::ZERO);
        }
        let queued = self.queue.front().map(|t| self.pacers.ready_at(t.link));
        let telemetry = [LinkId::Vehicle, LinkId::Gcs]
            .into_iter()
            .filter(|l| !self.telemetry[slot(*l)].is_empty())
            .map(|l| self.pacers.ready_at(Some(l)));
        queued.into_iter().chain(telemetry).min()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::messages::{
        CompanionHeartbeat, DebugVect, NamedValue, Outbound, Severity, StatusText,
    };

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    fn text(s: &str) -> Transmit {
        Transmit {
            link: None,
            message: Outbound::StatusText(StatusText::single(Severity::Info, s)),
        }
    }

    fn sp(status: u8) -> Transmit {
        // Any message stands for a setpoint here: the slot does not look inside.
        Transmit {
            link: None,
            message: Outbound::Heartbeat(CompanionHeartbeat {
                system_status: status,
            }),
        }
    }

    fn value(name: &'static str, v: f32) -> Transmit {
        Transmit {
            link: None,
            message: Outbound::NamedValue(NamedValue {
                time_boot_ms: 0,
                name,
                value: v,
            }),
        }
    }

    fn unpaced() -> Outbox {
        let mut o = Outbox::default();
        o.pacers_mut().set_budget(LinkId::Vehicle, None);
        o
    }

    #[test]
    fn the_newest_setpoint_goes_first_and_replaces_older_ones() {
        let mut o = unpaced();
        o.push(text("a"));
        o.offer_setpoint(sp(1));
        o.offer_setpoint(sp(2));
        assert_eq!(o.pop(ms(0)), Some(sp(2)));
        assert_eq!(o.pop(ms(0)), Some(text("a")));
        assert_eq!(o.pop(ms(0)), None);
        assert_eq!(
            o.counts(),
            OutboxCounts {
                setpoints: 2,
                superseded: 1,
                ..OutboxCounts::default()
            }
        );
        o.offer_setpoint(sp(3));
        o.drop_setpoint();
        o.drop_setpoint();
        assert_eq!(o.pop(ms(0)), None, "a dropped setpoint never goes out");
        assert_eq!(o.counts().superseded, 2);
    }

    #[test]
    fn a_full_queue_drops_its_oldest() {
        let mut o = unpaced();
        for i in 0..QUEUE_LIMIT + 2 {
            o.push(text(&i.to_string()));
        }
        assert_eq!(o.counts().overflow, 2);
        assert_eq!(o.pop(ms(0)), Some(text("2")));
        assert_eq!(std::iter::from_fn(|| o.pop(ms(0))).count(), QUEUE_LIMIT - 1);
    }

    /// Everything the outbox releases over `[0, until)` polled every millisecond (queue and
    /// telemetry both), with the times.
    fn drain(o: &mut Outbox, until: u64) -> Vec<(u64, Transmit)> {
        let mut out = vec![];
        for t in 0..until {
            while let Some(m) = o.pop(ms(t)).or_else(|| o.pop_telemetry(ms(t))) {
                out.push((t, m));
            }
        }
        out
    }

    #[test]
    fn paced_messages_keep_the_vehicle_budget_and_setpoints_never_wait() {
        let mut o = Outbox::default();
        for i in 0..20 {
            o.push(text(&i.to_string()));
        }
        // A setpoint offered in the middle of the texts goes at once.
        let out = drain(&mut o, 100);
        let times: Vec<u64> = out.iter().map(|(t, _)| *t).collect();
        assert_eq!(times, [0, 25, 50, 75], "40/s, one at a time");
        o.offer_setpoint(sp(9));
        assert_eq!(o.pop(ms(101)), Some(sp(9)), "the setpoint does not wait");
        // A heartbeat is not delayed either, but the next text keeps its distance from it.
        o.push_immediate(sp(3));
        assert_eq!(o.pop(ms(101)), Some(sp(3)));
        let next = drain(&mut o, 200)
            .into_iter()
            .find(|(t, _)| *t > 101)
            .map(|(t, _)| t);
        assert_eq!(next, Some(126));
        // Over ten seconds, no window of a second carries more than the budget.
        let mut o = Outbox::default();
        for i in 0..500 {
            o.push(text(&i.to_string()));
        }
        let out = drain(&mut o, 10_000);
        let times: Vec<u64> = out.iter().map(|(t, _)| *t).collect();
        for (i, t) in times.iter().enumerate() {
            let in_window = times[i..].iter().take_while(|u| **u < t + 1000).count();
            assert!(
                in_window <= 40,
                "{in_window} messages in [{t}, {t}+1000) ms"
            );
        }
        assert!(times.windows(2).all(|w| w[1] - w[0] >= 25));
    }

    #[test]
    fn telemetry_waits_for_the_queue_and_keeps_only_the_newest_value() {
        let mut o = Outbox::default();
        o.push(value("A", 1.0));
        o.push(value("B", 1.0));
        o.push(text("t"));
        o.push(value("A", 2.0));
        let out = drain(&mut o, 100);
        let sent: Vec<&Outbound> = out.iter().map(|(_, t)| &t.message).collect();
        assert!(matches!(sent[0], Outbound::StatusText(_)), "{sent:?}");
        assert_eq!(sent.len(), 3, "A once, with its newest value: {sent:?}");
        assert!(
            matches!(sent[1], Outbound::NamedValue(NamedValue { name: "A", value, .. }) if *value == 2.0)
        );
        assert_eq!(o.counts().telemetry_replaced, 1);
        assert!(
            out[1..]
                .iter()
                .all(|(_, t)| t.link == Some(LinkId::Vehicle)),
            "telemetry is kept per link"
        );
    }

    #[test]
    fn with_a_ground_station_link_each_link_keeps_its_own_pace() {
        let mut o = Outbox::default();
        o.pacers_mut().set_has_gcs(true);
        for k in 0..10 {
            o.push(Transmit {
                link: None,
                message: Outbound::DebugVect(DebugVect {
                    time_usec: k,
                    name: "D",
                    value: [0.0; 3],
                }),
            });
            o.push(value("E", k as f32));
        }
        // Two values per link: the ground-station link carries them at once, the vehicle
        // link 25 ms apart.
        let out = drain(&mut o, 100);
        let at = |link| {
            out.iter()
                .filter(|(_, t)| t.link == Some(link))
                .map(|(t, _)| *t)
                .collect::<Vec<_>>()
        };
        assert_eq!(at(LinkId::Vehicle), [0, 25]);
        assert_eq!(at(LinkId::Gcs), [0, 0]);
        // A text for every link waits for both.
        o.push(text("x"));
        assert_eq!(o.deadline(), Some(ms(50)));
    }

    #[test]
    fn commands_go_ahead_of_waiting_texts() {
        use crate::link::messages::{CommandLong, Target};
        let mut o = Outbox::default();
        o.push(text("a"));
        o.push(text("b"));
        let command = Transmit {
            link: Some(LinkId::Vehicle),
            message: Outbound::Command(CommandLong {
                target: Target {
                    system: 1,
                    component: 1,
                },
                command: 176,
                confirmation: 0,
                params: [0.0; 7],
            }),
        };
        o.push(command.clone());
        let out = drain(&mut o, 100);
        assert_eq!(out[0].1, command);
        assert_eq!(out.len(), 3);
        assert!(!o.has_queued());
    }

    #[test]
    fn the_deadline_is_only_set_for_something_that_can_go() {
        let mut o = Outbox::default();
        assert_eq!(o.deadline(), None);
        o.push(text("a"));
        o.push(text("b"));
        assert_eq!(o.deadline(), Some(ms(0)));
        assert!(o.pop(ms(0)).is_some());
        assert_eq!(o.deadline(), Some(ms(25)));
        assert_eq!(o.pop(ms(24)), None);
        assert!(o.pop(ms(25)).is_some());
        assert_eq!(o.deadline(), None);
    }
}
