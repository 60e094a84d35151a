//! The recorder's encoders: frames copied out of shared memory go through a bounded queue
//! to a pool of PNG threads (frames are independent files) or to one FFV1 thread (one
//! stream). Each frame's encode and write times and the queue's depth are measured, so a
//! recorder that cannot keep up says so within its first second instead of losing frames.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Instant;

use opencv::boxed_ref::BoxedRef;
use opencv::core::{Mat, Size, Vec3b, Vector};
use opencv::imgcodecs;
use opencv::prelude::*;
use opencv::videoio::VideoWriter;

use crate::record::{AVI_FILE, RecordError, RecordFormat};

/// A frame copied out of shared memory for an encoder.
pub(crate) struct Job {
    pub index: u64,
    pub width: u32,
    pub height: u32,
    pub channels: u32,
    pub pixels: Vec<u8>,
}

/// What the encoders did, summed over every thread.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EncodeStats {
    pub frames: u64,
    /// Time in the encoder (PNG to memory; FFV1 encode and write, which OpenCV does in one).
    pub encode_ns: u64,
    pub encode_max_ns: u64,
    /// Time writing and renaming a PNG file.
    pub write_ns: u64,
    pub write_max_ns: u64,
}

impl EncodeStats {
    fn add(&mut self, encode: u64, write: u64) {
        self.frames += 1;
        self.encode_ns += encode;
        self.encode_max_ns = self.encode_max_ns.max(encode);
        self.write_ns += write;
        self.write_max_ns = self.write_max_ns.max(write);
    }

    /// Mean time a frame held its thread.
    pub fn mean_frame_ns(&self) -> u64 {
        (self.encode_ns + self.write_ns)
            .checked_div(self.frames)
            .unwrap_or(0)
    }
}

/// OpenCV's PNG parameters for zlib `level`. Level 1 passes none: OpenCV then uses its
/// speed settings (the SUB filter, level 1, RLE), 2.5–3× faster on the realistic camera's
/// noisy frames than an explicit level 1, which makes libpng try all five filters on every
/// row (benches/codec.rs). Other levels can only be given that way.
pub fn png_params(level: u8) -> Vec<i32> {
    match level {
        1 => Vec::new(),
        l => vec![imgcodecs::IMWRITE_PNG_COMPRESSION, i32::from(l.min(9))],
    }
}

/// Where and how the encoders write.
#[derive(Clone, Debug)]
pub(crate) struct EncoderSetup {
    pub dir: PathBuf,
    pub format: RecordFormat,
    pub fps: f64,
    pub png_level: u8,
    /// PNG threads (FFV1 always has one).
    pub threads: usize,
    /// CPUs the encoder threads run on; empty = any.
    pub cpus: Vec<usize>,
    pub queue: usize,
}

struct Shared {
    stats: Mutex<EncodeStats>,
    done: AtomicU64,
}

/// The encoder threads and the queue in front of them.
pub(crate) struct Encoders {
    tx: Option<SyncSender<Job>>,
    spare: Receiver<Vec<u8>>,
    threads: Vec<JoinHandle<Result<(), RecordError>>>,
    shared: Arc<Shared>,
    sent: u64,
    /// Most frames seen waiting or in an encoder at once.
    pub max_depth: u64,
    pub thread_count: usize,
}

impl Encoders {
    pub fn start(setup: &EncoderSetup) -> Result<Encoders, RecordError> {
        let threads = match setup.format {
            RecordFormat::Png => setup.threads.max(1),
            RecordFormat::Ffv1 => 1,
        };
        let (tx, rx) = mpsc::sync_channel::<Job>(setup.queue.max(1));
        let (spare_tx, spare) = mpsc::sync_channel::<Vec<u8>>(setup.queue.max(1) + threads + 1);
        let rx = Arc::new(Mutex::new(rx));
        let shared = Arc::new(Shared {
            stats: Mutex::new(EncodeStats::default()),
            done: AtomicU64::new(0),
        });
        let mut handles = Vec::with_capacity(threads);
        for k in 0..threads {
            let (rx, spare_tx, shared, own) =
                (rx.clone(), spare_tx.clone(), shared.clone(), setup.clone());
            let handle = std::thread::Builder::new()
                .name(format!("pushq-record-encoder-{k}"))
                .spawn(move || {
                    pin(&own.cpus)?;
                    match own.format {
                        RecordFormat::Png => png_thread(&own, &rx, &spare_tx, &shared),
                        RecordFormat::Ffv1 => ffv1_thread(&own, &rx, &spare_tx, &shared),
                    }
                })
                .map_err(|e| RecordError::Io(setup.dir.clone(), e))?;
            handles.push(handle);
        }
        Ok(Encoders {
            tx: Some(tx),
            spare,
            threads: handles,
            shared,
            sent: 0,
            max_depth: 0,
            thread_count: threads,
        })
    }

    /// A buffer handed back by an encoder, or a new one.
    pub fn buffer(&self) -> Vec<u8> {
        self.spare.try_recv().unwrap_or_default()
    }

    /// Queues `job`; `Ok(false)` when the queue is full (the frame is not recorded).
    pub fn send(&mut self, job: Job) -> Result<bool, RecordError> {
        let Some(tx) = &self.tx else {
            return Ok(false);
        };
        match tx.try_send(job) {
            Ok(()) => {
                self.sent += 1;
                let depth = self.sent - self.shared.done.load(Ordering::Relaxed);
                self.max_depth = self.max_depth.max(depth);
                Ok(true)
            }
            Err(TrySendError::Full(_)) => Ok(false),
            // An encoder stopped: its error is reported by `finish`.
            Err(TrySendError::Disconnected(_)) => Err(RecordError::Writer {
                path: PathBuf::new(),
                detail: "encoder stopped".into(),
            }),
        }
    }

    /// Takes no more frames (those queued are still encoded).
    pub fn close(&mut self) {
        self.tx = None;
    }

    /// What the encoders did so far.
    pub fn stats(&self) -> EncodeStats {
        *self.shared.stats.lock().expect("encoder stats")
    }

    /// Encodes what is queued, stops the threads and returns their totals or the first error.
    pub fn finish(mut self) -> Result<EncodeStats, RecordError> {
        self.close();
        let mut first_error = None;
        for h in self.threads.drain(..) {
            let r = h.join().unwrap_or_else(|_| {
                Err(RecordError::Writer {
                    path: PathBuf::new(),
                    detail: "encoder thread panicked".into(),
                })
            });
            if let Err(e) = r {
                first_error.get_or_insert(e);
            }
        }
        match first_error {
            Some(e) => Err(e),
            None => Ok(self.stats()),
        }
    }
}

/// Refuses CPUs this process may not run on (before anything is written).
pub(crate) fn check_cpus(cpus: &[usize]) -> Result<(), RecordError> {
    if cpus.is_empty() {
        return Ok(());
    }
    // SAFETY: sched_getaffinity fills the zeroed set it is given; CPU_ISSET reads inside it.
    let allowed: Vec<usize> = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Err(RecordError::Cpus {
                cpus: cpus.to_vec(),
                detail: std::io::Error::last_os_error().to_string(),
            });
        }
        (0..libc::CPU_SETSIZE as usize)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .collect()
    };
    match cpus.iter().find(|c| !allowed.contains(c)) {
        Some(c) => Err(RecordError::Cpus {
            cpus: cpus.to_vec(),
            detail: format!("CPU {c} is not one this process may run on ({allowed:?})"),
        }),
        None => Ok(()),
    }
}

/// Restricts the calling thread to `cpus` (nothing when empty).
fn pin(cpus: &[usize]) -> Result<(), RecordError> {
    if cpus.is_empty() {
        return Ok(());
    }
    // SAFETY: a zeroed cpu_set_t is an empty set; CPU_SET writes inside it for
    // c < CPU_SETSIZE (checked); sched_setaffinity(0, ...) applies to the calling thread.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &c in cpus.iter().filter(|&&c| c < libc::CPU_SETSIZE as usize) {
            libc::CPU_SET(c, &mut set);
        }
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if rc != 0 {
        return Err(RecordError::Cpus {
            cpus: cpus.to_vec(),
            detail: std::io::Error::last_os_error().to_string(),
        });
    }
    Ok(())
}

fn next_job(rx: &Mutex<Receiver<Job>>) -> Option<Job> {
    rx.lock().ok()?.recv().ok()
}

/// `job`'s pixels as an OpenCV matrix that borrows them (length checked by OpenCV's crate).
fn mat_of<'a>(job: &'a Job, dir: &Path) -> Result<BoxedRef<'a, Mat>, RecordError> {
    let (rows, cols) = (job.height as i32, job.width as i32);
    match job.channels {
        1 => Mat::new_rows_cols_with_bytes::<u8>(rows, cols, &job.pixels),
        _ => Mat::new_rows_cols_with_bytes::<Vec3b>(rows, cols, &job.pixels),
    }
    .map_err(|e| cv_err(dir, e))
}

fn cv_err(path: &Path, e: opencv::Error) -> RecordError {
    RecordError::Writer {
        path: path.into(),
        detail: format!("OpenCV: {e}"),
    }
}

fn png_thread(
    setup: &EncoderSetup,
    rx: &Mutex<Receiver<Job>>,
    spare: &SyncSender<Vec<u8>>,
    shared: &Shared,
) -> Result<(), RecordError> {
    let params = Vector::<i32>::from_slice(&png_params(setup.png_level));
    let mut png = Vector::<u8>::new();
    while let Some(job) = next_job(rx) {
        let t0 = Instant::now();
        let name = format!("frames_{:06}.png", job.index);
        let done = setup.dir.join(&name);
        {
            let mat = mat_of(&job, &setup.dir)?;
            if !imgcodecs::imencode(".png", &mat, &mut png, &params)
                .map_err(|e| cv_err(&done, e))?
            {
                return Err(RecordError::Writer {
                    path: done,
                    detail: "PNG encoder refused the frame".into(),
                });
            }
        }
        let t1 = Instant::now();
        // A half-written image must never carry a frame's name.
        let tmp = setup.dir.join(format!(".{name}.tmp"));
        std::fs::write(&tmp, png.as_slice()).map_err(|e| RecordError::Io(tmp.clone(), e))?;
        std::fs::rename(&tmp, &done).map_err(|e| RecordError::Io(done.clone(), e))?;
        let t2 = Instant::now();
        shared
            .stats
            .lock()
            .expect("encoder stats")
            .add((t1 - t0).as_nanos() as u64, (t2 - t1).as_nanos() as u64);
        shared.done.fetch_add(1, Ordering::Relaxed);
        let _ = spare.try_send(job.pixels);
    }
    Ok(())
}

fn ffv1_thread(
    setup: &EncoderSetup,
    rx: &Mutex<Receiver<Job>>,
    spare: &SyncSender<Vec<u8>>,
    shared: &Shared,
) -> Result<(), RecordError> {
    let path = setup.dir.join(AVI_FILE);
    let mut video: Option<VideoWriter> = None;
    while let Some(job) = next_job(rx) {
        let t0 = Instant::now();
        if video.is_none() {
            let fourcc = VideoWriter::fourcc('F', 'F', 'V', '1').map_err(|e| cv_err(&path, e))?;
            let w = VideoWriter::new(
                &path,
                fourcc,
                setup.fps,
                Size::new(job.width as i32, job.height as i32),
                job.channels != 1,
            )
            .map_err(|e| cv_err(&path, e))?;
            if !w.is_opened().map_err(|e| cv_err(&path, e))? {
                return Err(RecordError::Writer {
                    path,
                    detail: "OpenCV's FFmpeg writer cannot open FFV1 in .avi".into(),
                });
            }
            video = Some(w);
        }
        {
            let mat = mat_of(&job, &setup.dir)?;
            let w = video.as_mut().expect("opened above");
            w.write(&mat).map_err(|e| cv_err(&path, e))?;
        }
        shared
            .stats
            .lock()
            .expect("encoder stats")
            .add(t0.elapsed().as_nanos() as u64, 0);
        shared.done.fetch_add(1, Ordering::Relaxed);
        let _ = spare.try_send(job.pixels);
    }
    if let Some(mut w) = video {
        // Writes the index: without it the .avi is not seekable.
        w.release().map_err(|e| cv_err(&path, e))?;
    }
    Ok(())
}
