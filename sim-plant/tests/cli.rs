//! The `sim-plant` binary: clear errors, not panics, for a bad trace line and a bad world
//! file. (Recording and replay byte for byte: `harness/tests/cli.rs` and
//! `harness/tests/replay.rs`.)

use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_sim-plant"))
}

fn dir(test: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sim-plant-cli-{test}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn bad_trace_line_and_bad_world_are_reported_not_panicked() {
    let d = dir("errors");
    let trace = d.join("bad.log");
    std::fs::write(
        &trace,
        "(1700000000.000000) can0 110#E803E8030100\n(1700000000.005000) can0 110#ZZ\n",
    )
    .unwrap();
    let out = bin()
        .args(["replay", "--trace", s(&trace), "--out", s(&d.join("o.log"))])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("line 2") && err.contains("bad.log"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");

    let world = d.join("w.toml");
    std::fs::write(
        &world,
        "name = \"w\"\nstart = [0, 0, 0]\nfloor = \"wood\"\n",
    )
    .unwrap();
    let out = bin()
        .args([
            "replay",
            "--world",
            s(&world),
            "--trace",
            s(&trace),
            "--out",
            s(&d.join("o.log")),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("w.toml") && err.contains("`floor`"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&d);
}
