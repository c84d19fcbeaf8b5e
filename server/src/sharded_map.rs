//! A map split into independently locked shards: lookups of different keys rarely touch the
//! same lock, and a lookup holds its shard's read lock only for the clone of one value.

use std::collections::HashMap;
use std::collections::hash_map::DefaultHasher;
use std::hash::{Hash, Hasher};
use std::sync::RwLock;

const SHARDS: usize = 32;

pub struct ShardedMap<V> {
    shards: Vec<RwLock<HashMap<String, V>>>,
}

impl<V: Clone> Default for ShardedMap<V> {
    fn default() -> Self {
        Self {
            shards: (0..SHARDS).map(|_| RwLock::new(HashMap::new())).collect(),
        }
    }
}

impl<V: Clone> ShardedMap<V> {
    fn shard(&self, key: &str) -> &RwLock<HashMap<String, V>> {
        let mut h = DefaultHasher::new();
        key.hash(&mut h);
        &self.shards[(h.finish() as usize) % SHARDS]
    }

    pub fn get(&self, key: &str) -> Option<V> {
        self.shard(key)
            .read()
            .unwrap_or_else(|p| p.into_inner())
            .get(key)
            .cloned()
    }

    /// Runs `f` on the key's shard under its write lock (insert-if-absent and the like).
    pub fn with_shard<R>(&self, key: &str, f: impl FnOnce(&mut HashMap<String, V>) -> R) -> R {
        f(&mut self.shard(key).write().unwrap_or_else(|p| p.into_inner()))
    }

    pub fn insert(&self, key: String, value: V) -> Option<V> {
        self.with_shard(&key.clone(), |m| m.insert(key, value))
    }

    pub fn remove(&self, key: &str) -> Option<V> {
        self.with_shard(key, |m| m.remove(key))
    }

    pub fn len(&self) -> usize {
        self.shards
            .iter()
            .map(|s| s.read().unwrap_or_else(|p| p.into_inner()).len())
            .sum()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// A snapshot of every value.
    pub fn values(&self) -> Vec<V> {
        self.shards
            .iter()
            .flat_map(|s| {
                s.read()
                    .unwrap_or_else(|p| p.into_inner())
                    .values()
                    .cloned()
                    .collect::<Vec<_>>()
            })
            .collect()
    }
}
