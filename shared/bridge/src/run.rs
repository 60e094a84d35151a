//! The bridge's two loops: the process's WaitSet drains the outgoing services and puts
//! each message on Zenoh (and watches the link); a thread of its own takes what Zenoh
//! delivers and publishes it into the local domain. The local pipeline never waits for the
//! network: a full queue drops and counts, a lost link only stops what crosses it.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver as ChannelReceiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use pushq_messages::iceoryx2::prelude::*;
use pushq_messages::iceoryx2::waitset::WaitSetGuard;
use pushq_messages::{
    Domain, DomainError, GroundTruth, LearningStats, LinkStatus, MessagesError, MotorCommand,
    MotorReport, Receiver, Sender, TrackedState, monotonic_ns, waitset,
};
use pushq_process::Throttle;
use zenoh::Wait;
use zenoh::qos::CongestionControl;

use crate::config::{BridgeConfig, ConfigError, Service};
use crate::refusals::Refusals;
use crate::wire::Wire;

/// How often the link is looked at (and its state published on `pushq/link`).
const LINK_POLL: Duration = Duration::from_millis(100);
/// Messages from Zenoh waiting for the local publisher before new ones are dropped.
const INCOMING_QUEUE: usize = 256;

/// Failures of the bridge.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Domain(#[from] DomainError),
    #[error(transparent)]
    Messages(#[from] MessagesError),
    #[error("zenoh: {what}: {detail}")]
    Zenoh { what: String, detail: String },
}

fn zenoh_error(what: impl Into<String>, e: impl std::fmt::Display) -> BridgeError {
    BridgeError::Zenoh {
        what: what.into(),
        detail: e.to_string(),
    }
}

/// Messages of one service in one direction.
#[derive(Debug, Default)]
struct Counter {
    count: AtomicU64,
    last_ns: AtomicU64,
}

impl Counter {
    fn add(&self, n: u64) {
        if n > 0 {
            self.count.fetch_add(n, Ordering::Relaxed);
            self.last_ns.store(monotonic_ns(), Ordering::Relaxed);
        }
    }
}

/// What crossed the bridge, shared by its two loops.
#[derive(Debug, Default)]
struct Counters {
    out: [Counter; 5],
    incoming: [Counter; 5],
    /// Incoming commands refused as stale.
    stale: AtomicU64,
    /// Incoming messages dropped: queue full, wrong size, or refused by the local service.
    dropped: AtomicU64,
}

fn index(s: Service) -> usize {
    Service::ALL.iter().position(|x| *x == s).unwrap_or(0)
}

/// Counts of one run, logged at the end.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Summary {
    /// (service, messages put on Zenoh).
    pub sent: Vec<(Service, u64)>,
    /// (service, messages published locally).
    pub received: Vec<(Service, u64)>,
    pub stale_commands: u64,
    pub dropped: u64,
    /// Times the link came up (the first connection included).
    pub links_up: u64,
}

/// An outgoing service: its subscriber here and its Zenoh publisher.
trait Outgoing {
    fn service(&self) -> Service;
    fn attach<'w, 'a>(
        &'a self,
        ws: &'w WaitSet<ipc::Service>,
    ) -> Result<WaitSetGuard<'w, 'a, ipc::Service>, MessagesError>;
    /// Puts every queued message on Zenoh; returns how many, and the first put error.
    fn forward(&self) -> Result<(u64, Option<String>), MessagesError>;
}

struct Out<T: Wire> {
    service: Service,
    rx: Receiver<T>,
    publisher: zenoh::pubsub::Publisher<'static>,
}

impl<T: Wire> Outgoing for Out<T> {
    fn service(&self) -> Service {
        self.service
    }

    fn attach<'w, 'a>(
        &'a self,
        ws: &'w WaitSet<ipc::Service>,
    ) -> Result<WaitSetGuard<'w, 'a, ipc::Service>, MessagesError> {
        self.rx.attach(ws)
    }

    fn forward(&self) -> Result<(u64, Option<String>), MessagesError> {
        let mut failure = None;
        let n = self.rx.drain(|m| {
            if let Err(e) = self.publisher.put(m.to_wire().to_vec()).wait()
                && failure.is_none()
            {
                failure = Some(e.to_string());
            }
        })?;
        Ok((n as u64, failure))
    }
}

fn outgoing<T: Wire>(
    service: Service,
    node: &Node<ipc::Service>,
    session: &zenoh::Session,
    rig: &str,
) -> Result<Box<dyn Outgoing>, BridgeError> {
    let rx = Receiver::<T>::new(node)?;
    let key = service.key(rig);
    // Block: a state, command or report is never dropped by Zenoh for congestion (Drop,
    // the default, loses them silently under load). Express: one message is one send, not
    // a batch waiting to fill, at 25 a second latency matters more than throughput.
    let publisher = session
        .declare_publisher(key.clone())
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(|e| zenoh_error(format!("publisher {key}"), e))?;
    Ok(Box::new(Out {
        service,
        rx,
        publisher,
    }))
}

/// An incoming service's local publisher.
enum InPort {
    State(Sender<TrackedState>),
    Command(Sender<MotorCommand>),
    Motor(Sender<MotorReport>),
    Stats(Sender<LearningStats>),
    Truth(Sender<GroundTruth>),
}

impl InPort {
    fn new(service: Service, node: &Node<ipc::Service>) -> Result<InPort, MessagesError> {
        Ok(match service {
            Service::State => InPort::State(Sender::new(node)?),
            Service::Command => InPort::Command(Sender::new(node)?),
            Service::Motor => InPort::Motor(Sender::new(node)?),
            Service::Stats => InPort::Stats(Sender::new(node)?),
            Service::Truth => InPort::Truth(Sender::new(node)?),
        })
    }
}

/// Why an incoming message was not published.
#[derive(Debug)]
enum Refused {
    Stale(u64),
    Other(String),
}

fn publish<T: Wire>(tx: &Sender<T>, bytes: &[u8]) -> Result<(), Refused> {
    let m = T::from_wire(bytes).map_err(|e| Refused::Other(e.to_string()))?;
    tx.send(m).map_err(|e| Refused::Other(e.to_string()))
}

/// A command for a frame captured more than `max_age` ago on this host's clock (the
/// frame's `captured` stamp comes from the rig, where this check runs) is stale: the world
/// it answers is gone. A STOP is always let through.
fn command_age(bytes: &[u8], max_age: Duration) -> Result<MotorCommand, Refused> {
    let c = MotorCommand::from_wire(bytes).map_err(|e| Refused::Other(e.to_string()))?;
    let age = monotonic_ns().saturating_sub(c.stamps.captured);
    if c.action != MotorCommand::STOP && c.stamps.captured != 0 && age > max_age.as_nanos() as u64 {
        return Err(Refused::Stale(age));
    }
    Ok(c)
}

impl InPort {
    fn publish(&self, bytes: &[u8], max_age: Duration) -> Result<(), Refused> {
        match self {
            InPort::State(tx) => publish(tx, bytes),
            InPort::Command(tx) => {
                let c = command_age(bytes, max_age)?;
                tx.send(c).map_err(|e| Refused::Other(e.to_string()))
            }
            InPort::Motor(tx) => publish(tx, bytes),
            InPort::Stats(tx) => publish(tx, bytes),
            InPort::Truth(tx) => publish(tx, bytes),
        }
    }
}

/// The incoming loop: Zenoh's callbacks hand messages over a bounded channel to this
/// thread, which owns the local publishers (iceoryx2 ports stay on the thread that made
/// them).
fn incoming_loop(
    domain: &Domain,
    services: &[Service],
    queue: &ChannelReceiver<(Service, Vec<u8>)>,
    counters: &Counters,
    stop: &AtomicBool,
    max_age: Duration,
    ready: &mpsc::Sender<Result<(), BridgeError>>,
) {
    let setup = || -> Result<_, BridgeError> {
        let node = domain.node("pushq-bridge-in")?;
        let ports = services
            .iter()
            .map(|s| Ok((*s, InPort::new(*s, &node)?)))
            .collect::<Result<Vec<_>, BridgeError>>()?;
        Ok((node, ports))
    };
    // The node stays as long as its ports.
    let (_node, ports) = match setup() {
        Ok(v) => {
            let _ = ready.send(Ok(()));
            v
        }
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    let mut stale_log = Throttle::default();
    let mut refused_log = Throttle::default();
    while !stop.load(Ordering::Relaxed) {
        let Ok((service, bytes)) = queue.recv_timeout(Duration::from_millis(50)) else {
            continue;
        };
        let Some((_, port)) = ports.iter().find(|(s, _)| *s == service) else {
            continue;
        };
        match port.publish(&bytes, max_age) {
            Ok(()) => counters.incoming[index(service)].add(1),
            Err(Refused::Stale(age)) => {
                counters.stale.fetch_add(1, Ordering::Relaxed);
                if let Some(held) = stale_log.ready() {
                    tracing::warn!(
                        "command for a frame captured {} ms ago refused as stale (limit {} ms; \
                         {held} more since the last line)",
                        age / 1_000_000,
                        max_age.as_millis()
                    );
                }
            }
            Err(Refused::Other(why)) => {
                counters.dropped.fetch_add(1, Ordering::Relaxed);
                if let Some(held) = refused_log.ready() {
                    tracing::warn!(
                        "{}: not published: {why} ({held} more since the last line)",
                        service.key("<rig>")
                    );
                }
            }
        }
    }
}

/// The link as this bridge sees it: up while Zenoh has a peer session.
struct LinkWatch {
    endpoints: String,
    connect: Vec<String>,
    listen: String,
    lease: Duration,
    peer: Option<String>,
    since: Instant,
    /// `since` on the monotonic clock, for [`LinkStatus::changed`].
    since_ns: u64,
    announced: bool,
    ups: u64,
    refusals: Refusals,
    /// One per reason: a stranger dialling again and again is one line per 10 s, and
    /// does not hide another peer refused for another reason.
    refused_log: HashMap<String, Throttle>,
}

impl LinkWatch {
    fn new(config: &BridgeConfig, refusals: Refusals) -> LinkWatch {
        let mut endpoints: Vec<String> = config.connect.iter().map(|e| format!("to {e}")).collect();
        endpoints.extend(config.listen.iter().map(|e| format!("on {e}")));
        LinkWatch {
            endpoints: endpoints.join(", "),
            connect: config.connect.clone(),
            listen: config.listen.join(", "),
            lease: config.lease,
            peer: None,
            since: Instant::now(),
            since_ns: monotonic_ns(),
            announced: false,
            ups: 0,
            refusals,
            refused_log: HashMap::new(),
        }
    }

    /// Says, in a line of the bridge's own, each peer the TLS listener refused (Zenoh
    /// tells the reason, not the peer's address).
    fn refused(&mut self) {
        let (refused, warnings) = self.refusals.take();
        for w in warnings {
            tracing::warn!("zenoh TLS listener: {w}");
        }
        for reason in refused {
            if self.refused_log.len() >= 64 && !self.refused_log.contains_key(&reason) {
                self.refused_log.clear();
            }
            let throttle = self.refused_log.entry(reason.clone()).or_default();
            if let Some(held) = throttle.ready() {
                let more = if held > 0 {
                    format!(" ({held} more since the last line)")
                } else {
                    String::new()
                };
                // An alert is the peer refusing this host's certificate, not the reverse.
                if reason.starts_with("received fatal alert") {
                    tracing::warn!(
                        "a peer on {} refused this host's certificate: TLS handshake \
                         failed: {reason}{more}",
                        self.listen
                    );
                } else {
                    tracing::warn!(
                        "refused a peer on {}: TLS handshake failed: {reason}{more}",
                        self.listen
                    );
                }
            }
        }
    }

    /// Why the first endpoint dialled did not answer, as Zenoh said last.
    fn dial_failure(&self) -> String {
        self.connect
            .iter()
            .find_map(|e| {
                self.refusals
                    .last_dial_failure(e)
                    .map(|r| format!(" (last attempt to {e}: {r})"))
            })
            .unwrap_or_default()
    }

    fn poll(&mut self, session: &zenoh::Session) {
        self.refused();
        let peer = session
            .info()
            .peers_zid()
            .wait()
            .next()
            .map(|z| z.to_string());
        match (&self.peer, &peer) {
            (None, Some(p)) => {
                self.ups += 1;
                tracing::info!(
                    "link up: peer {p} ({} {:.1} s after {})",
                    self.endpoints,
                    self.since.elapsed().as_secs_f64(),
                    if self.ups == 1 {
                        "start"
                    } else {
                        "it went down"
                    }
                );
                self.since = Instant::now();
                self.since_ns = monotonic_ns();
            }
            (Some(p), None) => {
                tracing::warn!(
                    "link down: peer {p} lost after {:.1} s (silent for the {} ms lease); \
                     retrying {}, the local pipeline runs on",
                    self.since.elapsed().as_secs_f64(),
                    self.lease.as_millis(),
                    self.endpoints
                );
                self.since = Instant::now();
                self.since_ns = monotonic_ns();
                self.announced = true;
            }
            (None, None) if !self.announced && self.since.elapsed() >= 2 * self.lease => {
                tracing::warn!(
                    "no peer {} for {:.1} s{}: still trying, the local pipeline runs on",
                    self.endpoints,
                    self.since.elapsed().as_secs_f64(),
                    self.dial_failure()
                );
                self.announced = true;
            }
            _ => {}
        }
        self.peer = peer;
    }

    /// The link as the supervisor's status line shows it.
    fn status(&self, counters: &Counters) -> LinkStatus {
        let sum = |c: &[Counter; 5]| c.iter().map(|c| c.count.load(Ordering::Relaxed)).sum();
        LinkStatus {
            published: monotonic_ns(),
            changed: self.since_ns,
            last_received: counters
                .incoming
                .iter()
                .map(|c| c.last_ns.load(Ordering::Relaxed))
                .max()
                .unwrap_or(0),
            received: sum(&counters.incoming),
            sent: sum(&counters.out),
            links_up: self.ups,
            dropped: counters.dropped.load(Ordering::Relaxed)
                + counters.stale.load(Ordering::Relaxed),
            up: u8::from(self.peer.is_some()),
            reserved: [0; 7],
        }
    }

    fn describe(&self) -> String {
        let s = self.since.elapsed().as_secs_f64();
        match &self.peer {
            Some(p) => format!("link up {s:.1} s (peer {p})"),
            None => format!("link DOWN {s:.1} s"),
        }
    }
}

fn counts(counters: &[Counter; 5], services: &[Service], now: u64, ages: bool) -> String {
    let parts: Vec<String> = services
        .iter()
        .map(|s| {
            let c = &counters[index(*s)];
            let n = c.count.load(Ordering::Relaxed);
            let last = c.last_ns.load(Ordering::Relaxed);
            if ages && last != 0 {
                format!(
                    "{} {n} (last {} ms ago)",
                    s.short(),
                    now.saturating_sub(last) / 1_000_000
                )
            } else {
                format!("{} {n}", s.short())
            }
        })
        .collect();
    if parts.is_empty() {
        "-".into()
    } else {
        parts.join(", ")
    }
}

/// Mirrors `config`'s services between `domain` and Zenoh until SIGINT / SIGTERM;
/// `refusals` is filled by the process's log layer ([`Refusals::layer`]).
pub fn run(
    domain: &Domain,
    config: &BridgeConfig,
    refusals: &Refusals,
) -> Result<Summary, BridgeError> {
    let session = zenoh::open(config.zenoh()?)
        .wait()
        .map_err(|e| zenoh_error("open session", e))?;
    let counters = Arc::new(Counters::default());
    let stop = Arc::new(AtomicBool::new(false));

    // Incoming: the thread's local publishers first, then the Zenoh subscribers feeding it.
    let (queue_tx, queue_rx) = mpsc::sync_channel::<(Service, Vec<u8>)>(INCOMING_QUEUE);
    let (ready_tx, ready_rx) = mpsc::channel();
    let thread = {
        let (domain, services, counters, stop) = (
            domain.clone(),
            config.incoming.clone(),
            counters.clone(),
            stop.clone(),
        );
        let max_age = config.max_command_age;
        std::thread::Builder::new()
            .name("incoming".into())
            .spawn(move || {
                incoming_loop(
                    &domain, &services, &queue_rx, &counters, &stop, max_age, &ready_tx,
                )
            })
            .map_err(|e| zenoh_error("incoming thread", e))?
    };
    let started = ready_rx
        .recv()
        .unwrap_or_else(|_| Err(zenoh_error("incoming thread", "ended at start")));
    let result = started.and_then(|()| {
        let mut subscribers = Vec::new();
        for s in &config.incoming {
            subscribers.push(subscribe(&session, *s, &config.rig, &queue_tx, &counters)?);
        }
        mirror_out(domain, config, &session, &counters, refusals)
    });
    stop.store(true, Ordering::Relaxed);
    let _ = thread.join();
    if let Err(e) = session.close().wait() {
        tracing::warn!("zenoh: closing the session: {e}");
    }
    let links_up = result?;
    let load = |c: &[Counter; 5], services: &[Service]| {
        services
            .iter()
            .map(|s| (*s, c[index(*s)].count.load(Ordering::Relaxed)))
            .collect()
    };
    Ok(Summary {
        sent: load(&counters.out, &config.outgoing),
        received: load(&counters.incoming, &config.incoming),
        stale_commands: counters.stale.load(Ordering::Relaxed),
        dropped: counters.dropped.load(Ordering::Relaxed),
        links_up,
    })
}

fn subscribe(
    session: &zenoh::Session,
    service: Service,
    rig: &str,
    queue: &SyncSender<(Service, Vec<u8>)>,
    counters: &Arc<Counters>,
) -> Result<zenoh::pubsub::Subscriber<()>, BridgeError> {
    let key = service.key(rig);
    let (queue, counters) = (queue.clone(), counters.clone());
    let full = Mutex::new(Throttle::default());
    session
        .declare_subscriber(key.clone())
        .callback(move |sample| {
            let bytes = sample.payload().to_bytes().into_owned();
            // Never wait in Zenoh's thread: a stalled local publisher costs messages, not
            // the link.
            if let Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) =
                queue.try_send((service, bytes))
            {
                counters.dropped.fetch_add(1, Ordering::Relaxed);
                if let Some(held) = full.lock().ok().and_then(|mut t| t.ready()) {
                    tracing::warn!(
                        "{}: incoming queue full, message dropped ({held} more since the last line)",
                        service.short()
                    );
                }
            }
        })
        .wait()
        .map_err(|e| zenoh_error(format!("subscriber {key}"), e))
}

/// The process's own loop: outgoing services and the link watch. Returns how often the
/// link came up.
fn mirror_out(
    domain: &Domain,
    config: &BridgeConfig,
    session: &zenoh::Session,
    counters: &Counters,
    refusals: &Refusals,
) -> Result<u64, BridgeError> {
    let node = domain.node("pushq-bridge")?;
    let mut outs = Vec::new();
    for s in &config.outgoing {
        let out = match s {
            Service::State => outgoing::<TrackedState>(*s, &node, session, &config.rig),
            Service::Command => outgoing::<MotorCommand>(*s, &node, session, &config.rig),
            Service::Motor => outgoing::<MotorReport>(*s, &node, session, &config.rig),
            Service::Stats => outgoing::<LearningStats>(*s, &node, session, &config.rig),
            Service::Truth => outgoing::<GroundTruth>(*s, &node, session, &config.rig),
        }?;
        outs.push(out);
    }
    let ws = waitset()?;
    let guards = outs
        .iter()
        .map(|o| o.attach(&ws))
        .collect::<Result<Vec<_>, _>>()?;
    let link_guard = ws
        .attach_interval(LINK_POLL)
        .map_err(|e| MessagesError::WaitSet(format!("attach link poll: {e:?}")))?;
    let mut link = LinkWatch::new(config, refusals.clone());
    tracing::info!(
        "pushq-bridge: rig {} in domain {}, out [{}], in [{}], {}, lease {} ms",
        config.rig,
        domain.name(),
        counts(&counters.out, &config.outgoing, 0, false),
        counts(&counters.incoming, &config.incoming, 0, false),
        link.endpoints,
        config.lease.as_millis()
    );
    let link_tx = Sender::<LinkStatus>::new(&node)?;
    let mut put_log = Throttle::default();
    let mut last_status = Instant::now();
    pushq_messages::run(&ws, |id| -> Result<bool, BridgeError> {
        for (out, guard) in outs.iter().zip(&guards) {
            if id.has_event_from(guard) {
                let (n, failure) = out.forward()?;
                counters.out[index(out.service())].add(n);
                if let Some(e) = failure
                    && let Some(held) = put_log.ready()
                {
                    tracing::warn!(
                        "{}: put failed: {e} ({held} more since)",
                        out.service().short()
                    );
                }
            }
        }
        if id.has_event_from(&link_guard) {
            link.poll(session);
            // Every poll: the supervisor's "last from peer" is then at most a poll old.
            link_tx.send(link.status(counters))?;
            if last_status.elapsed() >= config.status_interval {
                last_status = Instant::now();
                let now = monotonic_ns();
                tracing::info!(
                    "{}; out {}; in {}; {} stale commands refused, {} dropped",
                    link.describe(),
                    counts(&counters.out, &config.outgoing, now, false),
                    counts(&counters.incoming, &config.incoming, now, true),
                    counters.stale.load(Ordering::Relaxed),
                    counters.dropped.load(Ordering::Relaxed)
                );
            }
        }
        Ok(true)
    })?;
    Ok(link.ups)
}
