//! Recording a session to MCAP (`record = true` in its configuration): the recorder reads
//! the session's events as a viewer does ([`crate::viewers`]) and writes them with
//! [`servo_record::Writer`]. One thread writes every recording of the process, waking on
//! its own clock: a hundred recorded sessions cost one thread's wake-ups, not a hundred.
//!
//! The step never waits for the recording: it puts its event in the ring and goes on, and
//! wakes nobody. A recorder that falls behind loses events (counted, and marked in the file
//! on `/servo/dropped`); one that fails (a full disk) stops, says why in the session's
//! state and the log, and the session goes on unrecorded.

use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

use proto::{RecordingState, SessionConfig};
use servo_record::{WriteError, Writer};

use crate::clock::unix_ns;
use crate::error::ServiceError;
use crate::viewers::{Next, Receiver, SessionEvent};

/// How often the recorder looks at its sessions' events: a ring of
/// [`crate::viewers::RING`] events holds 5 s of a 12.5 Hz session, so a look every 50 ms
/// loses nothing unless a session steps at more than 1 kHz.
const LOOK_EVERY: Duration = Duration::from_millis(50);

/// How often what was written goes out to the file: what a crash may lose.
const FLUSH_EVERY: Duration = Duration::from_secs(1);

/// How long [`Recording::finish`] waits for the file to be finished.
const FINISH_WITHIN: Duration = Duration::from_secs(10);

/// What the session and its readers see of a recording.
#[derive(Debug)]
pub struct Recording {
    path: PathBuf,
    messages: AtomicU64,
    dropped: AtomicU64,
    error: OnceLock<String>,
    active: AtomicBool,
    /// Asks the recorder to finish the file (the service is stopping).
    stop: AtomicBool,
}

impl Recording {
    /// A recording into `path`, active, nothing written yet.
    fn new(path: PathBuf) -> Self {
        Self {
            path,
            messages: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
            error: OnceLock::new(),
            active: AtomicBool::new(true),
            stop: AtomicBool::new(false),
        }
    }

    pub fn state(&self) -> RecordingState {
        RecordingState {
            path: self.path.display().to_string(),
            messages: self.messages.load(Ordering::Relaxed),
            dropped: self.dropped.load(Ordering::Relaxed),
            error: self.error.get().cloned(),
            active: self.active.load(Ordering::Relaxed),
        }
    }

    /// Asks for the file to be finished with what has happened so far.
    pub fn stop(&self) {
        self.stop.store(true, Ordering::Relaxed);
    }

    /// Waits (bounded) until the file is finished; true if it was.
    pub fn wait(&self) -> bool {
        let deadline = Instant::now() + FINISH_WITHIN;
        while self.active.load(Ordering::Relaxed) {
            if Instant::now() > deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        true
    }
}

/// One recording, as the recorder thread holds it.
struct Job<W: Write + Seek> {
    id: String,
    writer: Writer<W>,
    events: Receiver,
    rec: Arc<Recording>,
}

type FileJob = Job<BufWriter<File>>;

/// The recorder thread, started with the first recording.
fn recorder() -> Result<&'static Mutex<mpsc::Sender<FileJob>>, ServiceError> {
    static RECORDER: OnceLock<Mutex<mpsc::Sender<FileJob>>> = OnceLock::new();
    if let Some(r) = RECORDER.get() {
        return Ok(r);
    }
    let (jobs, taken) = mpsc::channel();
    std::thread::Builder::new()
        .name("recorder".into())
        .spawn(move || record(taken))
        .map_err(|e| ServiceError::Recording(format!("cannot start the recorder: {e}")))?;
    Ok(RECORDER.get_or_init(|| Mutex::new(jobs)))
}

/// The file a recording of `id` starting now goes to: one per recording, never one that
/// exists.
fn file_name(dir: &Path, id: &str) -> PathBuf {
    let ms = unix_ns() / 1_000_000;
    let mut path = dir.join(format!("{id}-{ms}.mcap"));
    let mut n = 1;
    while path.exists() {
        path = dir.join(format!("{id}-{ms}-{n}.mcap"));
        n += 1;
    }
    path
}

/// A recording whose file is made and begun (its configuration written) but that does not
/// follow its session yet: what can fail is done before the session changes. Dropped
/// unstarted, it removes its file.
pub struct Prepared {
    id: String,
    path: PathBuf,
    writer: Option<Writer<BufWriter<File>>>,
    jobs: &'static Mutex<mpsc::Sender<FileJob>>,
    started: bool,
}

impl std::fmt::Debug for Prepared {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Prepared")
            .field("path", &self.path)
            .finish()
    }
}

/// Where the sessions whose configuration asks to be recorded are recorded: the service's
/// recording folder, or nowhere (such a configuration is then refused).
#[derive(Debug, Clone, Default)]
pub struct Recordings {
    dir: Option<PathBuf>,
}

impl Recordings {
    pub fn new(dir: Option<PathBuf>) -> Self {
        Self { dir }
    }

    /// The recording the configuration of session `id` asks for, its file made: before
    /// anything changes, since this can fail.
    pub fn prepare(
        &self,
        id: &str,
        config: &SessionConfig,
    ) -> Result<Option<Prepared>, ServiceError> {
        match (&self.dir, config.record) {
            (_, false) => Ok(None),
            (None, true) => Err(ServiceError::InvalidConfig(
                "`record` is set, but this service records nowhere (no recording folder)".into(),
            )),
            (Some(dir), true) => prepare(dir, id, config).map(Some),
        }
    }
}

/// Makes the file of a recording of session `id` in `dir`, and writes its configuration.
fn prepare(dir: &Path, id: &str, config: &SessionConfig) -> Result<Prepared, ServiceError> {
    let failed = |what: &str, path: &Path, e: &dyn std::fmt::Display| {
        ServiceError::Recording(format!("{what} {}: {e}", path.display()))
    };
    let jobs = recorder()?;
    std::fs::create_dir_all(dir).map_err(|e| failed("cannot create", dir, &e))?;
    let path = file_name(dir, id);
    let file = File::create_new(&path).map_err(|e| failed("cannot create", &path, &e))?;
    let mut prepared = Prepared {
        id: id.to_string(),
        path,
        writer: None,
        jobs,
        started: false,
    };
    // On an error `prepared` goes, and takes its file with it.
    let writer = Writer::new(BufWriter::new(file), config, unix_ns())
        .map_err(|e| failed("cannot write", &prepared.path, &e))?;
    prepared.writer = Some(writer);
    Ok(prepared)
}

impl Prepared {
    /// Follows the session from here: `events` is a new viewer of it, and `estimates` the
    /// law's inverse depths now, written when the session has already stepped or was
    /// restored (a replay starts from them).
    pub fn start(mut self, estimates: Option<(&[f64], u64)>, events: Receiver) -> Arc<Recording> {
        let rec = Arc::new(Recording::new(self.path.clone()));
        self.started = true;
        let Some(writer) = self.writer.take() else {
            return rec;
        };
        let mut job = Job {
            id: self.id.clone(),
            writer,
            events,
            rec: rec.clone(),
        };
        if let Some((inverse_depths, steps)) = estimates
            && let Err(e) = job.writer.estimates(unix_ns(), inverse_depths, steps)
        {
            job.end(Err(e));
            return rec;
        }
        rec.messages.store(job.writer.messages(), Ordering::Relaxed);
        let sent = self
            .jobs
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
            .send(job);
        if let Err(mpsc::SendError(job)) = sent {
            job.end(Err(WriteError::Io(std::io::Error::other(
                "the recorder has stopped",
            ))));
        }
        tracing::info!(session = %self.id, path = %rec.path.display(), "recording");
        rec
    }
}

impl Drop for Prepared {
    fn drop(&mut self) {
        if !self.started {
            drop(self.writer.take());
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// The recorder thread: every recording's new events, then a pause.
fn record<W: Write + Seek>(taken: mpsc::Receiver<Job<W>>) {
    let mut jobs: Vec<Job<W>> = Vec::new();
    let mut flushed = Instant::now();
    loop {
        // Nothing to record: sleep until there is.
        if jobs.is_empty() {
            match taken.recv() {
                Ok(job) => jobs.push(job),
                Err(mpsc::RecvError) => return,
            }
        }
        loop {
            match taken.try_recv() {
                Ok(job) => jobs.push(job),
                Err(mpsc::TryRecvError::Empty) => break,
                // The process is ending: what is open is finished below.
                Err(mpsc::TryRecvError::Disconnected) if jobs.is_empty() => return,
                Err(mpsc::TryRecvError::Disconnected) => break,
            }
        }
        let flush = flushed.elapsed() >= FLUSH_EVERY;
        if flush {
            flushed = Instant::now();
        }
        let mut k = 0;
        while k < jobs.len() {
            match jobs[k].tick(flush) {
                Ok(true) => k += 1,
                done => {
                    let job = jobs.swap_remove(k);
                    job.end(done.map(drop));
                }
            }
        }
        std::thread::sleep(LOOK_EVERY);
    }
}

impl<W: Write + Seek> Job<W> {
    /// Writes what is in the ring; false once the recording is over.
    fn tick(&mut self, flush: bool) -> Result<bool, WriteError> {
        while let Some(next) = self.events.try_next_exact() {
            match next {
                Next::Event(published) => match &published.event {
                    SessionEvent::Step(step) => {
                        if let Some(frame) = &step.frame {
                            let e = &step.event;
                            self.writer.frame(
                                e.received_ns,
                                &frame.header,
                                &frame.image,
                                &e.measurement.points,
                            )?;
                        }
                        self.writer.step(&step.event)?
                    }
                    SessionEvent::Setpoint(points) => {
                        self.writer.setpoint(published.at_ns, points)?
                    }
                    SessionEvent::Reset => self.writer.reset(published.at_ns)?,
                    // A new configuration is a new recording, if it asks for one.
                    SessionEvent::Configured | SessionEvent::Deleted => return Ok(false),
                },
                Next::Lagged { skipped } => {
                    self.rec.dropped.fetch_add(skipped, Ordering::Relaxed);
                    tracing::warn!(session = %self.id, skipped, "the recording fell behind and lost events");
                    self.writer.dropped(unix_ns(), skipped)?;
                }
                Next::Closed => return Ok(false),
            }
        }
        self.rec
            .messages
            .store(self.writer.messages(), Ordering::Relaxed);
        if self.rec.stop.load(Ordering::Relaxed) {
            return Ok(false);
        }
        if flush {
            self.writer.flush()?;
        }
        Ok(true)
    }

    /// Finishes the file (unless writing failed), and says how it went.
    fn end(self, outcome: Result<(), WriteError>) {
        let rec = self.rec;
        rec.messages
            .store(self.writer.messages(), Ordering::Relaxed);
        let outcome = outcome.and_then(|()| self.writer.finish().map(drop));
        if let Err(e) = outcome {
            tracing::error!(session = %self.id, path = %rec.path.display(), error = %e, "recording stopped");
            let _ = rec.error.set(e.to_string());
        }
        rec.active.store(false, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::viewers::Viewers;

    /// A disk that fills up at `room` bytes.
    struct Full {
        inner: std::io::Cursor<Vec<u8>>,
        room: Arc<AtomicU64>,
        used: Arc<AtomicU64>,
    }

    impl Write for Full {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            let used = self.used.fetch_add(buf.len() as u64, Ordering::Relaxed);
            if used + buf.len() as u64 > self.room.load(Ordering::Relaxed) {
                return Err(std::io::Error::from(std::io::ErrorKind::StorageFull));
            }
            self.inner.write(buf)
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    impl Seek for Full {
        fn seek(&mut self, pos: std::io::SeekFrom) -> std::io::Result<u64> {
            self.inner.seek(pos)
        }
    }

    #[test]
    fn a_full_disk_stops_the_recording_and_says_why_and_the_events_go_on() {
        let config = proto::SessionConfig::new(servo_testkit::camera(), 4);
        let (room, used) = (
            Arc::new(AtomicU64::new(u64::MAX)),
            Arc::new(AtomicU64::new(0)),
        );
        let full = Full {
            inner: std::io::Cursor::new(Vec::new()),
            room: room.clone(),
            used: used.clone(),
        };
        let mut writer = Writer::new(full, &config, 1).unwrap();
        writer.flush().unwrap();
        // Room for a few dozen events after the file's header.
        room.store(used.load(Ordering::Relaxed) + 4096, Ordering::Relaxed);
        let mut viewers = Viewers::default();
        let events = viewers.subscribe();
        let rec = Arc::new(Recording::new(PathBuf::from("full.mcap")));
        let (jobs, taken) = mpsc::channel();
        let recorder = std::thread::spawn(move || record(taken));
        jobs.send(Job {
            id: "s".into(),
            writer,
            events,
            rec: rec.clone(),
        })
        .unwrap();
        // Far more than the room, sent as a session sends them: never waiting.
        for i in 0..2_000 {
            viewers.send(SessionEvent::Setpoint(vec![[1.0, 2.0]; 4]));
            if i % 32 == 0 {
                // Time for the writer to keep up, so that it meets the full disk.
                std::thread::sleep(std::time::Duration::from_millis(5));
            }
        }
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
        while rec.state().active && std::time::Instant::now() < deadline {
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        let state = rec.state();
        assert!(!state.active, "the recording stopped");
        let error = state.error.clone().expect("and says why");
        assert!(error.contains("no storage space"), "{error}");
        assert!(state.messages > 0 && state.messages < 2_000, "{state:?}");
        drop(jobs);
        recorder.join().unwrap();
        // The session's side is unharmed: sending goes on, with nobody left to read.
        viewers.send(SessionEvent::Reset);
        assert!(!viewers.watched());
    }

    #[test]
    fn a_recorder_that_falls_behind_counts_what_it_lost_and_marks_it_in_the_file() {
        let config = proto::SessionConfig::new(servo_testkit::camera(), 4);
        let writer = Writer::new(std::io::Cursor::new(Vec::new()), &config, 1).unwrap();
        let mut viewers = Viewers::default();
        let mut job = Job {
            id: "s".into(),
            writer,
            events: viewers.subscribe(),
            rec: Arc::new(Recording::new(PathBuf::from("slow.mcap"))),
        };
        // More events than the ring holds before the recorder looks.
        let sent = 3 * crate::viewers::RING as u64;
        for _ in 0..sent {
            viewers.send(SessionEvent::Reset);
        }
        assert!(job.tick(false).unwrap(), "still recording");
        let state = job.rec.state();
        assert_eq!(state.dropped, sent - crate::viewers::RING as u64);
        let rec = job.rec.clone();
        job.end(Ok(()));
        assert!(!rec.state().active && rec.state().error.is_none());
        assert_eq!(
            rec.state().messages,
            1 + 1 + crate::viewers::RING as u64,
            "the configuration, the mark of the loss, and what the ring still held"
        );
    }
}
