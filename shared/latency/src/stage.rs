//! The stages a frame's causal chain is cut into: each is the span between two stamps of
//! [`Timestamps`], named once here so the table, JSON, CSV and plot all agree.

use std::time::Duration;

use pushq_messages::Timestamps;

/// What a stage measures.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StageKind {
    /// From a publisher's stamp to the next receiver's stamp: transport and wake-up
    /// (for the serial leg: the line on the wire and the controller's answer).
    Transit,
    /// From receiving to publishing inside one process.
    Compute,
    /// From the capture to a later stage, across every process in between.
    EndToEnd,
}

/// One of the stamps of [`Timestamps`], by name.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stamp {
    Captured,
    TrackerReceived,
    TrackerPublished,
    LearnerReceived,
    LearnerPublished,
    MotorReceived,
    SerialWritten,
    Acknowledged,
}

impl Stamp {
    /// In the order of the chain (and of the struct).
    pub const ALL: [Stamp; 8] = [
        Stamp::Captured,
        Stamp::TrackerReceived,
        Stamp::TrackerPublished,
        Stamp::LearnerReceived,
        Stamp::LearnerPublished,
        Stamp::MotorReceived,
        Stamp::SerialWritten,
        Stamp::Acknowledged,
    ];

    /// The field name of [`Timestamps`].
    pub fn name(self) -> &'static str {
        match self {
            Stamp::Captured => "captured",
            Stamp::TrackerReceived => "tracker_received",
            Stamp::TrackerPublished => "tracker_published",
            Stamp::LearnerReceived => "learner_received",
            Stamp::LearnerPublished => "learner_published",
            Stamp::MotorReceived => "motor_received",
            Stamp::SerialWritten => "serial_written",
            Stamp::Acknowledged => "acknowledged",
        }
    }

    /// The stamp's CLOCK_MONOTONIC nanoseconds in `s` (0 = not reached).
    pub fn get(self, s: &Timestamps) -> u64 {
        match self {
            Stamp::Captured => s.captured,
            Stamp::TrackerReceived => s.tracker_received,
            Stamp::TrackerPublished => s.tracker_published,
            Stamp::LearnerReceived => s.learner_received,
            Stamp::LearnerPublished => s.learner_published,
            Stamp::MotorReceived => s.motor_received,
            Stamp::SerialWritten => s.serial_written,
            Stamp::Acknowledged => s.acknowledged,
        }
    }

    pub fn set(self, s: &mut Timestamps, ns: u64) {
        let field = match self {
            Stamp::Captured => &mut s.captured,
            Stamp::TrackerReceived => &mut s.tracker_received,
            Stamp::TrackerPublished => &mut s.tracker_published,
            Stamp::LearnerReceived => &mut s.learner_received,
            Stamp::LearnerPublished => &mut s.learner_published,
            Stamp::MotorReceived => &mut s.motor_received,
            Stamp::SerialWritten => &mut s.serial_written,
            Stamp::Acknowledged => &mut s.acknowledged,
        };
        *field = ns;
    }
}

/// A measured stage of the loop.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Stage {
    /// `pushq/frames`: captured -> tracker_received.
    FramesTransit,
    /// tracker_received -> tracker_published.
    TrackerCompute,
    /// `pushq/state`: tracker_published -> learner_received.
    StateTransit,
    /// learner_received -> learner_published.
    LearnerCompute,
    /// `pushq/command`: learner_published -> motor_received.
    CommandTransit,
    /// motor_received -> serial_written.
    MotorCompute,
    /// The serial leg: serial_written -> acknowledged.
    SerialTransit,
    /// captured -> learner_published: until the command is published.
    EndToEndCommand,
    /// captured -> acknowledged: until the motor confirmed the move.
    EndToEndAck,
}

impl Stage {
    /// In the order of the chain, end-to-end stages last.
    pub const ALL: [Stage; 9] = [
        Stage::FramesTransit,
        Stage::TrackerCompute,
        Stage::StateTransit,
        Stage::LearnerCompute,
        Stage::CommandTransit,
        Stage::MotorCompute,
        Stage::SerialTransit,
        Stage::EndToEndCommand,
        Stage::EndToEndAck,
    ];

    /// Position in [`Stage::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }

    /// Identifier in JSON keys and CSV columns.
    pub fn name(self) -> &'static str {
        match self {
            Stage::FramesTransit => "frames_transit",
            Stage::TrackerCompute => "tracker_compute",
            Stage::StateTransit => "state_transit",
            Stage::LearnerCompute => "learner_compute",
            Stage::CommandTransit => "command_transit",
            Stage::MotorCompute => "motor_compute",
            Stage::SerialTransit => "serial_transit",
            Stage::EndToEndCommand => "e2e_command",
            Stage::EndToEndAck => "e2e_ack",
        }
    }

    /// The stage by its [`Stage::name`].
    pub fn from_name(name: &str) -> Option<Stage> {
        Stage::ALL.into_iter().find(|s| s.name() == name)
    }

    /// Short human name for the table and the plot's legend.
    pub fn title(self) -> &'static str {
        match self {
            Stage::FramesTransit => "frames transit",
            Stage::TrackerCompute => "tracker compute",
            Stage::StateTransit => "state transit",
            Stage::LearnerCompute => "learner compute",
            Stage::CommandTransit => "command transit",
            Stage::MotorCompute => "motor compute",
            Stage::SerialTransit => "serial leg",
            Stage::EndToEndCommand => "capture -> command",
            Stage::EndToEndAck => "capture -> ack",
        }
    }

    pub fn kind(self) -> StageKind {
        match self {
            Stage::FramesTransit
            | Stage::StateTransit
            | Stage::CommandTransit
            | Stage::SerialTransit => StageKind::Transit,
            Stage::TrackerCompute | Stage::LearnerCompute | Stage::MotorCompute => {
                StageKind::Compute
            }
            Stage::EndToEndCommand | Stage::EndToEndAck => StageKind::EndToEnd,
        }
    }

    /// The stamps the stage runs between.
    pub fn bounds(self) -> (Stamp, Stamp) {
        use Stamp::*;
        match self {
            Stage::FramesTransit => (Captured, TrackerReceived),
            Stage::TrackerCompute => (TrackerReceived, TrackerPublished),
            Stage::StateTransit => (TrackerPublished, LearnerReceived),
            Stage::LearnerCompute => (LearnerReceived, LearnerPublished),
            Stage::CommandTransit => (LearnerPublished, MotorReceived),
            Stage::MotorCompute => (MotorReceived, SerialWritten),
            Stage::SerialTransit => (SerialWritten, Acknowledged),
            Stage::EndToEndCommand => (Captured, LearnerPublished),
            Stage::EndToEndAck => (Captured, Acknowledged),
        }
    }

    /// `"captured -> tracker_received"`.
    pub fn span_label(self) -> String {
        let (a, b) = self.bounds();
        format!("{} -> {}", a.name(), b.name())
    }

    /// The stage's duration in `s`, if both stamps were reached and are in order.
    pub fn span(self, s: &Timestamps) -> Option<Duration> {
        let (a, b) = self.bounds();
        Timestamps::span(a.get(s), b.get(s)).map(Duration::from_nanos)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stages_tile_the_chain_and_end_to_end_covers_them() {
        // The per-process stages follow each other stamp to stamp...
        let chained: Vec<_> = Stage::ALL
            .iter()
            .filter(|s| s.kind() != StageKind::EndToEnd)
            .map(|s| s.bounds())
            .collect();
        for pair in chained.windows(2) {
            assert_eq!(pair[0].1, pair[1].0);
        }
        assert_eq!(chained.first().unwrap().0, Stamp::Captured);
        assert_eq!(chained.last().unwrap().1, Stamp::Acknowledged);
        // ...so with every stamp set they add up to capture -> ack.
        let mut s = Timestamps::NONE;
        for (i, stamp) in Stamp::ALL.iter().enumerate() {
            stamp.set(&mut s, 1_000 + (i as u64 + 1) * (i as u64 + 1) * 10);
        }
        let sum: Duration = Stage::ALL
            .iter()
            .filter(|s| s.kind() != StageKind::EndToEnd)
            .map(|st| st.span(&s).unwrap())
            .sum();
        assert_eq!(Some(sum), Stage::EndToEndAck.span(&s));
        for (i, st) in Stage::ALL.iter().enumerate() {
            assert_eq!(st.index(), i);
            assert_eq!(Stage::from_name(st.name()), Some(*st));
        }
    }

    #[test]
    fn a_stage_needs_both_stamps() {
        let s = Timestamps {
            tracker_received: 250,
            ..Timestamps::captured_at(100)
        };
        assert_eq!(
            Stage::FramesTransit.span(&s),
            Some(Duration::from_nanos(150))
        );
        assert_eq!(Stage::TrackerCompute.span(&s), None);
        assert_eq!(Stage::EndToEndCommand.span(&s), None);
    }
}
