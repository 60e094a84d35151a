//! `--dry-run`: a stage without a port that logs what it would send, so a pipeline can
//! run its motor process on a machine without hardware.

use crate::{Ack, MachineMove, MmPerMin, Outcome, Protocol, Stage, StageError, grbl, line};

/// Counts and logs (debug) the lines a real stage would be sent.
pub struct DryRun {
    protocol: Protocol,
    feed: MmPerMin,
    pub moves: u64,
    pub stops: u64,
}

impl DryRun {
    pub fn new(protocol: Protocol, feed: MmPerMin) -> DryRun {
        DryRun {
            protocol,
            feed,
            moves: 0,
            stops: 0,
        }
    }
}

impl Stage for DryRun {
    fn device(&self) -> &str {
        "dry-run"
    }

    fn jog(&mut self, mv: MachineMove) -> Result<Ack, StageError> {
        let text = match self.protocol {
            Protocol::Grbl => grbl::jog_line(mv, self.feed)?,
            Protocol::Line => line::move_line(mv)?,
        };
        self.moves += 1;
        tracing::debug!("dry run: would send {:?}", text);
        Ok(Ack::unsent(Outcome::DryRun))
    }

    fn stop(&mut self) -> Result<Ack, StageError> {
        self.stops += 1;
        let text = match self.protocol {
            Protocol::Grbl => "0x85 (jog cancel), then ? until Idle",
            Protocol::Line => "S",
        };
        tracing::debug!("dry run: would send {text}");
        Ok(Ack::unsent(Outcome::DryRun))
    }
}
