//! The one clock every pushq timestamp is taken from: CLOCK_MONOTONIC in nanoseconds.
//! All processes of a host share it, so stamps taken in different processes subtract.

/// Nanoseconds of `CLOCK_MONOTONIC` (time since boot, not counting suspend, never jumps).
///
/// `std::time::Instant` uses the same clock on Linux but hides its value; pushq needs
/// the raw number to put it into shared memory and compare it across processes (and
/// with Python's `time.monotonic_ns()` or C++'s `std::chrono::steady_clock`, which
/// read the same clock on Linux).
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    debug_assert_eq!(rc, 0, "clock_gettime(CLOCK_MONOTONIC) cannot fail on Linux");
    // tv_sec and tv_nsec are non-negative for CLOCK_MONOTONIC.
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_never_goes_back_and_tracks_instant() {
        let a = monotonic_ns();
        let start = std::time::Instant::now();
        std::thread::sleep(std::time::Duration::from_millis(2));
        let b = monotonic_ns();
        let elapsed = start.elapsed().as_nanos() as u64;
        assert!(b > a);
        // Same clock as Instant: the difference covers at least the sleep.
        assert!(b - a >= 2_000_000);
        assert!(b - a + 1_000_000 >= elapsed);
    }
}
