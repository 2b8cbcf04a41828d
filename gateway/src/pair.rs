//! A site pair's files for one machine (the launcher's `--two-sites`, the system tests and
//! the bench): certificates from a fresh CA and both site files, made from the shipped
//! `config/site-onboard.toml` and `config/site-offboard.toml` with the robot id and the
//! port put in.

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// The shipped on-board site file.
pub const ONBOARD_TEMPLATE: &str = include_str!("../../config/site-onboard.toml");
/// The shipped off-board site file.
pub const OFFBOARD_TEMPLATE: &str = include_str!("../../config/site-offboard.toml");

/// A free TCP port on loopback (the kernel's choice; free when this returns).
pub fn free_port() -> Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("finding a free port")?;
    Ok(l.local_addr()?.port())
}

/// A site file from a template with the robot id, the port and `edits` (each replaces one
/// piece of text by another) applied.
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
    crate::certs::make(&dir.join("certs"), &["127.0.0.1".to_string()])?;
    let on = dir.join("site-onboard.toml");
    let off = dir.join("site-offboard.toml");
    std::fs::write(&on, site_text(ONBOARD_TEMPLATE, robot, port, &[]))
        .with_context(|| format!("writing {}", on.display()))?;
    std::fs::write(&off, site_text(OFFBOARD_TEMPLATE, robot, port, &[]))
        .with_context(|| format!("writing {}", off.display()))?;
    Ok((on, off))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Side, SiteConfig};

    #[test]
    fn the_shipped_site_files_load() {
        let dir = std::env::temp_dir().join(format!("gwpair{}", std::process::id()));
        let (on, off) = make(&dir, "r7", 17999).unwrap();
        let on = SiteConfig::load(&on).unwrap();
        let off = SiteConfig::load(&off).unwrap();
        assert_eq!((on.side, off.side), (Side::Onboard, Side::Offboard));
        assert_eq!(on.listen, vec!["tls/127.0.0.1:17999".to_string()]);
        assert_eq!(off.connect, on.listen);
        assert_eq!(on.robot, "r7");
        assert_eq!(on.services, off.services);
        assert!(off.auth.password.is_some() && on.auth.dictionary_file.is_some());
        let _ = std::fs::remove_dir_all(dir);
    }
}
