//! The launch file: a TOML list of processes to start in order, with their readiness
//! services and restart policy. Parsing resolves every program to an executable and
//! reports bad input as one line `FILE:LINE:COL: field: what was expected`.

use std::collections::HashMap;
use std::ffi::OsString;
use std::fmt;
use std::ops::Range;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;
use toml::Spanned;

use crate::bridge::{BridgeTable, RawBridge, TABLE_FLAGS};

/// Default readiness timeout of a process that names `ready` services.
pub const DEFAULT_READY_TIMEOUT: Duration = Duration::from_secs(10);
/// Default number of restarts a restartable process gets within [`DEFAULT_RESTART_WINDOW`].
pub const DEFAULT_MAX_RESTARTS: u32 = 3;
/// Default window the restart budget is counted in (systemd's `StartLimitIntervalSec`).
pub const DEFAULT_RESTART_WINDOW: Duration = Duration::from_secs(60);
/// Default first restart delay (doubled after each restart in a row).
pub const DEFAULT_BACKOFF: Duration = Duration::from_millis(500);
/// Default longest restart delay: the doubling stops there, so a crash loop keeps being
/// retried at a steady pace and uses up its budget instead of waiting minutes.
pub const DEFAULT_MAX_BACKOFF: Duration = Duration::from_secs(5);
/// Default run time after which a process counts as healthy: its next restart waits only
/// the first backoff again.
pub const DEFAULT_HEALTHY_AFTER: Duration = Duration::from_secs(10);
const DEFAULT_STATUS_INTERVAL: Duration = Duration::from_secs(2);
const DEFAULT_GRACE_PERIOD: Duration = Duration::from_secs(3);

/// Accepted ranges, so that no value is silently absurd: a status line at most ten times a
/// second, delays and windows from a millisecond-ish to a day, at most 1,000 restarts.
const STATUS_INTERVAL_S: (f64, f64) = (0.1, 3600.0);
const GRACE_PERIOD_S: (f64, f64) = (0.0, 600.0);
const READY_TIMEOUT_S: (f64, f64) = (0.1, 3600.0);
const RESTART_WINDOW_S: (f64, f64) = (1.0, 86_400.0);
const HEALTHY_AFTER_S: (f64, f64) = (0.01, 86_400.0);
const BACKOFF_MS: (i64, i64) = (0, 60_000);
const MAX_BACKOFF_MS: i64 = 600_000;
const MAX_RESTARTS: (i64, i64) = (0, 1000);
/// The supervisor's own program: a launch file that starts it would nest supervisors
/// without end.
pub const SUPERVISOR_PROGRAM: &str = "pushq-supervisor";
/// The program the `[bridge]` table's flags go to.
pub const BRIDGE_PROGRAM: &str = "pushq-bridge";
/// Longest iceoryx2 service name (bytes), as `ServiceName::new` accepts it.
const MAX_SERVICE_NAME_LEN: usize = pushq_messages::iceoryx2::constants::MAX_SERVICE_NAME_LENGTH;
/// Longest domain name accepted: it becomes a file-name prefix in `/dev/shm` and `/tmp`.
pub use pushq_messages::MAX_DOMAIN_LEN as MAX_DOMAIN_NAME_LEN;

/// When a process that exited is started again.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// Its exit stops the pipeline.
    #[default]
    Never,
    /// Restarted after a non-zero exit or a death by signal; a zero exit stops the pipeline.
    OnFailure,
    /// Restarted after any exit.
    Always,
}

impl fmt::Display for RestartPolicy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            RestartPolicy::Never => "never",
            RestartPolicy::OnFailure => "on-failure",
            RestartPolicy::Always => "always",
        })
    }
}

/// Which iceoryx2 domain the pipeline runs in.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DomainChoice {
    /// A name unique to this run: `<launch file stem>-<supervisor pid>`.
    Auto,
    /// A fixed name, shared by every run of this launch file.
    Named(String),
}

/// One process of the pipeline, with its program resolved to an executable file.
#[derive(Debug, Clone, PartialEq)]
pub struct ProcessSpec {
    pub name: String,
    pub program: PathBuf,
    /// Passed as they are: relative paths are relative to the supervisor's working directory.
    pub args: Vec<String>,
    /// Services that must exist in the domain before the next process starts.
    pub ready: Vec<String>,
    pub ready_timeout: Duration,
    pub restart: RestartPolicy,
    /// Restarts allowed within `restart_window`; one more ends the pipeline.
    pub max_restarts: u32,
    pub restart_window: Duration,
    /// Delay before the first restart, doubled after each restart in a row.
    pub backoff: Duration,
    /// The longest delay the doubling reaches.
    pub max_backoff: Duration,
    /// A process that ran this long before it exited was healthy: the backoff starts over.
    pub healthy_after: Duration,
    /// CPUs the process (and every thread it starts) may run on; empty = any.
    pub cpus: Vec<usize>,
    /// SCHED_FIFO real-time priority (1–99), or `None` for normal scheduling.
    pub priority: Option<i32>,
}

/// A parsed and checked launch file.
#[derive(Debug, Clone, PartialEq)]
pub struct LaunchFile {
    pub path: PathBuf,
    pub domain: DomainChoice,
    pub status_interval: Duration,
    pub grace_period: Duration,
    /// In start order.
    pub processes: Vec<ProcessSpec>,
    /// The `[bridge]` table, already in its pushq-bridge process's `args`.
    pub bridge: Option<BridgeTable>,
}

impl LaunchFile {
    /// Reads and checks `path`; bare program names are looked up with `lookup`.
    pub fn load(path: &Path, lookup: &ProgramLookup) -> Result<LaunchFile, LaunchFileError> {
        let text = std::fs::read_to_string(path).map_err(|e| LaunchFileError {
            file: path.to_path_buf(),
            location: Location(None),
            field: "(file)".into(),
            message: format!("cannot read the launch file: {e}"),
        })?;
        Self::parse(&text, path, lookup)
    }

    /// Checks `text` as the contents of `path` (used for messages and relative programs).
    pub fn parse(
        text: &str,
        path: &Path,
        lookup: &ProgramLookup,
    ) -> Result<LaunchFile, LaunchFileError> {
        let source = Source { text, path };
        let raw: RawLaunchFile = toml::from_str(text).map_err(|e| source.toml_error(&e))?;
        source.check(raw, lookup)
    }

    /// The domain name of this run: fixed, or `<file stem>-<pid>` for `auto`.
    pub fn resolve_domain(&self, pid: u32) -> String {
        match &self.domain {
            DomainChoice::Named(name) => name.clone(),
            DomainChoice::Auto => {
                let stem: String = self
                    .path
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default()
                    .chars()
                    .map(|c| if is_name_char(c) { c } else { '-' })
                    .take(MAX_DOMAIN_NAME_LEN - 11)
                    .collect();
                let stem = if stem.is_empty() {
                    "pushq".into()
                } else {
                    stem
                };
                format!("{stem}-{pid}")
            }
        }
    }
}

/// Where bare program names are searched: some folders first (the supervisor's own), then `PATH`.
#[derive(Debug, Clone)]
pub struct ProgramLookup {
    first: Vec<PathBuf>,
    path: Option<OsString>,
}

impl ProgramLookup {
    /// The folder of the running executable, then the `PATH` of the environment.
    pub fn beside_current_exe() -> ProgramLookup {
        let first = std::env::current_exe()
            .ok()
            .and_then(|exe| exe.parent().map(Path::to_path_buf))
            .into_iter()
            .collect();
        ProgramLookup {
            first,
            path: std::env::var_os("PATH"),
        }
    }

    /// `first` folders, then the folders of `path` (a `PATH`-style list).
    pub fn new(first: Vec<PathBuf>, path: Option<OsString>) -> ProgramLookup {
        ProgramLookup { first, path }
    }

    /// The executable called `name` in the first folder that has one.
    pub fn find(&self, name: &str) -> Option<PathBuf> {
        let from_path = self
            .path
            .as_deref()
            .map(|p| std::env::split_paths(p).collect::<Vec<_>>())
            .unwrap_or_default();
        self.first
            .iter()
            .chain(from_path.iter())
            .map(|dir| dir.join(name))
            .find(|candidate| is_executable(candidate))
    }

    fn describe(&self) -> String {
        let first: Vec<String> = self.first.iter().map(|p| p.display().to_string()).collect();
        if first.is_empty() {
            "in PATH".into()
        } else {
            format!("in {} nor in PATH", first.join(", "))
        }
    }
}

/// SCHED_FIFO levels on Linux (`sched_get_priority_min/max`).
const MIN_PRIORITY: i64 = 1;
const MAX_PRIORITY: i64 = 99;

/// The CPUs the kernel has online (`/sys/devices/system/cpu/online`, e.g. `0-3,6`);
/// 0 to the available parallelism minus one if that cannot be read.
pub fn online_cpus() -> Vec<usize> {
    let parsed = std::fs::read_to_string("/sys/devices/system/cpu/online")
        .ok()
        .and_then(|text| parse_cpu_list(text.trim()));
    parsed.unwrap_or_else(|| {
        (0..std::thread::available_parallelism().map_or(1, |n| n.get())).collect()
    })
}

/// A kernel CPU list (`0-3,6`) as numbers; `None` if malformed.
fn parse_cpu_list(text: &str) -> Option<Vec<usize>> {
    let mut cpus = Vec::new();
    for part in text.split(',') {
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b): (usize, usize) = (a.parse().ok()?, b.parse().ok()?);
                if b < a || b - a > 4096 {
                    return None;
                }
                cpus.extend(a..=b);
            }
            None => cpus.push(part.parse().ok()?),
        }
    }
    Some(cpus)
}

fn describe_cpus(cpus: &[usize]) -> String {
    match (cpus.first(), cpus.last()) {
        (Some(a), Some(b)) if b - a + 1 == cpus.len() => format!("{a} to {b}"),
        _ => format!("{cpus:?}"),
    }
}

fn is_executable(path: &Path) -> bool {
    std::fs::metadata(path)
        .map(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
        .unwrap_or(false)
}

fn is_name_char(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '-' || c == '_'
}

/// A rejected launch file: one line naming the file, the position, the field and what was expected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{}{location}: {field}: {message}", file.display())]
pub struct LaunchFileError {
    pub file: PathBuf,
    pub location: Location,
    /// Dotted path of the field, e.g. `process[1].restart`.
    pub field: String,
    pub message: String,
}

/// 1-based line and column in the launch file, when known.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Location(pub Option<(usize, usize)>);

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            Some((line, col)) => write!(f, ":{line}:{col}"),
            None => Ok(()),
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLaunchFile {
    domain: Option<Spanned<String>>,
    status_interval_s: Option<Spanned<f64>>,
    grace_period_s: Option<Spanned<f64>>,
    #[serde(default)]
    process: Vec<RawProcess>,
    bridge: Option<Spanned<RawBridge>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawProcess {
    name: Spanned<String>,
    program: Spanned<String>,
    #[serde(default)]
    args: Vec<String>,
    #[serde(default)]
    ready: Vec<Spanned<String>>,
    ready_timeout_s: Option<Spanned<f64>>,
    #[serde(default)]
    restart: RestartPolicy,
    max_restarts: Option<Spanned<i64>>,
    restart_window_s: Option<Spanned<f64>>,
    backoff_ms: Option<Spanned<i64>>,
    max_backoff_ms: Option<Spanned<i64>>,
    healthy_after_s: Option<Spanned<f64>>,
    cpus: Option<Spanned<Vec<i64>>>,
    priority: Option<Spanned<i64>>,
}

struct Source<'a> {
    text: &'a str,
    path: &'a Path,
}

impl Source<'_> {
    fn error(&self, span: Option<Range<usize>>, field: String, message: String) -> LaunchFileError {
        LaunchFileError {
            file: self.path.to_path_buf(),
            location: Location(span.map(|s| self.line_col(s.start))),
            field,
            message: message.replace('\n', "; ").trim().to_string(),
        }
    }

    fn line_col(&self, offset: usize) -> (usize, usize) {
        let before = &self.text[..offset.min(self.text.len())];
        let line = before.matches('\n').count() + 1;
        let col = before
            .rfind('\n')
            .map_or(before.len(), |nl| before.len() - nl - 1)
            + 1;
        (line, col)
    }

    /// Maps a serde/toml error to its field: serde names missing and unknown fields in
    /// the message; for the others the key is found from the error's position.
    fn toml_error(&self, error: &toml::de::Error) -> LaunchFileError {
        let message = error.message();
        let span = error.span();
        let offset = span.as_ref().map_or(0, |s| s.start);
        let named = ["missing field `", "unknown field `"]
            .iter()
            .find_map(|p| message.strip_prefix(p))
            .and_then(|rest| rest.split('`').next())
            .map(str::to_string);
        let key = named.or_else(|| self.key_before(offset));
        let field = match (self.process_index(offset), key) {
            (Some(i), Some(k)) if k != "process" => format!("process[{i}].{k}"),
            (Some(i), _) => format!("process[{i}]"),
            (None, Some(k)) if k != "bridge" && self.in_bridge_table(offset) => {
                format!("bridge.{k}")
            }
            (None, Some(k)) => k,
            (None, None) => "(syntax)".into(),
        };
        self.error(span, field, message.to_string())
    }

    /// Whether `offset` is under the `[bridge]` header.
    fn in_bridge_table(&self, offset: usize) -> bool {
        let before = &self.text[..offset.min(self.text.len())];
        before
            .lines()
            .rev()
            .map(str::trim)
            .find(|l| l.starts_with('['))
            .is_some_and(|l| l.trim_matches(|c| c == '[' || c == ']').trim() == "bridge")
    }

    /// Index of the `[[process]]` table that contains `offset`, if any.
    fn process_index(&self, offset: usize) -> Option<usize> {
        let mut index = None;
        let mut count = 0;
        let mut pos = 0;
        for line in self.text.split_inclusive('\n') {
            if pos > offset {
                break;
            }
            let t = line.trim();
            if t.starts_with("[[")
                && t.trim_start_matches('[')
                    .trim_start()
                    .starts_with("process")
            {
                index = Some(count);
                count += 1;
            } else if t.starts_with('[') && !t.starts_with("[[") {
                index = None;
            }
            pos += line.len();
        }
        index
    }

    /// The key of the `key = value` line at or above `offset` (values may span lines).
    fn key_before(&self, offset: usize) -> Option<String> {
        let before = &self.text[..offset.min(self.text.len())];
        let line_start = before.rfind('\n').map_or(0, |nl| nl + 1);
        let line_end = self.text[line_start..]
            .find('\n')
            .map_or(self.text.len(), |nl| line_start + nl);
        let current = std::iter::once(&self.text[line_start..line_end]);
        for line in current.chain(before[..line_start].lines().rev()) {
            let t = line.trim();
            if t.starts_with('[') {
                return None;
            }
            if let Some((key, _)) = t.split_once('=') {
                let key = key.trim().trim_matches('"');
                if !key.is_empty() && key.chars().all(|c| is_name_char(c) || c == '.') {
                    return Some(key.to_string());
                }
            }
        }
        None
    }

    fn check(
        &self,
        raw: RawLaunchFile,
        lookup: &ProgramLookup,
    ) -> Result<LaunchFile, LaunchFileError> {
        let domain = match raw.domain {
            None => DomainChoice::Auto,
            Some(d) if d.get_ref() == "auto" => DomainChoice::Auto,
            Some(d) => {
                let name = d.get_ref();
                if name.is_empty()
                    || name.len() > MAX_DOMAIN_NAME_LEN
                    || !name.chars().all(is_name_char)
                {
                    return Err(self.error(
                        Some(d.span()),
                        "domain".into(),
                        format!(
                            "expected \"auto\" or a name of 1 to {MAX_DOMAIN_NAME_LEN} letters, digits, '-' or '_', found {name:?}"
                        ),
                    ));
                }
                DomainChoice::Named(name.clone())
            }
        };
        let status_interval = self.seconds(
            raw.status_interval_s,
            "status_interval_s",
            STATUS_INTERVAL_S,
            DEFAULT_STATUS_INTERVAL,
        )?;
        let grace_period = self.seconds(
            raw.grace_period_s,
            "grace_period_s",
            GRACE_PERIOD_S,
            DEFAULT_GRACE_PERIOD,
        )?;
        if raw.process.is_empty() {
            return Err(self.error(
                Some(0..0),
                "process".into(),
                "expected at least one [[process]] table".into(),
            ));
        }

        let mut first_seen: HashMap<String, (usize, usize)> = HashMap::new();
        let mut processes = Vec::with_capacity(raw.process.len());
        // Where each process starts, for errors about its arguments.
        let mut bridge_args = Vec::with_capacity(raw.process.len());
        for (i, p) in raw.process.into_iter().enumerate() {
            bridge_args.push(p.name.span());
            let field = |name: &str| format!("process[{i}].{name}");
            let name = p.name.get_ref();
            if name.is_empty() || !name.chars().all(is_name_char) {
                return Err(self.error(
                    Some(p.name.span()),
                    field("name"),
                    format!("expected a name of letters, digits, '-' or '_', found {name:?}"),
                ));
            }
            if let Some((line, _)) = first_seen.get(name) {
                return Err(self.error(
                    Some(p.name.span()),
                    field("name"),
                    format!("duplicate process name {name:?} (first used on line {line})"),
                ));
            }
            first_seen.insert(name.clone(), self.line_col(p.name.span().start));

            let program = self.program(&p.program, &field("program"), lookup)?;
            let mut ready = Vec::with_capacity(p.ready.len());
            for service in &p.ready {
                ready.push(self.service_name(service, &field("ready"))?);
            }
            let ready_timeout = self.seconds(
                p.ready_timeout_s,
                &field("ready_timeout_s"),
                READY_TIMEOUT_S,
                DEFAULT_READY_TIMEOUT,
            )?;
            let restart_window = self.seconds(
                p.restart_window_s,
                &field("restart_window_s"),
                RESTART_WINDOW_S,
                DEFAULT_RESTART_WINDOW,
            )?;
            let healthy_after = self.seconds(
                p.healthy_after_s,
                &field("healthy_after_s"),
                HEALTHY_AFTER_S,
                DEFAULT_HEALTHY_AFTER,
            )?;
            let max_restarts = self.integer(
                p.max_restarts.as_ref(),
                &field("max_restarts"),
                MAX_RESTARTS,
                "restarts",
            )?;
            let backoff_ms = self.integer(
                p.backoff_ms.as_ref(),
                &field("backoff_ms"),
                BACKOFF_MS,
                "ms",
            )?;
            let backoff = backoff_ms.map_or(DEFAULT_BACKOFF, |ms| Duration::from_millis(ms as u64));
            // At least the first delay: an unset cap never undercuts a long backoff_ms.
            let max_backoff = match self.integer(
                p.max_backoff_ms.as_ref(),
                &field("max_backoff_ms"),
                (backoff.as_millis() as i64, MAX_BACKOFF_MS),
                "ms (from backoff_ms)",
            )? {
                Some(ms) => Duration::from_millis(ms as u64),
                None => DEFAULT_MAX_BACKOFF.max(backoff),
            };
            let cpus = self.cpus(p.cpus, &field("cpus"))?;
            let priority = match p.priority {
                None => None,
                Some(level) => {
                    let v = *level.get_ref();
                    if !(MIN_PRIORITY..=MAX_PRIORITY).contains(&v) {
                        return Err(self.error(
                            Some(level.span()),
                            field("priority"),
                            format!(
                                "expected a SCHED_FIFO level from {MIN_PRIORITY} to {MAX_PRIORITY}, found {v}"
                            ),
                        ));
                    }
                    Some(v as i32)
                }
            };
            processes.push(ProcessSpec {
                name: name.clone(),
                program,
                args: p.args,
                ready,
                ready_timeout,
                restart: p.restart,
                max_restarts: max_restarts.map_or(DEFAULT_MAX_RESTARTS, |n| n as u32),
                restart_window,
                backoff,
                max_backoff,
                healthy_after,
                cpus,
                priority,
            });
        }
        let bridge = match raw.bridge {
            Some(table) => Some(self.bridge(table, &mut processes, &bridge_args)?),
            None => None,
        };
        Ok(LaunchFile {
            path: self.path.to_path_buf(),
            domain,
            status_interval,
            grace_period,
            processes,
            bridge,
        })
    }

    /// Checks the `[bridge]` table and appends it, as flags, to the arguments of the one
    /// process that runs pushq-bridge (which may not give those flags itself).
    fn bridge(
        &self,
        table: Spanned<RawBridge>,
        processes: &mut [ProcessSpec],
        name_spans: &[Range<usize>],
    ) -> Result<BridgeTable, LaunchFileError> {
        let span = table.span();
        let checked = table.into_inner().check().map_err(|(at, field, message)| {
            self.error(at.or(Some(span.clone())), field, message)
        })?;
        let runs_bridge =
            |p: &ProcessSpec| p.program.file_name().is_some_and(|n| n == BRIDGE_PROGRAM);
        let mut bridges = processes.iter().enumerate().filter(|(_, p)| runs_bridge(p));
        let Some((i, _)) = bridges.next() else {
            return Err(self.error(
                Some(span),
                "bridge".into(),
                format!("no [[process]] runs {BRIDGE_PROGRAM} to carry out this table"),
            ));
        };
        if let Some((j, _)) = bridges.next() {
            return Err(self.error(
                Some(span),
                "bridge".into(),
                format!("processes {i} and {j} both run {BRIDGE_PROGRAM}: the table is for one"),
            ));
        }
        let process = &mut processes[i];
        if let Some(flag) = process
            .args
            .iter()
            .find(|a| TABLE_FLAGS.iter().any(|f| a.split('=').next() == Some(f)))
        {
            return Err(self.error(
                name_spans.get(i).cloned(),
                format!("process[{i}].args"),
                format!("{flag} is said by the [bridge] table: say it there only"),
            ));
        }
        process.args.extend(checked.args());
        Ok(checked)
    }

    /// A non-empty list of distinct CPU numbers this machine has online.
    fn cpus(
        &self,
        value: Option<Spanned<Vec<i64>>>,
        field: &str,
    ) -> Result<Vec<usize>, LaunchFileError> {
        let Some(value) = value else {
            return Ok(Vec::new());
        };
        let online = online_cpus();
        let fail = |message: String| Err(self.error(Some(value.span()), field.into(), message));
        if value.get_ref().is_empty() {
            return fail("expected at least one CPU number (leave `cpus` out for any CPU)".into());
        }
        let mut cpus = Vec::new();
        for &c in value.get_ref() {
            let known = usize::try_from(c)
                .ok()
                .filter(|c| *c < libc::CPU_SETSIZE as usize && online.contains(c));
            let Some(c) = known else {
                return fail(format!(
                    "expected CPU numbers this machine has online ({}), found {c}",
                    describe_cpus(&online)
                ));
            };
            if cpus.contains(&c) {
                return fail(format!("CPU {c} is listed twice"));
            }
            cpus.push(c);
        }
        Ok(cpus)
    }

    /// Seconds within `(min, max)`, checked before any `Duration` is made of them.
    fn seconds(
        &self,
        value: Option<Spanned<f64>>,
        field: &str,
        (min, max): (f64, f64),
        default: Duration,
    ) -> Result<Duration, LaunchFileError> {
        let Some(value) = value else {
            return Ok(default);
        };
        let s = *value.get_ref();
        // NaN fails both comparisons.
        if !(s >= min && s <= max) {
            return Err(self.error(
                Some(value.span()),
                field.into(),
                format!("expected a number of seconds from {min} to {max}, found {s:?}"),
            ));
        }
        Ok(Duration::from_secs_f64(s))
    }

    /// An integer within `(min, max)`; `unit` ends the message.
    fn integer(
        &self,
        value: Option<&Spanned<i64>>,
        field: &str,
        (min, max): (i64, i64),
        unit: &str,
    ) -> Result<Option<i64>, LaunchFileError> {
        let Some(value) = value else {
            return Ok(None);
        };
        let v = *value.get_ref();
        if !(min..=max).contains(&v) {
            return Err(self.error(
                Some(value.span()),
                field.into(),
                format!("expected {min} to {max} {unit}, found {v}"),
            ));
        }
        Ok(Some(v))
    }

    /// A non-empty name iceoryx2 accepts as a service name, so that the readiness check
    /// cannot fail at run time.
    fn service_name(
        &self,
        service: &Spanned<String>,
        field: &str,
    ) -> Result<String, LaunchFileError> {
        let name = service.get_ref();
        let fail = |message: String| Err(self.error(Some(service.span()), field.into(), message));
        if name.trim().is_empty() {
            return fail("expected a service name, found an empty string".into());
        }
        if name.len() > MAX_SERVICE_NAME_LEN {
            return fail(format!(
                "expected a service name of at most {MAX_SERVICE_NAME_LEN} bytes (iceoryx2's limit), found one of {}",
                name.len()
            ));
        }
        if pushq_messages::iceoryx2::prelude::ServiceName::new(name).is_err() {
            return fail(format!(
                "{name:?} is not a valid iceoryx2 service name (e.g. \"pushq/state\")"
            ));
        }
        Ok(name.clone())
    }

    /// A program with a `/` is a path (relative to the launch file's folder); a bare
    /// name is searched with `lookup`.
    fn program(
        &self,
        program: &Spanned<String>,
        field: &str,
        lookup: &ProgramLookup,
    ) -> Result<PathBuf, LaunchFileError> {
        let text = program.get_ref();
        let fail = |message: String| Err(self.error(Some(program.span()), field.into(), message));
        if text.trim().is_empty() {
            return fail("expected a program name or path, found an empty string".into());
        }
        if text.contains('/') {
            let base = self.path.parent().unwrap_or(Path::new(""));
            let path = base.join(text);
            if !path.exists() {
                return fail(format!(
                    "no such file {} (relative paths start at the launch file's folder)",
                    path.display()
                ));
            }
            if !is_executable(&path) {
                return fail(format!(
                    "expected an executable file, {} is not one",
                    path.display()
                ));
            }
            return Self::not_the_supervisor(&path.canonicalize().unwrap_or(path)).or_else(fail);
        }
        let path = match lookup.find(text) {
            Some(path) => path,
            None => return fail(format!("program {text:?} not found {}", lookup.describe())),
        };
        Self::not_the_supervisor(&path).or_else(fail)
    }

    /// Refuses `pushq-supervisor` as a process: it would start this launch file again,
    /// and again, without end.
    fn not_the_supervisor(path: &Path) -> Result<PathBuf, String> {
        let real = path.canonicalize().unwrap_or_else(|_| path.to_path_buf());
        let is_supervisor = [path, real.as_path()]
            .iter()
            .any(|p| p.file_name().is_some_and(|n| n == SUPERVISOR_PROGRAM));
        if is_supervisor {
            return Err(format!(
                "{} is {SUPERVISOR_PROGRAM}: a launch file may not start a supervisor (it would start its launch file again, without end)",
                path.display()
            ));
        }
        Ok(path.to_path_buf())
    }
}
