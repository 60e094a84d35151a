//! Launch-file parsing: a full file is read into the model, and every kind of bad input is
//! rejected with one line naming the file, the position, the field and what was expected.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use pushq_launch::{DomainChoice, LaunchFile, ProgramLookup, RestartPolicy};

fn lookup() -> ProgramLookup {
    ProgramLookup::new(vec![], std::env::var_os("PATH"))
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

/// Loads `text` and returns the rejection, checked to be one line starting with the file.
fn reject(text: &str) -> (String, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "bad.toml", text);
    let err = LaunchFile::load(&path, &lookup())
        .expect_err("the launch file should be rejected")
        .to_string();
    assert!(!err.contains('\n'), "not one line: {err:?}");
    assert!(
        err.starts_with(&format!("{}:", path.display())),
        "does not name the file: {err}"
    );
    (err, path)
}

fn assert_at(err: &str, path: &Path, line: usize, field: &str) {
    let prefix = format!("{}:{line}:", path.display());
    assert!(err.starts_with(&prefix), "expected {prefix}COL, got {err}");
    assert!(
        err.contains(&format!(": {field}: ")),
        "expected field {field}: {err}"
    );
}

#[test]
fn full_launch_file_is_read_with_defaults() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(
        dir.path(),
        "sim.toml",
        r#"
domain = "auto"
status_interval_s = 2.5
grace_period_s = 0

[[process]]
name = "sim"
program = "sh"
args = ["--pace", "realtime"]
ready = ["pushq/frames"]
restart = "on-failure"
max_restarts = 5
backoff_ms = 100

[[process]]
name = "learner"
program = "sh"
"#,
    );
    let launch = LaunchFile::load(&path, &lookup()).unwrap();
    assert_eq!(launch.domain, DomainChoice::Auto);
    assert_eq!(launch.status_interval, Duration::from_millis(2500));
    assert_eq!(launch.grace_period, Duration::ZERO);
    assert_eq!(launch.processes.len(), 2);
    let sim = &launch.processes[0];
    assert_eq!(sim.name, "sim");
    assert!(sim.program.ends_with("sh") && sim.program.is_absolute());
    assert_eq!(sim.args, ["--pace", "realtime"]);
    assert_eq!(sim.ready, ["pushq/frames"]);
    assert_eq!(sim.ready_timeout, Duration::from_secs(10));
    assert_eq!(sim.restart, RestartPolicy::OnFailure);
    assert_eq!(sim.max_restarts, 5);
    assert_eq!(sim.backoff, Duration::from_millis(100));
    let learner = &launch.processes[1];
    assert_eq!(learner.restart, RestartPolicy::Never);
    assert!(learner.args.is_empty() && learner.ready.is_empty());
    assert_eq!(launch.resolve_domain(42), "sim-42");
}

#[test]
fn fixed_domain_is_kept() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(
        dir.path(),
        "x.toml",
        "domain = \"bench_1\"\n[[process]]\nname = \"a\"\nprogram = \"sh\"\n",
    );
    let launch = LaunchFile::load(&path, &lookup()).unwrap();
    assert_eq!(launch.resolve_domain(7), "bench_1");
}

#[test]
fn program_paths_are_relative_to_the_launch_file_folder() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("bin")).unwrap();
    let script = write(dir.path(), "bin/tool", "#!/bin/sh\n");
    std::fs::set_permissions(&script, std::fs::Permissions::from_mode(0o755)).unwrap();
    let path = write(
        dir.path(),
        "l.toml",
        "[[process]]\nname = \"t\"\nprogram = \"bin/tool\"\n",
    );
    let launch = LaunchFile::load(&path, &lookup()).unwrap();
    assert_eq!(launch.processes[0].program, script.canonicalize().unwrap());
}

#[test]
fn bare_names_are_found_in_the_first_folders_before_path() {
    let dir = tempfile::tempdir().unwrap();
    let mine = write(dir.path(), "sh", "#!/bin/sh\n");
    std::fs::set_permissions(&mine, std::fs::Permissions::from_mode(0o755)).unwrap();
    let lookup = ProgramLookup::new(vec![dir.path().to_path_buf()], std::env::var_os("PATH"));
    let path = write(
        dir.path(),
        "l.toml",
        "[[process]]\nname = \"t\"\nprogram = \"sh\"\n",
    );
    let launch = LaunchFile::load(&path, &lookup).unwrap();
    assert_eq!(launch.processes[0].program, mine);
}

#[test]
fn unknown_program_is_rejected() {
    let (err, path) = reject("[[process]]\nname = \"sim\"\nprogram = \"pushq-no-such-program\"\n");
    assert_at(&err, &path, 3, "process[0].program");
    assert!(err.contains("not found") && err.contains("PATH"), "{err}");
}

#[test]
fn missing_program_path_is_rejected() {
    let (err, path) = reject("[[process]]\nname = \"sim\"\nprogram = \"../bin/nothing-here\"\n");
    assert_at(&err, &path, 3, "process[0].program");
    assert!(err.contains("no such file"), "{err}");
}

#[test]
fn non_executable_program_is_rejected() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), "data.txt", "not a program");
    let path = write(
        dir.path(),
        "l.toml",
        "[[process]]\nname = \"t\"\nprogram = \"./data.txt\"\n",
    );
    let err = LaunchFile::load(&path, &lookup()).unwrap_err().to_string();
    assert_at(&err, &path, 3, "process[0].program");
    assert!(err.contains("executable"), "{err}");
}

#[test]
fn unreadable_launch_file_is_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("missing.toml");
    let err = LaunchFile::load(&path, &lookup()).unwrap_err().to_string();
    assert!(err.starts_with(&format!("{}: ", path.display())), "{err}");
    assert!(err.contains("cannot read"), "{err}");
    assert!(!err.contains('\n'));
}

#[test]
fn missing_field_is_rejected() {
    let (err, _) = reject("[[process]]\nname = \"sim\"\nargs = []\n");
    assert!(err.contains(": process[0].program: "), "{err}");
    assert!(err.contains("missing field `program`"), "{err}");
}

#[test]
fn missing_field_in_the_second_process_names_it() {
    let (err, _) =
        reject("[[process]]\nname = \"a\"\nprogram = \"sh\"\n\n[[process]]\nprogram = \"sh\"\n");
    assert!(err.contains(": process[1].name: "), "{err}");
}

#[test]
fn wrong_type_is_rejected_with_its_position() {
    let (err, path) =
        reject("[[process]]\nname = \"sim\"\nprogram = \"sh\"\nmax_restarts = \"three\"\n");
    assert_at(&err, &path, 4, "process[0].max_restarts");
    assert!(err.contains(":4:16:"), "column of the value: {err}");
    assert!(err.contains("invalid type"), "{err}");
}

#[test]
fn wrong_type_at_top_level_is_rejected() {
    let (err, path) =
        reject("status_interval_s = \"2\"\n[[process]]\nname = \"a\"\nprogram = \"sh\"\n");
    assert_at(&err, &path, 1, "status_interval_s");
}

#[test]
fn wrong_type_inside_a_multi_line_array_names_the_array() {
    let (err, path) =
        reject("[[process]]\nname = \"a\"\nprogram = \"sh\"\nargs = [\n  \"-c\",\n  3,\n]\n");
    assert_at(&err, &path, 6, "process[0].args");
}

#[test]
fn negative_restart_count_is_rejected() {
    let (err, path) = reject("[[process]]\nname = \"a\"\nprogram = \"sh\"\nmax_restarts = -1\n");
    assert_at(&err, &path, 4, "process[0].max_restarts");
}

#[test]
fn bad_durations_are_rejected() {
    let (err, path) =
        reject("status_interval_s = 0\n[[process]]\nname = \"a\"\nprogram = \"sh\"\n");
    assert_at(&err, &path, 1, "status_interval_s");
    assert!(err.contains("from 0.1 to 3600, found 0"), "{err}");
    let (err, path) =
        reject("[[process]]\nname = \"a\"\nprogram = \"sh\"\nready_timeout_s = -2.0\n");
    assert_at(&err, &path, 4, "process[0].ready_timeout_s");
}

#[test]
fn duplicate_names_are_rejected() {
    let (err, path) = reject(
        "[[process]]\nname = \"sim\"\nprogram = \"sh\"\n\n[[process]]\nname = \"sim\"\nprogram = \"sh\"\n",
    );
    assert_at(&err, &path, 6, "process[1].name");
    assert!(err.contains("duplicate") && err.contains("line 2"), "{err}");
}

#[test]
fn restart_value_outside_the_list_is_rejected() {
    let (err, path) =
        reject("[[process]]\nname = \"sim\"\nprogram = \"sh\"\nrestart = \"sometimes\"\n");
    assert_at(&err, &path, 4, "process[0].restart");
    for allowed in ["never", "on-failure", "always"] {
        assert!(err.contains(allowed), "{err}");
    }
}

#[test]
fn unknown_field_is_rejected() {
    let (err, path) =
        reject("[[process]]\nname = \"sim\"\nprogram = \"sh\"\nrestrat = \"always\"\n");
    assert_at(&err, &path, 4, "process[0].restrat");
    assert!(err.contains("unknown field"), "{err}");
    let (err, path) = reject("colour = 1\n[[process]]\nname = \"a\"\nprogram = \"sh\"\n");
    assert_at(&err, &path, 1, "colour");
}

#[test]
fn bad_names_and_domains_are_rejected() {
    let (err, path) = reject("[[process]]\nname = \"my sim\"\nprogram = \"sh\"\n");
    assert_at(&err, &path, 2, "process[0].name");
    let (err, path) = reject("domain = \"../etc\"\n[[process]]\nname = \"a\"\nprogram = \"sh\"\n");
    assert_at(&err, &path, 1, "domain");
}

#[test]
fn a_launch_file_without_processes_is_rejected() {
    let (err, _) = reject("domain = \"auto\"\n");
    assert!(
        err.contains(": process: ") && err.contains("at least one"),
        "{err}"
    );
}

#[test]
fn syntax_errors_are_one_line_with_a_position() {
    let (err, path) = reject("[[process]]\nname = \"sim\nprogram = \"sh\"\n");
    assert!(err.starts_with(&format!("{}:2:", path.display())), "{err}");
}

#[test]
fn the_shipped_launch_files_parse() {
    // Stand-ins for the pipeline's binaries, which this crate's tests do not build.
    let bin = tempfile::tempdir().unwrap();
    for name in ["pushq-sim", "pushq-tracker", "pushq-learner"] {
        let path = write(bin.path(), name, "#!/bin/sh\n");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    let lookup = ProgramLookup::new(vec![bin.path().to_path_buf()], None);
    let launch_dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../launch");
    for file in ["sim.toml", "sim-fast.toml"] {
        let launch = LaunchFile::load(&launch_dir.join(file), &lookup).unwrap();
        let names: Vec<&str> = launch.processes.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(names, ["sim", "tracker", "learner"], "{file}");
        assert_eq!(launch.domain, DomainChoice::Auto);
        assert_eq!(launch.processes[2].args[0], "run", "{file}");
    }
}

#[test]
fn cpus_and_priority_are_read() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(
        dir.path(),
        "rt.toml",
        "[[process]]\nname = \"tracker\"\nprogram = \"sh\"\ncpus = [0]\npriority = 10\n\n[[process]]\nname = \"learner\"\nprogram = \"sh\"\n",
    );
    let launch = LaunchFile::load(&path, &lookup()).unwrap();
    assert_eq!(launch.processes[0].cpus, [0]);
    assert_eq!(launch.processes[0].priority, Some(10));
    assert!(launch.processes[1].cpus.is_empty());
    assert_eq!(launch.processes[1].priority, None);
}

#[test]
fn bad_cpus_and_priorities_are_rejected_with_their_field() {
    let head = "[[process]]\nname = \"tracker\"\nprogram = \"sh\"\n";
    let offline = pushq_launch::file::online_cpus().last().unwrap() + 1;
    for (line, field, expected) in [
        (
            "cpus = []".to_string(),
            "process[0].cpus",
            "at least one CPU",
        ),
        (format!("cpus = [{offline}]"), "process[0].cpus", "online"),
        ("cpus = [-1]".into(), "process[0].cpus", "online"),
        ("cpus = [0, 0]".into(), "process[0].cpus", "listed twice"),
        ("priority = 0".into(), "process[0].priority", "from 1 to 99"),
        (
            "priority = 100".into(),
            "process[0].priority",
            "from 1 to 99",
        ),
        (
            "priority = \"high\"".into(),
            "process[0].priority",
            "invalid type",
        ),
    ] {
        let (err, path) = reject(&format!("{head}{line}\n"));
        assert_at(&err, &path, 4, field);
        assert!(err.contains(expected), "{line}: {err}");
    }
}

#[test]
fn intervals_backoffs_and_budgets_out_of_their_range_are_rejected_by_name() {
    let head = "[[process]]\nname = \"a\"\nprogram = \"sh\"\n";
    let cases = [
        (
            "backoff_ms = 9223372036854775807",
            "process[0].backoff_ms",
            "expected 0 to 60000 ms, found 9223372036854775807",
        ),
        (
            "backoff_ms = -1",
            "process[0].backoff_ms",
            "expected 0 to 60000 ms, found -1",
        ),
        (
            "max_backoff_ms = 100",
            "process[0].max_backoff_ms",
            "expected 500 to 600000 ms (from backoff_ms), found 100",
        ),
        (
            "max_restarts = 1001",
            "process[0].max_restarts",
            "expected 0 to 1000 restarts, found 1001",
        ),
        (
            "restart_window_s = 1e300",
            "process[0].restart_window_s",
            "seconds from 1 to 86400, found 1e300",
        ),
        (
            "healthy_after_s = nan",
            "process[0].healthy_after_s",
            "seconds from 0.01 to 86400, found NaN",
        ),
        (
            "ready_timeout_s = inf",
            "process[0].ready_timeout_s",
            "seconds from 0.1 to 3600, found inf",
        ),
        (
            "ready_timeout_s = 1e-300",
            "process[0].ready_timeout_s",
            "found 1e-300",
        ),
    ];
    for (line, field, expected) in cases {
        let (err, path) = reject(&format!("{head}{line}\n"));
        assert_at(&err, &path, 4, field);
        assert!(err.contains(expected), "{line}: {err}");
    }
    for (line, expected) in [
        (
            "status_interval_s = 1e-6",
            "seconds from 0.1 to 3600, found 1e-6",
        ),
        ("grace_period_s = -1", "seconds from 0 to 600, found -1.0"),
        (
            "grace_period_s = 1e300",
            "seconds from 0 to 600, found 1e300",
        ),
    ] {
        let (err, path) = reject(&format!("{line}\n{head}"));
        assert_at(&err, &path, 1, line.split(' ').next().unwrap());
        assert!(err.contains(expected), "{line}: {err}");
    }
}

#[test]
fn the_backoff_cap_defaults_to_five_seconds_or_the_first_delay() {
    let dir = tempfile::tempdir().unwrap();
    let text = "[[process]]\nname = \"a\"\nprogram = \"sh\"\n\n[[process]]\nname = \"b\"\nprogram = \"sh\"\nbackoff_ms = 8000\n\n[[process]]\nname = \"c\"\nprogram = \"sh\"\nmax_backoff_ms = 2000\n";
    let path = write(dir.path(), "cap.toml", text);
    let launch = LaunchFile::load(&path, &lookup()).unwrap();
    let caps: Vec<u128> = launch
        .processes
        .iter()
        .map(|p| p.max_backoff.as_millis())
        .collect();
    assert_eq!(caps, [5000, 8000, 2000]);
}

#[test]
fn a_launch_file_may_not_start_the_supervisor() {
    let dir = tempfile::tempdir().unwrap();
    let fake = write(dir.path(), "pushq-supervisor", "#!/bin/sh\n");
    std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).unwrap();
    // By name, by path, and through a symbolic link of another name.
    std::os::unix::fs::symlink(&fake, dir.path().join("helper")).unwrap();
    let lookup = ProgramLookup::new(vec![dir.path().to_path_buf()], None);
    for program in ["pushq-supervisor", "./pushq-supervisor", "./helper"] {
        let path = write(
            dir.path(),
            "self.toml",
            &format!("[[process]]\nname = \"again\"\nprogram = \"{program}\"\n"),
        );
        let err = LaunchFile::load(&path, &lookup).unwrap_err().to_string();
        assert_at(&err, &path, 3, "process[0].program");
        assert!(
            err.contains("a launch file may not start a supervisor"),
            "{program}: {err}"
        );
    }
}

#[test]
fn ready_names_iceoryx2_would_refuse_are_rejected_at_the_file_check() {
    let head = "[[process]]\nname = \"a\"\nprogram = \"sh\"\n";
    let long = "s".repeat(300);
    let (err, path) = reject(&format!("{head}ready = [\"pushq/state\", \"{long}\"]\n"));
    assert_at(&err, &path, 4, "process[0].ready");
    assert!(
        err.contains("at most 255 bytes (iceoryx2's limit), found one of 300"),
        "{err}"
    );
    let (err, path) = reject(&format!("{head}ready = [\"iox2://pushq/state\"]\n"));
    assert_at(&err, &path, 4, "process[0].ready");
    assert!(err.contains("not a valid iceoryx2 service name"), "{err}");
    let (err, path) = reject(&format!("{head}ready = [\" \"]\n"));
    assert_at(&err, &path, 4, "process[0].ready");
    assert!(err.contains("empty"), "{err}");
}
