//! pushq's process supervision: the launch-file model (`file`), one supervised child
//! (`child`), the ordered pipeline with readiness and restarts (`pipeline`) and the
//! signal-driven wake-ups of the supervisor's one loop (`signals`).

pub mod child;
pub mod file;
pub mod pipeline;
pub mod signals;

pub use child::{Decision, ExitReport, LogSink, SpawnError, Stream, SupervisedChild, print_sink};
pub use file::{
    DomainChoice, LaunchFile, LaunchFileError, Location, ProcessSpec, ProgramLookup, RestartPolicy,
};
pub use pipeline::{DOMAIN_ENV, DomainHooks, Ended, NoDomain, Pipeline, StartError, StopReport};
pub use signals::{SignalWaiter, Termination, Wake};
