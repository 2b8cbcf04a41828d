//! cyclictest (rt-tests), the field's yardstick for wake-up latency: run it with the same
//! period, priority, CPU and duration as our loops, and read its histogram so that its
//! p99 and p99.9 can be compared with ours (its summary only gives min, avg and max).

use rt_core::stats::{AtomicHistogram, HistogramSnapshot};
use std::process::Command;

/// How to get cyclictest when it is missing.
pub const INSTALL_HINT: &str = "cyclictest not found: install it with `apt-get install rt-tests`";

/// What one cyclictest run measured.
#[derive(Debug)]
pub struct Cyclictest {
    /// The command line that ran.
    pub command: String,
    /// Its latencies (ns; cyclictest measures whole µs). Samples past the histogram's
    /// range are recorded at the range's end, except one at the reported maximum.
    pub hist: HistogramSnapshot,
    /// Minimum it reported (ns).
    pub min_ns: u64,
    /// Average it reported (ns).
    pub avg_ns: u64,
    /// Maximum it reported (ns).
    pub max_ns: u64,
    /// Samples beyond the histogram's range.
    pub overflows: u64,
}

/// Why cyclictest gave no figures.
#[derive(Debug, thiserror::Error)]
pub enum CyclictestError {
    /// The binary is not installed.
    #[error("{INSTALL_HINT}")]
    Missing,
    /// It ran but failed, or printed nothing we could read.
    #[error("cyclictest failed: {0}")]
    Failed(String),
}

/// What to run cyclictest with.
#[derive(Debug, Clone, Copy)]
pub struct Params {
    /// SCHED_FIFO priority (`-p`).
    pub priority: u8,
    /// Period in µs (`-i`).
    pub period_us: u64,
    /// Duration in seconds (`-D`).
    pub duration_s: u64,
    /// CPU to pin the measuring thread to (`-a`).
    pub cpu: Option<usize>,
    /// Histogram range in µs (`-h`).
    pub histogram_us: u64,
}

/// The arguments: `-m -p P -i I -D D -q -t 1 -h H [-a CPU]`.
pub fn args(p: &Params) -> Vec<String> {
    let mut a: Vec<String> = vec![
        "-m".into(),
        "-p".into(),
        p.priority.to_string(),
        "-i".into(),
        p.period_us.to_string(),
        "-D".into(),
        p.duration_s.to_string(),
        "-q".into(),
        "-t".into(),
        "1".into(),
        "-h".into(),
        p.histogram_us.to_string(),
    ];
    if let Some(cpu) = p.cpu {
        a.push("-a".into());
        a.push(cpu.to_string());
    }
    a
}

/// Whether `cyclictest` is on the PATH.
pub fn available() -> bool {
    Command::new("cyclictest").arg("--help").output().is_ok()
}

/// Runs cyclictest and reads its histogram.
pub fn run(p: &Params) -> Result<Cyclictest, CyclictestError> {
    run_into(p, &AtomicHistogram::new())
}

/// Runs cyclictest, adding its latencies to `hist` (several short runs can be merged this
/// way); the returned histogram is all of `hist`.
pub fn run_into(p: &Params, hist: &AtomicHistogram) -> Result<Cyclictest, CyclictestError> {
    let a = args(p);
    let command = format!("cyclictest {}", a.join(" "));
    let out = match Command::new("cyclictest").args(&a).output() {
        Ok(o) => o,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Err(CyclictestError::Missing),
        Err(e) => return Err(CyclictestError::Failed(e.to_string())),
    };
    let stdout = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        let stderr = String::from_utf8_lossy(&out.stderr);
        return Err(CyclictestError::Failed(format!(
            "{command}: {}: {}",
            out.status,
            stderr.trim()
        )));
    }
    parse_into(&stdout, p.histogram_us, command, hist)
}

fn summary_value(text: &str, key: &str) -> Option<u64> {
    text.lines()
        .find_map(|l| l.strip_prefix(key))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
}

/// Reads the output of `cyclictest -q -t 1 -h N`: `NNNNNN CCCCCC` lines (µs, count), then
/// `# Min Latencies:`, `# Avg Latencies:`, `# Max Latencies:`, `# Histogram Overflows:`.
pub fn parse(
    stdout: &str,
    histogram_us: u64,
    command: String,
) -> Result<Cyclictest, CyclictestError> {
    parse_into(stdout, histogram_us, command, &AtomicHistogram::new())
}

/// [`parse`], adding the latencies to `hist`.
pub fn parse_into(
    stdout: &str,
    histogram_us: u64,
    command: String,
    hist: &AtomicHistogram,
) -> Result<Cyclictest, CyclictestError> {
    let mut lines = 0;
    for line in stdout.lines().filter(|l| !l.starts_with('#')) {
        let mut f = line.split_whitespace();
        let (Some(us), Some(count)) = (f.next(), f.next()) else {
            continue;
        };
        let (Ok(us), Ok(count)) = (us.parse::<u64>(), count.parse::<u64>()) else {
            continue;
        };
        lines += 1;
        for _ in 0..count {
            hist.record(us * 1000);
        }
    }
    let min = summary_value(stdout, "# Min Latencies:");
    let avg = summary_value(stdout, "# Avg Latencies:");
    let max = summary_value(stdout, "# Max Latencies:");
    let overflows = summary_value(stdout, "# Histogram Overflows:").unwrap_or(0);
    let (Some(min), Some(avg), Some(max)) = (min, avg, max) else {
        return Err(CyclictestError::Failed(format!(
            "{command}: no summary in its output ({lines} histogram lines)"
        )));
    };
    if overflows > 0 {
        for _ in 1..overflows {
            hist.record(histogram_us * 1000);
        }
        hist.record(max * 1000);
    }
    Ok(Cyclictest {
        command,
        hist: hist.snapshot(),
        min_ns: min * 1000,
        avg_ns: avg * 1000,
        max_ns: max * 1000,
        overflows,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const OUT: &str = "\
# /dev/cpu_dma_latency set to 0us
# Histogram
000000 000000
000001 000000
000002 000090
000003 000009
000004 000000
# Total: 000000099
# Min Latencies: 00002
# Avg Latencies: 00002
# Max Latencies: 06012
# Histogram Overflows: 00001
# Histogram Overflow at cycle number:
# Thread 0: 00042
";

    #[test]
    fn reads_histogram_and_summary() {
        let c = parse(OUT, 5, "cyclictest".into()).unwrap();
        assert_eq!(c.hist.len(), 100);
        assert_eq!((c.min_ns, c.avg_ns, c.max_ns), (2_000, 2_000, 6_012_000));
        assert_eq!(c.overflows, 1);
        let p = c.hist.percentiles();
        // Percentiles are the histogram's bucket tops: at most 1/128 above the value.
        let near = |got: u64, want: u64| (want..=want + want / 128).contains(&got);
        assert_eq!(p.min, 2_000);
        assert!(near(p.p50, 2_000), "{p:?}");
        assert!(near(p.p99, 3_000), "{p:?}");
        assert_eq!(p.max, 6_012_000);
    }

    #[test]
    fn no_summary_is_an_error() {
        assert!(parse("000001 000010\n", 5, "c".into()).is_err());
    }

    #[test]
    fn arguments_match_the_loop() {
        let a = args(&Params {
            priority: 80,
            period_us: 1000,
            duration_s: 10,
            cpu: Some(1),
            histogram_us: 20_000,
        });
        assert_eq!(a.join(" "), "-m -p 80 -i 1000 -D 10 -q -t 1 -h 20000 -a 1");
    }
}
