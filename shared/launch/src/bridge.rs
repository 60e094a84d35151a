//! The bridge's rules and the launch file's `[bridge]` table: which pushq services cross
//! to another host and how its peer is reached. The rules (service names, endpoints,
//! loopback unless `insecure`, TLS files) are here once, for the table and for
//! pushq-bridge's own flags; the supervisor turns the table into pushq-bridge's arguments.

use std::net::{IpAddr, SocketAddr};
use std::ops::Range;
use std::path::{Path, PathBuf};

use pushq_messages::{COMMAND, MOTOR, STATE, STATS, TRUTH};
use serde::Deserialize;
use toml::Spanned;

/// The pushq services a bridge can carry (frames are not bridged yet).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Service {
    State,
    Command,
    Motor,
    Stats,
    Truth,
}

impl Service {
    pub const ALL: [Service; 5] = [
        Service::State,
        Service::Command,
        Service::Motor,
        Service::Stats,
        Service::Truth,
    ];

    /// The iceoryx2 service name (`pushq/state`, ...).
    pub fn iceoryx2_name(self) -> &'static str {
        match self {
            Service::State => STATE,
            Service::Command => COMMAND,
            Service::Motor => MOTOR,
            Service::Stats => STATS,
            Service::Truth => TRUTH,
        }
    }

    /// The last part of its names: `state`, `command`, `motor`, `stats`, `truth`.
    pub fn short(self) -> &'static str {
        let name = self.iceoryx2_name();
        name.strip_prefix("pushq/").unwrap_or(name)
    }

    /// Its Zenoh key expression for rig `rig`: `pushq/<rig>/<service>`.
    pub fn key(self, rig: &str) -> String {
        format!("pushq/{rig}/{}", self.short())
    }

    pub fn parse(s: &str) -> Result<Service, BridgeRule> {
        Service::ALL
            .into_iter()
            .find(|svc| svc.short() == s || svc.iceoryx2_name() == s)
            .ok_or_else(|| BridgeRule::UnknownService(s.to_string()))
    }
}

/// A value the bridge refuses, named; the same words for a `[bridge]` field and a flag.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum BridgeRule {
    #[error(
        "service {0:?}: expected one of state, command, motor, stats, truth (frames are not bridged)"
    )]
    UnknownService(String),
    #[error("rig {0:?}: expected 1-32 characters of A-Z a-z 0-9 _ -")]
    BadRig(String),
    #[error("service {0}: both outgoing and incoming (a bridge would echo its own messages)")]
    BothWays(&'static str),
    #[error(
        "endpoint {0:?}: expected tls/<IP address>:<port> or tcp/<IP address>:<port>, \
         e.g. tls/192.0.2.10:7447"
    )]
    BadEndpoint(String),
    #[error(
        "endpoint {0}: plain TCP off loopback lets anyone on that network move the stage; \
         refused unless insecure = true ([bridge]) or --insecure; use a tls/ endpoint with \
         certificates (docs/bridge.md)"
    )]
    Insecure(String),
    #[error(
        "endpoint {0}: TLS needs this host's certificate, its key and the CA: tls_cert, \
         tls_key, tls_ca ([bridge]) or --tls-cert, --tls-key, --tls-ca"
    )]
    NoTlsFiles(String),
    #[error("{what} {}: {detail}", path.display())]
    BadTlsFile {
        what: &'static str,
        path: PathBuf,
        detail: String,
    },
}

/// The rig's name, the middle part of every key.
pub fn check_rig(rig: &str) -> Result<(), BridgeRule> {
    let ok = (1..=32).contains(&rig.len())
        && rig
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if ok {
        Ok(())
    } else {
        Err(BridgeRule::BadRig(rig.to_string()))
    }
}

/// Sorts and de-duplicates both directions; a service may not go both ways.
pub fn check_directions(
    outgoing: &mut Vec<Service>,
    incoming: &mut Vec<Service>,
) -> Result<(), BridgeRule> {
    outgoing.sort();
    outgoing.dedup();
    incoming.sort();
    incoming.dedup();
    match outgoing.iter().find(|s| incoming.contains(s)) {
        Some(s) => Err(BridgeRule::BothWays(s.iceoryx2_name())),
        None => Ok(()),
    }
}

/// `tls/IP:port` needs the TLS files; `tcp/IP:port` off loopback needs `insecure`.
pub fn check_endpoint(endpoint: &str, insecure: bool, tls: bool) -> Result<(), BridgeRule> {
    let bad = || BridgeRule::BadEndpoint(endpoint.to_string());
    let (is_tls, addr) = match endpoint.split_once('/') {
        Some(("tls", addr)) => (true, addr),
        Some(("tcp", addr)) => (false, addr),
        _ => return Err(bad()),
    };
    let addr: SocketAddr = addr.parse().map_err(|_| bad())?;
    if addr.port() == 0 {
        return Err(bad());
    }
    if is_tls {
        return match tls {
            true => Ok(()),
            false => Err(BridgeRule::NoTlsFiles(endpoint.to_string())),
        };
    }
    let loopback = match addr.ip() {
        IpAddr::V4(ip) => ip.is_loopback(),
        IpAddr::V6(ip) => ip.is_loopback(),
    };
    if !loopback && !insecure {
        return Err(BridgeRule::Insecure(endpoint.to_string()));
    }
    Ok(())
}

/// The three TLS files, each a PEM file that can be read and holds what it should, so
/// that a wrong path is named at start rather than lost in a TLS handshake error.
pub fn check_tls_files(cert: &Path, key: &Path, ca: &Path) -> Result<(), BridgeRule> {
    check_pem("TLS certificate", cert, "CERTIFICATE")?;
    check_pem("TLS key", key, "PRIVATE KEY")?;
    check_pem("TLS CA", ca, "CERTIFICATE")
}

fn check_pem(what: &'static str, path: &Path, label: &str) -> Result<(), BridgeRule> {
    let fail = |detail: String| BridgeRule::BadTlsFile {
        what,
        path: path.to_path_buf(),
        detail,
    };
    let text = std::fs::read_to_string(path).map_err(|e| fail(e.to_string()))?;
    let found = text
        .lines()
        .any(|l| l.starts_with("-----BEGIN ") && l.contains(label));
    if !found {
        return Err(fail(format!("expected a PEM file with a {label} block")));
    }
    Ok(())
}

/// The `[bridge]` table as written.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawBridge {
    rig: Option<Spanned<String>>,
    #[serde(default)]
    out: Vec<Spanned<String>>,
    #[serde(default, rename = "in")]
    incoming: Vec<Spanned<String>>,
    #[serde(default)]
    listen: Vec<Spanned<String>>,
    #[serde(default)]
    connect: Vec<Spanned<String>>,
    insecure: Option<Spanned<bool>>,
    tls_cert: Option<Spanned<String>>,
    tls_key: Option<Spanned<String>>,
    tls_ca: Option<Spanned<String>>,
}

/// The checked `[bridge]` table: what crosses, and to which peer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BridgeTable {
    pub rig: String,
    pub outgoing: Vec<Service>,
    pub incoming: Vec<Service>,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    pub insecure: bool,
    /// `(cert, key, ca)`, relative to the supervisor's working directory like `args`.
    pub tls: Option<(PathBuf, PathBuf, PathBuf)>,
}

/// The flags the table becomes; a pushq-bridge process with a `[bridge]` table may not
/// give them itself.
pub const TABLE_FLAGS: [&str; 9] = [
    "--rig",
    "--out",
    "--in",
    "--listen",
    "--connect",
    "--insecure",
    "--tls-cert",
    "--tls-key",
    "--tls-ca",
];

impl BridgeTable {
    /// pushq-bridge's arguments saying the same.
    pub fn args(&self) -> Vec<String> {
        let list = |v: &[Service]| v.iter().map(|s| s.short()).collect::<Vec<_>>().join(",");
        let mut args = vec!["--rig".to_string(), self.rig.clone()];
        if !self.outgoing.is_empty() {
            args.extend(["--out".into(), list(&self.outgoing)]);
        }
        if !self.incoming.is_empty() {
            args.extend(["--in".into(), list(&self.incoming)]);
        }
        for e in &self.listen {
            args.extend(["--listen".into(), e.clone()]);
        }
        for e in &self.connect {
            args.extend(["--connect".into(), e.clone()]);
        }
        if let Some((cert, key, ca)) = &self.tls {
            for (flag, path) in [("--tls-cert", cert), ("--tls-key", key), ("--tls-ca", ca)] {
                args.extend([flag.into(), path.display().to_string()]);
            }
        }
        if self.insecure {
            args.push("--insecure".into());
        }
        args
    }
}

/// A failed check: the span of the value and the dotted field, for [`crate::LaunchFileError`].
pub(crate) type TableError = (Option<Range<usize>>, String, String);

fn at<T>(value: &Spanned<T>, field: &str, e: impl ToString) -> TableError {
    (Some(value.span()), format!("bridge.{field}"), e.to_string())
}

impl RawBridge {
    /// Checks every field by the bridge's rules.
    pub(crate) fn check(self) -> Result<BridgeTable, TableError> {
        let rig = match &self.rig {
            Some(r) => {
                check_rig(r.get_ref()).map_err(|e| at(r, "rig", e))?;
                r.get_ref().clone()
            }
            None => "rig".into(),
        };
        let services = |list: &[Spanned<String>], field: &str| {
            list.iter()
                .map(|s| Service::parse(s.get_ref()).map_err(|e| at(s, field, e)))
                .collect::<Result<Vec<_>, _>>()
        };
        let mut outgoing = services(&self.out, "out")?;
        let mut incoming = services(&self.incoming, "in")?;
        if outgoing.is_empty() && incoming.is_empty() {
            return Err((
                None,
                "bridge".into(),
                "expected at least one service in `out` or `in`".into(),
            ));
        }
        if let Err(e) = check_directions(&mut outgoing, &mut incoming) {
            let both = self
                .incoming
                .iter()
                .find(|s| Service::parse(s.get_ref()).is_ok_and(|s| outgoing.contains(&s)));
            return Err((both.map(Spanned::span), "bridge.in".into(), e.to_string()));
        }
        let tls = match (&self.tls_cert, &self.tls_key, &self.tls_ca) {
            (None, None, None) => None,
            (Some(cert), Some(key), Some(ca)) => {
                let paths = [cert, key, ca].map(|p| PathBuf::from(p.get_ref()));
                if let Err(e) = check_tls_files(&paths[0], &paths[1], &paths[2]) {
                    let (value, field) = match &e {
                        BridgeRule::BadTlsFile {
                            what: "TLS key", ..
                        } => (key, "tls_key"),
                        BridgeRule::BadTlsFile { what: "TLS CA", .. } => (ca, "tls_ca"),
                        _ => (cert, "tls_cert"),
                    };
                    return Err(at(value, field, e));
                }
                let [cert, key, ca] = paths;
                Some((cert, key, ca))
            }
            (cert, key, ca) => {
                let given = [cert, key, ca].into_iter().flatten().next();
                return Err((
                    given.map(Spanned::span),
                    "bridge".into(),
                    "expected all three of tls_cert, tls_key and tls_ca, or none".into(),
                ));
            }
        };
        let insecure = self.insecure.as_ref().is_some_and(|i| *i.get_ref());
        for (list, field) in [(&self.listen, "listen"), (&self.connect, "connect")] {
            for e in list {
                check_endpoint(e.get_ref(), insecure, tls.is_some())
                    .map_err(|err| at(e, field, err))?;
            }
        }
        let strings = |v: &[Spanned<String>]| v.iter().map(|s| s.get_ref().clone()).collect();
        Ok(BridgeTable {
            rig,
            outgoing,
            incoming,
            listen: strings(&self.listen),
            connect: strings(&self.connect),
            insecure,
            tls,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_follow_the_rules() {
        assert_eq!(check_endpoint("tcp/127.0.0.1:7447", false, false), Ok(()));
        assert_eq!(check_endpoint("tcp/[::1]:7447", false, false), Ok(()));
        assert_eq!(
            check_endpoint("tcp/10.77.0.1:7447", false, false),
            Err(BridgeRule::Insecure("tcp/10.77.0.1:7447".into()))
        );
        assert_eq!(check_endpoint("tcp/10.77.0.1:7447", true, false), Ok(()));
        assert_eq!(
            check_endpoint("tls/10.77.0.1:7447", false, false),
            Err(BridgeRule::NoTlsFiles("tls/10.77.0.1:7447".into()))
        );
        assert_eq!(check_endpoint("tls/10.77.0.1:7447", false, true), Ok(()));
        for bad in [
            "udp/127.0.0.1:7447",
            "tcp/localhost:7447",
            "tls/127.0.0.1:0",
        ] {
            assert_eq!(
                check_endpoint(bad, true, true),
                Err(BridgeRule::BadEndpoint(bad.into()))
            );
        }
    }

    #[test]
    fn the_table_becomes_the_bridges_flags() {
        let raw: RawBridge = toml::from_str(
            r#"
            rig = "rig1"
            out = ["motor", "state"]
            in = ["command"]
            connect = ["tcp/192.0.2.10:7447"]
            insecure = true
            "#,
        )
        .unwrap();
        let table = raw.check().unwrap();
        assert_eq!(
            table.args().join(" "),
            "--rig rig1 --out state,motor --in command --connect tcp/192.0.2.10:7447 --insecure"
        );
    }
}
