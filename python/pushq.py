"""pushq's messages for Python: ctypes classes of every layout in docs/messages.md, the
services' exact QoS, and a zero-copy numpy view of a camera frame.

Needs the PyPI package ``iceoryx2`` of the same version as the Rust side (0.10.0);
``numpy`` only for :func:`frame_array`. Copy this file next to your script or put its
folder on ``sys.path``.

Hazards of reading in place (what :func:`frame_array` returns is shared memory):

* **Read-only.** A subscriber's mapping of the publisher's memory is read-only: the array
  is marked non-writeable, and writing through another route crashes the process. Copy
  (``arr.copy()``) to change pixels.
* **ExceedsMaxBorrows.** A subscriber may hold at most 2 samples of a service at once
  (``subscriber_max_borrowed_samples``); ``receive()`` fails with
  ``ReceiveError.ExceedsMaxBorrows`` while 2 are held. Call ``sample.delete()`` on each
  sample you are done with instead of keeping them (or their arrays) in a list.
* **Dangling views.** After ``sample.delete()`` (or once the sample object is garbage
  collected) the array points at memory the publisher reuses for later frames: it shows
  other pixels or, once unmapped, crashes. Keep the sample alive as long as the array,
  and copy what must outlive it.
"""

import ctypes

import iceoryx2 as iox2

MAX_BALLS = 64

# Action bytes of MotorCommand.action (y grows downwards, so N is -y).
ACTIONS = {0: "E", 1: "NE", 2: "N", 3: "NW", 4: "W", 5: "SW", 6: "S", 7: "SE", 255: "STOP"}


class Timestamps(ctypes.Structure):
    _fields_ = [(n, ctypes.c_uint64) for n in (
        "captured", "tracker_received", "tracker_published", "learner_received",
        "learner_published", "motor_received", "serial_written", "acknowledged")]

    @staticmethod
    def type_name():
        return "pushq::Timestamps"


class FrameHeader(ctypes.Structure):
    _fields_ = [("seq", ctypes.c_uint64), ("stamps", Timestamps),
                ("width", ctypes.c_uint32), ("height", ctypes.c_uint32),
                ("stride", ctypes.c_uint32), ("format", ctypes.c_uint32)]
    GREY8 = 1
    BGR8 = 2

    @staticmethod
    def type_name():
        return "pushq::FrameHeader"


class TrackedPoint(ctypes.Structure):
    _fields_ = [("px", ctypes.c_double * 2), ("mm", ctypes.c_double * 2)]

    @staticmethod
    def type_name():
        return "pushq::TrackedPoint"


class TrackedBall(ctypes.Structure):
    _fields_ = [("id", ctypes.c_uint32), ("flags", ctypes.c_uint32),
                ("px", ctypes.c_double * 2), ("mm", ctypes.c_double * 2)]

    @staticmethod
    def type_name():
        return "pushq::TrackedBall"


class TrackedState(ctypes.Structure):
    _fields_ = [("frame_seq", ctypes.c_uint64), ("stamps", Timestamps),
                ("flags", ctypes.c_uint32), ("ball_count", ctypes.c_uint32),
                ("tool", TrackedPoint), ("balls", TrackedBall * MAX_BALLS)]
    TOOL_FOUND = 1 << 0
    BALLS_MERGED = 1 << 1
    BALL_LOST = 1 << 2

    @staticmethod
    def type_name():
        return "pushq::TrackedState"


class MotorCommand(ctypes.Structure):
    _fields_ = [("frame_seq", ctypes.c_uint64), ("command_seq", ctypes.c_uint64),
                ("stamps", Timestamps), ("action", ctypes.c_uint8),
                ("reserved", ctypes.c_uint8 * 7)]

    @staticmethod
    def type_name():
        return "pushq::MotorCommand"


class MotorReport(ctypes.Structure):
    _fields_ = [("frame_seq", ctypes.c_uint64), ("command_seq", ctypes.c_uint64),
                ("stamps", Timestamps),
                ("position_x_mm", ctypes.c_double), ("position_y_mm", ctypes.c_double),
                ("outcome", ctypes.c_uint8), ("stop_escalation", ctypes.c_uint8),
                ("action", ctypes.c_uint8), ("reserved", ctypes.c_uint8),
                ("code", ctypes.c_uint32),
                ("stop_distance_mm", ctypes.c_double), ("stop_ns", ctypes.c_uint64)]
    OUTCOMES = ("Moved", "Stopped", "DryRun", "Rejected", "Alarm", "Skipped", "Completed")

    @staticmethod
    def type_name():
        return "pushq::MotorReport"


class LearningStats(ctypes.Structure):
    _fields_ = [("steps", ctypes.c_uint64), ("avg_reward", ctypes.c_double),
                ("window", ctypes.c_uint64), ("epsilon", ctypes.c_double),
                ("last_checkpoint_step", ctypes.c_uint64),
                ("last_checkpoint_ns", ctypes.c_uint64),
                ("frozen", ctypes.c_uint8), ("reserved", ctypes.c_uint8 * 7),
                ("not_executed", ctypes.c_uint64), ("unanswered", ctypes.c_uint64)]

    @staticmethod
    def type_name():
        return "pushq::LearningStats"


class GroundTruth(ctypes.Structure):
    _fields_ = [("frame_seq", ctypes.c_uint64), ("stamps", Timestamps),
                ("replaced", ctypes.c_uint64),
                ("magnet_mm", ctypes.c_double * 2), ("tool_mm", ctypes.c_double * 2),
                ("tool_px", ctypes.c_double * 2),
                ("ball_count", ctypes.c_uint32), ("reserved", ctypes.c_uint32),
                ("balls_mm", (ctypes.c_double * 2) * MAX_BALLS),
                ("balls_px", (ctypes.c_double * 2) * MAX_BALLS)]

    @staticmethod
    def type_name():
        return "pushq::GroundTruth"


class LinkStatus(ctypes.Structure):
    """pushq-bridge's link to the other host (stamps: this host's CLOCK_MONOTONIC)."""
    _fields_ = [("published", ctypes.c_uint64), ("changed", ctypes.c_uint64),
                ("last_received", ctypes.c_uint64), ("received", ctypes.c_uint64),
                ("sent", ctypes.c_uint64), ("links_up", ctypes.c_uint64),
                ("dropped", ctypes.c_uint64),
                ("up", ctypes.c_uint8), ("reserved", ctypes.c_uint8 * 7)]

    @staticmethod
    def type_name():
        return "pushq::LinkStatus"


SIZES = {Timestamps: 64, FrameHeader: 88, TrackedPoint: 32, TrackedBall: 40,
         TrackedState: 2672, MotorCommand: 88, MotorReport: 120, LearningStats: 72,
         GroundTruth: 2184, LinkStatus: 64}
for _cls, _size in SIZES.items():
    assert ctypes.sizeof(_cls) == _size, (_cls.__name__, ctypes.sizeof(_cls), _size)

# Service name -> (payload, user header, max_publishers, max_subscribers,
# subscriber_max_buffer_size, subscriber_max_borrowed_samples, history_size,
# enable_safe_overflow): docs/messages.md's table. open_or_create must ask for exactly
# these, since this client may be the one that creates the service.
SERVICES = {
    "pushq/frames": (iox2.Slice[ctypes.c_uint8], FrameHeader, 1, 8, 1, 2, 0, True),
    "pushq/state": (TrackedState, None, 1, 8, 16, 2, 0, True),
    "pushq/command": (MotorCommand, None, 2, 8, 16, 2, 0, False),
    "pushq/stats": (LearningStats, None, 1, 8, 4, 2, 1, True),
    "pushq/truth": (GroundTruth, None, 1, 8, 4, 2, 0, True),
    "pushq/motor": (MotorReport, None, 1, 8, 64, 2, 0, True),
    "pushq/link": (LinkStatus, None, 1, 8, 4, 2, 1, True),
}


def node(domain):
    """A node in pushq domain ``domain``: iceoryx2's default config with the prefix
    ``pushq.<domain>.``, as every pushq process builds it."""
    config = iox2.config.default()
    config.global_cfg.prefix = iox2.FileName.new(f"pushq.{domain}.")
    return iox2.NodeBuilder.new().config(config).create(iox2.ServiceType.Ipc)


def service(node, name):
    """Opens (or creates) publish-subscribe service ``name`` with its exact QoS."""
    payload, header, pubs, subs, buf, borrowed, history, overflow = SERVICES[name]
    b = node.service_builder(iox2.ServiceName.new(name)).publish_subscribe(payload)
    if header is not None:
        b = b.user_header(header)
    return (b.max_publishers(pubs).max_subscribers(subs)
            .subscriber_max_buffer_size(buf).subscriber_max_borrowed_samples(borrowed)
            .history_size(history).enable_safe_overflow(overflow)
            .open_or_create())


def listener(node, name):
    """A listener on the event companion of ``name``: sleep on it instead of polling."""
    events = node.service_builder(iox2.ServiceName.new(name)).event().open_or_create()
    return events.listener_builder().create()


def frame_array(sample):
    """The pixels of a ``pushq/frames`` sample as a read-only ``(height, width)`` uint8
    numpy array over the shared memory, without a copy. See the module's hazards: it
    is valid only while ``sample`` is alive and not deleted."""
    import numpy as np

    h = sample.user_header().contents
    if h.format != FrameHeader.GREY8:
        raise ValueError(f"pushq/frames: pixel format {h.format}, expected 1 (Grey8)")
    payload = sample.payload()
    if payload.len() != h.stride * h.height:
        raise ValueError(f"pushq/frames: {payload.len()} bytes, expected "
                         f"{h.stride} x {h.height}")
    raw = (ctypes.c_uint8 * payload.len()).from_address(payload.as_ptr())
    arr = np.frombuffer(raw, dtype=np.uint8).reshape(h.height, h.stride)[:, :h.width]
    arr.flags.writeable = False
    return arr
