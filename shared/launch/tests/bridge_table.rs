//! The `[bridge]` table: the shipped host files become pushq-bridge's flags, and each bad
//! field is one line naming the file, its position and `bridge.<field>`.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};

use pushq_launch::{LaunchFile, ProgramLookup, Service};

/// A folder with executable stand-ins named as the pipeline's binaries.
fn stand_ins() -> (tempfile::TempDir, ProgramLookup) {
    let bin = tempfile::tempdir().unwrap();
    for name in [
        "pushq-sim",
        "pushq-capture",
        "pushq-tracker",
        "pushq-bridge",
        "pushq-motor",
        "pushq-learner",
    ] {
        let path = bin.path().join(name);
        std::fs::write(&path, "#!/bin/sh\n").unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    let lookup = ProgramLookup::new(vec![bin.path().to_path_buf()], None);
    (bin, lookup)
}

fn bridge_args(launch: &LaunchFile) -> String {
    let p = launch
        .processes
        .iter()
        .find(|p| p.program.ends_with("pushq-bridge"))
        .expect("a bridge process");
    p.args.join(" ")
}

#[test]
fn the_shipped_host_files_give_the_bridge_its_flags() {
    let (_bin, lookup) = stand_ins();
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../launch");
    for (file, args) in [
        (
            "rig-host.toml",
            "--rig rig1 --out state,motor --in command,stats --listen tcp/127.0.0.1:7447",
        ),
        (
            "sim-rig-host.toml",
            "--rig rig1 --out state,motor --in command,stats --listen tcp/127.0.0.1:7447",
        ),
        (
            "learner-host.toml",
            "--rig rig1 --out command,stats --in state,motor --connect tcp/127.0.0.1:7447",
        ),
    ] {
        let launch = LaunchFile::load(&dir.join(file), &lookup).unwrap();
        assert_eq!(bridge_args(&launch), args, "{file}");
        let table = launch.bridge.as_ref().unwrap();
        assert_eq!(table.rig, "rig1");
        assert!(!table.insecure && table.tls.is_none(), "{file}");
    }
}

/// `text` with a bridge process after it, loaded: the launch file or its one-line error.
fn load(dir: &Path, text: &str, process_args: &str) -> Result<LaunchFile, String> {
    let (_bin, lookup) = stand_ins();
    let path = dir.join("host.toml");
    let full = format!(
        "{text}\n[[process]]\nname = \"bridge\"\nprogram = \"pushq-bridge\"\nargs = [{process_args}]\n"
    );
    std::fs::write(&path, full).unwrap();
    LaunchFile::load(&path, &lookup).map_err(|e| e.to_string())
}

fn rejected(dir: &Path, text: &str, process_args: &str, at: &str, says: &str) {
    let err = load(dir, text, process_args).expect_err("rejected");
    let file = dir.join("host.toml");
    assert!(!err.contains('\n'), "{err}");
    assert!(
        err.starts_with(&format!("{}:{at}: ", file.display())),
        "expected {at}: {err}"
    );
    assert!(err.contains(says), "expected {says:?}: {err}");
}

#[test]
fn each_bad_field_is_named_with_its_line() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let table = |rest: &str| format!("[bridge]\nout = [\"state\"]\n{rest}");
    rejected(
        d,
        &table("listen = [\"tcp/192.0.2.10:7447\"]"),
        "",
        "3:11: bridge.listen",
        "endpoint tcp/192.0.2.10:7447: plain TCP off loopback lets anyone on that network \
         move the stage; refused unless insecure = true",
    );
    rejected(
        d,
        &table("connect = [\"tls/192.0.2.10:7447\"]"),
        "",
        "3:12: bridge.connect",
        "TLS needs this host's certificate, its key and the CA: tls_cert, tls_key, tls_ca",
    );
    rejected(
        d,
        &table("colour = \"red\""),
        "",
        "3:1: bridge.colour",
        "unknown field `colour`",
    );
    rejected(
        d,
        &table("insecure = \"yes\""),
        "",
        "3:12: bridge.insecure",
        "expected",
    );
    rejected(
        d,
        "[bridge]\nout = [\"frames\"]",
        "",
        "2:8: bridge.out",
        "service \"frames\": expected one of state, command, motor, stats, truth",
    );
    rejected(
        d,
        "[bridge]\nout = [\"state\"]\nin = [\"command\", \"state\"]",
        "",
        "3:18: bridge.in",
        "service pushq/state: both outgoing and incoming",
    );
    rejected(
        d,
        &table("tls_cert = \"rig.crt\""),
        "",
        "3:12: bridge",
        "expected all three of tls_cert, tls_key and tls_ca, or none",
    );
    rejected(
        d,
        &table("tls_cert = \"/nonexistent/rig.crt\"\ntls_key = \"k\"\ntls_ca = \"c\""),
        "",
        "3:12: bridge.tls_cert",
        "TLS certificate /nonexistent/rig.crt: No such file",
    );
    rejected(
        d,
        &table("rig = \"a/b\""),
        "",
        "3:7: bridge.rig",
        "rig \"a/b\": expected 1-32 characters",
    );
    rejected(
        d,
        &table(""),
        "\"--lease-ms\", \"500\", \"--out\", \"motor\"",
        "5:8: process[0].args",
        "--out is said by the [bridge] table: say it there only",
    );
    rejected(d, "[bridge]\n", "", "1:1: bridge", "at least one service");
}

#[test]
fn insecure_and_tls_are_said_in_so_many_words() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let launch = load(
        d,
        "[bridge]\nout = [\"state\"]\nlisten = [\"tcp/192.0.2.10:7447\"]\ninsecure = true",
        "\"--lease-ms\", \"500\"",
    )
    .unwrap();
    assert_eq!(
        bridge_args(&launch),
        "--lease-ms 500 --rig rig --out state --listen tcp/192.0.2.10:7447 --insecure"
    );
    let pem = |name: &str, label: &str| {
        let p: PathBuf = d.join(name);
        std::fs::write(
            &p,
            format!("-----BEGIN {label}-----\n-----END {label}-----\n"),
        )
        .unwrap();
        p.display().to_string()
    };
    let (cert, key, ca) = (
        pem("rig.crt", "CERTIFICATE"),
        pem("rig.key", "PRIVATE KEY"),
        pem("ca.crt", "CERTIFICATE"),
    );
    let launch = load(
        d,
        &format!(
            "[bridge]\nrig = \"rig1\"\nin = [\"command\"]\nout = [\"state\", \"motor\"]\n\
             listen = [\"tls/192.0.2.10:7447\"]\n\
             tls_cert = \"{cert}\"\ntls_key = \"{key}\"\ntls_ca = \"{ca}\""
        ),
        "",
    )
    .unwrap();
    assert_eq!(
        bridge_args(&launch),
        format!(
            "--rig rig1 --out state,motor --in command --listen tls/192.0.2.10:7447 \
             --tls-cert {cert} --tls-key {key} --tls-ca {ca}"
        )
    );
    assert_eq!(
        launch.bridge.unwrap().outgoing,
        [Service::State, Service::Motor]
    );
}

#[test]
fn a_table_needs_exactly_one_bridge_process() {
    let (_bin, lookup) = stand_ins();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("host.toml");
    std::fs::write(
        &path,
        "[bridge]\nout = [\"state\"]\n\n[[process]]\nname = \"sim\"\nprogram = \"pushq-sim\"\n",
    )
    .unwrap();
    let err = LaunchFile::load(&path, &lookup).unwrap_err().to_string();
    assert!(
        err.starts_with(&format!(
            "{}:1:1: bridge: no [[process]] runs pushq-bridge",
            path.display()
        )),
        "{err}"
    );
}
