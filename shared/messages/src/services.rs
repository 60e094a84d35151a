//! Every pushq service in one place: names, QoS, and the typed ports every process
//! uses. A service's QoS is fixed by whoever creates it first, so no process builds
//! a pushq service any other way than through this module.

use core::fmt::Debug;
use core::time::Duration;

use iceoryx2::port::BackpressureAction;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::service::port_factory::{event, publish_subscribe};

use crate::{
    FrameError, FrameHeader, GroundTruth, LearningStats, LinkStatus, MotorCommand, MotorReport,
    TrackedState,
};

/// Camera or sim frames: [`FrameHeader`] + `[u8]` pixels.
pub const FRAMES: &str = "pushq/frames";
/// Tracker output: [`TrackedState`].
pub const STATE: &str = "pushq/state";
/// Learner decisions: [`MotorCommand`].
pub const COMMAND: &str = "pushq/command";
/// Learner progress: [`LearningStats`].
pub const STATS: &str = "pushq/stats";
/// Sim ground truth: [`GroundTruth`].
pub const TRUTH: &str = "pushq/truth";
/// What the motor (or the sim) did with each command: [`MotorReport`].
pub const MOTOR: &str = "pushq/motor";

/// The bridge's link to the other host: [`LinkStatus`] (only where pushq-bridge runs).
pub const LINK: &str = "pushq/link";

/// Every pushq service name.
pub const ALL_SERVICES: [&str; 6] = [FRAMES, STATE, COMMAND, STATS, TRUTH, MOTOR];

/// Quality of service of one publish-subscribe service. See docs/messages.md for the
/// reasons behind each value.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Qos {
    pub max_publishers: usize,
    pub max_subscribers: usize,
    /// Samples a subscriber queues before the oldest is overwritten (safe overflow)
    /// or the send fails (no overflow).
    pub buffer: usize,
    /// Samples a subscriber may hold at once.
    pub borrowed: usize,
    /// Last samples delivered to a late subscriber.
    pub history: usize,
    /// `true`: a full subscriber buffer drops its oldest sample (latest wins).
    /// `false`: the send reports the subscriber it could not deliver to.
    pub safe_overflow: bool,
}

/// Latest frame wins: a slow tracker always gets the newest frame, never a backlog.
/// One publisher: a second camera or sim in the same domain must fail.
pub const FRAMES_QOS: Qos = Qos {
    max_publishers: 1,
    max_subscribers: 8,
    buffer: 1,
    borrowed: 2,
    history: 0,
    safe_overflow: true,
};

/// One tracker; 16 states of slack so a recorder keeps up with short hiccups and a
/// monitor polling every 2 ms keeps up with 8,000 frames/s, while the learner reads the
/// newest with [`Receiver::latest`].
pub const STATE_QOS: Qos = Qos {
    max_publishers: 1,
    max_subscribers: 8,
    buffer: 16,
    borrowed: 2,
    history: 0,
    safe_overflow: true,
};

/// Commands are never overwritten: 16 queued per subscriber (well over the one
/// command per frame a live motor consumes), and a send to a subscriber whose queue is
/// full fails at once with [`MessagesError::Undelivered`] instead of blocking the
/// learner or dropping silently. Two publishers: the learner and a manual/test driver.
pub const COMMAND_QOS: Qos = Qos {
    max_publishers: 2,
    max_subscribers: 8,
    buffer: 16,
    borrowed: 2,
    history: 0,
    safe_overflow: false,
};

/// Monitors want the newest; history 1 so a monitor started later sees the last
/// stats at once instead of waiting for the next publication.
pub const STATS_QOS: Qos = Qos {
    max_publishers: 1,
    max_subscribers: 8,
    buffer: 4,
    borrowed: 2,
    history: 1,
    safe_overflow: true,
};

/// One truth per frame from the single sim; same slack as states.
pub const TRUTH_QOS: Qos = Qos {
    max_publishers: 1,
    max_subscribers: 8,
    buffer: 4,
    borrowed: 2,
    history: 0,
    safe_overflow: true,
};

/// One motor (or sim) reports each command; monitors (profiler, recorder) want every
/// report but must never slow the motor, so a slow monitor loses its oldest. 64 cover a
/// monitor polling every few milliseconds at lock-step rates.
pub const MOTOR_QOS: Qos = Qos {
    max_publishers: 1,
    max_subscribers: 8,
    buffer: 64,
    borrowed: 2,
    history: 0,
    safe_overflow: true,
};

/// One bridge publishes; the supervisor wants the newest, at once when it opens the
/// service (history 1), and never slows the bridge.
pub const LINK_QOS: Qos = Qos {
    max_publishers: 1,
    max_subscribers: 8,
    buffer: 4,
    borrowed: 2,
    history: 1,
    safe_overflow: true,
};

/// Event companion QoS (iceoryx2 defaults, written out so that every client, also
/// foreign ones using defaults, opens the same thing).
const EVENT_MAX_LISTENERS: usize = 16;
const EVENT_MAX_NOTIFIERS: usize = 16;
const EVENT_MAX_NODES: usize = 36;

/// Attempts at opening a service that another process is removing right now.
const OPEN_RETRIES: u32 = 50;
const OPEN_RETRY_PAUSE: Duration = Duration::from_millis(2);

/// A fixed-size message with its own service.
pub trait Message: Debug + Copy + ZeroCopySend + 'static {
    /// Service name.
    const SERVICE: &'static str;
    const QOS: Qos;
}

impl Message for TrackedState {
    const SERVICE: &'static str = STATE;
    const QOS: Qos = STATE_QOS;
}
impl Message for MotorCommand {
    const SERVICE: &'static str = COMMAND;
    const QOS: Qos = COMMAND_QOS;
}
impl Message for LearningStats {
    const SERVICE: &'static str = STATS;
    const QOS: Qos = STATS_QOS;
}
impl Message for GroundTruth {
    const SERVICE: &'static str = TRUTH;
    const QOS: Qos = TRUTH_QOS;
}
impl Message for LinkStatus {
    const SERVICE: &'static str = LINK;
    const QOS: Qos = LINK_QOS;
}
impl Message for MotorReport {
    const SERVICE: &'static str = MOTOR;
    const QOS: Qos = MOTOR_QOS;
}

/// Failures of pushq ports. Each names the service.
#[derive(Debug, thiserror::Error)]
pub enum MessagesError {
    #[error("service {service}: cannot open or create: {detail}")]
    Open {
        service: &'static str,
        detail: String,
    },
    #[error(
        "service {service}: already has its {max} publisher(s) in domain prefix {prefix} \
         (is another process of this role running?)"
    )]
    PublisherTaken {
        service: &'static str,
        max: usize,
        prefix: String,
    },
    #[error("service {service}: cannot create {port}: {detail}")]
    Port {
        service: &'static str,
        port: &'static str,
        detail: String,
    },
    #[error("service {service}: cannot loan a sample: {detail}")]
    Loan {
        service: &'static str,
        detail: String,
    },
    #[error("service {service}: frame of {len} bytes exceeds the publisher's {max} bytes")]
    FrameTooLarge {
        service: &'static str,
        len: usize,
        max: usize,
    },
    #[error("service {service}: send failed: {detail}")]
    Send {
        service: &'static str,
        detail: String,
    },
    #[error(
        "service {service}: a subscriber's queue is full, message not delivered to it \
         (subscriber stalled or dead)"
    )]
    Undelivered { service: &'static str },
    #[error("service {service}: receive failed: {detail}")]
    Receive {
        service: &'static str,
        detail: String,
    },
    /// The frame error's message is shown here, not again as a source.
    #[error("service {service}: {0}", service = FRAMES)]
    BadFrame(FrameError),
    #[error("waitset: {0}")]
    WaitSet(String),
}

impl From<FrameError> for MessagesError {
    fn from(e: FrameError) -> MessagesError {
        MessagesError::BadFrame(e)
    }
}

type PubSub<P, H> = publish_subscribe::PortFactory<ipc::Service, P, H>;
type Events = event::PortFactory<ipc::Service>;

fn service_name(name: &'static str) -> Result<ServiceName, MessagesError> {
    name.try_into().map_err(|e| MessagesError::Open {
        service: name,
        detail: format!("invalid service name ({e:?})"),
    })
}

/// Retries `open` while another process is tearing the service down.
fn open_with_retry<T, E: Debug>(
    service: &'static str,
    mut open: impl FnMut() -> Result<T, E>,
) -> Result<T, MessagesError> {
    let mut attempt = 0;
    loop {
        match open() {
            Ok(v) => return Ok(v),
            Err(e) => {
                let detail = format!("{e:?}");
                attempt += 1;
                if attempt >= OPEN_RETRIES || !detail.contains("IsMarkedForDestruction") {
                    return Err(MessagesError::Open { service, detail });
                }
                std::thread::sleep(OPEN_RETRY_PAUSE);
            }
        }
    }
}

fn event_service(node: &Node<ipc::Service>, name: &'static str) -> Result<Events, MessagesError> {
    let sn = service_name(name)?;
    open_with_retry(name, || {
        node.service_builder(&sn)
            .event()
            .max_listeners(EVENT_MAX_LISTENERS)
            .max_notifiers(EVENT_MAX_NOTIFIERS)
            .max_nodes(EVENT_MAX_NODES)
            .open_or_create()
    })
}

/// The `pushq/frames` service and its event companion. The only way pushq opens it.
pub fn frames_service(
    node: &Node<ipc::Service>,
) -> Result<(PubSub<[u8], FrameHeader>, Events), MessagesError> {
    let q = FRAMES_QOS;
    let sn = service_name(FRAMES)?;
    let pubsub = open_with_retry(FRAMES, || {
        node.service_builder(&sn)
            .publish_subscribe::<[u8]>()
            .user_header::<FrameHeader>()
            .max_publishers(q.max_publishers)
            .max_subscribers(q.max_subscribers)
            .subscriber_max_buffer_size(q.buffer)
            .subscriber_max_borrowed_samples(q.borrowed)
            .history_size(q.history)
            .enable_safe_overflow(q.safe_overflow)
            .open_or_create()
    })?;
    Ok((pubsub, event_service(node, FRAMES)?))
}

/// The service of message `T` (state, command, stats, truth) and its event companion.
/// The only way pushq opens them.
pub fn message_service<T: Message>(
    node: &Node<ipc::Service>,
) -> Result<(PubSub<T, ()>, Events), MessagesError> {
    let q = T::QOS;
    let sn = service_name(T::SERVICE)?;
    let pubsub = open_with_retry(T::SERVICE, || {
        node.service_builder(&sn)
            .publish_subscribe::<T>()
            .max_publishers(q.max_publishers)
            .max_subscribers(q.max_subscribers)
            .subscriber_max_buffer_size(q.buffer)
            .subscriber_max_borrowed_samples(q.borrowed)
            .history_size(q.history)
            .enable_safe_overflow(q.safe_overflow)
            .open_or_create()
    })?;
    Ok((pubsub, event_service(node, T::SERVICE)?))
}

/// `pushq/state`.
pub fn state_service(
    node: &Node<ipc::Service>,
) -> Result<(PubSub<TrackedState, ()>, Events), MessagesError> {
    message_service::<TrackedState>(node)
}

/// `pushq/command`.
pub fn command_service(
    node: &Node<ipc::Service>,
) -> Result<(PubSub<MotorCommand, ()>, Events), MessagesError> {
    message_service::<MotorCommand>(node)
}

/// `pushq/stats`.
pub fn stats_service(
    node: &Node<ipc::Service>,
) -> Result<(PubSub<LearningStats, ()>, Events), MessagesError> {
    message_service::<LearningStats>(node)
}

/// `pushq/motor`.
pub fn motor_service(
    node: &Node<ipc::Service>,
) -> Result<(PubSub<MotorReport, ()>, Events), MessagesError> {
    message_service::<MotorReport>(node)
}

/// `pushq/truth`.
pub fn truth_service(
    node: &Node<ipc::Service>,
) -> Result<(PubSub<GroundTruth, ()>, Events), MessagesError> {
    message_service::<GroundTruth>(node)
}

fn publisher_error(
    node: &Node<ipc::Service>,
    service: &'static str,
    max: usize,
    e: PublisherCreateError,
) -> MessagesError {
    match e {
        PublisherCreateError::ExceedsMaxSupportedPublishers => MessagesError::PublisherTaken {
            service,
            max,
            prefix: node.config().global.prefix.to_string(),
        },
        e => MessagesError::Port {
            service,
            port: "publisher",
            detail: format!("{e:?}"),
        },
    }
}

fn notifier(
    events: &Events,
    service: &'static str,
) -> Result<Notifier<ipc::Service>, MessagesError> {
    events
        .notifier_builder()
        .create()
        .map_err(|e| MessagesError::Port {
            service,
            port: "notifier",
            detail: format!("{e:?}"),
        })
}

fn listener(
    events: &Events,
    service: &'static str,
) -> Result<Listener<ipc::Service>, MessagesError> {
    events
        .listener_builder()
        .create()
        .map_err(|e| MessagesError::Port {
            service,
            port: "listener",
            detail: format!("{e:?}"),
        })
}

fn wake(notifier: &Notifier<ipc::Service>, service: &'static str) -> Result<(), MessagesError> {
    notifier
        .notify()
        .map(|_| ())
        .map_err(|e| MessagesError::Send {
            service,
            detail: format!("notify: {e:?}"),
        })
}

/// Consumes every pending event of `listener`; a WaitSet keeps waking on a listener
/// with pending events.
fn consume_events(
    listener: &Listener<ipc::Service>,
    service: &'static str,
) -> Result<(), MessagesError> {
    listener
        .try_wait(|_| {})
        .map(|_| ())
        .map_err(|e| MessagesError::Receive {
            service,
            detail: format!("listener: {e:?}"),
        })
}

/// Publisher + notifier of message `T`: every [`Sender::send`] wakes the receivers.
#[derive(Debug)]
pub struct Sender<T: Message> {
    publisher: Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
    _events: Events,
    _service: PubSub<T, ()>,
}

impl<T: Message> Sender<T> {
    pub fn new(node: &Node<ipc::Service>) -> Result<Self, MessagesError> {
        let (service, events) = message_service::<T>(node)?;
        let mut builder = service.publisher_builder();
        if !T::QOS.safe_overflow {
            // No retry: a full queue means a stalled receiver; the sender learns it
            // from the error instead of blocking.
            builder =
                builder.set_backpressure_handler(|_: &_| BackpressureAction::DiscardDataAndFail);
        }
        let publisher = builder
            .create()
            .map_err(|e| publisher_error(node, T::SERVICE, T::QOS.max_publishers, e))?;
        let notifier = notifier(&events, T::SERVICE)?;
        Ok(Sender {
            publisher,
            notifier,
            _events: events,
            _service: service,
        })
    }

    /// Publishes `value` and wakes the receivers. With [`COMMAND_QOS`] a receiver with a
    /// full queue makes this fail with [`MessagesError::Undelivered`] (the others got it).
    pub fn send(&self, value: T) -> Result<(), MessagesError> {
        self.loan(value)?.send()
    }

    /// Loans a sample holding `init` (copied into shared memory once). Fill it in place
    /// through `DerefMut` and stamp it right before [`MessageLoan::send`]: loaning before
    /// the work keeps the loan and the copy out of the stamped hop.
    pub fn loan(&self, init: T) -> Result<MessageLoan<'_, T>, MessagesError> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| MessagesError::Loan {
                service: T::SERVICE,
                detail: format!("{e:?}"),
            })?;
        Ok(MessageLoan {
            sample: sample.write_payload(init),
            notifier: &self.notifier,
        })
    }
}

/// A message being written in shared memory; [`MessageLoan::send`] publishes it. Dropping
/// it without sending returns the memory.
pub struct MessageLoan<'a, T: Message> {
    sample: SampleMut<ipc::Service, T, ()>,
    notifier: &'a Notifier<ipc::Service>,
}

impl<T: Message> core::ops::Deref for MessageLoan<'_, T> {
    type Target = T;
    fn deref(&self) -> &T {
        self.sample.payload()
    }
}

impl<T: Message> core::ops::DerefMut for MessageLoan<'_, T> {
    fn deref_mut(&mut self) -> &mut T {
        self.sample.payload_mut()
    }
}

impl<T: Message> MessageLoan<'_, T> {
    /// Publishes the message and wakes the receivers; errors as [`Sender::send`].
    pub fn send(self) -> Result<(), MessagesError> {
        let sent = self.sample.send();
        // Wake receivers even after a partial delivery: the others did get it.
        wake(self.notifier, T::SERVICE)?;
        match sent {
            Ok(_) => Ok(()),
            Err(iceoryx2::port::SendError::UnableToDeliver) => Err(MessagesError::Undelivered {
                service: T::SERVICE,
            }),
            Err(e) => Err(MessagesError::Send {
                service: T::SERVICE,
                detail: format!("{e:?}"),
            }),
        }
    }
}

/// A received message, read in place in shared memory (derefs to `T`).
pub type Received<T> = Sample<ipc::Service, T, ()>;

/// Subscriber + listener of message `T`. Attach it to a WaitSet (it is
/// [`SynchronousMultiplexing`]); in the callback use [`Receiver::drain`] or
/// [`Receiver::latest`], which consume the wake-up events as well as the samples.
#[derive(Debug)]
pub struct Receiver<T: Message> {
    subscriber: Subscriber<ipc::Service, T, ()>,
    listener: Listener<ipc::Service>,
    _events: Events,
    _service: PubSub<T, ()>,
}

impl<T: Message> Receiver<T> {
    pub fn new(node: &Node<ipc::Service>) -> Result<Self, MessagesError> {
        let (service, events) = message_service::<T>(node)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(T::QOS.buffer)
            .create()
            .map_err(|e| MessagesError::Port {
                service: T::SERVICE,
                port: "subscriber",
                detail: format!("{e:?}"),
            })?;
        let listener = listener(&events, T::SERVICE)?;
        Ok(Receiver {
            subscriber,
            listener,
            _events: events,
            _service: service,
        })
    }

    /// The next queued message, oldest first. Does not consume wake-up events: in a
    /// WaitSet callback use [`Receiver::drain`] or [`Receiver::latest`].
    pub fn receive(&self) -> Result<Option<Received<T>>, MessagesError> {
        self.subscriber
            .receive()
            .map_err(|e| MessagesError::Receive {
                service: T::SERVICE,
                detail: format!("{e:?}"),
            })
    }

    /// Consumes the pending wake-ups, then hands every queued message, oldest first,
    /// to `f`. Returns how many there were.
    pub fn drain(&self, mut f: impl FnMut(&T)) -> Result<usize, MessagesError> {
        // Events first: a sample arriving after this still leaves its event pending.
        consume_events(&self.listener, T::SERVICE)?;
        let mut n = 0;
        while let Some(sample) = self.receive()? {
            f(&sample);
            n += 1;
        }
        Ok(n)
    }

    /// Consumes the pending wake-ups and every queued message; returns the newest.
    pub fn latest(&self) -> Result<Option<Received<T>>, MessagesError> {
        consume_events(&self.listener, T::SERVICE)?;
        let mut last = None;
        while let Some(sample) = self.receive()? {
            // Drop the older one first so at most one sample stays borrowed here.
            drop(last.take());
            last = Some(sample);
        }
        Ok(last)
    }

    /// Attaches this receiver to `waitset`: the WaitSet wakes when a message is sent.
    pub fn attach<'w, 'a>(
        &'a self,
        waitset: &'w WaitSet<ipc::Service>,
    ) -> Result<WaitSetGuard<'w, 'a, ipc::Service>, MessagesError> {
        waitset
            .attach_notification(self)
            .map_err(|e| MessagesError::WaitSet(format!("attach {}: {e:?}", T::SERVICE)))
    }

    /// Like [`Receiver::attach`], and also wakes (`has_missed_deadline`) when nothing
    /// arrived for `deadline`.
    pub fn attach_deadline<'w, 'a>(
        &'a self,
        waitset: &'w WaitSet<ipc::Service>,
        deadline: Duration,
    ) -> Result<WaitSetGuard<'w, 'a, ipc::Service>, MessagesError> {
        waitset
            .attach_deadline(self, deadline)
            .map_err(|e| MessagesError::WaitSet(format!("attach {}: {e:?}", T::SERVICE)))
    }
}

impl<T: Message> FileDescriptorBased for Receiver<T> {
    fn file_descriptor(&self) -> &FileDescriptor {
        self.listener.file_descriptor()
    }
}

impl<T: Message> SynchronousMultiplexing for Receiver<T> {}

/// The frame publisher (at most one per domain) + notifier.
#[derive(Debug)]
pub struct FrameSender {
    publisher: Publisher<ipc::Service, [u8], FrameHeader>,
    notifier: Notifier<ipc::Service>,
    max_frame_bytes: usize,
    _events: Events,
    _service: PubSub<[u8], FrameHeader>,
}

/// A frame being written directly into shared memory; [`FrameLoan::send`] publishes it.
/// Dropping it without sending returns the memory.
pub struct FrameLoan<'a> {
    sample: SampleMut<ipc::Service, [u8], FrameHeader>,
    notifier: &'a Notifier<ipc::Service>,
}

impl FrameSender {
    /// Fails with [`MessagesError::PublisherTaken`] when another process already
    /// publishes frames in this domain. `max_frame_bytes` is the largest
    /// `stride * height` this sender will ever loan; shared memory for it is reserved
    /// up front (one chunk per possible in-flight frame, see docs/messages.md).
    pub fn new(node: &Node<ipc::Service>, max_frame_bytes: usize) -> Result<Self, MessagesError> {
        let (service, events) = frames_service(node)?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(max_frame_bytes.max(1))
            // Frames never grow at run time; a bigger one is a bug to report.
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .map_err(|e| publisher_error(node, FRAMES, FRAMES_QOS.max_publishers, e))?;
        let notifier = notifier(&events, FRAMES)?;
        Ok(FrameSender {
            publisher,
            notifier,
            max_frame_bytes,
            _events: events,
            _service: service,
        })
    }

    /// Loans `header.payload_len()` bytes of shared memory with `header` already in
    /// place. The pixel bytes hold whatever an earlier frame left there: the caller
    /// must write all of them.
    pub fn loan_frame(&self, header: FrameHeader) -> Result<FrameLoan<'_>, MessagesError> {
        let len = header.payload_len();
        header.check(len)?;
        if len > self.max_frame_bytes {
            return Err(MessagesError::FrameTooLarge {
                service: FRAMES,
                len,
                max: self.max_frame_bytes,
            });
        }
        let mut sample =
            self.publisher
                .loan_slice_uninit(len)
                .map_err(|e| MessagesError::Loan {
                    service: FRAMES,
                    detail: format!("{e:?}"),
                })?;
        *sample.user_header_mut() = header;
        // SAFETY: the slice lies in a shared-memory mapping, whose bytes are always
        // initialised (zero pages from the kernel, or an earlier frame), and every bit
        // pattern is a valid u8. Skipping the zero-fill saves a pass over the frame.
        let sample = unsafe { sample.assume_init() };
        Ok(FrameLoan {
            sample,
            notifier: &self.notifier,
        })
    }

    pub fn max_frame_bytes(&self) -> usize {
        self.max_frame_bytes
    }
}

impl Debug for FrameLoan<'_> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("FrameLoan")
            .field("header", self.header())
            .field("len", &self.pixels().len())
            .finish()
    }
}

impl FrameLoan<'_> {
    pub fn header(&self) -> &FrameHeader {
        self.sample.user_header()
    }

    /// The header; keep `width`, `height`, `stride` as loaned (the length is fixed).
    pub fn header_mut(&mut self) -> &mut FrameHeader {
        self.sample.user_header_mut()
    }

    /// The pixels, `stride * height` bytes, in shared memory.
    pub fn pixels_mut(&mut self) -> &mut [u8] {
        self.sample.payload_mut()
    }

    pub fn pixels(&self) -> &[u8] {
        self.sample.payload()
    }

    /// Publishes the frame and wakes the receivers.
    pub fn send(self) -> Result<(), MessagesError> {
        self.sample.send().map_err(|e| MessagesError::Send {
            service: FRAMES,
            detail: format!("{e:?}"),
        })?;
        wake(self.notifier, FRAMES)
    }
}

/// A received frame, read in place in shared memory. Subscribers only get shared
/// (`&`) access in iceoryx2 0.10: OpenCV operations that write must write to a
/// scratch buffer, not into the frame.
pub struct Frame {
    sample: Sample<ipc::Service, [u8], FrameHeader>,
}

impl Frame {
    pub fn header(&self) -> &FrameHeader {
        self.sample.user_header()
    }

    /// `stride * height` bytes, checked against the header on receipt.
    pub fn pixels(&self) -> &[u8] {
        self.sample.payload()
    }

    /// Row `y` without the stride padding (`width * bytes per pixel` bytes).
    pub fn row(&self, y: u32) -> &[u8] {
        let h = self.header();
        let bpp = h.format.bytes_per_pixel().unwrap_or(1) as usize;
        let start = y as usize * h.stride as usize;
        &self.pixels()[start..start + h.width as usize * bpp]
    }
}

impl Debug for Frame {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Frame")
            .field("header", self.header())
            .field("len", &self.pixels().len())
            .finish()
    }
}

/// Frame subscriber + listener. Latest frame wins: the queue holds one frame.
#[derive(Debug)]
pub struct FrameReceiver {
    subscriber: Subscriber<ipc::Service, [u8], FrameHeader>,
    listener: Listener<ipc::Service>,
    _events: Events,
    _service: PubSub<[u8], FrameHeader>,
}

impl FrameReceiver {
    pub fn new(node: &Node<ipc::Service>) -> Result<Self, MessagesError> {
        let (service, events) = frames_service(node)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(FRAMES_QOS.buffer)
            .create()
            .map_err(|e| MessagesError::Port {
                service: FRAMES,
                port: "subscriber",
                detail: format!("{e:?}"),
            })?;
        let listener = listener(&events, FRAMES)?;
        Ok(FrameReceiver {
            subscriber,
            listener,
            _events: events,
            _service: service,
        })
    }

    /// The queued frame, if any, without consuming wake-up events. A frame whose
    /// header does not match its payload is consumed and reported as
    /// [`MessagesError::BadFrame`].
    pub fn receive(&self) -> Result<Option<Frame>, MessagesError> {
        let sample = self
            .subscriber
            .receive()
            .map_err(|e| MessagesError::Receive {
                service: FRAMES,
                detail: format!("{e:?}"),
            })?;
        match sample {
            None => Ok(None),
            Some(sample) => {
                sample.user_header().check(sample.payload().len())?;
                Ok(Some(Frame { sample }))
            }
        }
    }

    /// Consumes the pending wake-ups and returns the newest frame, if any.
    pub fn latest(&self) -> Result<Option<Frame>, MessagesError> {
        consume_events(&self.listener, FRAMES)?;
        let mut last = None;
        while let Some(frame) = self.receive()? {
            drop(last.take());
            last = Some(frame);
        }
        Ok(last)
    }

    /// Attaches this receiver to `waitset`: it wakes when a frame is sent.
    pub fn attach<'w, 'a>(
        &'a self,
        waitset: &'w WaitSet<ipc::Service>,
    ) -> Result<WaitSetGuard<'w, 'a, ipc::Service>, MessagesError> {
        waitset
            .attach_notification(self)
            .map_err(|e| MessagesError::WaitSet(format!("attach {FRAMES}: {e:?}")))
    }

    /// Like [`FrameReceiver::attach`], also waking when no frame came for `deadline`.
    pub fn attach_deadline<'w, 'a>(
        &'a self,
        waitset: &'w WaitSet<ipc::Service>,
        deadline: Duration,
    ) -> Result<WaitSetGuard<'w, 'a, ipc::Service>, MessagesError> {
        waitset
            .attach_deadline(self, deadline)
            .map_err(|e| MessagesError::WaitSet(format!("attach {FRAMES}: {e:?}")))
    }
}

impl FileDescriptorBased for FrameReceiver {
    fn file_descriptor(&self) -> &FileDescriptor {
        self.listener.file_descriptor()
    }
}

impl SynchronousMultiplexing for FrameReceiver {}

/// State senders/receivers by role, for readability at call sites.
pub type StateSender = Sender<TrackedState>;
pub type StateReceiver = Receiver<TrackedState>;
pub type CommandSender = Sender<MotorCommand>;
pub type CommandReceiver = Receiver<MotorCommand>;
pub type StatsSender = Sender<LearningStats>;
pub type StatsReceiver = Receiver<LearningStats>;
pub type LinkSender = Sender<LinkStatus>;
pub type LinkReceiver = Receiver<LinkStatus>;
pub type TruthSender = Sender<GroundTruth>;
pub type TruthReceiver = Receiver<GroundTruth>;
pub type MotorReportSender = Sender<MotorReport>;
pub type MotorReportReceiver = Receiver<MotorReport>;

#[cfg(test)]
mod error_tests {
    use super::{FrameError, MessagesError};
    use std::error::Error;

    #[test]
    fn a_bad_frame_is_printed_once_in_a_chain() {
        let e = MessagesError::from(FrameError::UnknownFormat(7));
        assert!(e.source().is_none(), "the message already holds the cause");
        assert_eq!(
            e.to_string().matches("unknown pixel format 7").count(),
            1,
            "{e}"
        );
    }
}
