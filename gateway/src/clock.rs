//! Time across two PCs: the clock offset and the one-way delay of the link, estimated from
//! heartbeat round trips with the four NTP stamps, over a sliding window.
//!
//! One exchange: t1 our send, t2 the peer's receive, t3 the peer's send (the peer's clock),
//! t4 our receive. Round trip `(t4 − t1) − (t3 − t2)`, one-way delay half of it, offset
//! (peer − local) `((t2 − t1) + (t3 − t4)) / 2`. The offset comes from the exchange with
//! the shortest round trip in the window (the least queued, NTP's clock filter); the delay
//! is reported as the median and 99th percentile of the window. Symmetric delay is assumed,
//! as NTP does: an asymmetric link shifts the offset by half the asymmetry.

use std::collections::VecDeque;
use thiserror::Error;

/// Why an exchange was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum BadExchange {
    /// The stamps run backwards (t4 < t1, t3 < t2) or the round trip is negative.
    #[error("stamps out of order: t1 {t1} t2 {t2} t3 {t3} t4 {t4}")]
    OutOfOrder {
        /// Our send.
        t1: u64,
        /// Peer's receive.
        t2: u64,
        /// Peer's send.
        t3: u64,
        /// Our receive.
        t4: u64,
    },
}

#[derive(Debug, Clone, Copy)]
struct Exchange {
    at_ns: u64,
    offset_ns: i64,
    rtt_ns: u64,
}

/// The estimator over a window of exchanges.
#[derive(Debug, Clone)]
pub struct ClockEstimator {
    window_ns: u64,
    exchanges: VecDeque<Exchange>,
    scratch: Vec<u64>,
}

/// What the estimator says now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Estimate {
    /// Peer clock minus local clock (ns).
    pub offset_ns: i64,
    /// One-way delay, median over the window (ns).
    pub delay_p50_ns: u64,
    /// One-way delay, 99th percentile over the window (ns).
    pub delay_p99_ns: u64,
    /// Exchanges in the window.
    pub samples: u32,
}

impl ClockEstimator {
    /// An estimator keeping the exchanges of the last `window_ns`.
    pub fn new(window_ns: u64) -> Self {
        Self {
            window_ns,
            exchanges: VecDeque::new(),
            scratch: Vec::new(),
        }
    }

    /// Adds one exchange (t1, t4 local clock; t2, t3 peer clock) and forgets those older
    /// than the window (by t4).
    pub fn add(&mut self, t1: u64, t2: u64, t3: u64, t4: u64) -> Result<(), BadExchange> {
        let bad = BadExchange::OutOfOrder { t1, t2, t3, t4 };
        if t4 < t1 || t3 < t2 {
            return Err(bad);
        }
        let (t1, t2, t3, t4) = (t1 as i128, t2 as i128, t3 as i128, t4 as i128);
        let rtt = (t4 - t1) - (t3 - t2);
        if rtt < 0 {
            return Err(bad);
        }
        let offset = ((t2 - t1) + (t3 - t4)) / 2;
        let offset_ns = offset.clamp(i64::MIN as i128, i64::MAX as i128) as i64;
        self.exchanges.push_back(Exchange {
            at_ns: t4 as u64,
            offset_ns,
            rtt_ns: rtt.min(u64::MAX as i128) as u64,
        });
        self.expire(t4 as u64);
        Ok(())
    }

    /// Forgets exchanges older than the window at `now_ns`.
    pub fn expire(&mut self, now_ns: u64) {
        while let Some(e) = self.exchanges.front() {
            if now_ns.saturating_sub(e.at_ns) > self.window_ns {
                self.exchanges.pop_front();
            } else {
                break;
            }
        }
    }

    /// The current estimate; `None` before the first exchange (or after the window emptied).
    pub fn estimate(&mut self) -> Option<Estimate> {
        let best = self.exchanges.iter().min_by_key(|e| e.rtt_ns)?;
        let offset_ns = best.offset_ns;
        self.scratch.clear();
        self.scratch
            .extend(self.exchanges.iter().map(|e| e.rtt_ns / 2));
        self.scratch.sort_unstable();
        let n = self.scratch.len();
        let rank = |p: f64| -> u64 {
            // Nearest rank: the smallest value with at least p of the samples at or below it.
            let k = ((p * n as f64).ceil() as usize).clamp(1, n);
            self.scratch[k - 1]
        };
        Some(Estimate {
            offset_ns,
            delay_p50_ns: rank(0.5),
            delay_p99_ns: rank(0.99),
            samples: n as u32,
        })
    }

    /// The newest offset estimate (ns), if any.
    pub fn offset_ns(&self) -> Option<i64> {
        self.exchanges
            .iter()
            .min_by_key(|e| e.rtt_ns)
            .map(|e| e.offset_ns)
    }
}

/// A peer-clock time in the local clock, given offset = peer − local; saturates at 0.
pub fn to_local(peer_ns: u64, offset_ns: i64) -> u64 {
    let v = peer_ns as i128 - offset_ns as i128;
    v.clamp(0, u64::MAX as i128) as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    /// Simulates exchanges with a peer whose clock reads local + `offset`, with one-way
    /// delays `d_out` and `d_back` and the peer holding the heartbeat `hold` before replying.
    fn exchange(
        est: &mut ClockEstimator,
        t1: u64,
        offset: i64,
        d_out: u64,
        d_back: u64,
        hold: u64,
    ) {
        let t2 = (t1 + d_out) as i64 + offset;
        let t3 = t2 + hold as i64;
        let t4 = t1 + d_out + hold + d_back;
        est.add(t1, t2 as u64, t3 as u64, t4).unwrap();
    }

    #[test]
    fn offset_and_delay_of_a_symmetric_link() {
        let mut est = ClockEstimator::new(5_000 * MS);
        let offset = 3_600_000 * MS as i64 + 12_345; // an hour and a bit ahead
        for k in 0..100u64 {
            // Delay 20 ms plus a jitter of 0..=2 ms; the peer holds it up to 20 ms.
            let j = (k * 7 % 3) * MS;
            exchange(
                &mut est,
                1_000 * MS + k * 20 * MS,
                offset,
                20 * MS + j,
                20 * MS + j,
                (k % 5) * 4 * MS,
            );
        }
        let e = est.estimate().unwrap();
        assert_eq!(e.samples, 100);
        assert!(
            (e.offset_ns - offset).abs() < 1_000,
            "offset {} vs {offset}",
            e.offset_ns
        );
        assert!(
            e.delay_p50_ns >= 20 * MS && e.delay_p50_ns <= 22 * MS,
            "{e:?}"
        );
        assert_eq!(e.delay_p99_ns, 22 * MS);
        // A peer time maps back to local.
        assert_eq!(to_local(5 * MS + offset as u64, offset), 5 * MS);
    }

    #[test]
    fn negative_offset_and_asymmetry_shift_by_half() {
        let mut est = ClockEstimator::new(5_000 * MS);
        exchange(
            &mut est,
            10_000 * MS,
            -7_000 * MS as i64,
            4 * MS,
            2 * MS,
            MS,
        );
        let e = est.estimate().unwrap();
        // Out 4 ms, back 2 ms: one-way 3 ms, offset off by (4 − 2) / 2 = 1 ms.
        assert_eq!(e.delay_p50_ns, 3 * MS);
        assert_eq!(e.offset_ns, -7_000 * MS as i64 + MS as i64);
    }

    #[test]
    fn the_window_forgets_and_bad_stamps_are_refused() {
        let mut est = ClockEstimator::new(1_000 * MS);
        exchange(&mut est, 0, 0, 50 * MS, 50 * MS, 0);
        exchange(&mut est, 2_000 * MS, 0, MS, MS, 0);
        assert_eq!(est.estimate().unwrap().samples, 1, "the old exchange stays");
        assert_eq!(est.estimate().unwrap().delay_p50_ns, MS);
        est.expire(10_000 * MS);
        assert_eq!(est.estimate(), None);
        assert!(est.add(10, 5, 4, 20).is_err(), "t3 < t2");
        assert!(est.add(10, 5, 6, 9).is_err(), "t4 < t1");
        assert!(est.add(10, 0, 100, 20).is_err(), "negative round trip");
        assert_eq!(to_local(5, 10), 0, "saturates");
    }
}
