//! The `sim-plant` command line (also `robot sim-plant ...`): the simulated RobuTER/ULM
//! (MPC555 cards, physics, sonar, laser).
//!
//! - `sim-plant run`: real time, on the iceoryx2 simulated CAN bus.
//! - `sim-plant lockstep`: plant and both operative layers in one thread, as fast as possible.
//! - `sim-plant replay plant|controller`: candump trace in, candump trace out.

use crate::lockstep::{self, Demo, Lockstep, LockstepOptions};
use crate::realtime::{self, RunConfig};
use crate::replay::{self, ControllerReplay, Role, Target};
use crate::{PlantOptions, World};
use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand, ValueEnum};
use rt_core::config::KnowledgeBase;
use std::ffi::OsString;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

#[derive(Parser)]
#[command(
    name = "sim-plant",
    version,
    about = "The simulated RobuTER/ULM behind its CAN bus"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Options every mode shares.
#[derive(clap::Args)]
struct Common {
    /// World: a built-in name (open_floor, corridor_box, cluttered_room) or a TOML file.
    #[arg(long, default_value = "open_floor")]
    world: String,
    /// Knowledge-base file (default: the embedded RobuTER/ULM one).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Seed of the plant's noise and slip.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

#[derive(Subcommand)]
enum Command {
    /// Run the plant in real time on the iceoryx2 sim bus until Ctrl-C or SIGTERM.
    Run {
        #[command(flatten)]
        common: Common,
        /// Robot id in the service names (default: the knowledge base's).
        #[arg(long)]
        robot: Option<String>,
        /// Do not ask for SCHED_FIFO, CPU pinning or locked memory.
        #[arg(long)]
        no_rt: bool,
    },
    /// Run plant, OLMRA and OLARA in lockstep (a demo; no wall clock, no iceoryx2).
    Lockstep {
        #[command(flatten)]
        common: Common,
        /// Base target `x_m,y_m,theta_deg` (default: the world's demo target).
        #[arg(long, allow_hyphen_values = true)]
        target: Option<String>,
        /// Arm target `q1,..,q6` in degrees.
        #[arg(long, allow_hyphen_values = true)]
        arm: Option<String>,
        /// Longest simulated time (s).
        #[arg(long, default_value_t = 120.0)]
        duration_s: f64,
        /// Write the bus traffic as a candump log.
        #[arg(long)]
        record: Option<PathBuf>,
    },
    /// Replay a candump trace.
    Replay {
        #[command(subcommand)]
        direction: Direction,
    },
}

#[derive(Subcommand)]
enum Direction {
    /// The trace's BASE_CMD / ARM_A_CMD / ARM_B_CMD drive the simulated cards; their frames go out.
    Plant {
        #[command(flatten)]
        common: Common,
        /// Input candump log.
        #[arg(long)]
        trace: PathBuf,
        /// Output candump log (the cards' frames).
        #[arg(long)]
        out: PathBuf,
        /// Keep simulating this long after the last command (ms).
        #[arg(long, default_value_t = 0)]
        tail_ms: u64,
    },
    /// The trace's card frames drive an operative layer; the commands it sends go out.
    Controller {
        /// Which layer: base (OLMRA) or arm (OLARA).
        #[arg(long, value_enum)]
        role: RoleArg,
        /// Input candump log.
        #[arg(long)]
        trace: PathBuf,
        /// Output candump log (the layer's commands).
        #[arg(long)]
        out: PathBuf,
        /// Target: base `x_m,y_m,theta_deg`; arm `q1,..,q6` in degrees, `open` or `close`.
        #[arg(long, allow_hyphen_values = true)]
        target: Option<String>,
        /// When the target is given (ms after the trace's start).
        #[arg(long, default_value_t = 100)]
        target_at_ms: u64,
        /// Request id of the target command.
        #[arg(long, default_value_t = 1)]
        request_id: u64,
        /// Knowledge-base file (default: the embedded one).
        #[arg(long)]
        config: Option<PathBuf>,
        /// World whose start pose the base's odometry starts from.
        #[arg(long, default_value = "open_floor")]
        world: String,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum RoleArg {
    Base,
    Arm,
}

fn load(config: Option<&PathBuf>, world: &str) -> Result<(KnowledgeBase, World)> {
    let kb = KnowledgeBase::load_or_embedded(config.map(PathBuf::as_path))?;
    let world = World::resolve(world)?;
    world.check_start(&kb.base)?;
    Ok((kb, world))
}

/// Runs the `sim-plant` command line with `args` (the program name first).
pub fn main_with_args(args: Vec<OsString>) -> Result<()> {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .try_init();
    match Cli::parse_from(args).command {
        Command::Run {
            common,
            robot,
            no_rt,
        } => run(common, robot, no_rt),
        Command::Lockstep {
            common,
            target,
            arm,
            duration_s,
            record,
        } => lockstep(common, target, arm, duration_s, record),
        Command::Replay {
            direction:
                Direction::Plant {
                    common,
                    trace,
                    out,
                    tail_ms,
                },
        } => {
            let (kb, world) = load(common.config.as_ref(), &common.world)?;
            let records = replay::read_trace(&trace)?;
            let cards = replay::replay_plant(
                &kb,
                &world,
                common.seed,
                PlantOptions::default(),
                &records,
                tail_ms * 1_000_000,
            )?;
            replay::write_trace(&out, &cards)?;
            eprintln!(
                "{} frames in, {} card frames out to {}",
                records.len(),
                cards.len(),
                out.display()
            );
            Ok(())
        }
        Command::Replay {
            direction:
                Direction::Controller {
                    role,
                    trace,
                    out,
                    target,
                    target_at_ms,
                    request_id,
                    config,
                    world,
                },
        } => {
            let (kb, world) = load(config.as_ref(), &world)?;
            let role = match role {
                RoleArg::Base => Role::Base,
                RoleArg::Arm => Role::Arm,
            };
            let target = target
                .map(|t| Target::parse(role, &t))
                .transpose()
                .map_err(anyhow::Error::msg)?;
            let records = replay::read_trace(&trace)?;
            let opts = ControllerReplay {
                role,
                target,
                target_at_ns: target_at_ms * 1_000_000,
                request_id,
            };
            let sent = replay::replay_controller(&kb, world.start, opts, &records)?;
            replay::write_trace(&out, &sent)?;
            eprintln!(
                "{} frames in, {} commands out to {}",
                records.len(),
                sent.len(),
                out.display()
            );
            Ok(())
        }
    }
}

fn run(common: Common, robot: Option<String>, no_rt: bool) -> Result<()> {
    let (kb, world) = load(common.config.as_ref(), &common.world)?;
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    ctrlc::set_handler(move || flag.store(true, Ordering::Release))
        .context("cannot install the Ctrl-C/SIGTERM handler")?;
    let mut cfg = RunConfig::new(&kb);
    cfg.seed = common.seed;
    cfg.realtime = !no_rt;
    if let Some(r) = robot {
        cfg.robot = r;
    }
    tracing::info!(world = %world.name, robot = %cfg.robot, seed = cfg.seed, "sim-plant running");
    let report = realtime::run(&kb, &world, &cfg, stop)?;
    if let Some(g) = &report.grant
        && cfg.realtime
        && !g.realtime
    {
        tracing::warn!(refused = ?g.refused, "ran without full realtime rights");
    }
    tracing::info!(
        cycles = report.cycles,
        overruns = report.overruns,
        "sim-plant stopped"
    );
    Ok(())
}

fn lockstep(
    common: Common,
    target: Option<String>,
    arm: Option<String>,
    duration_s: f64,
    record: Option<PathBuf>,
) -> Result<()> {
    let (kb, world) = load(common.config.as_ref(), &common.world)?;
    let target = match target {
        Some(t) => match Target::parse(Role::Base, &t).map_err(anyhow::Error::msg)? {
            Target::Base(p) => Some(p),
            _ => unreachable!("a base target parses to a pose"),
        },
        None => world.target,
    };
    let arm = match arm {
        Some(a) => match Target::parse(Role::Arm, &a).map_err(anyhow::Error::msg)? {
            Target::Arm(q) => Some(q),
            _ => bail!("--arm takes six joint angles in degrees"),
        },
        None => None,
    };
    if !(duration_s.is_finite() && duration_s > 0.0) {
        bail!("--duration-s must be > 0");
    }
    let opts = LockstepOptions {
        record: record.is_some(),
        ..LockstepOptions::default()
    };
    let mut ls = Lockstep::with_options(&kb, &world, common.seed, opts);
    let demo = Demo {
        base: target,
        arm,
        start_ns: 100_000_000,
        duration_ns: (duration_s * 1e9) as u64,
    };
    let reached = lockstep::run_demo(&mut ls, &demo, |ls| {
        let (t, s) = (ls.plant().truth(), ls.base_state());
        println!(
            "t={:7.3} s  truth ({:6.3}, {:6.3}, {:7.2}°)  odometry ({:6.3}, {:6.3})  clearance {:.3} m  contacts {}  flags {:#x}",
            ls.time_ns() as f64 * 1e-9,
            t.base_pose[0],
            t.base_pose[1],
            t.base_pose[2].to_degrees(),
            s.x,
            s.y,
            t.clearance,
            t.contacts,
            s.flags
        );
    });
    println!(
        "{}",
        if reached {
            "target reached"
        } else {
            "time is up"
        }
    );
    if let Some(path) = record {
        replay::write_trace(&path, ls.trace())?;
        println!("{} frames recorded to {}", ls.trace().len(), path.display());
    }
    Ok(())
}
