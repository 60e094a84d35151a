//! Two hosts on one machine for the bridge's tests and bench: two network namespaces joined
//! by a veth pair, or by a delay line that holds each packet as `tc netem delay D J` would
//! (this VM's kernel has neither sch_netem nor sch_fq, so no qdisc can delay a packet).
//! Needs root; a namespace that cannot be made fails the caller with one message.

use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::{Supervised, bin};

/// The rig host's address on the link between the namespaces.
pub const RIG_IP: &str = "10.77.0.1";
/// The learner host's address.
pub const LEARNER_IP: &str = "10.77.0.2";

/// The rig's bridge listens here, inside the rig's namespace.
pub fn rig_endpoint() -> String {
    format!("tcp/{RIG_IP}:7447")
}

/// A launch file's `[bridge]` table for rig `r1` over [`rig_endpoint`] (plain TCP off
/// loopback, so `insecure = true`), `out` and `inc` its services, `way` `listen` (the
/// rig's) or `connect` (the learner host's, ready once it publishes `pushq/state`), and
/// the `[[process]]` of pushq-bridge the supervisor hands it to, with `extra` arguments.
pub fn bridge_process(out: &str, inc: &str, way: &str, extra: &[&str]) -> String {
    let list = |v: &str| {
        let items: Vec<String> = v.split(',').map(|s| format!("{s:?}")).collect();
        format!("[{}]", items.join(", "))
    };
    let ready: &[&str] = if way == "connect" {
        &["pushq/state"]
    } else {
        &[]
    };
    format!(
        "\n[bridge]\nrig = \"r1\"\nout = {}\nin = {}\n{way} = [{:?}]\ninsecure = true\n{}",
        list(out),
        list(inc),
        rig_endpoint(),
        crate::launch_process("bridge", "pushq-bridge", extra, ready)
    )
}

/// Runs `ip ARGS`, failing with its stderr.
pub fn ip(args: &[&str]) {
    let out = Command::new("ip")
        .args(args)
        .output()
        .expect("run ip (iproute2, launch/deps.sh installs it)");
    assert!(
        out.status.success(),
        "ip {}: {}{}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr),
        if args.first() == Some(&"netns") {
            " (network namespaces need root: the bridge tests run as root)"
        } else {
            ""
        }
    );
}

/// A rig host and a learner host: two network namespaces, removed on drop.
pub struct Hosts {
    pub rig: String,
    pub learner: String,
    /// The rig's end of the link.
    rig_dev: String,
    delay: Option<DelayLine>,
}

impl Hosts {
    fn namespaces(tag: &str) -> Hosts {
        let id = std::process::id();
        let h = Hosts {
            rig: format!("pq-rig-{tag}{id}"),
            learner: format!("pq-lrn-{tag}{id}"),
            rig_dev: format!("pqr{tag}{id}"),
            delay: None,
        };
        ip(&["netns", "add", &h.rig]);
        ip(&["netns", "add", &h.learner]);
        for ns in [&h.rig, &h.learner] {
            ip(&["-n", ns, "link", "set", "lo", "up"]);
        }
        h
    }

    /// Joined by a veth pair, `RIG_IP` / `LEARNER_IP` on a /24.
    pub fn veth() -> Hosts {
        let h = Hosts::namespaces("");
        let lrn_dev = format!("pql{}", std::process::id());
        ip(&[
            "link", "add", &h.rig_dev, "type", "veth", "peer", "name", &lrn_dev,
        ]);
        ip(&["link", "set", &h.rig_dev, "netns", &h.rig]);
        ip(&["link", "set", &lrn_dev, "netns", &h.learner]);
        for (ns, dev, addr) in [
            (&h.rig, &h.rig_dev, RIG_IP),
            (&h.learner, &lrn_dev, LEARNER_IP),
        ] {
            ip(&["-n", ns, "addr", "add", &format!("{addr}/24"), "dev", dev]);
            ip(&["-n", ns, "link", "set", dev, "up"]);
        }
        h
    }

    /// Joined by a TUN device in each namespace (point to point, `RIG_IP` <-> `LEARNER_IP`)
    /// and a [`DelayLine`] between them, with no delay until [`Hosts::set_delay`].
    pub fn delayed() -> Hosts {
        let mut h = Hosts::namespaces("d");
        let lrn_dev = format!("pqld{}", std::process::id());
        let rig_tun = open_tun(&h.rig, &h.rig_dev);
        let lrn_tun = open_tun(&h.learner, &lrn_dev);
        for (ns, dev, addr, peer) in [
            (&h.rig, &h.rig_dev, RIG_IP, LEARNER_IP),
            (&h.learner, &lrn_dev, LEARNER_IP, RIG_IP),
        ] {
            ip(&["-n", ns, "addr", "add", addr, "peer", peer, "dev", dev]);
            ip(&["-n", ns, "link", "set", dev, "up"]);
        }
        h.delay = Some(DelayLine::start(rig_tun, lrn_tun));
        h
    }

    /// Sets the rig's end of the link up or down (`ip link set`).
    pub fn rig_link(&self, up: bool) {
        let state = if up { "up" } else { "down" };
        ip(&["-n", &self.rig, "link", "set", &self.rig_dev, state]);
    }

    /// Every packet, both ways, is held `delay` ± `jitter` (uniform), in order. Only for
    /// [`Hosts::delayed`].
    pub fn set_delay(&self, delay: Duration, jitter: Duration) {
        let line = self
            .delay
            .as_ref()
            .expect("set_delay needs Hosts::delayed()");
        assert!(jitter <= delay, "jitter {jitter:?} > delay {delay:?}");
        line.delay_us
            .store(delay.as_micros() as u64, Ordering::Relaxed);
        line.jitter_us
            .store(jitter.as_micros() as u64, Ordering::Relaxed);
    }

    /// Packets the delay line carried (both ways).
    pub fn packets_delayed(&self) -> u64 {
        self.delay
            .as_ref()
            .map_or(0, |d| d.packets.load(Ordering::Relaxed))
    }

    /// `pushq-supervisor` on host `ns` with the launch file `DIR/NAME.toml` of domain
    /// `domain`, a status line a second and `processes` (from [`crate::launch_process`]);
    /// its output (info level) to `DIR/NAME.log`.
    pub fn supervise(
        ns: &str,
        dir: &Path,
        name: &str,
        domain: &str,
        processes: &str,
    ) -> Supervised {
        let file = dir.join(format!("{name}.toml"));
        std::fs::write(
            &file,
            format!("domain = \"{domain}\"\nstatus_interval_s = 1.0\n{processes}"),
        )
        .expect("write the launch file");
        let log = dir.join(format!("{name}.log"));
        let out = std::fs::File::create(&log).expect("create the log file");
        let child = Hosts::exec(ns, bin("pushq-supervisor"))
            .arg(&file)
            .env("RUST_LOG", "info")
            .stdin(std::process::Stdio::null())
            .stdout(out.try_clone().expect("clone the log file"))
            .stderr(out)
            .spawn()
            .expect("start ip netns exec pushq-supervisor");
        Supervised::new(child, domain, log)
    }

    /// `ip netns exec NS program`: `program` run on host `ns` (`ip` execs it: the child's
    /// pid is the program's).
    pub fn exec(ns: &str, program: impl AsRef<std::ffi::OsStr>) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", ns]).arg(program);
        c
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        drop(self.delay.take());
        // Deleting a namespace deletes its end of the link with it.
        for ns in [&self.rig, &self.learner] {
            let _ = Command::new("ip").args(["netns", "del", ns]).output();
        }
    }
}

/// `struct ifreq` as TUNSETIFF reads it: the name, the flags, the rest of the union.
#[repr(C)]
struct IfReq {
    name: [u8; libc::IFNAMSIZ],
    flags: libc::c_short,
    _rest: [u8; 22],
}

const TUNSETIFF: libc::c_ulong = 0x4004_54ca;

/// Creates TUN device `dev` (IP packets, no extra header) in namespace `ns`: a thread of
/// its own enters the namespace (setns is per thread), opens /dev/net/tun there and ends;
/// the device lives as long as the returned descriptor.
fn open_tun(ns: &str, dev: &str) -> OwnedFd {
    let (ns, dev) = (ns.to_string(), dev.to_string());
    std::thread::spawn(move || {
        let path = PathBuf::from("/run/netns").join(&ns);
        let nsfile = std::fs::File::open(&path)
            .unwrap_or_else(|e| panic!("{}: {e} (ip netns add made it)", path.display()));
        // SAFETY: setns on this thread with a namespace descriptor we hold open.
        let rc = unsafe { libc::setns(nsfile.as_raw_fd(), libc::CLONE_NEWNET) };
        assert_eq!(
            rc,
            0,
            "setns {ns}: {} (needs root)",
            std::io::Error::last_os_error()
        );
        // SAFETY: open(2) with a NUL-terminated path.
        let fd = unsafe { libc::open(c"/dev/net/tun".as_ptr(), libc::O_RDWR | libc::O_CLOEXEC) };
        assert!(fd >= 0, "/dev/net/tun: {}", std::io::Error::last_os_error());
        // SAFETY: fd was just opened and is owned by nothing else.
        let fd = unsafe { OwnedFd::from_raw_fd(fd) };
        let mut req = IfReq {
            name: [0; libc::IFNAMSIZ],
            flags: (libc::IFF_TUN | libc::IFF_NO_PI) as libc::c_short,
            _rest: [0; 22],
        };
        assert!(dev.len() < libc::IFNAMSIZ, "device name {dev} too long");
        req.name[..dev.len()].copy_from_slice(dev.as_bytes());
        // SAFETY: TUNSETIFF reads and writes one struct ifreq, which `req` is.
        let rc = unsafe { libc::ioctl(fd.as_raw_fd(), TUNSETIFF, &mut req) };
        assert_eq!(
            rc,
            0,
            "TUNSETIFF {dev}: {}",
            std::io::Error::last_os_error()
        );
        fd
    })
    .join()
    .expect("open the TUN device")
}

/// Carries the IP packets between two TUN devices, holding each `delay ± jitter` (uniform,
/// as netem draws it without a distribution table) but never reordering them: a packet
/// leaves no earlier than the one before it (netem with jitter reorders, which a lab
/// network does not). One reader and one writer thread per direction.
struct DelayLine {
    delay_us: Arc<AtomicU64>,
    jitter_us: Arc<AtomicU64>,
    packets: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl DelayLine {
    fn start(a: OwnedFd, b: OwnedFd) -> DelayLine {
        let (a, b) = (Arc::new(a), Arc::new(b));
        let mut line = DelayLine {
            delay_us: Arc::new(AtomicU64::new(0)),
            jitter_us: Arc::new(AtomicU64::new(0)),
            packets: Arc::new(AtomicU64::new(0)),
            stop: Arc::new(AtomicBool::new(false)),
            threads: Vec::new(),
        };
        for (from, to) in [(a.clone(), b.clone()), (b, a)] {
            let (tx, rx) = mpsc::channel::<(Instant, Vec<u8>)>();
            let (delay, jitter, stop) = (
                line.delay_us.clone(),
                line.jitter_us.clone(),
                line.stop.clone(),
            );
            line.threads.push(std::thread::spawn(move || {
                let mut rng = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(1, |t| t.as_nanos() as u64 | 1);
                let mut last_due = Instant::now();
                let mut buf = vec![0u8; 65_536];
                while !stop.load(Ordering::Relaxed) {
                    let Some(n) = read_packet(&from, &mut buf) else {
                        continue;
                    };
                    let (d, j) = (
                        delay.load(Ordering::Relaxed),
                        jitter.load(Ordering::Relaxed),
                    );
                    // xorshift64: any spread will do, the draw needs no quality.
                    rng ^= rng << 13;
                    rng ^= rng >> 7;
                    rng ^= rng << 17;
                    let held = if j == 0 { d } else { d - j + rng % (2 * j + 1) };
                    let due = (Instant::now() + Duration::from_micros(held)).max(last_due);
                    last_due = due;
                    if tx.send((due, buf[..n].to_vec())).is_err() {
                        return;
                    }
                }
            }));
            let packets = line.packets.clone();
            line.threads.push(std::thread::spawn(move || {
                while let Ok((due, packet)) = rx.recv() {
                    let now = Instant::now();
                    if due > now {
                        std::thread::sleep(due - now);
                    }
                    // SAFETY: write(2) of an initialised buffer to a descriptor we own.
                    unsafe {
                        libc::write(to.as_raw_fd(), packet.as_ptr().cast(), packet.len());
                    }
                    packets.fetch_add(1, Ordering::Relaxed);
                }
            }));
        }
        line
    }
}

/// One packet from a TUN device into `buf`, or None after 50 ms without one (so that the
/// reader sees its stop flag) or on an error (the device going down).
fn read_packet(fd: &OwnedFd, buf: &mut [u8]) -> Option<usize> {
    let mut pfd = libc::pollfd {
        fd: fd.as_raw_fd(),
        events: libc::POLLIN,
        revents: 0,
    };
    // SAFETY: poll(2) on one pollfd we own.
    let ready = unsafe { libc::poll(&mut pfd, 1, 50) };
    if ready <= 0 || pfd.revents & libc::POLLIN == 0 {
        if ready > 0 {
            // An error condition on the device: do not spin on it.
            std::thread::sleep(Duration::from_millis(50));
        }
        return None;
    }
    // SAFETY: read(2) into a buffer of buf.len() writable bytes.
    let n = unsafe { libc::read(fd.as_raw_fd(), buf.as_mut_ptr().cast(), buf.len()) };
    (n > 0).then_some(n as usize)
}

impl Drop for DelayLine {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        // The readers end on the flag, and with them their channels and the writers.
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}
