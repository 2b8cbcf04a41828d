//! Timing statistics of an RT loop: fixed-memory, lock-free histograms that the loop
//! records into and another thread (the status publisher) reads.
//!
//! [`AtomicHistogram`] is log-linear like an HDR histogram: values below 128 ns have a bucket
//! each, and every power of two above is split into 128 equal buckets, so a bucket is never
//! wider than 1/128 (0.78 %) of its lower bound. The range is 0 ns to 2³⁴ ns (17.2 s); larger
//! values land in the last bucket (their exact maximum is still kept). The counts are a fixed
//! array of `AtomicU64`, allocated once by [`AtomicHistogram::new`]; [`AtomicHistogram::record`]
//! is a handful of relaxed atomic operations and never allocates, locks or makes a syscall.
//!
//! [`CycleStats`] is what one loop records (wake-up latency, compute time, cycles, overruns),
//! shared by `Arc` between the loop and its publisher; [`LoopStatsSnapshot`] is what the
//! publisher reads from it and puts into [`AgentStatus`].

use crate::frames::AgentStatus;
use std::fmt;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering::Relaxed};

/// Bits of linear resolution inside each power of two.
const SUB_BITS: u32 = 7;
/// Buckets per power of two (and the number of exact buckets below `SUB`).
const SUB: usize = 1 << SUB_BITS;
/// Highest most-significant-bit position that has buckets of its own (2³³ ns ≈ 8.6 s);
/// the top bucket of that octave also takes everything above 2³⁴ − 1 ns.
const MAX_MSB: u32 = 33;
/// Number of buckets of an [`AtomicHistogram`].
pub const HISTOGRAM_BUCKETS: usize = SUB + (MAX_MSB - SUB_BITS + 1) as usize * SUB;
/// Largest value with a bucket of its own (2³⁴ − 1 ns ≈ 17.2 s); larger ones are clamped
/// into the last bucket.
pub const HISTOGRAM_MAX_TRACKABLE_NS: u64 = (1 << (MAX_MSB + 1)) - 1;
const _: () = assert!(
    HISTOGRAM_MAX_TRACKABLE_NS > 10_000_000_000,
    "range must reach 10 s"
);

/// Index of the bucket that holds `v`.
#[inline]
fn bucket_index(v: u64) -> usize {
    if v < SUB as u64 {
        return v as usize;
    }
    let msb = 63 - v.leading_zeros();
    if msb > MAX_MSB {
        return HISTOGRAM_BUCKETS - 1;
    }
    let shift = msb - SUB_BITS;
    let sub = (v >> shift) as usize - SUB;
    SUB + shift as usize * SUB + sub
}

/// Lowest value that falls into bucket `i`.
fn bucket_low(i: usize) -> u64 {
    if i < SUB {
        return i as u64;
    }
    let shift = (i - SUB) / SUB;
    let sub = (i - SUB) % SUB;
    ((SUB + sub) as u64) << shift
}

/// Highest value that falls into bucket `i` (the last bucket takes everything above).
fn bucket_high(i: usize) -> u64 {
    if i == HISTOGRAM_BUCKETS - 1 {
        return u64::MAX;
    }
    if i < SUB {
        return i as u64;
    }
    let shift = (i - SUB) / SUB;
    bucket_low(i) + (1u64 << shift) - 1
}

/// A log-linear histogram of durations in ns whose counters are atomics: one thread records,
/// any other thread reads, nobody locks.
///
/// Memory is fixed at construction ([`HISTOGRAM_BUCKETS`] counters, 28 KiB).
pub struct AtomicHistogram {
    counts: Box<[AtomicU64]>,
    total: AtomicU64,
    sum: AtomicU64,
    min: AtomicU64,
    max: AtomicU64,
}

impl AtomicHistogram {
    /// An empty histogram; this is its only allocation.
    pub fn new() -> Self {
        Self {
            counts: (0..HISTOGRAM_BUCKETS).map(|_| AtomicU64::new(0)).collect(),
            total: AtomicU64::new(0),
            sum: AtomicU64::new(0),
            min: AtomicU64::new(u64::MAX),
            max: AtomicU64::new(0),
        }
    }

    /// Records one value (ns). No allocation, lock or syscall: relaxed `fetch_add`s, and
    /// min/max updated only when the value is a new extreme (wait-free for a single writer).
    #[inline]
    pub fn record(&self, value_ns: u64) {
        self.counts[bucket_index(value_ns)].fetch_add(1, Relaxed);
        if value_ns < self.min.load(Relaxed) {
            self.min.fetch_min(value_ns, Relaxed);
        }
        if value_ns > self.max.load(Relaxed) {
            self.max.fetch_max(value_ns, Relaxed);
        }
        self.sum.fetch_add(value_ns, Relaxed);
        self.total.fetch_add(1, Relaxed);
    }

    /// Number of values recorded since construction or the last [`reset`](Self::reset).
    pub fn len(&self) -> u64 {
        self.total.load(Relaxed)
    }

    /// True when nothing has been recorded.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Clears every counter. Not atomic as a whole: values recorded during the reset may
    /// be partly kept.
    pub fn reset(&self) {
        for c in self.counts.iter() {
            c.store(0, Relaxed);
        }
        self.total.store(0, Relaxed);
        self.sum.store(0, Relaxed);
        self.min.store(u64::MAX, Relaxed);
        self.max.store(0, Relaxed);
    }

    /// Copies the counters (allocates; for the reading thread, takes a few µs). Taken while
    /// another thread records, it may miss the values in flight, never more.
    pub fn snapshot(&self) -> HistogramSnapshot {
        let counts: Box<[u64]> = self.counts.iter().map(|c| c.load(Relaxed)).collect();
        let total = counts.iter().sum();
        let (min, max) = if total == 0 {
            (0, 0)
        } else {
            // A racing writer may have bumped its bucket but not yet min/max: widen them to
            // the buckets so that they always bracket the percentiles.
            let first = counts.iter().position(|&c| c > 0).unwrap_or(0);
            let last = counts.iter().rposition(|&c| c > 0).unwrap_or(0);
            let min = self.min.load(Relaxed).min(bucket_high(first));
            let max = self.max.load(Relaxed).max(bucket_low(last));
            (min, max)
        };
        HistogramSnapshot {
            counts,
            total,
            sum: self.sum.load(Relaxed),
            min,
            max,
        }
    }
}

impl Default for AtomicHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl fmt::Debug for AtomicHistogram {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("AtomicHistogram")
            .field("len", &self.len())
            .field("min", &self.min.load(Relaxed))
            .field("max", &self.max.load(Relaxed))
            .finish_non_exhaustive()
    }
}

/// One non-empty bucket of a histogram: the values `low_ns..=high_ns` were seen `count` times.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Bucket {
    /// Lowest value of the bucket (ns).
    pub low_ns: u64,
    /// Highest value of the bucket (ns); `u64::MAX` for the last (overflow) bucket.
    pub high_ns: u64,
    /// Values recorded in it.
    pub count: u64,
}

impl Bucket {
    /// A representative value (ns): the middle of the bucket (its low end for the overflow
    /// bucket).
    pub fn value_ns(&self) -> u64 {
        if self.high_ns == u64::MAX {
            self.low_ns
        } else {
            self.low_ns + (self.high_ns - self.low_ns) / 2
        }
    }
}

/// A copy of an [`AtomicHistogram`]'s counters, to compute percentiles from.
#[derive(Debug, Clone)]
pub struct HistogramSnapshot {
    counts: Box<[u64]>,
    total: u64,
    sum: u64,
    min: u64,
    max: u64,
}

impl HistogramSnapshot {
    /// Number of values in the snapshot.
    pub fn len(&self) -> u64 {
        self.total
    }

    /// True when the snapshot holds no value.
    pub fn is_empty(&self) -> bool {
        self.total == 0
    }

    /// Smallest value recorded (ns), 0 when empty.
    pub fn min(&self) -> u64 {
        self.min
    }

    /// Largest value recorded (ns), exact even beyond the histogram's range; 0 when empty.
    pub fn max(&self) -> u64 {
        self.max
    }

    /// Mean of the values (ns), 0 when empty.
    pub fn mean(&self) -> f64 {
        if self.total == 0 {
            0.0
        } else {
            self.sum as f64 / self.total as f64
        }
    }

    /// The value at quantile `q` (0..=1, clamped) in ns: the highest value of the bucket that
    /// holds the ⌈q·n⌉-th smallest sample, clamped to [min, max]. So it is never below the
    /// true quantile and at most 1/128 above it. 0 when empty.
    pub fn value_at_quantile(&self, q: f64) -> u64 {
        if self.total == 0 {
            return 0;
        }
        let q = if q.is_nan() { 1.0 } else { q.clamp(0.0, 1.0) };
        let rank = ((q * self.total as f64).ceil() as u64).clamp(1, self.total);
        let mut seen = 0u64;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                return bucket_high(i).clamp(self.min, self.max);
            }
        }
        self.max
    }

    /// Min, p50, p99, p99.9 and max.
    pub fn percentiles(&self) -> Percentiles {
        Percentiles {
            min: self.min,
            p50: self.value_at_quantile(0.50),
            p99: self.value_at_quantile(0.99),
            p999: self.value_at_quantile(0.999),
            max: self.max,
        }
    }

    /// The non-empty buckets in increasing order of value, e.g. to draw the histogram.
    pub fn buckets(&self) -> impl Iterator<Item = Bucket> + '_ {
        self.counts
            .iter()
            .enumerate()
            .filter(|&(_, &c)| c > 0)
            .map(|(i, &count)| Bucket {
                low_ns: bucket_low(i),
                high_ns: bucket_high(i),
                count,
            })
    }
}

/// Summary of a distribution of durations, all in ns.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Percentiles {
    /// Smallest value.
    pub min: u64,
    /// Median.
    pub p50: u64,
    /// 99th percentile.
    pub p99: u64,
    /// 99.9th percentile.
    pub p999: u64,
    /// Largest value.
    pub max: u64,
}

/// What an RT loop records, shared by `Arc` with the thread that publishes it.
///
/// The loop calls [`record_cycle`](Self::record_cycle) and [`add_overruns`](Self::add_overruns);
/// the publisher calls [`snapshot`](Self::snapshot).
#[derive(Debug, Default)]
pub struct CycleStats {
    wakeup: AtomicHistogram,
    compute: AtomicHistogram,
    cycles: AtomicU64,
    overruns: AtomicU64,
    over_budget: AtomicU64,
    budget_ns: AtomicU64,
    period_ns: AtomicU64,
    realtime: AtomicBool,
    last_wake_ns: AtomicU64,
    stalls: AtomicU64,
    last_stall_ns: AtomicU64,
    stall_end_ns: AtomicU64,
}

/// A gap between two cycles longer than this many periods is a stall: counted, published
/// in the status (`AgentStatus::stalls`) and logged by the status publisher.
pub const STALL_PERIODS: u64 = 10;

impl CycleStats {
    /// Empty statistics (allocates the two histograms).
    pub fn new() -> Self {
        Self::default()
    }

    /// Records one cycle: its wake-up latency (actual wake − deadline) and the duration of
    /// its body, both in ns. Allocation-, lock- and syscall-free.
    #[inline]
    pub fn record_cycle(&self, wakeup_ns: u64, compute_ns: u64) {
        self.wakeup.record(wakeup_ns);
        self.compute.record(compute_ns);
        self.cycles.fetch_add(1, Relaxed);
        let budget = self.budget_ns.load(Relaxed);
        if budget > 0 && compute_ns > budget {
            self.over_budget.fetch_add(1, Relaxed);
        }
    }

    /// Sets the compute budget of one cycle (ns; 0: none): a cycle whose body takes longer
    /// is counted in [`over_budget`](Self::over_budget), apart from the overruns.
    pub fn set_budget_ns(&self, budget_ns: u64) {
        self.budget_ns.store(budget_ns, Relaxed);
    }

    /// The compute budget of one cycle (ns; 0: none).
    pub fn budget_ns(&self) -> u64 {
        self.budget_ns.load(Relaxed)
    }

    /// Cycles whose body took longer than the budget, since start or the last reset.
    pub fn over_budget(&self) -> u64 {
        self.over_budget.load(Relaxed)
    }

    /// Notes the wake-up time of a cycle; a gap since the previous one of more than
    /// [`STALL_PERIODS`] periods is counted as a stall. Allocation-, lock- and syscall-free.
    #[inline]
    pub fn record_wake(&self, wake_ns: u64) {
        let prev = self.last_wake_ns.swap(wake_ns, Relaxed);
        let period = self.period_ns.load(Relaxed);
        let gap = wake_ns.saturating_sub(prev);
        if prev != 0 && period > 0 && gap > STALL_PERIODS * period {
            self.last_stall_ns.store(gap, Relaxed);
            self.stall_end_ns.store(wake_ns, Relaxed);
            self.stalls.fetch_add(1, Relaxed);
        }
    }

    /// Stalls counted since start: (count, last gap in ns, stamp of the cycle that ended it).
    pub fn stalls(&self) -> (u64, u64, u64) {
        (
            self.stalls.load(Relaxed),
            self.last_stall_ns.load(Relaxed),
            self.stall_end_ns.load(Relaxed),
        )
    }

    /// The gap since the last cycle at `now_ns` when it is a stall going on now (more than
    /// [`STALL_PERIODS`] periods), else `None`.
    pub fn stalled_now(&self, now_ns: u64) -> Option<u64> {
        let (last, period) = (
            self.last_wake_ns.load(Relaxed),
            self.period_ns.load(Relaxed),
        );
        let gap = now_ns.saturating_sub(last);
        (last != 0 && period > 0 && gap > STALL_PERIODS * period).then_some(gap)
    }

    /// Counts `n` missed deadlines.
    #[inline]
    pub fn add_overruns(&self, n: u64) {
        self.overruns.fetch_add(n, Relaxed);
    }

    /// Wake-up latency histogram (actual wake − deadline).
    pub fn wakeup(&self) -> &AtomicHistogram {
        &self.wakeup
    }

    /// Compute-time histogram (duration of the cycle body).
    pub fn compute(&self) -> &AtomicHistogram {
        &self.compute
    }

    /// Cycles run since start or the last [`reset`](Self::reset).
    pub fn cycles(&self) -> u64 {
        self.cycles.load(Relaxed)
    }

    /// Deadlines missed since start or the last [`reset`](Self::reset).
    pub fn overruns(&self) -> u64 {
        self.overruns.load(Relaxed)
    }

    /// Notes the loop's period (set by the cycle when it starts).
    pub fn set_period_ns(&self, period_ns: u64) {
        self.period_ns.store(period_ns, Relaxed);
    }

    /// The loop's period (ns), 0 before the loop started.
    pub fn period_ns(&self) -> u64 {
        self.period_ns.load(Relaxed)
    }

    /// Notes whether the loop thread got its realtime settings (see `cycle::RtGrant`).
    pub fn set_realtime(&self, realtime: bool) {
        self.realtime.store(realtime, Relaxed);
    }

    /// Whether the loop thread got its realtime settings.
    pub fn realtime(&self) -> bool {
        self.realtime.load(Relaxed)
    }

    /// Clears histograms and counters (period and realtime flag stay). Not atomic as a
    /// whole when the loop is running.
    pub fn reset(&self) {
        self.wakeup.reset();
        self.compute.reset();
        self.cycles.store(0, Relaxed);
        self.overruns.store(0, Relaxed);
        self.over_budget.store(0, Relaxed);
    }

    /// Reads everything (allocates; for the publishing thread).
    pub fn snapshot(&self) -> LoopStatsSnapshot {
        let wakeup = self.wakeup.snapshot();
        let compute = self.compute.snapshot();
        LoopStatsSnapshot {
            period_ns: self.period_ns(),
            realtime: self.realtime(),
            cycles: self.cycles(),
            overruns: self.overruns(),
            budget_ns: self.budget_ns(),
            over_budget: self.over_budget(),
            wakeup: wakeup.percentiles(),
            compute: compute.percentiles(),
            samples: wakeup.len(),
            stalls: self.stalls.load(Relaxed),
            last_stall_ns: self.last_stall_ns.load(Relaxed),
            stall_end_ns: self.stall_end_ns.load(Relaxed),
            stalled_ns: self.stalled_now(crate::cycle::now_ns()).unwrap_or(0),
        }
    }
}

/// The statistics of a loop at one moment, as published.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LoopStatsSnapshot {
    /// Loop period (ns), 0 before the loop started.
    pub period_ns: u64,
    /// Whether the loop thread got its realtime settings.
    pub realtime: bool,
    /// Cycles run.
    pub cycles: u64,
    /// Deadlines missed.
    pub overruns: u64,
    /// The compute budget of one cycle (ns; 0: none).
    pub budget_ns: u64,
    /// Cycles whose body took longer than the budget.
    pub over_budget: u64,
    /// Wake-up latency (actual wake − deadline), ns.
    pub wakeup: Percentiles,
    /// Compute time of the cycle body, ns.
    pub compute: Percentiles,
    /// Samples in the histograms.
    pub samples: u64,
    /// Stalls since start (gaps of more than [`STALL_PERIODS`] periods).
    pub stalls: u64,
    /// The last stall's gap (ns).
    pub last_stall_ns: u64,
    /// When the last stall ended (ns, CLOCK_MONOTONIC; 0: none).
    pub stall_end_ns: u64,
    /// The gap of a stall going on at the snapshot (ns; 0: none).
    pub stalled_ns: u64,
}

impl LoopStatsSnapshot {
    /// Wake-up latency as [`AgentStatus::wakeup_ns`] wants it: min, p50, p99, p99.9, max.
    pub fn wakeup_ns(&self) -> [u64; 5] {
        let w = &self.wakeup;
        [w.min, w.p50, w.p99, w.p999, w.max]
    }

    /// Compute time as [`AgentStatus::compute_ns`] wants it: p50, p99, max.
    pub fn compute_ns(&self) -> [u64; 3] {
        let c = &self.compute;
        [c.p50, c.p99, c.max]
    }

    /// Writes the loop fields of an [`AgentStatus`]: `period_ns`, `cycles`, `overruns`,
    /// `wakeup_ns`, `compute_ns` and `realtime`. The other fields are left alone.
    pub fn fill_status(&self, status: &mut AgentStatus) {
        status.period_ns = self.period_ns;
        status.cycles = self.cycles;
        status.overruns = self.overruns;
        status.budget_ns = self.budget_ns;
        status.over_budget = self.over_budget;
        status.wakeup_ns = self.wakeup_ns();
        status.compute_ns = self.compute_ns();
        status.realtime = u32::from(self.realtime);
        status.stalls = self.stalls;
        status.stall_end_ns = self.stall_end_ns;
        status.stalled = u32::from(self.stalled_ns > 0);
        status.last_stall_ns = if self.stalled_ns > 0 {
            self.stalled_ns
        } else {
            self.last_stall_ns
        };
    }
}

/// Writes ns as µs with one decimal, rounded.
struct Micros(u64);

impl fmt::Display for Micros {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let tenths = self.0.saturating_add(50) / 100;
        write!(f, "{}.{}", tenths / 10, tenths % 10)
    }
}

impl fmt::Display for LoopStatsSnapshot {
    /// One line, e.g. `5000 cycles, 0 overruns, wake-up µs min/p50/p99/p99.9/max
    /// 1.2/20.3/70.1/120.0/6000.0, compute µs p50/p99/max 3.4/5.6/8.9`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let w = &self.wakeup;
        let c = &self.compute;
        write!(
            f,
            "{} cycles, {} overruns, wake-up µs min/p50/p99/p99.9/max {}/{}/{}/{}/{}, \
             compute µs p50/p99/max {}/{}/{}",
            self.cycles,
            self.overruns,
            Micros(w.min),
            Micros(w.p50),
            Micros(w.p99),
            Micros(w.p999),
            Micros(w.max),
            Micros(c.p50),
            Micros(c.p99),
            Micros(c.max),
        )?;
        if self.budget_ns > 0 {
            write!(
                f,
                ", {} over the {} µs budget",
                self.over_budget,
                Micros(self.budget_ns)
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    /// True when `reported` is the bucket-precision answer for the exact value `exact`.
    fn within_precision(reported: u64, exact: u64) -> bool {
        reported >= exact && reported - exact <= exact / SUB as u64
    }

    #[test]
    fn buckets_tile_the_range_with_bounded_width() {
        assert_eq!(bucket_low(0), 0);
        for i in 0..HISTOGRAM_BUCKETS - 1 {
            let (lo, hi) = (bucket_low(i), bucket_high(i));
            assert!(lo <= hi);
            assert_eq!(hi + 1, bucket_low(i + 1), "gap after bucket {i}");
            assert_eq!(bucket_index(lo), i);
            assert_eq!(bucket_index(hi), i);
            // Width relative to the lower bound: at most 1/128 (exact below 128 ns).
            assert!((hi - lo) * SUB as u64 <= lo.max(1), "bucket {i} too wide");
        }
        assert_eq!(
            bucket_index(HISTOGRAM_MAX_TRACKABLE_NS),
            HISTOGRAM_BUCKETS - 1
        );
        assert_eq!(bucket_index(u64::MAX), HISTOGRAM_BUCKETS - 1);
    }

    #[test]
    fn small_values_are_exact() {
        let h = AtomicHistogram::new();
        for v in 1..=100 {
            h.record(v);
        }
        let s = h.snapshot();
        assert_eq!(s.len(), 100);
        assert_eq!(s.value_at_quantile(0.5), 50);
        assert_eq!(s.value_at_quantile(0.99), 99);
        assert_eq!(s.value_at_quantile(1.0), 100);
        assert_eq!(s.value_at_quantile(0.0), 1);
        assert_eq!(s.mean(), 50.5);
    }

    #[test]
    fn uniform_distribution_within_bucket_precision() {
        let h = AtomicHistogram::new();
        for v in 1..=1_000_000u64 {
            h.record(v);
        }
        let p = h.snapshot().percentiles();
        assert_eq!(p.min, 1);
        assert_eq!(p.max, 1_000_000);
        assert!(within_precision(p.p50, 500_000), "p50 {}", p.p50);
        assert!(within_precision(p.p99, 990_000), "p99 {}", p.p99);
        assert!(within_precision(p.p999, 999_000), "p99.9 {}", p.p999);
    }

    #[test]
    fn geometric_distribution_within_bucket_precision() {
        // 1 µs .. 1 s, log-spaced: quantile q is at 10^(3 + 6q) ns.
        let h = AtomicHistogram::new();
        let n = 100_000u64;
        let value = |k: u64| 10f64.powf(3.0 + 6.0 * k as f64 / n as f64) as u64;
        for k in 1..=n {
            h.record(value(k));
        }
        let s = h.snapshot();
        for q in [0.5, 0.9, 0.99, 0.999] {
            let exact = value((q * n as f64).ceil() as u64);
            let got = s.value_at_quantile(q);
            assert!(within_precision(got, exact), "q {q}: {got} vs {exact}");
        }
    }

    #[test]
    fn bimodal_tail_is_seen() {
        let h = AtomicHistogram::new();
        for _ in 0..990 {
            h.record(20_000);
        }
        for _ in 0..10 {
            h.record(6_000_000);
        }
        let p = h.snapshot().percentiles();
        assert!(within_precision(p.p50, 20_000));
        assert!(within_precision(p.p99, 20_000));
        assert!(within_precision(p.p999, 6_000_000));
        assert_eq!(p.max, 6_000_000);
        let buckets: Vec<Bucket> = h.snapshot().buckets().collect();
        assert_eq!(buckets.len(), 2);
        assert_eq!(buckets[0].count, 990);
        assert!(buckets[0].low_ns <= 20_000 && 20_000 <= buckets[0].high_ns);
        assert!(within_precision(buckets[1].value_ns(), 6_000_000));
    }

    #[test]
    fn values_beyond_range_keep_their_max() {
        let h = AtomicHistogram::new();
        h.record(100);
        h.record(60_000_000_000);
        let s = h.snapshot();
        assert_eq!(s.max(), 60_000_000_000);
        assert_eq!(s.value_at_quantile(1.0), 60_000_000_000);
        assert_eq!(s.buckets().last().map(|b| b.high_ns), Some(u64::MAX));
    }

    #[test]
    fn empty_and_reset() {
        let h = AtomicHistogram::new();
        assert!(h.is_empty());
        assert_eq!(h.snapshot().percentiles(), Percentiles::default());
        h.record(5);
        h.reset();
        assert!(h.is_empty());
        let s = h.snapshot();
        assert_eq!((s.len(), s.min(), s.max()), (0, 0, 0));
        assert_eq!(s.buckets().count(), 0);
    }

    #[test]
    fn concurrent_record_and_read() {
        const N: u64 = 2_000_000;
        let h = Arc::new(AtomicHistogram::new());
        let writer = {
            let h = Arc::clone(&h);
            std::thread::spawn(move || {
                for i in 0..N {
                    h.record(1_000 + i % 50_000);
                }
            })
        };
        let mut last = 0;
        let mut reads = 0;
        while !writer.is_finished() || reads == 0 {
            let s = h.snapshot();
            assert!(s.len() >= last, "count went backwards");
            last = s.len();
            if !s.is_empty() {
                let p = s.percentiles();
                assert!(1_000 <= p.min && p.min <= p.p50, "{p:?}");
                assert!(
                    p.p50 <= p.p99 && p.p99 <= p.p999 && p.p999 <= p.max,
                    "{p:?}"
                );
                assert!(p.max < 51_000, "{p:?}");
            }
            reads += 1;
        }
        writer.join().unwrap();
        let s = h.snapshot();
        assert_eq!(s.len(), N);
        assert_eq!(h.len(), N);
        assert_eq!((s.min(), s.max()), (1_000, 50_999));
        assert!(within_precision(s.value_at_quantile(0.5), 25_999));
    }

    #[test]
    fn cycle_stats_snapshot_fills_agent_status() {
        let stats = CycleStats::new();
        stats.set_period_ns(1_000_000);
        stats.set_realtime(true);
        for i in 1..=1000u64 {
            stats.record_cycle(10_000 + i, 2_000 + i);
        }
        stats.add_overruns(3);
        let snap = stats.snapshot();
        assert_eq!(snap.cycles, 1000);
        assert_eq!(snap.overruns, 3);
        assert_eq!(snap.samples, 1000);
        assert_eq!(snap.wakeup.min, 10_001);
        assert_eq!(snap.compute.max, 3_000);

        let mut status = AgentStatus {
            rejected: 7,
            ..Default::default()
        };
        snap.fill_status(&mut status);
        assert_eq!(status.period_ns, 1_000_000);
        assert_eq!(status.cycles, 1000);
        assert_eq!(status.overruns, 3);
        assert_eq!(status.wakeup_ns, snap.wakeup_ns());
        assert_eq!(status.wakeup_ns[0], 10_001);
        assert_eq!(status.wakeup_ns[4], 11_000);
        assert_eq!(
            status.compute_ns,
            [snap.compute.p50, snap.compute.p99, 3_000]
        );
        assert_eq!(status.realtime, 1);
        assert_eq!(status.rejected, 7);

        stats.reset();
        let snap = stats.snapshot();
        assert_eq!((snap.cycles, snap.overruns, snap.samples), (0, 0, 0));
        assert_eq!(snap.period_ns, 1_000_000);
    }

    #[test]
    fn display_is_one_line_in_micros() {
        let snap = LoopStatsSnapshot {
            period_ns: 1_000_000,
            realtime: true,
            cycles: 5000,
            overruns: 1,
            budget_ns: 0,
            over_budget: 0,
            wakeup: Percentiles {
                min: 1_240,
                p50: 20_300,
                p99: 70_060,
                p999: 120_000,
                max: 6_000_049,
            },
            compute: Percentiles {
                min: 0,
                p50: 3_400,
                p99: 5_650,
                p999: 8_000,
                max: 8_949,
            },
            samples: 5000,
            ..LoopStatsSnapshot::default()
        };
        assert_eq!(
            snap.to_string(),
            "5000 cycles, 1 overruns, wake-up µs min/p50/p99/p99.9/max \
             1.2/20.3/70.1/120.0/6000.0, compute µs p50/p99/max 3.4/5.7/8.9"
        );
        let with_budget = LoopStatsSnapshot {
            budget_ns: 250_000,
            over_budget: 3,
            ..snap
        };
        assert!(
            with_budget
                .to_string()
                .ends_with(", 3 over the 250.0 µs budget"),
            "{with_budget}"
        );
    }

    #[test]
    fn cycles_over_the_budget_are_counted_apart() {
        let s = CycleStats::new();
        s.record_cycle(1_000, 400_000);
        assert_eq!(s.over_budget(), 0, "no budget, nothing counted");
        s.set_budget_ns(250_000);
        s.record_cycle(1_000, 250_000);
        s.record_cycle(1_000, 250_001);
        s.record_cycle(1_000, 3_000_000);
        assert_eq!((s.over_budget(), s.overruns()), (2, 0));
        let snap = s.snapshot();
        assert_eq!((snap.budget_ns, snap.over_budget), (250_000, 2));
        s.reset();
        assert_eq!(s.over_budget(), 0);
    }
}
