//! The `harness` binary: lockstep recording, controller replay of both layers (twice, byte
//! for byte), and a clear error for a bad world file.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_harness"))
}

fn run(args: &[&str]) -> Output {
    let out = bin().args(args).output().expect("the binary runs");
    assert!(
        out.status.success(),
        "harness {args:?} failed:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn dir(test: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("harness-cli-{test}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn record_then_replay_twice_gives_the_same_bytes() {
    let d = dir("replay");
    let trace = d.join("lockstep.log");
    run(&[
        "lockstep",
        "--world",
        "corridor_box",
        "--seed",
        "5",
        "--duration-s",
        "1.5",
        "--arm",
        "10,10,20,0,0,-10",
        "--record",
        s(&trace),
    ]);
    let text = std::fs::read_to_string(&trace).unwrap();
    assert!(
        text.lines().count() > 1000 && text.starts_with("(1700000000.000000) can0 "),
        "{}",
        &text[..80]
    );

    let replay = |args: &[&str], out: &Path| {
        let mut a: Vec<&str> = args.to_vec();
        a.extend(["--trace", s(&trace), "--out", s(out)]);
        run(&a);
        std::fs::read(out).unwrap()
    };
    let base = [
        "replay",
        "--role",
        "base",
        "--target",
        "2,-0.5,-30",
        "--world",
        "corridor_box",
    ];
    let (a, b) = (
        replay(&base, &d.join("b1.log")),
        replay(&base, &d.join("b2.log")),
    );
    assert!(a.len() > 1000 && a == b, "base controller replay differs");
    let arm = [
        "replay",
        "--role",
        "arm",
        "--target",
        "-10,20,30,0,10,0",
        "--target-at-ms",
        "50",
    ];
    let (a, b) = (
        replay(&arm, &d.join("a1.log")),
        replay(&arm, &d.join("a2.log")),
    );
    assert!(a.len() > 1000 && a == b, "arm controller replay differs");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_bad_world_is_reported_not_panicked() {
    let d = dir("errors");
    let world = d.join("w.toml");
    std::fs::write(
        &world,
        "name = \"w\"\nstart = [0, 0, 0]\nfloor = \"wood\"\n",
    )
    .unwrap();
    let out = bin()
        .args(["lockstep", "--world", s(&world), "--duration-s", "0.1"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("w.toml") && err.contains("`floor`"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&d);
}
