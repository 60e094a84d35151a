//! pushq's per-stage latency profiler. Every message carries its frame's stamp trail
//! ([`pushq_messages::Timestamps`]); this crate cuts it into transit, compute and
//! end-to-end [`Stage`]s, joins states and motor reports (each carrying its command's
//! trail) into one chain per frame ([`Collector`]; a restarted frame source starts a new
//! epoch of frame seqs), keeps an HDR histogram per stage, counts losses from sequence
//! gaps and the motor's verified [`Stops`], and writes `summary.json`, `samples.csv` and
//! `latency.png` ([`profile`]).

mod collect;
mod histogram;
mod monitor;
pub mod plot;
mod report;
mod stage;
pub mod table;

pub use collect::{
    CHAIN_TIMEOUT, ChainRow, Collector, PipelineDrops, ProfilerMissed, Reached, Received,
    StopFigures, Stops,
};
pub use histogram::{Percentiles, StageHistogram};
pub use monitor::{
    Outputs, PIPELINE_WAIT, PLOT_FILE, PROFILER_NODE, ProfileError, ProfileOptions, SAMPLES_FILE,
    SUMMARY_FILE, Stop, TableOutput, profile,
};
pub use report::{
    CsvWriter, ReportError, SUMMARY_VERSION, StageSamples, StageSummary, Summary, csv_header,
    csv_line, read_csv,
};
pub use stage::{Stage, StageKind, Stamp};
