//! What cyclictest does that a plain `clock_nanosleep` loop does not, one setting at a
//! time: an empty body stepped by `rt_core::cycle::run_cycle`, first on a plain thread,
//! then adding timer slack 1 ns, SCHED_FIFO, CPU pinning, `mlockall` with a pre-faulted
//! stack, and `/dev/cpu_dma_latency` held at 0 (everything `prepare_realtime` does, and
//! what cyclictest does by default with `-m -p`), each for the same duration.
//!
//! The steps and cyclictest take turns in one-second slices, so that whatever else the
//! machine does (a build, the host) falls on all of them alike.

use crate::cyclictest::{self, Params};
use rt_core::cycle::{RtSettings, now_ns, prepare_realtime, run_cycle};
use rt_core::stats::{AtomicHistogram, CycleStats, HistogramSnapshot};
use std::sync::atomic::AtomicBool;
use std::time::Duration;

/// One step of the ablation: its name and what it measured.
#[derive(Debug)]
pub struct Step {
    /// What the loop had.
    pub name: &'static str,
    /// Wake-up latency (ns).
    pub wakeup: HistogramSnapshot,
    /// Settings the OS refused.
    pub refused: Vec<String>,
}

/// The cumulative steps: (name, timer slack 1 ns, FIFO, pin, mlockall + pre-fault, DMA).
const STEPS: [(&str, bool, bool, bool, bool, bool); 6] = [
    (
        "plain clock_nanosleep loop (SCHED_OTHER)",
        false,
        false,
        false,
        false,
        false,
    ),
    ("+ timer slack 1 ns", true, false, false, false, false),
    ("+ SCHED_FIFO", true, true, false, false, false),
    ("+ pinned to the CPU", true, true, true, false, false),
    (
        "+ mlockall, stack pre-faulted",
        true,
        true,
        true,
        true,
        false,
    ),
    (
        "+ /dev/cpu_dma_latency = 0 (all of prepare_realtime)",
        true,
        true,
        true,
        true,
        true,
    ),
];

/// Runs one step for `duration`, recording into `stats`; returns what was refused.
fn run_step(
    step: (&'static str, bool, bool, bool, bool, bool),
    period_ns: u64,
    priority: u8,
    cpu: Option<usize>,
    duration: Duration,
    stats: &std::sync::Arc<CycleStats>,
) -> Vec<String> {
    let (_, slack, fifo, pin, lock, dma) = step;
    let stats = std::sync::Arc::clone(stats);
    let handle = std::thread::Builder::new()
        .name("ablation".into())
        .stack_size(rt_core::cycle::RT_STACK_BYTES)
        .spawn(move || {
            let s = RtSettings {
                priority: fifo.then_some(priority),
                cpu: if pin { cpu } else { None },
                lock_memory: lock,
                prefault_stack_bytes: if lock { 256 << 10 } else { 0 },
                hold_dma_latency: dma,
                max_cycles: Some(duration.as_nanos() as u64 / period_ns),
                ..RtSettings::new(period_ns)
            };
            // prepare_realtime always sets the timer slack: the plain step skips it.
            let grant = slack.then(|| prepare_realtime(&s));
            let stop = AtomicBool::new(false);
            let mut body = |now: u64| {
                std::hint::black_box(now_ns() - now);
            };
            run_cycle(&s, &mut body, &stats, &stop);
            if lock {
                // mlockall is for the whole process and stays: undo it for the next steps.
                // SAFETY: munlockall has no memory-safety preconditions.
                unsafe {
                    libc::munlockall();
                }
            }
            grant
                .map(|g| g.refused.iter().map(ToString::to_string).collect())
                .unwrap_or_default()
        });
    match handle.map(|h| h.join()) {
        Ok(Ok(refused)) => refused,
        _ => vec!["the step's thread failed".into()],
    }
}

/// Runs every step and cyclictest in turns, `slices` one-second rounds, at `period_ns`;
/// FIFO `priority`, `cpu`. Returns the steps and cyclictest's merged histogram (`None`
/// when it is missing or fails).
pub fn run(
    period_ns: u64,
    priority: u8,
    cpu: Option<usize>,
    slices: u64,
) -> (Vec<Step>, Option<HistogramSnapshot>) {
    let stats: Vec<std::sync::Arc<CycleStats>> = STEPS
        .iter()
        .map(|_| std::sync::Arc::new(CycleStats::new()))
        .collect();
    let mut refused: Vec<Vec<String>> = vec![Vec::new(); STEPS.len()];
    let reference = AtomicHistogram::new();
    let mut ct_ok = cyclictest::available();
    if !ct_ok {
        eprintln!("{}", cyclictest::INSTALL_HINT);
    }
    let params = Params {
        priority,
        period_us: period_ns / 1000,
        duration_s: 1,
        cpu,
        histogram_us: (20 * period_ns / 1000).max(20_000),
    };
    for _ in 0..slices.max(1) {
        for (i, step) in STEPS.iter().enumerate() {
            let r = run_step(
                *step,
                period_ns,
                priority,
                cpu,
                Duration::from_secs(1),
                &stats[i],
            );
            if refused[i].is_empty() {
                refused[i] = r;
            }
        }
        if ct_ok && let Err(e) = cyclictest::run_into(&params, &reference) {
            eprintln!("no cyclictest figures: {e}");
            ct_ok = false;
        }
    }
    let steps = STEPS
        .iter()
        .zip(stats)
        .zip(refused)
        .map(|((step, stats), refused)| Step {
            name: step.0,
            wakeup: stats.wakeup().snapshot(),
            refused,
        })
        .collect();
    (steps, ct_ok.then(|| reference.snapshot()))
}
