//! Counters an operative layer shares with the thread that publishes its `AgentStatus`:
//! atomics the cycle stores into once per step (relaxed), read about once a second.

use rt_core::frames::AgentStatus;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering::Relaxed};

/// Health counters of one layer, shared by `Arc` between the RT cycle and a reader.
#[derive(Debug, Default)]
pub struct LayerCounters {
    /// Commands rejected since start.
    pub rejected: AtomicU64,
    /// CAN frames received since start (all of them, including malformed ones).
    pub can_rx: AtomicU64,
    /// CAN frames sent since start.
    pub can_tx: AtomicU64,
    /// CAN frames dropped: unknown id, wrong length, encode or send failures, receive errors.
    pub can_errors: AtomicU64,
    /// Cycles stepped since start.
    pub steps: AtomicU64,
    /// Operating mode (`frames::mode` code).
    pub mode: AtomicU32,
    /// Status bits (`frames::status`) of the last cycle.
    pub flags: AtomicU32,
    /// Why the last refused command was refused (a `Detail` code, 0 if none yet).
    pub last_rejection: AtomicU32,
}

/// The same counters as plain numbers, kept by the cycle and mirrored into
/// [`LayerCounters`] at the end of each step.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CounterValues {
    /// Commands rejected since start.
    pub rejected: u64,
    /// CAN frames received since start.
    pub can_rx: u64,
    /// CAN frames sent since start.
    pub can_tx: u64,
    /// CAN frames dropped or failed.
    pub can_errors: u64,
    /// Cycles stepped since start.
    pub steps: u64,
    /// Operating mode.
    pub mode: u32,
    /// Status bits.
    pub flags: u32,
    /// Why the last refused command was refused (a `Detail` code, 0 if none yet).
    pub last_rejection: u32,
}

impl LayerCounters {
    /// Stores `v` (relaxed stores, no allocation, no lock).
    #[inline]
    pub fn store(&self, v: &CounterValues) {
        self.rejected.store(v.rejected, Relaxed);
        self.can_rx.store(v.can_rx, Relaxed);
        self.can_tx.store(v.can_tx, Relaxed);
        self.can_errors.store(v.can_errors, Relaxed);
        self.steps.store(v.steps, Relaxed);
        self.mode.store(v.mode, Relaxed);
        self.flags.store(v.flags, Relaxed);
        self.last_rejection.store(v.last_rejection, Relaxed);
    }

    /// Reads every counter.
    pub fn load(&self) -> CounterValues {
        CounterValues {
            rejected: self.rejected.load(Relaxed),
            can_rx: self.can_rx.load(Relaxed),
            can_tx: self.can_tx.load(Relaxed),
            can_errors: self.can_errors.load(Relaxed),
            steps: self.steps.load(Relaxed),
            mode: self.mode.load(Relaxed),
            flags: self.flags.load(Relaxed),
            last_rejection: self.last_rejection.load(Relaxed),
        }
    }

    /// Writes the layer fields of an [`AgentStatus`]: `rejected`, `can_rx`, `can_tx`,
    /// `can_errors`, `mode`, `last_rejection` (the loop fields come from
    /// `CycleStats::snapshot`).
    pub fn fill_status(&self, status: &mut AgentStatus) {
        let v = self.load();
        status.rejected = v.rejected;
        status.can_rx = v.can_rx;
        status.can_tx = v.can_tx;
        status.can_errors = v.can_errors;
        status.mode = v.mode;
        status.last_rejection = v.last_rejection;
    }
}
