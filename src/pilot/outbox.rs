//! What the session has to send: one slot for the newest setpoint (a stale setpoint is
//! replaced, never queued, and dropped the moment the stream stops) and a bounded queue for
//! everything else (commands, status texts, heartbeats, telemetry), oldest first.

use std::collections::VecDeque;

use crate::link::messages::Transmit;

/// Bound of the queue (commands, status texts, telemetry).
pub const QUEUE_LIMIT: usize = 256;

/// Counters of the outbox.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct OutboxCounts {
    /// Setpoints offered.
    pub setpoints: u64,
    /// Setpoints replaced or dropped before they were taken (never sent).
    pub superseded: u64,
    /// Queued messages dropped because the queue was full.
    pub overflow: u64,
}

/// The setpoint slot and the queue.
#[derive(Debug, Default)]
pub struct Outbox {
    setpoint: Option<Transmit>,
    queue: VecDeque<Transmit>,
    counts: OutboxCounts,
}

impl Outbox {
    /// Counters so far.
    pub fn counts(&self) -> OutboxCounts {
        self.counts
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

    /// Queues a message; when full the oldest goes (telemetry and texts are the bulk of the
    /// queue; commands are rare and small).
    pub fn push(&mut self, t: Transmit) {
        if self.queue.len() >= QUEUE_LIMIT {
            self.queue.pop_front();
            self.counts.overflow += 1;
        }
        self.queue.push_back(t);
    }

    /// The next message: the setpoint first, then the queue in order.
    pub fn pop(&mut self) -> Option<Transmit> {
        self.setpoint.take().or_else(|| self.queue.pop_front())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::messages::{CompanionHeartbeat, Outbound, Severity, StatusText};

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

    #[test]
    fn the_newest_setpoint_goes_first_and_replaces_older_ones() {
        let mut o = Outbox::default();
        o.push(text("a"));
        o.offer_setpoint(sp(1));
        o.offer_setpoint(sp(2));
        assert_eq!(o.pop(), Some(sp(2)));
        assert_eq!(o.pop(), Some(text("a")));
        assert_eq!(o.pop(), None);
        assert_eq!(
            o.counts(),
            OutboxCounts {
                setpoints: 2,
                superseded: 1,
                overflow: 0
            }
        );
        o.offer_setpoint(sp(3));
        o.drop_setpoint();
        o.drop_setpoint();
        assert_eq!(o.pop(), None, "a dropped setpoint never goes out");
        assert_eq!(o.counts().superseded, 2);
    }

    #[test]
    fn a_full_queue_drops_its_oldest() {
        let mut o = Outbox::default();
        for i in 0..QUEUE_LIMIT + 2 {
            o.push(text(&i.to_string()));
        }
        assert_eq!(o.counts().overflow, 2);
        assert_eq!(o.pop(), Some(text("2")));
        assert_eq!(std::iter::from_fn(|| o.pop()).count(), QUEUE_LIMIT - 1);
    }
}
