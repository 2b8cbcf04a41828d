//! The `gateway` command line (also `robot gateway …`): `run` a site, make `certs`, and
//! `probe-put`, a tool for the security tests that puts frames on any key of the robot
//! with a site's credentials, as a misbehaving peer would.

use crate::config::SiteConfig;
use crate::envelope::{self, Kind};
use anyhow::{Result, bail};
use clap::{Parser, Subcommand};
use std::ffi::OsString;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// `gateway run|certs|probe-put`.
#[derive(Parser, Debug)]
#[command(
    name = "gateway",
    about = "The RobuTER/ULM off-board link: iceoryx2 services over Zenoh"
)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Cmd,
}

/// Subcommands of `gateway`.
#[derive(Subcommand, Debug)]
pub enum Cmd {
    /// Run the gateway of a site until Ctrl-C.
    Run {
        /// The site file (e.g. config/site-onboard.toml).
        #[arg(long, value_name = "FILE")]
        config: PathBuf,
    },
    /// Make a CA, both sites' certificates, the off-board password and the users file.
    Certs {
        /// Output folder.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// An IP address or DNS name the on-board listener is reached by (repeatable).
        #[arg(long, required = true)]
        san: Vec<String>,
    },
    /// Put COUNT zero frames of TOPIC's size on `robuter/<robot>/<TOPIC>` with a site's
    /// credentials (security tests: what a misbehaving peer would do).
    ProbePut {
        /// The site file whose credentials and endpoints to use.
        #[arg(long, value_name = "FILE")]
        config: PathBuf,
        /// The topic path (any key under the robot, e.g. base/state).
        #[arg(long)]
        topic: String,
        /// Frames to put, one every 20 ms.
        #[arg(long, default_value_t = 50)]
        count: u32,
        /// Payload bytes (default: the size of TOPIC's frame, 168 if unknown).
        #[arg(long)]
        bytes: Option<usize>,
    },
}

/// Entry of the binary (and of `robot gateway …`).
pub fn main_with_args(args: Vec<OsString>) -> Result<()> {
    let cli = Cli::parse_from(args);
    use std::io::IsTerminal;
    let _ = tracing_subscriber::fmt()
        .with_ansi(std::io::stdout().is_terminal())
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| {
                tracing_subscriber::EnvFilter::new(
                    "info,zenoh=warn,zenoh_transport=warn,zenoh_link_tls=warn",
                )
            }),
        )
        .try_init();
    rt_core::services::quiet_iceoryx2();
    match cli.command {
        Cmd::Run { config } => crate::run::run_file(&config),
        Cmd::Certs { out, san } => {
            let dir = crate::certs::make(&out, &san)?;
            println!(
                "CA, certificates, keys and passwords written to {} (SAN {san:?})",
                dir.display()
            );
            Ok(())
        }
        Cmd::ProbePut {
            config,
            topic,
            count,
            bytes,
        } => {
            let cfg = SiteConfig::load(&config)?;
            let session = crate::run::open_session(&cfg)?;
            let start = Instant::now();
            let connected = |s: &zenoh::Session| {
                s.info().peers_zid().wait().count() + s.info().routers_zid().wait().count()
            };
            while connected(&session) == 0 {
                if start.elapsed() > Duration::from_secs_f64(cfg.peer_timeout) {
                    bail!("no peer within {} s", cfg.peer_timeout);
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            // Let the peer's subscriber declarations arrive, so that no put finds no route.
            std::thread::sleep(Duration::from_millis(500));
            let key = crate::bridge::key(&cfg.robot, &topic);
            let n = bytes.unwrap_or_else(|| frame_size(&topic));
            let payload = vec![0u8; n];
            let mut buf = Vec::new();
            for k in 0..count {
                envelope::encode(
                    Kind::Frame,
                    u64::from(k) + 1,
                    rt_core::cycle::now_ns(),
                    &payload,
                    &mut buf,
                );
                if let Err(e) = session.put(key.clone(), buf.clone()).wait() {
                    bail!("put on {key}: {e}");
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            println!("put {count} frame(s) of {n} bytes on {key}");
            let _ = session.close().wait();
            Ok(())
        }
    }
}

fn frame_size(topic: &str) -> usize {
    use rt_core::frames::*;
    match topic {
        "base/state" => size_of::<BaseState>(),
        "arm/state" => size_of::<ArmState>(),
        "base/command" => size_of::<BaseCommand>(),
        "arm/command" => size_of::<ArmCommand>(),
        "plara/request" | "plmra/request" => size_of::<Request>(),
        _ => 168,
    }
}
