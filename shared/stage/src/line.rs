//! The pushq line protocol: a minimal text protocol for a custom open-loop two-axis
//! controller such as the paper's (stepper drivers behind a microcontroller).
//!
//! # Specification
//!
//! - Transport: a serial port (8N1, the baud rate both ends agree on; pushq-motor's
//!   `--baud`, default 115200), ASCII. Every message is one line ending in `\n`; a
//!   controller must also accept `\r\n` and ignore a `\r`. Lines are at most 64 bytes.
//! - The host sends one request and waits for its answer before sending the next, so a
//!   controller needs a receive buffer of one line only.
//! - Requests:
//!   - `M <dx_mm> <dy_mm>\n`: move relative to where the stage is, `dx_mm` along the
//!     controller's X axis and `dy_mm` along its Y axis, in millimetres, decimal with a
//!     `.` and up to three decimals, optionally signed (`M 1.465 -1.465`). The controller
//!     answers as soon as it has accepted the move (started or queued it), not when the
//!     move ends: `OK\n`. A move it cannot make (out of travel, malformed) is answered
//!     `ERR <text>\n`, the text saying why; the stage does not move.
//!   - `S\n`: stop: abort the move in progress, drop queued moves, and answer `OK\n`
//!     once the motors stand still. `S` while still is answered `OK\n` too.
//! - Anything else from the host is answered `ERR <text>\n`.
//! - The controller sends nothing unasked. There is no position report: the stage is
//!   open-loop, and pushq-motor reports its position as unknown (NaN).
//! - At start pushq-motor sends `S` and expects `OK` within `--ack-timeout-ms`: this
//!   both finds the controller and makes sure it stands still.
//!
//! pushq-motor treats `ERR` to `M` as "refused, carry on" (`Rejected`), `ERR` to `S`,
//! anything else than `OK`/`ERR ...`, or no answer within `--ack-timeout-ms` as fatal.

use std::time::Instant;

use pushq_messages::monotonic_ns;

use crate::{Ack, MachineMove, Outcome, Protocol, SerialLines, Stage, StageError, three_decimals};

/// Longest line either side sends.
pub const MAX_LINE: usize = 64;

/// `M <dx> <dy>\n` with three decimals.
pub fn move_line(mv: MachineMove) -> Result<String, StageError> {
    let line = format!("M {} {}\n", three_decimals(mv.x.0), three_decimals(mv.y.0));
    if line.len() > MAX_LINE {
        return Err(StageError::LineTooLong(mv.x.0.abs().max(mv.y.0.abs()), 0.0));
    }
    Ok(line)
}

/// The stop request.
pub const STOP_LINE: &str = "S\n";

/// A controller answer.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Answer {
    Ok,
    Err(String),
}

impl Answer {
    pub fn parse(line: &str) -> Option<Answer> {
        let t = line.trim_end_matches('\r');
        if t == "OK" {
            Some(Answer::Ok)
        } else if let Some(text) = t.strip_prefix("ERR") {
            (text.is_empty() || text.starts_with(' ')).then(|| Answer::Err(text.trim().into()))
        } else {
            None
        }
    }
}

/// A controller speaking the line protocol.
pub struct LineStage {
    io: SerialLines,
    ack_timeout: std::time::Duration,
}

impl LineStage {
    /// Sends `S` and expects `OK`.
    pub fn connect(
        io: SerialLines,
        ack_timeout: std::time::Duration,
    ) -> Result<LineStage, StageError> {
        let mut stage = LineStage { io, ack_timeout };
        if let Err(e) = stage.stop() {
            stage.emergency_stop();
            return Err(e);
        }
        tracing::info!("port {}: line-protocol controller ready", stage.io.device());
        Ok(stage)
    }

    fn request(&mut self, line: &str) -> Result<(u64, u64, Answer), StageError> {
        let written = monotonic_ns();
        self.io.write(line.as_bytes())?;
        let expected = format!("OK or ERR <text> to `{}`", line.trim_end());
        let got = self
            .io
            .read_line(Instant::now() + self.ack_timeout)?
            .ok_or_else(|| StageError::Timeout {
                device: self.io.device().into(),
                timeout: self.ack_timeout,
                expected: expected.clone(),
                protocol: Protocol::Line,
            })?;
        let answer = Answer::parse(&got).ok_or_else(|| StageError::Unexpected {
            device: self.io.device().into(),
            got,
            expected: format!("{expected} (wrong --baud or --protocol?)"),
        })?;
        Ok((written, monotonic_ns(), answer))
    }
}

impl Stage for LineStage {
    fn device(&self) -> &str {
        self.io.device()
    }

    fn jog(&mut self, mv: MachineMove) -> Result<Ack, StageError> {
        let line = move_line(mv)?;
        let (written, acked, answer) = self.request(&line)?;
        let outcome = match answer {
            Answer::Ok => Outcome::Moved,
            Answer::Err(text) => {
                tracing::warn!(
                    "port {}: `{}` refused: {text}",
                    self.io.device(),
                    line.trim_end()
                );
                Outcome::Rejected(0)
            }
        };
        Ok(Ack {
            written_ns: written,
            acknowledged_ns: acked,
            outcome,
            stop: None,
        })
    }

    fn stop(&mut self) -> Result<Ack, StageError> {
        let (written, acked, answer) = self.request(STOP_LINE)?;
        match answer {
            Answer::Ok => Ok(Ack {
                written_ns: written,
                acknowledged_ns: acked,
                outcome: Outcome::Stopped,
                // Open loop: the controller says it is still; no figures to report.
                stop: None,
            }),
            Answer::Err(text) => Err(StageError::Unexpected {
                device: self.io.device().into(),
                got: format!("ERR {text}"),
                expected: "OK to `S` (stop)".into(),
            }),
        }
    }

    fn emergency_stop(&mut self) {
        let _ = self.io.write(STOP_LINE.as_bytes());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pushq_world::Millimetres;

    #[test]
    fn lines_and_answers() {
        let mv = MachineMove {
            x: Millimetres(1.4647),
            y: Millimetres(-0.5),
        };
        assert_eq!(move_line(mv).unwrap(), "M 1.465 -0.500\n");
        let negated_zero = MachineMove {
            x: Millimetres(-0.0),
            y: Millimetres(-0.0001),
        };
        assert_eq!(move_line(negated_zero).unwrap(), "M 0.000 0.000\n");
        assert_eq!(Answer::parse("OK\r"), Some(Answer::Ok));
        assert_eq!(
            Answer::parse("ERR out of travel"),
            Some(Answer::Err("out of travel".into()))
        );
        assert_eq!(Answer::parse("ERRATIC"), None);
        assert_eq!(Answer::parse("ok"), None);
    }
}
