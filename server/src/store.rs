//! Sessions that survive a restart: configurations, set-points and depth estimates, one
//! record per session, written by one thread that owns the disk.
//!
//! Nothing on the control path waits for a disk: the engine hands each record to the
//! [`StoreWriter`] over a channel (under the session's lock, so that the records of one
//! session reach the disk in the order they were made) and goes on. The writer commits what
//! has queued up in one transaction; a commit is durable (redb fsyncs), so a killed service
//! restarts from its last commit. A failed write is logged and counted in `/metrics`.
//!
//! [`Disk`] is what the writer writes to: [`RedbDisk`] in the service, anything slower or
//! failing in tests.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::SystemTime;

use redb::{Database, ReadableDatabase, ReadableTable, TableDefinition};
use serde::{Deserialize, Serialize};

use crate::error::ServiceError;

const SESSIONS: TableDefinition<&str, &[u8]> = TableDefinition::new("sessions_v1");

/// What is kept of a session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PersistedSession {
    /// The configuration, with its id and current set-point.
    pub config: proto::SessionConfig,
    /// The adaptive law's inverse depth estimates, 1/m.
    pub inverse_depths: Option<Vec<f64>>,
    /// How many times the session changed service (0 in stores older than this field).
    #[serde(default)]
    pub epoch: u64,
}

impl PersistedSession {
    fn id(&self) -> &str {
        self.config.id.as_deref().unwrap_or_default()
    }
}

/// One change to the stored sessions.
#[derive(Debug, Clone, PartialEq)]
pub enum Change {
    Save(Box<PersistedSession>),
    Remove(String),
}

/// Where the writer puts the sessions.
pub trait Disk: Send + 'static {
    /// Applies `changes`, in order, durably and all together.
    fn commit(&mut self, changes: &[Change]) -> Result<(), ServiceError>;
}

/// The service's disk: an embedded redb database, one JSON record per session.
pub struct RedbDisk {
    db: Database,
}

fn storage<E: std::fmt::Display>(e: E) -> ServiceError {
    ServiceError::Storage(e.to_string())
}

impl RedbDisk {
    /// Opens (or creates) the database file.
    pub fn open(path: &Path) -> Result<Self, ServiceError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(storage)?;
        }
        let db = Database::create(path).map_err(storage)?;
        let txn = db.begin_write().map_err(storage)?;
        txn.open_table(SESSIONS).map_err(storage)?;
        txn.commit().map_err(storage)?;
        Ok(Self { db })
    }

    /// Every stored session; unreadable records are skipped with a warning.
    pub fn load_all(&self) -> Result<Vec<PersistedSession>, ServiceError> {
        let txn = self.db.begin_read().map_err(storage)?;
        let table = txn.open_table(SESSIONS).map_err(storage)?;
        let mut out = Vec::new();
        for entry in table.iter().map_err(storage)? {
            let (key, value) = entry.map_err(storage)?;
            match serde_json::from_slice::<PersistedSession>(value.value()) {
                Ok(s) => out.push(s),
                Err(e) => {
                    tracing::warn!(session = key.value(), error = %e, "unreadable stored session")
                }
            }
        }
        Ok(out)
    }
}

impl Disk for RedbDisk {
    fn commit(&mut self, changes: &[Change]) -> Result<(), ServiceError> {
        let txn = self.db.begin_write().map_err(storage)?;
        {
            let mut table = txn.open_table(SESSIONS).map_err(storage)?;
            for change in changes {
                match change {
                    Change::Save(s) => {
                        let bytes = serde_json::to_vec(s).map_err(storage)?;
                        table.insert(s.id(), bytes.as_slice()).map_err(storage)?;
                    }
                    Change::Remove(id) => {
                        table.remove(id.as_str()).map_err(storage)?;
                    }
                }
            }
        }
        txn.commit().map_err(storage)
    }
}

/// What the writer is told.
enum Job {
    Change(Change),
    /// Everything changed before this time has been queued: once committed, it is on disk.
    Mark(SystemTime),
    /// Answer once everything queued before has been committed.
    Sync(mpsc::Sender<()>),
}

/// What the writer has done, for `/metrics`.
#[derive(Debug, Default)]
pub struct StoreStats {
    pub commits: AtomicU64,
    pub failures: AtomicU64,
    /// Seconds since the Unix epoch up to which every change is on disk (0: none yet).
    synced_ms: AtomicU64,
}

impl StoreStats {
    /// Up to when (seconds since the Unix epoch) every change is known to be on disk.
    pub fn synced_seconds(&self) -> f64 {
        self.synced_ms.load(Ordering::Relaxed) as f64 / 1e3
    }

    /// The figures `/metrics` shows.
    pub fn gauges(&self) -> StoreGauges {
        StoreGauges {
            commits: self.commits.load(Ordering::Relaxed),
            failures: self.failures.load(Ordering::Relaxed),
            synced_seconds: self.synced_seconds(),
        }
    }
}

/// The store's figures at one moment.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StoreGauges {
    pub commits: u64,
    pub failures: u64,
    pub synced_seconds: f64,
}

/// The handle through which the engine sends records to the writer thread; dropping it
/// lets the thread finish what is queued and stop.
pub struct StoreWriter {
    jobs: mpsc::Sender<Job>,
    thread: Option<std::thread::JoinHandle<()>>,
    pub stats: Arc<StoreStats>,
}

/// Most changes one transaction takes.
const BATCH: usize = 4096;

impl StoreWriter {
    /// Starts the thread that owns `disk`.
    pub fn start(disk: impl Disk) -> Result<Self, ServiceError> {
        let (jobs, queue) = mpsc::channel();
        let stats = Arc::new(StoreStats::default());
        let thread = std::thread::Builder::new()
            .name("servo-store".into())
            .spawn({
                let stats = stats.clone();
                move || write_until_closed(disk, &queue, &stats)
            })
            .map_err(storage)?;
        Ok(Self {
            jobs,
            thread: Some(thread),
            stats,
        })
    }

    /// Queues a change; never blocks.
    pub fn send(&self, change: Change) {
        if self.jobs.send(Job::Change(change)).is_err() {
            tracing::error!("the store writer has stopped: change not saved");
        }
    }

    /// Marks that every change made before `at` has been queued.
    pub fn mark(&self, at: SystemTime) {
        let _ = self.jobs.send(Job::Mark(at));
    }

    /// Blocks until everything queued so far is committed (or failed). For shutdown, and
    /// never on an async worker.
    pub fn sync(&self) {
        let (done, wait) = mpsc::channel();
        if self.jobs.send(Job::Sync(done)).is_ok() {
            let _ = wait.recv();
        }
    }
}

impl Drop for StoreWriter {
    fn drop(&mut self) {
        // Closing the channel ends the thread once the queue is empty.
        let (closed, _) = mpsc::channel();
        self.jobs = closed;
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

fn write_until_closed(mut disk: impl Disk, queue: &mpsc::Receiver<Job>, stats: &StoreStats) {
    let mut changes = Vec::new();
    let mut marks = Vec::new();
    let mut syncs = Vec::new();
    while let Ok(first) = queue.recv() {
        let mut job = Some(first);
        while let Some(j) = job.take() {
            match j {
                Job::Change(c) => changes.push(c),
                Job::Mark(at) => marks.push(at),
                Job::Sync(done) => syncs.push(done),
            }
            if changes.len() < BATCH {
                job = queue.try_recv().ok();
            }
        }
        if !changes.is_empty() {
            match disk.commit(&changes) {
                Ok(()) => {
                    stats.commits.fetch_add(1, Ordering::Relaxed);
                }
                Err(e) => {
                    stats.failures.fetch_add(1, Ordering::Relaxed);
                    tracing::error!(error = %e, changes = changes.len(), "writing sessions failed");
                }
            }
            changes.clear();
        }
        if let Some(at) = marks.drain(..).max() {
            let ms = at
                .duration_since(SystemTime::UNIX_EPOCH)
                .map_or(0, |d| d.as_millis() as u64);
            stats.synced_ms.fetch_max(ms, Ordering::Relaxed);
        }
        for done in syncs.drain(..) {
            let _ = done.send(());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(id: &str) -> PersistedSession {
        let camera = servo_testkit::camera();
        let mut config = proto::SessionConfig::new(camera, 4);
        config.id = Some(id.into());
        PersistedSession {
            config,
            inverse_depths: Some(vec![2.0, 3.0, 4.0, 5.0]),
            epoch: 0,
        }
    }

    #[test]
    fn records_survive_reopening_in_the_order_they_were_made() {
        let dir = std::env::temp_dir().join(format!("servo-store-{}", std::process::id()));
        let path = dir.join("sessions.redb");
        let _ = std::fs::remove_file(&path);
        let a = record("a");
        let mut a_later = a.clone();
        a_later.inverse_depths = Some(vec![1.0; 4]);
        {
            let writer = StoreWriter::start(RedbDisk::open(&path).unwrap()).unwrap();
            writer.send(Change::Save(Box::new(a.clone())));
            writer.send(Change::Save(Box::new(record("b"))));
            writer.send(Change::Remove("b".into()));
            writer.send(Change::Save(Box::new(a_later.clone())));
            writer.mark(SystemTime::UNIX_EPOCH + std::time::Duration::from_secs(7));
            writer.sync();
            assert!(writer.stats.commits.load(Ordering::Relaxed) >= 1);
            assert_eq!(writer.stats.synced_seconds(), 7.0);
        }
        let disk = RedbDisk::open(&path).unwrap();
        assert_eq!(disk.load_all().unwrap(), vec![a_later]);
        let _ = std::fs::remove_dir_all(dir);
    }

    struct Failing;
    impl Disk for Failing {
        fn commit(&mut self, _: &[Change]) -> Result<(), ServiceError> {
            Err(ServiceError::Storage("the disk is full".into()))
        }
    }

    #[test]
    fn a_failed_write_is_counted_and_the_writer_goes_on() {
        let writer = StoreWriter::start(Failing).unwrap();
        writer.send(Change::Save(Box::new(record("a"))));
        writer.sync();
        writer.send(Change::Save(Box::new(record("b"))));
        writer.sync();
        assert_eq!(writer.stats.failures.load(Ordering::Relaxed), 2);
        assert_eq!(writer.stats.commits.load(Ordering::Relaxed), 0);
    }
}
