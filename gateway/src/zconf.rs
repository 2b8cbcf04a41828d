//! The Zenoh session config of a site: mode, endpoints, TLS, user/password authentication
//! and the access rules, built from the [`SiteConfig`]. The result holds a password: it is
//! never printed (no `Debug` of it is ever logged).

use crate::bridge::heartbeat_key;
use crate::config::{Side, SiteConfig};
use serde_json::{Value, json};

/// The key expressions the off-board identity may put on: commands, requests, missions and
/// its own heartbeats. Everything else it puts is denied.
pub fn offboard_put_keys(robot: &str) -> Vec<String> {
    vec![
        format!("robuter/{robot}/*/command"),
        format!("robuter/{robot}/*/request"),
        format!("robuter/{robot}/sa/mission"),
        heartbeat_key(robot, Side::Offboard),
    ]
}

/// The access-control section: default deny; the off-board subject may declare subscribers
/// on the robot's keys and put only on [`offboard_put_keys`]; this site may send it what it
/// subscribed to.
pub fn access_control(cfg: &SiteConfig) -> Value {
    let robot = &cfg.robot;
    let all = format!("robuter/{robot}/**");
    let mut subject = json!({ "id": "offboard" });
    if cfg.auth.dictionary_file.is_some() || cfg.auth.user.is_some() {
        subject["usernames"] = json!([cfg.offboard_identity]);
    } else {
        subject["cert_common_names"] = json!([cfg.offboard_identity]);
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": [
            {
                "id": "offboard_puts",
                "messages": ["put"],
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": offboard_put_keys(robot),
            },
            {
                "id": "offboard_subscribes",
                "messages": ["declare_subscriber"],
                "flows": ["ingress", "egress"],
                "permission": "allow",
                "key_exprs": [all],
            },
            {
                "id": "to_offboard",
                "messages": ["put"],
                "flows": ["egress"],
                "permission": "allow",
                "key_exprs": [all],
            },
        ],
        "subjects": [subject],
        "policies": [
            { "rules": ["offboard_puts", "offboard_subscribes", "to_offboard"], "subjects": ["offboard"] }
        ],
    })
}

/// The session config as JSON (with the password in it: keep it to yourself).
pub fn session_json(cfg: &SiteConfig) -> Value {
    let mut c = json!({
        "mode": cfg.mode.name(),
        "listen": { "endpoints": cfg.listen },
        "connect": {
            "endpoints": cfg.connect,
            // Reconnect fast when the peer comes back (the defaults wait up to 4 s).
            "retry": { "period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 2 },
        },
        // Endpoints are explicit: multicast scouting fails across NAT and VPNs.
        "scouting": { "multicast": { "enabled": false } },
        "timestamping": { "enabled": false },
        "transport": {
            "link": {},
            "auth": {},
        },
    });
    if cfg.mode == crate::config::ZenohMode::Client {
        // A client has one router: wait for it up to the peer timeout, then fail loudly
        // (Zenoh's default gives up at once when the router is not up yet).
        c["connect"]["timeout_ms"] = json!((cfg.peer_timeout * 1e3).round() as i64);
        c["connect"]["exit_on_failure"] = json!(true);
    }
    if let Some(t) = &cfg.tls {
        let p = |x: &std::path::Path| x.display().to_string();
        let mut tls = json!({
            "root_ca_certificate": p(&t.ca),
            "enable_mtls": t.mutual,
            "verify_name_on_connect": t.verify_name,
        });
        if let (Some(cert), Some(key)) = (&t.certificate, &t.private_key) {
            if !cfg.listen.is_empty() {
                tls["listen_certificate"] = json!(p(cert));
                tls["listen_private_key"] = json!(p(key));
            }
            if !cfg.connect.is_empty() {
                tls["connect_certificate"] = json!(p(cert));
                tls["connect_private_key"] = json!(p(key));
            }
        }
        c["transport"]["link"]["tls"] = tls;
    }
    let mut usrpwd = json!({});
    if let (Some(u), Some(pw)) = (&cfg.auth.user, &cfg.auth.password) {
        usrpwd["user"] = json!(u);
        usrpwd["password"] = json!(pw);
    }
    if let Some(d) = &cfg.auth.dictionary_file {
        usrpwd["dictionary_file"] = json!(d.display().to_string());
    }
    c["transport"]["auth"]["usrpwd"] = usrpwd;
    if cfg.access_control && cfg.side == Side::Onboard {
        c["access_control"] = access_control(cfg);
    }
    c
}

/// The Zenoh config of the site.
pub fn session_config(cfg: &SiteConfig) -> Result<zenoh::Config, String> {
    let text = session_json(cfg).to_string();
    // Zenoh's error may quote the config; keep only a generic message with the key name.
    zenoh::Config::from_json5(&text).map_err(|e| {
        let msg = e.to_string();
        if cfg
            .auth
            .password
            .as_deref()
            .is_some_and(|p| msg.contains(p))
        {
            "the Zenoh config was refused (details withheld: they quote the password)".into()
        } else {
            format!("the Zenoh config was refused: {msg}")
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn the_config_is_accepted_by_zenoh_and_has_the_acl() {
        let dir = std::env::temp_dir().join(format!("gwz{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("users"), "offboard:pw1\n").unwrap();
        let text = r#"
[site]
robot = "r9"
side = "onboard"
[zenoh]
mode = "peer"
listen = ["tcp/127.0.0.1:7999"]
plaintext = true
peer_timeout_ms = 1000
[auth]
dictionary_file = "users"
[link]
heartbeat_hz = 50
timeout_ms = 200
[[service]]
topic = "base/state"
direction = "to_offboard"
"#;
        let cfg = SiteConfig::parse(text, &dir.join("s.toml")).unwrap();
        let j = session_json(&cfg);
        assert_eq!(j["access_control"]["default_permission"], "deny");
        assert_eq!(
            j["access_control"]["rules"][0]["key_exprs"][0],
            "robuter/r9/*/command"
        );
        assert_eq!(
            j["access_control"]["subjects"][0]["usernames"][0],
            "offboard"
        );
        session_config(&cfg).expect("zenoh takes it");
        let _ = std::fs::remove_dir_all(&dir);
        let _ = Path::new("");
    }
}
