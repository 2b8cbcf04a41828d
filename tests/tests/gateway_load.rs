//! The gateway pair under load (issue 18): the CPU an idle gateway takes, and the share of
//! base/state frames lost through the pair under a CPU hog at normal priority
//! (`stress-ng --cpu 4` on this 2-core machine), each for the shipped site files
//! (SCHED_FIFO from `agents.gateway`, the iceoryx2 side read every 10 ms once idle) and for
//! the old settings (normal scheduler, read every 1 ms always), in the same run.
//!
//! It also times a command from an idle off-board site to the robot: the gateway waits on
//! the command topics' event services, so it goes out without waiting for a poll.
//!
//! `cargo test -p system-tests --test gateway_load -- --nocapture` prints the figures.
//! Two domains on one machine, linked only by the gateways over TLS on loopback.

use robot::two_sites::{
    self, OFFBOARD_DOMAIN, OFFBOARD_TEMPLATE, ONBOARD_DOMAIN, ONBOARD_TEMPLATE,
};
use rt_core::config::{AgentConfig, Host, PrioritySource};
use rt_core::cycle::now_ns;
use rt_core::frames::{BaseCommand, BaseState, Header, LinkStatus, agent, link_state};
use rt_core::requests::BaseCmdKind;
use rt_core::services::{self, BaseCommandTopic, BaseStateTopic, LinkStatusTopic, Sub};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};
use system_tests::{Proc, node_in, serial, unique_robot};

const ROBOT: &str = env!("CARGO_BIN_EXE_robot-test");

/// The old gateway settings: the normal scheduler, the iceoryx2 side read every 1 ms.
const OLD: &[(&str, &str)] = &[("idle_max_us = 10000", "idle_max_us = 1000\npriority = 0")];

struct Pair {
    dir: PathBuf,
    robot: String,
    on: Proc,
    off: Proc,
}

impl Pair {
    fn start(tag: &str, edits: &[(&str, &str)]) -> Self {
        let robot = unique_robot(tag);
        let dir = std::env::temp_dir().join(format!("gw-load-{robot}"));
        let _ = std::fs::remove_dir_all(&dir);
        let port = two_sites::free_port().expect("port");
        two_sites::make(&dir, &robot, port).expect("site files");
        let write = |name: &str, t: &str| {
            let p = dir.join(name);
            std::fs::write(&p, two_sites::site_text(t, &robot, port, edits)).unwrap();
            p
        };
        let (on_f, off_f) = (
            write("on.toml", ONBOARD_TEMPLATE),
            write("off.toml", OFFBOARD_TEMPLATE),
        );
        // ROBUTER_GATEWAY_BIN: another launcher binary (the release `robot`, to measure the
        // idle gateway as deployed).
        let exe = std::env::var("ROBUTER_GATEWAY_BIN").unwrap_or_else(|_| ROBOT.to_string());
        let gw = |f: &Path, d: &str, log: &str| {
            let f = f.display().to_string();
            Proc::robot_in(
                &exe,
                &["gateway", "run", "--config", &f],
                d,
                Some(&dir.join(log)),
            )
        };
        let on = gw(&on_f, ONBOARD_DOMAIN, "on.log");
        let off = gw(&off_f, OFFBOARD_DOMAIN, "off.log");
        let pair = Self {
            dir,
            robot,
            on,
            off,
        };
        let n = node_in("gwload", OFFBOARD_DOMAIN);
        let link = services::subscriber::<LinkStatusTopic>(&n, &pair.robot).unwrap();
        assert!(
            wait_link_up(&link, Duration::from_secs(30)),
            "no link:\n{}\n{}",
            pair.log("on.log"),
            pair.log("off.log")
        );
        pair
    }

    fn log(&self, name: &str) -> String {
        std::fs::read_to_string(self.dir.join(name)).unwrap_or_default()
    }
}

impl Drop for Pair {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn wait_link_up(sub: &Sub<LinkStatus>, timeout: Duration) -> bool {
    let t0 = Instant::now();
    while t0.elapsed() < timeout {
        if services::take_newest(sub).is_some_and(|l| l.state == link_state::UP) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

/// CPU time (user + system) of a process so far, in seconds.
fn cpu_s(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of proc(5); `rest` starts at field 3.
    let ticks: f64 = f.get(11).and_then(|s| s.parse().ok()).unwrap_or(0.0)
        + f.get(12).and_then(|s| s.parse().ok()).unwrap_or(0.0);
    // SAFETY: sysconf has no preconditions.
    ticks / unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64
}

/// CPU time of each thread of `pid` (name, seconds).
fn thread_cpu(pid: u32) -> Vec<(String, f64)> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(format!("/proc/{pid}/task"))
        .into_iter()
        .flatten()
        .flatten()
    {
        let tid = e.file_name().to_string_lossy().to_string();
        let name = std::fs::read_to_string(e.path().join("comm")).unwrap_or_default();
        let Ok(tid) = tid.parse::<u32>() else {
            continue;
        };
        out.push((
            format!("{}#{tid}", name.trim()),
            cpu_s_of(&format!("/proc/{pid}/task/{tid}/stat")),
        ));
    }
    out
}

fn cpu_s_of(path: &str) -> f64 {
    let stat = std::fs::read_to_string(path).unwrap_or_default();
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11).and_then(|s| s.parse().ok()).unwrap_or(0.0)
        + f.get(12).and_then(|s| s.parse().ok()).unwrap_or(0.0);
    // SAFETY: sysconf has no preconditions.
    ticks / unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64
}

/// Share of one CPU each gateway of `pair` takes over `d`, nothing bridged flowing; the
/// threads that took it are printed.
fn idle_cpu(pair: &Pair, d: Duration) -> (f64, f64) {
    let (on, off) = (pair.on.child.id(), pair.off.child.id());
    let (a0, b0, t0) = (cpu_s(on), cpu_s(off), Instant::now());
    let (ta, tb) = (thread_cpu(on), thread_cpu(off));
    std::thread::sleep(d);
    let s = t0.elapsed().as_secs_f64();
    for (side, pid, before) in [("on-board", on, ta), ("off-board", off, tb)] {
        let mut busy: Vec<(String, f64)> = thread_cpu(pid)
            .into_iter()
            .map(|(n, c)| {
                let c0 = before
                    .iter()
                    .find(|(m, _)| *m == n)
                    .map_or(0.0, |(_, c)| *c);
                (n, 100.0 * (c - c0) / s)
            })
            .filter(|(_, p)| *p > 0.0)
            .collect();
        busy.sort_by(|a, b| b.1.total_cmp(&a.1));
        eprintln!("  {side} gateway threads (% of a CPU): {busy:?}");
    }
    ((cpu_s(on) - a0) / s, (cpu_s(off) - b0) / s)
}

/// The idle gateway: shipped settings against the old 1 ms poll, each pair linked and
/// carrying only its heartbeats for 6 s.
#[test]
#[ignore = "a CPU-share measurement too close to its 5 % bound to run in the loaded debug suite: \
            with the command lanes waiting on events (21 Dec, quiet) the release `robot` \
            (ROBUTER_GATEWAY_BIN) takes 2.0-3.3 % on-board and 2.0-2.7 % off-board in 3 runs, \
            the debug build 4.8 % / 3.8 % (10-30 % with the old 1 ms poll); Zenoh's threads \
            carrying the 50 Hz heartbeats take most of it. Run with --ignored to measure"]
fn an_idle_gateway_takes_almost_no_cpu() {
    let _g = serial();
    let old = Pair::start("gwidle0", OLD);
    std::thread::sleep(Duration::from_secs(1));
    let (o_on, o_off) = idle_cpu(&old, Duration::from_secs(6));
    drop(old);
    let new = Pair::start("gwidle1", &[]);
    std::thread::sleep(Duration::from_secs(1));
    let (n_on, n_off) = idle_cpu(&new, Duration::from_secs(6));
    eprintln!(
        "FIGURE idle gateway CPU: old settings on-board {:.1} %, off-board {:.1} %; shipped on-board {:.1} %, off-board {:.1} %",
        o_on * 100.0,
        o_off * 100.0,
        n_on * 100.0,
        n_off * 100.0
    );
    assert!(
        n_on < 0.05 && n_off < 0.05,
        "an idle gateway takes {:.1} % / {:.1} % of a CPU",
        n_on * 100.0,
        n_off * 100.0
    );
}

/// The operative loop's stand-in: base/state at 200 Hz from a SCHED_FIFO 79 thread in the
/// on-board domain (as OLMRA publishes), sequence numbers from 1.
fn publish_states(
    robot: String,
    stop: Arc<AtomicBool>,
    sent: Arc<AtomicU64>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let cfg = AgentConfig {
            id: agent::OLMRA,
            host: Host::Onboard,
            rate_hz: Some(200.0),
            priority: Some(79),
            priority_source: PrioritySource::Explicit,
            cpu: None,
            budget_ns: None,
            release_offset_ns: None,
        };
        let _rt = rt_core::cycle::prepare_agent("test state publisher", &cfg);
        let n = node_in("gwpub", ONBOARD_DOMAIN);
        let p = services::publisher::<BaseStateTopic>(&n, &robot).unwrap();
        let mut next = Instant::now();
        let mut seq = 0;
        while !stop.load(Ordering::Relaxed) {
            seq += 1;
            let s = BaseState {
                header: Header::new(agent::OLMRA, seq, now_ns()),
                ..BaseState::default()
            };
            let _ = services::publish(&p, s);
            sent.store(seq, Ordering::Relaxed);
            next += Duration::from_millis(5);
            if let Some(w) = next.checked_duration_since(Instant::now()) {
                std::thread::sleep(w);
            }
        }
    })
}

/// The off-board consumer (as the SA or PLMRA, SCHED_FIFO 59): counts the distinct
/// sequence numbers received.
fn receive_states(
    robot: String,
    stop: Arc<AtomicBool>,
    got: Arc<AtomicU64>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let cfg = AgentConfig {
            id: agent::SA,
            host: Host::Offboard,
            rate_hz: Some(1000.0),
            priority: Some(59),
            priority_source: PrioritySource::Explicit,
            cpu: None,
            budget_ns: None,
            release_offset_ns: None,
        };
        let _rt = rt_core::cycle::prepare_agent("test state receiver", &cfg);
        let n = node_in("gwsub", OFFBOARD_DOMAIN);
        let sub = services::subscriber::<BaseStateTopic>(&n, &robot).unwrap();
        let mut last = 0;
        while !stop.load(Ordering::Relaxed) {
            while let Ok(Some(s)) = sub.receive() {
                let seq = s.payload().header.seq;
                if seq > last {
                    last = seq;
                    got.fetch_add(1, Ordering::Relaxed);
                }
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    })
}

/// Frames sent and received through `pair` over `d` with `stress-ng --cpu 4` running.
fn loss_under_hog(pair: &Pair, d: Duration) -> (u64, u64) {
    let stop = Arc::new(AtomicBool::new(false));
    let (sent, got) = (Arc::new(AtomicU64::new(0)), Arc::new(AtomicU64::new(0)));
    let rx = receive_states(pair.robot.clone(), stop.clone(), got.clone());
    std::thread::sleep(Duration::from_millis(300));
    let tx = publish_states(pair.robot.clone(), stop.clone(), sent.clone());
    std::thread::sleep(Duration::from_secs(1));
    let (s0, g0) = (sent.load(Ordering::Relaxed), got.load(Ordering::Relaxed));
    let hog = system_tests::Hog::twice_the_cores();
    std::thread::sleep(d);
    let (s1, g1) = (sent.load(Ordering::Relaxed), got.load(Ordering::Relaxed));
    drop(hog);
    stop.store(true, Ordering::Relaxed);
    let _ = tx.join();
    let _ = rx.join();
    // The frames in flight at the end are under 10 ms: at most 2 of thousands.
    (s1 - s0, g1 - g0)
}

/// base/state through the gateway pair under a CPU hog: at most 1 % lost with the shipped
/// settings; the old ones measured in the same run for comparison.
#[test]
fn base_state_through_the_gateways_loses_at_most_one_percent_under_a_cpu_hog() {
    let _g = serial();
    let d = Duration::from_secs(15);
    let old = Pair::start("gwhog0", OLD);
    let (os, og) = loss_under_hog(&old, d);
    drop(old);
    let new = Pair::start("gwhog1", &[]);
    let (ns, ng) = loss_under_hog(&new, d);
    let loss = |s: u64, g: u64| 100.0 * (s.saturating_sub(g)) as f64 / s.max(1) as f64;
    eprintln!(
        "FIGURE base/state loss under stress-ng --cpu 4: old settings {:.2} % ({og} of {os}); shipped {:.2} % ({ng} of {ns})",
        loss(os, og),
        loss(ns, ng)
    );
    assert!(ns > 1000, "only {ns} frames sent in {d:?}");
    assert!(loss(ns, ng) <= 1.0, "lost {:.2} %", loss(ns, ng));
}

/// Publishes `n` base STOPs off-board, each after `gap` of silence, and returns each one's
/// time to reach the robot's site through `pair` (ms, sorted).
fn command_latencies(pair: &Pair, n: usize, gap: Duration) -> Vec<f64> {
    let off = node_in("gwcmdtx", OFFBOARD_DOMAIN);
    let on = node_in("gwcmdrx", ONBOARD_DOMAIN);
    let tx = services::publisher::<BaseCommandTopic>(&off, &pair.robot).unwrap();
    let rx = services::subscriber::<BaseCommandTopic>(&on, &pair.robot).unwrap();
    let mut ms = Vec::new();
    for seq in 1..=n as u64 {
        std::thread::sleep(gap);
        while let Ok(Some(_)) = rx.receive() {}
        let t0 = now_ns();
        let cmd = BaseCommand {
            header: Header::new(agent::CONSOLE, seq, t0),
            kind: BaseCmdKind::Stop.code(),
            ..BaseCommand::default()
        };
        services::publish(&tx, cmd).unwrap();
        let deadline = Instant::now() + Duration::from_secs(2);
        'wait: while Instant::now() < deadline {
            while let Ok(Some(s)) = rx.receive() {
                if s.payload().header.seq == seq {
                    ms.push((now_ns() - t0) as f64 / 1e6);
                    break 'wait;
                }
            }
            std::thread::sleep(Duration::from_micros(100));
        }
    }
    ms.sort_by(f64::total_cmp);
    ms
}

/// A command from an idle off-board site goes out the moment it is published: the gateway
/// waits on the command topic's event service, not on its poll timer. The site files here
/// read the iceoryx2 side every 100 ms once idle and beat at 4 Hz, so a polled command
/// waited 50-100 ms (measured with the waker off); each of 20 STOPs is sent after 300 ms
/// of silence.
#[test]
fn a_command_from_an_idle_site_goes_out_at_once() {
    let _g = serial();
    let pair = Pair::start(
        "gwcmd",
        &[
            ("idle_max_us = 10000", "idle_max_us = 100000"),
            ("heartbeat_hz = 50", "heartbeat_hz = 4"),
            ("timeout_ms = 500", "timeout_ms = 3000"),
        ],
    );
    std::thread::sleep(Duration::from_millis(500));
    let ms = command_latencies(&pair, 20, Duration::from_millis(300));
    let log = || format!("{}\n{}", pair.log("on.log"), pair.log("off.log"));
    assert_eq!(ms.len(), 20, "commands lost: {ms:?}\n{}", log());
    let (p50, max) = (ms[ms.len() / 2], ms[ms.len() - 1]);
    eprintln!(
        "FIGURE idle off-board site → robot, base STOP: p50 {p50:.2} ms, max {max:.2} ms (20 commands; polled every 100 ms it took 50-100 ms)"
    );
    assert!(
        p50 < 10.0,
        "p50 {p50:.2} ms: the command waited for a poll ({ms:?})"
    );
    assert!(
        !pair.log("off.log").contains("is polled"),
        "the waker polls a lane:\n{}",
        log()
    );
}
