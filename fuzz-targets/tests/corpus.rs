//! The fuzz targets on stable Rust: every input of the checked-in corpus
//! (`fuzz/corpus/<target>/`, what the coverage-guided runs kept) through its target, then a
//! bounded random run per target (proptest: random bytes, and corpus inputs with random
//! byte edits), a few seconds in all. `cargo fuzz run <target>` is the long run (README).

use std::path::{Path, PathBuf};

use fuzz_targets::{TARGETS, Target};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};

fn corpus_dir(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../fuzz/corpus")
        .join(name)
}

fn corpus(name: &str) -> Vec<(PathBuf, Vec<u8>)> {
    let dir = corpus_dir(name);
    let mut out: Vec<_> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.expect("a corpus entry").path())
        .filter(|p| p.is_file())
        .map(|p| {
            let b = std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            (p, b)
        })
        .collect();
    out.sort();
    out
}

fn target(name: &str) -> Target {
    TARGETS
        .iter()
        .find(|(n, _)| *n == name)
        .unwrap_or_else(|| panic!("no target {name}"))
        .1
}

#[test]
fn every_target_has_a_corpus_and_a_cargo_fuzz_binary() {
    let fuzz = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz");
    let manifest = std::fs::read_to_string(fuzz.join("Cargo.toml")).expect("fuzz/Cargo.toml");
    for (name, _) in TARGETS {
        assert!(
            !corpus(name).is_empty(),
            "fuzz/corpus/{name} is empty: run the fuzzer and commit its corpus"
        );
        assert!(
            fuzz.join("fuzz_targets")
                .join(format!("{name}.rs"))
                .is_file(),
            "fuzz/fuzz_targets/{name}.rs is missing"
        );
        assert!(
            manifest.contains(&format!("name = \"{name}\"")),
            "fuzz/Cargo.toml has no [[bin]] {name}"
        );
    }
}

/// Replays the corpus, then `cases` random inputs: half fresh random bytes, half corpus
/// inputs with a few random byte edits (overwrite, insert, delete, truncate).
fn run(name: &str, cases: u32, max_len: usize) {
    let f = target(name);
    let inputs = corpus(name);
    for (path, bytes) in &inputs {
        let r = std::panic::catch_unwind(|| f(bytes));
        assert!(r.is_ok(), "{name}: {} fails (a regression)", path.display());
    }
    let seeds: Vec<Vec<u8>> = inputs.into_iter().map(|(_, b)| b).collect();
    let n_seeds = seeds.len();
    assert!(n_seeds > 0, "fuzz/corpus/{name} is empty");
    let edit = (any::<u8>(), any::<prop::sample::Index>(), any::<u8>());
    let strategy = prop_oneof![
        prop::collection::vec(any::<u8>(), 0..max_len),
        (0..n_seeds, prop::collection::vec(edit, 1..8)).prop_map(move |(i, edits)| {
            let mut b = seeds[i].clone();
            for (op, at, v) in edits {
                let k = if b.is_empty() { 0 } else { at.index(b.len()) };
                match op % 4 {
                    0 if !b.is_empty() => b[k] = v,
                    1 => b.insert(k, v),
                    2 if !b.is_empty() => {
                        b.remove(k);
                    }
                    3 => b.truncate(k),
                    _ => b.push(v),
                }
            }
            b
        }),
    ];
    let mut runner = TestRunner::new(Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    });
    runner
        .run(&strategy, |b| {
            f(&b);
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{name}: {e}"));
}

#[test]
fn can_frame() {
    run("can_frame", 20_000, 32);
}

#[test]
fn candump() {
    run("candump", 5_000, 400);
}

#[test]
fn knowledge_base() {
    run("knowledge_base", 300, 400);
}

#[test]
fn world() {
    run("world", 1_000, 400);
}

#[test]
fn site_config() {
    run("site_config", 1_000, 400);
}

#[test]
fn mission_file() {
    run("mission_file", 1_000, 400);
}

#[test]
fn envelope() {
    run("envelope", 10_000, 200);
}

#[test]
fn web_message() {
    run("web_message", 5_000, 200);
}

#[test]
fn request_frame() {
    run("request_frame", 10_000, 300);
}

#[test]
fn mission_frame() {
    run("mission_frame", 5_000, 2_000);
}

#[test]
fn sa_command() {
    run("sa_command", 5_000, 64);
}

#[test]
fn base_command() {
    run("base_command", 100, 600);
}

#[test]
fn arm_command() {
    run("arm_command", 100, 1_200);
}
