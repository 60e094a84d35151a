//! Every shipped launch file (launch/*.toml) loads with the real binaries, and each of its
//! processes accepts its arguments: `program ARGS --help` exits 0 only when clap parsed
//! every argument before `--help`, so a renamed or misspelt option fails here, not on a rig.

use std::path::Path;

use pushq_e2e::bin;
use pushq_launch::{LaunchFile, ProgramLookup};

#[test]
fn every_launch_file_loads_and_its_arguments_parse() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let bins = bin("pushq-supervisor")
        .parent()
        .expect("target/release")
        .to_path_buf();
    let lookup = ProgramLookup::new(vec![bins], None);
    let mut checked = Vec::new();
    for entry in std::fs::read_dir(root.join("launch")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "toml") {
            continue;
        }
        let launch =
            LaunchFile::load(&path, &lookup).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        for p in &launch.processes {
            let out = std::process::Command::new(&p.program)
                .args(&p.args)
                .arg("--help")
                .output()
                .unwrap_or_else(|e| panic!("{}: {}: {e}", path.display(), p.name));
            assert!(
                out.status.success(),
                "{}: process {:?}: {} {:?} is refused: {}",
                path.display(),
                p.name,
                p.program.display(),
                p.args,
                String::from_utf8_lossy(&out.stderr)
            );
        }
        checked.push(path.file_name().unwrap().to_string_lossy().to_string());
    }
    checked.sort();
    for expected in ["hardware.toml", "replay.toml", "sim.toml", "sim-fast.toml"] {
        assert!(checked.iter().any(|c| c == expected), "{checked:?}");
    }
}
