//! The `harness` command line (also `robot harness ...`): plant and operative layers in
//! one thread, on a virtual clock.
//!
//! - `harness lockstep`: plant, OLMRA and OLARA in lockstep, as fast as possible (a demo,
//!   optionally recorded as a candump trace).
//! - `harness replay`: a trace's card frames drive an operative layer; the commands it
//!   sends come out.
//! - `harness golden`: checks the committed golden trace of every shipped world against a
//!   fresh run (`--record` writes them anew).

use crate::golden;
use crate::lockstep::{self, Demo, Lockstep, LockstepOptions};
use crate::replay::{self, ControllerReplay, Target};
use anyhow::{Result, bail};
use clap::{Parser, Subcommand};
use operative::run::Role;
use rt_core::can::replay::{TraceFileSink, read_trace, write_trace};
use sim_plant::World;
use sim_plant::cli::{Common, load};
use std::ffi::OsString;
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "harness",
    version,
    about = "The simulated RobuTER/ULM and its operative layers in one thread, on a virtual clock"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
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
    /// Replay a candump trace: its card frames drive an operative layer; the commands it
    /// sends go out.
    Replay {
        /// Which layer: base (OLMRA) or arm (OLARA).
        #[arg(long, value_enum)]
        role: Role,
        /// Input candump log.
        #[arg(long)]
        trace: PathBuf,
        /// Output candump log (the layer's commands).
        #[arg(long)]
        out: PathBuf,
        /// Target: base `x_m,y_m,theta_deg`; arm `q1,..,q6` in degrees, `open` or `close`.
        #[arg(long, allow_hyphen_values = true)]
        target: Option<String>,
        /// When the target is given (ms after the trace's start; fractions allowed).
        #[arg(long, default_value_t = 100.0)]
        target_at_ms: f64,
        /// Request id of the target command.
        #[arg(long, default_value_t = 1)]
        request_id: u64,
        /// When the layer steps: every period from the trace's start (a lockstep trace),
        /// or at the cycles the trace shows it sending in (a live process's trace).
        #[arg(long, value_enum, default_value = "period")]
        pace: replay::Pace,
        /// Knowledge-base file (default: the embedded one).
        #[arg(long)]
        config: Option<PathBuf>,
        /// World whose start pose the base's odometry starts from.
        #[arg(long, default_value = "open_floor")]
        world: String,
    },
    /// Compare every shipped world's golden trace with a fresh lockstep run.
    Golden {
        /// Write the golden traces anew instead of comparing.
        #[arg(long)]
        record: bool,
    },
}

/// Runs the `harness` command line with `args` (the program name first).
pub fn main_with_args(args: Vec<OsString>) -> Result<()> {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .try_init();
    match Cli::parse_from(args).command {
        Command::Lockstep {
            common,
            target,
            arm,
            duration_s,
            record,
        } => lockstep(common, target, arm, duration_s, record),
        Command::Replay {
            role,
            trace,
            out,
            target,
            target_at_ms,
            request_id,
            pace,
            config,
            world,
        } => {
            let (kb, world) = load(config.as_ref(), &world)?;
            let target = target
                .map(|t| Target::parse(role, &t))
                .transpose()
                .map_err(anyhow::Error::msg)?;
            let records = read_trace(&trace)?;
            let opts = ControllerReplay {
                role,
                target,
                target_at_ns: if target_at_ms.is_finite() && target_at_ms >= 0.0 {
                    (target_at_ms * 1e6).round() as u64
                } else {
                    anyhow::bail!("--target-at-ms {target_at_ms}: not a time after the start")
                },
                request_id,
                pace,
            };
            let mut sink = TraceFileSink::create(&out)?;
            replay::replay_controller_into(&kb, world.start, opts, &records, &mut |r| {
                sink.push(r)
            })?;
            let sent = sink.finish()?;
            eprintln!(
                "{} frames in, {sent} commands out to {}",
                records.len(),
                out.display()
            );
            Ok(())
        }
        Command::Golden { record } => golden_traces(record),
    }
}

fn golden_traces(record: bool) -> Result<()> {
    let mut differ = 0;
    for name in golden::worlds() {
        let world = World::resolve(name)?;
        let fresh = golden::run(&world);
        let path = golden::path(name);
        if record {
            if let Some(dir) = path.parent() {
                std::fs::create_dir_all(dir)?;
            }
            std::fs::write(&path, &fresh)?;
            println!(
                "{name}: {} lines written to {}",
                fresh.lines().count(),
                path.display()
            );
            continue;
        }
        let golden = std::fs::read_to_string(&path).map_err(|e| {
            anyhow::anyhow!(
                "{}: {e} (record it with `harness golden --record`)",
                path.display()
            )
        })?;
        match golden::first_difference(&golden, &fresh) {
            None => println!(
                "{name}: same as {} ({} lines)",
                path.display(),
                fresh.lines().count()
            ),
            Some((line, g, f)) => {
                differ += 1;
                println!(
                    "{name}: differs from {} at line {line}\n  golden: {g}\n  fresh:  {f}",
                    path.display()
                );
            }
        }
    }
    if differ > 0 {
        bail!(
            "{differ} golden trace(s) differ: review, then `harness golden --record` if on purpose"
        );
    }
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
        write_trace(&path, ls.trace())?;
        println!("{} frames recorded to {}", ls.trace().len(), path.display());
    }
    Ok(())
}
