//! Helpers of the criterion micro-benchmarks: hand criterion only the arguments it knows,
//! and collect its estimates into a table and `target/bench-results/<bench>.json`.

use crate::args::criterion_args;
use crate::report::{self, Table};
use serde_json::{Map, Value, json};
use std::path::{Path, PathBuf};
use std::time::SystemTime;

/// Where criterion keeps its data (`<target>/criterion`, as criterion itself would choose).
pub fn criterion_dir() -> PathBuf {
    std::env::var_os("CRITERION_HOME")
        .map(PathBuf::from)
        .unwrap_or_else(|| report::target_dir().join("criterion"))
}

/// When this process was given arguments criterion does not know (options of the other
/// benches, passed to all by `cargo bench -p benches -- ...`), re-executes it with only
/// criterion's own; otherwise returns.
pub fn keep_only_criterion_args() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let kept = criterion_args(&args);
    if kept == args {
        return;
    }
    let Ok(exe) = std::env::current_exe() else {
        return;
    };
    use std::os::unix::process::CommandExt;
    let err = std::process::Command::new(exe).args(&kept).exec();
    eprintln!("warning: cannot re-execute with criterion's arguments only: {err}");
}

/// One estimate read back from criterion.
#[derive(Debug, Clone, Copy)]
pub struct Estimate {
    /// Mean time per iteration (ns).
    pub mean_ns: f64,
    /// Lower bound of the mean's confidence interval (ns).
    pub mean_low_ns: f64,
    /// Upper bound of the mean's confidence interval (ns).
    pub mean_high_ns: f64,
    /// Median time per iteration (ns).
    pub median_ns: f64,
}

/// Reads `<dir>/<group>/<function>/new/estimates.json` if it was written at or after
/// `since` (so a part left out of this run by a filter is not reported from an old run).
pub fn read_estimate(
    dir: &Path,
    group: &str,
    function: &str,
    since: SystemTime,
) -> Option<Estimate> {
    let path = dir
        .join(group)
        .join(function)
        .join("new")
        .join("estimates.json");
    if std::fs::metadata(&path).ok()?.modified().ok()? < since {
        return None;
    }
    let v: Value = serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()?;
    let num = |p: &str| v.pointer(p).and_then(Value::as_f64);
    Some(Estimate {
        mean_ns: num("/mean/point_estimate")?,
        mean_low_ns: num("/mean/confidence_interval/lower_bound")?,
        mean_high_ns: num("/mean/confidence_interval/upper_bound")?,
        median_ns: num("/median/point_estimate")?,
    })
}

fn ns(v: f64) -> String {
    if v < 100.0 {
        format!("{v:.2}")
    } else if v < 10_000.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.0}")
    }
}

/// Prints the estimates of `ids` ((group, function, what)) as a table and writes them to
/// `target/bench-results/<bench>.json` under `parts.<group>/<function>`; only estimates
/// written since `since` (the start of this run) are reported.
pub fn summarize(bench: &str, ids: &[(&str, &str, &str)], since: SystemTime) {
    let dir = criterion_dir();
    let mut t = Table::new(&["part", "what", "mean ns", "95% CI ns", "median ns"]);
    let mut parts = Map::new();
    for &(group, function, what) in ids {
        let Some(e) = read_estimate(&dir, group, function, since) else {
            continue;
        };
        let key = format!("{group}/{function}");
        t.row(&[
            key.clone(),
            what.to_owned(),
            ns(e.mean_ns),
            format!("{} – {}", ns(e.mean_low_ns), ns(e.mean_high_ns)),
            ns(e.median_ns),
        ]);
        parts.insert(
            key,
            json!({
                "what": what,
                "mean_ns": e.mean_ns,
                "mean_ci95_ns": [e.mean_low_ns, e.mean_high_ns],
                "median_ns": e.median_ns,
            }),
        );
    }
    if parts.is_empty() {
        return;
    }
    println!("\n{bench}: time per call\n{t}");
    let value = json!({ "bench": bench, "machine": report::machine(), "parts": parts });
    match report::write_json(bench, &value) {
        Ok(p) => println!("JSON: {}", p.display()),
        Err(e) => eprintln!("cannot write {bench}.json: {e}"),
    }
}
