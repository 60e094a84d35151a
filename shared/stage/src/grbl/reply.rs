//! GRBL 1.1's answers as pushq reads them: `ok`, `error:N`, `ALARM:N`, status reports
//! (state, position, `Bf:`, `FS:`; a 0.9-style report is told apart), the greeting and bracketed feedback, and the meaning of
//! each alarm and error code for the one log line pushq prints.

use pushq_world::Millimetres;

use crate::MachinePosition;

/// GRBL's machine state, the first field of a status report.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum State {
    Idle,
    Run,
    Hold,
    Jog,
    Alarm,
    Door,
    Check,
    Home,
    Sleep,
}

impl State {
    /// GRBL 1.1's nine states; anything else (an empty or cut state on a noisy line) is
    /// no state, and its report a garbled one.
    fn parse(s: &str) -> Option<State> {
        // "Hold:0", "Door:1": the sub-state does not matter here.
        Some(match s.split(':').next().unwrap_or("") {
            "Idle" => State::Idle,
            "Run" => State::Run,
            "Hold" => State::Hold,
            "Jog" => State::Jog,
            "Alarm" => State::Alarm,
            "Door" => State::Door,
            "Check" => State::Check,
            "Home" => State::Home,
            "Sleep" => State::Sleep,
            _ => return None,
        })
    }
}

/// A parsed status report.
#[derive(Clone, Debug, PartialEq)]
pub struct Status {
    pub state: State,
    /// `MPos` (or `WPos` when `$10` asks for work positions).
    pub position: Option<MachinePosition>,
    /// `Bf:blocks,bytes` (when `$10` has bit 1): free planner blocks.
    pub free_blocks: Option<u32>,
    /// `Hold:0`: a feed hold has brought the machine to rest.
    pub hold_complete: bool,
    /// `FS:feed,spindle`: the speed of the motion GRBL has prepared, mm/min (it leads
    /// the steps by the segment buffer, and reads 0 while the last segments still run).
    pub feed: Option<f64>,
}

/// One line from GRBL.
#[derive(Clone, Debug, PartialEq)]
pub enum Reply {
    Ok,
    Error(u32),
    Alarm(u32),
    Status(Status),
    /// `Grbl 1.1h ['$' for help]`: the controller (re)started.
    Greeting(String),
    /// `[MSG:...]`, `[GC:...]` and other bracketed feedback, `$N=V` settings, blanks.
    Info(String),
    /// A status report in another dialect (GRBL 0.9's `<Idle,MPos:…,WPos:…>`).
    Dialect(String),
    /// Anything else: not GRBL talking.
    Garbage(String),
}

impl Reply {
    pub fn parse(line: &str) -> Reply {
        let t = line.trim();
        if t == "ok" {
            return Reply::Ok;
        }
        if let Some(n) = t.strip_prefix("error:") {
            return n
                .parse()
                .map_or_else(|_| Reply::Garbage(t.into()), Reply::Error);
        }
        if let Some(n) = t.strip_prefix("ALARM:") {
            return n
                .parse()
                .map_or_else(|_| Reply::Garbage(t.into()), Reply::Alarm);
        }
        if let Some(body) = t.strip_prefix('<').and_then(|b| b.strip_suffix('>')) {
            // 1.1 separates fields with `|`; 0.9 put the state and positions behind commas.
            let state = body.split('|').next().unwrap_or("");
            if state.contains(",MPos:") || state.contains(",WPos:") {
                return Reply::Dialect(t.into());
            }
            return parse_status(body).map_or_else(|| Reply::Garbage(t.into()), Reply::Status);
        }
        if t.starts_with("Grbl ") {
            return Reply::Greeting(t.into());
        }
        let printable = t.chars().all(|c| c.is_ascii_graphic() || c == ' ');
        if t.is_empty()
            || (printable && t.starts_with('[') && t.ends_with(']'))
            || (printable && t.starts_with('$') && t.contains('='))
            || (printable && t.starts_with('>') && t.ends_with(":ok"))
        {
            return Reply::Info(t.into());
        }
        Reply::Garbage(t.into())
    }
}

fn parse_status(body: &str) -> Option<Status> {
    let mut fields = body.split('|');
    let first = fields.next()?;
    let state = State::parse(first)?;
    let hold_complete = first == "Hold:0";
    let mut position = None;
    let mut free_blocks = None;
    let mut feed = None;
    for f in fields {
        let (key, value) = f.split_once(':')?;
        if key == "FS" || key == "F" {
            feed = Some(value.split(',').next()?.parse().ok()?);
        } else if key == "Bf" {
            free_blocks = Some(value.split(',').next()?.parse().ok()?);
        } else if key == "MPos" || key == "WPos" {
            let v: Vec<f64> = value
                .split(',')
                .map(|x| x.parse::<f64>())
                .collect::<Result<_, _>>()
                .ok()?;
            if v.len() < 2 {
                return None;
            }
            position = Some(MachinePosition {
                x: Millimetres(v[0]),
                y: Millimetres(v[1]),
            });
        }
    }
    Some(Status {
        state,
        position,
        free_blocks,
        hold_complete,
        feed,
    })
}

/// What GRBL 1.1's `ALARM:N` means (from its alarm code table).
pub fn alarm_meaning(code: u32) -> &'static str {
    match code {
        1 => "hard limit triggered; machine position is likely lost, re-homing is recommended",
        2 => "motion target exceeds machine travel (soft limit); position retained",
        3 => "reset while in motion; position may be lost, re-homing is recommended",
        4 => "probe fail: probe not in the expected initial state",
        5 => "probe fail: probe did not contact the workpiece",
        6 => "homing fail: reset during the homing cycle",
        7 => "homing fail: safety door opened during homing",
        8 => "homing fail: cycle failed to clear the limit switch when pulling off",
        9 => "homing fail: could not find the limit switch within the search distance",
        10 => "homing fail: second limit switch not found (dual axis)",
        _ => "unknown alarm code",
    }
}

/// What GRBL 1.1's `error:N` means (from its error code table).
pub fn error_meaning(code: u32) -> &'static str {
    match code {
        1 => "expected command letter",
        2 => "bad number format",
        3 => "invalid $ statement",
        4 => "negative value",
        5 => "homing not enabled",
        6 => "step pulse shorter than 3 us",
        7 => "EEPROM read failed",
        8 => "not idle: the controller is locked (alarm) or busy",
        9 => "G-code locked out during alarm or jog state",
        10 => "soft limits need homing enabled",
        11 => "line longer than 80 characters",
        12 => "step rate above 30 kHz",
        13 => "safety door open",
        14 => "build info or startup line too long",
        15 => "jog travel exceeds machine travel (soft limits)",
        16 => "invalid jog command",
        17 => "laser mode requires PWM output",
        20 => "unsupported or invalid G-code command",
        21 => "more than one G-code command from the same modal group",
        22 => "feed rate not set",
        23 => "G-code command needs an integer value",
        24 => "two G-code commands that both need axis words",
        25 => "repeated G-code word",
        26 => "no axis words in a command that needs them",
        27 => "invalid line number",
        28 => "G-code command is missing a required value word",
        33 => "invalid motion target",
        _ => "see GRBL's error code table",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replies_parse() {
        assert_eq!(Reply::parse("ok\r"), Reply::Ok);
        assert_eq!(Reply::parse("error:15"), Reply::Error(15));
        assert_eq!(Reply::parse("ALARM:1"), Reply::Alarm(1));
        let s =
            Reply::parse("<Jog|MPos:1.000,-2.500,0.000|Bf:14,128|FS:600,0|WCO:0.000,0.000,0.000>");
        assert_eq!(
            s,
            Reply::Status(Status {
                state: State::Jog,
                position: Some(MachinePosition {
                    x: Millimetres(1.0),
                    y: Millimetres(-2.5)
                }),
                free_blocks: Some(14),
                hold_complete: false,
                feed: Some(600.0),
            })
        );
        assert!(matches!(
            Reply::parse("<Hold:0|MPos:0,0,0|FS:0,0>"),
            Reply::Status(Status {
                state: State::Hold,
                hold_complete: true,
                ..
            })
        ));
        assert!(matches!(
            Reply::parse("Grbl 1.1h ['$' for help]"),
            Reply::Greeting(_)
        ));
        assert!(matches!(
            Reply::parse("[MSG:Caution: Unlocked]"),
            Reply::Info(_)
        ));
        assert!(matches!(Reply::parse("$110=500.000"), Reply::Info(_)));
        assert!(matches!(
            Reply::parse("\u{fffd}~#garbage"),
            Reply::Garbage(_)
        ));
        assert!(matches!(Reply::parse("<Idle|MPos:x,y>"), Reply::Garbage(_)));
        // A cut or empty state is a garbled report (asked again), not a state of its own.
        assert!(matches!(
            Reply::parse("<|MPos:0.000,0.000,0.000>"),
            Reply::Garbage(_)
        ));
        assert!(matches!(
            Reply::parse("<Jo|MPos:0.000,0.000,0.000>"),
            Reply::Garbage(_)
        ));
        assert!(matches!(Reply::parse("error:x"), Reply::Garbage(_)));
        assert!(matches!(
            Reply::parse("<Idle,MPos:0.000,0.000,0.000,WPos:0.000,0.000,0.000>"),
            Reply::Dialect(_)
        ));
    }
}
