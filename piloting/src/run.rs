//! The `piloting` process: PLMRA (`base`), PLARA (`arm`) or both agents in one process
//! (`both`, each on its own thread with its own iceoryx2 node and ports), stepping every
//! [`STEP`] until Ctrl-C or SIGTERM; on the way out each agent ends its running request and
//! stops what it moves.

use crate::plara::Plara;
use crate::plmra::Plmra;
use clap::{Parser, ValueEnum};
use rt_core::config::KnowledgeBase;
use std::ffi::OsString;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Period of the agents' steps: they decide, the operative loops run the motion.
pub const STEP: Duration = Duration::from_millis(10);

/// Which agents the process runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Role {
    /// PLMRA, the piloting of the mobile base.
    Base,
    /// PLARA, the piloting of the manipulator.
    Arm,
    /// Both agents, one thread each.
    Both,
}

/// `piloting base|arm|both [--config FILE] [--robot ID]`.
#[derive(Parser, Debug)]
#[command(
    name = "piloting",
    about = "PLMRA and PLARA, the piloting layers of RobuTER/ULM"
)]
pub struct Cli {
    /// Which agents to run.
    #[arg(value_enum)]
    pub role: Role,
    /// Knowledge-base file (TOML); the embedded RobuTER/ULM one when absent.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Robot id (part of every service name), overriding the knowledge base.
    #[arg(long, value_name = "ID")]
    pub robot: Option<String>,
    /// The site's known map for PLMRA's base placement: a world (a shipped name or a world
    /// file) whose walls, boxes and solid objects count as occupied even where the sensors
    /// have not seen them (a table's far side). Without it, unseen cells count as free.
    #[arg(long, value_name = "WORLD")]
    pub map: Option<String>,
}

/// Runs one agent until `stop` under its realtime priority (`agents.<name>`), stepping
/// at its `rate_hz` (the shipped 100 Hz is [`STEP`]) at absolute times.
fn run_agent<A>(
    name: &str,
    cfg: &rt_core::config::AgentConfig,
    open: impl FnOnce(&iceoryx2::node::Node<rt_core::services::Ipc>) -> anyhow::Result<A>,
    mut step: impl FnMut(&mut A),
    shutdown: impl FnOnce(&mut A),
    stop: &AtomicBool,
) -> anyhow::Result<()> {
    let node = rt_core::services::node(&format!("{name}-{}", std::process::id()))?;
    let mut agent = open(&node)?;
    let _rt = rt_core::cycle::prepare_agent(&name.to_uppercase(), cfg);
    tracing::info!("{name} running");
    let period = Duration::from_nanos(cfg.period_ns());
    rt_core::requests::step_until(&mut agent, period, &mut step, stop);
    shutdown(&mut agent);
    Ok(())
}

/// Entry of the process (and of `robot piloting ...`).
pub fn main_with_args(args: Vec<OsString>) -> anyhow::Result<()> {
    let cli = Cli::parse_from(args);
    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .try_init();
    rt_core::services::quiet_iceoryx2();
    let mut kb = KnowledgeBase::load_or_embedded(cli.config.as_deref())?;
    rt_core::services::use_limits(kb.services)?;
    if let Some(r) = cli.robot {
        kb.robot_id = r;
    }
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    ctrlc::set_handler(move || flag.store(true, Ordering::Release))
        .map_err(|e| anyhow::anyhow!("cannot install the Ctrl-C / SIGTERM handler: {e}"))?;
    println!(
        "piloting {:?} for robot `{}` ({})",
        cli.role,
        kb.robot_id,
        kb.source.display()
    );
    let map = cli
        .map
        .as_deref()
        .map(rt_core::world::World::resolve)
        .transpose()?;
    if let Some(w) = &map {
        println!(
            "PLMRA's known map: world `{}` ({} obstacles)",
            w.name,
            w.obstacles().len()
        );
    }
    let base = {
        let (kb, stop) = (kb.clone(), Arc::clone(&stop));
        let map = map.map(|w| (w.obstacles().to_vec(), w.bounds()));
        move || {
            run_agent(
                "plmra",
                &kb.agents.plmra,
                |n| {
                    let mut p = Plmra::open(n, &kb)?;
                    if let Some((m, bounds)) = map {
                        p.set_map(m);
                        if let Some((lo, hi)) = bounds {
                            p.set_bounds(lo, hi);
                        }
                    }
                    Ok(p)
                },
                Plmra::step,
                Plmra::shutdown,
                &stop,
            )
        }
    };
    let arm = {
        let (kb, stop) = (kb.clone(), Arc::clone(&stop));
        move || {
            run_agent(
                "plara",
                &kb.agents.plara,
                |n| Plara::open(n, &kb),
                Plara::step,
                Plara::shutdown,
                &stop,
            )
        }
    };
    let result = match cli.role {
        Role::Base => base(),
        Role::Arm => arm(),
        Role::Both => {
            let b = std::thread::Builder::new()
                .name("plmra".into())
                .spawn(base)?;
            let a = arm();
            // One agent failing to start stops the other.
            if a.is_err() {
                stop.store(true, Ordering::Release);
            }
            let b = b
                .join()
                .map_err(|_| anyhow::anyhow!("the PLMRA thread panicked"))?;
            a.and(b)
        }
    };
    println!("piloting stopped");
    result
}
