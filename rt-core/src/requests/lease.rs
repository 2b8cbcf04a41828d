//! The requester's side of a leased TARGET: the one state machine every requester uses
//! (PLMRA, PLARA, the console, the lockstep harness, controller replay) to keep an
//! operative layer's target alive.
//!
//! A TARGET is sent, then sent again with a fresh header every [`TARGET_RENEW_NS`] until
//! its report arrives or the requester lets it go. The operative layer stops by itself
//! when no renewal came for `safety.target_lease_ms` (see [`super::RequestTracker`]), so a
//! requester that dies leaves the robot stopped.

use super::codes::{ArmCmdKind, BaseCmdKind};
use crate::frames::{ArmCommand, BaseCommand, Header};

/// A requester renews its running TARGET this often (ns): six renewals per 300 ms lease
/// (`safety.target_lease_ms`), so a stall of the requester of up to 250 ms loses nothing.
pub const TARGET_RENEW_NS: u64 = 50_000_000;

/// A command that can be held as a leased target.
pub trait LeasedCommand: Copy {
    /// Sets the command's header.
    fn set_header(&mut self, header: Header);
    /// The request id it carries (the operative request id).
    fn request_id(&self) -> u64;
    /// Whether the layer leases this command (a TARGET): only those are renewed.
    fn is_leased(&self) -> bool;
}

impl LeasedCommand for BaseCommand {
    fn set_header(&mut self, header: Header) {
        self.header = header;
    }

    fn request_id(&self) -> u64 {
        self.request_id
    }

    fn is_leased(&self) -> bool {
        self.kind == BaseCmdKind::Target.code()
    }
}

impl LeasedCommand for ArmCommand {
    fn set_header(&mut self, header: Header) {
        self.header = header;
    }

    fn request_id(&self) -> u64 {
        self.request_id
    }

    fn is_leased(&self) -> bool {
        self.kind == ArmCmdKind::Target.code()
    }
}

/// One command held by a requester: sent when first due, then renewed every
/// [`TARGET_RENEW_NS`] if the layer leases it. Dropping it stops the renewals.
#[derive(Debug, Clone, Copy)]
pub struct Lease<C> {
    cmd: C,
    last_sent_ns: Option<u64>,
}

impl<C: LeasedCommand> Lease<C> {
    /// A command not sent yet.
    pub fn new(cmd: C) -> Self {
        Self {
            cmd,
            last_sent_ns: None,
        }
    }

    /// A command the caller has just sent at `now_ns` with a header of its own (a test
    /// crafting stamps and sequence numbers): only its renewals are due from here.
    pub fn sent(cmd: C, now_ns: u64) -> Self {
        Self {
            cmd,
            last_sent_ns: Some(now_ns),
        }
    }

    /// The command held (its header is that of the last send).
    pub fn cmd(&self) -> &C {
        &self.cmd
    }

    /// The operative request id of the command.
    pub fn request_id(&self) -> u64 {
        self.cmd.request_id()
    }

    /// Whether a send is due at `now_ns`: never sent yet, or leased and
    /// [`TARGET_RENEW_NS`] since the last send.
    pub fn is_due(&self, now_ns: u64) -> bool {
        match self.last_sent_ns {
            None => true,
            Some(t) => self.cmd.is_leased() && now_ns.saturating_sub(t) >= TARGET_RENEW_NS,
        }
    }

    /// The command to send now, if due: stamped `now_ns` by `sender` with the next value
    /// of the requester's `seq`.
    pub fn due(&mut self, now_ns: u64, sender: u32, seq: &mut u64) -> Option<C> {
        if !self.is_due(now_ns) {
            return None;
        }
        *seq += 1;
        self.cmd.set_header(Header::new(sender, *seq, now_ns));
        self.last_sent_ns = Some(now_ns);
        Some(self.cmd)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn a_target_is_sent_at_once_then_renewed_every_period_with_fresh_headers() {
        let cmd = BaseCommand {
            kind: BaseCmdKind::Target.code(),
            request_id: 7,
            ..BaseCommand::default()
        };
        let mut lease = Lease::new(cmd);
        let mut seq = 10;
        let first = lease.due(1000 * MS, 2, &mut seq).expect("first send");
        assert_eq!((first.header.seq, first.header.stamp_ns), (11, 1000 * MS));
        assert!(lease.due(1049 * MS, 2, &mut seq).is_none());
        let again = lease.due(1050 * MS, 2, &mut seq).expect("renewal");
        assert_eq!((again.header.seq, again.request_id), (12, 7));
        assert_eq!(lease.request_id(), 7);
    }

    #[test]
    fn a_command_the_layer_does_not_lease_is_sent_once() {
        let cmd = ArmCommand {
            kind: ArmCmdKind::GripperOpen.code(),
            ..ArmCommand::default()
        };
        let mut lease = Lease::new(cmd);
        let mut seq = 0;
        assert!(lease.due(0, 9, &mut seq).is_some());
        assert!(lease.due(TARGET_RENEW_NS * 10, 9, &mut seq).is_none());
        assert_eq!(seq, 1);
    }
}
