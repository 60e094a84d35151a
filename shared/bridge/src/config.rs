//! What a bridge mirrors and how it reaches its peer: the services going out and coming
//! in, the Zenoh endpoints (checked: loopback unless said otherwise in so many words), and
//! the Zenoh configuration built from them (peer mode, no scouting, short lease).

use std::path::PathBuf;
use std::time::Duration;

use pushq_launch::bridge::{check_directions, check_endpoint, check_rig, check_tls_files};
pub use pushq_launch::{BridgeRule, Service};

/// Zenoh user-password authentication: this bridge's own user and password, and the
/// peers it accepts (a `user:password` line each).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UserPassword {
    pub user: String,
    pub password: String,
    pub dictionary: PathBuf,
}

/// TLS with mutual authentication: this host's certificate and key (presented both when
/// listening and when connecting) and the CA every peer's certificate must be signed by.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TlsFiles {
    pub cert: PathBuf,
    pub key: PathBuf,
    pub ca: PathBuf,
}

/// Everything one bridge needs.
#[derive(Clone, Debug, PartialEq)]
pub struct BridgeConfig {
    /// The rig's name: the middle part of every key (`pushq/<rig>/state`).
    pub rig: String,
    /// Read from the local iceoryx2 domain, put on Zenoh.
    pub outgoing: Vec<Service>,
    /// Taken from Zenoh, published into the local iceoryx2 domain.
    pub incoming: Vec<Service>,
    /// Zenoh endpoints this bridge listens on (`tcp/127.0.0.1:7447`).
    pub listen: Vec<String>,
    /// Zenoh endpoints this bridge connects to (and reconnects to, for ever).
    pub connect: Vec<String>,
    /// Plain TCP off loopback is allowed (anyone on that network can then publish
    /// commands that move the stage).
    pub insecure: bool,
    /// Zenoh lease: a link silent this long is closed, and the connecting side dials again.
    pub lease: Duration,
    /// Incoming commands for a frame captured longer ago than this (on this host's clock)
    /// are refused as stale.
    pub max_command_age: Duration,
    /// One status line this often.
    pub status_interval: Duration,
    pub auth: Option<UserPassword>,
    /// Needed by every `tls/` endpoint.
    pub tls: Option<TlsFiles>,
}

/// The default endpoint when none is given: loopback only.
pub const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7447";

/// A refused configuration, naming the flag or value.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ConfigError {
    /// The rules a `[bridge]` table is checked by too.
    #[error(transparent)]
    Rule(#[from] BridgeRule),
    #[error("no service to bridge: give --out and/or --in")]
    Nothing,
    #[error("--lease-ms {0}: expected 100 to 60000")]
    BadLease(u128),
    #[error("zenoh configuration {key}: {detail}")]
    Zenoh { key: &'static str, detail: String },
}

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| format!("{s:?}")).collect();
    format!("[{}]", quoted.join(","))
}

impl BridgeConfig {
    /// Checks names, directions and endpoints. No endpoint at all = listen on loopback.
    pub fn check(mut self) -> Result<BridgeConfig, ConfigError> {
        check_rig(&self.rig)?;
        check_directions(&mut self.outgoing, &mut self.incoming)?;
        if self.outgoing.is_empty() && self.incoming.is_empty() {
            return Err(ConfigError::Nothing);
        }
        if self.listen.is_empty() && self.connect.is_empty() {
            self.listen.push(DEFAULT_LISTEN.to_string());
        }
        for e in self.listen.iter().chain(&self.connect) {
            check_endpoint(e, self.insecure, self.tls.is_some())?;
        }
        if let Some(tls) = &self.tls {
            check_tls_files(&tls.cert, &tls.key, &tls.ca)?;
        }
        let ms = self.lease.as_millis();
        if !(100..=60_000).contains(&ms) {
            return Err(ConfigError::BadLease(ms));
        }
        Ok(self)
    }

    /// The Zenoh configuration: peer mode, exactly these endpoints (a peer otherwise
    /// listens on every interface), no multicast or gossip scouting, a lease of
    /// [`BridgeConfig::lease`] and connection attempts bounded to a lease each and
    /// retried within a quarter of it, so the link is back soon after the network.
    pub fn zenoh(&self) -> Result<zenoh::Config, ConfigError> {
        let lease = self.lease.as_millis() as u64;
        let mut settings: Vec<(&'static str, String)> = vec![
            ("mode", "\"peer\"".into()),
            ("listen/endpoints", json_list(&self.listen)),
            ("connect/endpoints", json_list(&self.connect)),
            ("scouting/multicast/enabled", "false".into()),
            ("scouting/gossip/enabled", "false".into()),
            ("transport/link/tx/lease", lease.to_string()),
            ("transport/link/tx/keep_alive", "4".into()),
            ("transport/unicast/open_timeout", lease.to_string()),
            ("transport/unicast/accept_timeout", lease.to_string()),
            (
                "connect/retry",
                format!(
                    "{{period_init_ms: {}, period_max_ms: {}, period_increase_factor: 2}}",
                    (lease / 10).max(10),
                    (lease / 4).max(10)
                ),
            ),
        ];
        if let Some(auth) = &self.auth {
            settings.extend([
                ("transport/auth/usrpwd/user", format!("{:?}", auth.user)),
                (
                    "transport/auth/usrpwd/password",
                    format!("{:?}", auth.password),
                ),
                (
                    "transport/auth/usrpwd/dictionary_file",
                    format!("{:?}", auth.dictionary.display().to_string()),
                ),
            ]);
        }
        if let Some(tls) = &self.tls {
            let file = |p: &PathBuf| format!("{:?}", p.display().to_string());
            // Mutual: a listener asks every peer for a certificate signed by the CA; a
            // connecting bridge presents the same one and checks the listener's against the
            // CA and the IP address it dialled.
            settings.extend([
                ("transport/link/tls/root_ca_certificate", file(&tls.ca)),
                ("transport/link/tls/listen_certificate", file(&tls.cert)),
                ("transport/link/tls/listen_private_key", file(&tls.key)),
                ("transport/link/tls/connect_certificate", file(&tls.cert)),
                ("transport/link/tls/connect_private_key", file(&tls.key)),
                ("transport/link/tls/enable_mtls", "true".into()),
                ("transport/link/tls/verify_name_on_connect", "true".into()),
                ("transport/link/tls/close_link_on_expiration", "true".into()),
            ]);
        }
        let mut config = zenoh::Config::default();
        for (key, value) in settings {
            config
                .insert_json5(key, &value)
                .map_err(|e| ConfigError::Zenoh {
                    key,
                    detail: e.to_string(),
                })?;
        }
        Ok(config)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> BridgeConfig {
        BridgeConfig {
            rig: "rig1".into(),
            outgoing: vec![Service::State, Service::Motor],
            incoming: vec![Service::Command],
            listen: vec![],
            connect: vec![],
            insecure: false,
            lease: Duration::from_secs(1),
            max_command_age: Duration::from_millis(500),
            status_interval: Duration::from_secs(5),
            auth: None,
            tls: None,
        }
    }

    #[test]
    fn no_endpoint_means_loopback_only_and_keys_carry_the_rig() {
        let c = config().check().unwrap();
        assert_eq!(c.listen, vec![DEFAULT_LISTEN.to_string()]);
        assert!(c.connect.is_empty());
        assert_eq!(Service::State.key(&c.rig), "pushq/rig1/state");
        assert_eq!(Service::parse("pushq/motor"), Ok(Service::Motor));
        c.zenoh().unwrap();
    }

    #[test]
    fn plain_tcp_off_loopback_needs_insecure_in_so_many_words() {
        let mut c = config();
        c.connect = vec!["tcp/10.77.0.1:7447".into()];
        assert_eq!(
            c.clone().check().unwrap_err(),
            ConfigError::Rule(BridgeRule::Insecure("tcp/10.77.0.1:7447".into()))
        );
        c.insecure = true;
        c.check().unwrap();
        let mut c = config();
        c.listen = vec!["tcp/[::1]:7447".into()];
        c.check().unwrap();
    }

    #[test]
    fn tls_endpoints_need_the_three_files_and_no_insecure() {
        let mut c = config();
        c.connect = vec!["tls/10.77.0.1:7447".into()];
        assert_eq!(
            c.clone().check().unwrap_err(),
            ConfigError::Rule(BridgeRule::NoTlsFiles("tls/10.77.0.1:7447".into()))
        );
        let dir = std::env::temp_dir().join(format!("pushq-bridge-tls-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let pem = |name: &str, label: &str| {
            let p = dir.join(name);
            std::fs::write(
                &p,
                format!("-----BEGIN {label}-----\nAA==\n-----END {label}-----\n"),
            )
            .unwrap();
            p
        };
        c.tls = Some(TlsFiles {
            cert: pem("host.crt", "CERTIFICATE"),
            key: pem("host.key", "CERTIFICATE"),
            ca: pem("ca.crt", "CERTIFICATE"),
        });
        let msg = c.clone().check().unwrap_err().to_string();
        assert!(
            msg.starts_with("TLS key ") && msg.ends_with("with a PRIVATE KEY block"),
            "{msg}"
        );
        c.tls.as_mut().unwrap().key = pem("host.key", "EC PRIVATE KEY");
        let c = c.check().unwrap();
        let z = c.zenoh().unwrap();
        assert_eq!(
            z.get_json("transport/link/tls/enable_mtls").unwrap(),
            "true"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn bad_input_is_named() {
        for (e, expected) in [
            (
                "udp/127.0.0.1:7447",
                "endpoint \"udp/127.0.0.1:7447\": expected",
            ),
            (
                "tcp/localhost:7447",
                "endpoint \"tcp/localhost:7447\": expected",
            ),
            ("tcp/127.0.0.1:0", "endpoint \"tcp/127.0.0.1:0\": expected"),
        ] {
            let mut c = config();
            c.listen = vec![e.into()];
            let msg = c.check().unwrap_err().to_string();
            assert!(msg.starts_with(expected), "{msg}");
        }
        let mut c = config();
        c.rig = "a/b".into();
        assert_eq!(
            c.check().unwrap_err(),
            ConfigError::Rule(BridgeRule::BadRig("a/b".into()))
        );
        let mut c = config();
        c.incoming.push(Service::State);
        assert_eq!(
            c.check().unwrap_err(),
            ConfigError::Rule(BridgeRule::BothWays("pushq/state"))
        );
        assert_eq!(
            Service::parse("frames"),
            Err(BridgeRule::UnknownService("frames".into()))
        );
    }
}
