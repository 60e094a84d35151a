//! pushq's process supervision: the launch-file model (`file`, its `[bridge]` table in
//! `bridge`), one supervised child
//! (`child`), the ordered pipeline with readiness and restarts (`pipeline`), the wake-ups of
//! the supervisor's one loop (`signals`), its iceoryx2 domain (`domain`) and status line (`status`).

pub mod bridge;
pub mod child;
pub mod domain;
pub mod file;
pub mod pipeline;
pub mod signals;
pub mod status;

pub use bridge::{BridgeRule, BridgeTable, Service};
pub use child::{Decision, ExitReport, LogSink, SpawnError, Stream, SupervisedChild, print_sink};
pub use domain::{
    DomainEntry, NodeEntry, Removed, ServiceEntry, Stale, clean_stale_domains, finish_domain,
    list_domains,
};
pub use file::{
    BRIDGE_PROGRAM, DomainChoice, LaunchFile, LaunchFileError, Location, ProcessSpec,
    ProgramLookup, RestartPolicy,
};
pub use pipeline::{
    DOMAIN_ENV, DomainHooks, Ended, NoDomain, Pipeline, SUPERVISOR_ENV, StartError, StopReport,
};
pub use signals::{SAME_REQUEST, SignalWaiter, Termination, Wake};
pub use status::{DownProcess, Link, SUPERVISOR_NODE, Status, StatusMonitor, StatusWindow};
