//! The server side of a leased TARGET, shared by both operative layers: its lease, its
//! deadline and the one [`Report`] that ends it.
//!
//! A TARGET command carries a `request_id`. The first command with an id starts the
//! request; the same command sent again by the same requester (same id, new `seq`) renews
//! its lease and changes nothing else. Rules:
//! - Lease: when no renewal came for `safety.target_lease` (counted from the renewal's
//!   stamp, or its receipt if earlier), the layer stops and the request ends ABORTED
//!   with [`Detail::LeaseExpired`]. A requester that dies mid-request therefore leaves
//!   the robot stopped, not driving on to a target nobody follows any more. Every target
//!   is leased, with or without an id.
//! - Deadline: a non-zero `deadline_ns` that passes before the target is reached stops
//!   the layer; the request ends TIMEOUT with [`Detail::Deadline`].
//! - Exactly one report per id: DONE when reached; ABORTED when another command replaces
//!   it (SUPERSEDED), a STOP, ESTOP or safety rule ends it (STOPPED), or the lease
//!   expires; TIMEOUT at the deadline; REJECTED (with the gate's reason) when its first
//!   command is refused. A command for an id that has already ended is ignored (a renewal
//!   in flight when the request ended must not start it again). Id 0 gets no report.
//!   A command with the running id but another target is a new request (the layer checks).
//!
//! Plain data updated in place: no allocation, no clock reads; reports wait in a fixed
//! queue until the cycle publishes them.

use super::codes::{Detail, Outcome};
use crate::frames::{ARM_JOINTS, Header, Report};

/// Reports a cycle can queue before publishing them (more are dropped and counted).
pub const REPORTS_PER_CYCLE: usize = 8;

/// Ended ids remembered, per layer, so that late renewals are not taken for new requests.
pub const ENDED_MEMORY: usize = 8;

/// What an arriving TARGET command is to the current request.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arrival {
    /// A new request (or a target without id): start it.
    New,
    /// The same requester and id as the running request: renew its lease.
    Renewal,
    /// An id that has already ended: ignore it.
    Ended,
}

/// The running request.
#[derive(Debug, Clone, Copy)]
struct Active {
    id: u64,
    requester: u32,
    kind: u32,
    deadline_ns: u64,
    lease_until_ns: u64,
    started_ns: u64,
}

/// The lease, deadline and report bookkeeping of one layer's targets.
#[derive(Debug, Clone)]
pub struct RequestTracker {
    sender: u32,
    lease_ns: u64,
    active: Option<Active>,
    ended: heapless::Deque<(u32, u64), ENDED_MEMORY>,
    reports: heapless::Deque<Report, REPORTS_PER_CYCLE>,
    seq: u64,
    dropped: u64,
}

impl RequestTracker {
    /// A tracker for the layer `sender` with the lease time (s) of the knowledge base.
    pub fn new(sender: u32, target_lease_s: f64) -> Self {
        Self {
            sender,
            lease_ns: super::secs_to_ns(target_lease_s),
            active: None,
            ended: heapless::Deque::new(),
            reports: heapless::Deque::new(),
            seq: 0,
            dropped: 0,
        }
    }

    /// The id of the running request (0 when none runs, or it has no id).
    pub fn active_id(&self) -> u64 {
        self.active.map_or(0, |a| a.id)
    }

    /// True while a target request runs (reached or ended ones do not).
    pub fn is_active(&self) -> bool {
        self.active.is_some()
    }

    /// Reports dropped because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// What a TARGET command from `header.sender` with `request_id` is. The layer takes a
    /// renewal whose target differs from the running one as a new request.
    pub fn classify(&self, header: &Header, request_id: u64) -> Arrival {
        match self.active {
            Some(a) if a.id == request_id && a.requester == header.sender => Arrival::Renewal,
            _ if self.ended.iter().any(|e| *e == (header.sender, request_id)) => Arrival::Ended,
            _ => Arrival::New,
        }
    }

    /// Starts a request from an accepted TARGET command; a running one ends ABORTED
    /// (superseded). `kind` is the command kind, echoed in the report.
    pub fn start(
        &mut self,
        now_ns: u64,
        header: &Header,
        request_id: u64,
        kind: u32,
        deadline_ns: u64,
    ) {
        self.end(
            now_ns,
            Outcome::Aborted,
            Detail::Superseded,
            [0.0; ARM_JOINTS],
            0.0,
        );
        self.active = Some(Active {
            id: request_id,
            requester: header.sender,
            kind,
            deadline_ns,
            lease_until_ns: self.lease_from(now_ns, header.stamp_ns),
            started_ns: now_ns,
        });
    }

    /// Renews the lease of the running request from an accepted renewal.
    pub fn renew(&mut self, now_ns: u64, header: &Header) {
        let until = self.lease_from(now_ns, header.stamp_ns);
        if let Some(a) = self.active.as_mut() {
            a.lease_until_ns = a.lease_until_ns.max(until);
        }
    }

    fn lease_from(&self, now_ns: u64, stamp_ns: u64) -> u64 {
        stamp_ns.min(now_ns).saturating_add(self.lease_ns)
    }

    /// A TARGET command that the gate refused for `why`: a new request ends REJECTED at
    /// once (a refused renewal leaves the running request to its lease).
    pub fn rejected(&mut self, header: &Header, request_id: u64, kind: u32, why: Detail) {
        if request_id == 0 || self.classify(header, request_id) != Arrival::New {
            return;
        }
        self.remember(header.sender, request_id);
        self.queue(Report {
            header: Header::default(),
            request_id,
            requester: header.sender,
            kind,
            outcome: Outcome::Rejected.code(),
            detail: why.code(),
            result: [0.0; 6],
            error: 0.0,
            elapsed: 0.0,
        });
    }

    /// How the running request must end now: its lease expired (ABORTED,
    /// [`Detail::LeaseExpired`]) or its deadline passed (TIMEOUT, [`Detail::Deadline`]).
    pub fn expired(&self, now_ns: u64) -> Option<(Outcome, Detail)> {
        let a = self.active?;
        if now_ns > a.lease_until_ns {
            Some((Outcome::Aborted, Detail::LeaseExpired))
        } else if a.deadline_ns != 0 && now_ns > a.deadline_ns {
            Some((Outcome::Timeout, Detail::Deadline))
        } else {
            None
        }
    }

    /// Ends the running request, if any, with its one report.
    pub fn end(
        &mut self,
        now_ns: u64,
        outcome: Outcome,
        detail: Detail,
        result: [f64; 6],
        error: f64,
    ) {
        let Some(a) = self.active.take() else {
            return;
        };
        if a.id == 0 {
            return;
        }
        self.remember(a.requester, a.id);
        self.queue(Report {
            header: Header::default(),
            request_id: a.id,
            requester: a.requester,
            kind: a.kind,
            outcome: outcome.code(),
            detail: detail.code(),
            result,
            error,
            elapsed: now_ns.saturating_sub(a.started_ns) as f64 * 1e-9,
        });
    }

    fn remember(&mut self, requester: u32, id: u64) {
        if self.ended.is_full() {
            self.ended.pop_front();
        }
        let _ = self.ended.push_back((requester, id));
    }

    fn queue(&mut self, report: Report) {
        if self.reports.push_back(report).is_err() {
            self.dropped += 1;
        }
    }

    /// Hands each queued report, stamped `now_ns`, to `publish`, oldest first.
    pub fn drain(&mut self, now_ns: u64, mut publish: impl FnMut(&Report)) {
        while let Some(mut r) = self.reports.pop_front() {
            self.seq += 1;
            r.header = Header::new(self.sender, self.seq, now_ns);
            publish(&r);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::requests::BaseCmdKind;
    const TARGET: u32 = BaseCmdKind::Target.code();

    const MS: u64 = 1_000_000;

    fn h(sender: u32, seq: u64, stamp: u64) -> Header {
        Header::new(sender, seq, stamp)
    }

    fn reports(t: &mut RequestTracker, now: u64) -> Vec<Report> {
        let mut v = Vec::new();
        t.drain(now, |r| v.push(*r));
        v
    }

    #[test]
    fn renewal_extends_the_lease_and_expiry_ends_it_once() {
        let mut t = RequestTracker::new(4, 0.3);
        let now = 1000 * MS;
        t.start(now, &h(2, 1, now), 7, TARGET, 0);
        assert_eq!(t.classify(&h(2, 2, now), 7), Arrival::Renewal);
        assert_eq!(
            t.classify(&h(3, 2, now), 7),
            Arrival::New,
            "other requester"
        );
        assert_eq!(t.expired(now + 300 * MS), None);
        assert_eq!(
            t.expired(now + 301 * MS),
            Some((Outcome::Aborted, Detail::LeaseExpired))
        );
        t.renew(now + 200 * MS, &h(2, 2, now + 200 * MS));
        assert_eq!(t.expired(now + 490 * MS), None);
        t.end(
            now + 600 * MS,
            Outcome::Aborted,
            Detail::LeaseExpired,
            [0.0; 6],
            0.0,
        );
        t.end(now + 601 * MS, Outcome::Done, Detail::None, [0.0; 6], 0.0);
        let r = reports(&mut t, now + 602 * MS);
        assert_eq!(r.len(), 1, "exactly one report");
        assert_eq!(
            (r[0].request_id, r[0].outcome),
            (7, Outcome::Aborted.code())
        );
        assert_eq!(r[0].header.sender, 4);
        assert!((r[0].elapsed - 0.6).abs() < 1e-9);
        assert_eq!(t.classify(&h(2, 3, now), 7), Arrival::Ended);
    }

    #[test]
    fn a_new_request_supersedes_and_a_rejected_one_reports_once() {
        let mut t = RequestTracker::new(5, 0.3);
        let now = 1000 * MS;
        t.start(now, &h(3, 1, now), 1, 2, now + 50 * MS);
        assert_eq!(
            t.expired(now + 51 * MS),
            Some((Outcome::Timeout, Detail::Deadline))
        );
        t.start(now, &h(3, 2, now), 2, 2, 0);
        t.rejected(&h(3, 3, now), 9, 2, Detail::Stale);
        t.rejected(&h(3, 4, now), 9, 2, Detail::Stale);
        t.rejected(&h(3, 5, now), 2, 2, Detail::Stale);
        let r = reports(&mut t, now);
        let got: Vec<_> = r
            .iter()
            .map(|r| (r.request_id, r.outcome, r.detail))
            .collect();
        assert_eq!(
            got,
            vec![
                (1, Outcome::Aborted.code(), Detail::Superseded.code()),
                (9, Outcome::Rejected.code(), Detail::Stale.code())
            ]
        );
        assert_eq!(
            t.active_id(),
            2,
            "a refused renewal leaves the request running"
        );
    }

    #[test]
    fn id_zero_is_leased_but_never_reported() {
        let mut t = RequestTracker::new(4, 0.3);
        let now = 1000 * MS;
        t.start(now, &h(8, 1, now), 0, 2, 0);
        assert!(t.is_active());
        assert_eq!(t.classify(&h(8, 2, now), 0), Arrival::Renewal);
        assert_eq!(t.classify(&h(9, 2, now), 0), Arrival::New);
        assert!(t.expired(now + 400 * MS).is_some());
        t.end(now, Outcome::Aborted, Detail::LeaseExpired, [0.0; 6], 0.0);
        assert!(reports(&mut t, now).is_empty());
        assert!(!t.is_active());
    }
}
