//! The bodies of pushq's fuzz targets: each takes arbitrary bytes to one parser of input a
//! user or a device hands pushq and panics only on a bug (a crash, or an error message that
//! is not one line). `libfuzzer/` drives them; `tests/corpus.rs` replays the corpus in CI.

use std::path::Path;

use pushq_launch::{LaunchFile, ProgramLookup};
use pushq_learning::Config;
use pushq_learning::npy;
use pushq_learning::table_file::TableMeta;
use pushq_stage::grbl::Reply;
use pushq_stage::line::Answer;

/// A fuzz target: arbitrary bytes in, a panic only on a bug.
pub type Target = fn(&[u8]);

/// Every target, by the name its corpus folder and libFuzzer binary have.
pub const TARGETS: &[(&str, Target)] = &[
    ("launch_file", launch_file),
    ("config", config),
    ("npy", npy_file),
    ("meta", meta),
    ("grbl_reply", grbl_reply),
    ("line_answer", line_answer),
];

fn one_line(what: &str, message: &str) {
    assert!(
        !message.contains('\n'),
        "{what}: error of several lines: {message:?}"
    );
}

/// A launch file's text through the whole check (programs looked up in an empty PATH).
pub fn launch_file(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let lookup = ProgramLookup::new(vec![], None);
    if let Err(e) = LaunchFile::parse(text, Path::new("fuzz.toml"), &lookup) {
        one_line("launch file", &e.to_string());
    }
}

/// An experiment config (`[world]`, `[grid]`, …): parsed and validated.
pub fn config(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(config) = toml::from_str::<Config>(text)
        && let Err((field, message)) = config.validate()
    {
        one_line(&field, &message);
    }
}

/// A `q.npy` file: header, then values.
pub fn npy_file(data: &[u8]) {
    match npy::header(data) {
        Ok(h) => {
            if let Ok((rows, cols, values)) = npy::decode(data) {
                assert_eq!((rows, cols), (h.rows, h.cols));
                assert_eq!(values.len(), rows * cols);
            }
        }
        Err(e) => {
            one_line("npy", &e.to_string());
            assert!(npy::decode(data).is_err());
        }
    }
}

/// A table's `meta.toml`.
pub fn meta(data: &[u8]) {
    if let Ok(text) = std::str::from_utf8(data)
        && let Ok(meta) = toml::from_str::<TableMeta>(text)
    {
        // What loads must save again.
        toml::to_string(&meta).expect("a loaded meta.toml serialises");
    }
}

/// What the serial reader hands the parsers: the bytes up to the first `\n`.
fn first_line(data: &[u8]) -> String {
    let end = data.iter().position(|&b| b == b'\n').unwrap_or(data.len());
    String::from_utf8_lossy(&data[..end]).into_owned()
}

/// A line from a GRBL controller.
pub fn grbl_reply(data: &[u8]) {
    let _ = Reply::parse(&first_line(data));
}

/// A line from a line-protocol controller.
pub fn line_answer(data: &[u8]) {
    if let Some(Answer::Err(message)) = Answer::parse(&first_line(data)) {
        one_line("line answer", &message);
    }
}
