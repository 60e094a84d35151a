//! The bad-input case table of issue 25 (its own list of 115 was not kept): flags with
//! values that are not numbers, fields of a config file's `[world]`, `[grid]`, `[agent]`,
//! `[method]`, `[reward]` and `[training]`, launch-file fields, missing and wrong paths,
//! garbled files and damaged tables. Each is data; `bad_input.rs` runs them all.

/// One bad input: `bin ARGS` run in a fresh folder holding `files`.
pub struct Case {
    pub what: &'static str,
    pub bin: &'static str,
    pub args: &'static [&'static str],
    /// Written first, (name, text); a name ending in `/` is a folder. `{LONG}` in a text
    /// becomes 300 `s`.
    pub files: &'static [(&'static str, &'static str)],
    /// Damage done to a copy of a trained table at `t/` first.
    pub table: Option<Damage>,
    /// What the one line must name (the flag, field or file).
    pub names: &'static str,
}

/// How the copy of a trained table at `t/` is damaged.
#[derive(Clone, Copy, Debug)]
pub enum Damage {
    /// `q.npy` replaced by noise.
    Garbage,
    /// `q.npy` cut in half.
    Truncated,
    /// `q.npy` empty.
    Empty,
    /// Every value NaN, with a matching checksum in `meta.toml`.
    AllNan,
    /// `meta.toml` garbled.
    MetaGarbled,
    /// `meta.toml` removed.
    MetaMissing,
    /// `q.npy` removed.
    NpyMissing,
}

const TRAIN_CONFIG: &[&str] = &[
    "train", "--quiet", "--steps", "10", "--config", "c.toml", "--out", "out",
];
const TRAIN_INIT: &[&str] = &[
    "train", "--quiet", "--steps", "10", "--init", "t", "--out", "o",
];
const LAUNCH: &[&str] = &["l.toml"];

/// A config-file case: `pushq-learner train --config c.toml` with `$toml`.
macro_rules! config {
    ($what:literal, $toml:literal, $names:literal) => {
        Case {
            what: $what,
            bin: "pushq-learner",
            args: TRAIN_CONFIG,
            files: &[("c.toml", $toml)],
            table: None,
            names: $names,
        }
    };
}

/// A launch-file case: a first process that would leave `started` behind, then a second
/// one with `$extra` (or, with `top`, `$extra` at the top of the file).
macro_rules! launch {
    ($what:literal, $extra:literal, $names:literal) => {
        Case {
            what: $what,
            bin: "pushq-supervisor",
            args: LAUNCH,
            files: &[(
                "l.toml",
                concat!(
                    "[[process]]\nname = \"first\"\nprogram = \"sh\"\n",
                    "args = [\"-c\", \"touch started\"]\n\n",
                    "[[process]]\nname = \"second\"\nprogram = \"sh\"\n",
                    $extra
                ),
            )],
            table: None,
            names: $names,
        }
    };
    (top $what:literal, $extra:literal, $names:literal) => {
        Case {
            what: $what,
            bin: "pushq-supervisor",
            args: LAUNCH,
            files: &[(
                "l.toml",
                concat!(
                    $extra,
                    "\n[[process]]\nname = \"first\"\nprogram = \"sh\"\n",
                    "args = [\"-c\", \"touch started\"]\n"
                ),
            )],
            table: None,
            names: $names,
        }
    };
}

/// A flag or path case: `$bin $args` with no files.
macro_rules! flag {
    ($what:literal, $bin:literal, [$($arg:literal),*], $names:literal) => {
        Case {
            what: $what,
            bin: $bin,
            args: &[$($arg),*],
            files: &[],
            table: None,
            names: $names,
        }
    };
}

/// A damaged-table case: `train --init t` on a trained table damaged so.
macro_rules! table {
    ($what:literal, $damage:expr, $names:literal) => {
        Case {
            what: $what,
            bin: "pushq-learner",
            args: TRAIN_INIT,
            files: &[],
            table: Some($damage),
            names: $names,
        }
    };
}

pub const CASES: &[Case] = &[
    // [world]
    config!("width 0", "[world]\nwidth = 0.0\n", "world.width"),
    config!("width -1", "[world]\nwidth = -1.0\n", "world.width"),
    config!("width nan", "[world]\nwidth = nan\n", "world.width"),
    config!("width inf", "[world]\nwidth = inf\n", "world.width"),
    config!("width 1e308", "[world]\nwidth = 1e308\n", "world.width"),
    config!("width 0.001", "[world]\nwidth = 0.001\n", "world.width"),
    config!(
        "width a string",
        "[world]\nwidth = \"wide\"\n",
        "world.width"
    ),
    config!("height 0", "[world]\nheight = 0.0\n", "world.height"),
    config!("height -5", "[world]\nheight = -5.0\n", "world.height"),
    config!("height nan", "[world]\nheight = nan\n", "world.height"),
    config!("height 1e308", "[world]\nheight = 1e308\n", "world.height"),
    config!(
        "tool 0",
        "[world]\ntool_diameter = 0.0\n",
        "world.tool_diameter"
    ),
    config!(
        "tool -1",
        "[world]\ntool_diameter = -1.0\n",
        "world.tool_diameter"
    ),
    config!(
        "tool nan",
        "[world]\ntool_diameter = nan\n",
        "world.tool_diameter"
    ),
    config!(
        "tool 200",
        "[world]\ntool_diameter = 200.0\n",
        "world.tool_diameter"
    ),
    config!(
        "tool 0.001",
        "[world]\ntool_diameter = 0.001\n",
        "world.tool_diameter"
    ),
    config!(
        "ball 0",
        "[world]\nball_diameter = 0.0\n",
        "world.ball_diameter"
    ),
    config!(
        "ball -1",
        "[world]\nball_diameter = -1.0\n",
        "world.ball_diameter"
    ),
    config!(
        "ball inf",
        "[world]\nball_diameter = inf\n",
        "world.ball_diameter"
    ),
    config!(
        "ball 200",
        "[world]\nball_diameter = 200.0\n",
        "world.ball_diameter"
    ),
    config!("step 0", "[world]\nstep = 0.0\n", "world.step"),
    config!("step -1", "[world]\nstep = -1.0\n", "world.step"),
    config!("step nan", "[world]\nstep = nan\n", "world.step"),
    config!("step inf", "[world]\nstep = inf\n", "world.step"),
    config!("step 500", "[world]\nstep = 500.0\n", "world.step"),
    config!("step 1e-300", "[world]\nstep = 1e-300\n", "world.step"),
    config!(
        "dead zone -1",
        "[world]\ndead_zone = -1.0\n",
        "world.dead_zone"
    ),
    config!(
        "dead zone nan",
        "[world]\ndead_zone = nan\n",
        "world.dead_zone"
    ),
    config!(
        "dead zone inf",
        "[world]\ndead_zone = inf\n",
        "world.dead_zone"
    ),
    config!(
        "dead zone 1000",
        "[world]\ndead_zone = 1000.0\n",
        "world.dead_zone"
    ),
    config!("objects 0", "[world]\nobjects = 0\n", "world.objects"),
    config!("objects -1", "[world]\nobjects = -1\n", "world.objects"),
    config!("objects 5000", "[world]\nobjects = 5000\n", "world.objects"),
    config!("objects 1.5", "[world]\nobjects = 1.5\n", "world.objects"),
    config!(
        "objects a string",
        "[world]\nobjects = \"ten\"\n",
        "world.objects"
    ),
    config!(
        "objects past i64",
        "[world]\nobjects = 99999999999999999999\n",
        "c.toml:2"
    ),
    config!(
        "edge rule",
        "[world]\nedge_rule = \"bogus\"\n",
        "world.edge_rule"
    ),
    config!("unknown world field", "[world]\ncolour = 1\n", "colour"),
    // [grid]
    config!("cells_x 0", "[grid]\ncells_x = 0\n", "grid"),
    config!("cells_y 0", "[grid]\ncells_y = 0\n", "grid"),
    config!("cells_x -1", "[grid]\ncells_x = -1\n", "grid.cells_x"),
    config!(
        "cells_x past u32",
        "[grid]\ncells_x = 4294967296\n",
        "grid.cells_x"
    ),
    config!(
        "a grid past memory",
        "[grid]\ncells_x = 100000\ncells_y = 100000\n",
        "grid"
    ),
    config!("cells_x 1.5", "[grid]\ncells_x = 1.5\n", "grid.cells_x"),
    // [agent]
    config!("alpha 0", "[agent]\nalpha = 0.0\n", "agent.alpha"),
    config!("alpha -1", "[agent]\nalpha = -1.0\n", "agent.alpha"),
    config!("alpha 2", "[agent]\nalpha = 2.0\n", "agent.alpha"),
    config!("alpha nan", "[agent]\nalpha = nan\n", "agent.alpha"),
    config!("alpha inf", "[agent]\nalpha = inf\n", "agent.alpha"),
    config!(
        "alpha a string",
        "[agent]\nalpha = \"high\"\n",
        "agent.alpha"
    ),
    config!("gamma 1", "[agent]\ngamma = 1.0\n", "agent.gamma"),
    config!("gamma -0.5", "[agent]\ngamma = -0.5\n", "agent.gamma"),
    config!("gamma nan", "[agent]\ngamma = nan\n", "agent.gamma"),
    config!("gamma inf", "[agent]\ngamma = inf\n", "agent.gamma"),
    config!("epsilon -1", "[agent]\nepsilon = -1.0\n", "agent.epsilon"),
    config!("epsilon 2", "[agent]\nepsilon = 2.0\n", "agent.epsilon"),
    config!("epsilon nan", "[agent]\nepsilon = nan\n", "agent.epsilon"),
    config!("unknown agent field", "[agent]\nlambda = 0.9\n", "lambda"),
    // [method]
    config!("method kind", "[method]\nkind = \"bogus\"\n", "method"),
    config!(
        "dyna planning_steps 1e9",
        "[method]\nkind = \"dyna\"\nplanning_steps = 1000000000\n[method.model]\noutcomes = 10\nplanning_alpha = 1.0\n",
        "method.planning_steps"
    ),
    config!(
        "ps planning_steps i64::MAX",
        "[method]\nkind = \"ps\"\nplanning_steps = 9223372036854775807\n[method.model]\noutcomes = 10\nplanning_alpha = 1.0\n[method.sweep]\nqueue_capacity = 100\nthreshold = 0.001\n",
        "method.planning_steps"
    ),
    config!(
        "dyna planning_steps -1",
        "[method]\nkind = \"dyna\"\nplanning_steps = -1\n[method.model]\noutcomes = 10\nplanning_alpha = 1.0\n",
        "planning_steps"
    ),
    config!(
        "dyna without planning_steps",
        "[method]\nkind = \"dyna\"\n[method.model]\noutcomes = 10\nplanning_alpha = 1.0\n",
        "planning_steps"
    ),
    config!(
        "outcomes 0",
        "[method]\nkind = \"dyna\"\nplanning_steps = 5\n[method.model]\noutcomes = 0\nplanning_alpha = 1.0\n",
        "method.outcomes"
    ),
    config!(
        "outcomes 256",
        "[method]\nkind = \"dyna\"\nplanning_steps = 5\n[method.model]\noutcomes = 256\nplanning_alpha = 1.0\n",
        "method.outcomes"
    ),
    config!(
        "planning_alpha 0",
        "[method]\nkind = \"dyna\"\nplanning_steps = 5\n[method.model]\noutcomes = 10\nplanning_alpha = 0.0\n",
        "method.planning_alpha"
    ),
    config!(
        "planning_alpha 2",
        "[method]\nkind = \"dyna\"\nplanning_steps = 5\n[method.model]\noutcomes = 10\nplanning_alpha = 2.0\n",
        "method.planning_alpha"
    ),
    config!(
        "planning_alpha nan",
        "[method]\nkind = \"dyna\"\nplanning_steps = 5\n[method.model]\noutcomes = 10\nplanning_alpha = nan\n",
        "method.planning_alpha"
    ),
    config!(
        "queue_capacity 0",
        "[method]\nkind = \"ps\"\nplanning_steps = 5\n[method.model]\noutcomes = 10\nplanning_alpha = 1.0\n[method.sweep]\nqueue_capacity = 0\nthreshold = 0.001\n",
        "method.queue_capacity"
    ),
    config!(
        "queue_capacity 1e10",
        "[method]\nkind = \"ps\"\nplanning_steps = 5\n[method.model]\noutcomes = 10\nplanning_alpha = 1.0\n[method.sweep]\nqueue_capacity = 10000000000\nthreshold = 0.001\n",
        "method.queue_capacity"
    ),
    config!(
        "threshold -1",
        "[method]\nkind = \"ps\"\nplanning_steps = 5\n[method.model]\noutcomes = 10\nplanning_alpha = 1.0\n[method.sweep]\nqueue_capacity = 100\nthreshold = -1.0\n",
        "method.threshold"
    ),
    config!(
        "threshold inf",
        "[method]\nkind = \"ps\"\nplanning_steps = 5\n[method.model]\noutcomes = 10\nplanning_alpha = 1.0\n[method.sweep]\nqueue_capacity = 100\nthreshold = inf\n",
        "method.threshold"
    ),
    config!(
        "threshold nan",
        "[method]\nkind = \"ps\"\nplanning_steps = 5\n[method.model]\noutcomes = 10\nplanning_alpha = 1.0\n[method.sweep]\nqueue_capacity = 100\nthreshold = nan\n",
        "method.threshold"
    ),
    config!(
        "threshold 1e300",
        "[method]\nkind = \"ps\"\nplanning_steps = 5\n[method.model]\noutcomes = 10\nplanning_alpha = 1.0\n[method.sweep]\nqueue_capacity = 100\nthreshold = 1e300\n",
        "method.threshold"
    ),
    config!(
        "threshold 3",
        "[method]\nkind = \"ps\"\nplanning_steps = 5\n[method.model]\noutcomes = 10\nplanning_alpha = 1.0\n[method.sweep]\nqueue_capacity = 100\nthreshold = 3.0\n",
        "method.threshold"
    ),
    // [reward]
    config!("reward rule", "[reward]\nrule = \"bogus\"\n", "reward"),
    config!(
        "cone 0 degrees",
        "[reward]\nrule = \"cone\"\nhalf_angle_deg = 0.0\n",
        "reward.half_angle_deg"
    ),
    config!(
        "cone 90 degrees",
        "[reward]\nrule = \"cone\"\nhalf_angle_deg = 90.0\n",
        "reward.half_angle_deg"
    ),
    config!(
        "cone nan",
        "[reward]\nrule = \"cone\"\nhalf_angle_deg = nan\n",
        "reward.half_angle_deg"
    ),
    config!(
        "cone -5",
        "[reward]\nrule = \"cone\"\nhalf_angle_deg = -5.0\n",
        "reward.half_angle_deg"
    ),
    config!(
        "cone without its angle",
        "[reward]\nrule = \"cone\"\n",
        "half_angle_deg"
    ),
    // [training]
    config!("window 0", "[training]\nwindow = 0\n", "training.window"),
    config!("window -1", "[training]\nwindow = -1\n", "training.window"),
    // Garbled config files.
    config!("not TOML", "this is not toml at all\n", "c.toml:1"),
    config!("an unclosed header", "[world\nwidth = 10.0\n", "c.toml:1"),
    config!("binary junk", "\u{1}\u{2}\u{0}\u{7f}junk", "c.toml:1"),
    config!("an unknown table", "[bogus]\nx = 1\n", "bogus"),
    config!(
        "a duplicate key",
        "[world]\nwidth = 10.0\nwidth = 20.0\n",
        "width"
    ),
    config!("a world field at the top", "width = 10.0\n", "width"),
    // Launch files.
    launch!(
        "backoff_ms past i64",
        "backoff_ms = 9223372036854775807\n",
        "process[1].backoff_ms"
    ),
    launch!(
        "backoff_ms -1",
        "backoff_ms = -1\n",
        "process[1].backoff_ms"
    ),
    launch!(
        "max_backoff_ms float",
        "max_backoff_ms = 1e3\n",
        "process[1].max_backoff_ms"
    ),
    launch!(
        "max_restarts -1",
        "max_restarts = -1\n",
        "process[1].max_restarts"
    ),
    launch!(
        "max_restarts 1e9",
        "max_restarts = 1000000000\n",
        "process[1].max_restarts"
    ),
    launch!(
        "healthy_after_s inf",
        "healthy_after_s = inf\n",
        "process[1].healthy_after_s"
    ),
    launch!(
        "healthy_after_s nan",
        "healthy_after_s = nan\n",
        "process[1].healthy_after_s"
    ),
    launch!(
        "ready_timeout_s 0",
        "ready_timeout_s = 0.0\n",
        "process[1].ready_timeout_s"
    ),
    launch!(
        "ready_timeout_s 1e300",
        "ready_timeout_s = 1e300\n",
        "process[1].ready_timeout_s"
    ),
    launch!(
        "restart_window_s -1",
        "restart_window_s = -1.0\n",
        "process[1].restart_window_s"
    ),
    launch!(
        "a 300-byte ready name",
        "ready = [\"{LONG}\"]\n",
        "process[1].ready"
    ),
    launch!(
        "an empty ready name",
        "ready = [\"\"]\n",
        "process[1].ready"
    ),
    launch!("restart policy", "restart = \"sometimes\"\n", "restart"),
    launch!("no CPUs", "cpus = []\n", "process[1].cpus"),
    launch!("CPU 9999", "cpus = [9999]\n", "process[1].cpus"),
    launch!("priority 1000", "priority = 1000\n", "process[1].priority"),
    launch!("an unknown field", "colour = \"red\"\n", "colour"),
    launch!(
        "a program that is no file",
        "args = []\n[[process]]\nname = \"third\"\nprogram = \"/no/such/program\"\n",
        "process[2].program"
    ),
    launch!(
        "a second supervisor",
        "[[process]]\nname = \"third\"\nprogram = \"pushq-supervisor\"\n",
        "supervisor"
    ),
    launch!(
        "a duplicate name",
        "[[process]]\nname = \"first\"\nprogram = \"sh\"\n",
        "process[2].name"
    ),
    launch!(
        "a bad name",
        "[[process]]\nname = \"a b\"\nprogram = \"sh\"\n",
        "process[2].name"
    ),
    launch!(top "status_interval_s 1e-6", "status_interval_s = 1e-6\n", "status_interval_s"),
    launch!(top "status_interval_s nan", "status_interval_s = nan\n", "status_interval_s"),
    launch!(top "grace_period_s -1", "grace_period_s = -1.0\n", "grace_period_s"),
    launch!(top "grace_period_s inf", "grace_period_s = inf\n", "grace_period_s"),
    launch!(top "a domain name", "domain = \"a b\"\n", "domain"),
    launch!(top "garbled", "[[process\n", "l.toml:1"),
    Case {
        what: "a launch file with no process",
        bin: "pushq-supervisor",
        args: LAUNCH,
        files: &[("l.toml", "status_interval_s = 1.0\n")],
        table: None,
        names: "process",
    },
    // Missing or wrong paths.
    flag!(
        "train: no config",
        "pushq-learner",
        ["train", "--quiet", "--config", "nope.toml"],
        "nope.toml"
    ),
    Case {
        what: "train: a config that is a folder",
        bin: "pushq-learner",
        args: &["train", "--quiet", "--config", "folder"],
        files: &[("folder/", "")],
        table: None,
        names: "folder",
    },
    flag!(
        "train: no init table",
        "pushq-learner",
        ["train", "--quiet", "--init", "nope"],
        "nope"
    ),
    Case {
        what: "train: an init folder without a table",
        bin: "pushq-learner",
        args: &["train", "--quiet", "--init", "folder"],
        files: &[("folder/", "")],
        table: None,
        names: "folder/q.npy",
    },
    Case {
        what: "train: --out under a file",
        bin: "pushq-learner",
        args: &["train", "--quiet", "--steps", "10", "--out", "file/sub"],
        files: &[("file", "")],
        table: None,
        names: "file/sub",
    },
    flag!(
        "reproduce: no config",
        "pushq-learner",
        ["reproduce", "--quiet", "--config", "nope.toml"],
        "nope.toml"
    ),
    flag!(
        "run: no table",
        "pushq-learner",
        ["run", "--domain", "bad-input-case", "--table", "nope"],
        "nope"
    ),
    flag!(
        "restore: no learner folder",
        "pushq-learner",
        ["restore", "--out", "nope"],
        "nope"
    ),
    flag!(
        "policy: no table",
        "pushq-learner",
        ["policy", "--table", "nope"],
        "nope"
    ),
    flag!(
        "sim: no config",
        "pushq-sim",
        ["--domain", "bad-input-case", "--config", "nope.toml"],
        "nope.toml"
    ),
    flag!(
        "sim: no camera file",
        "pushq-sim",
        ["--domain", "bad-input-case", "--camera", "nope.toml"],
        "nope.toml"
    ),
    flag!(
        "tracker: no video",
        "pushq-tracker",
        ["offline", "--input", "nope.mp4", "--out", "o.csv"],
        "nope.mp4"
    ),
    flag!(
        "tracker: no calibration",
        "pushq-tracker",
        [
            "offline",
            "--input",
            "x.mp4",
            "--out",
            "o.csv",
            "--calibration",
            "nope.toml"
        ],
        "nope.toml"
    ),
    flag!(
        "calibrate: no points",
        "pushq-calibrate",
        ["points", "nope.toml"],
        "nope.toml"
    ),
    flag!(
        "calibrate: no reference input",
        "pushq-calibrate",
        ["reference", "--input", "nope.png"],
        "nope.png"
    ),
    flag!(
        "profile: no samples",
        "pushq-profile",
        ["plot", "--csv", "nope.csv", "--out", "p.png"],
        "nope.csv"
    ),
    flag!(
        "record compare: no recording",
        "pushq-record",
        ["compare", "--recording", "nope"],
        "nope"
    ),
    flag!(
        "supervisor: no launch file",
        "pushq-supervisor",
        ["nope.toml"],
        "nope.toml"
    ),
    Case {
        what: "supervisor: a launch file that is a folder",
        bin: "pushq-supervisor",
        args: &["folder"],
        files: &[("folder/", "")],
        table: None,
        names: "folder",
    },
    Case {
        what: "calibrate: garbled points",
        bin: "pushq-calibrate",
        args: &["points", "p.toml"],
        files: &[("p.toml", "[[point]]\npx = [1.0]\n")],
        table: None,
        names: "p.toml",
    },
    Case {
        what: "profile: a garbled samples file",
        bin: "pushq-profile",
        args: &["plot", "--csv", "s.csv", "--out", "p.png"],
        files: &[("s.csv", "not,a,samples\nfile\n")],
        table: None,
        names: "s.csv",
    },
    Case {
        what: "sim: a garbled camera file",
        bin: "pushq-sim",
        args: &["--domain", "bad-input-case", "--camera", "cam.toml"],
        files: &[("cam.toml", "profile = \"realistic\"\nblur = \"much\"\n")],
        table: None,
        names: "cam.toml",
    },
    Case {
        what: "sim: a config with a bad world",
        bin: "pushq-sim",
        args: &["--domain", "bad-input-case", "--config", "c.toml"],
        files: &[("c.toml", "[world]\nwidth = nan\n")],
        table: None,
        names: "world.width",
    },
    // Damaged tables.
    table!("a table of noise", Damage::Garbage, "t/q.npy"),
    table!("a table cut in half", Damage::Truncated, "t/q.npy"),
    table!("an empty table", Damage::Empty, "t/q.npy"),
    table!(
        "an all-NaN table with its checksum",
        Damage::AllNan,
        "t/q.npy"
    ),
    table!("garbled metadata", Damage::MetaGarbled, "t/meta.toml"),
    table!("no metadata", Damage::MetaMissing, "t/meta.toml"),
    table!("no q.npy", Damage::NpyMissing, "t/"),
    // Flags whose values are not numbers.
    flag!(
        "learner --method",
        "pushq-learner",
        ["train", "--method", "bogus"],
        "--method"
    ),
    flag!(
        "learner --figures",
        "pushq-learner",
        ["reproduce", "--figures", "fig99"],
        "--figures"
    ),
    flag!(
        "learner --fresh with --table",
        "pushq-learner",
        ["run", "--fresh", "--table", "x"],
        "--fresh"
    ),
    flag!(
        "learner: an unknown flag",
        "pushq-learner",
        ["train", "--bogus"],
        "--bogus"
    ),
    flag!("sim --pace", "pushq-sim", ["--pace", "bogus"], "--pace"),
    flag!("sim --stage", "pushq-sim", ["--stage", "bogus"], "--stage"),
    flag!(
        "sim --stage-set",
        "pushq-sim",
        ["--domain", "bad-input-case", "--stage-set", "garbage"],
        "--stage-set"
    ),
    flag!("sim --domain", "pushq-sim", ["--domain", "a b"], "a b"),
    flag!(
        "motor --axes",
        "pushq-motor",
        ["--dry-run", "--axes", "bogus"],
        "--axes"
    ),
    flag!(
        "motor --protocol",
        "pushq-motor",
        ["--dry-run", "--protocol", "bogus"],
        "--protocol"
    ),
    flag!(
        "view --bind",
        "pushq-view",
        ["--save", "v.rrd", "--bind", "not-an-address"],
        "--bind"
    ),
    flag!(
        "view: nothing to log to",
        "pushq-view",
        ["--domain", "bad-input-case"],
        "--save"
    ),
    flag!(
        "record --format",
        "pushq-record",
        ["--out", "r", "--format", "bogus"],
        "--format"
    ),
    flag!(
        "record: no --out",
        "pushq-record",
        ["--domain", "bad-input-case"],
        "--out"
    ),
    flag!(
        "tracker --plane-mm",
        "pushq-tracker",
        ["--domain", "bad-input-case", "--plane-mm", "bogus"],
        "--plane-mm"
    ),
    flag!(
        "tracker offline: no --input",
        "pushq-tracker",
        ["offline", "--out", "o.csv"],
        "--input"
    ),
    flag!(
        "grbl-sim --set",
        "pushq-grbl-sim",
        ["--set", "garbage"],
        "--set"
    ),
    flag!(
        "grbl-sim --set -5",
        "pushq-grbl-sim",
        ["--set", "110=-5"],
        "--set"
    ),
    flag!(
        "capture --pace",
        "pushq-capture",
        ["--pace", "bogus"],
        "--pace"
    ),
    flag!(
        "capture --format",
        "pushq-capture",
        ["--format", "bogus"],
        "--format"
    ),
    flag!(
        "profile --domain",
        "pushq-profile",
        ["--domain", "a b"],
        "a b"
    ),
];
