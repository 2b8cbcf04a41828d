//! The MPC555 cards' own machinery: the command watchdog each card runs, the periodic
//! timers of the cards that send on their own, and the frame counters.
//!
//! Watchdog rule (DESIGN "Safety rules"): a card whose last command is older than
//! `safety.card_watchdog` switches its motors off and sets `WatchdogTripped`; the bit stays
//! set, and the motors off, until a command with `Enable = 1` arrives. A command with
//! `Enable = 0` switches the motors off without touching the bit. Before its first
//! command a card is unpowered and not tripped.

/// The command watchdog of one card.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Watchdog {
    timeout_ns: u64,
    last_cmd_ns: Option<u64>,
    tripped: bool,
    enabled: bool,
}

impl Watchdog {
    /// A watchdog that trips `timeout_ns` after the last command.
    pub fn new(timeout_ns: u64) -> Self {
        Self {
            timeout_ns,
            last_cmd_ns: None,
            tripped: false,
            enabled: false,
        }
    }

    /// A command arrived at `now_ns` with this `Enable` bit.
    pub fn command(&mut self, now_ns: u64, enable: bool) {
        self.last_cmd_ns = Some(now_ns);
        self.enabled = enable;
        if enable {
            self.tripped = false;
        }
    }

    /// Checks the deadline at `now_ns`; returns `true` when it trips now.
    pub fn check(&mut self, now_ns: u64) -> bool {
        match self.last_cmd_ns {
            Some(t) if !self.tripped && now_ns.saturating_sub(t) > self.timeout_ns => {
                self.tripped = true;
                self.enabled = false;
                true
            }
            _ => false,
        }
    }

    /// Whether the motors are powered.
    pub fn motors_on(&self) -> bool {
        self.enabled
    }

    /// Whether the watchdog has tripped (and no enabling command came since).
    pub fn tripped(&self) -> bool {
        self.tripped
    }
}

/// A card's periodic timer, on the plant's clock.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Timer {
    period_ns: u64,
    next_ns: u64,
}

impl Timer {
    /// A timer that first fires at `period_ns`, then every `period_ns` (≥ 1 ns).
    pub fn new(period_ns: u64) -> Self {
        let period_ns = period_ns.max(1);
        Self {
            period_ns,
            next_ns: period_ns,
        }
    }

    /// Whether the timer fired by `now_ns`; fires at most once per call, and deadlines
    /// missed by a long step are skipped (no burst of catch-up frames).
    pub fn due(&mut self, now_ns: u64) -> bool {
        if now_ns < self.next_ns {
            return false;
        }
        let missed = (now_ns - self.next_ns) / self.period_ns + 1;
        self.next_ns += missed * self.period_ns;
        true
    }

    /// The period (ns).
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }
}

/// What the cards received and sent, since start.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CardStats {
    /// Frames received from the bus.
    pub rx: u64,
    /// Frames sent on the bus.
    pub tx: u64,
    /// Commands accepted (BASE_CMD, ARM_A_CMD, ARM_B_CMD).
    pub commands: u64,
    /// Frames with an id of the map but a wrong length, a remote frame, or a signal value
    /// outside its DBC range: ignored.
    pub malformed: u64,
    /// Frames with an id the map does not have (or an extended id): ignored.
    pub unknown: u64,
    /// Valid frames of the map that no card takes (other cards' answers): ignored.
    pub ignored: u64,
    /// Commands whose rolling counter did not follow the previous one (accepted anyway).
    pub counter_errors: u64,
    /// Frames the bus refused to send, or that could not be encoded.
    pub tx_errors: u64,
    /// Receive errors reported by the bus.
    pub rx_errors: u64,
    /// Watchdog trips (all cards).
    pub watchdog_trips: u64,
}

/// Checks a 4-bit rolling counter against the previous one.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CounterCheck {
    last: Option<u8>,
}

impl CounterCheck {
    /// Records `counter`; `false` when it is not the successor of the previous one.
    pub fn accept(&mut self, counter: u8) -> bool {
        let ok = self.last.is_none_or(|l| (l + 1) & 0x0F == counter);
        self.last = Some(counter);
        ok
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn watchdog_trips_and_recovers_only_with_enable() {
        let mut w = Watchdog::new(50 * MS);
        assert!(!w.motors_on() && !w.tripped() && !w.check(10_000 * MS));
        w.command(0, true);
        assert!(w.motors_on());
        assert!(!w.check(50 * MS));
        assert!(w.check(50 * MS + 1));
        assert!(!w.motors_on() && w.tripped());
        assert!(!w.check(60 * MS), "trips once");
        w.command(70 * MS, false);
        assert!(w.tripped() && !w.motors_on());
        w.command(71 * MS, true);
        assert!(!w.tripped() && w.motors_on());
    }

    #[test]
    fn timer_fires_on_its_period_without_bursts() {
        let mut t = Timer::new(4 * MS);
        assert!(!t.due(3 * MS));
        assert!(t.due(4 * MS));
        assert!(!t.due(5 * MS));
        assert!(t.due(21 * MS), "one frame for a long step");
        assert!(!t.due(23 * MS));
        assert!(t.due(24 * MS));
    }

    #[test]
    fn counter_check() {
        let mut c = CounterCheck::default();
        assert!(c.accept(14) && c.accept(15) && c.accept(0));
        assert!(!c.accept(0) && c.accept(1) && !c.accept(3));
    }
}
