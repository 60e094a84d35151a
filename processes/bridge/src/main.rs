//! `pushq-bridge`: command line over [`pushq_bridge::run`].

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use pushq_bridge::{BridgeConfig, Refusals, Service, TlsFiles, UserPassword, init_logging, run};
use pushq_messages::{DOMAIN_ENV, Domain};
use pushq_process::values;

/// Mirrors chosen pushq services between this host's pipeline and another host's over
/// Zenoh (keys `pushq/<rig>/<service>`, payloads as docs/messages.md). With no endpoint it
/// listens on tcp/127.0.0.1:7447 only. See docs/bridge.md.
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    /// iceoryx2 domain of the local pipeline.
    #[arg(long, env = DOMAIN_ENV, default_value = "pushq")]
    domain: String,
    /// The rig's name, the middle of every key: the same on both hosts.
    #[arg(long, default_value = "rig")]
    rig: String,
    /// Services read here and sent to the peer, e.g. `state,motor,stats`.
    #[arg(long = "out", value_name = "LIST", value_delimiter = ',', value_parser = service)]
    outgoing: Vec<Service>,
    /// Services taken from the peer and published here, e.g. `command`.
    #[arg(long = "in", value_name = "LIST", value_delimiter = ',', value_parser = service)]
    incoming: Vec<Service>,
    /// Zenoh endpoint to listen on, `tcp/IP:PORT` (repeatable; default tcp/127.0.0.1:7447
    /// when no --connect either).
    #[arg(long, value_name = "ENDPOINT")]
    listen: Vec<String>,
    /// Zenoh endpoint of the peer, `tcp/IP:PORT` (repeatable): dialled until it answers,
    /// and again whenever the link drops.
    #[arg(long, value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// Allow plain TCP off loopback: anyone on that network can then publish commands
    /// that move the stage.
    #[arg(long)]
    insecure: bool,
    /// This host's certificate (PEM), signed by --tls-ca: presented to every peer, when
    /// listening and when connecting. Needed by `tls/` endpoints.
    #[arg(long, value_name = "FILE", requires_all = ["tls_key", "tls_ca"])]
    tls_cert: Option<PathBuf>,
    /// The private key of --tls-cert (PEM).
    #[arg(long, value_name = "FILE", requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// The CA (PEM) every peer's certificate must be signed by: a peer without one is
    /// refused (mutual authentication).
    #[arg(long, value_name = "FILE", requires = "tls_cert")]
    tls_ca: Option<PathBuf>,
    /// A link silent this long is closed and dialled again.
    #[arg(long, value_name = "MS", default_value_t = 1000, allow_negative_numbers = true,
          value_parser = values::count(100u64, 60_000, "ms"))]
    lease_ms: u64,
    /// Incoming commands for a frame captured longer ago (this host's clock) are refused.
    #[arg(long, value_name = "MS", default_value_t = 500, allow_negative_numbers = true,
          value_parser = values::count(1u64, 600_000, "ms"))]
    max_command_age_ms: u64,
    /// Seconds between status lines.
    #[arg(long, value_name = "S", default_value_t = 5.0, allow_negative_numbers = true,
          value_parser = values::seconds(0.1, 3600.0))]
    status_interval_s: f64,
    /// Zenoh user-password authentication: this bridge's user name.
    #[arg(long, value_name = "NAME", requires_all = ["password_file", "peers_file"])]
    user: Option<String>,
    /// File holding this bridge's password (one line).
    #[arg(long, value_name = "FILE", requires = "user")]
    password_file: Option<PathBuf>,
    /// File of the `user:password` lines of the peers this bridge accepts.
    #[arg(long, value_name = "FILE", requires = "user")]
    peers_file: Option<PathBuf>,
}

fn service(s: &str) -> Result<Service, String> {
    Service::parse(s).map_err(|e| e.to_string())
}

fn main() -> ExitCode {
    // As pushq_process::run, with the layer that hears Zenoh's refusals.
    let refusals = init_logging();
    match real_main(&refusals) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let line = format!("{e:#}").replace('\n', " ");
            eprintln!("pushq-bridge: error: {line}");
            ExitCode::FAILURE
        }
    }
}

fn real_main(refusals: &Refusals) -> anyhow::Result<()> {
    let args: Args = values::parse_args();
    let domain = Domain::from_name(&args.domain)?;
    let auth = match (args.user, args.password_file, args.peers_file) {
        (Some(user), Some(password_file), Some(dictionary)) => {
            let password = std::fs::read_to_string(&password_file)
                .with_context(|| format!("--password-file {}", password_file.display()))?
                .trim()
                .to_string();
            anyhow::ensure!(
                !password.is_empty(),
                "--password-file {}: empty",
                password_file.display()
            );
            std::fs::metadata(&dictionary)
                .with_context(|| format!("--peers-file {}", dictionary.display()))?;
            Some(UserPassword {
                user,
                password,
                dictionary,
            })
        }
        _ => None,
    };
    let config = BridgeConfig {
        rig: args.rig,
        outgoing: args.outgoing,
        incoming: args.incoming,
        listen: args.listen,
        connect: args.connect,
        insecure: args.insecure,
        lease: Duration::from_millis(args.lease_ms),
        max_command_age: Duration::from_millis(args.max_command_age_ms),
        status_interval: Duration::from_secs_f64(args.status_interval_s),
        auth,
        tls: match (args.tls_cert, args.tls_key, args.tls_ca) {
            (Some(cert), Some(key), Some(ca)) => Some(TlsFiles { cert, key, ca }),
            _ => None,
        },
    }
    .check()?;
    let s = run(&domain, &config, refusals).with_context(|| format!("domain {}", domain.name()))?;
    let list = |v: &[(Service, u64)]| {
        v.iter()
            .map(|(s, n)| format!("{} {n}", s.short()))
            .collect::<Vec<_>>()
            .join(", ")
    };
    tracing::info!(
        "pushq-bridge stopped: sent [{}], received [{}], {} stale commands refused, {} dropped, \
         link up {} times",
        list(&s.sent),
        list(&s.received),
        s.stale_commands,
        s.dropped,
        s.links_up
    );
    Ok(())
}
