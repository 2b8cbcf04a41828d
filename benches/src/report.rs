//! What every bench does with its figures: a table a person reads on stdout, the same
//! figures as JSON in `target/bench-results/<bench>.json`, and where to find that folder.

use rt_core::stats::Percentiles;
use serde_json::{Value, json};
use std::fmt::{self, Write as _};
use std::path::{Path, PathBuf};

/// The folder the results go to: `$CARGO_TARGET_DIR/bench-results`, else the `target/`
/// the running bench binary was built in, else `<workspace>/target/bench-results`.
pub fn results_dir() -> PathBuf {
    target_dir().join("bench-results")
}

/// The cargo target folder the bench runs from (see [`results_dir`]).
pub fn target_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("CARGO_TARGET_DIR") {
        let dir = PathBuf::from(dir);
        if dir.is_absolute() {
            return dir;
        }
        return workspace_root().join(dir);
    }
    // A bench runs as target/<profile>/deps/<name>-<hash>.
    if let Ok(exe) = std::env::current_exe() {
        let deps = exe.parent();
        if deps.and_then(Path::file_name).is_some_and(|n| n == "deps")
            && let Some(t) = deps.and_then(Path::parent).and_then(Path::parent)
        {
            return t.to_path_buf();
        }
    }
    workspace_root().join("target")
}

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap_or(Path::new("."))
        .to_path_buf()
}

/// Path of a result file `<results_dir>/<name>` (the folder is created).
pub fn result_path(name: &str) -> PathBuf {
    let dir = results_dir();
    if let Err(e) = std::fs::create_dir_all(&dir) {
        eprintln!("warning: cannot create {}: {e}", dir.display());
    }
    dir.join(name)
}

/// Writes `value` as pretty JSON to `<results_dir>/<bench>.json`; returns the path.
pub fn write_json(bench: &str, value: &Value) -> std::io::Result<PathBuf> {
    let path = result_path(&format!("{bench}.json"));
    let text = serde_json::to_string_pretty(value).map_err(std::io::Error::other)?;
    std::fs::write(&path, text + "\n")?;
    Ok(path)
}

/// `{min, p50, p99, p999, max}` in ns.
pub fn percentiles_json(p: &Percentiles) -> Value {
    json!({ "min": p.min, "p50": p.p50, "p99": p.p99, "p999": p.p999, "max": p.max })
}

/// Describes the machine: CPU model, CPUs online, kernel, for the JSON and the README.
pub fn machine() -> Value {
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_owned())
        })
        .unwrap_or_else(|| "unknown".into());
    let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease")
        .map(|s| s.trim().to_owned())
        .unwrap_or_else(|_| "unknown".into());
    let preempt_rt = std::fs::read_to_string("/sys/kernel/realtime")
        .map(|s| s.trim() == "1")
        .unwrap_or(false);
    let cpus = online_cpus();
    json!({ "cpu_model": model, "cpus": cpus, "kernel": kernel, "preempt_rt": preempt_rt })
}

/// What else on this machine may disturb a measurement: other processes' realtime
/// (SCHED_FIFO/RR) threads, and a load average above 0.5 per CPU. Kernel threads
/// (migration, watchdogs, interrupt threads) are not counted. One line each, for the
/// report and the JSON; empty when the machine looks quiet.
pub fn disturbances() -> Vec<String> {
    let mut out = Vec::new();
    let me = std::process::id().to_string();
    let cpus = online_cpus();
    if let Ok(l) = std::fs::read_to_string("/proc/loadavg") {
        let one: f64 = l
            .split_whitespace()
            .next()
            .and_then(|v| v.parse().ok())
            .unwrap_or(0.0);
        if one > 0.5 * cpus as f64 {
            out.push(format!(
                "load average {one:.2} on {cpus} CPUs: other work is running (a build, tests)"
            ));
        }
    }
    let Ok(procs) = std::fs::read_dir("/proc") else {
        return out;
    };
    for p in procs.flatten() {
        let pid = p.file_name().to_string_lossy().into_owned();
        if !pid.bytes().all(|b| b.is_ascii_digit()) || pid == me {
            continue;
        }
        let Ok(tasks) = std::fs::read_dir(p.path().join("task")) else {
            continue;
        };
        for t in tasks.flatten() {
            let Ok(stat) = std::fs::read_to_string(t.path().join("stat")) else {
                continue;
            };
            // `pid (comm) state ppid ...`: the fields after the comm's closing parenthesis.
            let Some((head, rest)) = stat.rsplit_once(')') else {
                continue;
            };
            let comm = head.split_once('(').map_or("", |(_, c)| c);
            let f: Vec<&str> = rest.split_whitespace().collect();
            // After the comm: state is field 3, ppid 4, processor 39, rt_priority 40,
            // policy 41 (1-based in proc(5)), so index = field - 3.
            let (Some(ppid), Some(cpu), Some(prio), Some(policy)) =
                (f.get(1), f.get(36), f.get(37), f.get(38))
            else {
                continue;
            };
            let kernel_thread = *ppid == "2" || pid == "2";
            if !kernel_thread && (*policy == "1" || *policy == "2") {
                out.push(format!(
                    "another realtime thread: pid {pid} `{comm}`, {} priority {prio}, last on CPU {cpu}",
                    if *policy == "1" { "SCHED_FIFO" } else { "SCHED_RR" }
                ));
            }
        }
    }
    out
}

/// CPUs online (not the calling thread's affinity, which pinning narrows).
pub fn online_cpus() -> usize {
    // SAFETY: sysconf has no memory-safety preconditions.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    usize::try_from(n).unwrap_or(1).max(1)
}

/// Prints the disturbances (if any) as a warning block; returns them.
pub fn warn_disturbances() -> Vec<String> {
    let d = disturbances();
    if !d.is_empty() {
        eprintln!("WARNING: this machine is not quiet, the figures will show it:");
        for line in &d {
            eprintln!("  - {line}");
        }
    }
    d
}

/// The disturbances seen at the start (`before`) and now, without repeats.
pub fn disturbances_since(mut before: Vec<String>) -> Vec<String> {
    for d in disturbances() {
        if !before.contains(&d) {
            before.push(d);
        }
    }
    before
}

/// ns shown as µs with enough digits: `0.75`, `23.4`, `6012`.
pub struct Us(pub u64);

impl fmt::Display for Us {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let us = self.0 as f64 / 1000.0;
        let text = if us < 10.0 {
            format!("{us:.2}")
        } else if us < 1000.0 {
            format!("{us:.1}")
        } else {
            format!("{us:.0}")
        };
        f.pad(&text)
    }
}

/// `a / b` as text (`1.07×`), `-` when `b` is 0.
pub fn ratio(a: u64, b: u64) -> String {
    if b == 0 {
        "-".into()
    } else {
        format!("{:.2}×", a as f64 / b as f64)
    }
}

/// `a / b`, `None` when `b` is 0 (for the JSON).
pub fn ratio_value(a: u64, b: u64) -> Option<f64> {
    (b != 0).then(|| a as f64 / b as f64)
}

/// A plain text table: a header row, rows of cells, columns padded to their widest cell
/// (the first column left-aligned, the others right-aligned).
#[derive(Debug, Default)]
pub struct Table {
    rows: Vec<Vec<String>>,
}

impl Table {
    /// A table with the given column titles.
    pub fn new<S: ToString>(header: &[S]) -> Self {
        Self {
            rows: vec![header.iter().map(ToString::to_string).collect()],
        }
    }

    /// Adds a row.
    pub fn row<S: ToString>(&mut self, cells: &[S]) {
        self.rows
            .push(cells.iter().map(ToString::to_string).collect());
    }
}

impl fmt::Display for Table {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let cols = self.rows.iter().map(Vec::len).max().unwrap_or(0);
        let width: Vec<usize> = (0..cols)
            .map(|c| {
                self.rows
                    .iter()
                    .filter_map(|r| r.get(c))
                    .map(|s| s.chars().count())
                    .max()
                    .unwrap_or(0)
            })
            .collect();
        for (i, row) in self.rows.iter().enumerate() {
            let mut line = String::new();
            for (c, cell) in row.iter().enumerate() {
                if c == 0 {
                    let _ = write!(line, "{cell:<w$}", w = width[c]);
                } else {
                    let _ = write!(line, "  {cell:>w$}", w = width[c]);
                }
            }
            writeln!(f, "{}", line.trim_end())?;
            if i == 0 {
                let total = width.iter().sum::<usize>() + 2 * cols.saturating_sub(1);
                writeln!(f, "{}", "-".repeat(total))?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn micros_and_ratios() {
        assert_eq!(Us(750).to_string(), "0.75");
        assert_eq!(Us(23_449).to_string(), "23.4");
        assert_eq!(Us(6_012_345).to_string(), "6012");
        assert_eq!(ratio(110, 100), "1.10×");
        assert_eq!(ratio(1, 0), "-");
        assert_eq!(ratio_value(3, 2), Some(1.5));
    }

    #[test]
    fn table_pads_columns() {
        let mut t = Table::new(&["case", "p50"]);
        t.row(&["a", "1.00"]);
        t.row(&["longer", "10.0"]);
        let s = t.to_string();
        let lines: Vec<&str> = s.lines().collect();
        assert_eq!(lines[0], "case     p50");
        assert_eq!(lines[1], "------------");
        assert_eq!(lines[2], "a       1.00");
        assert_eq!(lines[3], "longer  10.0");
    }
}
