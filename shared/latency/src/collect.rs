//! Joins states and motor reports into one chain per frame (by `frame_seq`): a report
//! carries its command's whole stamp trail, so it closes the loop on its own. Records each
//! stage once per chain as soon as its two stamps are known, and counts what went missing.

use std::collections::{BTreeMap, HashSet, VecDeque};
use std::time::Duration;

use pushq_messages::{MotorOutcome, MotorReport, Timestamps, TrackedState};

use crate::histogram::StageHistogram;
use crate::stage::{Stage, Stamp};

/// A chain with nothing new for this long is closed (no message of it can still come:
/// the next stage answers within milliseconds or not at all).
pub const CHAIN_TIMEOUT: Duration = Duration::from_secs(2);
/// Open chains kept at most; beyond that the oldest frames are closed early.
const MAX_OPEN: usize = 8192;
/// Closed frames remembered, so that a straggler for one of them is not a new frame.
const REMEMBER_CLOSED: usize = 8192;

/// How far a frame's chain got, as far as the profiler can see it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Reached {
    /// A state (tracker output) is its newest message: no report came for it.
    State,
    /// The motor reported its command.
    Motor,
}

impl Reached {
    pub fn name(self) -> &'static str {
        match self {
            Reached::State => "state",
            Reached::Motor => "motor",
        }
    }
}

/// One frame's closed chain: the union of the stamps its messages carried. A CSV row.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChainRow {
    pub frame_seq: u64,
    pub reached: Reached,
    /// Of the command answering the frame, once reported.
    pub command_seq: Option<u64>,
    /// `MotorReport::outcome` byte, once reported.
    pub outcome: Option<u8>,
    pub stamps: Timestamps,
}

impl ChainRow {
    pub fn span(&self, stage: Stage) -> Option<Duration> {
        stage.span(&self.stamps)
    }
}

/// Messages as they arrived at the profiler (`pushq/state` and `pushq/motor`; the
/// profiler does not subscribe to `pushq/command`, whose sends to a full queue fail).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Received {
    pub states: u64,
    /// Every report, watchdog stops included.
    pub motor_reports: u64,
    /// Reports of pushq-motor's watchdog (`Stopped`, or a refused stop, with no
    /// `motor_received`): they repeat the last command's seqs, so they are neither
    /// chained nor seq-counted.
    pub watchdog_stops: u64,
    /// States and reports without a `captured` stamp (e.g. the report of the learner's
    /// STOP on exit, of a manual driver's commands): counted for the seq gaps, not chained.
    pub unstamped: u64,
    /// A second state for a frame that already had one (a second publisher).
    pub duplicates: u64,
    /// Messages for a frame whose chain had already been closed, or from before the
    /// frame source last restarted.
    pub late: u64,
    /// Times the frame source started numbering again (a restarted sim or capture): each
    /// starts a new epoch of frame seqs.
    pub source_restarts: u64,
}

/// Losses in the pipeline, from sequence gaps. The two after the tracker need motor
/// reports: in a pipeline without any (sim `--no-motor-report` and no pushq-motor) they
/// are `None` (JSON `null`) and only the tracker-side stages are measured.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct PipelineDrops {
    /// Frame seqs between the first and the newest frame seen that no message ever
    /// mentioned: frames the tracker skipped (latest frame wins), assuming the frame
    /// source numbers its frames without gaps.
    pub tracker_dropped_frames: u64,
    /// Closed chains with a state but no motor report: states the learner skipped
    /// (latest state wins). A frame whose command or report was lost on the way counts
    /// here too, as well as in `commands_lost_before_motor`.
    pub learner_skipped_states: Option<u64>,
    /// `command_seq` gaps between consecutive motor reports: commands that never
    /// reached the motor, or whose report this profiler's 64-deep queue lost.
    pub commands_lost_before_motor: Option<u64>,
}

/// What the profiler itself failed to receive; not losses of the pipeline.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct ProfilerMissed {
    /// States not received although the frame's report shows the tracker published them
    /// (the state queue overflowed while the profiler was not scheduled). States missed
    /// for frames the learner skipped cannot be told apart and count as tracker drops.
    pub states: u64,
}

#[derive(Clone, Copy, Debug)]
struct Chain {
    stamps: Timestamps,
    /// Bit `i`: stage `Stage::ALL[i]` has been recorded for this chain.
    recorded: u16,
    has_state: bool,
    command_seq: Option<u64>,
    outcome: Option<u8>,
    updated_ns: u64,
}

impl Chain {
    fn new(now_ns: u64) -> Chain {
        Chain {
            stamps: Timestamps::NONE,
            recorded: 0,
            has_state: false,
            command_seq: None,
            outcome: None,
            updated_ns: now_ns,
        }
    }

    fn reached(&self) -> Reached {
        if self.outcome.is_some() {
            Reached::Motor
        } else {
            Reached::State
        }
    }
}

/// Counts of a sequence: how many numbers were skipped between consecutive ones.
#[derive(Clone, Copy, Debug, Default)]
struct SeqGaps {
    last: Option<u64>,
    gaps: u64,
}

impl SeqGaps {
    fn see(&mut self, seq: u64) {
        match self.last {
            Some(last) if seq > last => {
                self.gaps += seq - last - 1;
                self.last = Some(seq);
            }
            // Equal: a repeat; lower: the sender restarted its count.
            Some(last) if seq < last => self.last = Some(seq),
            Some(_) => {}
            None => self.last = Some(seq),
        }
    }
}

/// The frame seqs seen in one run of the source (between restarts of its count).
#[derive(Clone, Copy, Debug, Default)]
struct SeqRange {
    min: u64,
    max: u64,
    distinct: u64,
}

impl SeqRange {
    fn missing(&self) -> u64 {
        if self.distinct == 0 {
            0
        } else {
            (self.max - self.min + 1).saturating_sub(self.distinct)
        }
    }
}

/// Stops kept one by one in the summary; beyond, only the counts and extremes grow.
const STOPS_LISTED: usize = 1000;

/// One verified stop as a motor report gave it (`stop_escalation` ≠ 0).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct StopFigures {
    pub frame_seq: u64,
    pub command_seq: u64,
    /// The watchdog's (no command asked for it) or a commanded STOP.
    pub watchdog: bool,
    /// `jog_cancel`, `feed_hold`, `soft_reset` (or `invalid_N`).
    pub escalation: String,
    /// Path travelled after the stop was asked for (`None`: not measured).
    pub distance_mm: Option<f64>,
    /// From the stop request to the stage seen at rest.
    pub time_ms: f64,
    /// The alarm the controller is left in (3 after a soft reset while moving), else 0.
    pub alarm: u32,
}

/// The verified stops of the run: how often each escalation was needed, the longest
/// distance and time, and the stops themselves (the first [`STOPS_LISTED`]).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Stops {
    pub count: u64,
    pub jog_cancel: u64,
    pub feed_hold: u64,
    pub soft_reset: u64,
    pub max_distance_mm: Option<f64>,
    pub max_time_ms: Option<f64>,
    pub list: Vec<StopFigures>,
}

impl Stops {
    fn see(&mut self, r: &MotorReport) {
        if r.stop_escalation == 0 || r.outcome() != Some(MotorOutcome::Stopped) {
            return;
        }
        self.count += 1;
        let escalation = match r.stop_escalation {
            1 => {
                self.jog_cancel += 1;
                "jog_cancel".to_string()
            }
            2 => {
                self.feed_hold += 1;
                "feed_hold".to_string()
            }
            3 => {
                self.soft_reset += 1;
                "soft_reset".to_string()
            }
            n => format!("invalid_{n}"),
        };
        let distance_mm = r.stop_distance_mm.is_finite().then_some(r.stop_distance_mm);
        let time_ms = r.stop_ns as f64 / 1e6;
        if let Some(d) = distance_mm {
            self.max_distance_mm = Some(self.max_distance_mm.map_or(d, |m| m.max(d)));
        }
        self.max_time_ms = Some(self.max_time_ms.map_or(time_ms, |m| m.max(time_ms)));
        if self.list.len() < STOPS_LISTED {
            self.list.push(StopFigures {
                frame_seq: r.frame_seq,
                command_seq: r.command_seq,
                watchdog: is_watchdog_stop(r),
                escalation,
                distance_mm,
                time_ms,
                alarm: r.code,
            });
        }
    }
}

/// pushq-motor's watchdog stop: it answers no command, so it has no `motor_received`
/// (a stop commanded by the learner or the sim has), and it repeats the last command's
/// seqs. Its outcome is `Stopped`, or `Rejected` / `Alarm` if the controller refused it.
fn is_watchdog_stop(r: &MotorReport) -> bool {
    r.stamps.motor_received == 0
        && matches!(
            r.outcome(),
            Some(MotorOutcome::Stopped | MotorOutcome::Rejected | MotorOutcome::Alarm)
        )
}

/// The profiler's state: open chains, histograms, counters. Pure: time comes in as
/// CLOCK_MONOTONIC nanoseconds, so it is tested without iceoryx2.
#[derive(Debug)]
pub struct Collector {
    open: BTreeMap<u64, Chain>,
    closed: HashSet<u64>,
    closed_order: VecDeque<u64>,
    hists: Vec<StageHistogram>,
    received: Received,
    range: SeqRange,
    /// Frames missing from earlier runs of the source.
    missing_before: u64,
    /// The newest frame of this epoch: (frame seq, captured stamp).
    newest: Option<(u64, u64)>,
    /// Captured stamp of this epoch's first frame: older messages belong to an earlier run.
    epoch_start_ns: u64,
    stops: Stops,
    skipped: u64,
    missed_states: u64,
    reports: SeqGaps,
    rows: Vec<ChainRow>,
    chains: u64,
}

impl Default for Collector {
    fn default() -> Self {
        Collector::new()
    }
}

impl Collector {
    pub fn new() -> Collector {
        Collector {
            open: BTreeMap::new(),
            closed: HashSet::new(),
            closed_order: VecDeque::new(),
            hists: Stage::ALL.iter().map(|_| StageHistogram::new()).collect(),
            received: Received::default(),
            range: SeqRange::default(),
            missing_before: 0,
            newest: None,
            epoch_start_ns: 0,
            stops: Stops::default(),
            skipped: 0,
            missed_states: 0,
            reports: SeqGaps::default(),
            rows: Vec::new(),
            chains: 0,
        }
    }

    pub fn on_state(&mut self, s: &TrackedState, now_ns: u64) {
        self.received.states += 1;
        if s.stamps.captured == 0 {
            self.received.unstamped += 1;
            return;
        }
        if !self.in_epoch(s.frame_seq, s.stamps.captured) {
            return;
        }
        if let Some(chain) = self.chain(s.frame_seq, now_ns) {
            if chain.has_state {
                self.received.duplicates += 1;
                return;
            }
            chain.has_state = true;
            self.merge(s.frame_seq, &s.stamps, now_ns);
        }
    }

    /// A report: the command's trail up to `learner_published` plus the motor stamps;
    /// the last message of its frame's chain, so it closes it.
    pub fn on_report(&mut self, r: &MotorReport, now_ns: u64) {
        // A command's second report (its motion ended) closes no chain of its own.
        if r.is_completion() {
            return;
        }
        self.received.motor_reports += 1;
        self.stops.see(r);
        if is_watchdog_stop(r) {
            self.received.watchdog_stops += 1;
            return;
        }
        self.reports.see(r.command_seq);
        if r.stamps.captured == 0 {
            self.received.unstamped += 1;
            return;
        }
        if !self.in_epoch(r.frame_seq, r.stamps.captured) {
            return;
        }
        if let Some(chain) = self.chain(r.frame_seq, now_ns) {
            chain.command_seq = Some(r.command_seq);
            chain.outcome = Some(r.outcome);
            self.merge(r.frame_seq, &r.stamps, now_ns);
            self.close(r.frame_seq);
        }
    }

    /// Whether any report came (else only the tracker-side stages can be measured).
    pub fn has_reports(&self) -> bool {
        self.received.motor_reports > 0
    }

    /// Closes the chains that saw nothing new for [`CHAIN_TIMEOUT`].
    pub fn expire(&mut self, now_ns: u64) {
        let timeout = CHAIN_TIMEOUT.as_nanos() as u64;
        let stale: Vec<u64> = self
            .open
            .iter()
            .filter(|(_, c)| now_ns.saturating_sub(c.updated_ns) >= timeout)
            .map(|(seq, _)| *seq)
            .collect();
        for seq in stale {
            self.close(seq);
        }
    }

    /// Closes every open chain (at the end of a run).
    pub fn close_all(&mut self) {
        let open: Vec<u64> = self.open.keys().copied().collect();
        for seq in open {
            self.close(seq);
        }
    }

    /// Chains closed since the last call, in closing order (CSV rows).
    pub fn take_rows(&mut self) -> Vec<ChainRow> {
        std::mem::take(&mut self.rows)
    }

    pub fn histogram(&self, stage: Stage) -> &StageHistogram {
        &self.hists[stage.index()]
    }

    pub fn received(&self) -> Received {
        self.received
    }

    /// Chains closed so far.
    pub fn chains(&self) -> u64 {
        self.chains
    }

    /// Chains still open.
    pub fn open_chains(&self) -> usize {
        self.open.len()
    }

    /// Losses so far (skipped states count once their chain is closed).
    pub fn drops(&self) -> PipelineDrops {
        PipelineDrops {
            tracker_dropped_frames: self.missing_before + self.range.missing(),
            learner_skipped_states: self.has_reports().then_some(self.skipped),
            commands_lost_before_motor: self.has_reports().then_some(self.reports.gaps),
        }
    }

    /// The verified stops reported so far.
    pub fn stops(&self) -> &Stops {
        &self.stops
    }

    pub fn missed(&self) -> ProfilerMissed {
        ProfilerMissed {
            states: self.missed_states,
        }
    }

    /// Whether a message of frame `seq` captured at `captured` belongs to the current
    /// epoch of frame seqs, starting a new one when the source restarted. A source numbers
    /// its frames in capture order, so a frame seq not above the newest one with a later
    /// capture stamp is a new run counting from 0 again (a straggler of an older frame
    /// has an older stamp; the same frame, the same stamp). Messages captured before the
    /// current epoch began are late.
    fn in_epoch(&mut self, seq: u64, captured: u64) -> bool {
        if captured < self.epoch_start_ns {
            self.received.late += 1;
            return false;
        }
        match self.newest {
            Some((newest, at)) if seq <= newest && captured > at => {
                tracing::info!(
                    frame_seq = seq,
                    newest,
                    "frame numbering started again (source restarted): a new epoch of frame seqs"
                );
                self.close_all();
                self.missing_before += self.range.missing();
                self.range = SeqRange::default();
                // The old epoch's frame seqs come again: none of them is a straggler now.
                self.closed.clear();
                self.closed_order.clear();
                self.received.source_restarts += 1;
                self.epoch_start_ns = captured;
                self.newest = Some((seq, captured));
            }
            Some((newest, _)) if seq <= newest => {}
            _ => {
                if self.newest.is_none() {
                    self.epoch_start_ns = captured;
                }
                self.newest = Some((seq, captured));
            }
        }
        true
    }

    /// The open chain of `seq`, created if new; `None` for a frame already closed.
    fn chain(&mut self, seq: u64, now_ns: u64) -> Option<&mut Chain> {
        if self.closed.contains(&seq) {
            self.received.late += 1;
            return None;
        }
        if !self.open.contains_key(&seq) {
            if self.open.len() >= MAX_OPEN
                && let Some(oldest) = self.open.keys().next().copied()
            {
                self.close(oldest);
            }
            if self.range.distinct == 0 {
                self.range = SeqRange {
                    min: seq,
                    max: seq,
                    distinct: 0,
                };
            }
            self.range.min = self.range.min.min(seq);
            self.range.max = self.range.max.max(seq);
            self.range.distinct += 1;
            self.open.insert(seq, Chain::new(now_ns));
        }
        self.open.get_mut(&seq)
    }

    /// Adds a message's stamps to its chain and records the stages that became known.
    fn merge(&mut self, seq: u64, stamps: &Timestamps, now_ns: u64) {
        let Some(chain) = self.open.get_mut(&seq) else {
            return;
        };
        for stamp in Stamp::ALL {
            let ns = stamp.get(stamps);
            if ns != 0 && stamp.get(&chain.stamps) == 0 {
                stamp.set(&mut chain.stamps, ns);
            }
        }
        chain.updated_ns = now_ns;
        for stage in Stage::ALL {
            let bit = 1u16 << stage.index();
            if chain.recorded & bit != 0 {
                continue;
            }
            if let Some(span) = stage.span(&chain.stamps) {
                chain.recorded |= bit;
                self.hists[stage.index()].record(span);
            }
        }
    }

    fn close(&mut self, seq: u64) {
        let Some(chain) = self.open.remove(&seq) else {
            return;
        };
        let s = &chain.stamps;
        if chain.has_state && chain.outcome.is_none() {
            self.skipped += 1;
        }
        if !chain.has_state && s.tracker_published != 0 {
            self.missed_states += 1;
        }
        self.rows.push(ChainRow {
            frame_seq: seq,
            reached: chain.reached(),
            command_seq: chain.command_seq,
            outcome: chain.outcome,
            stamps: chain.stamps,
        });
        self.chains += 1;
        self.closed.insert(seq);
        self.closed_order.push_back(seq);
        if self.closed_order.len() > REMEMBER_CLOSED
            && let Some(old) = self.closed_order.pop_front()
        {
            self.closed.remove(&old);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    /// The full trail of frame `seq`: each stage takes 10 µs, the learner `learner_us`.
    fn trail(seq: u64, learner_us: u64) -> Timestamps {
        let t0 = 1_000 * MS + seq * 100 * MS;
        let mut s = Timestamps::NONE;
        let mut t = t0;
        for (i, stamp) in Stamp::ALL.iter().enumerate() {
            if i > 0 {
                t += if i == 4 { learner_us * 1000 } else { 10_000 };
            }
            stamp.set(&mut s, t);
        }
        s
    }

    fn only(s: Timestamps, upto: Stamp) -> Timestamps {
        let mut out = Timestamps::NONE;
        for stamp in Stamp::ALL {
            stamp.set(&mut out, stamp.get(&s));
            if stamp == upto {
                break;
            }
        }
        out
    }

    fn state(seq: u64) -> TrackedState {
        TrackedState::empty(seq, only(trail(seq, 50), Stamp::TrackerPublished))
    }

    fn report(seq: u64, command_seq: u64) -> MotorReport {
        MotorReport::new(seq, command_seq, trail(seq, 50), MotorOutcome::Moved)
    }

    /// pushq-motor's watchdog: the last command's seqs and stamps, no motor stamps.
    fn watchdog(seq: u64, command_seq: u64) -> MotorReport {
        let stamps = only(trail(seq, 50), Stamp::LearnerPublished);
        MotorReport::new(seq, command_seq, stamps, MotorOutcome::Stopped)
    }

    #[test]
    fn a_state_then_its_report_record_every_stage_once_and_close_the_chain() {
        let mut c = Collector::new();
        c.on_state(&state(7), 0);
        assert_eq!(c.histogram(Stage::FramesTransit).count(), 1);
        assert_eq!(c.histogram(Stage::LearnerCompute).count(), 0);
        c.on_report(&report(7, 1), 0);
        for stage in Stage::ALL {
            assert_eq!(c.histogram(stage).count(), 1, "{stage:?}");
        }
        assert_eq!(
            c.histogram(Stage::LearnerCompute).max(),
            Some(Duration::from_micros(50))
        );
        assert_eq!(
            c.histogram(Stage::EndToEndAck).max(),
            Some(Duration::from_micros(6 * 10 + 50))
        );
        let rows = c.take_rows();
        assert_eq!(rows.len(), 1);
        assert_eq!(rows[0].reached, Reached::Motor);
        assert_eq!(rows[0].command_seq, Some(1));
        assert_eq!(rows[0].stamps, trail(7, 50));
        assert_eq!(c.open_chains(), 0);
        assert_eq!(c.missed(), ProfilerMissed::default());
        // A straggler for the closed frame is neither a new chain nor a new sample.
        c.on_state(&state(7), 0);
        assert_eq!(c.received().late, 1);
        assert_eq!(c.histogram(Stage::FramesTransit).count(), 1);
    }

    #[test]
    fn a_report_alone_carries_the_whole_trail_and_reveals_a_missed_state() {
        let mut c = Collector::new();
        c.on_report(&report(3, 9), 0);
        for stage in Stage::ALL {
            assert_eq!(c.histogram(stage).count(), 1, "{stage:?}");
        }
        assert_eq!(c.missed().states, 1);
        assert_eq!(
            c.drops(),
            PipelineDrops {
                tracker_dropped_frames: 0,
                learner_skipped_states: Some(0),
                commands_lost_before_motor: Some(0),
            }
        );
    }

    #[test]
    fn frame_gaps_are_tracker_drops_and_unreported_states_learner_skips() {
        let mut c = Collector::new();
        // Frames 10..=20; the tracker dropped 12 and 13; the learner skipped 15 and 16.
        let mut command_seq = 0;
        for seq in 10..=20 {
            if seq == 12 || seq == 13 {
                continue;
            }
            c.on_state(&state(seq), 0);
            if seq == 15 || seq == 16 {
                continue;
            }
            command_seq += 1;
            c.on_report(&report(seq, command_seq), 0);
        }
        assert_eq!(c.open_chains(), 2);
        c.expire(CHAIN_TIMEOUT.as_nanos() as u64 - 1);
        assert_eq!(c.open_chains(), 2, "not yet timed out");
        c.expire(CHAIN_TIMEOUT.as_nanos() as u64);
        assert_eq!(c.open_chains(), 0);
        assert_eq!(
            c.drops(),
            PipelineDrops {
                tracker_dropped_frames: 2,
                learner_skipped_states: Some(2),
                commands_lost_before_motor: Some(0),
            }
        );
        assert_eq!(c.missed(), ProfilerMissed::default());
        assert_eq!(c.chains(), 9);
        let rows = c.take_rows();
        let skipped: Vec<_> = rows
            .iter()
            .filter(|r| r.reached == Reached::State)
            .map(|r| r.frame_seq)
            .collect();
        assert_eq!(skipped, [15, 16]);
        assert_eq!(c.histogram(Stage::FramesTransit).count(), 9);
        assert_eq!(c.histogram(Stage::LearnerCompute).count(), 7);
    }

    #[test]
    fn command_seq_gaps_in_reports_are_commands_lost_before_the_motor() {
        let mut c = Collector::new();
        for seq in 1..=6 {
            c.on_state(&state(seq), 0);
        }
        // Commands 1..=6 published; the motor reported 1, 3, 4, 6.
        for cs in [1, 3, 4, 6] {
            c.on_report(&report(cs, cs), 0);
        }
        c.close_all();
        let d = c.drops();
        assert_eq!(d.commands_lost_before_motor, Some(2));
        // Frames 2 and 5 got no report: counted as skipped too (documented overlap).
        assert_eq!(d.learner_skipped_states, Some(2));
        assert_eq!(c.missed().states, 0);
        // The learner's STOP on exit carries no capture stamp: counted, not chained.
        let chains = c.chains();
        let mut stop = MotorReport::new(0, 7, Timestamps::NONE, MotorOutcome::Stopped);
        stop.stamps.motor_received = 5;
        c.on_report(&stop, 0);
        assert_eq!(c.received().unstamped, 1);
        assert_eq!(c.drops().commands_lost_before_motor, Some(2));
        assert_eq!((c.open_chains(), c.chains()), (0, chains));
    }

    #[test]
    fn watchdog_stops_are_neither_duplicates_nor_losses() {
        let mut c = Collector::new();
        c.on_state(&state(1), 0);
        c.on_report(&report(1, 1), 0);
        // The learner went quiet: the watchdog stops twice (the second time the
        // controller is in alarm), repeating command 1.
        c.on_report(&watchdog(1, 1), 0);
        let mut refused = watchdog(1, 1);
        refused.outcome = MotorOutcome::Alarm as u8;
        refused.stamps = Timestamps::NONE;
        c.on_report(&refused, 0);
        c.on_state(&state(2), 0);
        c.on_report(&report(2, 2), 0);
        let r = c.received();
        assert_eq!((r.motor_reports, r.watchdog_stops), (4, 2));
        assert_eq!((r.late, r.duplicates, r.unstamped), (0, 0, 0));
        assert_eq!(c.drops().commands_lost_before_motor, Some(0));
        assert_eq!(c.chains(), 2);
        assert_eq!(c.histogram(Stage::EndToEndAck).count(), 2);
        // A commanded stop (the sim's, motor_received set) is an ordinary report.
        c.on_state(&state(3), 0);
        c.on_report(
            &MotorReport::new(3, 3, trail(3, 50), MotorOutcome::Stopped),
            0,
        );
        assert_eq!(c.received().watchdog_stops, 2);
        assert_eq!(c.chains(), 3);
    }

    #[test]
    fn without_any_report_the_losses_after_the_tracker_are_unknown() {
        let mut c = Collector::new();
        for seq in [1, 2, 4] {
            c.on_state(&state(seq), 0);
        }
        c.close_all();
        assert!(!c.has_reports());
        assert_eq!(
            c.drops(),
            PipelineDrops {
                tracker_dropped_frames: 1,
                learner_skipped_states: None,
                commands_lost_before_motor: None,
            }
        );
        assert_eq!(c.histogram(Stage::TrackerCompute).count(), 3);
        assert_eq!(c.histogram(Stage::LearnerCompute).count(), 0);
    }

    /// Frame `seq` of a source (re)started at `t0_ms`: its trail shifted in time.
    fn state_at(seq: u64, t0_ms: u64) -> TrackedState {
        let mut s = state(seq);
        for stamp in Stamp::ALL {
            let ns = stamp.get(&s.stamps);
            if ns != 0 {
                stamp.set(&mut s.stamps, ns + t0_ms * MS);
            }
        }
        s
    }

    fn report_at(seq: u64, command_seq: u64, t0_ms: u64) -> MotorReport {
        let mut r = report(seq, command_seq);
        r.stamps = trail(seq, 50);
        for stamp in Stamp::ALL {
            let ns = stamp.get(&r.stamps);
            stamp.set(&mut r.stamps, ns + t0_ms * MS);
        }
        r
    }

    #[test]
    fn a_restarted_source_starts_a_new_epoch_of_frame_seqs() {
        let mut c = Collector::new();
        // First run: frames 0..=1999 and 2003 (2000..=2002 lost), all chained.
        let mut cs = 0;
        for seq in (0..2000).chain([2003]) {
            c.on_state(&state_at(seq, 0), 0);
            cs += 1;
            c.on_report(&report_at(seq, cs, 0), 0);
        }
        // The source restarts a minute later and counts from 0 again; the learner's
        // command seqs go on.
        let later = 2003 * 100 + 60_000;
        for seq in 0..1500 {
            c.on_state(&state_at(seq, later), 0);
            cs += 1;
            c.on_report(&report_at(seq, cs, later), 0);
        }
        // A straggler of the first run (its report delayed) is late, not a new frame.
        c.on_report(&report_at(1999, 1, 0), 0);
        c.close_all();
        let r = c.received();
        assert_eq!(r.source_restarts, 1);
        assert_eq!(r.late, 1, "{r:?}");
        assert_eq!(c.chains(), 2001 + 1500);
        assert_eq!(c.histogram(Stage::EndToEndAck).count(), 2001 + 1500);
        assert_eq!(c.drops().tracker_dropped_frames, 3);
        assert_eq!(c.drops().learner_skipped_states, Some(0));
        // Within an epoch a late straggler of an older frame is still just late.
        c.on_state(&state_at(10, later), 0);
        assert_eq!((c.received().late, c.received().source_restarts), (2, 1));
    }

    #[test]
    fn verified_stops_are_counted_by_escalation_with_their_figures() {
        let mut c = Collector::new();
        let mut w = watchdog(1, 1);
        w.stop_escalation = 2;
        w.stop_distance_mm = 0.75;
        w.stop_ns = 120_000_000;
        c.on_report(&w, 0);
        // A commanded STOP that needed a soft reset: left in ALARM:3.
        let mut s = MotorReport::new(2, 2, trail(2, 50), MotorOutcome::Stopped);
        s.stop_escalation = 3;
        s.stop_distance_mm = 2.5;
        s.stop_ns = 90_000_000;
        s.code = 3;
        c.on_report(&s, 0);
        // No figures: an open-loop stop, and a move.
        c.on_report(&watchdog(2, 2), 0);
        c.on_report(&report(3, 3), 0);
        let st = c.stops();
        assert_eq!(
            (st.count, st.jog_cancel, st.feed_hold, st.soft_reset),
            (2, 0, 1, 1)
        );
        assert_eq!(st.max_distance_mm, Some(2.5));
        assert_eq!(st.max_time_ms, Some(120.0));
        assert_eq!(st.list.len(), 2);
        assert!(st.list[0].watchdog && !st.list[1].watchdog);
        assert_eq!(st.list[0].escalation, "feed_hold");
        assert_eq!(
            (st.list[1].escalation.as_str(), st.list[1].alarm),
            ("soft_reset", 3)
        );
        assert_eq!(st.list[1].distance_mm, Some(2.5));
    }

    #[test]
    fn a_duplicate_state_is_counted_not_recorded() {
        let mut c = Collector::new();
        c.on_state(&state(4), 0);
        c.on_state(&state(4), 0);
        assert_eq!(c.received().duplicates, 1);
        assert_eq!(c.histogram(Stage::TrackerCompute).count(), 1);
    }
}
