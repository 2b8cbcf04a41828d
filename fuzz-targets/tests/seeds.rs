//! Writes the fuzzers' starting inputs into `fuzz/corpus/<target>/` from the repo's own
//! files and encoders (valid frames, envelopes, messages of every kind). Run once before a
//! first fuzzing run; the fuzzers grow the corpus from there and `cargo fuzz cmin` keeps
//! it small:
//!
//! ```text
//! cargo test -p fuzz-targets --test seeds -- --ignored
//! ```

use std::path::{Path, PathBuf};

use gateway::bridge::{WireFrame, as_bytes};
use gateway::envelope::{self, Heartbeat, Kind};
use rt_core::can::map::{self, MESSAGES};
use rt_core::frames::{ArmCommand, BaseCommand, Header, Request, SaCommand};
use supervisor::mission::MissionFile;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn write(target: &str, name: &str, bytes: &[u8]) {
    let dir = repo().join("fuzz/corpus").join(target);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join(name), bytes).unwrap();
}

fn copy_files(target: &str, dir: &str) {
    for e in std::fs::read_dir(repo().join(dir)).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "toml") {
            let name = format!("seed-{}", p.file_name().unwrap().to_str().unwrap());
            write(target, &name, &std::fs::read(&p).unwrap());
        }
    }
}

fn frame_seed<T: WireFrame>(target: &str, name: &str, f: &T, ctl: u8) {
    let mut b = as_bytes(f).to_vec();
    b.push(ctl);
    write(target, name, &b);
}

#[test]
#[ignore = "writes the seed corpus; run by hand"]
fn write_seeds() {
    // CAN frames: one valid frame of each message (flags 0, map index, DLC, data).
    for (i, def) in MESSAGES.iter().enumerate() {
        let mut b = vec![0u8];
        b.extend_from_slice(&(i as u32).to_le_bytes());
        b.push(def.dlc);
        let mut data = [0u8; 8];
        for s in def.signals {
            let mid = (s.min + s.max) / 2.0;
            let _ = map::encode_signal(s, mid, &mut data);
        }
        b.extend_from_slice(&data);
        write("can_frame", &format!("seed-{}", def.name), &b);
    }

    // candump: the head of a golden trace and the format's corner cases.
    let golden = std::fs::read_to_string(repo().join("harness/golden/table_near.log")).unwrap();
    let head: String = golden.lines().take(40).map(|l| format!("{l}\n")).collect();
    write("candump", "seed-golden", head.as_bytes());
    write(
        "candump",
        "seed-forms",
        b"(1699999999.123456) can0 110#E803E8030100\n(1699999999.123789) can0 1A0#R\n\
          (1699999999.123790) can1 1A0#R4 T\n(1699999999.124001) can0 1FFFFFFF#0102 R\n\n\
          (1699999999.124002) vcan0 123#\r\n",
    );

    // Files.
    write(
        "knowledge_base",
        "seed-robuter.toml",
        &std::fs::read(repo().join("config/robuter.toml")).unwrap(),
    );
    copy_files("world", "worlds");
    for s in ["site-onboard.toml", "site-offboard.toml"] {
        write(
            "site_config",
            &format!("seed-{s}"),
            &std::fs::read(repo().join("config").join(s)).unwrap(),
        );
    }
    copy_files("mission_file", "missions");

    // Envelopes: a heartbeat and a frame.
    let mut out = Vec::new();
    let hb = Heartbeat {
        echo_peer_send_ns: 11,
        echo_local_recv_ns: 22,
    };
    envelope::encode(Kind::Heartbeat, 1, 2, &hb.to_bytes(), &mut out);
    write("envelope", "seed-heartbeat", &out);
    let cmd = BaseCommand {
        header: Header::new(3, 4, 5),
        kind: 1,
        v: 0.2,
        ..BaseCommand::default()
    };
    envelope::encode(Kind::Frame, 9, 10, as_bytes(&cmd), &mut out);
    write("envelope", "seed-base-command", &out);

    // The console's messages, one of each kind.
    let mission = std::fs::read_to_string(repo().join("missions/reach_object.toml")).unwrap();
    let check = format!(
        "{{\"t\":\"check\",\"toml\":{}}}",
        serde_json_string(&mission)
    );
    for (i, m) in [
        r#"{"t":"ping"}"#,
        r#"{"t":"take"}"#,
        r#"{"t":"release"}"#,
        r#"{"t":"base","v":0.5,"w":-0.25}"#,
        r#"{"t":"stop","part":"arm"}"#,
        r#"{"t":"stop"}"#,
        r#"{"t":"estop"}"#,
        r#"{"t":"reset"}"#,
        r#"{"t":"mode","mode":"traded"}"#,
        r#"{"t":"jog","qd":[0,0.5,0,0,-1,0]}"#,
        r#"{"t":"joints","q":[0,0.1,0.2,0,0,1.5]}"#,
        r#"{"t":"gripper","close":true}"#,
        r#"{"t":"target","x":1.5,"y":-2,"th":0.7}"#,
        r#"{"t":"move_gripper","x":1,"y":0.2,"z":0.8,"frame":"base","base_move":false}"#,
        r#"{"t":"run","name":"reach_object"}"#,
        r#"{"t":"abort"}"#,
        r#"{"t":"take_over"}"#,
        r#"{"t":"hand_back"}"#,
        check.as_str(),
    ]
    .iter()
    .enumerate()
    {
        write("web_message", &format!("seed-{i:02}"), m.as_bytes());
    }

    // Requests: a move-joints request, stamped at the receiver's clock (the target takes
    // `now` from the stamp), with a deadline ahead.
    let req = Request {
        header: Header::new(5, 1, 1_000_000_000),
        id: 42,
        deadline_ns: 5_000_000_000,
        kind: 3,
        frame: 0,
        target: [0.1; 16],
        speed: 0.5,
        ..Request::default()
    };
    let mut b = as_bytes(&req).to_vec();
    b.extend_from_slice(&[0, 0]);
    write("request_frame", "seed-move-joints", &b);

    // Missions: each shipped mission as the frame the SA receives.
    for name in ["reach_object", "pick_and_show", "corridor_tour"] {
        let m = MissionFile::resolve(name).unwrap();
        let f = m.to_frame(1, 1_000_000_000, 5);
        let mut b = as_bytes(&f).to_vec();
        b.push(0);
        write("mission_frame", &format!("seed-{name}"), &b);
    }

    let sa = SaCommand {
        header: Header::new(5, 1, 2),
        kind: 1,
        mode: 3,
        mission_id: 0,
    };
    write("sa_command", "seed-set-mode", as_bytes(&sa));

    // Commands: velocity, target, stop, estop, reset (control byte: re-stamp, a few cycles).
    let base = |kind: u32| BaseCommand {
        kind,
        v: 0.3,
        omega: 0.2,
        target: [1.0, 0.5, 0.3],
        max_speed: 0.2,
        request_id: 7,
        ..BaseCommand::default()
    };
    let mut b = Vec::new();
    for k in [1, 6, 2, 3, 4, 5] {
        b.extend_from_slice(as_bytes(&base(k)));
        b.push(0x31);
    }
    write("base_command", "seed-kinds", &b);
    frame_seed("base_command", "seed-velocity", &base(1), 0xF1);

    let arm = |kind: u32| ArmCommand {
        kind,
        qd: [0.1, -0.1, 0.05, 0.0, 0.2, 0.0],
        q: [0.2, 0.1, -0.1, 0.0, 0.3, 0.0],
        request_id: 8,
        ..ArmCommand::default()
    };
    let mut b = Vec::new();
    for k in [1, 2, 6, 7, 3, 4, 5] {
        b.extend_from_slice(as_bytes(&arm(k)));
        b.push(0x31);
    }
    write("arm_command", "seed-kinds", &b);
    frame_seed("arm_command", "seed-target", &arm(2), 0xF1);
}

/// A JSON string literal of `s`.
fn serde_json_string(s: &str) -> String {
    let mut out = String::from("\"");
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\t' => out.push_str("\\t"),
            c if (c as u32) < 0x20 => out.push_str(&format!("\\u{:04x}", c as u32)),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}
