//! Cross-check with Python `cantools`: a candump log written by our `TraceWriter` decodes
//! with `config/robuter.dbc` to the same physical values as our codec. When cantools is not
//! installed (`pip install cantools`) the test skips with a note, unless
//! `ROBUTER_REQUIRE_CANTOOLS` is set (`.ci/run` sets it): then it fails.

use rt_core::can::CanFrame;
use rt_core::can::map::{MESSAGES, decode_signal, encode_raw};
use rt_core::can::trace::{Direction, TraceRecord, TraceWriter};
use std::io::Write;
use std::process::{Command, Stdio};

/// Set to anything but empty or `0`: a missing cantools fails the test instead of skipping
/// it (CI, where `.ci/run` installed it and a skip would hide that the check never ran).
const REQUIRE: &str = "ROBUTER_REQUIRE_CANTOOLS";

fn cantools_required() -> bool {
    std::env::var_os(REQUIRE).is_some_and(|v| !v.is_empty() && v != "0")
}

/// `Ok` when `python3 -c "import cantools"` succeeds, else why not.
fn cantools_available() -> Result<(), String> {
    let out = Command::new("python3")
        .args(["-c", "import cantools"])
        .stdin(Stdio::null())
        .output()
        .map_err(|e| format!("cannot run python3: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "python3 -c 'import cantools' failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
                .lines()
                .last()
                .unwrap_or("")
                .trim()
        ))
    }
}

#[test]
fn cantools_decodes_our_log_to_the_same_values() {
    if let Err(why) = cantools_available() {
        assert!(
            !cantools_required(),
            "{REQUIRE} is set, so the cantools cross-check must run, but {why}"
        );
        println!(
            "note: {why}; cross-check skipped (pip install cantools, or set {REQUIRE}=1 to fail instead)"
        );
        return;
    }
    // Every message, with every signal at min, max and pseudo-random raw values.
    let mut seed = 0x1234_5678_9ABC_DEF1u64;
    let mut frames = Vec::new();
    for round in 0..12 {
        for m in MESSAGES.iter() {
            let mut d = [0u8; 8];
            for s in m.signals {
                seed ^= seed << 13;
                seed ^= seed >> 7;
                seed ^= seed << 17;
                let span = (s.raw_max - s.raw_min) as u64 + 1;
                let raw = match round {
                    0 => s.raw_min,
                    1 => s.raw_max,
                    _ => s.raw_min + (seed % span) as i64,
                };
                encode_raw(s, raw, &mut d).unwrap();
            }
            frames.push(CanFrame::new(m.id, &d[..usize::from(m.dlc)]).unwrap());
        }
    }
    let mut w = TraceWriter::new(Vec::new());
    for (i, f) in frames.iter().enumerate() {
        let dir = [None, Some(Direction::Rx), Some(Direction::Tx)][i % 3];
        w.write(
            &TraceRecord::new(1_700_000_000_000_000 + 250 * i as u64, "can0", *f, dir).unwrap(),
        )
        .unwrap();
    }
    let log = w.into_inner();
    if let Some(path) = std::env::var_os("CAN_CANTOOLS_LOG") {
        // Keep the log for a look by hand: python3 -m cantools decode --single-line DBC < LOG
        std::fs::write(path, &log).unwrap();
    }

    let dbc = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/robuter.dbc");
    let mut child = Command::new("python3")
        .args(["-m", "cantools", "decode", "--single-line", dbc])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(&log).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "cantools failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), frames.len(), "{text}");

    for (line, f) in lines.iter().zip(&frames) {
        let m = MESSAGES.iter().find(|m| m.id == f.id).unwrap();
        let (_, decoded) = line
            .split_once(" :: ")
            .unwrap_or_else(|| panic!("not decoded: {line}"));
        let body = decoded
            .strip_prefix(m.name)
            .and_then(|b| b.strip_prefix('('))
            .and_then(|b| b.strip_suffix(')'))
            .unwrap_or_else(|| panic!("{line}"));
        let fields: Vec<&str> = body.split(", ").collect();
        assert_eq!(fields.len(), m.signals.len(), "{line}");
        for (field, s) in fields.iter().zip(m.signals) {
            let (name, value) = field.split_once(": ").unwrap();
            assert_eq!(name, s.name, "{line}");
            let ours = decode_signal(s, f.payload());
            let value = value.strip_suffix(s.unit).map_or(value, str::trim_end);
            match value.parse::<f64>() {
                Ok(theirs) => assert!(
                    (theirs - ours).abs() <= s.factor * 1e-6,
                    "{line}: {name} cantools {theirs}, ours {ours}"
                ),
                Err(_) => {
                    // A value description (VAL_): the text for our raw value.
                    let raw = ours.round() as i64;
                    let text = s.values.iter().find(|v| v.raw == raw).map(|v| v.text);
                    assert_eq!(text, Some(value), "{line}: {name}");
                }
            }
        }
    }
    println!(
        "cantools decoded {} frames of {} messages to the same values",
        frames.len(),
        MESSAGES.len()
    );
}
