//! The fault-injection suite of issue 18, as an outside tester would run it: the robot as
//! the README starts it (`robot sim`, web console on), and the test kills, freezes, loads,
//! floods and feeds it broken files, judging the outcome on the plant's ground truth
//! (`plant/truth`), the launcher's output and the Supervisory Agent's `sa/progress`.
//!
//! Every case runs `ROBUTER_FAULT_RUNS` times (default 1) and prints its figures as
//! `FIGURE <case> | <what> | min | median | max | unit | n` lines (`-- --nocapture`);
//! RELIABILITY.md quotes them. A case collects every failed promise of every run and
//! fails at the end with the list, so one run shows all of them. They take a lock and run
//! one at a time (RT loops share two cores); each robot has its own id.

use robot::two_sites::{OFFBOARD_DOMAIN, ONBOARD_DOMAIN};
use rt_core::cycle::now_ns;
use rt_core::frames::{
    AgentStatus, ArmCommand, BaseCommand, BaseState, Mission, MissionProgress, PlantTruth, Request,
    SaCommand, agent, status,
};
use rt_core::requests::{Detail, MissionState};
use rt_core::services::{
    self, ArmCommandTopic, ArmStateTopic, ArmStatusTopic, BaseCommandTopic, BaseStateTopic,
    BaseStatusTopic, Ipc, MissionProgressTopic, MissionTopic, PlantTruthTopic, PlaraRequestTopic,
    PlaraStatusTopic, PlmraRequestTopic, PlmraStatusTopic, Pub, SaCommandTopic, SaStatusTopic, Sub,
    Topic,
};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use supervisor::mission::MissionFile;
use system_tests::{
    Figures, Hog, Proc, Rng, SIGCONT, SIGINT, SIGKILL, SIGSTOP, WebClient, alive, children_of,
    fault_runs, fifo_thread, free_tcp_port, random_frame, rss_bytes, serial, signal_pid,
    unique_robot,
};

/// The `robot` binary (launcher and every role), built for the tests.
const ROBOT: &str = env!("CARGO_BIN_EXE_robot-test");

/// Issue 18's target: a hung child detected and the robot stopped within 1 s. Asserted
/// with a margin for this loaded 2-core machine; the figure is printed.
const STOP_TARGET: Duration = Duration::from_millis(1000);
const STOP_ASSERTED: Duration = Duration::from_millis(1500);
/// How long a frozen process stays frozen, and how long the test watches after a signal.
const FROZEN: Duration = Duration::from_secs(3);
/// Base speed (m/s) and joint speed (rad/s) under which the plant counts as still.
const STILL_V: f64 = 0.01;
const STILL_QD: f64 = 0.01;

const MS: f64 = 1e-6;

// ----------------------------------------------------------------------------------------
// The robot as the README starts it.
// ----------------------------------------------------------------------------------------

/// `robot sim` with its web console, its stdout and stderr in a log file.
struct Sim {
    proc: Proc,
    log: PathBuf,
    web_port: u16,
}

impl Sim {
    /// Starts `robot sim --robot <id> --web 127.0.0.1:<free port> [--two-sites] <extra>`
    /// and waits for "robot up" (or for its exit: then the log is in the panic).
    fn start(id: &str, two_sites: bool, extra: &[&str]) -> Result<Self, String> {
        let web_port = free_tcp_port();
        let log = std::env::temp_dir().join(format!("faults-{id}-{}.log", now_ns()));
        let web = format!("127.0.0.1:{web_port}");
        let mut args = vec!["sim", "--robot", id, "--web", &web];
        if two_sites {
            args.push("--two-sites");
        }
        args.extend_from_slice(extra);
        let f = std::fs::File::create(&log).expect("log file");
        let child = Command::new(ROBOT)
            .args(&args)
            .env("RUST_BACKTRACE", "0")
            .stdin(Stdio::null())
            .stdout(f.try_clone().expect("log handle"))
            .stderr(f)
            .spawn()
            .expect("starting robot sim");
        let mut sim = Self {
            proc: Proc {
                name: args.join(" "),
                child,
            },
            log,
            web_port,
        };
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(90) {
            if sim.text().contains("robot up") {
                return Ok(sim);
            }
            if !sim.proc.running() {
                return Err(format!(
                    "robot {} exited before `robot up`:\n{}",
                    sim.proc.name,
                    tail(&sim.text(), 30)
                ));
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        Err(format!(
            "robot {}: no `robot up` within 90 s:\n{}",
            sim.proc.name,
            tail(&sim.text(), 30)
        ))
    }

    fn text(&self) -> String {
        std::fs::read(&self.log)
            .map(|b| String::from_utf8_lossy(&b).into_owned())
            .unwrap_or_default()
    }

    /// The pid of the launcher's child that is `v`.
    fn child(&self, v: Victim) -> Option<i32> {
        children_of(self.proc.child.id())
            .into_iter()
            .find(|(_, cmd, env)| v.is(cmd, env))
            .map(|c| c.0)
    }

    /// The web console's one-time password, from its start line.
    fn password(&self) -> Option<String> {
        let text = self.text();
        let line = text.lines().find(|l| l.contains("one-time password"))?;
        line.split_whitespace().last().map(str::to_owned)
    }

    /// Ctrl-C, then up to 20 s for the launcher to stop everything; its exit code, or
    /// `None` when it hung (it is then killed).
    fn stop(mut self) -> Option<i32> {
        // Nothing the test froze may stay frozen (a stopped child cannot take SIGTERM).
        for (pid, _, _) in children_of(self.proc.child.id()) {
            signal_pid(pid, SIGCONT);
        }
        self.proc.signal(SIGINT);
        let code = self.proc.wait_exit(Duration::from_secs(20));
        if !std::thread::panicking() && code.is_some() {
            let _ = std::fs::remove_file(&self.log);
        }
        code
    }
}

fn tail(text: &str, n: usize) -> String {
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

/// A process of the robot, as the launcher names it.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Victim {
    Plant,
    Olmra,
    Olara,
    Piloting,
    Sa,
    Web,
    OnboardGateway,
    OffboardGateway,
}

impl Victim {
    /// The launcher's name for the child (its messages use it).
    fn name(self) -> &'static str {
        match self {
            Victim::Plant => "sim-plant",
            Victim::Olmra => "operative base",
            Victim::Olara => "operative arm",
            Victim::Piloting => "piloting",
            Victim::Sa => "supervisor",
            Victim::Web => "web console",
            Victim::OnboardGateway => "on-board gateway",
            Victim::OffboardGateway => "off-board gateway",
        }
    }

    /// Whether a child with this command line and environment is this process.
    fn is(self, cmd: &str, env: &str) -> bool {
        let gw = cmd.contains(" gateway run");
        match self {
            Victim::Plant => cmd.contains(" sim-plant run"),
            Victim::Olmra => cmd.contains(" operative base"),
            Victim::Olara => cmd.contains(" operative arm"),
            Victim::Piloting => cmd.contains(" piloting "),
            Victim::Sa => cmd.contains(" supervisor run"),
            Victim::Web => cmd.contains(" supervisor web"),
            Victim::OnboardGateway => gw && env.contains("ROBUTER_SITE=onboard"),
            Victim::OffboardGateway => gw && env.contains("ROBUTER_SITE=offboard"),
        }
    }

    /// What the test makes move while it strikes this process.
    fn motion(self) -> Motion {
        match self {
            Victim::Olara => Motion::ArmMission,
            Victim::Web => Motion::WebDrive,
            _ => Motion::BaseMission,
        }
    }
}

/// What moves when the fault comes.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Motion {
    /// A mission: go_to 8 m ahead (SA → PLMRA → OLMRA).
    BaseMission,
    /// A mission: a wide joint motion (SA → PLARA → OLARA).
    ArmMission,
    /// The web console's ▲ held (direct mode, repeated every 50 ms, pings every 250 ms,
    /// as the page does).
    WebDrive,
}

fn mission_file(name: &str, text: &str) -> MissionFile {
    let p = std::env::temp_dir().join(format!("faults-{name}-{}.toml", std::process::id()));
    std::fs::write(&p, text).unwrap();
    let m = MissionFile::load(&p).unwrap_or_else(|e| panic!("mission {name}: {e}"));
    let _ = std::fs::remove_file(&p);
    m
}

fn base_mission() -> MissionFile {
    mission_file(
        "base",
        "[mission]\nname = \"faults-base\"\ntimeout_s = 120\n[[step]]\ndo = \"go_to\"\npose = [8.0, 0.0, 0.0]\n",
    )
}

fn arm_mission() -> MissionFile {
    mission_file(
        "arm",
        "[mission]\nname = \"faults-arm\"\ntimeout_s = 120\n[[step]]\ndo = \"joints\"\nq_deg = [90, 40, 60, 0, -30, 20]\n[[step]]\ndo = \"joints\"\nq_deg = [-90, 40, 60, 0, -30, 20]\n",
    )
}

/// The test's own ports on a running robot: the plant's truth and the base state
/// (on-board), the missions and their progress (off-board in the two-site setup).
struct Watch {
    _nodes: Vec<iceoryx2::node::Node<Ipc>>,
    truth: Sub<PlantTruth>,
    base: Sub<BaseState>,
    progress: Sub<MissionProgress>,
    missions: Pub<Mission>,
    /// Every truth received, in order.
    samples: Vec<PlantTruth>,
    /// Every base state received after [`Watch::keep_base`] was set.
    base_states: Vec<BaseState>,
    keep_base: bool,
    mission: Option<(Mission, Instant, bool)>,
    /// The newest progress of the test's mission.
    pub last: Option<MissionProgress>,
    /// When (monotonic ns) the test's mission's progress first said it ended.
    pub ended_ns: Option<u64>,
    seq: u64,
    next_id: u64,
}

impl Watch {
    fn new(id: &str, two_sites: bool) -> Self {
        let (on, off) = if two_sites {
            (Some(ONBOARD_DOMAIN), Some(OFFBOARD_DOMAIN))
        } else {
            (None, None)
        };
        let tag = format!("faults-{}-{}", std::process::id(), now_ns() % 1_000_000);
        let n_on = services::node_in(&format!("{tag}-on"), on).expect("node");
        let n_off = services::node_in(&format!("{tag}-off"), off).expect("node");
        Self {
            truth: services::subscriber::<PlantTruthTopic>(&n_on, id).unwrap(),
            base: services::subscriber::<BaseStateTopic>(&n_on, id).unwrap(),
            progress: services::subscriber::<MissionProgressTopic>(&n_off, id).unwrap(),
            missions: services::publisher::<MissionTopic>(&n_off, id)
                .expect("a publisher on sa/mission"),
            _nodes: vec![n_on, n_off],
            samples: Vec::new(),
            base_states: Vec::new(),
            keep_base: false,
            mission: None,
            last: None,
            ended_ns: None,
            seq: 0,
            next_id: now_ns() % 1_000_000_000 + 1,
        }
    }

    /// Takes every frame waiting; sends the mission again until the SA names it.
    fn pump(&mut self) {
        while let Ok(Some(t)) = self.truth.receive() {
            self.samples.push(*t.payload());
        }
        while let Ok(Some(b)) = self.base.receive() {
            if self.keep_base {
                self.base_states.push(*b.payload());
            }
        }
        while let Ok(Some(p)) = self.progress.receive() {
            let p = *p.payload();
            if let Some((m, _, seen)) = &mut self.mission
                && p.mission_id == m.id
            {
                *seen = true;
                let fin = MissionState::try_from(p.state).is_ok_and(MissionState::is_final);
                if fin && self.ended_ns.is_none() {
                    self.ended_ns = Some(p.header.stamp_ns);
                }
                self.last = Some(p);
            }
        }
        if let Some((m, sent, seen)) = &mut self.mission
            && !*seen
            && sent.elapsed() > Duration::from_millis(300)
        {
            self.seq += 1;
            m.header = rt_core::frames::Header::new(agent::CONSOLE, self.seq, now_ns());
            let _ = services::publish(&self.missions, *m);
            *sent = Instant::now();
        }
    }

    fn run_mission(&mut self, m: &MissionFile) {
        self.next_id += 1;
        let frame = m.to_frame(self.next_id, now_ns(), agent::CONSOLE);
        self.mission = Some((frame, Instant::now() - Duration::from_secs(1), false));
        self.last = None;
        self.ended_ns = None;
        self.pump();
    }

    /// Pumps for `d`, calling `each` every millisecond or so.
    fn watch(&mut self, d: Duration, mut each: impl FnMut(&mut Self)) {
        let t0 = Instant::now();
        while t0.elapsed() < d {
            self.pump();
            each(self);
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    fn newest(&self) -> Option<PlantTruth> {
        self.samples.last().copied()
    }

    /// The truth samples stamped after `t_ns`.
    fn after(&self, t_ns: u64) -> impl Iterator<Item = &PlantTruth> {
        self.samples
            .iter()
            .filter(move |s| s.header.stamp_ns > t_ns)
    }
}

/// Base speed (m/s) and the fastest joint's speed (rad/s) between two truths.
fn speeds(a: &PlantTruth, b: &PlantTruth) -> (f64, f64) {
    let dt = (b.header.stamp_ns.saturating_sub(a.header.stamp_ns)) as f64 * 1e-9;
    if dt <= 0.0 {
        return (0.0, 0.0);
    }
    let v = (b.base_pose[0] - a.base_pose[0]).hypot(b.base_pose[1] - a.base_pose[1]) / dt;
    let w = rt_core::odometry::wrap_angle(b.base_pose[2] - a.base_pose[2]).abs() / dt;
    let qd = (0..6)
        .map(|k| (b.q[k] - a.q[k]).abs() / dt)
        .fold(0.0, f64::max);
    (v.max(w * 0.3), qd)
}

/// Whether the plant moves at the end of `samples` (over the last ~100 ms).
fn moving_now(samples: &[PlantTruth]) -> bool {
    let n = samples.len();
    if n < 6 {
        return false;
    }
    let (v, qd) = speeds(&samples[n - 6], &samples[n - 1]);
    v > 0.05 || qd > 0.05
}

/// The time (after `t0_ns`) from which the plant stayed still until the last sample, if
/// it came to rest before the last sample (see below).
fn standstill_after(w: &Watch, t0_ns: u64) -> Option<Duration> {
    let s: Vec<&PlantTruth> = w.after(t0_ns).collect();
    let end = s.last()?.header.stamp_ns;
    let mut last_moving = t0_ns;
    for p in s.windows(2) {
        let (v, qd) = speeds(p[0], p[1]);
        if v > STILL_V || qd > STILL_QD {
            last_moving = p[1].header.stamp_ns;
        }
    }
    // When the launcher stops everything after a fault, the plant's truth ends early: the
    // robot counts as still if it was still between the last truths (one 20 ms interval
    // at least); otherwise it must stay still for 100 ms.
    let ended = end + 500_000_000 < t0_ns + FROZEN.as_nanos() as u64;
    let still_for: u64 = if ended { 19_000_000 } else { 100_000_000 };
    (end.saturating_sub(last_moving) >= still_for)
        .then(|| Duration::from_nanos(last_moving - t0_ns))
}

/// How far the base travelled (m) and the joints turned (rad, the largest) after `t_ns`.
fn travel_after(w: &Watch, t_ns: u64) -> (f64, f64) {
    let s: Vec<&PlantTruth> = w.after(t_ns).collect();
    let (Some(a), Some(b)) = (s.first(), s.last()) else {
        return (0.0, 0.0);
    };
    let d = (b.base_pose[0] - a.base_pose[0]).hypot(b.base_pose[1] - a.base_pose[1]);
    let q = (0..6).map(|k| (b.q[k] - a.q[k]).abs()).fold(0.0, f64::max);
    (d, q)
}

/// The web console as the page drives it: ▲ held (direct mode), pings every 250 ms.
struct Drive {
    client: WebClient,
    last_cmd: Instant,
    last_ping: Instant,
    holding: bool,
    /// Session messages that said this client holds control / does not.
    held: u64,
    lost: u64,
    /// Times control went from held to not held.
    losses: u64,
    had_control: bool,
    /// Replies that refused a command.
    refused: u64,
    v: f64,
    w: f64,
}

impl Drive {
    fn open(sim: &Sim) -> Result<Self, String> {
        let pw = sim
            .password()
            .ok_or("no one-time password in the launcher's output")?;
        // The console's own process may still be binding its port at `robot up`.
        let t0 = Instant::now();
        let mut client = loop {
            match WebClient::login(sim.web_port, "operator", &pw) {
                Ok(c) => break c,
                Err(e) if t0.elapsed() > Duration::from_secs(15) => {
                    return Err(format!("web console login: {e}"));
                }
                Err(_) => std::thread::sleep(Duration::from_millis(100)),
            }
        };
        client
            .send(r#"{"t":"take"}"#)
            .map_err(|e| format!("take: {e}"))?;
        client
            .send(r#"{"t":"mode","mode":"direct"}"#)
            .map_err(|e| format!("mode: {e}"))?;
        Ok(Self {
            client,
            last_cmd: Instant::now(),
            last_ping: Instant::now(),
            holding: false,
            held: 0,
            lost: 0,
            losses: 0,
            had_control: false,
            refused: 0,
            v: 0.5,
            w: 0.0,
        })
    }

    /// Sends what the page sends now; reads what came. An error means the socket is gone.
    fn tick(&mut self) -> Result<(), String> {
        if self.holding && self.last_cmd.elapsed() >= Duration::from_millis(50) {
            let m = format!(r#"{{"t":"base","v":{},"w":{}}}"#, self.v, self.w);
            self.client.send(&m).map_err(|e| e.to_string())?;
            self.last_cmd = Instant::now();
        }
        if self.last_ping.elapsed() >= Duration::from_millis(250) {
            self.client
                .send(r#"{"t":"ping"}"#)
                .map_err(|e| e.to_string())?;
            self.last_ping = Instant::now();
        }
        for m in self.client.poll().map_err(|e| e.to_string())? {
            let Ok(v) = serde_json::from_str::<serde_json::Value>(&m) else {
                continue;
            };
            match v["t"].as_str() {
                Some("session") => match v["control"].as_bool() {
                    Some(true) => {
                        self.held += 1;
                        self.had_control = true;
                    }
                    Some(false) => {
                        self.lost += 1;
                        // A loss: the first session message without control after one with.
                        if std::mem::replace(&mut self.had_control, false) {
                            self.losses += 1;
                        }
                    }
                    None => {}
                },
                Some("reply") if v["ok"] == false => self.refused += 1,
                _ => {}
            }
        }
        Ok(())
    }

    fn release(&mut self) {
        self.holding = false;
        let _ = self.client.send(r#"{"t":"stop","part":"base"}"#);
    }
}

/// Words a launcher (or SA) line may use for a child that stopped answering.
const HANG_WORDS: [&str; 11] = [
    "hung",
    "hang",
    "stall",
    "silent",
    "heartbeat",
    "not respond",
    "unresponsive",
    "no status",
    "stopped publishing",
    "frozen",
    "no sign of life",
];

/// Whether `line` (lower case) names `name` as a word ("supervisor", not "supervisory").
fn names(line: &str, name: &str) -> bool {
    line.match_indices(name).any(|(i, _)| {
        let next = line[i + name.len()..].chars().next();
        let prev = line[..i].chars().next_back();
        !next.is_some_and(char::is_alphanumeric) && !prev.is_some_and(char::is_alphanumeric)
    })
}

/// One fault on one process mid-motion: `sig` is SIGKILL, or SIGSTOP (then SIGCONT after
/// [`FROZEN`]). Failed promises go to `fails`, figures to `figs`.
fn strike(id: &str, v: Victim, sig: i32, figs: &mut Figures, fails: &mut Vec<String>) {
    let kill = sig == SIGKILL;
    let what = format!(
        "{} of {}",
        if kill { "SIGKILL" } else { "SIGSTOP" },
        v.name()
    );
    let two_sites = matches!(v, Victim::OnboardGateway | Victim::OffboardGateway);
    let extra = ["--no-demo", "--world", "open_floor"];
    let up = Instant::now();
    let sim = match Sim::start(id, two_sites, &extra) {
        Ok(s) => s,
        Err(e) => {
            fails.push(format!("{what}: bring-up (same robot id as before): {e}"));
            return;
        }
    };
    figs.add(
        "bring-up to `robot up` (same id each time)",
        "s",
        up.elapsed().as_secs_f64(),
    );
    let mut w = Watch::new(id, two_sites);
    let motion = v.motion();
    let mut drive = None;
    match motion {
        Motion::BaseMission => w.run_mission(&base_mission()),
        Motion::ArmMission => w.run_mission(&arm_mission()),
        Motion::WebDrive => match Drive::open(&sim) {
            Ok(mut d) => {
                d.holding = true;
                drive = Some(d);
            }
            Err(e) => fails.push(format!("{what}: {e}")),
        },
    }
    // Mid-motion: moving for at least 0.5 s.
    let mut moving_since: Option<Instant> = None;
    let t0 = Instant::now();
    let mut drive_err = None;
    while t0.elapsed() < Duration::from_secs(40) {
        w.pump();
        if let Some(d) = drive.as_mut()
            && let Err(e) = d.tick()
        {
            drive_err = Some(e);
            break;
        }
        if moving_now(&w.samples) {
            if moving_since.get_or_insert_with(Instant::now).elapsed() > Duration::from_millis(500)
            {
                break;
            }
        } else {
            moving_since = None;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let moving = moving_since.is_some_and(|m| m.elapsed() > Duration::from_millis(500));
    if !moving {
        fails.push(format!(
            "{what}: the robot never moved ({motion:?}; {}; progress {:?})\n{}",
            drive_err.unwrap_or_default(),
            w.last.map(|p| p.state),
            tail(&sim.text(), 15)
        ));
        let _ = sim.stop();
        return;
    }
    let Some(pid) = sim.child(v) else {
        fails.push(format!("{what}: no child of the launcher is {}", v.name()));
        let _ = sim.stop();
        return;
    };
    let log_before = sim.text().len();
    w.keep_base = v == Victim::Plant;
    let struck = now_ns();
    signal_pid(pid, sig);
    let struck_at = Instant::now();
    let mut reported: Option<(Duration, String)> = None;
    let mut drive_dead = false;
    let mut last_look = Instant::now();
    w.watch(FROZEN, |_| {
        // The operator still holds ▲ (issue 18's finding 6: the commands went on).
        if let Some(d) = drive.as_mut()
            && !drive_dead
            && d.tick().is_err()
        {
            drive_dead = true;
        }
        if reported.is_none() && last_look.elapsed() > Duration::from_millis(20) {
            last_look = Instant::now();
            let text = sim.text();
            let new = text.get(log_before..).unwrap_or("");
            let found = new.lines().find(|l| {
                let low = l.to_lowercase();
                names(&low, v.name()) && (kill || HANG_WORDS.iter().any(|h| low.contains(h)))
            });
            if let Some(l) = found {
                reported = Some((struck_at.elapsed(), l.to_owned()));
            }
        }
    });
    // The robot stops: from the plant's truth (the plant itself: from OLMRA's commands).
    let stop_fig = format!("{what}: time to standstill");
    if v == Victim::Plant {
        let z = w.base_states.iter().find(|b| {
            b.header.stamp_ns > struck
                && b.cmd_left == 0.0
                && b.cmd_right == 0.0
                && b.flags & status::CARD_SILENT != 0
        });
        match z {
            Some(b) => {
                let t = Duration::from_nanos(b.header.stamp_ns - struck);
                figs.add(
                    &format!("{what}: OLMRA sees the cards silent, wheels commanded 0"),
                    "ms",
                    t.as_secs_f64() * 1e3,
                );
                if t > STOP_ASSERTED {
                    fails.push(format!(
                        "{what}: OLMRA commanded 0 only after {t:?} (target {STOP_TARGET:?})"
                    ));
                }
            }
            None => {
                figs.add(
                    &format!("{what}: OLMRA sees the cards silent, wheels commanded 0"),
                    "ms",
                    f64::NAN,
                );
                fails.push(format!(
                    "{what}: OLMRA never flagged CARD_SILENT with zero wheel commands in {FROZEN:?}"
                ));
            }
        }
    } else {
        match standstill_after(&w, struck) {
            Some(t) => {
                figs.add(&stop_fig, "ms", t.as_secs_f64() * 1e3);
                if t > STOP_ASSERTED {
                    fails.push(format!(
                        "{what}: standstill {:.0} ms after the signal (target {STOP_TARGET:?}, asserted {STOP_ASSERTED:?})",
                        t.as_secs_f64() * 1e3
                    ));
                }
            }
            None => {
                figs.add(&stop_fig, "ms", f64::NAN);
                let (d, q) = travel_after(&w, struck);
                let end = w
                    .newest()
                    .map_or(0, |t| t.header.stamp_ns.saturating_sub(struck));
                fails.push(format!(
                    "{what}: no standstill seen: the plant's truth {} (moved {d:.2} m, joints {q:.2} rad since the signal)",
                    if end + 500_000_000 < FROZEN.as_nanos() as u64 {
                        format!("ended {:.0} ms after the signal while still moving", end as f64 * MS)
                    } else {
                        format!("still moving {FROZEN:?} after the signal")
                    }
                ));
            }
        }
    }
    // What the launcher said.
    match &reported {
        Some((t, line)) => {
            figs.add(
                &format!("{what}: reported by the launcher"),
                "ms",
                t.as_secs_f64() * 1e3,
            );
            println!(
                "[{what}] launcher after {:.0} ms: {line}",
                t.as_secs_f64() * 1e3
            );
            if *t > Duration::from_secs(2) {
                fails.push(format!(
                    "{what}: the launcher reported it only after {t:?} (target 1 s)"
                ));
            }
        }
        None => {
            figs.add(&format!("{what}: reported by the launcher"), "ms", f64::NAN);
            fails.push(format!(
                "{what}: the launcher's output names no {} {} within {FROZEN:?}",
                if kill { "exit of" } else { "hang of" },
                v.name()
            ));
        }
    }
    // What the SA did with the mission.
    if motion != Motion::WebDrive {
        let line = match (w.last, w.ended_ns) {
            (Some(p), Some(e)) => format!(
                "mission {} ({}, agent {}) {:.0} ms after the signal",
                MissionState::try_from(p.state).map_or("?", MissionState::name),
                Detail::try_from(p.detail).map_or("?", Detail::name),
                p.agent,
                e.saturating_sub(struck) as f64 * MS
            ),
            (Some(p), None) => format!(
                "mission still {} after {FROZEN:?}",
                MissionState::try_from(p.state).map_or("?", MissionState::name)
            ),
            _ => "no progress".into(),
        };
        println!("[{what}] SA: {line}");
        let needed = !matches!(v, Victim::Sa | Victim::Web);
        if kill
            && needed
            && (w.ended_ns.is_none()
                || w.last.is_some_and(|p| p.state == MissionState::Done.code()))
        {
            fails.push(format!(
                "{what}: the SA did not end the mission within {FROZEN:?}: {line}"
            ));
        }
    }
    if !kill {
        // SIGCONT: the robot stays stopped, whatever the operator or the agents still send.
        let cont = now_ns();
        signal_pid(pid, SIGCONT);
        if let Some(d) = drive.as_mut() {
            d.release();
        }
        w.watch(Duration::from_millis(2500), |_| {});
        let (d, q) = travel_after(&w, cont);
        figs.add(&format!("{what}: base travel after SIGCONT"), "m", d);
        if v != Victim::Web && (d > 0.02 || q > 0.02) {
            fails.push(format!(
                "{what}: after SIGCONT the robot drove on ({d:.3} m, joints {q:.3} rad in 2.5 s)"
            ));
        }
    }
    let alive_after = sim.proc.child.id();
    let code = sim.stop();
    if code.is_none() {
        fails.push(format!(
            "{what}: the launcher (pid {alive_after}) did not stop within 20 s of Ctrl-C"
        ));
    }
}

fn strike_all(victims: &[Victim], sig: i32, title: &str) {
    let _g = serial();
    let t0 = Instant::now();
    let id = unique_robot("flt");
    let mut figs = Figures::default();
    let mut fails = Vec::new();
    for run in 0..fault_runs() {
        for &v in victims {
            println!("--- run {run}: {title}, {} ---", v.name());
            strike(&id, v, sig, &mut figs, &mut fails);
        }
    }
    // A last restart with the same id after the last fault: the robot comes up and moves.
    let two = victims
        .iter()
        .all(|v| matches!(v, Victim::OnboardGateway | Victim::OffboardGateway));
    match Sim::start(&id, two, &["--no-demo", "--world", "open_floor"]) {
        Ok(sim) => {
            let mut w = Watch::new(&id, two);
            w.run_mission(&base_mission());
            let t = Instant::now();
            while t.elapsed() < Duration::from_secs(40) && !moving_now(&w.samples) {
                w.pump();
                std::thread::sleep(Duration::from_millis(2));
            }
            if !moving_now(&w.samples) {
                fails.push("restart after the last fault: the robot does not move".into());
            }
            if sim.stop().is_none() {
                fails.push("restart after the last fault: Ctrl-C did not stop it".into());
            }
        }
        Err(e) => fails.push(format!("restart after the last fault: {e}")),
    }
    figs.print(title);
    println!(
        "FIGURE {title} | whole case | {:.0} s | runs {}",
        t0.elapsed().as_secs_f64(),
        fault_runs()
    );
    assert!(
        fails.is_empty(),
        "{} failed promise(s):\n- {}",
        fails.len(),
        fails.join("\n- ")
    );
}

const LOCAL: [Victim; 6] = [
    Victim::Olmra,
    Victim::Olara,
    Victim::Piloting,
    Victim::Sa,
    Victim::Web,
    Victim::Plant,
];

#[test]
fn sigkill_of_each_process_mid_motion_stops_the_robot_and_it_restarts_with_the_same_id() {
    strike_all(&LOCAL, SIGKILL, "sigkill");
}

#[test]
fn sigstop_of_each_process_mid_motion_stops_the_robot_and_sigcont_moves_nothing() {
    strike_all(&LOCAL, SIGSTOP, "sigstop");
}

const GATEWAYS: [Victim; 2] = [Victim::OnboardGateway, Victim::OffboardGateway];

#[test]
fn sigkill_of_each_gateway_mid_motion_over_two_sites_stops_the_robot() {
    strike_all(&GATEWAYS, SIGKILL, "gateway-sigkill");
}

#[test]
fn sigstop_of_each_gateway_mid_motion_over_two_sites_stops_the_robot() {
    strike_all(&GATEWAYS, SIGSTOP, "gateway-sigstop");
}

// ----------------------------------------------------------------------------------------
// A CPU hog at normal priority, twice the cores.
// ----------------------------------------------------------------------------------------

/// Counts lease expiries (rising edges of LEASE_EXPIRED) in base and arm states, on a
/// SCHED_FIFO thread so the hog cannot make the counter miss them.
struct LeaseWatch {
    stop: std::sync::Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<(u64, u64, u64)>>,
}

impl LeaseWatch {
    fn start(id: &str, domain: Option<&'static str>) -> Self {
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let (s, id) = (stop.clone(), id.to_owned());
        let thread = std::thread::spawn(move || {
            fifo_thread(10);
            let n = services::node_in(&format!("lease-{}", std::process::id()), domain).unwrap();
            let base = services::subscriber::<BaseStateTopic>(&n, &id).unwrap();
            let arm = services::subscriber::<ArmStateTopic>(&n, &id).unwrap();
            let (mut expiries, mut frames, mut watchdog) = (0, 0, 0);
            let (mut b_prev, mut a_prev, mut w_prev) = (false, false, false);
            while !s.load(Ordering::Relaxed) {
                while let Ok(Some(b)) = base.receive() {
                    frames += 1;
                    let f = b.payload().flags;
                    let e = f & status::LEASE_EXPIRED != 0;
                    expiries += u64::from(e && !b_prev);
                    b_prev = e;
                    let wd = f & status::WATCHDOG != 0;
                    watchdog += u64::from(wd && !w_prev);
                    w_prev = wd;
                }
                while let Ok(Some(a)) = arm.receive() {
                    let e = a.payload().flags & status::LEASE_EXPIRED != 0;
                    expiries += u64::from(e && !a_prev);
                    a_prev = e;
                }
                std::thread::sleep(Duration::from_millis(2));
            }
            (expiries, frames, watchdog)
        });
        Self {
            stop,
            thread: Some(thread),
        }
    }

    /// (lease expiries, base states seen, watchdog stops).
    fn finish(mut self) -> (u64, u64, u64) {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().unwrap().join().unwrap()
    }
}

/// Runs `robot sim <args>` to its end (`--duration 1`: it stops after the mission), under
/// the hog; its exit code and output.
fn run_to_end(id: &str, args: &[&str], timeout: Duration) -> (Option<i32>, String) {
    let web_port = free_tcp_port().to_string();
    let web = format!("127.0.0.1:{web_port}");
    let mut all = vec!["sim", "--robot", id, "--duration", "1", "--web", &web];
    all.extend_from_slice(args);
    let log = std::env::temp_dir().join(format!("faults-run-{id}.log"));
    let f = std::fs::File::create(&log).unwrap();
    let child = Command::new(ROBOT)
        .args(&all)
        .env("RUST_BACKTRACE", "0")
        .stdin(Stdio::null())
        .stdout(f.try_clone().unwrap())
        .stderr(f)
        .spawn()
        .unwrap();
    let mut p = Proc {
        name: all.join(" "),
        child,
    };
    let code = p.wait_exit(timeout);
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    let _ = std::fs::remove_file(&log);
    (code, text)
}

#[test]
fn under_a_cpu_hog_the_main_job_completes_with_no_lease_expiry() {
    let _g = serial();
    let mut figs = Figures::default();
    let mut fails = Vec::new();
    for run in 0..fault_runs() {
        let id = unique_robot("hogm");
        let leases = LeaseWatch::start(&id, None);
        let hog = Hog::twice_the_cores();
        let t0 = Instant::now();
        // The README's main job: Fig. 9 in table_far, web console on.
        let (code, text) = run_to_end(&id, &[], Duration::from_secs(300));
        let took = t0.elapsed().as_secs_f64();
        drop(hog);
        let (expiries, frames, _) = leases.finish();
        figs.add(
            "main job under the hog: lease expiries",
            "",
            expiries as f64,
        );
        figs.add("main job under the hog: duration", "s", took);
        println!(
            "run {run}: exit {code:?} in {took:.1} s, {expiries} lease expiries, {frames} base states"
        );
        if code != Some(0) {
            fails.push(format!(
                "run {run}: the main job did not complete under the hog (exit {code:?}):\n{}",
                tail(&text, 20)
            ));
        }
        if expiries > 0 {
            fails.push(format!("run {run}: {expiries} lease expiries (target 0)"));
        }
    }
    figs.print("hog-main-job");
    assert!(fails.is_empty(), "{}", fails.join("\n"));
}

/// Counts the base states seen on one domain's `base/state` by sequence number, on a
/// SCHED_FIFO thread: (unique seqs, first, last).
fn seq_counter(
    id: &str,
    domain: &'static str,
    stop: std::sync::Arc<AtomicBool>,
) -> std::thread::JoinHandle<Vec<u64>> {
    let id = id.to_owned();
    std::thread::spawn(move || {
        fifo_thread(10);
        let n = services::node_in(
            &format!("seq-{domain}-{}", std::process::id()),
            Some(domain),
        )
        .unwrap();
        let sub = services::subscriber::<BaseStateTopic>(&n, &id).unwrap();
        let mut seqs = Vec::new();
        while !stop.load(Ordering::Relaxed) {
            while let Ok(Some(b)) = sub.receive() {
                if b.payload().header.sender == agent::OLMRA {
                    seqs.push(b.payload().header.seq);
                }
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        seqs
    })
}

/// Loss (fraction) of a sequence of seqs over its own span.
fn loss(seqs: &[u64], lo: u64, hi: u64) -> (f64, usize) {
    let mut s: Vec<u64> = seqs
        .iter()
        .copied()
        .filter(|q| (lo..=hi).contains(q))
        .collect();
    s.sort_unstable();
    s.dedup();
    let span = (hi - lo + 1) as f64;
    (1.0 - s.len() as f64 / span, s.len())
}

#[test]
fn under_a_cpu_hog_a_two_site_tour_completes_and_the_gateway_loses_at_most_1_percent() {
    let _g = serial();
    let mut figs = Figures::default();
    let mut fails = Vec::new();
    for run in 0..fault_runs() {
        let id = unique_robot("hog2");
        let leases = LeaseWatch::start(&id, Some(ONBOARD_DOMAIN));
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let on = seq_counter(&id, ONBOARD_DOMAIN, stop.clone());
        let off = seq_counter(&id, OFFBOARD_DOMAIN, stop.clone());
        let hog = Hog::twice_the_cores();
        let t0 = Instant::now();
        let (code, text) = run_to_end(&id, &["--two-sites"], Duration::from_secs(300));
        let took = t0.elapsed().as_secs_f64();
        drop(hog);
        stop.store(true, Ordering::Relaxed);
        let (on, off) = (on.join().unwrap(), off.join().unwrap());
        let (expiries, _, _) = leases.finish();
        figs.add(
            "two-site tour under the hog: lease expiries",
            "",
            expiries as f64,
        );
        figs.add("two-site tour under the hog: duration", "s", took);
        if code != Some(0) {
            fails.push(format!(
                "run {run}: the two-site tour did not complete under the hog (exit {code:?}):\n{}",
                tail(&text, 20)
            ));
        }
        if expiries > 0 {
            fails.push(format!("run {run}: {expiries} lease expiries (target 0)"));
        }
        // The span the off-board side saw (the link is up), compared on both sides.
        match (off.iter().min(), off.iter().max()) {
            (Some(&lo), Some(&hi)) if hi > lo + 1000 => {
                let (l_off, n_off) = loss(&off, lo, hi);
                let (l_on, n_on) = loss(&on, lo, hi);
                println!(
                    "run {run}: base/state seq {lo}..{hi}: off-board got {n_off} ({:.2} % lost), on-board (the test's own reader) {n_on} ({:.2} % lost)",
                    l_off * 100.0,
                    l_on * 100.0
                );
                figs.add(
                    "state-frame loss through the gateway under the hog",
                    "%",
                    l_off * 100.0,
                );
                figs.add(
                    "state-frame loss of the test's on-board reader (control)",
                    "%",
                    l_on * 100.0,
                );
                if l_off > 0.01 {
                    fails.push(format!(
                        "run {run}: the gateway lost {:.2} % of base/state frames under the hog (target ≤ 1 %; the on-board reader lost {:.2} %)",
                        l_off * 100.0,
                        l_on * 100.0
                    ));
                }
            }
            _ => fails.push(format!(
                "run {run}: too few base states off-board to measure a loss ({})",
                off.len()
            )),
        }
    }
    figs.print("hog-two-sites");
    assert!(fails.is_empty(), "{}", fails.join("\n"));
}

#[test]
fn under_a_cpu_hog_the_web_console_keeps_control_while_it_drives() {
    let _g = serial();
    let secs: u64 = std::env::var("ROBUTER_FAULT_DRIVE_S")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(30);
    let mut figs = Figures::default();
    let mut fails = Vec::new();
    for run in 0..fault_runs() {
        let id = unique_robot("hogw");
        let sim = match Sim::start(&id, false, &["--no-demo", "--world", "open_floor"]) {
            Ok(s) => s,
            Err(e) => panic!("{e}"),
        };
        let mut w = Watch::new(&id, false);
        let leases = LeaseWatch::start(&id, None);
        let mut d = Drive::open(&sim).expect("web console");
        // Control is ours before the hog starts.
        let t = Instant::now();
        while d.held == 0 && t.elapsed() < Duration::from_secs(5) {
            d.tick().unwrap();
            std::thread::sleep(Duration::from_millis(5));
        }
        assert!(d.held > 0, "the web console never gave this client control");
        let hog = Hog::twice_the_cores();
        // Drive a square-ish loop in the hall: 3 s ahead at half speed, 2 s turning.
        d.v = 0.5;
        d.holding = true;
        let t0 = Instant::now();
        let mut broken = None;
        let mut moving_frames = (0u64, 0u64);
        w.watch(Duration::from_secs(secs), |w| {
            let phase = t0.elapsed().as_millis() % 5000;
            (d.v, d.w) = if phase < 3000 { (0.5, 0.0) } else { (0.0, 0.6) };
            if broken.is_none()
                && let Err(e) = d.tick()
            {
                broken = Some(e);
            }
            let n = w.samples.len();
            if n >= 2 && n % 5 == 0 {
                moving_frames.1 += 1;
                moving_frames.0 += u64::from(moving_now(&w.samples));
            }
        });
        d.release();
        drop(hog);
        let lost_episodes = d.losses;
        let (_, _, watchdog) = leases.finish();
        // The path driven (the loop comes back near its start).
        let travelled: f64 = w
            .samples
            .windows(2)
            .map(|p| {
                (p[1].base_pose[0] - p[0].base_pose[0]).hypot(p[1].base_pose[1] - p[0].base_pose[1])
            })
            .sum();
        println!(
            "run {run}: {secs} s held under the hog: control lost {lost_episodes} times ({} session messages without control, {} with), {} refused, {watchdog} watchdog stops while held, moving in {}/{} checks, {travelled:.2} m driven",
            d.lost, d.held, d.refused, moving_frames.0, moving_frames.1
        );
        figs.add(
            "console drive under the hog: control losses",
            "",
            lost_episodes as f64,
        );
        figs.add(
            "console drive under the hog: watchdog stops while held",
            "",
            watchdog as f64,
        );
        figs.add(
            "console drive under the hog: refused commands",
            "",
            d.refused as f64,
        );
        if let Some(e) = broken {
            fails.push(format!("run {run}: the WebSocket broke: {e}"));
        }
        if lost_episodes > 0 || d.lost > 0 {
            fails.push(format!(
                "run {run}: the console lost control {lost_episodes} times under the hog (target 0)"
            ));
        }
        if watchdog > 0 {
            fails.push(format!(
                "run {run}: {watchdog} watchdog stops while the button was held (the repeats came late)"
            ));
        }
        if d.refused > 0 {
            fails.push(format!("run {run}: {} commands refused", d.refused));
        }
        let _ = sim.stop();
    }
    figs.print("hog-console-drive");
    assert!(fails.is_empty(), "{}", fails.join("\n"));
}

// ----------------------------------------------------------------------------------------
// Random frames on every command and request service.
// ----------------------------------------------------------------------------------------

/// Opens a publisher on topic `T` and sends `n` random frames, half of them with a fresh
/// stamp (so more than the freshness check is reached); `Err` when no publisher fits.
fn flood<T: Topic>(
    node: &iceoryx2::node::Node<Ipc>,
    id: &str,
    n: usize,
    rng: &mut Rng,
    fresh: impl Fn(&mut T::Frame, u64),
) -> Result<(), String>
where
    T::Frame: Default,
{
    let p = services::publisher::<T>(node, id).map_err(|e| e.to_string())?;
    for k in 0..n {
        let mut f: T::Frame = random_frame(rng);
        if k % 2 == 0 {
            fresh(&mut f, now_ns());
        }
        services::publish(&p, f).map_err(|e| format!("{e:?}"))?;
        std::thread::sleep(Duration::from_micros(500));
    }
    Ok(())
}

#[test]
fn random_frames_on_every_command_and_request_service_move_nothing_and_kill_nothing() {
    let _g = serial();
    let seed = Rng::seed_from_env();
    println!("seed {seed} (ROBUTER_FAULT_SEED={seed} replays it)");
    let mut rng = Rng::new(seed);
    let id = unique_robot("rnd");
    let sim = Sim::start(&id, false, &["--no-demo", "--world", "open_floor"]).unwrap();
    let mut w = Watch::new(&id, false);
    let n = services::node_in(&format!("rnd-{}", std::process::id()), None).unwrap();
    let statuses: Vec<(&str, Sub<AgentStatus>)> = vec![
        (
            "OLMRA",
            services::subscriber::<BaseStatusTopic>(&n, &id).unwrap(),
        ),
        (
            "OLARA",
            services::subscriber::<ArmStatusTopic>(&n, &id).unwrap(),
        ),
        (
            "PLMRA",
            services::subscriber::<PlmraStatusTopic>(&n, &id).unwrap(),
        ),
        (
            "PLARA",
            services::subscriber::<PlaraStatusTopic>(&n, &id).unwrap(),
        ),
        (
            "SA",
            services::subscriber::<SaStatusTopic>(&n, &id).unwrap(),
        ),
    ];
    w.watch(Duration::from_secs(2), |_| {});
    let start = w.newest().expect("plant truth");
    let per_service = 1000 * fault_runs();
    let mut fails = Vec::new();
    let mut refused_pub = Vec::new();
    let fresh_hdr = |h: &mut rt_core::frames::Header, t: u64| h.stamp_ns = t;
    let results = [
        (
            "base/command",
            flood::<BaseCommandTopic>(&n, &id, per_service, &mut rng, |f: &mut BaseCommand, t| {
                fresh_hdr(&mut f.header, t)
            }),
        ),
        (
            "arm/command",
            flood::<ArmCommandTopic>(&n, &id, per_service, &mut rng, |f: &mut ArmCommand, t| {
                fresh_hdr(&mut f.header, t)
            }),
        ),
        (
            "plara/request",
            flood::<PlaraRequestTopic>(&n, &id, per_service, &mut rng, |f: &mut Request, t| {
                fresh_hdr(&mut f.header, t)
            }),
        ),
        (
            "plmra/request",
            flood::<PlmraRequestTopic>(&n, &id, per_service, &mut rng, |f: &mut Request, t| {
                fresh_hdr(&mut f.header, t)
            }),
        ),
        (
            "sa/mission",
            flood::<MissionTopic>(&n, &id, per_service, &mut rng, |f: &mut Mission, t| {
                fresh_hdr(&mut f.header, t)
            }),
        ),
        (
            "sa/command",
            flood::<SaCommandTopic>(&n, &id, per_service, &mut rng, |f: &mut SaCommand, t| {
                fresh_hdr(&mut f.header, t)
            }),
        ),
    ];
    for (svc, r) in &results {
        match r {
            Ok(()) => println!("{svc}: {per_service} random frames sent"),
            Err(e) => {
                println!("{svc}: NOT SENT: {e}");
                refused_pub.push(format!("{svc}: {e}"));
            }
        }
    }
    // Let every process take what came, then judge.
    w.watch(Duration::from_secs(2), |_| {});
    let end = w.newest().expect("plant truth");
    let moved =
        (end.base_pose[0] - start.base_pose[0]).hypot(end.base_pose[1] - start.base_pose[1]);
    let turned = (0..6)
        .map(|k| (end.q[k] - start.q[k]).abs())
        .fold(0.0, f64::max);
    println!("base moved {:.4} mm, joints {turned:.2e} rad", moved * 1e3);
    if moved > 1e-3 || turned > 1e-3 {
        fails.push(format!(
            "the robot moved: base {moved:.4} m, joints {turned:.4} rad"
        ));
    }
    for v in LOCAL {
        if sim.child(v).is_none_or(|p| !alive(p)) {
            fails.push(format!("{} died", v.name()));
        }
    }
    // Healthy: each agent still publishes its status.
    std::thread::sleep(Duration::from_millis(1500));
    for (name, s) in &statuses {
        if services::take_newest(s)
            .is_none_or(|st| now_ns().saturating_sub(st.header.stamp_ns) > 2_000_000_000)
        {
            fails.push(format!("{name} published no fresh status after the flood"));
        }
    }
    let text = sim.text();
    if text.contains("panicked at") {
        fails.push(format!("a process panicked:\n{}", tail(&text, 20)));
    }
    if sim.stop().is_none() {
        fails.push("the launcher did not stop on Ctrl-C after the flood".into());
    }
    if !refused_pub.is_empty() {
        fails.push(format!(
            "no publisher for the test on: {} (robot sim's own processes hold every one)",
            refused_pub.join("; ")
        ));
    }
    assert!(fails.is_empty(), "{}", fails.join("\n"));
}

// ----------------------------------------------------------------------------------------
// Mutated files passed to the processes' command lines, and a time-jump trace.
// ----------------------------------------------------------------------------------------

/// How a command ended: exit code (None: killed at the timeout), stderr + stdout, peak RSS.
struct Ran {
    code: Option<i32>,
    out: String,
    peak_rss: u64,
    took: Duration,
}

/// A command whose memory passes this is killed (and counts as not ending).
const RSS_CAP: u64 = 2_000_000_000;

/// Runs `robot <args>` with a timeout, sampling its memory.
fn run_cli(args: &[&str], timeout: Duration) -> Ran {
    let out_path = std::env::temp_dir().join(format!(
        "faults-cli-{}-{}.txt",
        std::process::id(),
        now_ns()
    ));
    let f = std::fs::File::create(&out_path).unwrap();
    let mut child = Command::new(ROBOT)
        .args(args)
        // What a user sees: the message, not a backtrace.
        .env("RUST_BACKTRACE", "0")
        .env("RUST_LIB_BACKTRACE", "0")
        .stdin(Stdio::null())
        .stdout(f.try_clone().unwrap())
        .stderr(f)
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let pid = child.id() as i32;
    let mut peak = 0;
    let code = loop {
        if let Ok(Some(st)) = child.try_wait() {
            break Some(st.code().unwrap_or(-1));
        }
        if t0.elapsed() > timeout {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        peak = peak.max(rss_bytes(pid).unwrap_or(0));
        if peak > RSS_CAP {
            // Far past any bound: stop it before it takes the machine.
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let out = String::from_utf8_lossy(&std::fs::read(&out_path).unwrap_or_default()).into_owned();
    let _ = std::fs::remove_file(&out_path);
    Ran {
        code,
        out,
        peak_rss: peak,
        took: t0.elapsed(),
    }
}

/// One mutation of a text file, and the words a clear error about it may name.
fn mutate(rng: &mut Rng, text: &[u8]) -> (Vec<u8>, String, Vec<String>) {
    let lines: Vec<&[u8]> = text.split(|b| *b == b'\n').collect();
    // A line with `key = value`, away from comments.
    let keyed: Vec<usize> = lines
        .iter()
        .enumerate()
        .filter(|(_, l)| {
            let s = String::from_utf8_lossy(l);
            let t = s.trim_start();
            !t.starts_with('#') && t.contains('=')
        })
        .map(|(i, _)| i)
        .collect();
    let pick = if keyed.is_empty() {
        rng.below(lines.len())
    } else {
        keyed[rng.below(keyed.len())]
    };
    let line = String::from_utf8_lossy(lines[pick]).into_owned();
    let key = line.split('=').next().unwrap_or("").trim().to_owned();
    let mut where_ = vec!["line".to_owned()];
    if !key.is_empty() {
        where_.push(key.clone());
    }
    let join = |ls: Vec<Vec<u8>>| ls.join(&b'\n');
    let mut owned: Vec<Vec<u8>> = lines.iter().map(|l| l.to_vec()).collect();
    let kind = rng.below(8);
    let what = match kind {
        0 => {
            let bad = [
                "-1", "1e308", "nan", "inf", "\"x\"", "[]", "0", "-1e9", "[1e400]", "{}",
            ][rng.below(10)];
            owned[pick] = format!("{key} = {bad}").into_bytes();
            format!("line {} `{key}` = {bad}", pick + 1)
        }
        1 => {
            owned.remove(pick);
            format!("line {} (`{key}`) deleted", pick + 1)
        }
        2 => {
            owned.insert(pick, lines[pick].to_vec());
            format!("line {} (`{key}`) twice", pick + 1)
        }
        3 => {
            owned[pick] = line.replacen(&key, &format!("{key}_typo"), 1).into_bytes();
            where_.push(format!("{key}_typo"));
            format!("line {}: key `{key}` renamed", pick + 1)
        }
        4 => {
            let l = &mut owned[pick];
            if !l.is_empty() {
                let i = rng.below(l.len());
                l[i] = (rng.next_u64() & 0x7f) as u8;
            }
            format!("line {}: a byte changed", pick + 1)
        }
        5 => {
            owned[pick].push(0xFF);
            format!("line {}: a non-UTF-8 byte", pick + 1)
        }
        6 => {
            let cut = rng.below(text.len().max(1));
            // What is cut off may be a whole key: "missing key `k`" names it.
            let where_ = ["line", "missing", "key"].map(String::from).to_vec();
            return (text[..cut].to_vec(), format!("cut at byte {cut}"), where_);
        }
        _ => {
            owned[pick] = format!("{line} = 1").into_bytes();
            format!("line {}: `= 1` appended", pick + 1)
        }
    };
    (join(owned), what, where_)
}

/// Verdict on one run of a command on a mutated file.
fn judge(
    r: &Ran,
    file: &Path,
    where_: &[String],
    what: &str,
    fails: &mut Vec<String>,
) -> &'static str {
    let name = file.file_name().unwrap().to_string_lossy();
    if r.out.contains("panicked at") {
        fails.push(format!("{what}: PANIC\n{}", tail(&r.out, 8)));
        return "panic";
    }
    match r.code {
        None => {
            fails.push(format!("{what}: no end within {:?} (hang)", r.took));
            "hang"
        }
        Some(0) => "accepted",
        Some(_) => {
            let low = r.out.to_lowercase();
            let names_file = r.out.contains(&*name);
            let names_where = where_.iter().any(|w| low.contains(&w.to_lowercase()));
            if names_file && names_where {
                "refused clearly"
            } else {
                fails.push(format!(
                    "{what}: the error names {} {}:\n{}",
                    if names_file {
                        "the file but not"
                    } else {
                        "neither the file nor"
                    },
                    where_.join(" / "),
                    tail(&r.out, 6)
                ));
                "unclear error"
            }
        }
    }
}

#[test]
fn mutated_knowledge_bases_missions_worlds_site_files_and_traces_give_a_clear_error_and_no_panic_or_hang()
 {
    let _g = serial();
    let seed = Rng::seed_from_env();
    println!("seed {seed} (ROBUTER_FAULT_SEED={seed} replays it)");
    let mut rng = Rng::new(seed);
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let dir = std::env::temp_dir().join(format!("faults-mut-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    // Site files with their certificates, as `gateway certs` makes them.
    let sites = dir.join("sites");
    let (on_site, _) = robot::two_sites::make(&sites, "tmut", free_tcp_port()).unwrap();
    let per_kind = 12 * fault_runs();
    let mut fails = Vec::new();
    let mut tally: std::collections::BTreeMap<(String, &'static str), usize> = Default::default();
    let trace_src = root.join("harness/golden/open_floor.log");
    let trace_text = std::fs::read(&trace_src).unwrap();
    // A shorter trace: its first 3,000 lines (the replays stay quick).
    let short: Vec<&[u8]> = trace_text.split(|b| *b == b'\n').take(3000).collect();
    let short = short.join(&b'\n');
    type Args = fn(&Path, &Path) -> Vec<String>;
    let kinds: [(&str, Vec<u8>, &str, Args, Duration); 6] = [
        (
            "knowledge base",
            std::fs::read(root.join("config/robuter.toml")).unwrap(),
            "toml",
            |f, _| vec!["--config".into(), f.display().to_string(), "busload".into()],
            Duration::from_secs(20),
        ),
        (
            "mission",
            std::fs::read(root.join("missions/pick_and_show.toml")).unwrap(),
            "toml",
            |f, _| {
                vec![
                    "supervisor".into(),
                    "mission".into(),
                    "check".into(),
                    f.display().to_string(),
                    "--world".into(),
                    "table_near".into(),
                ]
            },
            Duration::from_secs(20),
        ),
        (
            "world",
            std::fs::read(root.join("worlds/table_far.toml")).unwrap(),
            "toml",
            |f, _| {
                vec![
                    "supervisor".into(),
                    "mission".into(),
                    "check".into(),
                    "reach_object".into(),
                    "--world".into(),
                    f.display().to_string(),
                ]
            },
            Duration::from_secs(20),
        ),
        (
            "site file",
            std::fs::read(&on_site).unwrap(),
            "toml",
            // A valid site file starts the gateway (it then runs until stopped).
            |f, _| {
                vec![
                    "gateway".into(),
                    "run".into(),
                    "--config".into(),
                    f.display().to_string(),
                ]
            },
            Duration::from_secs(4),
        ),
        (
            "trace (plant replay)",
            short.clone(),
            "log",
            |f, o| {
                vec![
                    "sim-plant".into(),
                    "replay".into(),
                    "--trace".into(),
                    f.display().to_string(),
                    "--out".into(),
                    o.display().to_string(),
                ]
            },
            Duration::from_secs(30),
        ),
        (
            "trace (controller replay)",
            short,
            "log",
            |f, o| {
                vec![
                    "harness".into(),
                    "replay".into(),
                    "--role".into(),
                    "base".into(),
                    "--trace".into(),
                    f.display().to_string(),
                    "--out".into(),
                    o.display().to_string(),
                ]
            },
            Duration::from_secs(30),
        ),
    ];
    for (kind, original, ext, args, timeout) in &kinds {
        for k in 0..per_kind {
            let (text, what, where_) = mutate(&mut rng, original);
            // Site files name their certificates relative to their own folder.
            let file = if *kind == "site file" {
                sites.join(format!("mut{k}.{ext}"))
            } else {
                dir.join(format!("mut-{}-{k}.{ext}", kind.replace(' ', "-")))
            };
            std::fs::write(&file, &text).unwrap();
            let out = dir.join(format!("out{k}.log"));
            let a = args(&file, &out);
            let a: Vec<&str> = a.iter().map(String::as_str).collect();
            let r = run_cli(&a, *timeout);
            let verdict = if *kind == "site file" && r.code.is_none() {
                // Still running after the timeout: the gateway took the file and runs.
                if r.out.contains("panicked at") {
                    judge(&r, &file, &where_, &format!("{kind}: {what}"), &mut fails)
                } else {
                    "accepted (gateway runs)"
                }
            } else {
                judge(&r, &file, &where_, &format!("{kind}: {what}"), &mut fails)
            };
            *tally.entry((kind.to_string(), verdict)).or_default() += 1;
        }
    }
    for ((kind, verdict), n) in &tally {
        println!("FIGURE mutated files | {kind} | {verdict} | {n}");
    }
    let _ = std::fs::remove_dir_all(&dir);
    assert!(
        fails.is_empty(),
        "{} of the mutated files were mishandled:\n- {}",
        fails.len(),
        fails.join("\n- ")
    );
}

#[test]
fn a_trace_with_a_time_jump_is_refused_or_skipped_quickly_with_bounded_memory() {
    let _g = serial();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let text = std::fs::read_to_string(root.join("harness/golden/open_floor.log")).unwrap();
    let mut lines: Vec<String> = text.lines().take(3000).map(str::to_owned).collect();
    // One digit inserted in one timestamp halfway: `(1700000012.345678)` becomes
    // `(17000000012.345678)`, a valid line centuries later.
    let at = lines.len() / 2;
    let l = &lines[at];
    assert!(l.starts_with('('), "{l}");
    lines[at] = format!("(1{}", &l[1..]);
    let dir = std::env::temp_dir().join(format!("faults-jump-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let trace = dir.join("jump.log");
    let mut f = std::fs::File::create(&trace).unwrap();
    for l in &lines {
        writeln!(f, "{l}").unwrap();
    }
    drop(f);
    let out = dir.join("out.log");
    let (t, o) = (trace.display().to_string(), out.display().to_string());
    let mut figs = Figures::default();
    let mut fails = Vec::new();
    for _ in 0..fault_runs() {
        for (name, args) in [
            (
                "sim-plant replay",
                vec!["sim-plant", "replay", "--trace", &t, "--out", &o],
            ),
            (
                "harness replay",
                vec![
                    "harness", "replay", "--role", "base", "--trace", &t, "--out", &o,
                ],
            ),
        ] {
            let r = run_cli(&args, Duration::from_secs(30));
            let mb = r.peak_rss as f64 / 1e6;
            figs.add(&format!("{name}: time"), "s", r.took.as_secs_f64());
            figs.add(&format!("{name}: peak RSS"), "MB", mb);
            println!(
                "{name}: exit {:?} after {:.2} s, peak RSS {mb:.0} MB: {}",
                r.code,
                r.took.as_secs_f64(),
                tail(&r.out, 3)
            );
            let low = r.out.to_lowercase();
            let line_no = format!("line {}", at + 1);
            match r.code {
                None => fails.push(format!(
                    "{name}: still replaying after 30 s (peak RSS {mb:.0} MB)"
                )),
                Some(0) => {
                    if !["gap", "jump", "skip"].iter().any(|w| low.contains(w)) {
                        fails.push(format!("{name}: replayed the jump without a warning"));
                    }
                }
                Some(_) => {
                    if !low.contains(&line_no) {
                        fails.push(format!(
                            "{name}: refused without naming {line_no}: {}",
                            tail(&r.out, 3)
                        ));
                    }
                }
            }
            if r.out.contains("panicked at") {
                fails.push(format!("{name}: panicked"));
            }
            if mb > 256.0 {
                fails.push(format!("{name}: peak RSS {mb:.0} MB (bound 256 MB)"));
            }
        }
    }
    figs.print("time-jump trace");
    let _ = std::fs::remove_dir_all(&dir);
    assert!(fails.is_empty(), "{}", fails.join("\n"));
}
