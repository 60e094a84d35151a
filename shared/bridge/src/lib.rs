//! The bridge between hosts: chosen pushq services mirrored between the local iceoryx2
//! domain and Zenoh key expressions `pushq/<rig>/<service>`, their payloads the exact
//! byte layouts of docs/messages.md. `processes/bridge` (pushq-bridge) is its command line.

mod config;
mod refusals;
mod run;
mod wire;

pub use config::{BridgeConfig, ConfigError, DEFAULT_LISTEN, Service, TlsFiles, UserPassword};
pub use refusals::{Refusals, init_logging};
pub use run::{BridgeError, Summary, run};
pub use wire::{Wire, WrongSize};
