//! `kin`: the DKM, IKM, position-only IKM and workspace test of the ULM on JSON lines
//! (one request per stdin line, one response per stdout line; see `piloting::kin`).
//!
//! ```text
//! kin [--config FILE] [--frame arm|robot] [--base X,Y,THETA] fk|ik|ik-point|reach
//! ```

use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};
use piloting::kin::{Command, Frame, Kin};
use rt_core::config::KnowledgeBase;
use rt_core::odometry::Pose2;
use std::path::PathBuf;

/// Kinematics of the ULM on JSON lines.
#[derive(Parser)]
#[command(version, about)]
struct Args {
    /// Knowledge-base file (default: the embedded RobuTER/ULM one).
    #[arg(long, global = true)]
    config: Option<PathBuf>,
    /// Frame of poses and points: R_M (`arm`) or R_A (`robot`, through the base pose).
    #[arg(long, value_enum, default_value_t = FrameArg::Arm, global = true)]
    frame: FrameArg,
    /// Base pose X_B,Y_B,θ_B (m, m, rad) for `--frame robot`; a request's "base" overrides it.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true, global = true)]
    base: Option<Vec<f64>>,
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Clone, Copy, ValueEnum)]
enum FrameArg {
    /// The manipulator frame R_M.
    Arm,
    /// The absolute frame R_A.
    Robot,
}

#[derive(Clone, Copy, Subcommand)]
enum Cmd {
    /// DKM.
    #[command(about = r#"DKM: {"q":[6]} -> {"pose":[16],"position":[3]}"#)]
    Fk,
    /// IKM.
    #[command(about = r#"IKM: {"pose":[16],"current":[6]?} -> {"solutions":[[6],...]}"#)]
    Ik,
    /// Position-only IKM.
    #[command(
        about = r#"Position-only IKM: {"point":[3],"current":[6]?} -> {"q":[6],"pose":[16],"solutions":[...]}"#
    )]
    IkPoint,
    /// Workspace test.
    #[command(about = r#"Workspace test: {"point":[3]} -> {"reachable":bool,"reason":...}"#)]
    Reach,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let kb = KnowledgeBase::load_or_embedded(args.config.as_deref())?;
    let frame = match (args.frame, args.base.as_deref()) {
        (FrameArg::Arm, None) => Frame::Manipulator,
        (FrameArg::Arm, Some(_)) => anyhow::bail!("--base needs --frame robot"),
        (FrameArg::Robot, None) => Frame::Robot(Pose2::default()),
        (FrameArg::Robot, Some(&[x, y, theta])) => Frame::Robot(Pose2 { x, y, theta }),
        (FrameArg::Robot, Some(_)) => anyhow::bail!("--base takes X,Y,THETA"),
    };
    let kin = Kin::new(&kb, frame).with_context(|| format!("{}", kb.source.display()))?;
    let command = match args.command {
        Cmd::Fk => Command::Fk,
        Cmd::Ik => Command::Ik,
        Cmd::IkPoint => Command::IkPoint,
        Cmd::Reach => Command::Reach,
    };
    kin.run(command, std::io::stdin().lock(), std::io::stdout().lock())?;
    Ok(())
}
