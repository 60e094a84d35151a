//! One hop between two real processes: raw iceoryx2 (the baseline), pushq's typed frame and
//! state ports, and a Unix domain socket that copies the payload; busy-poll and WaitSet
//! wake-up, printed as one table with the goals checked in the same run.
//! `cargo bench -p pushq-e2e --bench transport [-- SECONDS_PER_CASE [ROUNDS]] [--no-pin]`.
//!
//! The bench re-executes itself as the receiving peer (env `PUSHQ_TRANSPORT_PEER`). One-way
//! latency is measured directly: the sender stamps `monotonic_ns()` just before `send`, the
//! peer subtracts it from `monotonic_ns()` as soon as `receive` hands it the sample, and sends
//! the difference back over a raw iceoryx2 `u64` service (the same reply leg for raw and ours,
//! in the same mode, so only the forward leg differs). One message is in flight at a time.
//! Every case runs in ROUNDS interleaved rounds (drift and neighbours hit all cases alike) with
//! the driver pinned to CPU 0 and the peer to CPU 1 (busy-poll needs a core each; a fixed
//! placement also makes the WaitSet wake-up one kind of cross-core wake-up, not a mix).

use pushq_messages::iceoryx2::config::Config;
use pushq_messages::iceoryx2::port::listener::Listener;
use pushq_messages::iceoryx2::port::notifier::Notifier;
use pushq_messages::iceoryx2::port::publisher::Publisher;
use pushq_messages::iceoryx2::port::subscriber::Subscriber;
use pushq_messages::iceoryx2::prelude::*;
use pushq_messages::{
    Domain, FRAMES_QOS, FrameHeader, FrameReceiver, FrameSender, Qos, STATE_QOS, StateReceiver,
    StateSender, Timestamps, TrackedState, monotonic_ns,
};
use std::io::{ErrorKind, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

const PEER_ENV: &str = "PUSHQ_TRANSPORT_PEER";
/// Stamp value that tells the peer to exit.
const STOP: u64 = 0;
/// Reply value: the peer's ports are up.
const READY: u64 = u64::MAX;
const WARM_UP: usize = 500;
const MAX_SAMPLES: usize = 20_000;
/// Nothing in this bench legitimately takes this long: a peer that is this late is broken.
const STALL: Duration = Duration::from_secs(20);

const SIZES: [(usize, &str); 3] = [(64, "64 B"), (1 << 20, "1 MiB"), (4 << 20, "4 MiB")];
/// 64 B = 64 × 1, 1 MiB = 1024 × 1024, 4 MiB = 2048 × 2048 Grey8 frames.
fn frame_shape(bytes: usize) -> (u32, u32) {
    match bytes {
        64 => (64, 1),
        b => {
            let side = (b as f64).sqrt() as u32;
            assert_eq!(side as usize * side as usize, b);
            (side, side)
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    /// Plain iceoryx2 `[u8]` service, same QoS as `pushq/frames`.
    RawFrame,
    /// `FrameSender` → `FrameReceiver::receive` (busy) / WaitSet + `latest` (wake).
    OursFrame,
    /// `FrameSender` → `FrameReceiver::latest` polled in a loop (consumes events every poll).
    OursFrameLatest,
    /// Plain iceoryx2 `TrackedState` service, same QoS as `pushq/state`.
    RawState,
    /// As `RawState` but stamped before the loan, as a by-value `StateSender::send(value)`
    /// is: shows what loaning and copying inside the timed hop costs.
    RawStateStampFirst,
    /// `StateSender::loan`, stamp, `send` → `StateReceiver`.
    OursState,
    /// Unix stream socket, the payload copied in and out of the kernel.
    Uds,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Mode {
    /// Receiver spins on `receive()` (UDS: non-blocking reads in a loop); no events sent.
    Busy,
    /// Sender notifies, receiver sleeps in a WaitSet (UDS: blocking reads).
    Wake,
}

impl Kind {
    fn parse(s: &str) -> Kind {
        match s {
            "raw-frame" => Kind::RawFrame,
            "ours-frame" => Kind::OursFrame,
            "ours-frame-latest" => Kind::OursFrameLatest,
            "raw-state" => Kind::RawState,
            "raw-state-stamp-first" => Kind::RawStateStampFirst,
            "ours-state" => Kind::OursState,
            "uds" => Kind::Uds,
            _ => panic!("unknown kind {s}"),
        }
    }
    fn name(self) -> &'static str {
        match self {
            Kind::RawFrame => "raw-frame",
            Kind::OursFrame => "ours-frame",
            Kind::OursFrameLatest => "ours-frame-latest",
            Kind::RawState => "raw-state",
            Kind::RawStateStampFirst => "raw-state-stamp-first",
            Kind::OursState => "ours-state",
            Kind::Uds => "uds",
        }
    }
    fn label(self) -> &'static str {
        match self {
            Kind::RawFrame => "raw iceoryx2 [u8]",
            Kind::OursFrame => "pushq frames",
            Kind::OursFrameLatest => "pushq frames, latest() poll",
            Kind::RawState => "raw iceoryx2 TrackedState",
            Kind::RawStateStampFirst => "raw TrackedState, stamp→loan",
            Kind::OursState => "pushq state",
            Kind::Uds => "Unix socket copy",
        }
    }
}

impl Mode {
    fn parse(s: &str) -> Mode {
        match s {
            "busy" => Mode::Busy,
            "wake" => Mode::Wake,
            _ => panic!("unknown mode {s}"),
        }
    }
    fn name(self) -> &'static str {
        match self {
            Mode::Busy => "busy",
            Mode::Wake => "wake",
        }
    }
    fn label(self) -> &'static str {
        match self {
            Mode::Busy => "busy-poll",
            Mode::Wake => "WaitSet",
        }
    }
}

/// Per-case names: raw services live under their own iceoryx2 prefix, ours in a fresh
/// pushq domain per case (a frame publisher's size and the QoS are fixed at creation).
struct Names {
    raw_prefix: String,
    fwd: String,
    reply: String,
    domain: String,
}

impl Names {
    fn new(case: usize) -> Names {
        let pid = std::process::id();
        Names {
            raw_prefix: format!("iox2bench.{pid}."),
            fwd: format!("bench/{case}/fwd"),
            reply: format!("bench/{case}/reply"),
            domain: format!("tb{pid}c{case}"),
        }
    }
}

fn raw_config(prefix: &str) -> Config {
    let mut config = Config::default();
    config.global.prefix = FileName::new(prefix.as_bytes()).unwrap();
    config
}

/// Removes the 16-byte node counter iceoryx2 leaves for a prefix (it never removes it), once
/// nothing else of the prefix is left, as `Domain::remove_marker` does for pushq domains.
fn remove_raw_marker(prefix: &str) {
    let root = raw_config(prefix).global.root_path().to_string();
    let mut others = false;
    let mut markers = Vec::new();
    for dir in [
        "/dev/shm".to_string(),
        root.clone(),
        format!("{root}/nodes"),
    ] {
        for e in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with(prefix) {
                if name.ends_with(".global_mgmt") {
                    markers.push(e.path());
                } else {
                    others = true;
                }
            }
        }
    }
    if !others {
        for m in markers {
            let _ = std::fs::remove_file(m);
        }
    }
}

fn raw_node(prefix: &str) -> Node<ipc::Service> {
    NodeBuilder::new()
        .config(&raw_config(prefix))
        .create::<ipc::Service>()
        .unwrap()
}

type RawPubSub<P> = pushq_messages::iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    ipc::Service,
    P,
    (),
>;
type RawEvents = pushq_messages::iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

fn raw_slice_service(node: &Node<ipc::Service>, name: &str, q: Qos) -> RawPubSub<[u8]> {
    node.service_builder(&name.try_into().unwrap())
        .publish_subscribe::<[u8]>()
        .max_publishers(q.max_publishers)
        .max_subscribers(q.max_subscribers)
        .subscriber_max_buffer_size(q.buffer)
        .subscriber_max_borrowed_samples(q.borrowed)
        .history_size(q.history)
        .enable_safe_overflow(q.safe_overflow)
        .open_or_create()
        .unwrap()
}

fn raw_service<T: ZeroCopySend + std::fmt::Debug + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
    q: Qos,
) -> RawPubSub<T> {
    node.service_builder(&name.try_into().unwrap())
        .publish_subscribe::<T>()
        .max_publishers(q.max_publishers)
        .max_subscribers(q.max_subscribers)
        .subscriber_max_buffer_size(q.buffer)
        .subscriber_max_borrowed_samples(q.borrowed)
        .history_size(q.history)
        .enable_safe_overflow(q.safe_overflow)
        .open_or_create()
        .unwrap()
}

fn raw_events(node: &Node<ipc::Service>, name: &str) -> RawEvents {
    node.service_builder(&name.try_into().unwrap())
        .event()
        .open_or_create()
        .unwrap()
}

/// The reply leg: one `u64` per hop, raw iceoryx2, the same for every iceoryx2 case.
const REPLY_QOS: Qos = Qos {
    max_publishers: 1,
    max_subscribers: 1,
    buffer: 4,
    borrowed: 2,
    history: 0,
    safe_overflow: true,
};

struct ReplyTx {
    publisher: Publisher<ipc::Service, u64, ()>,
    notifier: Option<Notifier<ipc::Service>>,
    _s: (RawPubSub<u64>, RawEvents),
}

impl ReplyTx {
    fn new(node: &Node<ipc::Service>, n: &Names, mode: Mode) -> ReplyTx {
        let s = raw_service::<u64>(node, &n.reply, REPLY_QOS);
        let e = raw_events(node, &n.reply);
        let publisher = s.publisher_builder().create().unwrap();
        let notifier = (mode == Mode::Wake).then(|| e.notifier_builder().create().unwrap());
        ReplyTx {
            publisher,
            notifier,
            _s: (s, e),
        }
    }
    fn send(&self, v: u64) {
        self.publisher.send_copy(v).unwrap();
        if let Some(n) = &self.notifier {
            n.notify().unwrap();
        }
    }
}

struct ReplyRx {
    subscriber: Subscriber<ipc::Service, u64, ()>,
    listener: Listener<ipc::Service>,
    waitset: WaitSet<ipc::Service>,
    mode: Mode,
    _s: (RawPubSub<u64>, RawEvents),
}

impl ReplyRx {
    fn new(node: &Node<ipc::Service>, n: &Names, mode: Mode) -> ReplyRx {
        let s = raw_service::<u64>(node, &n.reply, REPLY_QOS);
        let e = raw_events(node, &n.reply);
        ReplyRx {
            subscriber: s.subscriber_builder().create().unwrap(),
            listener: e.listener_builder().create().unwrap(),
            waitset: WaitSetBuilder::new().create::<ipc::Service>().unwrap(),
            mode,
            _s: (s, e),
        }
    }

    /// Attach once per case (an attach is an epoll_ctl, not part of a hop).
    fn attach(&self) -> WaitSetGuard<'_, '_, ipc::Service> {
        self.waitset.attach_notification(&self.listener).unwrap()
    }

    /// Waits for the next reply value (in wake mode while [`ReplyRx::attach`]ed).
    fn next(&self) -> u64 {
        let start = Instant::now();
        match self.mode {
            Mode::Busy => {
                let mut spins = 0u32;
                loop {
                    if let Some(s) = self.subscriber.receive().unwrap() {
                        return *s;
                    }
                    spins = spins.wrapping_add(1);
                    if spins.is_multiple_of(65_536) {
                        assert!(start.elapsed() < STALL, "no reply from the peer");
                    }
                }
            }
            Mode::Wake => loop {
                self.waitset
                    .wait_and_process_once_with_timeout(
                        |_| CallbackProgression::Stop,
                        Duration::from_millis(500),
                    )
                    .unwrap();
                self.listener.try_wait(|_| {}).unwrap();
                if let Some(s) = self.subscriber.receive().unwrap() {
                    return *s;
                }
                assert!(start.elapsed() < STALL, "no reply from the peer");
            },
        }
    }
}

/// The forward sender of one case (driver side).
enum Fwd {
    RawFrame {
        publisher: Publisher<ipc::Service, [u8], ()>,
        notifier: Option<Notifier<ipc::Service>>,
        bytes: usize,
        _s: (RawPubSub<[u8]>, RawEvents),
    },
    OursFrame {
        sender: FrameSender,
        header: FrameHeader,
    },
    RawState {
        publisher: Publisher<ipc::Service, TrackedState, ()>,
        notifier: Option<Notifier<ipc::Service>>,
        stamp_first: bool,
        _s: (RawPubSub<TrackedState>, RawEvents),
    },
    OursState {
        sender: StateSender,
    },
}

impl Fwd {
    fn new(
        kind: Kind,
        mode: Mode,
        bytes: usize,
        raw: &Node<ipc::Service>,
        ours: &Node<ipc::Service>,
        n: &Names,
    ) -> Fwd {
        match kind {
            Kind::RawFrame => {
                let s = raw_slice_service(raw, &n.fwd, FRAMES_QOS);
                let e = raw_events(raw, &n.fwd);
                let publisher = s
                    .publisher_builder()
                    .initial_max_slice_len(bytes)
                    .allocation_strategy(AllocationStrategy::Static)
                    .create()
                    .unwrap();
                let notifier = (mode == Mode::Wake).then(|| e.notifier_builder().create().unwrap());
                Fwd::RawFrame {
                    publisher,
                    notifier,
                    bytes,
                    _s: (s, e),
                }
            }
            Kind::OursFrame | Kind::OursFrameLatest => {
                let (w, h) = frame_shape(bytes);
                Fwd::OursFrame {
                    sender: FrameSender::new(ours, bytes).unwrap(),
                    header: FrameHeader::grey8(0, Timestamps::default(), w, h),
                }
            }
            Kind::RawState | Kind::RawStateStampFirst => {
                let s = raw_service::<TrackedState>(raw, &n.fwd, STATE_QOS);
                let e = raw_events(raw, &n.fwd);
                let publisher = s.publisher_builder().create().unwrap();
                let notifier = (mode == Mode::Wake).then(|| e.notifier_builder().create().unwrap());
                Fwd::RawState {
                    publisher,
                    notifier,
                    stamp_first: kind == Kind::RawStateStampFirst,
                    _s: (s, e),
                }
            }
            Kind::OursState => Fwd::OursState {
                sender: StateSender::new(ours).unwrap(),
            },
            Kind::Uds => unreachable!(),
        }
    }

    /// Sends one message stamped with `monotonic_ns()` (or [`STOP`]) taken just before the send.
    fn send(&self, seq: u64, stop: bool) {
        let stamp = || if stop { STOP } else { monotonic_ns() };
        match self {
            Fwd::RawFrame {
                publisher,
                notifier,
                bytes,
                ..
            } => {
                let s = publisher.loan_slice_uninit(*bytes).unwrap();
                // SAFETY: shared memory is always initialised and any byte is a valid u8
                // (what pushq's FrameSender does too, so both skip the same zero-fill).
                let mut s = unsafe { s.assume_init() };
                s.payload_mut()[..8].copy_from_slice(&stamp().to_le_bytes());
                s.send().unwrap();
                if let Some(n) = notifier {
                    n.notify().unwrap();
                }
            }
            Fwd::OursFrame { sender, header } => {
                let mut h = *header;
                h.seq = seq;
                let mut loan = sender.loan_frame(h).unwrap();
                loan.header_mut().stamps.captured = stamp();
                loan.send().unwrap();
            }
            Fwd::RawState {
                publisher,
                notifier,
                stamp_first,
                ..
            } => {
                let mut st = TrackedState::empty(seq, Timestamps::default());
                if *stamp_first {
                    st.stamps.captured = stamp();
                }
                // Loan and fill first, stamp right before the send: how a process
                // publishes a state it built in shared memory.
                let mut s = publisher.loan_uninit().unwrap().write_payload(st);
                if !*stamp_first {
                    s.payload_mut().stamps.captured = stamp();
                }
                s.send().unwrap();
                if let Some(n) = notifier {
                    n.notify().unwrap();
                }
            }
            Fwd::OursState { sender } => {
                let mut st = sender
                    .loan(TrackedState::empty(seq, Timestamps::default()))
                    .unwrap();
                st.stamps.captured = stamp();
                st.send().unwrap();
            }
        }
    }
}

/// Latencies of one case, nanoseconds, sorted once all rounds are in.
struct Result_ {
    one_way_ns: Vec<u64>,
    /// How long the sender's whole send call took (loan, write stamp, send, notify; UDS: the
    /// write): the sender's cost per hop, of which only the part before the sample is
    /// delivered shows in the one-way latency.
    send_ns: Vec<u64>,
}

fn quantile(v: &[u64], p: f64) -> f64 {
    v[((v.len() - 1) as f64 * p).round() as usize] as f64
}

impl Result_ {
    fn q(&self, p: f64) -> f64 {
        quantile(&self.one_way_ns, p)
    }
}

/// CPU of the driver and of the peer when pinned.
const DRIVER_CPU: usize = 0;
const PEER_CPU: usize = 1;
const PIN_ENV: &str = "PUSHQ_TRANSPORT_PIN";

/// Pins the calling thread (and the threads it starts) to `cpu`.
fn pin_self(cpu: usize) {
    // SAFETY: a zeroed cpu_set_t is a valid empty set; sched_setaffinity only reads it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        assert_eq!(
            libc::sched_setaffinity(0, size_of::<libc::cpu_set_t>(), &set),
            0,
            "sched_setaffinity(cpu {cpu})"
        );
    }
}

fn spawn_peer(kind: Kind, mode: Mode, bytes: usize, case: usize, uds: &str) -> Child {
    Command::new(std::env::current_exe().unwrap())
        .env(
            PEER_ENV,
            format!(
                "{} {} {bytes} {case} {} {uds}",
                kind.name(),
                mode.name(),
                std::process::id()
            ),
        )
        .spawn()
        .unwrap()
}

fn run_case(kind: Kind, mode: Mode, bytes: usize, case: usize, budget: Duration) -> Result_ {
    if kind == Kind::Uds {
        return run_uds(mode, bytes, case, budget);
    }
    let n = Names::new(case);
    let raw = raw_node(&n.raw_prefix);
    let domain = Domain::from_name(&n.domain).unwrap();
    let ours = domain.node("bench-driver").unwrap();
    let fwd = Fwd::new(kind, mode, bytes, &raw, &ours, &n);
    let reply = ReplyRx::new(&raw, &n, mode);
    let guard = reply.attach();
    let mut peer = spawn_peer(kind, mode, bytes, case, "-");
    assert_eq!(reply.next(), READY);

    let mut one_way_ns = Vec::with_capacity(MAX_SAMPLES);
    let mut seq = 0;
    for _ in 0..WARM_UP {
        seq += 1;
        fwd.send(seq, false);
        reply.next();
    }
    let start = Instant::now();
    let mut send_ns = Vec::with_capacity(MAX_SAMPLES);
    while one_way_ns.len() < MAX_SAMPLES && start.elapsed() < budget {
        seq += 1;
        let t0 = monotonic_ns();
        fwd.send(seq, false);
        send_ns.push(monotonic_ns() - t0);
        one_way_ns.push(reply.next());
    }
    fwd.send(seq + 1, true);
    assert!(peer.wait().unwrap().success(), "peer failed");
    drop(guard);
    drop((fwd, reply, ours, raw));
    let _ = domain.purge_if_idle();
    Result_ {
        one_way_ns,
        send_ns,
    }
}

fn run_uds(mode: Mode, bytes: usize, case: usize, budget: Duration) -> Result_ {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sock");
    let listener = UnixListener::bind(&path).unwrap();
    let mut peer = spawn_peer(Kind::Uds, mode, bytes, case, path.to_str().unwrap());
    let (mut s, _) = listener.accept().unwrap();
    s.set_nonblocking(mode == Mode::Busy).unwrap();
    let mut buf = vec![7u8; bytes];
    let mut reply = [0u8; 8];
    let mut one_way_ns = Vec::with_capacity(MAX_SAMPLES);
    let mut send_ns = Vec::with_capacity(MAX_SAMPLES);
    let mut hop = |s: &mut UnixStream, buf: &mut [u8], stop: bool| {
        let stamp = if stop { STOP } else { monotonic_ns() };
        buf[..8].copy_from_slice(&stamp.to_le_bytes());
        write_all(s, buf);
        let sent = monotonic_ns() - stamp;
        if stop {
            return (0, 0);
        }
        read_exact(s, &mut reply);
        (u64::from_le_bytes(reply), sent)
    };
    for _ in 0..WARM_UP {
        hop(&mut s, &mut buf, false);
    }
    let start = Instant::now();
    while one_way_ns.len() < MAX_SAMPLES && start.elapsed() < budget {
        let (one_way, sent) = hop(&mut s, &mut buf, false);
        one_way_ns.push(one_way);
        send_ns.push(sent);
    }
    hop(&mut s, &mut buf, true);
    assert!(peer.wait().unwrap().success(), "peer failed");
    Result_ {
        one_way_ns,
        send_ns,
    }
}

/// `write_all` that also works on a non-blocking socket by spinning (busy mode).
fn write_all(s: &mut UnixStream, mut buf: &[u8]) {
    while !buf.is_empty() {
        match s.write(buf) {
            Ok(n) => buf = &buf[n..],
            Err(e) if e.kind() == ErrorKind::WouldBlock || e.kind() == ErrorKind::Interrupted => {}
            Err(e) => panic!("unix socket write: {e}"),
        }
    }
}

/// `read_exact` that also works on a non-blocking socket by spinning (busy mode).
fn read_exact(s: &mut UnixStream, mut buf: &mut [u8]) {
    while !buf.is_empty() {
        match s.read(buf) {
            Ok(0) => panic!("unix socket closed"),
            Ok(n) => buf = &mut buf[n..],
            Err(e) if e.kind() == ErrorKind::WouldBlock || e.kind() == ErrorKind::Interrupted => {}
            Err(e) => panic!("unix socket read: {e}"),
        }
    }
}

// ---------------------------------------------------------------- peer

fn peer(spec: &str) {
    if std::env::var_os(PIN_ENV).is_some() {
        pin_self(PEER_CPU);
    }
    let f: Vec<&str> = spec.split(' ').collect();
    let (kind, mode) = (Kind::parse(f[0]), Mode::parse(f[1]));
    let bytes: usize = f[2].parse().unwrap();
    let case: usize = f[3].parse().unwrap();
    let driver: u32 = f[4].parse().unwrap();
    if kind == Kind::Uds {
        return uds_peer(mode, bytes, f[5]);
    }
    // The names are the driver's, which built them from its own pid.
    let pid = std::process::id();
    let n = Names::new(case);
    let n = Names {
        raw_prefix: n.raw_prefix.replace(&pid.to_string(), &driver.to_string()),
        domain: n.domain.replace(&pid.to_string(), &driver.to_string()),
        ..n
    };
    let raw = raw_node(&n.raw_prefix);
    let ours = Domain::from_name(&n.domain)
        .unwrap()
        .node("bench-peer")
        .unwrap();
    let reply = ReplyTx::new(&raw, &n, mode);

    // `recv` returns the stamp of a received message; `listener` is what a WaitSet sleeps on.
    let raw_frames;
    let raw_states;
    let ours_frames;
    let ours_states;
    let raw_listener;
    let recv: Box<dyn Fn() -> Option<u64>>;
    let fd: &dyn SynchronousMultiplexingDyn;
    match kind {
        Kind::RawFrame => {
            let s = raw_slice_service(&raw, &n.fwd, FRAMES_QOS);
            let e = raw_events(&raw, &n.fwd);
            raw_frames = (s.subscriber_builder().create().unwrap(), s, e);
            raw_listener = raw_frames.2.listener_builder().create().unwrap();
            let sub = &raw_frames.0;
            recv = Box::new(move || {
                sub.receive()
                    .unwrap()
                    .map(|s| u64::from_le_bytes(s.payload()[..8].try_into().unwrap()))
            });
            fd = &raw_listener;
        }
        Kind::RawState | Kind::RawStateStampFirst => {
            let s = raw_service::<TrackedState>(&raw, &n.fwd, STATE_QOS);
            let e = raw_events(&raw, &n.fwd);
            raw_states = (s.subscriber_builder().create().unwrap(), s, e);
            raw_listener = raw_states.2.listener_builder().create().unwrap();
            let sub = &raw_states.0;
            recv = Box::new(move || sub.receive().unwrap().map(|s| s.stamps.captured));
            fd = &raw_listener;
        }
        Kind::OursFrame | Kind::OursFrameLatest => {
            ours_frames = FrameReceiver::new(&ours).unwrap();
            let r = &ours_frames;
            let latest = kind == Kind::OursFrameLatest || mode == Mode::Wake;
            recv = Box::new(move || {
                let f = if latest {
                    r.latest().unwrap()
                } else {
                    r.receive().unwrap()
                };
                f.map(|f| f.header().stamps.captured)
            });
            fd = &ours_frames;
        }
        Kind::OursState => {
            ours_states = StateReceiver::new(&ours).unwrap();
            let r = &ours_states;
            let latest = mode == Mode::Wake;
            recv = Box::new(move || {
                let s = if latest {
                    r.latest().unwrap()
                } else {
                    r.receive().unwrap()
                };
                s.map(|s| s.stamps.captured)
            });
            fd = &ours_states;
        }
        Kind::Uds => unreachable!(),
    }
    // Raw wake mode consumes its listener by hand; ours do it inside `latest()`.
    let raw_consume = || {
        if matches!(
            kind,
            Kind::RawFrame | Kind::RawState | Kind::RawStateStampFirst
        ) {
            raw_listener_try_wait(fd);
        }
    };
    reply.send(READY);
    let handle = |stamp: u64| -> bool {
        if stamp == STOP {
            return false;
        }
        let now = monotonic_ns();
        reply.send(now.saturating_sub(stamp));
        true
    };
    match mode {
        Mode::Busy => {
            let mut spins = 0u32;
            loop {
                if let Some(stamp) = recv()
                    && !handle(stamp)
                {
                    break;
                }
                spins = spins.wrapping_add(1);
                if spins.is_multiple_of(1_048_576) && parent_gone() {
                    break;
                }
            }
        }
        Mode::Wake => {
            let ws = WaitSetBuilder::new().create::<ipc::Service>().unwrap();
            let _guard = fd.attach(&ws);
            let mut running = true;
            while running {
                ws.wait_and_process_once_with_timeout(
                    |_| CallbackProgression::Stop,
                    Duration::from_secs(1),
                )
                .unwrap();
                raw_consume();
                while let Some(stamp) = recv() {
                    running = handle(stamp);
                }
                if parent_gone() {
                    break;
                }
            }
        }
    }
}

/// The raw peers keep their listener behind the trait object; this consumes its events.
fn raw_listener_try_wait(fd: &dyn SynchronousMultiplexingDyn) {
    fd.consume();
}

/// Object-safe view of what the peer waits on.
trait SynchronousMultiplexingDyn {
    fn attach<'w, 'a>(
        &'a self,
        ws: &'w WaitSet<ipc::Service>,
    ) -> WaitSetGuard<'w, 'a, ipc::Service>;
    fn consume(&self) {}
}

impl SynchronousMultiplexingDyn for Listener<ipc::Service> {
    fn attach<'w, 'a>(
        &'a self,
        ws: &'w WaitSet<ipc::Service>,
    ) -> WaitSetGuard<'w, 'a, ipc::Service> {
        ws.attach_notification(self).unwrap()
    }
    fn consume(&self) {
        self.try_wait(|_| {}).unwrap();
    }
}

impl SynchronousMultiplexingDyn for FrameReceiver {
    fn attach<'w, 'a>(
        &'a self,
        ws: &'w WaitSet<ipc::Service>,
    ) -> WaitSetGuard<'w, 'a, ipc::Service> {
        FrameReceiver::attach(self, ws).unwrap()
    }
}

impl SynchronousMultiplexingDyn for StateReceiver {
    fn attach<'w, 'a>(
        &'a self,
        ws: &'w WaitSet<ipc::Service>,
    ) -> WaitSetGuard<'w, 'a, ipc::Service> {
        StateReceiver::attach(self, ws).unwrap()
    }
}

fn parent_gone() -> bool {
    // SAFETY: getppid has no preconditions.
    unsafe { libc::getppid() == 1 }
}

fn uds_peer(mode: Mode, bytes: usize, path: &str) {
    let mut s = UnixStream::connect(path).unwrap();
    s.set_nonblocking(mode == Mode::Busy).unwrap();
    let mut buf = vec![0u8; bytes];
    loop {
        read_exact(&mut s, &mut buf);
        let stamp = u64::from_le_bytes(buf[..8].try_into().unwrap());
        if stamp == STOP {
            return;
        }
        let now = monotonic_ns();
        write_all(&mut s, &now.saturating_sub(stamp).to_le_bytes());
    }
}

// ---------------------------------------------------------------- report

struct Row {
    kind: Kind,
    mode: Mode,
    bytes: usize,
    size: &'static str,
    r: Result_,
}

fn us(ns: f64) -> String {
    let us = ns / 1e3;
    if us < 10.0 {
        format!("{us:.2}")
    } else if us < 100.0 {
        format!("{us:.1}")
    } else {
        format!("{us:.0}")
    }
}

fn verdict(ok: bool) -> &'static str {
    if ok { "PASS" } else { "FAIL" }
}

fn main() {
    if let Ok(spec) = std::env::var(PEER_ENV) {
        peer(&spec);
        return;
    }
    let numbers: Vec<f64> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let seconds = numbers.first().copied().unwrap_or(3.0);
    let rounds = numbers.get(1).map(|&r| r as usize).unwrap_or(3).max(1);
    let pin = !std::env::args().any(|a| a == "--no-pin");
    if pin {
        pin_self(DRIVER_CPU);
        // SAFETY: set before any thread is started; the peers inherit the environment.
        unsafe { std::env::set_var(PIN_ENV, "1") };
    }
    let budget = Duration::from_secs_f64(seconds / rounds as f64);

    let mut plan = Vec::new();
    for mode in [Mode::Busy, Mode::Wake] {
        for &(bytes, size) in &SIZES {
            plan.push((Kind::RawFrame, mode, bytes, size));
            plan.push((Kind::OursFrame, mode, bytes, size));
            if mode == Mode::Busy {
                plan.push((Kind::OursFrameLatest, mode, bytes, size));
            }
            plan.push((Kind::Uds, mode, bytes, size));
        }
        plan.push((Kind::RawState, mode, size_of::<TrackedState>(), "2672 B"));
        if mode == Mode::Busy {
            plan.push((
                Kind::RawStateStampFirst,
                mode,
                size_of::<TrackedState>(),
                "2672 B",
            ));
        }
        plan.push((Kind::OursState, mode, size_of::<TrackedState>(), "2672 B"));
    }
    let mut rows: Vec<Row> = plan
        .iter()
        .map(|&(kind, mode, bytes, size)| Row {
            kind,
            mode,
            bytes,
            size,
            r: Result_ {
                one_way_ns: Vec::new(),
                send_ns: Vec::new(),
            },
        })
        .collect();
    let total = plan.len();
    for round in 0..rounds {
        for (case, row) in rows.iter_mut().enumerate() {
            eprint!(
                "\rround {}/{rounds} case {:>2}/{total} {:<28} {:<9} {:<7}",
                round + 1,
                case + 1,
                row.kind.label(),
                row.mode.label(),
                row.size
            );
            let r = run_case(row.kind, row.mode, row.bytes, round * 100 + case, budget);
            row.r.one_way_ns.extend(r.one_way_ns);
            row.r.send_ns.extend(r.send_ns);
        }
    }
    remove_raw_marker(&Names::new(0).raw_prefix);
    for row in &mut rows {
        row.r.one_way_ns.sort_unstable();
        row.r.send_ns.sort_unstable();
    }
    eprintln!();
    let find = |k: Kind, m: Mode, b: usize| {
        rows.iter()
            .find(|r| r.kind == k && r.mode == m && r.bytes == b)
            .map(|r| &r.r)
    };

    println!(
        "one-way latency between two processes, µs: {rounds} interleaved rounds of {:.2} s per case, {WARM_UP} warm-up hops each; {}",
        seconds / rounds as f64,
        if pin {
            format!("driver on CPU {DRIVER_CPU}, peer on CPU {PEER_CPU}")
        } else {
            "not pinned".to_string()
        }
    );
    println!(
        "{:<28} {:<9} {:>7} {:>9} {:>9} {:>8} {:>9} {:>9} {:>9}  goal",
        "transport", "mode", "payload", "p50", "p99", "samples", "p50/raw", "p99/raw", "send p50"
    );
    let mut all_pass = true;
    for row in &rows {
        let raw = match row.kind {
            Kind::OursFrame | Kind::OursFrameLatest => find(Kind::RawFrame, row.mode, row.bytes),
            Kind::OursState | Kind::RawStateStampFirst => find(Kind::RawState, row.mode, row.bytes),
            Kind::Uds => find(Kind::RawFrame, row.mode, row.bytes),
            _ => None,
        };
        let (r50, r99, goal) = match raw {
            Some(raw) => {
                let r50 = row.r.q(0.5) / raw.q(0.5);
                let goal = match row.kind {
                    // The diagnostic latest()-poll row is not a goal: see docs/performance.md.
                    Kind::OursFrame | Kind::OursState => {
                        let ok = r50 <= 1.5;
                        all_pass &= ok;
                        format!("{} ours ≤ 1.5× raw", verdict(ok))
                    }
                    _ => String::new(),
                };
                (
                    format!("{r50:.2}×"),
                    format!("{:.2}×", row.r.q(0.99) / raw.q(0.99)),
                    goal,
                )
            }
            None => (String::new(), String::new(), String::new()),
        };
        println!(
            "{:<28} {:<9} {:>7} {:>9} {:>9} {:>8} {:>9} {:>9} {:>9}  {goal}",
            row.kind.label(),
            row.mode.label(),
            row.size,
            us(row.r.q(0.5)),
            us(row.r.q(0.99)),
            row.r.one_way_ns.len(),
            r50,
            r99,
            us(quantile(&row.r.send_ns, 0.5)),
        );
    }
    println!();
    println!("goals (p50, same run):");
    for mode in [Mode::Busy, Mode::Wake] {
        let small = find(Kind::OursFrame, mode, 64).unwrap().q(0.5);
        let big = find(Kind::OursFrame, mode, 4 << 20).unwrap().q(0.5);
        let ratio = big / small;
        all_pass &= ratio <= 1.2;
        println!(
            "  {:<9} pushq 4 MiB frame hop / 64 B hop        {:>8.2}×  (≤ 1.2×)   {}",
            mode.label(),
            ratio,
            verdict(ratio <= 1.2)
        );
        let uds = find(Kind::Uds, mode, 4 << 20).unwrap().q(0.5);
        let speedup = uds / big;
        all_pass &= speedup >= 50.0;
        println!(
            "  {:<9} Unix socket 4 MiB / pushq 4 MiB frame    {:>8.0}×  (≥ 50×)    {}",
            mode.label(),
            speedup,
            verdict(speedup >= 50.0)
        );
    }
    println!(
        "  all goals: {}",
        if all_pass { "PASS" } else { "some FAIL" }
    );
}
