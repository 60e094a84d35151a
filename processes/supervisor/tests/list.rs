//! `pushq-supervisor list` on a real running pipeline (pushq-sim and pushq-tracker under a
//! supervisor): the domain is shown with its processes and services, and once the pipeline
//! has stopped it is gone from the list.

mod common;

use std::path::Path;

use common::{SUPERVISOR, Supervisor, until, write_launch};

fn list() -> String {
    let out = std::process::Command::new(SUPERVISOR)
        .arg("list")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// The lines of `domain`'s entry in `list` output (its header and indented lines).
fn entry(listing: &str, domain: &str) -> Option<String> {
    let header = format!("domain {domain}: ");
    let start = listing.find(&header)?;
    let rest = &listing[start..];
    let end = rest[1..].find("\ndomain ").map_or(rest.len(), |i| i + 1);
    Some(rest[..end].to_string())
}

#[test]
fn list_shows_a_running_pipeline_with_its_processes_and_services() {
    let bins = Path::new(SUPERVISOR).parent().unwrap();
    for b in ["pushq-sim", "pushq-tracker"] {
        assert!(
            bins.join(b).exists(),
            "{b} not built: run `cargo build --release --workspace --bins` first"
        );
    }
    let dir = tempfile::tempdir().unwrap();
    let launch = "[[process]]\nname = \"sim\"\nprogram = \"pushq-sim\"\nargs = [\"--pace\", \"realtime\", \"--fps\", \"25\", \"--camera\", \"flat\"]\nready = [\"pushq/frames\"]\n\n[[process]]\nname = \"tracker\"\nprogram = \"pushq-tracker\"\nready = [\"pushq/state\"]\n";
    let path = write_launch(dir.path(), "listed.toml", launch);
    let sup = Supervisor::start(&path);
    let domain = format!("listed-{}", sup.pid());
    sup.wait_for_err("[supervisor] pipeline started");

    let listing = list();
    let shown =
        entry(&listing, &domain).unwrap_or_else(|| panic!("{domain} not listed:\n{listing}"));
    let sim = sup.child_pid("sim");
    let tracker = sup.child_pid("tracker");
    for expected in [
        format!("process pushq-sim (pid {sim})"),
        format!("process pushq-tracker (pid {tracker})"),
        "service pushq/frames (publish-subscribe, ".to_string(),
        "service pushq/state (publish-subscribe, ".to_string(),
    ] {
        assert!(shown.contains(&expected), "no {expected:?} in:\n{shown}");
    }
    // sim, tracker and the supervisor's own status monitor.
    assert!(
        shown.starts_with(&format!("domain {domain}: 3 live process(es)\n")),
        "{shown}"
    );
    assert!(shown.contains("process pushq-supervisor (pid "), "{shown}");

    let status = sup.terminate(libc::SIGINT);
    assert_eq!(status.code(), Some(0), "{}", sup.stderr());
    until("the stopped domain to leave the list", || {
        entry(&list(), &domain).is_none()
    });
}
