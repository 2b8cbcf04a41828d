//! `gateway certs`: a CA, the certificates of both sites signed by it (Common Name
//! `onboard` / `offboard`, a SAN for each address or name the link uses), the off-board
//! site's password and the on-board site's `user:password` file. Keys and passwords are
//! written with mode 0600.

use anyhow::{Context, Result};
use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    Issuer, KeyPair, KeyUsagePurpose,
};
use std::io::Read;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

/// The files `gateway certs` writes, by name in the output folder.
pub mod files {
    /// The CA's certificate (both sites trust it).
    pub const CA: &str = "ca.pem";
    /// The CA's key (keep it off both robots; needed only to issue more certificates).
    pub const CA_KEY: &str = "ca-key.pem";
    /// The on-board site's certificate.
    pub const ONBOARD: &str = "onboard.pem";
    /// The on-board site's key.
    pub const ONBOARD_KEY: &str = "onboard-key.pem";
    /// The off-board site's certificate.
    pub const OFFBOARD: &str = "offboard.pem";
    /// The off-board site's key.
    pub const OFFBOARD_KEY: &str = "offboard-key.pem";
    /// The off-board site's password (one line).
    pub const OFFBOARD_PASSWORD: &str = "offboard.password";
    /// The on-board listener's `user:password` lines.
    pub const USERS: &str = "users.txt";
}

fn write(path: &Path, text: &str, secret: bool) -> Result<()> {
    let mut o = std::fs::OpenOptions::new();
    o.write(true).create(true).truncate(true);
    if secret {
        o.mode(0o600);
    }
    use std::io::Write;
    let mut f = o
        .open(path)
        .with_context(|| format!("writing {}", path.display()))?;
    f.write_all(text.as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}

fn random_hex(n: usize) -> Result<String> {
    let mut b = vec![0u8; n];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut b))
        .context("reading /dev/urandom for the password")?;
    Ok(b.iter().map(|x| format!("{x:02x}")).collect())
}

fn site_params(cn: &str, sans: &[String]) -> Result<CertificateParams> {
    for s in sans {
        let dns = !s.is_empty()
            && s.bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'.' || b == b'-');
        if s.parse::<std::net::IpAddr>().is_err() && !dns {
            anyhow::bail!("SAN `{s}` is neither an IP address nor a DNS name");
        }
    }
    let mut p =
        CertificateParams::new(sans.to_vec()).context("a SAN is not an IP or a DNS name")?;
    let mut dn = DistinguishedName::new();
    dn.push(DnType::CommonName, cn);
    p.distinguished_name = dn;
    p.extended_key_usages = vec![
        ExtendedKeyUsagePurpose::ServerAuth,
        ExtendedKeyUsagePurpose::ClientAuth,
    ];
    p.key_usages = vec![
        KeyUsagePurpose::DigitalSignature,
        KeyUsagePurpose::KeyEncipherment,
    ];
    Ok(p)
}

/// Writes the CA, both sites' certificates and keys, the password and the users file into
/// `out`; `sans` are the IP addresses or DNS names the on-board listener is reached by
/// (the off-board certificate gets them too, for a fleet router). Returns the folder.
pub fn make(out: &Path, sans: &[String]) -> Result<PathBuf> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut ca = CertificateParams::new(Vec::<String>::new())?;
    let mut dn = DistinguishedName::new();
    dn.push(DnType::CommonName, "RobuTER gateway CA");
    ca.distinguished_name = dn;
    ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    let ca_key = KeyPair::generate().context("generating the CA key")?;
    let ca_cert = ca.self_signed(&ca_key).context("signing the CA")?;
    write(&out.join(files::CA), &ca_cert.pem(), false)?;
    write(&out.join(files::CA_KEY), &ca_key.serialize_pem(), true)?;
    let issuer = Issuer::new(ca, ca_key);
    for (cn, cert, key) in [
        ("onboard", files::ONBOARD, files::ONBOARD_KEY),
        ("offboard", files::OFFBOARD, files::OFFBOARD_KEY),
    ] {
        let k = KeyPair::generate().context("generating a site key")?;
        let c = site_params(cn, sans)?
            .signed_by(&k, &issuer)
            .with_context(|| format!("signing the {cn} certificate"))?;
        write(&out.join(cert), &c.pem(), false)?;
        write(&out.join(key), &k.serialize_pem(), true)?;
    }
    let pw = random_hex(24)?;
    write(
        &out.join(files::OFFBOARD_PASSWORD),
        &format!("{pw}\n"),
        true,
    )?;
    write(&out.join(files::USERS), &format!("offboard:{pw}\n"), true)?;
    Ok(out.to_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn certs_are_written_with_private_keys_hidden() {
        let dir = std::env::temp_dir().join(format!("gwcerts{}", std::process::id()));
        make(&dir, &["127.0.0.1".into(), "robot.local".into()]).unwrap();
        use std::os::unix::fs::PermissionsExt;
        for f in [
            files::CA_KEY,
            files::ONBOARD_KEY,
            files::OFFBOARD_PASSWORD,
            files::USERS,
        ] {
            let m = std::fs::metadata(dir.join(f)).unwrap().permissions().mode();
            assert_eq!(m & 0o077, 0, "{f} is readable by others");
        }
        let pem = std::fs::read_to_string(dir.join(files::ONBOARD)).unwrap();
        assert!(pem.starts_with("-----BEGIN CERTIFICATE-----"));
        let pw = std::fs::read_to_string(dir.join(files::OFFBOARD_PASSWORD)).unwrap();
        let users = std::fs::read_to_string(dir.join(files::USERS)).unwrap();
        assert_eq!(users, format!("offboard:{pw}"));
        assert!(make(&dir, &["not a name!".into()]).is_err());
        let _ = std::fs::remove_dir_all(dir);
    }
}
