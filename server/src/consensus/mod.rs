//! Who owns each session, decided on a consensus store (etcd), so that no robot ever has
//! two controllers (docs/deployment.md, "Ownership on etcd"):
//!
//! - this service holds one lease, renewed in the background every quarter of its time to
//!   live, and its key `<prefix>/services/<id>` on it;
//! - a session is owned by the service named in its key `<prefix>/owners/<session>`; the
//!   key is written on the owner's lease by a transaction that succeeds only if it is
//!   absent, and the revision of that write is the session's ownership epoch (every twist
//!   carries it);
//! - when a service's lease expires, etcd deletes its keys at once: every survivor sees its
//!   service key gone and claims, from the replicas it holds, the dead service's sessions,
//!   the one placement picks first and the others after a short while; one transaction wins
//!   each;
//! - a service whose lease etcd no longer has gives up every session another service owns
//!   now, and claims again the ones nobody took;
//! - the fence ([`crate::fence`]) stops this service commanding before its lease can expire.
//!
//! `etcd`: the store's few calls.

pub mod etcd;

use std::collections::{BTreeSet, HashMap};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use futures_util::StreamExt;

use crate::cluster::Cluster;
use crate::engine::Engine;
use crate::fence::{Fence, StoreState};
use etcd::{Etcd, EtcdError, Put};

/// Claims in flight at once after a new lease or when a service went: a takeover of
/// thousands of sessions is then a few round trips to the store, not thousands.
const CONCURRENT_CLAIMS: usize = 64;

/// What a claim of a session came to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Claimed {
    /// This service owns it at this epoch.
    Mine(u64),
    /// Another service owns it.
    Theirs(String),
    /// Not decided yet: the store is unreachable, or the key is still on an earlier
    /// lease of this service (a restart within the lease). Tried again.
    Pending,
}

#[derive(Default)]
struct State {
    lease: Option<i64>,
    /// The sessions owned here, at their epochs.
    owned: HashMap<String, u64>,
    /// Sessions here whose claim is to be tried again.
    pending: BTreeSet<String>,
    /// The services whose keys were there at the last look.
    live: BTreeSet<String>,
    /// Since when each orphan (a replica whose service is not live) has been seen.
    orphaned: HashMap<String, Instant>,
}

/// This service's part in ownership on the store.
pub struct Consensus {
    etcd: Etcd,
    me: String,
    /// `<prefix>/`: the store's keys of this service's zenoh prefix.
    root: String,
    lease_asked: Duration,
    fence: Arc<Fence>,
    state: Mutex<State>,
}

/// How much before the lease can expire at the store this service stops commanding: a
/// fifth of the lease (200 ms of the default second). It covers the renewal's own trip to
/// the store (the lease there runs from when etcd got it, later than it was sent) and the
/// time between a step's check of the fence and its twist leaving.
pub fn margin(ttl: Duration) -> Duration {
    ttl / 5
}

impl Consensus {
    /// Ownership on the etcd members at `endpoints` for service `me` on zenoh prefix
    /// `prefix`, with leases of `lease` (whole seconds).
    pub fn new(
        endpoints: &[String],
        me: &str,
        prefix: &str,
        lease: Duration,
        fence: Arc<Fence>,
    ) -> Result<Self, EtcdError> {
        Ok(Self {
            etcd: Etcd::new(endpoints, lease.max(Duration::from_secs(1)) / 4)?,
            me: me.to_string(),
            root: format!("{prefix}/"),
            lease_asked: lease,
            fence,
            state: Mutex::default(),
        })
    }

    fn state(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn owner_key(&self, id: &str) -> String {
        format!("{}owners/{id}", self.root)
    }

    fn service_key(&self) -> String {
        format!("{}services/{}", self.root, self.me)
    }

    pub fn fence(&self) -> &Arc<Fence> {
        &self.fence
    }

    /// Claims session `id`, here already, for this service.
    pub async fn claim(&self, engine: &Engine, id: &str) -> Claimed {
        let lease = {
            let mut state = self.state();
            if let Some(&epoch) = state.owned.get(id) {
                return Claimed::Mine(epoch);
            }
            match state.lease {
                Some(lease) => lease,
                None => {
                    state.pending.insert(id.to_string());
                    return Claimed::Pending;
                }
            }
        };
        let claimed = match self
            .etcd
            .put_if_absent(&self.owner_key(id), &self.me, lease)
            .await
        {
            Ok(Put::Written(epoch)) => Claimed::Mine(epoch),
            Ok(Put::Held(kv)) if kv.value == self.me && kv.lease == lease => {
                Claimed::Mine(kv.mod_revision)
            }
            Ok(Put::Held(kv)) if kv.value == self.me => Claimed::Pending,
            Ok(Put::Held(kv)) => Claimed::Theirs(kv.value),
            Err(e) => {
                tracing::debug!(session = %id, error = %e, "claim not made");
                Claimed::Pending
            }
        };
        let mut state = self.state();
        match &claimed {
            Claimed::Mine(epoch) => {
                state.pending.remove(id);
                state.owned.insert(id.to_string(), *epoch);
                engine.set_epoch(id, *epoch);
            }
            Claimed::Pending => {
                state.pending.insert(id.to_string());
            }
            Claimed::Theirs(_) => {
                state.pending.remove(id);
            }
        }
        claimed
    }

    /// The session was deleted here: its key goes (if it is still this service's).
    pub async fn release(&self, id: &str) {
        let owned = {
            let mut state = self.state();
            state.pending.remove(id);
            state.owned.remove(id).is_some()
        };
        if owned && let Err(e) = self.etcd.delete_if(&self.owner_key(id), &self.me).await {
            tracing::warn!(session = %id, error = %e, "ownership key not deleted: it goes with the lease");
        }
    }

    /// The session was given up here: nothing to write (its key is another's, or gone).
    pub fn forget(&self, id: &str) {
        let mut state = self.state();
        state.pending.remove(id);
        state.owned.remove(id);
    }

    /// Keeps the lease and the claims, and takes over the sessions of services that
    /// went, until the task is dropped.
    pub async fn run(self: Arc<Self>, engine: Arc<Engine>) {
        let keep = self.clone().keep_leased(engine.clone());
        let watch = self.clone().watch_services(engine);
        tokio::join!(keep, watch);
    }

    async fn keep_leased(self: Arc<Self>, engine: Arc<Engine>) {
        let mut told_unreachable = false;
        loop {
            let lease = self.state().lease;
            let sent = Instant::now();
            let mut interval = self.lease_asked / 4;
            match lease {
                None => match self.grant().await {
                    Ok(ttl) => {
                        self.fence.renewed(sent, ttl, margin(ttl));
                        interval = ttl / 4;
                        told_unreachable = false;
                        tracing::info!(service = %self.me, lease_s = ttl.as_secs(), "leased on the store");
                        self.claim_all(&engine).await;
                    }
                    Err(e) => {
                        if !told_unreachable {
                            tracing::warn!(error = %e, "the store is unreachable: this service commands no robot until it is back");
                            told_unreachable = true;
                        }
                        self.fence.unreachable();
                    }
                },
                Some(id) => match self.etcd.keep_alive(id).await {
                    Ok(Some(ttl)) => {
                        self.fence.renewed(sent, ttl, margin(ttl));
                        interval = ttl / 4;
                        if told_unreachable {
                            tracing::info!("the store answers again: lease renewed");
                            told_unreachable = false;
                        }
                    }
                    Ok(None) => {
                        self.fence.close(StoreState::Lost);
                        tracing::warn!(service = %self.me, "the store has no lease of this service any more: its sessions stop, and those another service took are given up");
                        let owned: Vec<String> = {
                            let mut state = self.state();
                            state.lease = None;
                            state.owned.drain().map(|(id, _)| id).collect()
                        };
                        // Unclaimed until claimed again: the fence opens with the next
                        // lease, before the claims are decided.
                        for id in &owned {
                            engine.set_epoch(id, 0);
                        }
                        self.state().pending.extend(owned);
                        continue;
                    }
                    Err(e) => {
                        if !told_unreachable {
                            let left = self.fence.remaining(Instant::now());
                            tracing::warn!(error = %e, commanding_for_ms = left.as_millis() as u64, "the store is unreachable: commanding until the lease could expire, then stopping");
                            told_unreachable = true;
                        }
                        self.fence.unreachable();
                    }
                },
            }
            tokio::time::sleep(interval.max(Duration::from_millis(50))).await;
        }
    }

    /// A new lease, and this service's key on it.
    async fn grant(&self) -> Result<Duration, EtcdError> {
        let lease = self.etcd.grant(self.lease_asked).await?;
        if let Err(e) = self.etcd.put(&self.service_key(), &self.me, lease.id).await {
            let _ = self.etcd.revoke(lease.id).await;
            return Err(e);
        }
        self.state().lease = Some(lease.id);
        Ok(lease.ttl)
    }

    /// Claims every session here: after a new lease, what this service had is either still
    /// nobody's (claimed again, at a new epoch) or another's (given up).
    async fn claim_all(&self, engine: &Engine) {
        futures_util::stream::iter(engine.ids())
            .for_each_concurrent(CONCURRENT_CLAIMS, |id| async move {
                self.settle(engine, &id).await
            })
            .await;
    }

    async fn settle(&self, engine: &Engine, id: &str) {
        match self.claim(engine, id).await {
            Claimed::Theirs(service) => {
                tracing::warn!(session = %id, owner = %service, "the session is another service's now: given up");
                if let Some(cluster) = engine.cluster() {
                    cluster.yielded_to(id, &service);
                }
                let _ = engine.yield_session(id);
            }
            Claimed::Mine(_) => engine.claimed(id),
            Claimed::Pending => {}
        }
    }

    async fn watch_services(self: Arc<Self>, engine: Arc<Engine>) {
        let poll =
            (self.lease_asked / 20).clamp(Duration::from_millis(20), Duration::from_millis(100));
        let mut tick = tokio::time::interval(poll);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        for looks in 0u64.. {
            tick.tick().await;
            if !self.fence.open(Instant::now()) {
                continue;
            }
            let prefix = format!("{}services/", self.root);
            let live: BTreeSet<String> = match self.etcd.range(&prefix).await {
                Ok(kvs) => kvs
                    .into_iter()
                    .filter_map(|kv| kv.key.strip_prefix(&prefix).map(str::to_string))
                    .collect(),
                Err(_) => continue,
            };
            let (pending, changed, orphans_seen) = {
                let mut state = self.state();
                let changed = state.live != live;
                state.live = live.clone();
                let pending: Vec<String> = state.pending.iter().cloned().collect();
                (pending, changed, !state.orphaned.is_empty())
            };
            let (me, engine_ref): (&Self, &Engine) = (&self, &engine);
            futures_util::stream::iter(pending)
                .for_each_concurrent(CONCURRENT_CLAIMS, |id| async move {
                    if engine_ref.has(&id) {
                        me.settle(engine_ref, &id).await;
                    } else {
                        me.state().pending.remove(&id);
                    }
                })
                .await;
            // Orphans come when a service leaves; the replicas are looked through then,
            // while there are orphans, and once a second besides (a late replica of a
            // service gone before it came): not at every look, since the replicas'
            // lock is also the one the measurements of other services' sessions take.
            if changed || orphans_seen || looks % 20 == 0 {
                self.take_over(&engine, &live, poll).await;
            }
        }
    }

    /// Claims the sessions whose replicas name a service that is not live: the one
    /// placement picks among the live services at once, any other holder of a replica
    /// after three looks (in case the picked one has none).
    async fn take_over(&self, engine: &Engine, live: &BTreeSet<String>, poll: Duration) {
        let Some(cluster) = engine.cluster() else {
            return;
        };
        let orphans = cluster.replicas_not_of(live);
        let now = Instant::now();
        let due: Vec<String> = {
            let mut state = self.state();
            state.orphaned.retain(|id, _| orphans.contains(id));
            orphans
                .into_iter()
                .filter(|id| {
                    let since = *state.orphaned.entry(id.clone()).or_insert(now);
                    proto::placement::place(id, live.iter().map(String::as_str))
                        == Some(self.me.as_str())
                        || now.duration_since(since) >= poll * 3
                })
                .collect()
        };
        let Some(lease) = self.state().lease else {
            return;
        };
        futures_util::stream::iter(due)
            .for_each_concurrent(CONCURRENT_CLAIMS, |id| {
                self.take_one(engine, cluster, id, lease)
            })
            .await;
    }

    /// Claims the orphan `id` and, won, creates it from its replica.
    async fn take_one(&self, engine: &Engine, cluster: &Cluster, id: String, lease: i64) {
        match self
            .etcd
            .put_if_absent(&self.owner_key(&id), &self.me, lease)
            .await
        {
            Ok(Put::Written(epoch)) => {
                self.state().orphaned.remove(&id);
                let Some(replica) = cluster.take_replica(&id) else {
                    let _ = self.etcd.delete_if(&self.owner_key(&id), &self.me).await;
                    return;
                };
                self.state().owned.insert(id.clone(), epoch);
                match engine.adopt_at(replica, epoch) {
                    Ok(true) => {}
                    // Here already (restored, its claim not decided): it is this
                    // service's now, at this epoch.
                    Ok(false) => {
                        self.state().pending.remove(&id);
                        engine.set_epoch(&id, epoch);
                        engine.claimed(&id);
                    }
                    Err(e) => {
                        tracing::warn!(session = %id, error = %e, "session not taken over");
                        self.state().owned.remove(&id);
                        let _ = self.etcd.delete_if(&self.owner_key(&id), &self.me).await;
                    }
                }
            }
            Ok(Put::Held(kv)) if kv.value != self.me => {
                // Taken by another: its replica names it from now on, so that it is
                // taken over from here if that one goes too.
                self.state().orphaned.remove(&id);
                cluster.reassign(&id, &kv.value);
            }
            Ok(Put::Held(_)) => {}
            Err(e) => tracing::debug!(session = %id, error = %e, "takeover not tried"),
        }
    }

    /// The service stops on purpose: its lease goes now, and its keys with it, so that the
    /// others take its sessions over at once.
    pub async fn resign(&self) {
        self.fence.close(StoreState::Starting);
        let lease = self.state().lease.take();
        if let Some(lease) = lease
            && let Err(e) = self.etcd.revoke(lease).await
        {
            tracing::warn!(error = %e, "the lease was not revoked: the others take over when it expires");
        }
    }

    /// What `/healthz` says of ownership.
    pub fn health(&self) -> proto::OwnershipHealth {
        let now = Instant::now();
        let state = self.state();
        proto::OwnershipHealth {
            store: self.fence.store().as_str().to_string(),
            commanding: self.fence.open(now),
            lease_left_s: self.fence.remaining(now).as_secs_f64(),
            owned: state.owned.len(),
            pending: state.pending.len(),
            services_live: state.live.len(),
        }
    }
}
