//! The foreign-language client of docs/messages.md, run as written: the Python snippet
//! (python/pushq.py over iceoryx2 0.10 from PyPI, in the venv `launch/test` creates at
//! target/pyenv) reads states and, zero-copy with numpy, frames of a real sim + tracker,
//! so the documented layouts and python/pushq.py stay true.

use std::process::{Command, Stdio};
use std::time::Duration;

use pushq_e2e::{DomainProcesses, bin, unique_domain, wait_with_limit};

/// The venv `launch/test` creates; PUSHQ_PYTHON overrides it.
fn python() -> std::path::PathBuf {
    if let Some(p) = std::env::var_os("PUSHQ_PYTHON") {
        return p.into();
    }
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let py = root.join("target/pyenv/bin/python");
    assert!(
        py.exists(),
        "{} missing: run ./launch/test (it creates the venv with iceoryx2==0.10.0)",
        py.display()
    );
    py
}

/// The first ```python block of docs/messages.md.
fn documented_snippet() -> String {
    let doc = include_str!("../docs/messages.md");
    let start = doc
        .find("```python\n")
        .expect("a python block in docs/messages.md")
        + 10;
    let len = doc[start..].find("```").expect("end of the python block");
    doc[start..start + len].to_string()
}

#[test]
fn the_documented_python_client_reads_live_states() {
    let domain = unique_domain("py");
    let snippet = documented_snippet();
    // Only the domain and the endless loop change: the rest runs as the reader copies it.
    assert!(snippet.contains("pushq.node(\"mydomain\")"), "{snippet}");
    assert!(snippet.contains("while True:"), "{snippet}");
    let script = snippet
        .replace(
            "pushq.node(\"mydomain\")",
            &format!("pushq.node(\"{domain}\")"),
        )
        .replace("while True:", "for _ in range(20):");

    let spawn = |name: &str, args: &[&str]| {
        Command::new(bin(name))
            .args(args)
            .env("PUSHQ_DOMAIN", &domain)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start")
    };
    let mut pipeline = DomainProcesses::new(&domain);
    pipeline.push(spawn("pushq-sim", &["--pace", "realtime", "--fps", "50"]));
    pipeline.push(spawn("pushq-tracker", &[]));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("client.py");
    std::fs::write(&path, script).unwrap();
    // From the repository root, where the snippet's sys.path entry "python" points.
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut client = Command::new(python())
        .arg(&path)
        .current_dir(&root)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start python");
    let status = wait_with_limit(&mut client, Duration::from_secs(60));
    let out = client.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // Lines "frame_seq ball_count" and "frame seq height width mean".
    let (frames, states): (Vec<&str>, Vec<&str>) =
        stdout.lines().partition(|l| l.starts_with("frame "));
    let rows: Vec<(u64, u32)> = states
        .iter()
        .map(|l| {
            let mut it = l.split_whitespace().map(|x| x.parse::<u64>().unwrap());
            (it.next().unwrap(), it.next().unwrap() as u32)
        })
        .collect();
    assert!(rows.len() >= 10, "{stdout}");
    assert!(
        rows.windows(2).all(|w| w[1].0 > w[0].0),
        "seq increases: {stdout}"
    );
    // The sim's default world has 10 balls.
    assert!(rows.iter().all(|r| r.1 == 10), "10 balls tracked: {stdout}");
    // The zero-copy view has the sim's default 768 x 576 and shows a picture, not zeros.
    assert!(!frames.is_empty(), "no frame read: {stdout}");
    for f in &frames {
        let v: Vec<u64> = f[6..]
            .split_whitespace()
            .map(|x| x.parse().unwrap())
            .collect();
        assert_eq!(v[1..3], [576, 768], "{f}");
        assert!((10..=245).contains(&v[3]), "mean grey {}: {f}", v[3]);
    }
    let left = pipeline.stop();
    assert!(left.is_empty(), "files of domain {domain} left: {left:?}");
}
