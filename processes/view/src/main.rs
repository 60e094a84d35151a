//! `pushq-view`: command line over [`pushq_view::run`]: picks the Rerun sinks (file,
//! viewer, web viewer), starts the viewer ([`pushq_view::viewer`]) and refuses a domain
//! with no pipeline.

use std::net::IpAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, bail};
use clap::Parser;
use pushq_messages::{DOMAIN_ENV, Domain, wait_for_pipeline};
use pushq_process::values;
use pushq_view::viewer::{self, Viewer};
use pushq_view::{ViewOptions, run};

/// Logs a running pipeline to Rerun: the camera image with the tracked balls (labelled
/// by id), the tool and its trail, the chosen action, the sim's truth; reward, ε, steps,
/// per-stage latency, frames/s and drops; the learner's policy. It only reads: what it
/// cannot keep up with is dropped and counted. Ctrl-C finishes the file and exits 0.
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    /// iceoryx2 domain of the pipeline.
    #[arg(long, env = DOMAIN_ENV, default_value = "pushq")]
    domain: String,
    /// Write everything to this .rrd file (open it later with `rerun FILE`).
    #[arg(long, value_name = "FILE")]
    save: Option<PathBuf>,
    /// Send to a Rerun viewer, starting one (`--viewer`) unless one already listens
    /// on the URL's port.
    #[arg(long, value_name = "URL", num_args = 0..=1, default_missing_value = DEFAULT_URL)]
    connect: Option<String>,
    /// Serve the web viewer on http://localhost:PORT (the `rerun` binary of --viewer
    /// serves it; this process connects to it).
    #[arg(long, value_name = "PORT", num_args = 0..=1, default_missing_value = "9090",
          value_parser = values::count(1u16, u16::MAX - 1, "port"))]
    web: Option<u16>,
    /// Address the viewer this process starts listens on (its web page and gRPC ports):
    /// 0.0.0.0 (or ::) opens it to the network on purpose. The viewer ends with pushq-view.
    #[arg(long, visible_alias = "web-bind", value_name = "ADDR", default_value_t = viewer::LOOPBACK)]
    bind: IpAddr,
    /// The Rerun viewer binary (`pip install rerun-sdk==0.36.3` ships it) [default:
    /// target/pyenv/bin/rerun if it exists, else rerun from PATH].
    #[arg(long, value_name = "PATH", env = "PUSHQ_RERUN")]
    viewer: Option<PathBuf>,
    /// Frames logged per second at most (a camera-paced loop is logged whole; a
    /// lock-step one is sampled).
    #[arg(long, value_name = "HZ", default_value_t = 60.0, value_parser = values::rate(0.01, 10_000.0))]
    max_rate: f64,
    /// Log the image of every K-th logged frame (1 = all).
    #[arg(long, value_name = "K", default_value_t = 1,
          value_parser = values::count(1u64, 1_000_000, "frames"))]
    image_every: u64,
    /// Shrink logged images by this integer factor (1 = full size).
    #[arg(long, value_name = "N", default_value_t = 2, value_parser = values::count(1u32, 16, "times"))]
    downscale: u32,
    /// Tool positions kept in the trail.
    #[arg(long, value_name = "N", default_value_t = 50,
          value_parser = values::count(0usize, 100_000, "positions"))]
    trail: usize,
    /// Learner folder whose table is drawn as the policy ("none" = no policy).
    #[arg(long, value_name = "DIR", default_value = "runs/learner")]
    table: PathBuf,
    /// Seconds between checks of the table for a new checkpoint.
    #[arg(long, value_name = "S", default_value_t = 5.0, value_parser = values::seconds(0.1, 86_400.0))]
    policy_every_s: f64,
    /// Relative cells around the tool in the greedy field (-R..=R on both axes).
    #[arg(long, value_name = "R", default_value_t = 12,
          value_parser = values::count(0i32, 100, "cells"))]
    policy_radius: i32,
    /// Events waiting for the logging thread before new ones are dropped (and counted).
    #[arg(long, value_name = "N", default_value_t = 64,
          value_parser = values::count(1usize, 100_000, "events"))]
    queue: usize,
    /// Stop after this many seconds (0 = until SIGINT / SIGTERM).
    #[arg(long, value_name = "S", default_value_t = 0.0,
          value_parser = values::seconds(0.0, 31_536_000.0))]
    duration_s: f64,
    /// How long to wait for the domain's pipeline before refusing it.
    #[arg(long, value_name = "S", default_value_t = 5.0, value_parser = values::seconds(0.0, 3_600.0))]
    wait_s: f64,
}

const DEFAULT_URL: &str = "rerun+http://127.0.0.1:9876/proxy";
/// The viewer of the project's Python environment (launch/deps.sh), from the repository root.
const VENV_RERUN: &str = "target/pyenv/bin/rerun";

fn main() -> ExitCode {
    pushq_process::run("pushq-view", real_main)
}

fn real_main() -> anyhow::Result<()> {
    let args: Args = values::parse_args();
    if args.save.is_none() && args.connect.is_none() && args.web.is_none() {
        bail!("nothing to log to: give --save FILE.rrd, --connect [URL] or --web [PORT]");
    }
    let domain = Domain::from_name(&args.domain)?;
    // Before this process's own node: none of its nodes counts yet.
    wait_for_pipeline(&domain, Duration::from_secs_f64(args.wait_s), 0)?;
    let (rec, _viewer) = recording(&args, &domain)?;
    let opts = ViewOptions {
        max_rate: args.max_rate,
        image_every: args.image_every,
        downscale: args.downscale,
        trail: args.trail,
        queue: args.queue,
        table: (args.table.as_os_str() != "none").then_some(args.table.clone()),
        policy_every: Duration::from_secs_f64(args.policy_every_s),
        policy_radius: args.policy_radius,
        arrow_px: 60.0,
        duration: (args.duration_s > 0.0).then(|| Duration::from_secs_f64(args.duration_s)),
    };
    // `run` flushes the recording; the viewer (if started here) stops when `_viewer` drops.
    let s = run(&domain, rec, &opts).with_context(|| format!("domain {}", domain.name()))?;
    tracing::info!(
        frames = s.frames,
        missed = s.missed,
        images = s.images,
        messages = s.messages,
        dropped = s.dropped,
        policies = s.policies,
        stop = ?s.stop,
        "pushq-view stopped"
    );
    Ok(())
}

/// The recording with every sink asked for, and the viewer started for it.
fn recording(
    args: &Args,
    domain: &Domain,
) -> anyhow::Result<(rerun::RecordingStream, Option<Viewer>)> {
    let builder = rerun::RecordingStreamBuilder::new("pushq")
        .recording_name(format!("pushq {}", domain.name()))
        .with_blueprint(pushq_view::layout::blueprint());
    let mut sinks: Vec<Box<dyn rerun::sink::LogSink>> = Vec::new();
    if let Some(path) = &args.save {
        let sink = rerun::sink::FileSink::new(path)
            .with_context(|| format!("--save {}", path.display()))?;
        sinks.push(Box::new(sink));
    }
    let program = args.viewer.clone().unwrap_or_else(|| {
        let venv = PathBuf::from(VENV_RERUN);
        if venv.exists() {
            venv
        } else {
            PathBuf::from("rerun")
        }
    });
    let bind = args.bind;
    // This process reaches the viewer at its bind address, or loopback if it binds to all.
    let reach = if bind.is_unspecified() {
        viewer::LOOPBACK
    } else {
        bind
    };
    let host = match reach {
        IpAddr::V6(a) => format!("[{a}]"),
        IpAddr::V4(a) => a.to_string(),
    };
    let mut url = args.connect.clone();
    let mut started = None;
    if let Some(port) = args.web {
        // The viewer binary serves the web viewer and a gRPC proxy that this process
        // sends to; browsers opening the page get what it buffered.
        // The flag's range leaves room for the next port.
        let grpc_port = port + 1;
        let v = Viewer::spawn(&program, &viewer::web_args(port, grpc_port, bind))
            .with_context(|| format!("--web: start {}", program.display()))?;
        let open = if bind.is_loopback() {
            String::new()
        } else {
            format!(" (bound to {bind}: open to the network)")
        };
        tracing::info!(pgid = v.pgid(), "web viewer on http://{host}:{port}{open}");
        url = Some(format!("rerun+http://{host}:{grpc_port}/proxy"));
        started = Some(v);
    } else if let Some(u) = &url {
        let port = u
            .rsplit(':')
            .next()
            .and_then(|t| t.split('/').next())
            .and_then(|p| p.parse::<u16>().ok())
            .with_context(|| format!("--connect {u}: expected rerun+http://HOST:PORT/proxy"))?;
        // A viewer already listening gets the data; else one is started here.
        if !viewer::listening(port) {
            let v = Viewer::spawn(&program, &viewer::native_args(port, bind))
                .with_context(|| format!("--connect: start {}", program.display()))?;
            tracing::info!(pgid = v.pgid(), %bind, port, "viewer started");
            started = Some(v);
        }
    }
    if let Some(u) = url {
        let sink = rerun::sink::GrpcSink::new(
            u.parse::<rerun::external::re_uri::ProxyUri>()
                .with_context(|| format!("--connect {u}"))?,
        );
        sinks.push(Box::new(sink));
    }
    // Sinks given to the builder (not set later) receive the blueprint too.
    let rec = builder
        .set_sinks(sinks)
        .context("rerun: recording stream")?;
    Ok((rec, started))
}
