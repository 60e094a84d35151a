//! The bridge's link to the other host, published by pushq-bridge for the supervisor's
//! status line (ten times a second).

use iceoryx2::prelude::ZeroCopySend;

/// Published on `pushq/link`. Every stamp is this host's `CLOCK_MONOTONIC` (the bridge
/// runs beside its supervisor), so a reader compares them with its own clock.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("pushq::LinkStatus")]
pub struct LinkStatus {
    /// When the bridge wrote this.
    pub published: u64,
    /// When the link last came up or went down (the bridge's start, if never up).
    pub changed: u64,
    /// When the last message from the other host was published here (0 = never).
    pub last_received: u64,
    /// Messages from the other host published here since the bridge started.
    pub received: u64,
    /// Messages put on the link since the bridge started.
    pub sent: u64,
    /// Times the link came up.
    pub links_up: u64,
    /// Incoming messages dropped and commands refused as stale, since the start.
    pub dropped: u64,
    /// 1 = a peer is linked, 0 = none.
    pub up: u8,
    /// Zero; makes the padding explicit for foreign clients.
    pub reserved: [u8; 7],
}

impl LinkStatus {
    pub fn is_up(&self) -> bool {
        self.up != 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{offset_of, size_of};

    #[test]
    fn layout_matches_docs() {
        assert_eq!(offset_of!(LinkStatus, published), 0);
        assert_eq!(offset_of!(LinkStatus, changed), 8);
        assert_eq!(offset_of!(LinkStatus, last_received), 16);
        assert_eq!(offset_of!(LinkStatus, received), 24);
        assert_eq!(offset_of!(LinkStatus, sent), 32);
        assert_eq!(offset_of!(LinkStatus, links_up), 40);
        assert_eq!(offset_of!(LinkStatus, dropped), 48);
        assert_eq!(offset_of!(LinkStatus, up), 56);
        assert_eq!(size_of::<LinkStatus>(), 64);
    }
}
