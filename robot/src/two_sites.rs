//! The paper's deployment on one machine: the on-board site (sim plant, OLMRA, OLARA,
//! gateway) and the off-board site (gateway, piloting agents, console) in two iceoryx2
//! domains, so that the only path between them is the gateway pair over Zenoh with TLS.
//! This module makes a site pair's files: certificates from a fresh CA and both site
//! files, from the shipped `config/site-onboard.toml` and `config/site-offboard.toml`.

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// The shipped on-board site file.
pub const ONBOARD_TEMPLATE: &str = include_str!("../../config/site-onboard.toml");
/// The shipped off-board site file.
pub const OFFBOARD_TEMPLATE: &str = include_str!("../../config/site-offboard.toml");
/// The iceoryx2 domain of the on-board site.
pub const ONBOARD_DOMAIN: &str = "onboard";
/// The iceoryx2 domain of the off-board site.
pub const OFFBOARD_DOMAIN: &str = "offboard";

/// A free TCP port on loopback (the kernel's choice; free when this returns).
pub fn free_port() -> Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("finding a free port")?;
    Ok(l.local_addr()?.port())
}

/// A shipped site file with the robot id, the port and extra lines (`edits`: a whole
/// `key = value` line of the template replaced by another) applied.
pub fn site_text(template: &str, robot: &str, port: u16, edits: &[(&str, &str)]) -> String {
    let mut t = template
        .replace("robot = \"robuter\"", &format!("robot = \"{robot}\""))
        .replace("127.0.0.1:7447", &format!("127.0.0.1:{port}"));
    for (from, to) in edits {
        t = t.replace(from, to);
    }
    t
}

/// Writes `dir/certs/*` (a new CA, SAN 127.0.0.1) and `dir/site-onboard.toml`,
/// `dir/site-offboard.toml` for `robot` on `port`; returns the two site files.
pub fn make(dir: &Path, robot: &str, port: u16) -> Result<(PathBuf, PathBuf)> {
    gateway::certs::make(&dir.join("certs"), &["127.0.0.1".to_string()])?;
    let on = dir.join("site-onboard.toml");
    let off = dir.join("site-offboard.toml");
    std::fs::write(&on, site_text(ONBOARD_TEMPLATE, robot, port, &[]))
        .with_context(|| format!("writing {}", on.display()))?;
    std::fs::write(&off, site_text(OFFBOARD_TEMPLATE, robot, port, &[]))
        .with_context(|| format!("writing {}", off.display()))?;
    Ok((on, off))
}
