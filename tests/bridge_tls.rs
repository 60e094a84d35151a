//! The bridge's TLS with mutual authentication on loopback, with certificates made by
//! `openssl` as docs/bridge.md shows: a peer with a certificate of the lab's CA links and
//! a tracked state crosses; a peer with a certificate of another CA, and a TLS client with
//! no certificate at all, are refused, each in one line of the rig's bridge, which runs on;
//! plain TCP off loopback and `tls/` without the certificate files are refused at start.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use pushq_e2e::{DomainProcesses, command, eventually, spawn_in_domain, unique_domain};
use pushq_messages::{Domain, Receiver, Sender, Timestamps, TrackedState};

/// Runs `openssl ARGS` (words split at spaces) in `dir`; the test fails, naming the
/// command, if it fails.
fn openssl(dir: &Path, args: &str) {
    let out = Command::new("openssl")
        .args(args.split_whitespace())
        .current_dir(dir)
        .output()
        .expect("openssl (Debian package openssl) must be installed");
    assert!(
        out.status.success(),
        "openssl {args}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A CA `name` (name.crt, name.key), made as docs/bridge.md shows.
fn make_ca(dir: &Path, name: &str) {
    openssl(
        dir,
        &format!(
            "req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
             -keyout {name}.key -out {name}.crt -days 3650 -subj /CN=pushq-{name}"
        ),
    );
}

/// A host's certificate and key (host.crt, host.key) for address `ip`, signed by `ca`, as
/// docs/bridge.md shows.
fn make_host(dir: &Path, ca: &str, host: &str, ip: &str) {
    openssl(
        dir,
        &format!(
            "req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
             -keyout {host}.key -out {host}.csr -subj /CN={host}"
        ),
    );
    std::fs::write(
        dir.join(format!("{host}.ext")),
        format!("subjectAltName=IP:{ip}\nextendedKeyUsage=serverAuth,clientAuth\n"),
    )
    .unwrap();
    openssl(
        dir,
        &format!(
            "x509 -req -in {host}.csr -CA {ca}.crt -CAkey {ca}.key -CAcreateserial \
             -days 825 -out {host}.crt -extfile {host}.ext"
        ),
    );
}

fn tls_args(dir: &Path, host: &str, ca: &str) -> Vec<String> {
    let p = |f: String| dir.join(f).display().to_string();
    vec![
        "--tls-cert".into(),
        p(format!("{host}.crt")),
        "--tls-key".into(),
        p(format!("{host}.key")),
        "--tls-ca".into(),
        p(format!("{ca}.crt")),
    ]
}

fn read(log: &Path) -> String {
    std::fs::read_to_string(log).unwrap_or_default()
}

/// A learner-side bridge connecting to `endpoint` with `tls`; returns whether it linked
/// within `limit`, and its log.
fn learner_bridge(
    dir: &Path,
    tag: &str,
    endpoint: &str,
    tls: &[String],
    limit: Duration,
) -> (bool, String, DomainProcesses, String) {
    let domain = unique_domain(&format!("tls-{tag}"));
    let mut procs = DomainProcesses::new(&domain);
    let log = dir.join(format!("{tag}.log"));
    let mut args = vec![
        "--rig",
        "r1",
        "--in",
        "state",
        "--out",
        "command",
        "--connect",
    ];
    args.push(endpoint);
    args.extend(tls.iter().map(String::as_str));
    procs.push(spawn_in_domain("pushq-bridge", &domain, &args, &log));
    let linked = eventually(limit, || read(&log).contains("link up: peer"));
    (linked, read(&log), procs, domain)
}

#[test]
fn only_peers_with_a_certificate_of_the_ca_get_a_link() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    make_ca(d, "ca");
    make_host(d, "ca", "rig", "127.0.0.1");
    make_host(d, "ca", "learner", "127.0.0.1");
    make_ca(d, "otherca");
    make_host(d, "otherca", "stranger", "127.0.0.1");

    let port = 40_000 + std::process::id() % 20_000;
    let endpoint = format!("tls/127.0.0.1:{port}");
    let rig_domain = unique_domain("tls-rig");
    let mut rig = DomainProcesses::new(&rig_domain);
    let rig_log = d.join("rig.log");
    let mut args: Vec<String> = [
        "--rig", "r1", "--out", "state", "--in", "command", "--listen",
    ]
    .map(String::from)
    .to_vec();
    args.push(endpoint.clone());
    args.extend(tls_args(d, "rig", "ca"));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    rig.push(spawn_in_domain(
        "pushq-bridge",
        &rig_domain,
        &args,
        &rig_log,
    ));
    assert!(
        eventually(Duration::from_secs(5), || read(&rig_log)
            .contains("pushq-bridge: rig r1")),
        "{}",
        read(&rig_log)
    );

    // A stranger: a certificate of another CA (it trusts the lab's CA, so only the rig's
    // check of its certificate stands in its way).
    let (linked, text, stranger, _) = learner_bridge(
        d,
        "stranger",
        &endpoint,
        &tls_args(d, "stranger", "ca"),
        Duration::from_secs(4),
    );
    assert!(!linked, "a stranger linked:\n{text}");
    assert!(
        text.contains(&format!("no peer to {endpoint} for")) && text.contains("still trying"),
        "{text}"
    );
    assert!(stranger.stop().is_empty());
    let refused = format!(
        "refused a peer on {endpoint}: TLS handshake failed: invalid peer certificate: \
         UnknownIssuer"
    );
    let rig_text = read(&rig_log);
    // One line for the stranger however often it dialled (once per 10 s).
    assert_eq!(rig_text.matches(&refused).count(), 1, "{rig_text}");

    // A TLS client with no certificate at all.
    let started = Instant::now();
    Command::new("openssl")
        .args([
            "s_client",
            "-connect",
            &format!("127.0.0.1:{port}"),
            "-CAfile",
        ])
        .arg(d.join("ca.crt"))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .expect("openssl s_client");
    assert!(
        eventually(Duration::from_secs(3), || read(&rig_log)
            .contains("TLS handshake failed: peer sent no certificates")),
        "after {:?}:\n{}",
        started.elapsed(),
        read(&rig_log)
    );

    // The learner, with the lab's certificate: linked, and a state crosses.
    let (linked, text, learner, learner_domain) = learner_bridge(
        d,
        "learner",
        &endpoint,
        &tls_args(d, "learner", "ca"),
        Duration::from_secs(5),
    );
    assert!(linked, "{text}\nrig:\n{}", read(&rig_log));
    let rig_node = Domain::from_name(&rig_domain)
        .unwrap()
        .node("test-rig")
        .unwrap();
    let tx = Sender::<TrackedState>::new(&rig_node).unwrap();
    let learner_node = Domain::from_name(&learner_domain)
        .unwrap()
        .node("test-learner")
        .unwrap();
    let rx = Receiver::<TrackedState>::new(&learner_node).unwrap();
    let mut got = None;
    let crossed = eventually(Duration::from_secs(5), || {
        tx.send(TrackedState::empty(4242, Timestamps::NONE))
            .unwrap();
        rx.drain(|s| got = Some(s.frame_seq)).unwrap();
        std::thread::sleep(Duration::from_millis(40));
        got == Some(4242)
    });
    assert!(crossed, "no state crossed the TLS link\n{}", read(&rig_log));
    drop((tx, rx, rig_node, learner_node));
    assert!(learner.stop().is_empty());
    let rig_text = read(&rig_log);
    assert_eq!(rig_text.matches("link up: peer").count(), 1, "{rig_text}");
    assert!(rig.stop().is_empty(), "{rig_text}");
}

/// Checks before any link: one line naming the endpoint or flag, exit 1.
#[test]
fn plain_tcp_off_loopback_and_tls_without_files_are_refused_at_start() {
    let refused = |args: &[&str], expected: &str| {
        let out = command("pushq-bridge")
            .args(args)
            .env("PUSHQ_DOMAIN", unique_domain("tls-refused"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        let line = err
            .lines()
            .find(|l| l.starts_with("pushq-bridge: error:"))
            .unwrap_or_else(|| panic!("{args:?}: no error line: {err}"));
        assert!(line.contains(expected), "{args:?}: {line}");
    };
    refused(
        &["--out", "state", "--connect", "tcp/10.77.0.1:7447"],
        "endpoint tcp/10.77.0.1:7447: plain TCP off loopback lets anyone on that network \
         move the stage; refused unless insecure = true ([bridge]) or --insecure",
    );
    refused(
        &["--out", "state", "--connect", "tls/10.77.0.1:7447"],
        "endpoint tls/10.77.0.1:7447: TLS needs",
    );
    let missing = PathBuf::from("/nonexistent/rig.crt");
    refused(
        &[
            "--out",
            "state",
            "--connect",
            "tls/10.77.0.1:7447",
            "--tls-cert",
            missing.to_str().unwrap(),
            "--tls-key",
            "/nonexistent/rig.key",
            "--tls-ca",
            "/nonexistent/ca.crt",
        ],
        "TLS certificate /nonexistent/rig.crt: No such file",
    );
}
