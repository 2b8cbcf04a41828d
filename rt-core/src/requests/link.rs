//! The request plumbing over iceoryx2 that every requester and server shares (the
//! piloting agents, the console, later the Supervisory Agent): the server side of a request
//! topic (check, one report per id, status), the client side towards a peer agent, request
//! ids, the report filter, and the publishing of a [`Lease`].
//!
//! Requests and reports are correlated publish-subscribe (`<agent>/request`,
//! `<agent>/report`): a requester publishes a [`Request`] with its own id and a deadline and
//! waits for the [`Report`] with that id. It works the same through the network gateway
//! (a Zenoh key per topic), which iceoryx2's request-response would not, and a requester
//! that restarts loses nothing it still needs: the deadline bounds every wait.

use super::codes::{Detail, FrameRef, Mode, Outcome, RequestKind};
use super::lease::{Lease, LeasedCommand};
use crate::frames::{AgentStatus, Header, Report, Request};
use crate::services::{self, Ipc, Pub, ServiceError, Sub, Topic};
use iceoryx2::node::Node;

/// A request stamped longer ago than this at receipt is stale (ns).
pub const REQUEST_MAX_AGE_NS: u64 = 1_000_000_000;
/// Agents publish their status this often (ns).
pub const STATUS_PERIOD_NS: u64 = 100_000_000;
/// A peer whose newest frame is older than this is missing (ns).
pub const PEER_TIMEOUT_NS: u64 = 1_000_000_000;
/// After a deadline, a layer's own TIMEOUT report is awaited this long (ns).
pub const REPORT_GRACE_NS: u64 = 1_000_000_000;
/// A request is sent again (same id, fresh stamp) this often until its report arrives: a
/// sample published while the server's subscriber connects can be lost, and the server
/// takes each (requester, id) once (ns).
pub const RESEND_PERIOD_NS: u64 = 200_000_000;

/// Checks the fields every request must have right, whatever its kind: a non-zero id, a
/// known kind and frame (the frame boundary: the codes become their enums here), finite
/// values, a speed in [0, 1], a fresh stamp and a deadline ahead. Returns the request's
/// kind and frame, or the [`Detail`] of the first failure.
pub fn check_request(req: &Request, now_ns: u64) -> Result<(RequestKind, FrameRef), Detail> {
    let kind = match RequestKind::try_from(req.kind) {
        Ok(RequestKind::None) | Err(_) => return Err(Detail::UnknownKind),
        Ok(k) => k,
    };
    let n = kind.target_len();
    let frame = FrameRef::try_from(req.frame).map_err(|_| Detail::OutOfRange)?;
    if req.id == 0 {
        return Err(Detail::OutOfRange);
    }
    if !req.target[..n].iter().all(|v| v.is_finite()) || !req.speed.is_finite() {
        return Err(Detail::NotFinite);
    }
    if !(0.0..=1.0).contains(&req.speed) {
        return Err(Detail::OutOfRange);
    }
    let stamp = req.header.stamp_ns;
    let stale = now_ns > stamp && now_ns - stamp > REQUEST_MAX_AGE_NS;
    let future = stamp > now_ns && stamp - now_ns > REQUEST_MAX_AGE_NS;
    if stale || future || req.deadline_ns <= now_ns {
        return Err(Detail::Stale);
    }
    Ok((kind, frame))
}

/// The one report that ends `req`.
pub fn report_for(
    req: &Request,
    outcome: Outcome,
    detail: Detail,
    result: [f64; 6],
    error: f64,
    elapsed_s: f64,
) -> Report {
    Report {
        header: Header::default(),
        request_id: req.id,
        requester: req.header.sender,
        kind: req.kind,
        outcome: outcome.code(),
        detail: detail.code(),
        result,
        error,
        elapsed: elapsed_s,
    }
}

/// Request ids unique per process: the process id in the high bits, a counter below.
#[derive(Debug, Clone)]
pub struct IdSource {
    next: u64,
}

impl Default for IdSource {
    fn default() -> Self {
        Self::new()
    }
}

impl IdSource {
    /// Ids for this process.
    pub fn new() -> Self {
        let pid = u64::from(std::process::id()) & 0x3F_FFFF;
        let t = crate::cycle::now_ns() & 0xFF_FFFF;
        Self {
            next: (pid << 40) | (t << 16) | 1,
        }
    }

    /// The next id (never 0).
    pub fn next_id(&mut self) -> u64 {
        let id = self.next;
        self.next = self.next.wrapping_add(1).max(1);
        id
    }
}

/// The serving side of an agent: its request subscriber, report and status publishers.
pub struct Server {
    sender: u32,
    requests: Sub<Request>,
    reports: Pub<Report>,
    status: Pub<AgentStatus>,
    seen: heapless::Deque<(u32, u64), 32>,
    seq: u64,
    status_seq: u64,
    last_status_ns: u64,
    /// Requests received since start.
    pub received: u64,
    /// Requests refused since start.
    pub rejected: u64,
}

impl Server {
    /// Opens the ports of agent `sender` on topics `Rq` (requests), `Rp` (reports) and
    /// `St` (status).
    pub fn open<Rq, Rp, St>(
        node: &Node<Ipc>,
        robot: &str,
        sender: u32,
    ) -> Result<Self, ServiceError>
    where
        Rq: Topic<Frame = Request>,
        Rp: Topic<Frame = Report>,
        St: Topic<Frame = AgentStatus>,
    {
        Ok(Self {
            sender,
            requests: services::subscriber::<Rq>(node, robot)?,
            reports: services::publisher::<Rp>(node, robot)?,
            status: services::publisher::<St>(node, robot)?,
            seen: heapless::Deque::new(),
            seq: 0,
            status_seq: 0,
            last_status_ns: 0,
            received: 0,
            rejected: 0,
        })
    }

    /// The next request that is not a duplicate (same requester and id as one already
    /// taken), oldest first. It is not checked yet: see [`check_request`].
    pub fn next_request(&mut self) -> Option<Request> {
        while let Ok(Some(sample)) = self.requests.receive() {
            let r = *sample.payload();
            let key = (r.header.sender, r.id);
            if r.kind == RequestKind::None || self.seen.iter().any(|k| *k == key) {
                continue;
            }
            if self.seen.is_full() {
                self.seen.pop_front();
            }
            let _ = self.seen.push_back(key);
            self.received += 1;
            return Some(r);
        }
        None
    }

    /// Publishes a report (stamped now, from this agent).
    pub fn report(&mut self, now_ns: u64, mut r: Report) {
        self.seq += 1;
        r.header = Header::new(self.sender, self.seq, now_ns);
        if r.outcome == Outcome::Rejected {
            self.rejected += 1;
        }
        let _ = services::publish(&self.reports, r);
    }

    /// Publishes the agent's status every [`STATUS_PERIOD_NS`]; `busy` selects mode
    /// TARGET (a request runs) or IDLE.
    pub fn status(&mut self, now_ns: u64, busy: bool, steps: u64) {
        if now_ns.saturating_sub(self.last_status_ns) < STATUS_PERIOD_NS {
            return;
        }
        self.last_status_ns = now_ns;
        self.status_seq += 1;
        let s = AgentStatus {
            header: Header::new(self.sender, self.status_seq, now_ns),
            cycles: steps,
            rejected: self.rejected,
            mode: if busy { Mode::Target } else { Mode::Idle }.code(),
            ..AgentStatus::default()
        };
        let _ = services::publish(&self.status, s);
    }
}

/// The requesting side towards a peer agent (PLARA → PLMRA): request publisher, report
/// subscriber, and the peer's status to know it runs.
pub struct Client {
    requests: Pub<Request>,
    reports: Sub<Report>,
    status: Sub<AgentStatus>,
    last_status_ns: Option<u64>,
    pending: Option<(Request, u64)>,
}

impl Client {
    /// Opens the ports on the peer's topics `Rq`, `Rp`, `St`.
    pub fn open<Rq, Rp, St>(node: &Node<Ipc>, robot: &str) -> Result<Self, ServiceError>
    where
        Rq: Topic<Frame = Request>,
        Rp: Topic<Frame = Report>,
        St: Topic<Frame = AgentStatus>,
    {
        Ok(Self {
            requests: services::publisher::<Rq>(node, robot)?,
            reports: services::subscriber::<Rp>(node, robot)?,
            status: services::subscriber::<St>(node, robot)?,
            last_status_ns: None,
            pending: None,
        })
    }

    /// Notes the peer's status frames and re-sends the pending request when due (call
    /// every step).
    pub fn poll(&mut self, now_ns: u64) {
        if services::take_newest(&self.status).is_some() {
            self.last_status_ns = Some(now_ns);
        }
        if let Some((mut req, sent)) = self.pending
            && now_ns.saturating_sub(sent) >= RESEND_PERIOD_NS
        {
            req.header.stamp_ns = now_ns;
            req.header.seq += 1;
            let _ = services::publish(&self.requests, req);
            self.pending = Some((req, now_ns));
        }
    }

    /// True when the peer published its status within [`PEER_TIMEOUT_NS`].
    pub fn present(&self, now_ns: u64) -> bool {
        self.last_status_ns
            .is_some_and(|t| now_ns.saturating_sub(t) <= PEER_TIMEOUT_NS)
    }

    /// Sends a request, and again every [`RESEND_PERIOD_NS`] until its report arrives
    /// (one request pending at a time; a new one replaces it).
    pub fn send(&mut self, req: Request) {
        let _ = services::publish(&self.requests, req);
        self.pending = Some((req, req.header.stamp_ns));
    }

    /// Sends a request once (a CANCEL, which needs no follow-up).
    pub fn send_once(&mut self, req: Request) {
        let _ = services::publish(&self.requests, req);
    }

    /// The report for request `id` from `requester`, if it arrived (others are dropped).
    pub fn report_for(&mut self, requester: u32, id: u64) -> Option<Report> {
        let found = report_from(&self.reports, requester, id);
        if found.is_some() && self.pending.is_some_and(|(p, _)| p.id == id) {
            self.pending = None;
        }
        found
    }

    /// Forgets the pending request (it was cancelled).
    pub fn forget(&mut self) {
        self.pending = None;
    }
}

impl<C: LeasedCommand + core::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static> Lease<C> {
    /// Publishes the command on `publisher` when it is due (see [`Lease::due`]).
    pub fn renew(&mut self, now_ns: u64, sender: u32, seq: &mut u64, publisher: &Pub<C>) {
        if let Some(c) = self.due(now_ns, sender, seq) {
            let _ = services::publish(publisher, c);
        }
    }
}

/// Takes every report waiting on `reports` and returns the one that ends request `id` of
/// `requester`, if it arrived (reports for other requests are dropped).
pub fn report_from(reports: &Sub<Report>, requester: u32, id: u64) -> Option<Report> {
    let mut found = None;
    while let Ok(Some(s)) = reports.receive() {
        let r = *s.payload();
        if r.request_id == id && r.requester == requester {
            found = Some(r);
        }
    }
    found
}

/// Steps an agent every `period` at absolute times until `stop` is set (a late step moves
/// the schedule on rather than bursting): the loop of the piloting agents and the
/// Supervisory Agent, which decide while the operative loops run the motion.
pub fn step_until<A>(
    agent: &mut A,
    period: std::time::Duration,
    mut step: impl FnMut(&mut A),
    stop: &std::sync::atomic::AtomicBool,
) {
    let mut next = std::time::Instant::now();
    while !stop.load(std::sync::atomic::Ordering::Acquire) {
        step(agent);
        next += period;
        let now = std::time::Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            next = now;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    fn req(kind: u32) -> Request {
        Request {
            header: Header::new(1, 1, 10 * S),
            id: 5,
            deadline_ns: 20 * S,
            kind,
            ..Request::default()
        }
    }

    #[test]
    fn requests_are_checked_before_anything_moves() {
        let now = 10 * S;
        assert_eq!(
            check_request(&req(RequestKind::MoveGripperPoint.code()), now),
            Ok((RequestKind::MoveGripperPoint, FrameRef::Absolute))
        );
        assert_eq!(check_request(&req(99), now), Err(Detail::UnknownKind));
        let mut r = req(RequestKind::MoveGripperPoint.code());
        r.target[1] = f64::NAN;
        assert_eq!(check_request(&r, now), Err(Detail::NotFinite));
        // A NaN beyond the values the kind uses does not matter.
        let mut r = req(RequestKind::MoveGripperPoint.code());
        r.target[5] = f64::NAN;
        assert!(check_request(&r, now).is_ok());
        let mut r = req(RequestKind::MoveJoints.code());
        r.id = 0;
        assert_eq!(check_request(&r, now), Err(Detail::OutOfRange));
        let mut r = req(RequestKind::MoveJoints.code());
        r.frame = 7;
        assert_eq!(check_request(&r, now), Err(Detail::OutOfRange));
        let mut r = req(RequestKind::MoveJoints.code());
        r.speed = 1.5;
        assert_eq!(check_request(&r, now), Err(Detail::OutOfRange));
        let mut r = req(RequestKind::MoveJoints.code());
        r.deadline_ns = 0;
        assert_eq!(
            check_request(&r, now),
            Err(Detail::Stale),
            "a deadline is required"
        );
        assert_eq!(
            check_request(&req(RequestKind::GripperOpen.code()), now + 2 * S),
            Err(Detail::Stale)
        );
    }

    #[test]
    fn ids_are_never_zero_and_do_not_repeat() {
        let mut ids = IdSource::new();
        let a = ids.next_id();
        let b = ids.next_id();
        assert!(a != 0 && b != 0 && a != b);
    }
}
