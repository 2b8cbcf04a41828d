//! Sane bounds, as deployed: absurd mission targets are "Mission impossible" before
//! anything moves (the SA against the knowledge base's site, PLMRA against its map), OLMRA
//! refuses a TARGET beyond its range, Ctrl-C on `supervisor mission run` aborts the mission
//! in the SA, and a trace whose time jumps is refused naming the line, in bounded memory,
//! without hanging. The judge is the plant's ground truth.
//!
//! The robot tests take a lock and run one at a time (RT loops share two cores).

use harness::lockstep::{Lockstep, LockstepOptions};
use rt_core::config::KnowledgeBase;
use rt_core::frames::{MissionProgress, PlantTruth, Request};
use rt_core::odometry::Pose2;
use rt_core::requests::{Detail, FrameRef, MissionState, Outcome, RequestKind};
use rt_core::services::{self, BaseStateTopic, MissionProgressTopic, PlantTruthTopic, Sub};
use rt_core::world::World;
use std::sync::Mutex;
use std::time::{Duration, Instant};
use supervisor::console::{Console, Piloting, SaConsole, final_line, report_line};
use supervisor::mission::MissionFile;
use system_tests::{Proc, SIGINT, node, unique_robot, wait_for};

/// The `robot` binary (launcher and every role), built for the tests.
const ROBOT: &str = env!("CARGO_BIN_EXE_robot-test");

static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// The robot as deployed, every process on its own, PLMRA with the world as its map.
struct Robot {
    id: String,
    _procs: Vec<Proc>,
}

fn bring_up(tag: &str, world: &str) -> Robot {
    let id = unique_robot(tag);
    let w = World::resolve(world).expect("shipped world");
    let (x, y, t) = (
        w.start.x.to_string(),
        w.start.y.to_string(),
        w.start.theta.to_degrees().to_string(),
    );
    let procs = vec![
        Proc::robot(
            ROBOT,
            &["sim-plant", "run", "--world", world, "--robot", &id],
        ),
        Proc::robot(
            ROBOT,
            &[
                "operative",
                "base",
                "--robot",
                &id,
                "--initial-pose",
                &x,
                &y,
                &t,
            ],
        ),
        Proc::robot(ROBOT, &["operative", "arm", "--robot", &id]),
        Proc::robot(ROBOT, &["piloting", "both", "--map", world, "--robot", &id]),
        Proc::robot(ROBOT, &["supervisor", "run", "--robot", &id]),
    ];
    Robot { id, _procs: procs }
}

/// The newest plant truth.
struct Truth {
    _node: iceoryx2::node::Node<services::Ipc>,
    sub: Sub<PlantTruth>,
    last: Option<PlantTruth>,
}

impl Truth {
    fn new(robot: &str) -> Self {
        let n = node(&format!("bounds-{robot}"));
        let sub = services::subscriber::<PlantTruthTopic>(&n, robot).unwrap();
        let first = wait_for::<PlantTruthTopic>(&sub, Duration::from_secs(20), |_| true)
            .expect("the plant publishes its truth");
        Self {
            _node: n,
            sub,
            last: Some(first),
        }
    }

    fn now(&mut self) -> PlantTruth {
        if let Some(t) = services::take_newest(&self.sub) {
            self.last = Some(t);
        }
        self.last.unwrap()
    }
}

fn travel(a: &PlantTruth, b: &PlantTruth) -> f64 {
    (a.base_pose[0] - b.base_pose[0]).hypot(a.base_pose[1] - b.base_pose[1])
}

fn joints_moved(a: &PlantTruth, b: &PlantTruth) -> f64 {
    (0..6).map(|k| (a.q[k] - b.q[k]).abs()).fold(0.0, f64::max)
}

/// The SA's console once the SA has heard from every agent.
fn sa_ready(robot: &str) -> SaConsole {
    let mut sa = SaConsole::open(robot).unwrap();
    sa.wait_for_sa(Duration::from_secs(20)).unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    sa
}

/// A mission file (parsed, not checked: what an outside client may send).
fn mission(name: &str, steps: &str) -> (MissionFile, std::path::PathBuf) {
    let p = std::env::temp_dir().join(format!("{name}-{}.toml", std::process::id()));
    std::fs::write(&p, format!("[mission]\nname = \"{name}\"\n{steps}")).unwrap();
    (MissionFile::load(&p).unwrap(), p)
}

#[test]
fn absurd_go_to_missions_are_impossible_and_nothing_moves() {
    let _g = serial();
    // table_far: PLMRA knows the hall's walls.
    let r = bring_up("bounds", "table_far");
    let mut truth = Truth::new(&r.id);
    let start = truth.now();
    let mut sa = sa_ready(&r.id);
    let cases = [
        // Far outside the knowledge base's site: refused by the SA at acceptance.
        (
            "million",
            "[[step]]\ndo = \"go_to\"\npose = [1e6, 1e6, 0.0]\n",
            None,
        ),
        (
            "e300",
            "[[step]]\ndo = \"go_to\"\npose = [1e300, 0.0, 0.0]\n",
            None,
        ),
        (
            "point",
            "[[step]]\ndo = \"move_gripper\"\npoint = [3.0, 1e7, 0.8]\n",
            None,
        ),
        // Inside the site, outside the hall's walls: PLMRA refuses it against its map,
        // at acceptance, before the locate step moves the arm.
        (
            "outside_walls",
            "[[step]]\ndo = \"locate\"\nobject = 1\n[[step]]\ndo = \"go_to\"\npose = [30.0, 0.0, 0.0]\n",
            Some(1),
        ),
    ];
    for (name, steps, at) in cases {
        let (m, path) = mission(name, steps);
        let _ = std::fs::remove_file(path);
        let t0 = Instant::now();
        let end = sa.run(&m, |_| {}).unwrap();
        let line = final_line(&end, &m.steps);
        println!("{name}: {line} ({:.2} s)", t0.elapsed().as_secs_f64());
        assert_eq!(end.state, MissionState::Impossible, "{name}: {line}");
        assert_eq!(end.detail, Detail::OutOfBounds, "{name}: {line}");
        // A refusal at acceptance names the step in the SA's log only; PLMRA's names it.
        if let Some(at) = at {
            assert_eq!(end.step, at, "{name}: the step named");
        }
        assert!(line.contains("outside the site's bounds"), "{line}");
        std::thread::sleep(Duration::from_millis(500));
        let now = truth.now();
        assert!(
            travel(&start, &now) < 0.002,
            "{name}: the base moved {:.4} m",
            travel(&start, &now)
        );
        assert!(
            joints_moved(&start, &now) < 1e-3,
            "{name}: the arm moved before the decision"
        );
    }
    // PLMRA itself refuses a MOVE_BASE and a PLACE_BASE outside its map's walls.
    let mut c = Console::open(&r.id).unwrap();
    for (kind, target) in [
        (RequestKind::MoveBase, [30.0, 0.0, 0.0]),
        (RequestKind::MoveBase, [0.0, -1e6, 0.0]),
        (RequestKind::PlaceBase, [0.5, 9.0, 0.6]),
    ] {
        let mut t = [0.0; 16];
        t[..3].copy_from_slice(&target);
        let req = Request {
            kind: kind.code(),
            frame: FrameRef::Absolute.code(),
            target: t,
            ..Request::default()
        };
        let rep = c
            .request(Piloting::Plmra, req, Duration::from_secs(10), |_| {})
            .unwrap();
        println!("PLMRA {kind} {target:?}: {}", report_line(&rep));
        assert_eq!(rep.outcome, Outcome::Rejected, "{kind} {target:?}");
        assert_eq!(rep.detail, Detail::OutOfBounds, "{kind} {target:?}");
    }
    std::thread::sleep(Duration::from_millis(500));
    assert!(travel(&start, &truth.now()) < 0.002, "the base moved");
}

#[test]
fn olmra_refuses_a_target_beyond_its_range_and_the_base_never_moves() {
    let _g = serial();
    let kb = KnowledgeBase::embedded();
    let id = unique_robot("range");
    let _plant = Proc::robot(
        ROBOT,
        &["sim-plant", "run", "--world", "open_floor", "--robot", &id],
    );
    let _base = Proc::robot(ROBOT, &["operative", "base", "--robot", &id]);
    let mut truth = Truth::new(&id);
    let mut c = Console::open(&id).unwrap();
    c.wait_for_state(true, Duration::from_secs(20)).unwrap();
    let start = truth.now();
    let n = node("range-base");
    let base = services::subscriber::<BaseStateTopic>(&n, &id).unwrap();
    let before = wait_for::<BaseStateTopic>(&base, Duration::from_secs(2), |_| true)
        .expect("base state")
        .rejected;
    let far = kb.site.max_target_distance;
    for (i, target) in [
        Pose2 {
            x: far + 1.0,
            y: 0.0,
            theta: 0.0,
        },
        Pose2 {
            x: 1e6,
            y: 1e6,
            theta: 0.0,
        },
    ]
    .into_iter()
    .enumerate()
    {
        let mut lease = c.base_target(target, Duration::from_secs(5));
        let id_req = lease.request_id();
        let t0 = Instant::now();
        let mut report = None;
        while t0.elapsed() < Duration::from_secs(3) && report.is_none() {
            c.renew_base(&mut lease);
            report = c.report_for(true, id_req);
            std::thread::sleep(Duration::from_millis(10));
        }
        let report = report.expect("OLMRA reports the refused target");
        println!("target {target:?}: {}", report_line(&report));
        assert_eq!(report.detail, Detail::OutOfBounds, "target {i}");
        let s = wait_for::<BaseStateTopic>(&base, Duration::from_secs(1), |s| {
            s.rejected > before + i as u64
        })
        .expect("the rejection is counted");
        assert_eq!(s.last_rejection, Detail::OutOfBounds);
        assert_eq!((s.cmd_right, s.cmd_left), (0.0, 0.0), "{s:?}");
    }
    std::thread::sleep(Duration::from_millis(300));
    assert!(travel(&start, &truth.now()) < 1e-3, "the base moved");
}

#[test]
fn ctrl_c_on_mission_run_aborts_the_mission_in_the_sa_and_the_base_stops() {
    let _g = serial();
    let r = bring_up("ctrlc", "open_floor");
    let mut truth = Truth::new(&r.id);
    let mut sa = sa_ready(&r.id);
    let (_, path) = mission(
        "long_drive",
        "[[step]]\ndo = \"go_to\"\npose = [8.0, 0.0, 0.0]\n",
    );
    let mut run = Proc::robot(
        ROBOT,
        &[
            "supervisor",
            "mission",
            "run",
            path.to_str().unwrap(),
            "--robot",
            &r.id,
        ],
    );
    let n = node("ctrlc-base");
    let base = services::subscriber::<BaseStateTopic>(&n, &r.id).unwrap();
    wait_for::<BaseStateTopic>(&base, Duration::from_secs(30), |s| s.v.abs() > 0.1)
        .expect("the mission drives the base");
    let running = sa.poll().expect("the SA's progress");
    assert_eq!(running.state, MissionState::Running);
    run.signal(SIGINT);
    let t0 = Instant::now();
    let code = run.wait_exit(Duration::from_secs(10));
    println!(
        "mission run exited with {code:?} {:.2} s after SIGINT",
        t0.elapsed().as_secs_f64()
    );
    assert!(
        code.is_some_and(|c| c != 0),
        "mission run exits, failing: {code:?}"
    );
    let end: Option<MissionProgress> = {
        let n2 = node("ctrlc-progress");
        let p = services::subscriber::<MissionProgressTopic>(&n2, &r.id).unwrap();
        wait_for::<MissionProgressTopic>(&p, Duration::from_secs(3), |p| {
            p.mission_id == running.mission_id
                && MissionState::try_from(p.state).is_ok_and(MissionState::is_final)
        })
    };
    let end = end.expect("the SA reports how the mission ended");
    assert_eq!(end.state, MissionState::Aborted);
    assert_eq!(end.detail, Detail::Cancelled);
    let still = wait_for::<BaseStateTopic>(&base, Duration::from_secs(3), |s| {
        s.v.abs() < 1e-3 && s.omega.abs() < 1e-3
    });
    assert!(still.is_some(), "the base did not stop");
    let a = truth.now();
    std::thread::sleep(Duration::from_secs(1));
    let b = truth.now();
    assert!(travel(&a, &b) < 0.002, "the base drove on after Ctrl-C");
    let _ = std::fs::remove_file(path);
}

/// Runs the `robot` binary with `args` until it exits or `timeout` passes (then it is
/// killed); its exit code (`None`: killed at the timeout), stderr, and its peak resident
/// memory (KiB, from wait4's rusage).
fn run_bounded(args: &[&str], timeout: Duration) -> (Option<i32>, String, i64) {
    let err = std::env::temp_dir().join(format!("bounds-{}-{}.err", std::process::id(), args[0]));
    let mut child = std::process::Command::new(ROBOT)
        .args(args)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(&err).unwrap())
        .spawn()
        .unwrap();
    let pid = child.id() as i32;
    let start = Instant::now();
    let mut status = 0;
    // SAFETY: a zeroed rusage is a valid value; wait4 writes into it and `status`.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let code = loop {
        // SAFETY: wait4 on our own child's pid with valid pointers.
        let r = unsafe { libc::wait4(pid, &mut status, libc::WNOHANG, &mut usage) };
        if r == pid {
            break Some(if libc::WIFEXITED(status) {
                libc::WEXITSTATUS(status)
            } else {
                -1
            });
        }
        if start.elapsed() > timeout {
            // SAFETY: kill(2) and wait4 on our own child.
            unsafe {
                libc::kill(pid, libc::SIGKILL);
                libc::wait4(pid, &mut status, 0, &mut usage);
            }
            break None;
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    // Already reaped by wait4: this returns at once (clippy wants the wait).
    let _ = child.wait();
    let text = std::fs::read_to_string(&err).unwrap_or_default();
    let _ = std::fs::remove_file(&err);
    (code, text, usage.ru_maxrss)
}

#[test]
fn a_trace_with_a_time_jump_is_refused_naming_the_line_without_hanging() {
    let kb = KnowledgeBase::embedded();
    let world = World::open_floor();
    let mut ls = Lockstep::with_options(
        &kb,
        &world,
        1,
        LockstepOptions {
            record: true,
            ..LockstepOptions::default()
        },
    );
    ls.run_for(100_000_000);
    ls.drive_to(world.target.unwrap(), 3);
    ls.run_for(1_000_000_000);
    let text = rt_core::can::replay::to_text(ls.trace());
    let lines: Vec<&str> = text.lines().collect();
    // One digit inserted in the stamp of a line in the middle: ~2,900 years later.
    let k = lines.len() / 2;
    let bad_line = k + 1;
    let mut jumped: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
    jumped[k] = jumped[k].replacen('(', "(1", 1);
    // A corrupted interface name on another line.
    let mut renamed: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
    renamed[k] = renamed[k].replacen(" can0 ", " cbn0 ", 1);
    let dir = std::env::temp_dir().join(format!("robuter-jump-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (name, body, reason) in [
        ("jump", jumped, "time stamp jumps"),
        ("iface", renamed, "interface differs"),
    ] {
        let trace = dir.join(format!("{name}.log"));
        std::fs::write(&trace, body.join("\n") + "\n").unwrap();
        let out = dir.join(format!("{name}.out"));
        let (t, o) = (trace.to_str().unwrap(), out.to_str().unwrap());
        for args in [
            vec!["sim-plant", "replay", "--trace", t, "--out", o],
            vec![
                "harness", "replay", "--role", "base", "--trace", t, "--out", o,
            ],
        ] {
            let t0 = Instant::now();
            let (code, err, rss_kib) = run_bounded(&args, Duration::from_secs(60));
            println!(
                "{name}: `{} {}` exit {code:?} after {:.2} s, peak RSS {:.1} MiB: {}",
                args[0],
                args[1],
                t0.elapsed().as_secs_f64(),
                rss_kib as f64 / 1024.0,
                err.trim()
            );
            assert!(code.is_some(), "{args:?} hung (killed after 60 s)");
            assert_ne!(code, Some(0), "{args:?} accepted the trace");
            assert!(
                err.contains(&format!("line {bad_line}: ")) && err.contains(reason),
                "{args:?}: the error names the line and the reason: {err}"
            );
            assert!(rss_kib < 256 * 1024, "{args:?}: peak RSS {rss_kib} KiB");
        }
    }
    // The same trace unharmed replays (the control).
    let trace = dir.join("good.log");
    std::fs::write(&trace, &text).unwrap();
    let out = dir.join("good.out");
    let (code, err, _) = run_bounded(
        &[
            "sim-plant",
            "replay",
            "--trace",
            trace.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        Duration::from_secs(60),
    );
    assert_eq!(code, Some(0), "{err}");
    assert!(!std::fs::read(&out).unwrap().is_empty());
    let _ = std::fs::remove_dir_all(&dir);
}
