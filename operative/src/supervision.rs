//! Supervision, shared by both operative layers (paper §6.1 and §6.2, "Supervision"): the
//! command gate (validity, freshness, repeats), the operating mode with its command
//! watchdog and latched emergency stop, and the supervision of the CAN cards.
//!
//! Everything here is plain data updated in place: no allocation, no clock reads (the
//! cycle passes `now_ns`), so the same code runs in the RT loop, in lockstep and in replay.
//!
//! Rules (they hold in every mode):
//! - A command is rejected and counted when its kind is unknown, a field it uses is not
//!   finite or out of range, it is stale (`now − stamp > command_max_age`) or stamped in
//!   the future by more than `command_max_age`, or it repeats the `seq` of the last command
//!   accepted from the same sender. A rejected command never changes motion.
//! - Motion commands (velocity, target, gripper) are also rejected and counted while the
//!   emergency stop is latched, and while a card is silent or reports a fault: the layer
//!   cannot actuate them, and accepting them would only flip the mode.
//! - Direct mode: each accepted velocity command re-arms the command watchdog, counted
//!   from the command's stamp (or its receipt, if earlier). When it expires the mode
//!   becomes STOPPED with [`status::WATCHDOG`] and the layer commands zero at once.
//! - STOP: mode STOPPED at once. ESTOP: latched (mode ESTOP, [`status::ESTOP_LATCHED`])
//!   until RESET, after which the layer is STOPPED.

use rt_core::frames::{Header, status};
use rt_core::requests::secs_to_ns;
use rt_core::requests::{Detail, Mode};
use thiserror::Error;

/// At most this many waiting commands are gated per cycle (the command topic's buffer).
pub const COMMANDS_PER_CYCLE: usize = 8;

/// Senders whose last `seq` is remembered for the repeat check.
pub const SEQ_SENDERS: usize = 8;

/// A card is declared silent after this many of its expected periods without a frame.
pub const CARD_SILENT_PERIODS: u64 = 3;

/// Why a command was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum Rejection {
    /// The kind code is not one the layer knows.
    #[error("unknown command kind {0}")]
    UnknownKind(u32),
    /// A field the command uses is NaN or infinite.
    #[error("a field of the command is not finite")]
    NotFinite,
    /// A field the command uses is outside its allowed range.
    #[error("a field of the command is out of range")]
    OutOfRange,
    /// A target farther than `site.max_target_distance_mm` from where the robot stands.
    #[error("the target is farther than the site's max target distance")]
    TooFar,
    /// The command is older than `safety.command_max_age`.
    #[error("the command is stale")]
    Stale,
    /// The command is stamped in the future by more than `safety.command_max_age`.
    #[error("the command is stamped in the future")]
    FromTheFuture,
    /// The same sender already sent a command with this `seq`.
    #[error("the command repeats the sequence number of the last one accepted")]
    Repeated,
    /// A motion command while the emergency stop is latched.
    #[error("the emergency stop is latched")]
    EstopLatched,
    /// A motion command while a card is silent or reports a fault.
    #[error("a card is silent or reports a fault")]
    CardNotReady,
    /// The trajectory generator found no profile to the target.
    #[error("no profile to the target")]
    NoProfile,
    /// The command was sent before the loop resumed from a stall longer than the watchdog.
    #[error("the command was sent before the loop resumed from a stall")]
    BeforeStall,
}

impl Rejection {
    /// The [`Detail`] code of a rejection, for the report.
    pub fn detail(self) -> Detail {
        match self {
            Rejection::UnknownKind(_) => Detail::UnknownKind,
            Rejection::NotFinite => Detail::NotFinite,
            Rejection::OutOfRange => Detail::OutOfRange,
            Rejection::TooFar => Detail::OutOfBounds,
            Rejection::Stale | Rejection::FromTheFuture => Detail::Stale,
            Rejection::Repeated => Detail::Repeated,
            Rejection::EstopLatched => Detail::EstopLatched,
            Rejection::CardNotReady => Detail::CardNotReady,
            Rejection::NoProfile => Detail::NoProfile,
            Rejection::BeforeStall => Detail::Stalled,
        }
    }
}

/// Checks the stamp of a command against the cycle time: stale or from the future.
pub fn check_freshness(now_ns: u64, stamp_ns: u64, max_age_ns: u64) -> Result<(), Rejection> {
    if now_ns > stamp_ns && now_ns - stamp_ns > max_age_ns {
        Err(Rejection::Stale)
    } else if stamp_ns > now_ns && stamp_ns - now_ns > max_age_ns {
        Err(Rejection::FromTheFuture)
    } else {
        Ok(())
    }
}

/// `Ok` when every value is finite.
pub fn all_finite(values: &[f64]) -> Result<(), Rejection> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(Rejection::NotFinite)
    }
}

/// The last `seq` accepted from each of up to [`SEQ_SENDERS`] senders; the sender not
/// heard from for longest is forgotten when a new one arrives.
///
/// Only an exact repeat is refused: a smaller `seq` is accepted, because a sender that
/// restarts counts from the beginning again (replays of old commands are stale anyway).
#[derive(Debug, Clone, Default)]
pub struct SeqFilter {
    entries: heapless::Vec<SeqEntry, SEQ_SENDERS>,
    clock: u64,
}

#[derive(Debug, Clone, Copy)]
struct SeqEntry {
    sender: u32,
    seq: u64,
    used: u64,
}

impl SeqFilter {
    /// True when `header.seq` is the last one accepted from `header.sender`.
    pub fn is_repeat(&self, header: &Header) -> bool {
        self.entries
            .iter()
            .any(|e| e.sender == header.sender && e.seq == header.seq)
    }

    /// Remembers `header.seq` as the last one accepted from `header.sender`.
    pub fn accept(&mut self, header: &Header) {
        self.clock += 1;
        let entry = SeqEntry {
            sender: header.sender,
            seq: header.seq,
            used: self.clock,
        };
        if let Some(e) = self.entries.iter_mut().find(|e| e.sender == header.sender) {
            *e = entry;
        } else if self.entries.push(entry).is_err() {
            // Full: replace the sender not heard from for longest.
            if let Some(e) = self.entries.iter_mut().min_by_key(|e| e.used) {
                *e = entry;
            }
        }
    }
}

/// The operating mode of a layer, its command watchdog, its latched emergency stop and the
/// command gate's bookkeeping (rejections, last seq).
#[derive(Debug, Clone)]
pub struct CommandGate {
    mode: Mode,
    estop: bool,
    watchdog_fired: bool,
    watchdog_ns: u64,
    watchdog_deadline_ns: Option<u64>,
    max_age_ns: u64,
    fresh_after_ns: u64,
    seq: SeqFilter,
    rejected: u64,
    last_cmd_seq: u64,
    last_rejection: Option<Rejection>,
}

impl CommandGate {
    /// A supervisor in mode IDLE with the watchdog time and the maximum command age (s).
    pub fn new(command_watchdog_s: f64, command_max_age_s: f64) -> Self {
        Self {
            mode: Mode::Idle,
            estop: false,
            watchdog_fired: false,
            watchdog_ns: secs_to_ns(command_watchdog_s),
            watchdog_deadline_ns: None,
            max_age_ns: secs_to_ns(command_max_age_s),
            fresh_after_ns: 0,
            seq: SeqFilter::default(),
            rejected: 0,
            last_cmd_seq: 0,
            last_rejection: None,
        }
    }

    /// The operating mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// True when the emergency stop is latched.
    pub fn estop_latched(&self) -> bool {
        self.estop
    }

    /// The status bits the supervisor owns: [`status::ESTOP_LATCHED`], [`status::WATCHDOG`].
    pub fn flags(&self) -> u32 {
        let mut f = 0;
        if self.estop {
            f |= status::ESTOP_LATCHED;
        }
        if self.watchdog_fired {
            f |= status::WATCHDOG;
        }
        f
    }

    /// Commands rejected since start.
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// `seq` of the last command accepted (0 before the first).
    pub fn last_cmd_seq(&self) -> u64 {
        self.last_cmd_seq
    }

    /// Why the last rejected command was rejected.
    pub fn last_rejection(&self) -> Option<Rejection> {
        self.last_rejection
    }

    /// True when the layer may move (mode DIRECT or TARGET).
    pub fn is_moving_mode(&self) -> bool {
        matches!(self.mode, Mode::Direct | Mode::Target)
    }

    /// The supervisor's part of the gate, after the layer's own check of the command's
    /// fields: freshness, repeat, emergency stop and cards, in that order. Changes nothing;
    /// the caller then calls [`accept`](Self::accept) or [`reject`](Self::reject).
    pub fn check(
        &self,
        now_ns: u64,
        header: &Header,
        is_motion: bool,
        cards_ready: bool,
    ) -> Result<(), Rejection> {
        check_freshness(now_ns, header.stamp_ns, self.max_age_ns)?;
        if is_motion && header.stamp_ns < self.fresh_after_ns {
            return Err(Rejection::BeforeStall);
        }
        if self.seq.is_repeat(header) {
            return Err(Rejection::Repeated);
        }
        if is_motion && self.estop {
            return Err(Rejection::EstopLatched);
        }
        if is_motion && !cards_ready {
            return Err(Rejection::CardNotReady);
        }
        Ok(())
    }

    /// Records an accepted command's `seq` (the caller then applies it with one of the
    /// transition methods).
    pub fn accept(&mut self, header: &Header) {
        self.seq.accept(header);
        self.last_cmd_seq = header.seq;
    }

    /// Counts a rejected command.
    pub fn reject(&mut self, r: Rejection) {
        self.rejected += 1;
        self.last_rejection = Some(r);
    }

    /// An accepted direct-mode command: mode DIRECT, watchdog re-armed from the command's
    /// stamp (or now, if that is earlier).
    pub fn direct(&mut self, now_ns: u64, stamp_ns: u64) {
        self.mode = Mode::Direct;
        self.watchdog_fired = false;
        self.watchdog_deadline_ns = Some(stamp_ns.min(now_ns).saturating_add(self.watchdog_ns));
    }

    /// An accepted target command: mode TARGET, watchdog disarmed.
    pub fn target(&mut self) {
        self.mode = Mode::Target;
        self.watchdog_fired = false;
        self.watchdog_deadline_ns = None;
    }

    /// An accepted STOP: mode STOPPED (ESTOP stays ESTOP).
    pub fn stop(&mut self) {
        if !self.estop {
            self.mode = Mode::Stopped;
        }
        self.watchdog_deadline_ns = None;
    }

    /// An accepted ESTOP: latched until [`reset`](Self::reset).
    pub fn estop(&mut self) {
        self.estop = true;
        self.mode = Mode::Estop;
        self.watchdog_deadline_ns = None;
    }

    /// An accepted RESET: releases a latched emergency stop (the layer is then STOPPED)
    /// and clears the watchdog flag. Without a latched stop the mode is left alone.
    pub fn reset(&mut self) {
        if self.estop {
            self.estop = false;
            self.mode = Mode::Stopped;
        }
        self.watchdog_fired = false;
    }

    /// A safety rule stopped the layer (card silent or faulted, profile error): a moving
    /// mode becomes STOPPED; IDLE, STOPPED and ESTOP stay.
    pub fn force_stop(&mut self) {
        if self.is_moving_mode() {
            self.mode = Mode::Stopped;
        }
        self.watchdog_deadline_ns = None;
    }

    /// The loop resumed at `now_ns` from a stall longer than the command watchdog: a moving
    /// mode becomes STOPPED (the layer ramps to a stop), and every command stamped before
    /// `now_ns` is refused ([`Rejection::BeforeStall`]): what an operator sent before or
    /// during the stall was sent without seeing the robot since, so only a command sent
    /// after the loop runs again moves it. The e-stop, if latched, stays latched.
    pub fn resumed_after_stall(&mut self, now_ns: u64) {
        self.force_stop();
        self.fresh_after_ns = now_ns;
    }

    /// The command watchdog (ns).
    pub fn watchdog_ns(&self) -> u64 {
        self.watchdog_ns
    }

    /// Runs the command watchdog; returns true in the cycle it fires (mode STOPPED,
    /// [`status::WATCHDOG`] set).
    pub fn tick(&mut self, now_ns: u64) -> bool {
        match self.watchdog_deadline_ns {
            Some(deadline) if self.mode == Mode::Direct && now_ns >= deadline => {
                self.mode = Mode::Stopped;
                self.watchdog_fired = true;
                self.watchdog_deadline_ns = None;
                true
            }
            _ => false,
        }
    }
}

/// Supervision of one CAN card: silence (no frame for more than
/// [`CARD_SILENT_PERIODS`] expected periods) and the fault bits of its last frame.
#[derive(Debug, Clone)]
pub struct CardMonitor {
    timeout_ns: u64,
    since_ns: Option<u64>,
    last_ns: Option<u64>,
    fault: bool,
}

impl CardMonitor {
    /// A monitor for a card that sends a frame every `expected_period_ns`.
    pub fn new(expected_period_ns: u64) -> Self {
        Self {
            timeout_ns: expected_period_ns.saturating_mul(CARD_SILENT_PERIODS),
            since_ns: None,
            last_ns: None,
            fault: false,
        }
    }

    /// Notes a frame from the card at `now_ns`, with its fault or watchdog bits.
    pub fn seen(&mut self, now_ns: u64, fault: bool) {
        self.last_ns = Some(now_ns);
        self.fault = fault;
    }

    /// Notes the fault bits from another frame of the card (that does not prove it alive).
    pub fn set_fault(&mut self, fault: bool) {
        self.fault = fault;
    }

    /// True once the card has sent at least one frame.
    pub fn heard(&self) -> bool {
        self.last_ns.is_some()
    }

    /// True when nothing came from the card for longer than the timeout, counted from its
    /// last frame or, before the first, from the first call.
    pub fn silent(&mut self, now_ns: u64) -> bool {
        let since = *self.since_ns.get_or_insert(now_ns);
        let reference = self.last_ns.unwrap_or(since);
        now_ns.saturating_sub(reference) > self.timeout_ns
    }

    /// True when the card's last frame had a fault or watchdog bit set.
    pub fn fault(&self) -> bool {
        self.fault
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The gate as a layer uses it: check, then accept or count the rejection.
    fn gate(
        s: &mut CommandGate,
        now: u64,
        h: &Header,
        motion: bool,
        ready: bool,
    ) -> Result<(), Rejection> {
        let v = s.check(now, h, motion, ready);
        match v {
            Ok(()) => s.accept(h),
            Err(r) => s.reject(r),
        }
        v
    }

    const MS: u64 = 1_000_000;

    fn h(sender: u32, seq: u64, stamp: u64) -> Header {
        Header::new(sender, seq, stamp)
    }

    #[test]
    fn freshness() {
        assert_eq!(check_freshness(1000 * MS, 950 * MS, 100 * MS), Ok(()));
        assert_eq!(
            check_freshness(1000 * MS, 899 * MS, 100 * MS),
            Err(Rejection::Stale)
        );
        assert_eq!(check_freshness(1000 * MS, 1100 * MS, 100 * MS), Ok(()));
        assert_eq!(
            check_freshness(1000 * MS, 1101 * MS, 100 * MS),
            Err(Rejection::FromTheFuture)
        );
    }

    #[test]
    fn repeats_are_refused_per_sender_and_restarts_accepted() {
        let mut s = CommandGate::new(0.2, 0.1);
        let now = 10_000 * MS;
        assert!(gate(&mut s, now, &h(2, 5, now), true, true).is_ok());
        assert_eq!(
            gate(&mut s, now, &h(2, 5, now), true, true),
            Err(Rejection::Repeated)
        );
        assert!(
            gate(&mut s, now, &h(3, 5, now), true, true).is_ok(),
            "other sender"
        );
        assert!(
            gate(&mut s, now, &h(2, 1, now), true, true).is_ok(),
            "restarted sender"
        );
        assert_eq!(s.rejected(), 1);
        assert_eq!(s.last_cmd_seq(), 1);
    }

    #[test]
    fn seq_filter_forgets_the_oldest_sender() {
        let mut f = SeqFilter::default();
        for sender in 0..SEQ_SENDERS as u32 + 1 {
            f.accept(&h(sender, 7, 0));
        }
        assert!(!f.is_repeat(&h(0, 7, 0)), "sender 0 was forgotten");
        assert!(f.is_repeat(&h(SEQ_SENDERS as u32, 7, 0)));
        assert!(f.is_repeat(&h(1, 7, 0)));
    }

    #[test]
    fn watchdog_fires_once_from_the_stamp() {
        let mut s = CommandGate::new(0.2, 0.1);
        s.direct(1000 * MS, 990 * MS);
        assert!(!s.tick(1189 * MS));
        assert!(s.tick(1190 * MS));
        assert_eq!(s.mode(), Mode::Stopped);
        assert_eq!(s.flags(), status::WATCHDOG);
        assert!(!s.tick(1300 * MS));
        s.direct(1400 * MS, 1400 * MS);
        assert_eq!(s.flags(), 0);
    }

    #[test]
    fn estop_latches_until_reset_then_stopped() {
        let mut s = CommandGate::new(0.2, 0.1);
        let now = 10_000 * MS;
        s.estop();
        assert_eq!(
            gate(&mut s, now, &h(2, 1, now), true, true),
            Err(Rejection::EstopLatched)
        );
        s.stop();
        assert_eq!(s.mode(), Mode::Estop);
        assert!(
            gate(&mut s, now, &h(2, 2, now), false, true).is_ok(),
            "reset is not motion"
        );
        s.reset();
        assert_eq!((s.mode(), s.flags()), (Mode::Stopped, 0));
    }

    #[test]
    fn card_monitor_silence_and_fault() {
        let mut c = CardMonitor::new(5 * MS);
        assert!(!c.silent(100 * MS));
        assert!(!c.silent(115 * MS));
        assert!(c.silent(116 * MS), "never heard from, 16 ms after start");
        c.seen(117 * MS, false);
        assert!(!c.silent(130 * MS));
        assert!(c.silent(133 * MS));
        c.seen(134 * MS, true);
        assert!(c.fault());
    }
}
