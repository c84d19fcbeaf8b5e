//! The sessions of the service, by id: a sharded map (`dashmap`) and its count. A
//! measurement takes a shard's read lock just long enough to clone the session's `Arc`,
//! then locks only its own session: there is no global lock on the per-measurement path,
//! and sessions never wait on one another.

use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use dashmap::DashMap;
use dashmap::mapref::entry::Entry;

use crate::session::Session;

/// A session as the registry holds it.
pub(super) type Shared = Arc<Mutex<Session>>;

/// A session's lock. A panic while a session was locked leaves it as the last complete
/// step left it.
pub(super) fn lock(session: &Mutex<Session>) -> MutexGuard<'_, Session> {
    session
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Why a session was not inserted.
pub(super) enum Refused {
    /// The id is taken.
    Taken,
    /// The registry holds as many sessions as it may.
    Full,
}

#[derive(Default)]
pub(super) struct Registry {
    map: DashMap<String, Shared>,
    count: AtomicUsize,
    next_id: AtomicU64,
}

impl Registry {
    pub(super) fn get(&self, id: &str) -> Option<Shared> {
        // The shard's read lock is held only for the clone of the `Arc`.
        self.map.get(id).map(|s| s.value().clone())
    }

    pub(super) fn has(&self, id: &str) -> bool {
        self.map.contains_key(id)
    }

    pub(super) fn len(&self) -> usize {
        self.count.load(Ordering::Relaxed)
    }

    /// Inserts the session `make` returns, under the shard's lock, if `id` is free and the
    /// registry holds fewer than `limit` sessions (when one is given): two insertions of
    /// one id cannot both succeed, and `make` runs only for the one that does.
    pub(super) fn insert_vacant(
        &self,
        id: &str,
        limit: Option<usize>,
        make: impl FnOnce() -> Session,
    ) -> Result<(), Refused> {
        match self.map.entry(id.to_string()) {
            Entry::Occupied(_) => Err(Refused::Taken),
            Entry::Vacant(_) if limit.is_some_and(|max| self.len() >= max) => Err(Refused::Full),
            Entry::Vacant(slot) => {
                slot.insert(Arc::new(Mutex::new(make())));
                self.count.fetch_add(1, Ordering::Relaxed);
                Ok(())
            }
        }
    }

    /// Inserts or replaces (a restored session, at start).
    pub(super) fn insert(&self, id: String, session: Session) {
        if self.map.insert(id, Arc::new(Mutex::new(session))).is_none() {
            self.count.fetch_add(1, Ordering::Relaxed);
        }
    }

    pub(super) fn remove(&self, id: &str) -> Option<Shared> {
        let (_, session) = self.map.remove(id)?;
        self.count.fetch_sub(1, Ordering::Relaxed);
        Some(session)
    }

    /// A snapshot of every session, so that none is locked while the map is.
    pub(super) fn all(&self) -> Vec<Shared> {
        self.map.iter().map(|s| s.value().clone()).collect()
    }

    /// A snapshot of the sessions whose id `keep` takes.
    pub(super) fn all_where(&self, keep: impl Fn(&str) -> bool) -> Vec<Shared> {
        self.map
            .iter()
            .filter(|e| keep(e.key()))
            .map(|e| e.value().clone())
            .collect()
    }

    /// An id no session has: `s1`, `s2`, ...
    pub(super) fn new_id(&self) -> String {
        loop {
            let id = format!("s{}", self.next_id.fetch_add(1, Ordering::Relaxed) + 1);
            if !self.has(&id) {
                return id;
            }
        }
    }
}
