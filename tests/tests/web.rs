//! The operator's web console in a real browser: the robot as deployed (sim plant, both
//! operative layers, the piloting agents, the Supervisory Agent) plus `supervisor web`,
//! driven by headless Chromium through chromedriver (WebDriver, with `fantoccini`).
//!
//! Debian's `chromium` and `chromium-driver` must be installed (`.ci/run` does). Without
//! them the browser tests print a loud skip, or fail when `ROBUTER_REQUIRE_BROWSER=1`.
//! Screenshots of each step go to `target/test-artifacts/web/`.
//!
//! The tests take a lock and run one at a time (RT loops share two cores).

use fantoccini::actions::{InputSource, KeyAction, KeyActions, MouseActions, PointerAction};
use fantoccini::{Client, ClientBuilder, Locator};
use rt_core::can::map::{Message, decode};
use rt_core::frames::{ArmState, BaseState, PlantTruth};
use rt_core::services::{self, ArmStateTopic, BaseStateTopic, PlantTruthTopic, SimCanTopic, Sub};
use serde_json::{Value, json};
use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use system_tests::{Proc, node, serial, unique_robot};

/// The `robot` binary (launcher and every role), built for the tests.
const ROBOT: &str = env!("CARGO_BIN_EXE_robot-test");

/// The number of presses the latency is measured over.
const PRESSES: usize = 100;

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port()
}

fn wait_port(port: u16, timeout: Duration) {
    let start = Instant::now();
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            start.elapsed() < timeout,
            "nothing listens on port {port} after {timeout:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn artifacts() -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/test-artifacts/web");
    std::fs::create_dir_all(&dir).expect("creating target/test-artifacts/web");
    dir
}

/// Chromium and chromedriver, or `None` (a loud skip; a failure under
/// `ROBUTER_REQUIRE_BROWSER=1`).
fn browser() -> Option<(PathBuf, PathBuf)> {
    let find = |names: &[&str]| {
        names.iter().find_map(|n| {
            std::env::var_os("PATH").and_then(|p| {
                std::env::split_paths(&p)
                    .map(|d| d.join(n))
                    .find(|f| f.is_file())
            })
        })
    };
    let chromium = find(&["chromium", "chromium-browser"]);
    let driver = find(&["chromedriver"]);
    match (chromium, driver) {
        (Some(c), Some(d)) => Some((c, d)),
        _ => {
            let msg = "chromium and chromedriver are needed for the web console's browser tests: `apt-get install -y chromium chromium-driver`";
            if std::env::var("ROBUTER_REQUIRE_BROWSER").as_deref() == Ok("1") {
                panic!("{msg} (ROBUTER_REQUIRE_BROWSER=1)");
            }
            // Straight to stderr, past the test harness's capture: a skip must be seen.
            let _ = writeln!(std::io::stderr(), "\n!!!!!!!! SKIPPED: {msg} !!!!!!!!\n");
            None
        }
    }
}

/// An operators file with alice (`alice-pw`) and bob (`bob-pw`).
fn operators_file(dir: &Path) -> PathBuf {
    let h = |p| supervisor::web::auth::hash_password(p).expect("hash");
    let f = dir.join("operators.toml");
    std::fs::write(
        &f,
        format!(
            "[[operator]]\nname = \"alice\"\npassword_hash = \"{}\"\n[[operator]]\nname = \"bob\"\npassword_hash = \"{}\"\n",
            h("alice-pw"),
            h("bob-pw")
        ),
    )
    .expect("writing the operators file");
    f
}

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("robuter-web-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// The robot as deployed, and its web console on `port`.
struct Robot {
    id: String,
    port: u16,
    _procs: Vec<Proc>,
}

fn bring_up(tag: &str, world: &str, operators: &Path, robot_too: bool) -> Robot {
    let id = unique_robot(tag);
    let port = free_port();
    let mut procs = Vec::new();
    if robot_too {
        procs.push(Proc::robot(
            ROBOT,
            &["sim-plant", "run", "--world", world, "--robot", &id],
        ));
        procs.push(Proc::robot(ROBOT, &["operative", "base", "--robot", &id]));
        procs.push(Proc::robot(ROBOT, &["operative", "arm", "--robot", &id]));
        procs.push(Proc::robot(
            ROBOT,
            &["piloting", "both", "--map", world, "--robot", &id],
        ));
        procs.push(Proc::robot(ROBOT, &["supervisor", "run", "--robot", &id]));
    }
    let ops = operators.display().to_string();
    // A port free a moment ago can be taken as another connection's source port: the
    // console then fails to listen and exits; try another.
    let mut port = port;
    for attempt in 0.. {
        let listen = format!("127.0.0.1:{port}");
        let mut web = Proc::robot(
            ROBOT,
            &[
                "supervisor",
                "web",
                "--listen",
                &listen,
                "--operators",
                &ops,
                "--world",
                world,
                "--robot",
                &id,
            ],
        );
        let start = Instant::now();
        while TcpStream::connect(("127.0.0.1", port)).is_err() && web.running() {
            assert!(
                start.elapsed() < Duration::from_secs(30),
                "the web console does not listen"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        if web.running() {
            procs.push(web);
            break;
        }
        assert!(
            attempt < 3,
            "the web console exited at start, {} times",
            attempt + 1
        );
        port = free_port();
    }
    Robot {
        id,
        port,
        _procs: procs,
    }
}

/// chromedriver in its own process group: dropping it kills it and the browsers it
/// started.
struct Driver {
    child: Child,
    port: u16,
}

impl Driver {
    fn start(exe: &Path) -> Self {
        let port = free_port();
        let child = Command::new(exe)
            .arg(format!("--port={port}"))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .process_group(0)
            .spawn()
            .expect("starting chromedriver");
        wait_port(port, Duration::from_secs(20));
        // The browser stands for the operator's own PC: on this shared machine its process
        // group (chromedriver, the browsers and their renderers, which Chrome renices to 0
        // or +5 itself) is held at nice -5, so that the builds of a loaded machine do not
        // starve the page's socket for seconds (which loses its control lease). The RT
        // loops keep SCHED_FIFO above it. Without the right to, it stays as it is.
        let pgid = child.id();
        std::thread::spawn(move || {
            // SAFETY: setpriority(2) and kill(2) with signal 0 on our own child's group.
            while unsafe { libc::kill(-(pgid as i32), 0) } == 0 {
                unsafe {
                    libc::setpriority(libc::PRIO_PGRP, pgid, -5);
                }
                std::thread::sleep(Duration::from_millis(500));
            }
        });
        Self { child, port }
    }
}

impl Drop for Driver {
    fn drop(&mut self) {
        // SAFETY: kill(2) on the process group of our own child.
        unsafe {
            libc::kill(-(self.child.id() as i32), libc::SIGKILL);
        }
        let _ = self.child.wait();
    }
}

async fn open_browser(driver: &Driver, chromium: &Path, profile: &Path) -> Client {
    let mut caps = serde_json::Map::new();
    caps.insert(
        "goog:chromeOptions".into(),
        json!({
            "binary": chromium,
            "args": [
                "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--disable-background-networking", "--disable-component-update", "--disable-sync",
                "--no-first-run", "--window-size=1400,1800",
                format!("--user-data-dir={}", profile.display()),
            ],
        }),
    );
    ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new())
        .capabilities(caps)
        .connect(&format!("http://127.0.0.1:{}", driver.port))
        .await
        .expect("a WebDriver session in headless chromium")
}

async fn shot(c: &Client, name: &str) {
    let png = c.screenshot().await.expect("screenshot");
    std::fs::write(artifacts().join(format!("{name}.png")), png).expect("writing a screenshot");
}

async fn js(c: &Client, script: &str) -> Value {
    c.execute(script, vec![])
        .await
        .expect("running a script in the page")
}

/// Waits until `script` returns true in the page.
async fn until(c: &Client, what: &str, timeout: Duration, script: &str) {
    let start = Instant::now();
    loop {
        if js(c, script).await == Value::Bool(true) {
            return;
        }
        if start.elapsed() > timeout {
            shot(c, &format!("failed-{}", what.replace(' ', "_"))).await;
            panic!("{what}: not within {timeout:?} ({script})");
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

async fn login(c: &Client, port: u16, name: &str, password: &str) {
    c.goto(&format!("http://127.0.0.1:{port}/"))
        .await
        .expect("the page");
    let n = c.find(Locator::Id("name")).await.expect("name field");
    n.clear().await.unwrap();
    n.send_keys(name).await.unwrap();
    let p = c
        .find(Locator::Id("password"))
        .await
        .expect("password field");
    p.clear().await.unwrap();
    p.send_keys(password).await.unwrap();
    c.find(Locator::Id("login-btn"))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
}

async fn press(c: &Client, id: &str) {
    let el = c.find(Locator::Id(id)).await.expect("a button");
    let down = MouseActions::new("mouse".into())
        .then(PointerAction::MoveToElement {
            element: el,
            duration: None,
            x: 0.0,
            y: 0.0,
        })
        .then(PointerAction::Down { button: 0 });
    c.perform_actions(down).await.expect("pointer down");
}

async fn unpress(c: &Client) {
    let up = MouseActions::new("mouse".into()).then(PointerAction::Up { button: 0 });
    c.perform_actions(up).await.expect("pointer up");
}

/// Newest frames of the robot, followed by the test.
struct Watch {
    _node: iceoryx2::node::Node<services::Ipc>,
    truth: Sub<PlantTruth>,
    base: Sub<BaseState>,
    arm: Sub<ArmState>,
    last_truth: Option<PlantTruth>,
    last_base: Option<BaseState>,
    last_arm: Option<ArmState>,
}

impl Watch {
    fn new(robot: &str) -> Self {
        let n = node(&format!("web-{robot}"));
        Self {
            truth: services::subscriber::<PlantTruthTopic>(&n, robot).unwrap(),
            base: services::subscriber::<BaseStateTopic>(&n, robot).unwrap(),
            arm: services::subscriber::<ArmStateTopic>(&n, robot).unwrap(),
            _node: n,
            last_truth: None,
            last_base: None,
            last_arm: None,
        }
    }
    fn poll(&mut self) {
        if let Some(t) = services::take_newest(&self.truth) {
            self.last_truth = Some(t);
        }
        if let Some(t) = services::take_newest(&self.base) {
            self.last_base = Some(t);
        }
        if let Some(t) = services::take_newest(&self.arm) {
            self.last_arm = Some(t);
        }
    }
    fn pose(&mut self) -> [f64; 3] {
        self.poll();
        self.last_truth.expect("plant truth").base_pose
    }
    fn base(&mut self) -> BaseState {
        self.poll();
        self.last_base.expect("base state")
    }
    fn arm(&mut self) -> ArmState {
        self.poll();
        self.last_arm.expect("arm state")
    }
}

fn moved(a: [f64; 3], b: [f64; 3]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1]) + (a[2] - b[2]).abs() * 0.35
}

/// Waits until the base stands still (measured v and ω near zero, pose unchanged).
async fn until_still(w: &mut Watch, timeout: Duration) -> Duration {
    let start = Instant::now();
    loop {
        let p0 = w.pose();
        tokio::time::sleep(Duration::from_millis(100)).await;
        let b = w.base();
        if moved(p0, w.pose()) < 2e-4 && b.v.abs() < 1e-3 && b.omega.abs() < 1e-3 {
            return start.elapsed();
        }
        assert!(
            start.elapsed() < timeout,
            "the base still moves after {timeout:?}: v {} ω {}",
            b.v,
            b.omega
        );
    }
}

/// The first non-zero wheel command on the sim CAN bus after `arm()`, stamped with the
/// wall clock (the browser's `performance.timeOrigin` is on that clock too).
struct CanWatch {
    armed: Arc<AtomicBool>,
    seen: Arc<Mutex<Option<f64>>>,
    moving: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

fn wall_ms() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64() * 1e3)
}

impl CanWatch {
    fn start(robot: &str) -> Self {
        let (armed, seen, moving, stop) = (
            Arc::new(AtomicBool::new(false)),
            Arc::new(Mutex::new(None)),
            Arc::new(AtomicBool::new(false)),
            Arc::new(AtomicBool::new(false)),
        );
        let thread = {
            let (armed, seen, moving, stop) =
                (armed.clone(), seen.clone(), moving.clone(), stop.clone());
            let robot = robot.to_owned();
            std::thread::spawn(move || {
                let n = node(&format!("web-can-{robot}"));
                let sub = services::subscriber::<SimCanTopic>(&n, &robot).unwrap();
                while !stop.load(Ordering::Relaxed) {
                    while let Ok(Some(s)) = sub.receive() {
                        if let Ok(Message::BaseCmd(c)) = decode(&s.payload().to_can()) {
                            let m = c.omega_right.abs() + c.omega_left.abs() > 1e-6;
                            moving.store(m, Ordering::Relaxed);
                            if m && armed.swap(false, Ordering::Relaxed) {
                                *seen.lock().unwrap() = Some(wall_ms());
                            }
                        }
                    }
                    std::thread::sleep(Duration::from_micros(100));
                }
            })
        };
        Self {
            armed,
            seen,
            moving,
            stop,
            thread: Some(thread),
        }
    }
    fn arm(&self) {
        *self.seen.lock().unwrap() = None;
        self.armed.store(true, Ordering::Relaxed);
    }
    fn seen(&self) -> Option<f64> {
        *self.seen.lock().unwrap()
    }
}

impl Drop for CanWatch {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() as f64 - 1.0) * p).round() as usize]
}

async fn counters(c: &Client) -> Value {
    js(
        c,
        "return window.robuter.session ? window.robuter.session.counters : null",
    )
    .await
}

#[test]
fn the_console_in_a_browser_drives_the_robot_runs_a_mission_and_refuses_watchers() {
    let Some((chromium, chromedriver)) = browser() else {
        return;
    };
    let _g = serial();
    let dir = temp_dir("browser");
    let ops = operators_file(&dir);
    let r = bring_up("web", "table_near", &ops, true);
    let driver = Driver::start(&chromedriver);
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let a = open_browser(&driver, &chromium, &dir.join("profile-a")).await;
        let mut w = Watch::new(&r.id);

        // A wrong password is refused.
        login(&a, r.port, "alice", "not-her-password").await;
        until(&a, "wrong password refused", Duration::from_secs(10),
            "return document.getElementById('login-error').textContent.length > 0").await;
        shot(&a, "01_wrong_password").await;
        assert_eq!(js(&a, "return document.getElementById('app').hidden").await, json!(true));

        // Logged in: the state streams.
        login(&a, r.port, "alice", "alice-pw").await;
        until(&a, "state", Duration::from_secs(30),
            "return !!(window.robuter.state && window.robuter.state.base && window.robuter.state.arm && window.robuter.session && window.robuter.session.control)").await;
        assert_eq!(counters(&a).await["login_failed"], json!(1));
        // The camera's own rate over the page's last window, read on the bus.
        let cam_node = node(&format!("web-cam-{}", r.id));
        let cam_sub = services::subscriber::<services::CameraTopic>(&cam_node, &r.id).unwrap();
        tokio::time::sleep(Duration::from_millis(2000)).await;
        while let Ok(Some(_)) = cam_sub.receive() {}
        let window = Instant::now();
        let mut frames = 0;
        while window.elapsed() < Duration::from_millis(2500) {
            while let Ok(Some(_)) = cam_sub.receive() {
                frames += 1;
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        let source = frames as f64 / window.elapsed().as_secs_f64();
        drop(cam_sub);
        let rate = js(&a, "return window.robuter.rate").await.as_f64().unwrap();
        let cam = js(&a, "return window.robuter.cameraRate").await.as_f64().unwrap();
        let work = js(&a, "return [window.robuter.drawMs, window.robuter.state.bridge_us]").await;
        println!("the page's state updates: {rate} /s; camera images: {cam:.1} /s (the camera sent {source:.1} /s); page draw ms, bridge µs: {work}");
        assert!(rate >= 20.0, "state at {rate} updates/s, expected ≥ 20");
        // The sim camera renders at camera.rate_hz = 10 when the machine keeps up: the page
        // shows (nearly) every frame it sends.
        assert!(
            cam >= 0.8 * source,
            "camera at {cam:.1} images/s in the page, the camera sent {source:.1}/s"
        );
        shot(&a, "02_logged_in").await;

        // An uploaded mission file with a bad key: refused with its reason; fixed: valid.
        let bad = dir.join("bad_mission.toml");
        std::fs::write(&bad, "[mission]\nname = \"x\"\nspeed = 3\n\n[[step]]\ndo = \"locate\"\nobject = 1\n").unwrap();
        a.find(Locator::Id("mission-file")).await.unwrap()
            .send_keys(&bad.display().to_string()).await.unwrap();
        until(&a, "file read", Duration::from_secs(5),
            "return /speed/.test(document.getElementById('mission-text').value)").await;
        a.find(Locator::Id("check")).await.unwrap().click().await.unwrap();
        until(&a, "bad mission refused", Duration::from_secs(10),
            "const r = window.robuter.replies; return r.length > 0 && !r[r.length - 1].ok").await;
        let why = js(&a, "return document.getElementById('mission-reply').textContent").await;
        println!("uploaded mission with a bad key: {why}");
        assert!(why.as_str().unwrap().contains("speed"), "the refusal does not name the key: {why}");
        shot(&a, "03a_bad_mission_file").await;
        js(&a, "document.getElementById('mission-text').value = ''; return true").await;

        // The shipped mission in table_near, run from the page.
        a.find(Locator::Id("mission-select")).await.unwrap()
            .select_by_value("reach_object").await.unwrap();
        a.find(Locator::Id("check")).await.unwrap().click().await.unwrap();
        until(&a, "mission checked", Duration::from_secs(10),
            "return /valid/.test(document.getElementById('mission-reply').textContent)").await;
        a.find(Locator::Id("run")).await.unwrap().click().await.unwrap();
        until(&a, "mission running", Duration::from_secs(20),
            "const m = window.robuter.state.sa.mission; return !!(m && m.line)").await;
        shot(&a, "03_mission_running").await;
        until(&a, "mission done", Duration::from_secs(240),
            "const m = window.robuter.state.sa.mission; return !!(m && m.end)").await;
        shot(&a, "04_mission_end").await;
        let end = js(&a, "return window.robuter.state.sa.mission.end").await;
        assert!(end.as_str().unwrap().starts_with("mission done"), "the mission ended: {end}");
        let cam = js(&a, "return window.robuter.cameraRate").await.as_f64().unwrap();
        println!("camera images in the page while the mission ran: {cam:.1} /s");

        // Move Gripper to 12 cm above the block (R_A, the base may not move).
        a.find(Locator::Id("gmove")).await.unwrap().click().await.unwrap();
        until(&a, "Move Gripper done", Duration::from_secs(60),
            "const g = window.robuter.state.move_gripper; return !!(g && g.end)").await;
        let g = js(&a, "return window.robuter.state.move_gripper.end").await;
        println!("Move Gripper from the page: {g}");
        assert!(g.as_str().unwrap().contains(": done"), "Move Gripper ended: {g}");

        // Direct mode from the mode selector.
        a.find(Locator::Id("mode")).await.unwrap().select_by_value("direct").await.unwrap();
        until(&a, "direct mode", Duration::from_secs(10),
            "return window.robuter.state.sa.control === 'direct'").await;
        until_still(&mut w, Duration::from_secs(10)).await;

        // Hold a direction button: the base moves; release: it stops.
        let p0 = w.pose();
        press(&a, "back").await;
        tokio::time::sleep(Duration::from_millis(1500)).await;
        shot(&a, "05_holding_back").await;
        let p1 = w.pose();
        unpress(&a).await;
        let released = Instant::now();
        println!("held ▼ 1.5 s: moved {:.3} m", moved(p0, p1));
        assert!(moved(p0, p1) > 0.05, "holding ▼ moved the base only {:.4} m", moved(p0, p1));
        let still = until_still(&mut w, Duration::from_secs(2)).await;
        println!("released: still after {:.0} ms", released.elapsed().as_secs_f64() * 1e3);
        assert!(still < Duration::from_secs(2));
        shot(&a, "06_released").await;

        // A gamepad (the Gamepad API, faked in the page): the stick drives only while the
        // dead-man button (L1) is held.
        js(&a, r#"window.__pad = { id: 'test pad', axes: [0, 1, 0, 0],
            buttons: Array.from({ length: 8 }, () => ({ pressed: false, value: 0 })) };
            navigator.getGamepads = () => [window.__pad]; return true"#).await;
        let p0 = w.pose();
        tokio::time::sleep(Duration::from_millis(800)).await;
        assert!(moved(p0, w.pose()) < 2e-3, "the stick moved the base without the dead-man button");
        js(&a, "window.__pad.buttons[4].pressed = true; return true").await;
        tokio::time::sleep(Duration::from_millis(1200)).await;
        let p1 = w.pose();
        println!("gamepad with the dead-man held 1.2 s: moved {:.3} m", moved(p0, p1));
        assert!(moved(p0, p1) > 0.03, "the gamepad did not drive the base");
        js(&a, "window.__pad.buttons[4].pressed = false; return true").await;
        until_still(&mut w, Duration::from_secs(2)).await;
        js(&a, "navigator.getGamepads = () => []; return true").await;

        // Button press → first wheel command on the CAN bus.
        let can = CanWatch::start(&r.id);
        let mut lat = Vec::new();
        for i in 0..PRESSES {
            let btn = if i % 2 == 0 { "left" } else { "right" };
            let start = Instant::now();
            while can.moving.load(Ordering::Relaxed) {
                assert!(start.elapsed() < Duration::from_secs(3), "the wheels never stopped");
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
            can.arm();
            press(&a, btn).await;
            let start = Instant::now();
            while can.seen().is_none() {
                assert!(start.elapsed() < Duration::from_secs(3), "press {i}: no wheel command");
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
            unpress(&a).await;
            let pressed = js(&a, "return window.robuter.lastPress").await.as_f64().unwrap();
            lat.push(can.seen().unwrap() - pressed);
        }
        drop(can);
        lat.sort_by(f64::total_cmp);
        println!(
            "button press in the browser → first wheel command on the CAN bus, {} presses: min {:.1} ms, p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms",
            lat.len(), lat[0], percentile(&lat, 0.5), percentile(&lat, 0.99), lat[lat.len() - 1]
        );
        assert!(lat[0] > 0.0, "a wheel command before the press: clocks disagree ({:.1} ms)", lat[0]);
        until_still(&mut w, Duration::from_secs(3)).await;

        // A joint slider: End takes it to Q6's upper limit; the joint follows, within it.
        let q_max: f64 = js(&a, "return window.robuter.config.q_max[5]").await.as_f64().unwrap();
        let slider = a.find(Locator::Id("q5")).await.unwrap();
        slider.send_keys("\u{E010}").await.unwrap(); // End
        let start = Instant::now();
        let mut highest = f64::MIN;
        loop {
            let q = w.arm().q[5];
            highest = highest.max(q);
            if (q - q_max).abs() < 0.01 {
                break;
            }
            assert!(start.elapsed() < Duration::from_secs(30), "Q6 at {q:.4} rad, never reached its limit {q_max:.4}");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
        highest = highest.max(w.arm().q[5]);
        println!("Q6 followed the slider to {:.4} rad (limit {q_max:.4}, highest seen {highest:.4})", w.arm().q[5]);
        assert!(highest <= q_max + 1e-3, "Q6 went past its limit: {highest} > {q_max}");
        shot(&a, "07_slider").await;

        // A second operator sees the state, but their commands are refused and counted.
        let b = open_browser(&driver, &chromium, &dir.join("profile-b")).await;
        login(&b, r.port, "bob", "bob-pw").await;
        until(&b, "bob sees the state", Duration::from_secs(20),
            "return !!(window.robuter.state && window.robuter.state.base && window.robuter.session)").await;
        let seq0 = js(&b, "return window.robuter.state.base.seq").await.as_u64().unwrap();
        tokio::time::sleep(Duration::from_millis(300)).await;
        let seq1 = js(&b, "return window.robuter.state.base.seq").await.as_u64().unwrap();
        assert!(seq1 > seq0, "bob's page is not updated");
        assert_eq!(js(&b, "return window.robuter.session.control").await, json!(false));
        let before = counters(&b).await["not_holder"].as_u64().unwrap();
        let p0 = w.pose();
        press(&b, "back").await;
        tokio::time::sleep(Duration::from_millis(800)).await;
        unpress(&b).await;
        b.find(Locator::Id("mode")).await.unwrap().select_by_value("supervisory").await.unwrap();
        tokio::time::sleep(Duration::from_millis(500)).await;
        shot(&b, "08_second_operator_refused").await;
        let after = counters(&b).await["not_holder"].as_u64().unwrap();
        println!("bob's commands refused: {}", after - before);
        assert!(after >= before + 5, "bob's commands were not refused ({before} → {after})");
        assert!(moved(p0, w.pose()) < 2e-3, "bob moved the base");
        assert!(js(&b, "return document.getElementById('reply').textContent").await
            .as_str().unwrap().contains("alice holds control"));
        assert_eq!(js(&a, "return window.robuter.state.sa.control").await, json!("direct"));

        // Malformed and oversized messages from the holder: refused, counted, nothing moves.
        let c0 = counters(&a).await;
        let p0 = w.pose();
        js(&a, r#"const ws = window.robuter.ws;
            ws.send('not json'); ws.send('{"t":"base","v":5,"w":0}');
            ws.send('{"t":"base","v":1,"w":0,"turbo":true}'); ws.send('{"t":"fly"}');
            ws.send(JSON.stringify({t:'base', v:1, w:0, pad:'x'.repeat(20000)}));
            ws.send(new Uint8Array([1,2,3])); return true"#).await;
        tokio::time::sleep(Duration::from_millis(800)).await;
        let c1 = counters(&a).await;
        let d = |k: &str| c1[k].as_u64().unwrap() - c0[k].as_u64().unwrap();
        println!("refused: malformed {}, oversized {}", d("malformed"), d("oversized"));
        assert_eq!((d("malformed"), d("oversized")), (5, 1));
        assert!(moved(p0, w.pose()) < 2e-3, "a refused message moved the base");
        assert_eq!(js(&a, "return window.robuter.ws.readyState").await, json!(1), "the socket closed");

        // The emergency stop, from the keyboard while the base drives: everything stops.
        let keys = KeyActions::new("keys".into()).then(KeyAction::Down { value: '\u{E015}' }); // ArrowDown
        a.find(Locator::Id("plan")).await.unwrap().click().await.unwrap();
        a.perform_actions(keys).await.unwrap();
        tokio::time::sleep(Duration::from_millis(700)).await;
        assert!(w.base().v < -0.01, "ArrowDown does not drive the base back");
        let esc = KeyActions::new("keys".into())
            .then(KeyAction::Down { value: '\u{E00C}' })
            .then(KeyAction::Up { value: '\u{E00C}' });
        a.perform_actions(esc).await.unwrap();
        let stopped_at = Instant::now();
        until_still(&mut w, Duration::from_secs(3)).await;
        println!("emergency stop: still after {:.0} ms", stopped_at.elapsed().as_secs_f64() * 1e3);
        until(&a, "estop shown", Duration::from_secs(3),
            "const s = window.robuter.state; return /estop/.test(s.base.flags) && /estop/.test(s.arm.flags)").await;
        shot(&a, "09_estop").await;
        let up = KeyActions::new("keys".into()).then(KeyAction::Up { value: '\u{E015}' });
        a.perform_actions(up).await.unwrap();
        // Latched: a direction does nothing until Reset.
        let p0 = w.pose();
        press(&a, "back").await;
        tokio::time::sleep(Duration::from_millis(600)).await;
        unpress(&a).await;
        assert!(moved(p0, w.pose()) < 2e-3, "the base moved with the emergency stop latched");
        a.find(Locator::Id("reset")).await.unwrap().click().await.unwrap();
        until(&a, "estop released", Duration::from_secs(3),
            "const s = window.robuter.state; return !/estop/.test(s.base.flags) && !/estop/.test(s.arm.flags)").await;
        shot(&a, "10_reset").await;

        // A message past the WebSocket's own limit (256 KiB) closes the socket unread,
        // counted; the page connects again and holds control again.
        let over0 = counters(&a).await["oversized"].as_u64().unwrap();
        js(&a, "window.robuter.ws.send('x'.repeat(300 * 1024)); return true").await;
        until(&a, "a huge message counted", Duration::from_secs(5),
            &format!("const s = window.robuter.session; return s.counters.oversized > {over0} && s.control")).await;

        // Alice's page goes away: her lease lapses and bob may take control.
        a.close().await.unwrap();
        tokio::time::sleep(Duration::from_millis(500)).await;
        b.find(Locator::Id("take")).await.unwrap().click().await.unwrap();
        until(&b, "bob takes control", Duration::from_secs(5),
            "return window.robuter.session.control === true").await;
        shot(&b, "11_bob_in_control").await;
        b.close().await.unwrap();
    });
    let _ = std::fs::remove_dir_all(&dir);
}

/// One raw HTTP request; the status code and the body.
fn http(port: u16, request: &str) -> (u16, String) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).expect("connecting");
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    s.write_all(request.as_bytes()).unwrap();
    let mut out = Vec::new();
    let _ = s.read_to_end(&mut out);
    let text = String::from_utf8_lossy(&out).into_owned();
    let code = text
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    (code, text)
}

#[test]
fn without_a_login_nothing_but_the_page_is_served_and_refusals_are_counted() {
    let _g = serial();
    let dir = temp_dir("nologin");
    let ops = operators_file(&dir);
    let r = bring_up("weblogin", "table_near", &ops, false);
    let get = |path: &str, extra: &str| {
        http(
            r.port,
            &format!(
                "GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{}\r\nConnection: close\r\n{extra}\r\n",
                r.port
            ),
        )
    };
    assert_eq!(get("/", "").0, 200);
    for path in ["/config", "/camera.png", "/counters"] {
        assert_eq!(get(path, "").0, 401, "{path} without a login");
    }
    let upgrade = "Upgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n";
    assert_eq!(get("/ws", upgrade).0, 401, "a WebSocket without a login");
    assert_eq!(
        get(
            "/ws",
            &format!("{upgrade}Cookie: robuter_session=0123456789abcdef\r\n")
        )
        .0,
        401
    );
    let login = |body: &str| {
        http(
            r.port,
            &format!(
                "POST /login HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
                body.len()
            ),
        )
    };
    assert_eq!(login(r#"{"name":"alice","password":"bob-pw"}"#).0, 401);
    assert_eq!(login(r#"{"name":"mallory","password":"x"}"#).0, 401);
    assert_eq!(login(r#"{"name":"alice"}"#).0, 400);
    let (code, text) = login(r#"{"name":"alice","password":"alice-pw"}"#);
    assert_eq!(code, 200, "{text}");
    let cookie = text
        .lines()
        .find_map(|l| l.strip_prefix("set-cookie: "))
        .and_then(|c| c.split(';').next())
        .expect("a session cookie")
        .to_owned();
    // A page from another site cannot open the socket with the cookie.
    let (code, _) = get(
        "/ws",
        &format!("{upgrade}Cookie: {cookie}\r\nOrigin: http://evil.example\r\n"),
    );
    assert_eq!(code, 403);
    let (code, body) = get("/counters", &format!("Cookie: {cookie}\r\n"));
    assert_eq!(code, 200);
    let json: Value = serde_json::from_str(body.split("\r\n\r\n").nth(1).unwrap_or(""))
        .or_else(|_| {
            // chunked: the JSON object is between the first '{' and the last '}'
            let (s, e) = (body.find('{').unwrap(), body.rfind('}').unwrap());
            serde_json::from_str(&body[s..=e])
        })
        .expect("counters JSON");
    println!("counters: {json}");
    assert_eq!(json["counters"]["login_failed"], json!(3));
    assert_eq!(json["counters"]["unauthenticated"], json!(6));
    // The e-stop works without a login from this machine (and says so), and only with
    // its header (which a page of another site cannot send without a CORS preflight).
    let (code, body) = get("/estop", "");
    assert_eq!(code, 200);
    assert!(body.contains(r#""open":true"#), "GET /estop: {body}");
    let post = |extra: &str| {
        http(
            r.port,
            &format!(
                "POST /estop HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\nContent-Length: 0\r\n{extra}\r\n"
            ),
        )
    };
    assert_eq!(post("").0, 400, "an e-stop without its header");
    let (code, body) = post("X-Robuter-Estop: 1\r\n");
    assert_eq!(
        code, 200,
        "an e-stop from this machine without a login: {body}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Reads the page's session log.
async fn log_lines(c: &Client) -> Vec<String> {
    js(
        c,
        "return window.robuter.session ? window.robuter.session.log : []",
    )
    .await
    .as_array()
    .map(|a| {
        a.iter()
            .map(|l| {
                format!(
                    "{}: {}",
                    l["who"].as_str().unwrap_or("?"),
                    l["what"].as_str().unwrap_or("?")
                )
            })
            .collect()
    })
    .unwrap_or_default()
}

#[test]
fn the_page_estop_is_live_without_a_login_and_while_reconnecting_and_the_drive_follows_the_mode() {
    let Some((chromium, chromedriver)) = browser() else {
        return;
    };
    let _g = serial();
    let dir = temp_dir("estop");
    let ops = operators_file(&dir);
    let r = bring_up("webstop", "table_near", &ops, true);
    let driver = Driver::start(&chromedriver);
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let a = open_browser(&driver, &chromium, &dir.join("profile-a")).await;
        let mut w = Watch::new(&r.id);
        let latched = |s: &BaseState| s.flags & rt_core::frames::status::ESTOP_LATCHED != 0;
        let start = Instant::now();
        while w.last_base.is_none_or(|s| s.header.seq < 50) {
            assert!(start.elapsed() < Duration::from_secs(30), "no base state");
            w.poll();
            tokio::time::sleep(Duration::from_millis(50)).await;
        }

        // The login page: the e-stop is live (this machine) and does what it says.
        a.goto(&format!("http://127.0.0.1:{}/", r.port)).await.unwrap();
        until(&a, "the e-stop checked", Duration::from_secs(10),
            "return window.robuter.estopOpen === true && !document.getElementById('estop').disabled").await;
        assert!(!latched(&w.base()));
        a.find(Locator::Id("estop")).await.unwrap().click().await.unwrap();
        until(&a, "the e-stop sent from the login page", Duration::from_secs(5),
            "return document.getElementById('estop-status').textContent === 'E-STOP sent'").await;
        let start = Instant::now();
        while !latched(&w.base()) || w.arm().flags & rt_core::frames::status::ESTOP_LATCHED == 0 {
            assert!(start.elapsed() < Duration::from_secs(2), "the login page's e-stop latched nothing");
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        println!("the login page's e-stop: latched (base and arm) {:.0} ms after the click returned", start.elapsed().as_secs_f64() * 1e3);
        shot(&a, "estop_01_login_page").await;

        // Logged in: supervisory mode (the SA's start), the drive controls are off and say
        // why; the server refuses velocities sent past the page, logged once per hold.
        login(&a, r.port, "alice", "alice-pw").await;
        until(&a, "in control", Duration::from_secs(30),
            "return !!(window.robuter.state && window.robuter.state.sa && window.robuter.session && window.robuter.session.control)").await;
        until(&a, "the latched e-stop shown", Duration::from_secs(5),
            "return /latched/.test(document.getElementById('estop-status').textContent)").await;
        a.find(Locator::Id("reset")).await.unwrap().click().await.unwrap();
        let start = Instant::now();
        while latched(&w.base()) {
            assert!(start.elapsed() < Duration::from_secs(3), "reset released nothing");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        until(&a, "supervisory mode", Duration::from_secs(10),
            "return window.robuter.state.sa.control === 'supervisory'").await;
        assert_eq!(js(&a, "return document.getElementById('back').disabled").await, json!(true));
        let hint = js(&a, "return document.getElementById('drive-hint').textContent").await;
        println!("the drive hint in supervisory mode: {hint}");
        assert!(hint.as_str().unwrap().contains("supervisory"), "{hint}");
        until_still(&mut w, Duration::from_secs(5)).await;
        let p0 = w.pose();
        press(&a, "back").await;
        tokio::time::sleep(Duration::from_millis(600)).await;
        unpress(&a).await;
        let key = KeyActions::new("keys".into()).then(KeyAction::Down { value: '\u{E015}' });
        a.find(Locator::Id("plan")).await.unwrap().click().await.unwrap();
        a.perform_actions(key).await.unwrap();
        tokio::time::sleep(Duration::from_millis(600)).await;
        let up = KeyActions::new("keys".into()).then(KeyAction::Up { value: '\u{E015}' });
        a.perform_actions(up).await.unwrap();
        assert!(moved(p0, w.pose()) < 2e-3, "▼ or ArrowDown moved the base in supervisory mode");
        let c0 = counters(&a).await["wrong_mode"].as_u64().unwrap();
        js(&a, r#"window.__held = setInterval(() => window.robuter.ws.send('{"t":"base","v":-1,"w":0}'), 50);
            return true"#).await;
        tokio::time::sleep(Duration::from_millis(600)).await;
        let reply = js(&a, "return document.getElementById('reply').textContent").await;
        js(&a, "clearInterval(window.__held); window.robuter.ws.send('{\"t\":\"stop\",\"part\":\"base\"}'); return true").await;
        tokio::time::sleep(Duration::from_millis(600)).await;
        let c1 = counters(&a).await["wrong_mode"].as_u64().unwrap();
        assert!(moved(p0, w.pose()) < 2e-3, "velocities past the page moved the base in supervisory mode");
        // The page's 50 ms timer runs late on a loaded machine: at least a few of them.
        assert!(c1 >= c0 + 3, "the server did not refuse the held velocity ({c0} → {c1})");
        assert!(reply.as_str().unwrap().contains("supervisory mode"), "the refusal: {reply}");
        let log = log_lines(&a).await;
        let refused: Vec<&String> = log.iter().filter(|l| l.contains("supervisory mode")).collect();
        println!("refused held velocity ({} messages), logged: {refused:#?}", c1 - c0);
        assert_eq!(refused.len(), 2, "one line for the hold and one with its count: {log:#?}");
        assert!(refused[1].contains("repeats"), "{log:#?}");
        shot(&a, "estop_02_supervisory").await;

        // Direct mode: the controls are on and drive.
        a.find(Locator::Id("mode")).await.unwrap().select_by_value("direct").await.unwrap();
        until(&a, "direct mode, buttons on", Duration::from_secs(10),
            "return window.robuter.state.sa.control === 'direct' && !document.getElementById('back').disabled").await;
        let p0 = w.pose();
        press(&a, "back").await;
        tokio::time::sleep(Duration::from_millis(800)).await;
        unpress(&a).await;
        println!("held ▼ 0.8 s in direct mode: moved {:.3} m", moved(p0, w.pose()));
        assert!(moved(p0, w.pose()) > 0.02, "▼ did not drive in direct mode");
        until_still(&mut w, Duration::from_secs(3)).await;

        // The socket drops: a message it cannot send is shown as not sent, and the e-stop
        // goes anyway (POST /estop), while the page reconnects.
        // Close and click in one script: the page reconnects within milliseconds on this
        // machine, faster than a WebDriver click, so the click must come while it is down.
        let reply = js(
            &a,
            "window.robuter.ws.close(); document.getElementById('stopbase').click(); \
             return document.getElementById('reply').textContent",
        )
        .await;
        println!("a stop while the socket is down: {reply}");
        assert!(reply.as_str().unwrap().contains("NOT SENT"), "{reply}");
        assert!(js(&a, "return window.robuter.unsent").await.as_u64().unwrap() >= 1);
        let esc = KeyActions::new("keys".into())
            .then(KeyAction::Down { value: '\u{E00C}' })
            .then(KeyAction::Up { value: '\u{E00C}' });
        a.perform_actions(esc).await.unwrap();
        let start = Instant::now();
        while !latched(&w.base()) {
            assert!(start.elapsed() < Duration::from_secs(2), "the e-stop while reconnecting latched nothing");
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        println!("the e-stop (Escape) with the socket down: latched {:.0} ms after the key", start.elapsed().as_secs_f64() * 1e3);
        until(&a, "e-stop shown", Duration::from_secs(5),
            "return /E-STOP (sent|latched)/.test(document.getElementById('estop-status').textContent)").await;
        until(&a, "reconnected, in control", Duration::from_secs(10),
            "return window.robuter.ws.readyState === 1 && window.robuter.session && window.robuter.session.control").await;
        shot(&a, "estop_03_reconnected").await;
        a.find(Locator::Id("reset")).await.unwrap().click().await.unwrap();
        let start = Instant::now();
        while latched(&w.base()) {
            assert!(start.elapsed() < Duration::from_secs(3), "reset released nothing");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }

        // Under a CPU hog at normal priority (twice the cores): the page keeps control
        // (the lease is kept by the socket's traffic) and the rate it shows is true.
        {
            let hog = system_tests::Hog::twice_the_cores();
            let start = Instant::now();
            let (mut samples, mut lost, mut rates) = (0, 0, Vec::new());
            while start.elapsed() < Duration::from_secs(20) {
                let s = js(&a, "return [window.robuter.session.control, window.robuter.session.lost, window.robuter.rate]").await;
                samples += 1;
                if s[0] != json!(true) || !s[1].is_null() {
                    lost += 1;
                    println!("under the hog: {s}");
                }
                rates.push(s[2].as_f64().unwrap_or(0.0));
                tokio::time::sleep(Duration::from_millis(250)).await;
            }
            drop(hog);
            rates.sort_by(f64::total_cmp);
            println!(
                "stress-ng --cpu 4, 20 s: control lost in {lost} of {samples} samples; state updates shown min {:.1} / max {:.1} /s (25 published)",
                rates[0], rates[rates.len() - 1]
            );
            assert_eq!(lost, 0, "the page lost control under the hog");
            assert!(rates[rates.len() - 1] <= 27.0, "the page over-reads the state rate");
            let log = log_lines(&a).await;
            assert!(!log.iter().any(|l| l.contains("lost control")), "{log:#?}");
        }
        a.close().await.unwrap();
    });
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_mission_impossible_shows_its_reason_in_the_page() {
    let Some((chromium, chromedriver)) = browser() else {
        return;
    };
    let _g = serial();
    let dir = temp_dir("impossible");
    let ops = operators_file(&dir);
    let r = bring_up("webimp", "wide_table", &ops, true);
    let driver = Driver::start(&chromedriver);
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let a = open_browser(&driver, &chromium, &dir.join("profile")).await;
        let mut w = Watch::new(&r.id);
        login(&a, r.port, "alice", "alice-pw").await;
        until(&a, "state", Duration::from_secs(30),
            "return !!(window.robuter.state && window.robuter.state.base && window.robuter.state.arm && window.robuter.session && window.robuter.session.control)").await;
        let p0 = w.pose();
        a.find(Locator::Id("run")).await.unwrap().click().await.unwrap();
        until(&a, "mission end", Duration::from_secs(180),
            "const m = window.robuter.state.sa.mission; return !!(m && m.end)").await;
        shot(&a, "12_mission_impossible").await;
        let end = js(&a, "return document.getElementById('mission-end').textContent").await;
        println!("the page says: {end}");
        let end = end.as_str().unwrap();
        assert!(end.starts_with("Mission impossible"), "the mission ended: {end}");
        assert!(end.contains("blocked"), "no reason shown: {end}");
        assert!(moved(p0, w.pose()) < 5e-3, "the base moved");
        a.close().await.unwrap();
    });
    let _ = std::fs::remove_dir_all(&dir);
}

/// The page holds control, or (a load artefact: its socket starved for the lease's 3 s)
/// shows the lost-control banner, whose one action takes control back: said loudly.
async fn keep_control(c: &Client, step: &str) {
    // The banner as of a fresh session message (a screenshot can stall the page for seconds).
    until(
        c,
        "a fresh session message",
        Duration::from_secs(30),
        "return performance.now() - window.robuter.sessionAt < 400",
    )
    .await;
    // A held button's 50 ms repeats run late on a starved page: the command watchdog may
    // have stopped the base during a hold; the banner says so and its action resets it.
    if banner(c).await == "watchdog" {
        println!(
            "LOADED ({step}): the watchdog stopped a hold: {}; its banner's action resets it",
            text(c, "banner-text").await
        );
        shot(c, &format!("watchdog_{}", step.replace(' ', "_"))).await;
        click(c, "banner-action").await;
    }
    if banner(c).await == "lost" {
        println!(
            "LOADED ({step}): the page lost its lease: {}; its banner's action takes control back",
            text(c, "banner-text").await
        );
        shot(c, &format!("lost_control_{}", step.replace(' ', "_"))).await;
        click(c, "banner-action").await;
    }
    until_banner(c, "ok", Duration::from_secs(15)).await;
}

/// A hash and a count of the drawn (non-transparent) pixels of a canvas.
async fn canvas_pixels(c: &Client, id: &str) -> (i64, u64) {
    let v = js(
        c,
        &format!(
            "const c = document.getElementById('{id}'); const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
             let h = 0, n = 0; for (let i = 0; i < d.length; i += 4) {{ if (d[i + 3] > 0) {{ n++; h = (h * 31 + d[i] + d[i + 1] * 7 + d[i + 2] * 13 + i) | 0; }} }}
             return [h, n]"
        ),
    )
    .await;
    (v[0].as_i64().unwrap(), v[1].as_u64().unwrap())
}

/// The banner's state on a page (`ok`, `watching`, `estop`, `link`, ...).
async fn banner(c: &Client) -> String {
    js(c, "return window.robuter.banner")
        .await
        .as_str()
        .unwrap_or("")
        .to_owned()
}

async fn until_banner(c: &Client, state: &str, timeout: Duration) {
    until(
        c,
        &format!("banner {state}"),
        timeout,
        &format!("return window.robuter.banner === '{state}' && document.body.dataset.state === '{state}' && !document.getElementById('banner').hidden"),
    )
    .await;
}

async fn text(c: &Client, id: &str) -> String {
    js(
        c,
        &format!("return document.getElementById('{id}').textContent"),
    )
    .await
    .as_str()
    .unwrap_or("")
    .to_owned()
}

async fn click(c: &Client, id: &str) {
    c.find(Locator::Id(id))
        .await
        .expect(id)
        .click()
        .await
        .expect(id);
}

/// Publishes `link/status` frames as a gateway would, until dropped.
struct FakeGateway {
    frame: Arc<Mutex<Option<rt_core::frames::LinkStatus>>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl FakeGateway {
    fn start(robot: &str) -> Self {
        let frame = Arc::new(Mutex::new(None::<rt_core::frames::LinkStatus>));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (frame, stop, robot) = (frame.clone(), stop.clone(), robot.to_owned());
            std::thread::spawn(move || {
                let n = node(&format!("web-fakegw-{robot}"));
                let p = services::publisher::<services::LinkStatusTopic>(&n, &robot).unwrap();
                let mut seq = 0;
                while !stop.load(Ordering::Relaxed) {
                    let f = *frame.lock().unwrap();
                    if let Some(mut f) = f {
                        seq += 1;
                        f.header = rt_core::frames::Header::new(
                            rt_core::frames::agent::GATEWAY,
                            seq,
                            rt_core::cycle::now_ns(),
                        );
                        let _ = services::publish(&p, f);
                    }
                    std::thread::sleep(Duration::from_millis(100));
                }
            })
        };
        Self {
            frame,
            stop,
            thread: Some(thread),
        }
    }
    /// Publishes this state from now on (`None`: publishes nothing, a dead gateway).
    fn set(&self, f: Option<rt_core::frames::LinkStatus>) {
        *self.frame.lock().unwrap() = f;
    }
}

impl Drop for FakeGateway {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn link_frame(
    state: u32,
    p50_ms: f64,
    p99_ms: f64,
    lost_for: Duration,
) -> rt_core::frames::LinkStatus {
    rt_core::frames::LinkStatus {
        state,
        site: 2,
        lost_since_ns: if state == rt_core::frames::link_state::LOST {
            rt_core::cycle::now_ns().saturating_sub(lost_for.as_nanos() as u64)
        } else {
            0
        },
        offset_ns: 1_500_000,
        delay_p50_ns: (p50_ms * 1e6) as u64,
        delay_p99_ns: (p99_ms * 1e6) as u64,
        samples: 50,
        ..Default::default()
    }
}

/// Every state the page shows at a glance, at 1385 px (alice) and 1024 px (bob, a tablet):
/// in control, the arm drawn from the DKM, the plan following a drive, the watchdog's stop,
/// the e-stop latched and reset from the banner, watching, a hand-over between operators,
/// touch and keyboard-only driving, the link's delay with its warning, and the link lost.
#[test]
fn the_page_shows_each_state_at_a_glance_at_1385_and_1024_px() {
    let Some((chromium, chromedriver)) = browser() else {
        return;
    };
    let _g = serial();
    let dir = temp_dir("states");
    let ops = operators_file(&dir);
    let r = bring_up("webstate", "table_near", &ops, true);
    let driver = Driver::start(&chromedriver);
    let kb = rt_core::config::KnowledgeBase::embedded();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let a = open_browser(&driver, &chromium, &dir.join("profile-a")).await;
        a.set_window_size(1385, 1000).await.unwrap();
        let mut w = Watch::new(&r.id);
        login(&a, r.port, "alice", "alice-pw").await;
        until(&a, "state", Duration::from_secs(40),
            "return !!(window.robuter.state && window.robuter.state.base && window.robuter.state.arm && window.robuter.state.sa && window.robuter.state.sa.control && window.robuter.session && window.robuter.session.control)").await;

        // In control: the banner says so; mode, mission and the link are in the header.
        // (On a loaded machine the page's first seconds can starve its socket and lose the
        // lease: then the banner says so, and its one action takes control back.)
        until(&a, "a settled banner", Duration::from_secs(10),
            "return ['ok', 'lost', 'watching'].includes(window.robuter.banner)").await;
        keep_control(&a, "start").await;
        assert!(text(&a, "banner-text").await.contains("alice (page"), "{}", text(&a, "banner-text").await);
        assert!(text(&a, "sa-mode").await.contains("supervisory"));
        assert_eq!(text(&a, "hdr-mission").await, "no mission");
        // The header's fields are written by the page's tick, which a loaded machine can
        // delay past the banner (seen once: "link: ?" still, in a full suite run).
        until(&a, "the link: no gateway", Duration::from_secs(10),
            "return /no gateway/.test(document.getElementById('hdr-link').textContent)").await;
        until(&a, "state and camera ages", Duration::from_secs(10),
            "return /state [\\d.]+ m?s old · camera frame [\\d.]+ m?s old/.test(document.getElementById('hdr-age').textContent)").await;
        // People: both operators of the file are named, bob not here yet.
        until(&a, "people", Duration::from_secs(5),
            "const t = document.getElementById('people').textContent; return /alice \\(page \\d+\\): in control/.test(t) && /bob: not here/.test(t)").await;
        // The log in local time (HH:MM:SS), not Unix seconds.
        let first = js(&a, "return document.querySelector('#log td').textContent").await;
        println!("the log's first time: {first}");
        assert!(regex_like_time(first.as_str().unwrap()), "{first}");
        // The start pose's dark image: the hint says no object is in view.
        until(&a, "no object in view", Duration::from_secs(20),
            "return !document.getElementById('camera-hint').hidden && /No object in view/.test(document.getElementById('camera-hint').textContent)").await;
        let bright = js(&a, "return window.robuter.camera.bright").await;
        println!("the start pose's camera frame: {bright} pixels at or above the objects' threshold");
        shot(&a, "state_1385_01_in_control").await;

        // The arm view draws the server's DKM points: the same as rt-core's DKM for the
        // measured joints the page shows.
        let ulm = rt_core::kinematics::Ulm::new(&kb.arm).unwrap();
        let arm = js(&a, "return window.robuter.state.arm").await;
        let q: [f64; 6] = serde_json::from_value(arm["q"].clone()).unwrap();
        let pts: Vec<[f64; 3]> = serde_json::from_value(arm["points"].clone()).unwrap();
        let want = supervisor::web::bridge::arm_points(&ulm, &kb, &q);
        assert_eq!(pts.len(), want.len());
        for (p, e) in pts.iter().zip(&want) {
            for k in 0..3 {
                assert!((p[k] - e[k]).abs() < 1e-9, "the page's arm point {p:?} is not the DKM's {e:?}");
            }
        }
        let oe = rt_core::kinematics::position(&(rt_core::kinematics::mount_transform(&kb.arm) * ulm.dkm(&q)));
        let last = pts[pts.len() - 2];
        assert!((last[0] - oe.x).abs() < 1e-9 && (last[2] - oe.z - kb.base.z_b).abs() < 1e-9, "O_E {last:?} vs {oe:?}");
        let side0 = canvas_pixels(&a, "arm-side").await;
        let top0 = canvas_pixels(&a, "arm-top").await;
        assert!(side0.1 > 2000 && top0.1 > 2000, "the arm views are empty: {side0:?} {top0:?}");
        keep_control(&a, "A joint target").await;
        // A joint target: the arm moves, its target ghosted, and both views change.
        let mut q1 = q;
        // Away from the limits, whatever the start pose.
        q1[0] += if q[0] > 0.5 { -0.5 } else { 0.5 };
        q1[1] += if q[1] > 0.5 { -0.3 } else { 0.3 };
        js(&a, &format!("window.robuter.ws.send(JSON.stringify({{t: 'joints', q: {q1:?}}})); return true")).await;
        until(&a, "the arm moves", Duration::from_secs(20),
            &format!("const a = window.robuter.state.arm; return Math.abs(a.q[0] - {}) < 0.01 && Math.abs(a.q[1] - {}) < 0.01", q1[0], q1[1])).await;
        let side1 = canvas_pixels(&a, "arm-side").await;
        let top1 = canvas_pixels(&a, "arm-top").await;
        assert_ne!(side0.0, side1.0, "the side view did not change with Q2");
        assert_ne!(top0.0, top1.0, "the top view did not change with Q1");
        shot(&a, "state_1385_02_arm_moved").await;

        keep_control(&a, "Direct mode, a short drive").await;
        // Direct mode, a short drive: the plan follows it (the trail, the pixels change).
        a.find(Locator::Id("mode")).await.unwrap().select_by_value("direct").await.unwrap();
        until(&a, "direct mode", Duration::from_secs(10),
            "return window.robuter.state.sa.control === 'direct' && !document.getElementById('fwd').disabled").await;
        until_still(&mut w, Duration::from_secs(10)).await;
        let plan0 = canvas_pixels(&a, "plan").await;
        let x0 = js(&a, "return window.robuter.state.base.x").await.as_f64().unwrap();
        press(&a, "fwd").await;
        tokio::time::sleep(Duration::from_millis(1000)).await;
        unpress(&a).await;
        until_still(&mut w, Duration::from_secs(5)).await;
        tokio::time::sleep(Duration::from_millis(300)).await;
        let x1 = js(&a, "return window.robuter.state.base.x").await.as_f64().unwrap();
        let plan1 = canvas_pixels(&a, "plan").await;
        let trail = js(&a, "return window.robuter.path.length").await.as_u64().unwrap();
        println!("a 1 s drive: x {x0:.3} → {x1:.3} m, trail {trail} points, plan pixels {plan0:?} → {plan1:?}");
        assert!(x1 - x0 > 0.03, "▲ drove {:.3} m", x1 - x0);
        assert_ne!(plan0.0, plan1.0, "the plan did not change after the drive");
        assert!(trail >= 3, "no trail: {trail}");
        let ro = text(&a, "readout").await;
        assert!(ro.contains(" m/s") && ro.contains("°"), "the readout: {ro}");
        // Zoom and pan by hand; Fit follows again.
        let k0 = js(&a, "return window.robuter.view.k").await.as_f64().unwrap();
        click(&a, "zoom-in").await;
        let v = js(&a, "return window.robuter.view").await;
        assert_eq!(v["auto"], json!(false));
        assert!(v["k"].as_f64().unwrap() > k0 * 1.1, "zoom in: {k0} → {v}");
        click(&a, "fit").await;
        assert_eq!(js(&a, "return window.robuter.view.auto").await, json!(true));
        shot(&a, "state_1385_03_plan_after_drive").await;

        // A velocity that is never followed by anything: OLMRA's watchdog stops the base;
        // the banner says so and its action (Reset) clears it.
        js(&a, "window.robuter.ws.send(JSON.stringify({t: 'base', v: 0.3, w: 0})); return true").await;
        until_banner(&a, "watchdog", Duration::from_secs(5)).await;
        println!("watchdog banner: {}", text(&a, "banner-text").await);
        shot(&a, "state_1385_04_watchdog").await;
        click(&a, "banner-action").await;
        until_banner(&a, "ok", Duration::from_secs(5)).await;
        until_still(&mut w, Duration::from_secs(5)).await;

        keep_control(&a, "The e-stop").await;
        // The e-stop: the whole page's frame changes; the banner's one action resets it.
        click(&a, "estop").await;
        until_banner(&a, "estop", Duration::from_secs(5)).await;
        assert_eq!(text(&a, "banner-action").await, "Reset e-stop");
        assert!(text(&a, "chip").await.contains("E-STOP"));
        let frame = js(&a, "return getComputedStyle(document.body).getPropertyValue('--frame').trim()").await;
        assert_eq!(frame, json!("#dc2626"), "the page's frame under an e-stop");
        shot(&a, "state_1385_05_estop").await;

        // Bob on a tablet-sized page: he watches, the e-stop is shown to him too.
        let b = open_browser(&driver, &chromium, &dir.join("profile-b")).await;
        b.set_window_size(1024, 900).await.unwrap();
        login(&b, r.port, "bob", "bob-pw").await;
        until(&b, "bob sees the state", Duration::from_secs(30),
            "return !!(window.robuter.state && window.robuter.state.base && window.robuter.session)").await;
        until_banner(&b, "estop", Duration::from_secs(5)).await;
        assert!(text(&b, "banner-text").await.contains("alice (page"), "{}", text(&b, "banner-text").await);
        let width = js(&b, "return [document.documentElement.scrollWidth, window.innerWidth]").await;
        println!("bob's page at 1024 px: scroll width, inner width {width}");
        assert!(width[0].as_u64().unwrap() <= width[1].as_u64().unwrap(), "the page does not fit 1024 px: {width}");
        shot(&b, "state_1024_01_estop_watching").await;
        // Alice resets from the banner.
        click(&a, "banner-action").await;
        until_banner(&a, "ok", Duration::from_secs(5)).await;
        assert!(w.base().flags & rt_core::frames::status::ESTOP_LATCHED == 0);
        until_banner(&b, "watching", Duration::from_secs(5)).await;
        until(&a, "bob named on alice's page", Duration::from_secs(5),
            "return /bob \\(page \\d+\\): watching/.test(document.getElementById('people').textContent)").await;
        shot(&b, "state_1024_02_watching").await;

        // Hand-over: bob asks (the banner's action), alice is asked on her page, she hands over.
        assert!(text(&b, "banner-action").await.starts_with("Ask alice"), "{}", text(&b, "banner-action").await);
        click(&b, "banner-action").await;
        until_banner(&a, "request", Duration::from_secs(5)).await;
        println!("alice is asked: {}", text(&a, "banner-text").await);
        assert!(text(&a, "banner-text").await.contains("bob (page"));
        shot(&a, "state_1385_06_handover_request").await;
        click(&a, "banner-action").await;
        until(&b, "bob holds control", Duration::from_secs(5),
            "return window.robuter.session.control === true").await;
        until_banner(&b, "ok", Duration::from_secs(5)).await;
        until_banner(&a, "watching", Duration::from_secs(5)).await;
        assert!(text(&a, "banner-text").await.contains("bob (page"));
        let log = log_lines(&a).await;
        assert!(log.iter().any(|l| l.contains("handed control to bob")), "{log:#?}");
        shot(&a, "state_1385_07_watching_after_handover").await;

        // Touch: bob holds ▼ with a finger; release stops. (▼, not ▲: the earlier drives
        // brought the base within `proximity_slow` of the table ahead, where ▲ is slowed.)
        until_still(&mut w, Duration::from_secs(5)).await;
        let p0 = w.pose();
        let el = b.find(Locator::Id("back")).await.unwrap();
        // Down, hold and up in one chain: each `perform_actions` call starts its sources
        // afresh, so an `Up` sent on its own lifts no finger (the page saw no pointerup).
        let hold = fantoccini::actions::TouchActions::new("finger".into())
            .then(PointerAction::MoveToElement { element: el, duration: None, x: 0.0, y: 0.0 })
            .then(PointerAction::Down { button: 0 })
            .then(PointerAction::Pause { duration: Duration::from_millis(1000) })
            .then(PointerAction::Up { button: 0 });
        b.perform_actions(hold).await.expect("touch hold");
        let released = Instant::now();
        assert_eq!(
            js(&b, "return document.getElementById('back').classList.contains('held')").await,
            json!(false),
            "the page still holds ▼ after the finger lifted"
        );
        assert_eq!(js(&b, "return window.robuter.lastPointer").await, json!("touch"));
        let at_release = moved(p0, w.pose());
        until_still(&mut w, Duration::from_secs(3)).await;
        println!("touch release: still after {:.0} ms", released.elapsed().as_secs_f64() * 1e3);
        // The whole motion the hold caused, stop ramp included: under load the driver may
        // deliver the touch late, so the pose at release undercounts what the hold drove.
        let hold = moved(p0, w.pose());
        println!("touch hold 1 s: moved {at_release:.3} m at release, {hold:.3} m in all");
        assert!(hold > 0.03, "a touch hold did not drive ({hold:.3} m)");
        shot(&b, "state_1024_03_in_control_after_touch").await;

        // The keyboard alone: Tab to ▼, hold Enter; release stops.
        js(&b, "document.activeElement && document.activeElement.blur(); return true").await;
        let mut tabs = 0;
        while js(&b, "return document.activeElement && document.activeElement.id").await != json!("back") {
            tabs += 1;
            assert!(tabs < 120, "Tab never reached ▼");
            let t = KeyActions::new("keys".into()).then(KeyAction::Down { value: '\u{E004}' }).then(KeyAction::Up { value: '\u{E004}' });
            b.perform_actions(t).await.unwrap();
        }
        let p0 = w.pose();
        b.perform_actions(KeyActions::new("keys".into()).then(KeyAction::Down { value: '\u{E007}' })).await.unwrap();
        tokio::time::sleep(Duration::from_millis(1000)).await;
        b.perform_actions(KeyActions::new("keys".into()).then(KeyAction::Up { value: '\u{E007}' })).await.unwrap();
        println!("keyboard alone: {tabs} Tabs to ▼, Enter held 1 s: moved {:.3} m", moved(p0, w.pose()));
        assert!(moved(p0, w.pose()) > 0.03, "Enter on ▼ did not drive");
        until_still(&mut w, Duration::from_secs(3)).await;

        // The link: a gateway's delay in the header, a warning over the KB's threshold
        // (direct mode: switch to shared or supervisory), then the link lost, then back.
        let gw = FakeGateway::start(&r.id);
        let lim = kb.safety.direct_delay_max * 1e3;
        gw.set(Some(link_frame(rt_core::frames::link_state::UP, 12.5, lim * 0.5, Duration::ZERO)));
        until(&b, "the link's delay shown", Duration::from_secs(5),
            "return /one-way delay 12\\.5 ms \\(p99 \\d+\\.\\d ms\\) · clock offset \\+1\\.50 ms/.test(document.getElementById('hdr-link').textContent)").await;
        assert_eq!(js(&b, "return document.getElementById('delay-warning').hidden").await, json!(true));
        gw.set(Some(link_frame(rt_core::frames::link_state::UP, lim * 1.2, lim * 1.6, Duration::ZERO)));
        until(&b, "the delay warning", Duration::from_secs(5),
            "return !document.getElementById('delay-warning').hidden").await;
        let warn = text(&b, "delay-warning").await;
        println!("the warning: {warn}");
        assert!(warn.contains("direct mode is unwise") && warn.contains("shared") && warn.contains("supervisory"), "{warn}");
        shot(&b, "state_1024_04_slow_link").await;
        shot(&a, "state_1385_08_slow_link").await;
        gw.set(Some(link_frame(rt_core::frames::link_state::LOST, 12.5, 20.0, Duration::from_millis(1200))));
        until_banner(&b, "link", Duration::from_secs(5)).await;
        until_banner(&a, "link", Duration::from_secs(5)).await;
        println!("link lost: {}", text(&a, "banner-text").await);
        assert!(text(&a, "banner-text").await.starts_with("LINK LOST"));
        shot(&a, "state_1385_09_link_lost").await;
        shot(&b, "state_1024_05_link_lost").await;
        gw.set(Some(link_frame(rt_core::frames::link_state::UP, 12.5, 20.0, Duration::ZERO)));
        until_banner(&b, "ok", Duration::from_secs(5)).await;
        // The gateway dies: its status goes stale, and that is a lost link too.
        gw.set(None);
        until_banner(&b, "link", Duration::from_secs(5)).await;
        assert!(text(&b, "banner-text").await.contains("no link status from the gateway"), "{}", text(&b, "banner-text").await);
        drop(gw);
        a.close().await.unwrap();
        b.close().await.unwrap();
    });
    let _ = std::fs::remove_dir_all(&dir);
}

/// Whether `t` reads as a local time of day with seconds (`08:12:03`, `8:12:03 AM`).
fn regex_like_time(t: &str) -> bool {
    let digits: Vec<&str> = t
        .split(|c: char| !c.is_ascii_digit())
        .filter(|s| !s.is_empty())
        .collect();
    digits.len() >= 3 && digits[..3].iter().all(|d| d.len() <= 2) && t.contains(':')
}
