//! Opening a serial device with one clear line per way it can be wrong, reading
//! newline-terminated answers against a deadline, and the FTDI latency-timer check.

use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::os::unix::fs::FileTypeExt;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use serialport::SerialPort;

use crate::StageError;

/// How long one read may block; the deadline logic above it decides when to give up.
const READ_SLICE: Duration = Duration::from_millis(10);
/// An "answer" this long without a newline is noise, not a controller line.
const MAX_LINE: usize = 256;
/// Where Linux lists USB-serial adapters.
pub const SYSFS_USB_SERIAL: &str = "/sys/bus/usb-serial/devices";

/// Opens `path` at `baud`, 8N1, no flow control, exclusive. Each failure names the
/// device and what was expected.
pub fn open(path: &Path, baud: u32) -> Result<Box<dyn SerialPort>, StageError> {
    let device = path.display().to_string();
    let fail = |detail: String| StageError::Open {
        device: device.clone(),
        detail,
    };
    let meta = std::fs::metadata(path).map_err(|e| match e.kind() {
        ErrorKind::NotFound => fail(
            "does not exist; expected a serial device such as /dev/ttyUSB0 or /dev/ttyACM0 \
             (is the controller plugged in?)"
                .into(),
        ),
        ErrorKind::PermissionDenied => fail(permission_hint()),
        _ => fail(format!("cannot inspect: {e}")),
    })?;
    let ft = meta.file_type();
    if !ft.is_char_device() {
        let what = if ft.is_dir() {
            "a directory"
        } else if ft.is_file() {
            "a regular file"
        } else {
            "not a character device"
        };
        return Err(fail(format!(
            "is {what}, not a serial device; expected a tty such as /dev/ttyUSB0"
        )));
    }
    serialport::new(device.as_str(), baud)
        .timeout(READ_SLICE)
        .open()
        .map_err(|e| {
            let text = e.to_string();
            match e.kind() {
                serialport::ErrorKind::Io(ErrorKind::PermissionDenied) => fail(permission_hint()),
                serialport::ErrorKind::NoDevice => fail(format!(
                    "cannot open ({text}); expected a free serial device (is another program using it?)"
                )),
                // ENOTTY, as glibc or nix word it.
                _ if text.contains("Inappropriate ioctl") || text.contains("Not a typewriter") => fail(format!(
                    "is not a tty ({text}); expected a serial device such as /dev/ttyUSB0"
                )),
                _ => fail(format!("cannot open as a serial port at {baud} baud: {text}")),
            }
        })
}

fn permission_hint() -> String {
    "permission denied; add your user to the serial group \
     (`sudo usermod -aG dialout $USER`, then log in again)"
        .into()
}

/// The USB latency timer of an FTDI adapter behind `port` (symlinks such as
/// /dev/serial/by-id/... resolved), read from `sysfs_usb_serial`; `None` when the
/// device is not a USB-serial adapter with such a timer.
pub fn latency_timer(port: &Path, sysfs_usb_serial: &Path) -> Option<(PathBuf, Duration)> {
    let real = std::fs::canonicalize(port).ok()?;
    let tty = real.file_name()?;
    let file = sysfs_usb_serial.join(tty).join("latency_timer");
    let ms: u64 = std::fs::read_to_string(&file).ok()?.trim().parse().ok()?;
    Some((file, Duration::from_millis(ms)))
}

/// Warns when the FTDI latency timer of `port` is above 1 ms: with the default 16 ms
/// every acknowledgement can wait that long in the adapter.
pub fn warn_on_slow_latency_timer(port: &Path) {
    if let Some((file, timer)) = latency_timer(port, Path::new(SYSFS_USB_SERIAL))
        && timer > Duration::from_millis(1)
    {
        tracing::warn!(
            "port {}: USB-serial latency timer is {} ms, which can delay every acknowledgement \
             by as much; set it to 1 ms with `echo 1 | sudo tee {}`",
            port.display(),
            timer.as_millis(),
            file.display()
        );
    }
}

/// A serial port read as lines (`\n`-terminated, `\r` dropped), written as bytes.
pub struct SerialLines {
    port: Box<dyn SerialPort>,
    device: String,
    partial: Vec<u8>,
    lines: VecDeque<String>,
}

impl SerialLines {
    pub fn new(port: Box<dyn SerialPort>, device: impl Into<String>) -> SerialLines {
        SerialLines {
            port,
            device: device.into(),
            partial: Vec::new(),
            lines: VecDeque::new(),
        }
    }

    pub fn device(&self) -> &str {
        &self.device
    }

    pub fn write(&mut self, bytes: &[u8]) -> Result<(), StageError> {
        let mut rest = bytes;
        let deadline = Instant::now() + Duration::from_secs(1);
        while !rest.is_empty() {
            match self.port.write(rest) {
                Ok(n) => rest = &rest[n..],
                Err(e)
                    if matches!(e.kind(), ErrorKind::Interrupted | ErrorKind::TimedOut)
                        && Instant::now() < deadline => {}
                Err(e) => return Err(self.io_error("write", e)),
            }
        }
        Ok(())
    }

    /// The next line, waiting until `deadline`; `None` when none arrived by then.
    pub fn read_line(&mut self, deadline: Instant) -> Result<Option<String>, StageError> {
        loop {
            if let Some(line) = self.lines.pop_front() {
                return Ok(Some(line));
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
            self.fill()?;
        }
    }

    /// Every line that arrives until the port has been quiet for `quiet`.
    pub fn drain(&mut self, quiet: Duration) -> Result<Vec<String>, StageError> {
        let mut got = Vec::new();
        while let Some(line) = self.read_line(Instant::now() + quiet)? {
            got.push(line);
        }
        Ok(got)
    }

    fn fill(&mut self) -> Result<(), StageError> {
        let mut buf = [0u8; 256];
        match self.port.read(&mut buf) {
            Ok(n) => {
                for &b in &buf[..n] {
                    match b {
                        b'\n' => self.end_line(),
                        b'\r' => {}
                        _ => {
                            self.partial.push(b);
                            if self.partial.len() >= MAX_LINE {
                                self.end_line();
                            }
                        }
                    }
                }
                Ok(())
            }
            Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::Interrupted) => Ok(()),
            Err(e) => Err(self.io_error("read", e)),
        }
    }

    fn end_line(&mut self) {
        let line = String::from_utf8_lossy(&self.partial).into_owned();
        self.partial.clear();
        self.lines.push_back(line);
    }

    fn io_error(&self, what: &str, e: std::io::Error) -> StageError {
        StageError::Io {
            device: self.device.clone(),
            detail: format!("{what} failed: {e} (device unplugged?)"),
        }
    }
}
