//! Sessions that survive a restart: configurations, set-points and depth estimates in an
//! embedded redb database, one JSON record per session.
//!
//! The engine writes a record when a configuration or set-point changes, the estimates of
//! changed sessions at a bounded interval, and everything on graceful shutdown. redb commits
//! are durable (fsynced), so a killed service restarts from its last write.

use std::path::Path;

use redb::{Database, ReadableDatabase, ReadableTable, TableDefinition};
use serde::{Deserialize, Serialize};

use crate::error::ServiceError;
use crate::session::Session;

const SESSIONS: TableDefinition<&str, &[u8]> = TableDefinition::new("sessions_v1");

/// What is kept of a session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PersistedSession {
    /// The configuration, with its id and current set-point.
    pub config: proto::SessionConfig,
    /// The adaptive law's inverse depth estimates, 1/m.
    pub inverse_depths: Option<Vec<f64>>,
}

impl PersistedSession {
    pub fn of(session: &Session) -> Self {
        Self {
            config: session.config().clone(),
            inverse_depths: session.estimates().map(<[f64]>::to_vec),
        }
    }
}

pub struct Store {
    db: Database,
}

fn storage<E: std::fmt::Display>(e: E) -> ServiceError {
    ServiceError::Storage(e.to_string())
}

impl Store {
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

    pub fn save(&self, session: &PersistedSession) -> Result<(), ServiceError> {
        self.save_all(std::slice::from_ref(session))
    }

    /// Writes the records in one transaction.
    pub fn save_all(&self, sessions: &[PersistedSession]) -> Result<(), ServiceError> {
        if sessions.is_empty() {
            return Ok(());
        }
        let txn = self.db.begin_write().map_err(storage)?;
        {
            let mut table = txn.open_table(SESSIONS).map_err(storage)?;
            for s in sessions {
                let id = s.config.id.as_deref().unwrap_or_default();
                let bytes = serde_json::to_vec(s).map_err(storage)?;
                table.insert(id, bytes.as_slice()).map_err(storage)?;
            }
        }
        txn.commit().map_err(storage)
    }

    pub fn remove(&self, id: &str) -> Result<(), ServiceError> {
        let txn = self.db.begin_write().map_err(storage)?;
        {
            let mut table = txn.open_table(SESSIONS).map_err(storage)?;
            table.remove(id).map_err(storage)?;
        }
        txn.commit().map_err(storage)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_survive_reopening() {
        let dir = std::env::temp_dir().join(format!("servo-store-{}", std::process::id()));
        let path = dir.join("sessions.redb");
        let _ = std::fs::remove_file(&path);
        let camera = proto::Camera {
            fx: 800.0,
            fy: 800.0,
            cx: 320.0,
            cy: 240.0,
        };
        let mut config = proto::SessionConfig::new(camera, 4);
        config.id = Some("a".into());
        let record = PersistedSession {
            config,
            inverse_depths: Some(vec![2.0, 3.0, 4.0, 5.0]),
        };
        {
            let store = Store::open(&path).unwrap();
            store.save(&record).unwrap();
            let mut other = record.clone();
            other.config.id = Some("b".into());
            store.save(&other).unwrap();
            store.remove("b").unwrap();
        }
        let store = Store::open(&path).unwrap();
        assert_eq!(store.load_all().unwrap(), vec![record]);
        let _ = std::fs::remove_dir_all(dir);
    }
}
