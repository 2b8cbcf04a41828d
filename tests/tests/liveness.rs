//! Liveness under `robot sim` (issue 18): a child that stops publishing (SIGSTOP) is
//! reported by the launcher within a second and the robot stopped (a latched e-stop), and
//! after SIGCONT nothing moves until the operator resets; restart policies; the realtime
//! priorities each process shows and gets; an operative loop that stalls says so, stops,
//! refuses what was sent before it resumed, and the SA counts it unhealthy.
//!
//! Run with `--nocapture` for the figures (SIGSTOP → report, SIGSTOP → standstill from the
//! plant's truth). The tests start whole robots: they run one at a time.

use rt_core::frames::{BaseCommand, BaseState, Header, PlantTruth, agent, status};
use rt_core::requests::{BaseCmdKind, Detail};
use rt_core::services::{self, BaseStateTopic, BaseStatusTopic, PlantTruthTopic, Sub};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use supervisor::console::Console;
use system_tests::{SIGKILL, node, serial, unique_robot, wait_for};

/// The `robot` binary (launcher and every role), built for the tests.
const ROBOT: &str = env!("CARGO_BIN_EXE_robot-test");

const SIGSTOP: i32 = libc::SIGSTOP;
const SIGCONT: i32 = libc::SIGCONT;

/// A hung child must be reported, and the robot at a standstill, within this (the
/// issue's target is 1 s; the assertion leaves room for a loaded machine).
const REPORT_LIMIT: Duration = Duration::from_millis(1500);

fn kill(pid: u32, sig: i32) {
    // SAFETY: kill(2) on a process this test started (or one of its children).
    unsafe {
        libc::kill(pid as i32, sig);
    }
}

/// `robot sim` with its output in a log file the test reads; Ctrl-C'd and reaped when
/// dropped.
struct Sim {
    child: Child,
    log: PathBuf,
}

impl Sim {
    fn start(robot: &str, extra: &[&str]) -> Self {
        let log = std::env::temp_dir().join(format!("liveness-{robot}.log"));
        let f = std::fs::File::create(&log).expect("log file");
        let f2 = f.try_clone().expect("log file");
        let mut args = vec![
            "sim",
            "--robot",
            robot,
            "--no-demo",
            "--world",
            "open_floor",
        ];
        args.extend_from_slice(extra);
        let child = Command::new(ROBOT)
            .args(&args)
            .stdin(Stdio::null())
            .stdout(f)
            .stderr(f2)
            .spawn()
            .expect("starting robot sim");
        let sim = Self { child, log };
        assert!(
            sim.wait_line("robot up", Duration::from_secs(120))
                .is_some(),
            "robot sim did not come up:\n{}",
            sim.text()
        );
        sim
    }

    fn text(&self) -> String {
        let mut s = String::new();
        if let Ok(mut f) = std::fs::File::open(&self.log) {
            let _ = f.read_to_string(&mut s);
        }
        s
    }

    /// Waits until the log holds `pat` (checked every 5 ms); when it was seen.
    fn wait_line(&self, pat: &str, timeout: Duration) -> Option<Instant> {
        let t0 = Instant::now();
        while t0.elapsed() < timeout {
            if self.text().contains(pat) {
                return Some(Instant::now());
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        None
    }

    /// Counts the occurrences of `pat` in the log.
    fn count(&self, pat: &str) -> usize {
        self.text().matches(pat).count()
    }

    /// The pid of the child whose command line holds `role` (e.g. "operative base").
    fn child_pid(&self, role: &str) -> u32 {
        let t0 = Instant::now();
        loop {
            if let Some(p) = children_of(self.child.id())
                .into_iter()
                .find(|(_, cmd)| cmd.contains(role))
            {
                return p.0;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "no child `{role}` of the launcher"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn wait_exit(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let t0 = Instant::now();
        while t0.elapsed() < timeout {
            if let Ok(Some(s)) = self.child.try_wait() {
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }
}

impl Drop for Sim {
    fn drop(&mut self) {
        kill(self.child.id(), libc::SIGINT);
        if self.wait_exit(Duration::from_secs(15)).is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
        let _ = std::fs::remove_file(&self.log);
    }
}

/// The children of `pid` with their command lines (arguments joined by spaces).
fn children_of(pid: u32) -> Vec<(u32, String)> {
    let mut out = Vec::new();
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return out;
    };
    for e in dir.flatten() {
        let Ok(p) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{p}/stat")) else {
            continue;
        };
        // The fields after the command name: state, ppid, ...
        let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else {
            continue;
        };
        let ppid = rest
            .split_whitespace()
            .nth(1)
            .and_then(|s| s.parse::<u32>().ok());
        if ppid == Some(pid) {
            let cmd = std::fs::read(format!("/proc/{p}/cmdline"))
                .map(|b| String::from_utf8_lossy(&b).replace('\0', " "))
                .unwrap_or_default();
            out.push((p, cmd));
        }
    }
    out
}

/// Every thread of `pid`: (policy, realtime priority) from /proc (policy 1 is SCHED_FIFO).
fn thread_policies(pid: u32) -> Vec<(u32, u32)> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(format!("/proc/{pid}/task"))
        .into_iter()
        .flatten()
        .flatten()
    {
        let Ok(stat) = std::fs::read_to_string(e.path().join("stat")) else {
            continue;
        };
        let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else {
            continue;
        };
        let f: Vec<&str> = rest.split_whitespace().collect();
        // Fields 40 (rt_priority) and 41 (policy) of proc(5); `rest` starts at field 3.
        if let (Some(prio), Some(pol)) = (f.get(37), f.get(38)) {
            out.push((pol.parse().unwrap_or(0), prio.parse().unwrap_or(0)));
        }
    }
    out
}

/// The operator: a direct-mode turn in place repeated every 50 ms, as a held button.
struct Operator {
    console: Console,
    truth: Sub<PlantTruth>,
    base: Sub<BaseState>,
    last_truth: Option<PlantTruth>,
    last_base: Option<BaseState>,
    _node: iceoryx2::node::Node<services::Ipc>,
}

impl Operator {
    fn open(robot: &str) -> Self {
        let n = node("liveness");
        Self {
            console: Console::open(robot).expect("console"),
            truth: services::subscriber::<PlantTruthTopic>(&n, robot).unwrap(),
            base: services::subscriber::<BaseStateTopic>(&n, robot).unwrap(),
            last_truth: None,
            last_base: None,
            _node: n,
        }
    }

    fn poll(&mut self) {
        if let Some(t) = services::take_newest(&self.truth) {
            self.last_truth = Some(t);
        }
        if let Some(b) = services::take_newest(&self.base) {
            self.last_base = Some(b);
        }
    }

    fn turn(&mut self) {
        let _ = self.console.send_base_velocity(0.0, 0.5);
    }

    fn heading(&self) -> f64 {
        self.last_truth.map_or(0.0, |t| t.base_pose[2])
    }

    fn latched(&self) -> bool {
        self.last_base
            .is_some_and(|b| b.flags & status::ESTOP_LATCHED != 0)
    }

    /// Holds the turn for `d`, polling; the truth heading turned meanwhile (rad).
    fn hold(&mut self, d: Duration) -> f64 {
        self.poll();
        let h0 = self.heading();
        let t0 = Instant::now();
        let mut turned = 0.0f64;
        while t0.elapsed() < d {
            self.turn();
            std::thread::sleep(Duration::from_millis(50));
            self.poll();
            turned = turned.max(rt_core::odometry::wrap_angle(self.heading() - h0).abs());
        }
        turned
    }

    fn reset(&mut self) {
        let _ = self.console.send_base(BaseCmdKind::Reset.code());
        let _ = self
            .console
            .send_arm(rt_core::requests::ArmCmdKind::Reset.code());
    }
}

/// The time from `t0` until the truth heading stays within 0.2° for 150 ms while the
/// operator keeps commanding the turn (or `None` within `limit`).
fn standstill(op: &mut Operator, t0: Instant, limit: Duration) -> Option<Duration> {
    let mut still_since: Option<(Instant, f64)> = None;
    while t0.elapsed() < limit {
        op.turn();
        std::thread::sleep(Duration::from_millis(10));
        let stamp = op.last_truth.map(|t| t.header.stamp_ns);
        op.poll();
        let fresh = op.last_truth.map(|t| t.header.stamp_ns) != stamp;
        let h = op.heading();
        match still_since {
            Some((t, h0)) if (h - h0).abs() < 0.2f64.to_radians() => {
                if t.elapsed() >= Duration::from_millis(150) {
                    return Some(t.duration_since(t0));
                }
            }
            // A frozen plant (SIGSTOP) publishes nothing: it is still.
            _ if !fresh => {
                if still_since.is_none() {
                    still_since = Some((Instant::now(), h));
                }
            }
            _ => still_since = Some((Instant::now(), h)),
        }
    }
    None
}

/// `robot sim` with an operator turning the base in place: each child in turn is stopped
/// with SIGSTOP; the launcher must report it and stop the robot within the limit, and
/// after SIGCONT the base must not turn although the operator still commands it, until the
/// operator resets.
#[test]
fn sigstop_of_each_child_is_reported_the_robot_stopped_and_nothing_moves_after_sigcont() {
    let _g = serial();
    let robot = unique_robot("hang");
    let sim = Sim::start(&robot, &["--no-web"]);
    let mut op = Operator::open(&robot);
    let mut figures = Vec::new();
    for (role, name) in [
        ("operative base", "operative base"),
        ("operative arm", "operative arm"),
        ("piloting both", "piloting"),
        ("supervisor run", "supervisor"),
        ("sim-plant run", "sim-plant"),
    ] {
        op.reset();
        let moved = op.hold(Duration::from_millis(1200));
        assert!(
            moved > 0.1,
            "{name}: the base does not turn before the test ({moved:.3} rad)"
        );
        let pid = sim.child_pid(role);
        let pattern = format!("LIVENESS: {name} is HUNG");
        let before = sim.count(&pattern);
        let t0 = Instant::now();
        kill(pid, SIGSTOP);
        let still = standstill(&mut op, t0, Duration::from_secs(3));
        let report = {
            let t = Instant::now();
            let mut seen = None;
            while t.elapsed() < Duration::from_secs(3) {
                if sim.count(&pattern) > before {
                    seen = Some(Instant::now().duration_since(t0));
                    break;
                }
                op.turn();
                std::thread::sleep(Duration::from_millis(5));
            }
            seen
        };
        // Stopped a while longer, the operator still holding the button.
        op.hold(Duration::from_millis(600));
        kill(pid, SIGCONT);
        std::thread::sleep(Duration::from_millis(200));
        op.poll();
        let after = op.hold(Duration::from_millis(1500));
        let latched = op.latched();
        eprintln!(
            "[{name}] SIGSTOP → reported {:?}, → standstill (plant truth) {:?}; after SIGCONT turned {:.2}° in 1.5 s under commands, e-stop latched {latched}",
            report,
            still,
            after.to_degrees()
        );
        figures.push((name, report, still));
        let report = report.unwrap_or_else(|| panic!("{name}: never reported\n{}", sim.text()));
        assert!(report <= REPORT_LIMIT, "{name}: reported after {report:?}");
        let still = still.unwrap_or_else(|| panic!("{name}: the base never stopped"));
        assert!(still <= REPORT_LIMIT, "{name}: standstill after {still:?}");
        assert!(
            after < 0.5f64.to_radians(),
            "{name}: the base turned {:.2}° after SIGCONT before any reset",
            after.to_degrees()
        );
        assert!(latched, "{name}: the e-stop is not latched after SIGCONT");
        // The operator acts: reset, and the base obeys again.
        op.reset();
        std::thread::sleep(Duration::from_millis(100));
        let again = op.hold(Duration::from_millis(1200));
        assert!(
            again > 0.1,
            "{name}: the base does not turn after the reset ({again:.3} rad)"
        );
    }
    for (name, r, s) in figures {
        eprintln!("FIGURE SIGSTOP {name}: report {r:?}, standstill {s:?}");
    }
}

/// The web console's bridge is watched too: SIGSTOP of `supervisor web` is reported and
/// base and arm get a latched e-stop. The same run checks the realtime priorities each
/// process shows at start and really runs with.
#[test]
fn priorities_are_shown_and_granted_and_a_hung_web_console_stops_the_robot() {
    let _g = serial();
    let robot = unique_robot("prio");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port");
    let web = format!("127.0.0.1:{port}");
    let sim = Sim::start(&robot, &["--web", &web]);
    assert!(
        sim.wait_line("web console bridge: SCHED_", Duration::from_secs(30))
            .is_some(),
        "{}",
        sim.text()
    );
    let text = sim.text();
    eprintln!("--- start lines ---");
    for l in text.lines().filter(|l| l.contains("SCHED_")) {
        eprintln!("{l}");
    }
    for who in ["PLMRA", "PLARA", "SA", "web console bridge"] {
        // Each process prints its own line when it starts: wait for each, not only the first.
        let pat = format!("{who}: SCHED_");
        let _ = sim.wait_line(&pat, Duration::from_secs(30));
        let text = sim.text();
        let line = text
            .lines()
            .find(|l| l.contains(&pat))
            .unwrap_or_else(|| panic!("no start line for {who}:\n{text}"));
        // Root on this machine: SCHED_FIFO is granted, below the loops' 79 and 80.
        assert!(
            line.contains("SCHED_FIFO 5") || line.contains("SCHED_FIFO 6"),
            "{who}: {line}"
        );
        assert!(line.contains("rate-monotonic"), "{who}: {line}");
    }
    for (role, prio) in [
        ("piloting both", 59),
        ("supervisor run", 59),
        ("supervisor web", 60),
    ] {
        let pid = sim.child_pid(role);
        let threads = thread_policies(pid);
        eprintln!("{role} (pid {pid}) threads (policy, priority): {threads:?}");
        assert!(
            threads.contains(&(1, prio)),
            "{role}: no thread under SCHED_FIFO {prio}: {threads:?}"
        );
        if role == "supervisor web" {
            // Only the bridge: the web server's runtime stays under the normal scheduler.
            let fifo = threads.iter().filter(|(p, _)| *p == 1).count();
            assert!(fifo < threads.len(), "every web thread is SCHED_FIFO");
        }
    }
    // SIGSTOP of the web console once the launcher watches (a child stopped before its
    // first heartbeat is only reported after the start grace): reported, e-stop latched.
    assert!(
        sim.wait_line("liveness: every child", Duration::from_secs(30))
            .is_some()
    );
    std::thread::sleep(Duration::from_millis(500));
    let n = node("prio");
    let base = services::subscriber::<BaseStateTopic>(&n, &robot).unwrap();
    let pid = sim.child_pid("supervisor web");
    let t0 = Instant::now();
    kill(pid, SIGSTOP);
    let reported = sim.wait_line("LIVENESS: web console is HUNG", Duration::from_secs(3));
    let latched = wait_for::<BaseStateTopic>(&base, Duration::from_secs(3), |s| {
        s.flags & status::ESTOP_LATCHED != 0
    });
    let (r, l) = (
        reported.map(|t| t.duration_since(t0)),
        latched.map(|_| t0.elapsed()),
    );
    eprintln!("FIGURE SIGSTOP web console: report {r:?}, e-stop latched {l:?}");
    kill(pid, SIGCONT);
    assert!(r.is_some_and(|r| r <= REPORT_LIMIT), "report {r:?}");
    assert!(l.is_some_and(|l| l <= REPORT_LIMIT), "latched {l:?}");
}

/// A knowledge base with the shipped one's restart policies replaced by `restart`.
fn kb_with_restart(dir: &Path, restart: &str) -> PathBuf {
    let text = rt_core::config::EMBEDDED_ROBUTER;
    let i = text
        .find("[launcher.restart]")
        .expect("shipped restart table");
    let kb = format!("{}[launcher.restart]\n{restart}\n", &text[..i]);
    let p = dir.join(format!("kb-restart-{}.toml", std::process::id()));
    std::fs::write(&p, kb).unwrap();
    p
}

/// `olmra` restarts on failure once (same id, the pose it had, the e-stop latched), then a
/// second failure stops everything; a child whose policy is never stops everything.
#[test]
fn restart_policy_restarts_olmra_with_its_id_up_to_the_limit_and_never_means_stop() {
    let _g = serial();
    let dir = std::env::temp_dir();
    let kb = kb_with_restart(
        &dir,
        "olmra = { policy = \"on_failure\", limit = 1 }\npiloting = { policy = \"never\" }",
    );
    let kb_s = kb.to_str().unwrap().to_string();
    let robot = unique_robot("restart");
    let mut sim = Sim::start(&robot, &["--no-web", "--config", &kb_s]);
    let mut op = Operator::open(&robot);
    op.reset();
    assert!(
        op.hold(Duration::from_millis(1500)) > 0.1,
        "the base does not turn"
    );
    op.poll();
    let before = op.last_base.expect("base state");
    let first = sim.child_pid("operative base");
    kill(first, SIGKILL);
    assert!(
        sim.wait_line("restarting it (1 of 1", Duration::from_secs(5))
            .is_some(),
        "{}",
        sim.text()
    );
    let t0 = Instant::now();
    let second = loop {
        let p = sim.child_pid("operative base");
        if p != first {
            break p;
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "no new OLMRA");
        std::thread::sleep(Duration::from_millis(50));
    };
    // Back with the same agent id, from where the base was, with the e-stop latched.
    let n = node("restart");
    let base = services::subscriber::<BaseStateTopic>(&n, &robot).unwrap();
    let s = wait_for::<BaseStateTopic>(&base, Duration::from_secs(30), |s| {
        s.header.stamp_ns > before.header.stamp_ns && s.flags & status::ESTOP_LATCHED != 0
    })
    .unwrap_or_else(|| {
        panic!(
            "the restarted OLMRA shows no latched e-stop\n{}",
            sim.text()
        )
    });
    assert_eq!(s.header.sender, agent::OLMRA);
    let d = (s.x - before.x).hypot(s.y - before.y);
    assert!(d < 0.05, "restarted {d:.3} m away from the last pose");
    eprintln!(
        "restarted OLMRA (pid {first} → {second}): sender {}, pose {:.3} m from the last one, e-stop latched",
        s.header.sender, d
    );
    // The limit: a second failure stops the robot and the launcher.
    kill(second, SIGKILL);
    let code = sim.wait_exit(Duration::from_secs(30));
    assert!(
        code.is_some_and(|c| !c.success()),
        "the launcher did not stop after the limit: {code:?}\n{}",
        sim.text()
    );
    assert!(
        sim.text().contains("restarted 1 times already"),
        "{}",
        sim.text()
    );
    drop(sim);

    // Never: killing the piloting process stops everything.
    let robot = unique_robot("never");
    let mut sim = Sim::start(&robot, &["--no-web", "--config", &kb_s]);
    kill(sim.child_pid("piloting both"), SIGKILL);
    let code = sim.wait_exit(Duration::from_secs(30));
    assert!(code.is_some_and(|c| !c.success()), "{code:?}");
    assert!(
        sim.text().contains("its restart policy is never"),
        "{}",
        sim.text()
    );
    let _ = std::fs::remove_file(kb);
}

/// An operative loop stalled by SIGSTOP (no launcher): its status counts the stall with
/// its gap, its state shows STALLED, and a command sent during the stall (fresh by its age
/// when the loop resumes) is refused, not actuated; the SA refuses a mission as Stalled
/// while the stall lasts and for its hold after.
#[test]
fn a_stalled_loop_says_so_refuses_what_was_sent_before_it_resumed_and_the_sa_counts_it() {
    let _g = serial();
    let robot = unique_robot("stall");
    let world = sim_plant::World::resolve("open_floor").unwrap();
    let _plant = system_tests::Proc::robot(
        ROBOT,
        &[
            "sim-plant",
            "run",
            "--world",
            "open_floor",
            "--robot",
            &robot,
        ],
    );
    let (x, y, t) = (
        world.start.x.to_string(),
        world.start.y.to_string(),
        world.start.theta.to_degrees().to_string(),
    );
    let base_proc = system_tests::Proc::robot(
        ROBOT,
        &[
            "operative",
            "base",
            "--robot",
            &robot,
            "--initial-pose",
            &x,
            &y,
            &t,
        ],
    );
    let _sa = system_tests::Proc::robot(ROBOT, &["supervisor", "run", "--robot", &robot]);
    let n = node("stall");
    let state = services::subscriber::<BaseStateTopic>(&n, &robot).unwrap();
    let bstatus = services::subscriber::<BaseStatusTopic>(&n, &robot).unwrap();
    let cmd = services::publisher::<rt_core::services::BaseCommandTopic>(&n, &robot).unwrap();
    let mut sa = supervisor::console::SaConsole::open(&robot).unwrap();
    sa.wait_for_sa(Duration::from_secs(30))
        .expect("the SA runs");
    wait_for::<BaseStateTopic>(&state, Duration::from_secs(30), |s| {
        s.flags & status::CARD_SILENT == 0
    })
    .expect("OLMRA runs with the cards");
    // The SA has seen OLMRA's status (about 1 Hz) before the stall.
    wait_for::<BaseStatusTopic>(&bstatus, Duration::from_secs(10), |_| true)
        .expect("OLMRA's status");
    std::thread::sleep(Duration::from_millis(1600));
    let mut seq = 1000;
    let mut velocity = |stamp: u64| {
        seq += 1;
        let c = BaseCommand {
            header: Header::new(agent::CONSOLE, seq, stamp),
            kind: BaseCmdKind::Velocity.code(),
            v: 0.0,
            omega: 0.5,
            ..BaseCommand::default()
        };
        services::publish(&cmd, c).unwrap();
    };
    // Stall OLMRA 400 ms (> the 200 ms watchdog); 40 ms before it resumes an operator sends
    // one turn command: by its age (40 ms < 100 ms) it would be actuated.
    kill(base_proc.child.id(), SIGSTOP);
    std::thread::sleep(Duration::from_millis(300));
    // While it lasts, the SA refuses a mission on the base: Stalled.
    let refusal = mission_refusal(&mut sa);
    std::thread::sleep(Duration::from_millis(60));
    velocity(rt_core::cycle::now_ns());
    std::thread::sleep(Duration::from_millis(40));
    kill(base_proc.child.id(), SIGCONT);
    let resumed = Instant::now();
    // The layer's state: STALLED, and the command refused as sent before the resume.
    let s = wait_for::<BaseStateTopic>(&state, Duration::from_secs(2), |s| {
        s.flags & status::STALLED != 0
    })
    .expect("no STALLED bit in the base state after the stall");
    let mut max_omega = 0.0f64;
    let t0 = Instant::now();
    let mut last = s;
    while t0.elapsed() < Duration::from_millis(500) {
        if let Some(s) = services::take_newest(&state) {
            max_omega = max_omega.max(s.omega.abs());
            last = s;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert_eq!(
        last.last_rejection,
        Detail::Stalled.code(),
        "the command sent during the stall was not refused as such"
    );
    assert!(
        max_omega < 0.02,
        "the command sent during the stall moved the base (ω {max_omega:.3} rad/s)"
    );
    // The status: the stall counted, with its gap.
    let st = wait_for::<BaseStatusTopic>(&bstatus, Duration::from_secs(3), |s| s.stalls >= 1)
        .expect("no stall in OLMRA's status");
    eprintln!(
        "FIGURE stall: status stalls {} last gap {:.0} ms; SA during the stall: {refusal:?}",
        st.stalls,
        st.last_stall_ns as f64 * 1e-6
    );
    assert!(
        (300_000_000..2_000_000_000).contains(&st.last_stall_ns),
        "gap {} ns",
        st.last_stall_ns
    );
    assert_eq!(refusal, Some(Detail::Stalled.code()), "SA during the stall");
    // Within the hold after the stall, the SA still refuses.
    assert!(resumed.elapsed() < Duration::from_millis(900));
    let held = mission_refusal(&mut sa);
    assert_eq!(held, Some(Detail::Stalled.code()), "SA during the hold");
    // A fresh command moves the base again: the layer did not latch.
    let t0 = Instant::now();
    let mut turned = false;
    while t0.elapsed() < Duration::from_secs(2) && !turned {
        velocity(rt_core::cycle::now_ns());
        std::thread::sleep(Duration::from_millis(50));
        turned = services::take_newest(&state).is_some_and(|s| s.omega.abs() > 0.05);
    }
    assert!(
        turned,
        "a fresh command after the stall does not move the base"
    );
}

/// Sends a one-step go_to mission and returns the detail of its final progress when it
/// ends within 400 ms (a refusal before anything moves), or `None`.
fn mission_refusal(sa: &mut supervisor::console::SaConsole) -> Option<u32> {
    let file = supervisor::mission::MissionFile::parse(
        "[mission]\nname = \"stalled\"\ndescription = \"a base move\"\n[[step]]\ndo = \"go_to\"\npose = [3.0, 0.0, 0.0]\n",
        Path::new("<test>"),
    )
    .expect("test mission");
    let mut m = sa.mission_frame(&file);
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(400) {
        sa.send_mission(&mut m).ok()?;
        if let Some(p) = sa.poll()
            && p.mission_id == m.id
            && {
                eprintln!(
                    "progress: state {} detail {} agent {}",
                    p.state, p.detail, p.agent
                );
                true
            }
            && rt_core::requests::MissionState::try_from(p.state).is_ok_and(|s| s.is_final())
        {
            return Some(p.detail);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    None
}
