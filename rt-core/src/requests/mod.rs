//! The request protocol between the agents (paper §6.3 to §6.5): typed codes, the
//! requester's lease of a TARGET, the operative layers' tracker of the request they serve,
//! and the plumbing of requests and reports over iceoryx2.
//!
//! A request is a typed frame with an id, a deadline and exactly one report (DONE,
//! UNREACHABLE, LIMIT, OBSTACLE, TIMEOUT, REJECTED, ABORTED, plus a detail code), as
//! correlated publish-subscribe: `plara/request` → `plara/report`, `plmra/request` →
//! `plmra/report`, and for the operative layers the TARGET commands on `base/command` /
//! `arm/command` with their reports on `base/report` / `arm/report`.
//!
//! - [`codes`]: the `#[repr(u32)]` enums, checked once at the frame boundary.
//! - [`lease`]: the requester's side of a leased TARGET, one state machine for every
//!   requester.
//! - [`tracker`]: the operative layer's side: lease, deadline, one report per id.
//! - [`link`]: servers, clients and the report filter over iceoryx2.

pub mod codes;
pub mod lease;
pub mod link;
pub mod tracker;

pub use codes::{
    ArmCmdKind, BaseCmdKind, ControlMode, Detail, FrameRef, MissionAction, MissionState, Mode,
    Outcome, PlanState, RequestKind, SaCmdKind, UnknownCode,
};
pub use lease::{Lease, LeasedCommand, TARGET_RENEW_NS};
pub use link::{
    Client, IdSource, PEER_TIMEOUT_NS, REPORT_GRACE_NS, REQUEST_MAX_AGE_NS, RESEND_PERIOD_NS,
    STATUS_PERIOD_NS, Server, check_request, report_for, report_from, step_until,
};
pub use tracker::{Arrival, ENDED_MEMORY, REPORTS_PER_CYCLE, RequestTracker};

/// OLARA reports a joint TARGET DONE once every measured joint is within this of its
/// target: 0.1° (rad). What DONE means on `arm/report`, for the layer and its requesters.
pub const ARM_REACHED_TOLERANCE: f64 = 0.1 * std::f64::consts::PI / 180.0;

/// The outcome and detail of a report received from a peer, turned into their enums at
/// the boundary; an unknown code is refused.
pub fn report_codes(r: &crate::frames::Report) -> Result<(Outcome, Detail), UnknownCode> {
    Ok((Outcome::try_from(r.outcome)?, Detail::try_from(r.detail)?))
}

/// A peer's report relayed as the end of one's own request: its codes, or ABORTED with
/// [`Detail::UnknownKind`] when the peer sent a code this build does not know.
pub fn relayed(r: &crate::frames::Report) -> (Outcome, Detail) {
    report_codes(r).unwrap_or((Outcome::Aborted, Detail::UnknownKind))
}

/// Seconds to nanoseconds, saturating (the knowledge base bounds every duration).
pub fn secs_to_ns(s: f64) -> u64 {
    if s.is_finite() && s > 0.0 {
        (s * 1e9).round().min(u64::MAX as f64) as u64
    } else {
        0
    }
}
