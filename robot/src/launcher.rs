//! The `robot` launcher: one command to bring the simulated robot up, and the shell
//! commands of the operator console.
//!
//! `robot sim` starts the sim plant, both operative layers and the piloting agents
//! (PLMRA and PLARA in one `piloting both` process) as separate processes (the
//! same program re-executed in each role, so a fresh clone needs one build), shows live
//! status, runs the demo and stops everything on Ctrl-C. Children get SIGTERM if the
//! launcher dies (`PR_SET_PDEATHSIG`), and iceoryx2 cleans up after any SIGKILLed process
//! when the next one starts, so a restart never needs manual clean-up.

use crate::liveness::{self, Beat, Heartbeats, Liveness};
use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use rt_core::config::KnowledgeBase;
use rt_core::config::RestartPolicy;
use rt_core::frames::{Report, Request, request_option};
use rt_core::odometry::Pose2;
use rt_core::requests::{ArmCmdKind, FrameRef, Outcome, RequestKind};
use std::ffi::OsString;
use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::{Child, Command};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use supervisor::console::{self, Console, Followed, Piloting, StopKind};
use supervisor::stop_relay;

/// The `robot` command line.
#[derive(Parser, Debug)]
#[command(
    name = "robot",
    about = "RobuTER/ULM controller: launcher and operator console"
)]
pub struct Cli {
    /// Knowledge base (TOML); the embedded config/robuter.toml when omitted.
    #[arg(long, global = true)]
    pub config: Option<PathBuf>,
    /// Robot id in the service names (default: the knowledge base's robot.id).
    #[arg(long, global = true)]
    pub robot: Option<String>,
    /// What to do.
    #[command(subcommand)]
    pub command: Cmd,
}

/// How `robot sim --laser` brings the laser to base/laser.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum LaserVia {
    /// An emulated LMS 2xx on a pseudo-terminal, read by `laser lms2xx`.
    LmsSerial,
    /// An emulated TiM/LMS1xx on loopback TCP, read by `laser cola` (CoLa-B).
    Cola,
}

/// Subcommands of `robot`.
#[derive(Subcommand, Debug)]
pub enum Cmd {
    /// Start the sim plant, both operative layers, the piloting agents and the
    /// Supervisory Agent, run a mission (the paper's Fig. 9 by default), show live status.
    Sim {
        /// World: a shipped name (table_far, table_near, corridor_box, open_floor,
        /// cluttered_room, ...) or a TOML file.
        #[arg(long, default_value = "table_far")]
        world: String,
        /// The mission to run once the robot is up: a shipped one (reach_object, the
        /// paper's Fig. 9; pick_and_show; corridor_tour, in corridor_box; building_tour,
        /// in building) or a file.
        #[arg(long, default_value = "reach_object")]
        mission: String,
        /// Run no mission (just bring the robot up).
        #[arg(long)]
        no_demo: bool,
        /// Stop everything after this many seconds (default: run until Ctrl-C).
        #[arg(long)]
        duration: Option<f64>,
        /// `FILE.mcap`: record every service of the robot to MCAP (`robot record`, its own
        /// process; if it dies the robot runs on). Any other path: a directory for each
        /// operative layer's CAN traffic, DIR/{base,arm}.log (candump format).
        #[arg(long)]
        record: Option<PathBuf>,
        /// Two sites: the on-board processes (plant, OLMRA, OLARA, gateway) in one iceoryx2
        /// domain, the off-board ones (gateway, piloting, this console) in another, linked
        /// only by the gateway pair over Zenoh with TLS on loopback (certificates made in a
        /// temporary folder).
        #[arg(long)]
        two_sites: bool,
        /// The operator's web console listens here (`supervisor web`).
        #[arg(long, default_value = "127.0.0.1:8080")]
        web: std::net::SocketAddr,
        /// Start no web console.
        #[arg(long)]
        no_web: bool,
        /// The laser through a real driver: the plant emulates a SICK LMS 2xx on a
        /// pseudo-terminal (`lms-serial`) or a CoLa scanner on a loopback TCP port
        /// (`cola`), and a `laser` process publishes base/laser from it.
        #[arg(long, value_enum)]
        laser: Option<LaserVia>,
        /// Also start the Foxglove bridge (`robot foxglove`) here, as an optional child:
        /// its death does not stop the robot.
        #[arg(long, num_args = 0..=1, default_missing_value = viewer::bridge::DEFAULT_ADDR)]
        foxglove: Option<std::net::SocketAddr>,
        /// The web console's operators file (default: one operator with a one-time
        /// password, printed at start).
        #[arg(long)]
        operators: Option<PathBuf>,
    },
    /// Keyboard teleoperation in this terminal (direct mode): arrows/WASD drive the base,
    /// 1-6 pick a joint and +/- jog it, o/g gripper, space stops, x e-stop, q quits.
    Teleop {
        /// Fraction of the knowledge base's speed limits.
        #[arg(long, default_value_t = 0.5)]
        speed: f64,
        /// How long one key press holds its command (ms): longer than the terminal's
        /// auto-repeat delay.
        #[arg(long, default_value_t = 600)]
        hold_ms: u64,
    },
    /// Drive the base to a target (X m, Y m, θ degrees) and follow it until reached.
    Drive {
        /// X (m).
        #[arg(allow_hyphen_values = true)]
        x: f64,
        /// Y (m).
        #[arg(allow_hyphen_values = true)]
        y: f64,
        /// θ (degrees).
        #[arg(allow_hyphen_values = true)]
        theta_deg: f64,
        /// Give up after this many seconds.
        #[arg(long, default_value_t = 120.0)]
        timeout: f64,
    },
    /// Move the arm to a joint target Q1..Q6 (degrees) and follow it until reached.
    Arm {
        /// Q1..Q6 in degrees.
        #[arg(num_args = 6, allow_hyphen_values = true, required = true)]
        q_deg: Vec<f64>,
        /// Joint velocity for every joint (degrees/s); the configured limits when omitted.
        #[arg(long)]
        speed: Option<f64>,
        /// Give up after this many seconds.
        #[arg(long, default_value_t = 60.0)]
        timeout: f64,
    },
    /// Move Gripper(point): PLARA moves O_E to (X, Y, Z) m, asking PLMRA to place the
    /// base first when the point is outside the current workspace.
    MoveGripper {
        /// X (m).
        #[arg(allow_hyphen_values = true)]
        x: f64,
        /// Y (m).
        #[arg(allow_hyphen_values = true)]
        y: f64,
        /// Z (m).
        #[arg(allow_hyphen_values = true)]
        z: f64,
        /// Frame of the point: absolute (R_A), base (R_B) or arm (R_M), the last two at
        /// the base pose of now.
        #[arg(long, default_value = "absolute")]
        frame: String,
        /// Refuse rather than move the base when the point is outside the workspace.
        #[arg(long)]
        no_base_move: bool,
        /// Deadline (s from now).
        #[arg(long, default_value_t = 120.0)]
        timeout: f64,
    },
    /// Base placement: PLMRA drives the base to a New Position from which the arm reaches
    /// (X, Y, Z) m in R_A with margin.
    PlaceBase {
        /// X (m).
        #[arg(allow_hyphen_values = true)]
        x: f64,
        /// Y (m).
        #[arg(allow_hyphen_values = true)]
        y: f64,
        /// Z (m).
        #[arg(allow_hyphen_values = true)]
        z: f64,
        /// Deadline (s from now).
        #[arg(long, default_value_t = 120.0)]
        timeout: f64,
    },
    /// LOCATE (paper §7.2): PLARA moves the gripper to the Left and Right capture
    /// positions, captures, and reports the objects' 3D points in R_A with their
    /// uncertainty; with `--world`, next to the world's truth.
    Locate {
        /// Object k to report (by u in the Left image, from 1); 0 reports every object.
        #[arg(default_value_t = 0)]
        object: u32,
        /// The world the sim plant runs (a shipped name or a file), to print its objects'
        /// true positions next to the result.
        #[arg(long)]
        world: Option<String>,
        /// Deadline (s from now).
        #[arg(long, default_value_t = 60.0)]
        timeout: f64,
    },
    /// Open or close the gripper.
    Gripper {
        /// `open` or `close`.
        action: String,
    },
    /// Stop base and arm (they hold until a new command).
    Stop,
    /// Latch the emergency stop of base and arm.
    Estop,
    /// Release a latched emergency stop (the robot stays stopped).
    Reset,
    /// Print the live status until Ctrl-C (or once with --once).
    Status {
        /// Print one status and exit.
        #[arg(long)]
        once: bool,
    },
    /// Record every service of the robot (or those matching --services) to MCAP until
    /// Ctrl-C: chunked, LZ4-compressed, split by size or time; frames lost are counted.
    Record(recorder::cli::RecordArgs),
    /// The live Foxglove bridge for a running robot: serves the robot's scene (transforms,
    /// laser, sonar, camera, world, statistics, mission progress, logs) over the Foxglove
    /// WebSocket protocol, and writes the same channels to MCAP with `--mcap`.
    Foxglove {
        /// Where the WebSocket server listens.
        #[arg(long, default_value = viewer::bridge::DEFAULT_ADDR)]
        addr: std::net::SocketAddr,
        /// The site (iceoryx2 domain) to read: `onboard`, `offboard`, or the default domain.
        #[arg(long)]
        site: Option<String>,
        /// The world drawn (walls, tables, objects): a shipped name or a TOML file.
        #[arg(long, default_value = "table_far")]
        world: String,
        /// Also write the scene's channels to this MCAP file (a new file; closed on Ctrl-C
        /// or SIGTERM).
        #[arg(long)]
        mcap: Option<PathBuf>,
        /// Print what goes out once a second.
        #[arg(long)]
        verbose: bool,
    },
    /// Write the robot's URDF, generated from the knowledge base (`--config`), to stdout or
    /// a file.
    Urdf {
        /// Output file (default: stdout).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Bring-up: probe what the knowledge base says the robot has (CAN interface and
    /// cards, camera, realtime permissions) and print one line per part with what is
    /// wrong and how to fix it; fails when any part fails.
    HwCheck,
    /// Print the CAN bus load of the knowledge base at its loop rates.
    Busload {
        /// Override the base loop rate (Hz).
        #[arg(long)]
        base_hz: Option<f64>,
        /// Override the arm loop rate (Hz).
        #[arg(long)]
        arm_hz: Option<f64>,
    },
}

/// Entry of the `robot` binary: the role subcommands `operative` and `sim-plant` run that
/// process's main (as the standalone binaries do); everything else is the launcher.
pub fn main_with_args(args: Vec<OsString>) -> Result<()> {
    if let Some(role) = args.get(1).and_then(|a| a.to_str()) {
        let rest: Vec<OsString> = std::iter::once(OsString::from(role))
            .chain(args[2..].iter().cloned())
            .collect();
        match role {
            "operative" => return operative::run::main_with_args(rest),
            "sim-plant" => return sim_plant::cli::main_with_args(rest),
            "laser" => return laser::cli::main_with_args(rest),
            "piloting" => return piloting::run::main_with_args(rest),
            "harness" => return harness::cli::main_with_args(rest),
            "gateway" => return gateway::cli::main_with_args(rest),
            "supervisor" => {
                return supervisor::cli::main_with_tools(rest, crate::tools::supervisor_tools());
            }
            "camera" => return camera::cli::main_with_args(rest),
            _ => {}
        }
    }
    let start_ns = rt_core::cycle::now_ns();
    // A stop tool's first act, before even its arguments are parsed: a busy CPU must not
    // delay the stop.
    let stopping = matches!(subcommand_of(&args), Some("estop" | "stop"));
    let fifo = stopping.then(|| raise_to_fifo(STOP_TOOL_PRIORITY));
    let cli = Cli::parse_from(args);
    let kb = KnowledgeBase::load_or_embedded(cli.config.as_deref())?;
    rt_core::services::use_limits(kb.services)?;
    let robot = cli.robot.clone().unwrap_or_else(|| kb.robot_id.clone());
    let fifo = fifo.map(|r| r.and_then(|p| below_the_loops(&kb, p)));
    rt_core::services::quiet_iceoryx2();
    match cli.command {
        Cmd::Sim {
            world,
            mission,
            no_demo,
            duration,
            record,
            two_sites,
            web,
            no_web,
            operators,
            laser,
            foxglove,
        } => sim(
            &cli.config,
            &kb,
            &robot,
            &world,
            (!no_demo).then_some(mission.as_str()),
            duration,
            record,
            two_sites,
            (!no_web).then_some((web, operators)),
            laser,
            foxglove,
        ),
        Cmd::Record(args) => recorder::cli::run(&kb, &robot, &args),
        Cmd::Teleop { speed, hold_ms } => supervisor::teleop::run(
            &kb,
            &robot,
            supervisor::teleop::TeleopOptions {
                speed,
                hold: Duration::from_millis(hold_ms),
            },
            stop_flag()?,
        ),
        Cmd::Drive {
            x,
            y,
            theta_deg,
            timeout,
        } => {
            let mut c = Console::open(&robot)?;
            let target = Pose2 {
                x,
                y,
                theta: theta_deg.to_radians(),
            };
            println!("drive to x {x:.3} m, y {y:.3} m, θ {theta_deg:.1}°");
            let out = c.drive(target, Duration::from_secs_f64(timeout), |s| {
                println!("{}", console::base_line(s))
            })?;
            if let Some(r) = &c.last_report {
                println!("{}", console::report_line(r));
            }
            report(out, "base")
        }
        Cmd::Arm {
            q_deg,
            speed,
            timeout,
        } => {
            let mut c = Console::open(&robot)?;
            let mut q = [0.0; 6];
            for (k, d) in q_deg.iter().enumerate() {
                q[k] = d.to_radians();
            }
            let v = [speed.unwrap_or(0.0).to_radians(); 6];
            println!("arm to {q_deg:?}°");
            let out = c.arm(q, v, Duration::from_secs_f64(timeout), |s| {
                println!("{}", console::arm_line(s))
            })?;
            report(out, "arm")
        }
        Cmd::MoveGripper {
            x,
            y,
            z,
            frame,
            no_base_move,
            timeout,
        } => {
            let frame = match frame.as_str() {
                "absolute" => FrameRef::Absolute.code(),
                "base" => FrameRef::Base.code(),
                "arm" => FrameRef::Manipulator.code(),
                other => bail!("frame `{other}`: expected absolute, base or arm"),
            };
            let mut c = Console::open(&robot)?;
            println!("Move Gripper({x:.3}, {y:.3}, {z:.3})");
            let r = move_gripper(&mut c, [x, y, z], frame, !no_base_move, timeout)?;
            done(&r, "Move Gripper")
        }
        Cmd::PlaceBase { x, y, z, timeout } => {
            let mut c = Console::open(&robot)?;
            let mut target = [0.0; 16];
            target[..3].copy_from_slice(&[x, y, z]);
            println!("base placement for ({x:.3}, {y:.3}, {z:.3})");
            let req = Request {
                kind: RequestKind::PlaceBase.code(),
                frame: FrameRef::Absolute.code(),
                target,
                ..Request::default()
            };
            let r = c.request(
                Piloting::Plmra,
                req,
                Duration::from_secs_f64(timeout),
                |c| {
                    if let Some(s) = &c.last_base {
                        println!("{}", console::base_line(s));
                    }
                },
            )?;
            done(&r, "base placement")
        }
        Cmd::Locate {
            object,
            world,
            timeout,
        } => {
            let truth = world
                .as_deref()
                .map(sim_plant::World::resolve)
                .transpose()
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            let mut c = Console::open(&robot)?;
            locate(&mut c, &robot, object, truth.as_ref(), timeout)
        }
        Cmd::Gripper { action } => {
            let kind = match action.as_str() {
                "open" => ArmCmdKind::GripperOpen.code(),
                "close" => ArmCmdKind::GripperClose.code(),
                other => bail!("gripper action `{other}`: expected `open` or `close`"),
            };
            let mut c = Console::open(&robot)?;
            c.wait_for_state(false, Duration::from_secs(5))?;
            c.send_arm(kind)
        }
        Cmd::Stop => stop_tool(&robot, StopKind::Stop, start_ns, fifo),
        Cmd::Estop => stop_tool(&robot, StopKind::Estop, start_ns, fifo),
        Cmd::Reset => stop_tool(&robot, StopKind::Reset, start_ns, None),
        Cmd::Status { once } => {
            let mut c = Console::watch(&robot)?;
            let stop = stop_flag()?;
            loop {
                std::thread::sleep(Duration::from_millis(if once { 300 } else { 1000 }));
                print_status(&mut c);
                if once || stop.load(Ordering::Relaxed) {
                    return Ok(());
                }
            }
        }
        Cmd::Foxglove {
            addr,
            site,
            world,
            mcap,
            verbose,
        } => crate::foxglove::bridge(kb, &robot, addr, site.as_deref(), &world, mcap, verbose),
        Cmd::Urdf { out } => crate::foxglove::urdf(&kb, out.as_deref()),
        Cmd::HwCheck => {
            if crate::hw_check::print(&crate::hw_check::run_checks(&kb)) {
                bail!("hw-check: a part failed (see the FAIL lines)");
            }
            Ok(())
        }
        Cmd::Busload { base_hz, arm_hz } => {
            let load = rt_core::can::load::bus_load(
                kb.can.bitrate,
                base_hz.unwrap_or(kb.base_rate_hz()),
                arm_hz.unwrap_or(kb.arm_rate_hz()),
            );
            println!("{load}");
            load.check(kb.can.max_load).map_err(anyhow::Error::from)
        }
    }
}

/// Sends Move Gripper(point) to PLARA and follows it, printing the base and the arm.
fn move_gripper(
    c: &mut Console,
    p: [f64; 3],
    frame: u32,
    allow_base: bool,
    timeout: f64,
) -> Result<Report> {
    let mut target = [0.0; 16];
    target[..3].copy_from_slice(&p);
    let options = if allow_base {
        request_option::ALLOW_BASE_MOVE
    } else {
        0
    };
    let req = Request {
        kind: RequestKind::MoveGripperPoint.code(),
        frame,
        target,
        options,
        ..Request::default()
    };
    c.request(
        Piloting::Plara,
        req,
        Duration::from_secs_f64(timeout),
        |c| {
            if let Some(s) = &c.last_base
                && s.mode == rt_core::requests::Mode::Target.code()
                && s.flags & rt_core::frames::status::TARGET_REACHED == 0
            {
                println!("{}", console::base_line(s));
            }
            if let Some(s) = &c.last_arm {
                println!("{}", console::arm_line(s));
            }
        },
    )
}

/// Sends LOCATE(k) to PLARA, follows the arm, and prints the located objects (and the
/// world's truth when known).
fn locate(
    c: &mut Console,
    robot: &str,
    object: u32,
    world: Option<&sim_plant::World>,
    timeout: f64,
) -> Result<()> {
    use rt_core::services::{self, LocatedObjectsTopic};
    let node = services::node(&format!("robot-locate-{}", std::process::id()))?;
    let objects = services::subscriber::<LocatedObjectsTopic>(&node, robot)?;
    let mut target = [0.0; 16];
    target[0] = f64::from(object);
    let req = Request {
        kind: RequestKind::Locate.code(),
        frame: FrameRef::Absolute.code(),
        target,
        ..Request::default()
    };
    println!("LOCATE({object}): Left, capture, Right, capture, 2D, 3D");
    let r = c.request(
        Piloting::Plara,
        req,
        Duration::from_secs_f64(timeout),
        |c| {
            if let Some(s) = &c.last_arm {
                println!("{}", console::arm_line(s));
            }
        },
    )?;
    let mut found = None;
    let t0 = Instant::now();
    while found.is_none() && t0.elapsed() < Duration::from_millis(500) {
        while let Ok(Some(s)) = objects.receive() {
            if s.payload().request_id == r.request_id {
                found = Some(*s.payload());
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    if let Some(f) = found {
        println!(
            "{} object(s) located in both images, {} in the Left only, {} in the Right only",
            f.count, f.left_only, f.right_only
        );
        for (k, o) in f.objects[..f.count as usize].iter().enumerate() {
            let p = o.position;
            let mut line = format!(
                "  object {}: ({:.4}, {:.4}, {:.4}) m in R_A, ±{:.1} mm; Left (u, v) ({:.1}, {:.1}), Right ({:.1}, {:.1})",
                k + 1,
                p[0],
                p[1],
                p[2],
                o.uncertainty * 1e3,
                o.left_uv[0],
                o.left_uv[1],
                o.right_uv[0],
                o.right_uv[1]
            );
            if let Some(w) = world {
                let nearest = w.objects.iter().min_by(|a, b| {
                    let d = |q: &[f64; 3]| (0..3).map(|i| (q[i] - p[i]).powi(2)).sum::<f64>();
                    d(&a.position).total_cmp(&d(&b.position))
                });
                if let Some(t) = nearest {
                    let e = (0..3)
                        .map(|i| (t.position[i] - p[i]).powi(2))
                        .sum::<f64>()
                        .sqrt();
                    line += &format!(
                        "\n    truth `{}`: ({:.4}, {:.4}, {:.4}) m, error {:.1} mm",
                        t.name,
                        t.position[0],
                        t.position[1],
                        t.position[2],
                        e * 1e3
                    );
                }
            }
            println!("{line}");
        }
    }
    done(&r, "LOCATE")
}

/// Prints a piloting report; an outcome other than DONE is an error.
fn done(r: &Report, what: &str) -> Result<()> {
    println!("{}", console::report_line(r));
    if r.outcome == Outcome::Done.code() {
        println!("{what}: done");
        Ok(())
    } else {
        bail!(
            "{what}: {} ({})",
            console::outcome_name(r.outcome),
            console::detail_name(r.detail)
        )
    }
}

fn report(out: Followed, what: &str) -> Result<()> {
    match out {
        Followed::Reached => {
            println!("{what}: target reached");
            Ok(())
        }
        Followed::Stopped => bail!("{what}: stopped before the target (see flags above)"),
        Followed::Timeout => bail!("{what}: timeout before the target"),
    }
}

/// The SCHED_FIFO priority `robot estop` and `robot stop` raise themselves to as their first
/// act (when the OS allows it), so that a CPU hog at normal priority cannot delay the stop:
/// above every agent at normal priority, below the operative loops (one below the slower
/// loop when the knowledge base sets the loops lower).
pub const STOP_TOOL_PRIORITY: i32 = 75;

/// A stop tool gives up when a layer has not shown the command taken after this.
pub const STOP_TIMEOUT: Duration = Duration::from_secs(2);

/// The subcommand word of a `robot` command line, read without clap (a stop tool raises
/// itself before parsing): the first word that is neither an option nor the value of
/// `--robot` / `--config`.
fn subcommand_of(args: &[OsString]) -> Option<&str> {
    let mut words = args.iter().skip(1).filter_map(|a| a.to_str());
    while let Some(w) = words.next() {
        match w {
            "--robot" | "--config" => {
                words.next();
            }
            w if w.starts_with('-') => {}
            w => return Some(w),
        }
    }
    None
}

/// Starts `robot`'s stop relay ([`stop_relay`]) on a thread at SCHED_FIFO
/// [`STOP_TOOL_PRIORITY`] (below the loops): `robot estop|stop|reset` signal it instead of
/// opening ports of their own. Says on stdout where it listens, or loudly why not (the
/// tools then publish themselves).
fn start_stop_relay(kb: &KnowledgeBase, robot: &str) {
    let relay = match stop_relay::StopRelay::bind(robot) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("warning: no stop relay ({e:#}): `robot estop` opens its own ports");
            return;
        }
    };
    let kb = kb.clone();
    let name = stop_relay::socket_name(robot);
    let spawned = std::thread::Builder::new()
        .name("stop-relay".into())
        .spawn(move || {
            let prio = raise_to_fifo(STOP_TOOL_PRIORITY).and_then(|p| below_the_loops(&kb, p));
            match &prio {
                Ok(p) => println!(
                    "stop relay: @{name} at SCHED_FIFO {p} (`robot estop|stop|reset` signal it)"
                ),
                Err(why) => eprintln!(
                    "warning: the stop relay runs at normal priority (SCHED_FIFO refused: {why})"
                ),
            }
            if let Err(e) = relay.serve(STOP_TIMEOUT) {
                eprintln!(
                    "warning: the stop relay stopped ({e:#}): `robot estop` opens its own ports"
                );
            }
        });
    if let Err(e) = spawned {
        eprintln!("warning: no stop relay (thread: {e}): `robot estop` opens its own ports");
    }
}

/// Switches this process to SCHED_FIFO at `priority`; the priority, or why not.
fn raise_to_fifo(priority: i32) -> Result<i32, String> {
    let p = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: sched_setscheduler on the calling thread (pid 0) with a valid sched_param.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) } == 0 {
        Ok(priority)
    } else {
        Err(std::io::Error::last_os_error().to_string())
    }
}

/// Lowers the stop tool under the slower operative loop if the knowledge base puts the
/// loops at or below [`STOP_TOOL_PRIORITY`].
fn below_the_loops(kb: &KnowledgeBase, p: i32) -> Result<i32, String> {
    let loops = [kb.agents.olmra.priority, kb.agents.olara.priority];
    match loops.iter().flatten().map(|&l| i32::from(l)).min() {
        Some(l) if l <= p && l > 1 => raise_to_fifo(l - 1),
        _ => Ok(p),
    }
}

/// A relay that answers at once spares the tool its own ports: it waits this long for the
/// relay's `sent` before it starts opening them.
const RELAY_FIRST_WAIT: Duration = Duration::from_millis(3);

/// Asks the stop relay on a thread while this thread, if the relay has not said `sent`
/// within [`RELAY_FIRST_WAIT`], opens the tool's own ports (iceoryx2's ports stay on the
/// thread that opened them). The relay's result if it said `sent` by the time the ports
/// are open; the ports otherwise, so a hung relay costs no more than their opening.
fn relay_or_own_ports(
    robot: &str,
    kind: StopKind,
    start_ns: u64,
) -> Result<std::result::Result<console::StopSeen, console::StopSender>> {
    let (sent_tx, sent_rx) = std::sync::mpsc::channel();
    let relay = {
        let robot = robot.to_owned();
        std::thread::Builder::new()
            .name("stop-relay-client".into())
            .spawn(move || {
                let r = stop_relay::request(&robot, kind, start_ns, STOP_TIMEOUT, &mut |_| {
                    let _ = sent_tx.send(true);
                });
                // No relay (or it failed): say so at once, so nobody waits for it.
                if !matches!(r, Ok(Some(_))) {
                    let _ = sent_tx.send(false);
                }
                r
            })
            .context("starting the stop relay's client thread")?
    };
    let relay_result =
        |relay: std::thread::JoinHandle<Result<Option<console::StopSeen>>>| match relay.join() {
            Ok(Ok(Some(seen))) => Some(seen),
            Ok(Err(e)) => {
                eprintln!("warning: the stop relay failed ({e:#}): sending the command directly");
                None
            }
            _ => None,
        };
    match sent_rx.recv_timeout(RELAY_FIRST_WAIT) {
        Ok(true) => {
            if let Some(seen) = relay_result(relay) {
                return Ok(Ok(seen));
            }
            return console::StopSender::open(robot).map(Err);
        }
        Ok(false) => return console::StopSender::open(robot).map(Err),
        Err(_) => {}
    }
    let own = console::StopSender::open(robot)?;
    // The ports are open: a relay that said `sent` meanwhile has the command out already;
    // one still silent is hung or starved, and the tool sends itself (if the relay wakes
    // later, both send the same command). The client thread is left to its timeouts.
    match sent_rx.try_recv() {
        Ok(true) => match relay_result(relay) {
            Some(seen) => Ok(Ok(seen)),
            None => Ok(Err(own)),
        },
        _ => Ok(Err(own)),
    }
}

/// `robot estop|stop|reset`: sends the command to both layers until each one's state shows
/// it, and says how long that took from the tool's start; an error when a layer does not
/// show it within [`STOP_TIMEOUT`].
fn stop_tool(
    robot: &str,
    kind: StopKind,
    start_ns: u64,
    fifo: Option<Result<i32, String>>,
) -> Result<()> {
    if let Some(Err(why)) = &fifo {
        eprintln!(
            "warning: SCHED_FIFO {STOP_TOOL_PRIORITY} refused ({why}): this stop runs at normal priority and a busy CPU can delay it"
        );
    }
    if std::env::var_os("ROBUTER_STOP_TRACE").is_some() {
        eprintln!(
            "stop tool: main reached, knowledge base loaded after {:.1} ms",
            (rt_core::cycle::now_ns() - start_ns) as f64 / 1e6
        );
    }
    // `robot sim`'s stop relay holds the ports open at SCHED_FIFO: signalling it is the
    // fast path; without a relay (or with a hung one) the tool publishes itself.
    let (seen, path) = match relay_or_own_ports(robot, kind, start_ns)? {
        Ok(seen) => (seen, "through the stop relay of `robot sim`"),
        Err(mut c) => (
            c.send_until_seen(kind, start_ns, STOP_TIMEOUT)?,
            "sent by this tool",
        ),
    };
    let what = match kind {
        StopKind::Estop => "emergency stop latched",
        StopKind::Stop => "stopped",
        StopKind::Reset => "emergency stop released",
    };
    let ms = |n: Option<u64>| {
        n.map_or("not seen".to_owned(), |n| {
            format!("{:.1} ms", n as f64 / 1e6)
        })
    };
    let how = match &fifo {
        Some(Ok(p)) => format!("SCHED_FIFO {p}"),
        Some(Err(_)) => "normal priority".to_owned(),
        None => "normal priority".to_owned(),
    };
    println!(
        "{what}: base {}, arm {} after the command started (first send after {:.1} ms, {path}; {how})",
        ms(seen.base_ns),
        ms(seen.arm_ns),
        seen.first_send_ns as f64 / 1e6
    );
    match (seen.base_ns, seen.arm_ns) {
        (Some(_), Some(_)) => Ok(()),
        (b, a) => bail!(
            "{} did not show the command within {:.0} s: is the robot `{robot}` running (`robot sim`, or `operative base` and `operative arm`)?",
            match (b, a) {
                (None, None) => "neither OLMRA nor OLARA",
                (None, _) => "OLMRA",
                _ => "OLARA",
            },
            STOP_TIMEOUT.as_secs_f64()
        ),
    }
}

fn stop_flag() -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || s.store(true, Ordering::SeqCst))
        .context("installing the Ctrl-C handler")?;
    Ok(stop)
}

fn print_status(c: &mut Console) {
    c.poll();
    if let Some(s) = &c.last_base {
        println!("{}", console::base_line(s));
    }
    if let Some(s) = &c.last_arm {
        println!("{}", console::arm_line(s));
    }
    if let Some(s) = &c.last_base_status {
        println!("{}", console::status_line("OLMRA", s));
    }
    if let Some(s) = &c.last_arm_status {
        println!("{}", console::status_line("OLARA", s));
    }
    if let Some(t) = &c.last_truth {
        println!(
            "plant truth x {:+.3} y {:+.3} θ {:+7.2}°  clearance {:.3} m (smallest {:.3} m)  contacts {}",
            t.base_pose[0],
            t.base_pose[1],
            t.base_pose[2].to_degrees(),
            t.clearance,
            t.min_clearance,
            t.contacts
        );
    }
}

/// A child process of the launcher, terminated when dropped: its name, the knowledge
/// base's name for its restart policy, how it was started (to restart it the same way),
/// its heartbeat and its restarts.
struct ChildProc {
    name: &'static str,
    key: &'static str,
    args: Vec<String>,
    site: Option<&'static str>,
    beat: Beat,
    child: Child,
    started: Instant,
    restarts: u32,
    hung: Option<Instant>,
}

impl ChildProc {
    /// Starts a child in an iceoryx2 domain (`ROBUTER_SITE`), or the launcher's own.
    fn spawn_in(
        name: &'static str,
        key: &'static str,
        beat: Beat,
        args: &[String],
        site: Option<&'static str>,
    ) -> Result<Self> {
        let child = Self::start(name, args, site)?;
        Ok(Self {
            name,
            key,
            args: args.to_vec(),
            site,
            beat,
            child,
            started: Instant::now(),
            restarts: 0,
            hung: None,
        })
    }

    fn start(name: &str, args: &[String], site: Option<&str>) -> Result<Child> {
        let exe = std::env::current_exe().context("locating the robot binary")?;
        let mut cmd = Command::new(exe);
        cmd.args(args);
        if let Some(site) = site {
            cmd.env(rt_core::services::SITE_ENV, site);
        }
        // SAFETY: prctl is async-signal-safe; the closure only calls it between fork and exec.
        unsafe {
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                Ok(())
            });
        }
        cmd.spawn().with_context(|| format!("starting {name}"))
    }

    /// Starts the child again with the same arguments (so the same robot and agent id).
    fn restart(&mut self) -> Result<()> {
        self.child = Self::start(self.name, &self.args, self.site)?;
        self.started = Instant::now();
        self.restarts += 1;
        self.hung = None;
        Ok(())
    }

    fn terminate(&mut self) {
        if let Ok(Some(_)) = self.child.try_wait() {
            return;
        }
        // A stopped child (SIGSTOP) cannot act on SIGTERM: continue it first.
        // SAFETY: plain kill(2) on our own child's pid.
        unsafe {
            libc::kill(self.child.id() as i32, libc::SIGCONT);
            libc::kill(self.child.id() as i32, libc::SIGTERM);
        }
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(3) {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        eprintln!("{} did not stop within 3 s: killing it", self.name);
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for ChildProc {
    fn drop(&mut self) {
        self.terminate();
    }
}

/// A child that has not published its first heartbeat this long after its (re)start is
/// reported hung.
const START_GRACE: Duration = Duration::from_secs(20);

/// While a child is hung, or until base and arm show the e-stop latched after a fault, the
/// launcher sends ESTOP this often: the newest one is always fresh when a stopped layer
/// resumes, so it latches in the layer's first cycle.
const ESTOP_REPEAT: Duration = Duration::from_millis(20);

/// The launcher's watch over its children: liveness, exits and restarts, and the e-stop it
/// holds after a fault.
struct Watch {
    hb: Heartbeats,
    timeout: Duration,
    /// Since when (CLOCK_MONOTONIC ns) a fault asks for a latched e-stop, until both layers
    /// show it latched in a state stamped after it.
    estop_since: Option<u64>,
    last_estop: Instant,
    /// The e-stop's own publishers: the launcher's status console only watches and takes
    /// no command slot, so it cannot send one.
    stop: console::StopSender,
}

impl Watch {
    fn open(robot: &str, kb: &KnowledgeBase) -> Result<Self> {
        let mut stop = console::StopSender::open(robot)?;
        stop.open_notifiers();
        Ok(Self {
            hb: Heartbeats::open(robot)?,
            timeout: Duration::from_secs_f64(kb.launcher.heartbeat_timeout),
            estop_since: None,
            last_estop: Instant::now(),
            stop,
        })
    }

    /// A fault: base and arm get a latched e-stop from now on.
    fn fault(&mut self) {
        if self.estop_since.is_none() {
            self.estop_since = Some(rt_core::cycle::now_ns());
        }
        self.send_estop();
    }

    fn send_estop(&mut self) {
        if let Err(e) = self.stop.send_estop() {
            eprintln!("LAUNCHER: the e-stop could not be sent: {e:#}");
        }
        self.last_estop = Instant::now();
    }

    /// One look at every child: heartbeats, exits (restarted as their policy says).
    /// Returns an error when the robot must stop (an exit the policy does not restart).
    fn check(
        &mut self,
        kb: &KnowledgeBase,
        children: &mut Vec<ChildProc>,
        c: &mut Console,
    ) -> Result<()> {
        let now = Instant::now();
        self.hb.poll(now);
        c.poll();
        let mut outcome = Ok(());
        let mut any_hung = false;
        let mut i = 0;
        while i < children.len() {
            let ch = &mut children[i];
            match ch.child.try_wait() {
                Ok(Some(code)) if ch.name == RECORDER => {
                    // The recorder only reads the services: whatever ended it (a full
                    // disk, a crash), the robot runs on, and it is not restarted (it would
                    // overwrite its file).
                    println!(
                        "LAUNCHER: the recorder exited ({code}); the robot runs on without recording"
                    );
                    children.remove(i);
                    continue;
                }
                Ok(None) if ch.name == RECORDER => {}
                Ok(Some(code)) => {
                    let web = ch.name == WEB_CONSOLE;
                    let failed = !code.success();
                    let policy = kb.launcher.policy(ch.key);
                    let restart = match policy {
                        RestartPolicy::OnFailure { limit } if failed => ch.restarts < limit,
                        _ => false,
                    };
                    if !web || failed {
                        // A process of the robot is gone: stop it safely first.
                        self.fault();
                    }
                    if restart {
                        let limit = match policy {
                            RestartPolicy::OnFailure { limit } => limit,
                            RestartPolicy::Never => 0,
                        };
                        if ch.key == "olmra"
                            && let Some(b) = &c.last_base
                        {
                            // The odometry goes on from where the base was, not from the
                            // world's start.
                            set_initial_pose(&mut ch.args, b.x, b.y, b.theta);
                        }
                        println!(
                            "LAUNCHER: {} exited ({code}); e-stop latched on base and arm; restarting it ({} of {limit}, same arguments and agent id)",
                            ch.name,
                            ch.restarts + 1
                        );
                        if let Err(e) = ch.restart() {
                            outcome = Err(e);
                        }
                        self.hb.forget(ch.beat);
                    } else if web && !failed {
                        // The web console is the operator's window, not part of the robot:
                        // without it the robot runs on, with the shell console.
                        println!("the web console exited ({code}); the robot runs on without it");
                        children.remove(i);
                        continue;
                    } else {
                        let why = match policy {
                            RestartPolicy::Never => "its restart policy is never".to_string(),
                            RestartPolicy::OnFailure { limit } if failed => {
                                format!("it was restarted {limit} times already")
                            }
                            RestartPolicy::OnFailure { .. } => "it exited cleanly".to_string(),
                        };
                        println!(
                            "LAUNCHER: {} exited ({code}); {why}: stopping the robot",
                            ch.name
                        );
                        outcome = Err(anyhow::anyhow!("{} exited ({code})", ch.name));
                    }
                }
                Ok(None) => {
                    match liveness::judge(
                        &self.hb,
                        ch.beat,
                        ch.started,
                        now,
                        self.timeout,
                        START_GRACE,
                    ) {
                        Liveness::Hung(age) => {
                            any_hung = true;
                            if ch.hung.is_none() {
                                ch.hung = Some(now);
                                self.fault();
                                println!(
                                    "LIVENESS: {} is HUNG: no {} for {:.0} ms (stopped, hung or starved); e-stop latched on base and arm: nothing moves until `robot reset`",
                                    ch.name,
                                    ch.beat.services(),
                                    age.as_secs_f64() * 1e3
                                );
                            }
                        }
                        Liveness::Alive => {
                            if let Some(t) = ch.hung.take() {
                                println!(
                                    "LIVENESS: {} publishes again after {:.1} s; the e-stop stays latched (`robot reset` when safe)",
                                    ch.name,
                                    now.duration_since(t).as_secs_f64()
                                );
                            }
                        }
                        Liveness::Starting => {}
                    }
                }
                Err(e) => outcome = Err(anyhow::anyhow!("watching {}: {e}", ch.name)),
            }
            i += 1;
        }
        if let Some(since) = self.estop_since {
            let latched = |flags: u32, stamp: u64| {
                flags & rt_core::frames::status::ESTOP_LATCHED != 0 && stamp >= since
            };
            let base = c
                .last_base
                .is_some_and(|s| latched(s.flags, s.header.stamp_ns));
            let arm = c
                .last_arm
                .is_some_and(|s| latched(s.flags, s.header.stamp_ns));
            if !any_hung && base && arm {
                self.estop_since = None;
                println!("LAUNCHER: e-stop latched on base and arm (robot reset to release)");
            } else if self.last_estop.elapsed() >= ESTOP_REPEAT {
                self.send_estop();
            }
        }
        outcome
    }
}

/// Replaces the `--initial-pose X Y θ°` of an `operative base` command line.
fn set_initial_pose(args: &mut [String], x: f64, y: f64, theta: f64) {
    if let Some(i) = args.iter().position(|a| a == "--initial-pose")
        && args.len() > i + 3
    {
        args[i + 1] = format!("{x}");
        args[i + 2] = format!("{y}");
        args[i + 3] = format!("{}", theta.to_degrees());
    }
}

#[allow(clippy::too_many_arguments)]
fn sim(
    config: &Option<PathBuf>,
    kb: &KnowledgeBase,
    robot: &str,
    world_name: &str,
    mission: Option<&str>,
    duration: Option<f64>,
    record: Option<PathBuf>,
    two_sites: bool,
    web: Option<(std::net::SocketAddr, Option<PathBuf>)>,
    laser: Option<LaserVia>,
    foxglove: Option<std::net::SocketAddr>,
) -> Result<()> {
    let world = sim_plant::World::resolve(world_name)?;
    // The mission is checked against the knowledge base and the world before anything
    // starts: a bad file fails here with its key and reason.
    let mission = mission
        .map(|m| supervisor::cli::load_checked(kb, m, Some(world_name)))
        .transpose()?;
    let load = rt_core::can::load::bus_load(kb.can.bitrate, kb.base_rate_hz(), kb.arm_rate_hz());
    println!("{} ({}) in world `{}`", kb.robot_name, robot, world.name);
    println!("{load}");
    load.check(kb.can.max_load)?;

    let mut common = vec!["--robot".to_string(), robot.to_string()];
    if let Some(c) = config {
        common.push("--config".into());
        common.push(c.display().to_string());
    }
    let start = world.start;
    let mut plant_args = vec![
        "sim-plant".to_string(),
        "run".into(),
        "--world".into(),
        world_name.into(),
    ];
    plant_args.extend(common.iter().cloned());
    let laser_args = laser.map(|via| {
        let mut a = vec!["laser".to_string()];
        a.extend(common.iter().cloned());
        match via {
            LaserVia::LmsSerial => {
                let path = sim_plant::cli::default_lms_path(robot)
                    .display()
                    .to_string();
                plant_args.extend(["--lms-serial".into(), path.clone()]);
                a.extend(["lms2xx".into(), "--port".into(), path]);
            }
            LaserVia::Cola => {
                let addr = format!(
                    "127.0.0.1:{}",
                    crate::two_sites::free_port().unwrap_or(2112)
                );
                plant_args.extend(["--cola".into(), addr.clone()]);
                a.extend(["cola".into(), "--addr".into(), addr, "--binary".into()]);
            }
        }
        a
    });
    let mut base_args = vec![
        "operative".to_string(),
        "base".into(),
        "--initial-pose".into(),
        format!("{}", start.x),
        format!("{}", start.y),
        format!("{}", start.theta.to_degrees()),
    ];
    base_args.extend(common.iter().cloned());
    let mut arm_args = vec!["operative".to_string(), "arm".into()];
    arm_args.extend(common.iter().cloned());
    // PLMRA knows the site's map (the world's walls and furniture), as a lab's robot would.
    let mut piloting_args = vec![
        "piloting".to_string(),
        "both".into(),
        "--map".into(),
        world_name.into(),
    ];
    piloting_args.extend(common.iter().cloned());
    let mut sa_args = vec!["supervisor".to_string(), "run".into()];
    sa_args.extend(common.iter().cloned());
    let mcap_out = record
        .as_ref()
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .cloned();
    let record = record.filter(|_| mcap_out.is_none());
    if let Some(dir) = &record {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        base_args.extend([
            "--record".into(),
            dir.join("base.log").display().to_string(),
        ]);
        arm_args.extend(["--record".into(), dir.join("arm.log").display().to_string()]);
    }

    let (onboard, offboard) = if two_sites {
        (
            Some(crate::two_sites::ONBOARD_DOMAIN),
            Some(crate::two_sites::OFFBOARD_DOMAIN),
        )
    } else {
        (None, None)
    };
    let mut children = Vec::new();
    let mut link = None;
    let mut site_dir = None;
    if two_sites {
        // The console of this process runs on the off-board site. SAFETY: set_var before
        // any thread of this process starts (the Ctrl-C handler's thread comes below).
        unsafe {
            std::env::set_var(
                rt_core::services::SITE_ENV,
                crate::two_sites::OFFBOARD_DOMAIN,
            )
        };
        let dir = std::env::temp_dir().join(format!("robuter-two-sites-{}", std::process::id()));
        let port = crate::two_sites::free_port()?;
        let (on, off) = crate::two_sites::make(&dir, robot, port)?;
        println!(
            "two sites: on-board domain `{}`, off-board domain `{}`, linked by the gateways on tls/127.0.0.1:{port} (certificates in {})",
            crate::two_sites::ONBOARD_DOMAIN,
            crate::two_sites::OFFBOARD_DOMAIN,
            dir.join("certs").display()
        );
        let gw = |f: &std::path::Path| {
            vec![
                "gateway".to_string(),
                "run".into(),
                "--config".into(),
                f.display().to_string(),
            ]
        };
        // The on-board gateway's heartbeat, seen off-board, is the state it carries; the
        // off-board one's is its link status.
        children.push(ChildProc::spawn_in(
            "on-board gateway",
            "gateway",
            Beat::BaseState,
            &gw(&on),
            onboard,
        )?);
        children.push(ChildProc::spawn_in(
            "off-board gateway",
            "gateway",
            Beat::Link,
            &gw(&off),
            offboard,
        )?);
        site_dir = Some(dir);
    }
    let stop = stop_flag()?;
    start_stop_relay(kb, robot);
    if let Some(out) = &mcap_out {
        // First, so that it sees the robot come up; an optional child (see `Watch::check`).
        let mut rec_args = vec![
            "record".to_string(),
            "--out".into(),
            out.display().to_string(),
        ];
        if two_sites {
            rec_args.extend([
                "--sites".into(),
                crate::two_sites::ONBOARD_DOMAIN.into(),
                crate::two_sites::OFFBOARD_DOMAIN.into(),
            ]);
        }
        rec_args.extend(common.iter().cloned());
        children.push(ChildProc::spawn_in(
            RECORDER,
            "recorder",
            Beat::Truth,
            &rec_args,
            None,
        )?);
        println!("recording every service to {}", out.display());
    }
    children.push(ChildProc::spawn_in(
        "sim-plant",
        "sim_plant",
        Beat::Truth,
        &plant_args,
        onboard,
    )?);
    if let Some(args) = &laser_args {
        children.push(ChildProc::spawn_in(
            "laser",
            "laser",
            Beat::Laser,
            args,
            onboard,
        )?);
    }
    children.push(ChildProc::spawn_in(
        "operative base",
        "olmra",
        Beat::BaseState,
        &base_args,
        onboard,
    )?);
    children.push(ChildProc::spawn_in(
        "operative arm",
        "olara",
        Beat::ArmState,
        &arm_args,
        onboard,
    )?);
    children.push(ChildProc::spawn_in(
        "piloting",
        "piloting",
        Beat::Piloting,
        &piloting_args,
        offboard,
    )?);
    children.push(ChildProc::spawn_in(
        "supervisor",
        "sa",
        Beat::Sa,
        &sa_args,
        offboard,
    )?);
    if let Some((addr, operators)) = &web {
        // Its own process, off-board: a slow page never stalls the SA's loop.
        let mut web_args = vec![
            "supervisor".to_string(),
            "web".into(),
            "--listen".into(),
            addr.to_string(),
            "--world".into(),
            world_name.into(),
        ];
        if let Some(f) = operators {
            web_args.extend(["--operators".into(), f.display().to_string()]);
        }
        web_args.extend(common.iter().cloned());
        children.push(ChildProc::spawn_in(
            WEB_CONSOLE,
            "web",
            Beat::Web,
            &web_args,
            offboard,
        )?);
        println!("the operator's web console: http://{addr}/");
    }

    // The Foxglove bridge: a viewer, not part of the robot. It is not among the watched
    // children: its exit or death is reported and the robot runs on.
    let mut bridge_child = match foxglove {
        Some(addr) => {
            let mut args = vec![
                "foxglove".to_string(),
                "--addr".into(),
                addr.to_string(),
                "--world".into(),
                world_name.into(),
            ];
            args.extend(common.iter().cloned());
            Some(ChildProc::start(FOXGLOVE_BRIDGE, &args, offboard)?)
        }
        None => None,
    };

    let mut c = Console::watch(robot)?;
    if two_sites {
        let node = rt_core::services::node(&format!("robot-link-{}", std::process::id()))?;
        let sub =
            rt_core::services::subscriber::<rt_core::services::LinkStatusTopic>(&node, robot)?;
        link = Some((node, sub));
    }
    c.wait_for_state(true, Duration::from_secs(20))?;
    c.wait_for_state(false, Duration::from_secs(20))?;
    println!(
        "robot up: sim plant, OLMRA, OLARA, PLMRA, PLARA and the Supervisory Agent running{} (Ctrl-C stops everything)",
        if two_sites {
            ", the operative layers reached through the gateways"
        } else {
            ""
        }
    );

    let began = Instant::now();
    let over = |stop: &AtomicBool| {
        stop.load(Ordering::Relaxed) || duration.is_some_and(|d| began.elapsed().as_secs_f64() > d)
    };
    let mut result = Ok(());
    // The mission runs on its own thread so that the children are watched all along.
    let mut mission_thread = mission.map(|m| {
        let robot = robot.to_string();
        let stop = stop.clone();
        std::thread::spawn(move || supervisor::cli::run_mission(&robot, &m, &stop))
    });
    let mut watch = Watch::open(robot, kb)?;
    println!(
        "liveness: every child's heartbeat watched (hung after {:.0} ms: e-stop latched); restarts: {}",
        kb.launcher.heartbeat_timeout * 1e3,
        rt_core::config::LauncherConfig::CHILDREN
            .iter()
            .map(|n| match kb.launcher.policy(n) {
                RestartPolicy::Never => format!("{n} never"),
                RestartPolicy::OnFailure { limit } => format!("{n} on failure (≤ {limit})"),
            })
            .collect::<Vec<_>>()
            .join(", ")
    );
    let mut last = Instant::now();
    // `--duration` counts once the mission is over (as when it ran before the loop).
    while !stop.load(Ordering::Relaxed) && (mission_thread.is_some() || !over(&stop)) {
        if let Err(e) = watch.check(kb, &mut children, &mut c) {
            result = Err(e);
            stop.store(true, Ordering::Relaxed);
            break;
        }
        if mission_thread.as_ref().is_some_and(|t| t.is_finished())
            && let Some(t) = mission_thread.take()
        {
            let r = t
                .join()
                .unwrap_or_else(|_| Err(anyhow::anyhow!("the mission thread panicked")));
            if r.is_ok() {
                println!("mission over; showing live status (Ctrl-C stops)");
            } else {
                result = r;
            }
        }
        if let Some(v) = &mut bridge_child
            && let Ok(Some(code)) = v.try_wait()
        {
            println!("the Foxglove bridge exited ({code}); the robot runs on without it");
            bridge_child = None;
        }
        if last.elapsed() > Duration::from_secs(1) {
            print_status(&mut c);
            if let Some((_, sub)) = &link
                && let Some(l) = rt_core::services::take_newest(sub)
            {
                println!("{}", link_line(&l));
            }
            last = Instant::now();
        }
        std::thread::sleep(ESTOP_REPEAT);
    }
    println!("stopping");
    if let Some(mut v) = bridge_child {
        stop_viewer(&mut v);
    }
    for ch in children.iter_mut().rev() {
        ch.terminate();
    }
    if let Some(dir) = site_dir {
        let _ = std::fs::remove_dir_all(dir);
    }
    result
}

/// The name of `robot sim`'s Foxglove bridge child.
const FOXGLOVE_BRIDGE: &str = "Foxglove bridge";

/// Stops the Foxglove bridge child: SIGTERM, then SIGKILL after 3 s.
fn stop_viewer(v: &mut Child) {
    if let Ok(Some(_)) = v.try_wait() {
        return;
    }
    // SAFETY: plain kill(2) on our own child's pid.
    unsafe { libc::kill(v.id() as i32, libc::SIGTERM) };
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(3) {
        if let Ok(Some(_)) = v.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = v.kill();
    let _ = v.wait();
}

/// The name of `robot sim`'s web console child.
const WEB_CONSOLE: &str = "web console";

/// The recorder child of `robot sim --record FILE.mcap`: optional, never restarted, its
/// exit never stops the robot, and it has no heartbeat to watch.
const RECORDER: &str = "recorder";

/// One line for the off-board link's status.
pub fn link_line(l: &rt_core::frames::LinkStatus) -> String {
    use rt_core::frames::{link_drop, link_state};
    let state = match l.state {
        link_state::UP => "up",
        link_state::LOST => "LOST",
        _ => "connecting",
    };
    format!(
        "link {state}  delay p50 {:.2} ms p99 {:.2} ms ({} samples)  offset {:+.3} ms  in {} out {}  dropped: stale {} denied {} malformed {} link-lost {} rate {}",
        l.delay_p50_ns as f64 * 1e-6,
        l.delay_p99_ns as f64 * 1e-6,
        l.samples,
        l.offset_ns as f64 * 1e-6,
        l.frames_in,
        l.frames_out,
        l.dropped[link_drop::STALE],
        l.dropped[link_drop::DENIED],
        l.dropped[link_drop::MALFORMED],
        l.dropped[link_drop::LINK_LOST],
        l.dropped[link_drop::RATE],
    )
}

/// A Move Gripper point outside the start workspace: 2 m ahead of the start pose, 0.3 m to
/// its left, 0.9 m above the floor (in R_A); the `corridor_tour` mission's, for tests.
pub fn demo_point(start: Pose2) -> [f64; 3] {
    let (s, c) = start.theta.sin_cos();
    let (ahead, left) = (2.0, 0.3);
    [
        start.x + c * ahead - s * left,
        start.y + s * ahead + c * left,
        0.9,
    ]
}
