//! The zenoh side of [`crate::cluster`]: how this service joins the others on its prefix,
//! tells them what it serves, replicates its sessions to them, and takes over theirs.
//!
//! - `<prefix>/services/<id>`: this service's liveliness token; the others' tell who is live.
//! - `<prefix>/owners/<session>/<id>/<epoch>`: a token per session served here.
//! - `<prefix>/replication/<id>`: this service's changed sessions every
//!   `replicate_interval` (a slot of them at a time, in one message), a session at once
//!   when it is created or taken over, the ids it deletes, and every session when it stops
//!   on purpose; a queryable on the same key answers a service that starts.
//!
//! When a service's token goes, each survivor waits [`SETTLE`] for the rest of its tokens to
//! go too, then takes over the orphans that placement gives it. When two services serve one
//! session (a service back from a network split), the one with the lower epoch gives it up.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Duration;

use proto::{Replica, Replication, SessionSummary, keys};
use tokio::sync::mpsc;
use zenoh::liveliness::LivelinessToken;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::ConsolidationMode;
use zenoh::sample::{Locality, Sample, SampleKind};

use futures_util::future::BoxFuture;

use crate::cluster::{Cluster, OtherServices};
use crate::consensus::{Claimed, Consensus};
use crate::engine::Engine;
use crate::settings::{ClusterSettings, ZenohSettings};

use super::session_keys::SessionKeys;

/// How long a survivor waits after a service's token goes before it takes over its
/// sessions: its owner tokens, which zenoh may tell after its service token, go meanwhile.
const SETTLE: Duration = Duration::from_millis(150);

/// How long a starting service waits to be connected to one of its `connect` endpoints
/// before it looks at who serves what.
const CONNECT_WAIT: Duration = Duration::from_secs(3);

/// How long a starting service waits for the others' tokens and replicas.
const QUERY_TIMEOUT: Duration = Duration::from_secs(2);

/// What the zenoh callbacks heard that needs the engine.
pub(super) enum Heard {
    ServiceDown,
    /// Another service's owner token for this session appeared.
    Owner(String),
}

/// A service that has joined the others on its zenoh network, before its engine exists:
/// what it learnt decides which of its stored sessions it may restore.
pub struct Joined {
    pub(super) session: zenoh::Session,
    pub cluster: Arc<Cluster>,
    pub(super) declared: Vec<Box<dyn Send + Sync>>,
    pub(super) heard: mpsc::UnboundedReceiver<Heard>,
    pub(super) replicate_interval: Duration,
}

fn z(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("zenoh: {e}")
}

fn on_service(cluster: &Cluster, heard: &mpsc::UnboundedSender<Heard>, prefix: &str, s: &Sample) {
    let Some(service) = keys::service_of(prefix, s.key_expr().as_str()) else {
        return;
    };
    match s.kind() {
        SampleKind::Put => cluster.service_up(service),
        SampleKind::Delete => {
            tracing::info!(service = %service, "a service went");
            cluster.service_down(service);
            let _ = heard.send(Heard::ServiceDown);
        }
    }
}

fn on_owner(cluster: &Cluster, heard: &mpsc::UnboundedSender<Heard>, prefix: &str, s: &Sample) {
    let Some(o) = keys::owner_of(prefix, s.key_expr().as_str()) else {
        return;
    };
    match s.kind() {
        SampleKind::Put => {
            cluster.owner_up(o.session, o.service, o.epoch);
            if o.service != cluster.me() {
                let _ = heard.send(Heard::Owner(o.session.to_string()));
            }
        }
        SampleKind::Delete => cluster.owner_down(o.session, o.service, o.epoch),
    }
}

fn on_replication(cluster: &Cluster, prefix: &str, s: &Sample) {
    let Some(from) = keys::replication_of(prefix, s.key_expr().as_str()) else {
        return;
    };
    let replication = match serde_json::from_slice::<Replication>(&s.payload().to_bytes()) {
        Ok(r) if r.service == from => r,
        Ok(_) => {
            tracing::warn!(key = %s.key_expr(), "a replication in another service's name: ignored");
            return;
        }
        Err(e) => {
            tracing::warn!(key = %s.key_expr(), error = %e, "unreadable replication");
            return;
        }
    };
    for id in &replication.deleted {
        cluster.replica_delete(id);
    }
    for r in replication.replicas {
        if r.service == from {
            cluster.replica_put(r);
        }
    }
}

/// Opens the zenoh session with `config` (what `settings` describe, already checked by the
/// caller) and learns who is live, who serves what, and the replicas of the others'
/// sessions; then announces this service.
pub async fn join(
    config: zenoh::Config,
    settings: &ZenohSettings,
    cluster_settings: &ClusterSettings,
    http: Option<String>,
) -> anyhow::Result<Joined> {
    anyhow::ensure!(
        keys::valid_prefix(&settings.prefix),
        "invalid key prefix {:?}",
        settings.prefix
    );
    let session = zenoh::open(config)
        .await
        .map_err(|e| anyhow::anyhow!("opening the zenoh session: {e}"))?;
    let me = match &cluster_settings.service_id {
        Some(id) => id.clone(),
        None => session.zid().to_string(),
    };
    anyhow::ensure!(
        keys::valid_session_id(&me),
        "invalid service id {me:?}: use 1 to 64 of A-Z a-z 0-9 - _ ."
    );
    let prefix = settings.prefix.clone();
    let cluster = Arc::new(Cluster::new(me.clone(), http));
    let (tell, heard) = mpsc::unbounded_channel();

    let (c, t, p) = (cluster.clone(), tell.clone(), prefix.clone());
    let services = session
        .liveliness()
        .declare_subscriber(keys::any_service_token(&prefix))
        .history(true)
        .callback(move |s| on_service(&c, &t, &p, &s))
        .await
        .map_err(z)?;
    let (c, t, p) = (cluster.clone(), tell, prefix.clone());
    let owners = session
        .liveliness()
        .declare_subscriber(keys::any_owner(&prefix))
        .history(true)
        .callback(move |s| on_owner(&c, &t, &p, &s))
        .await
        .map_err(z)?;
    let (c, p) = (cluster.clone(), prefix.clone());
    let replicas = session
        .declare_subscriber(keys::any_replication(&prefix))
        .allowed_origin(Locality::Remote)
        .callback(move |s| on_replication(&c, &p, &s))
        .await
        .map_err(z)?;

    if !settings.connect.is_empty() {
        let end = tokio::time::Instant::now() + CONNECT_WAIT;
        while session.info().peers_zid().await.next().is_none() && tokio::time::Instant::now() < end
        {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
    learn(&session, &cluster, &prefix).await?;
    let token = session
        .liveliness()
        .declare_token(keys::service_token(&prefix, &me))
        .await
        .map_err(z)?;
    tracing::info!(service = %me, live = ?cluster.live(), replicas = cluster.replicas_held(), "joined the services on zenoh");
    Ok(Joined {
        session,
        cluster,
        declared: vec![
            Box::new(services),
            Box::new(owners),
            Box::new(replicas),
            Box::new(token),
        ],
        heard,
        replicate_interval: Duration::from_secs_f64(
            cluster_settings.replicate_interval.clamp(0.01, 60.0),
        ),
    })
}

/// Asks the network, and waits for the answers: the tokens, then the replicas.
async fn learn(session: &zenoh::Session, cluster: &Cluster, prefix: &str) -> anyhow::Result<()> {
    let live = session
        .liveliness()
        .get(keys::any_service_token(prefix))
        .timeout(QUERY_TIMEOUT)
        .await
        .map_err(z)?;
    while let Ok(reply) = live.recv_async().await {
        if let Ok(s) = reply.result()
            && let Some(service) = keys::service_of(prefix, s.key_expr().as_str())
        {
            cluster.service_up(service);
        }
    }
    let owned = session
        .liveliness()
        .get(keys::any_owner(prefix))
        .timeout(QUERY_TIMEOUT)
        .await
        .map_err(z)?;
    while let Ok(reply) = owned.recv_async().await {
        if let Ok(s) = reply.result()
            && let Some(o) = keys::owner_of(prefix, s.key_expr().as_str())
        {
            cluster.owner_up(o.session, o.service, o.epoch);
        }
    }
    let replicas = session
        .get(keys::any_replication(prefix))
        .consolidation(ConsolidationMode::None)
        .allowed_destination(Locality::Remote)
        .timeout(QUERY_TIMEOUT)
        .await
        .map_err(z)?;
    while let Ok(reply) = replicas.recv_async().await {
        if let Ok(s) = reply.result() {
            on_replication(cluster, prefix, s);
        }
    }
    Ok(())
}

/// The sessions this service serves, each announced by an owner token: declared and
/// undeclared by the one task that owns this, in the order the engine's events come.
pub(super) struct Ownership {
    engine: Arc<Engine>,
    session: zenoh::Session,
    prefix: String,
    /// Each session's token and the epoch it says.
    tokens: HashMap<String, (u64, LivelinessToken)>,
    /// The twists' keys, whose attachment says the epoch.
    keys: Arc<SessionKeys>,
    /// When sessions are owned on the consensus store: a session is claimed there before
    /// its token says it is served here.
    consensus: Option<Arc<Consensus>>,
}

/// What changes in what this service serves.
pub(super) enum Claim {
    /// Created, reconfigured, restored or taken over: announce it and replicate it now.
    Serve(String),
    /// Deleted: the others drop its replica too.
    Deleted(String),
    /// Given up to another service, which serves it now.
    Yielded(String),
}

impl Ownership {
    pub(super) fn new(
        engine: Arc<Engine>,
        session: zenoh::Session,
        prefix: String,
        keys: Arc<SessionKeys>,
        consensus: Option<Arc<Consensus>>,
    ) -> Self {
        Self {
            engine,
            session,
            prefix,
            tokens: Default::default(),
            keys,
            consensus,
        }
    }

    pub(super) async fn maintain(mut self, mut claims: mpsc::UnboundedReceiver<Claim>) {
        while let Some(claim) = claims.recv().await {
            match claim {
                Claim::Serve(id) => self.serve(&id).await,
                Claim::Deleted(id) => {
                    if let Some(consensus) = &self.consensus {
                        consensus.release(&id).await;
                    }
                    // Told first, and never dropped: a survivor that still had the replica
                    // when this service went would bring the session back.
                    let deleted = vec![id.clone()];
                    send(
                        &self.session,
                        &self.prefix,
                        &self.engine,
                        Vec::new(),
                        deleted,
                        true,
                    )
                    .await;
                    self.tokens.remove(&id);
                }
                Claim::Yielded(id) => {
                    if let Some(consensus) = &self.consensus {
                        consensus.forget(&id);
                    }
                    self.tokens.remove(&id);
                }
            }
        }
    }

    async fn serve(&mut self, id: &str) {
        let Some(cluster) = self.engine.cluster() else {
            return;
        };
        cluster.forget(id);
        if let Some(consensus) = &self.consensus {
            match consensus.claim(&self.engine, id).await {
                Claimed::Mine(_) => {}
                Claimed::Theirs(owner) => {
                    tracing::warn!(session = %id, owner = %owner, "the session is owned by another service on the store: given up here");
                    cluster.yielded_to(id, &owner);
                    let _ = self.engine.yield_session(id);
                    return;
                }
                // Claimed later, and then told again.
                Claimed::Pending => return,
            }
        }
        let Some(epoch) = self.engine.epoch(id) else {
            return;
        };
        // Claimed again at a new epoch: the twists' attachment is made anew.
        if self.keys.declared(id).is_some_and(|d| d.epoch != epoch) {
            self.keys.undeclare(id.to_string());
        }
        let current = self.tokens.get(id).map(|(e, _)| *e);
        if current != Some(epoch) {
            let key = keys::owner(&self.prefix, id, cluster.me(), epoch);
            match self.session.liveliness().declare_token(key).await {
                Ok(token) => {
                    // Deleted meanwhile: its token must not outlive it.
                    if self.engine.has(id) {
                        self.tokens.insert(id.to_string(), (epoch, token));
                    }
                }
                Err(e) => tracing::warn!(session = %id, error = %e, "owner token not declared"),
            }
        }
        if let Some(replica) = self.engine.replica(id) {
            send(
                &self.session,
                &self.prefix,
                &self.engine,
                vec![replica],
                Vec::new(),
                true,
            )
            .await;
        }
    }
}

/// Puts one [`Replication`] from this service, at low priority. Replicas of estimates and
/// steps are dropped under congestion (the next interval carries them again); those with
/// a configuration, deletions and the last word of a service that stops wait for room
/// instead (`reliable`).
async fn send(
    session: &zenoh::Session,
    prefix: &str,
    engine: &Engine,
    replicas: Vec<Replica>,
    deleted: Vec<String>,
    reliable: bool,
) {
    let Some(cluster) = engine.cluster() else {
        return;
    };
    let count = replicas.len();
    let replication = Replication {
        service: cluster.me().to_string(),
        replicas,
        deleted,
    };
    let bytes = match serde_json::to_vec(&replication) {
        Ok(bytes) => bytes,
        Err(e) => {
            tracing::error!(error = %e, "cannot encode a replication");
            return;
        }
    };
    let congestion = if reliable {
        CongestionControl::Block
    } else {
        CongestionControl::Drop
    };
    let sent = session
        .put(keys::replication(prefix, cluster.me()), bytes)
        .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
        .priority(Priority::DataLow)
        .congestion_control(congestion)
        .await;
    match sent {
        Ok(()) => engine.metrics().count_replicas_sent(count),
        Err(e) => tracing::warn!(error = %e, replicas = count, "replication not sent"),
    }
}

/// Sends every session's replica, waiting for room on the links (at most 2 s): the last
/// word of a service that stops, so that whoever takes its sessions over loses no step.
pub(super) async fn hand_over(engine: &Engine, session: &zenoh::Session, prefix: &str) {
    if engine.cluster().is_none_or(|c| c.alone()) {
        return;
    }
    let sending = send(
        session,
        prefix,
        engine,
        engine.replicas_now(),
        Vec::new(),
        true,
    );
    if tokio::time::timeout(Duration::from_secs(2), sending)
        .await
        .is_err()
    {
        tracing::warn!("the last replicas were not sent within 2 s");
    }
}

/// How many slots a replication interval is cut into: every session's replica at once
/// would be one burst that queues behind (and delays) the twists on the same links.
const SLOTS: u64 = 8;

/// Replicates the sessions that changed, each at most once every `interval`, a slot of
/// them every `interval / SLOTS`, in one message.
pub(super) async fn replicate(
    engine: Arc<Engine>,
    session: zenoh::Session,
    prefix: String,
    interval: Duration,
) {
    let mut tick = tokio::time::interval(interval / SLOTS as u32);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    for slot in (0..SLOTS).cycle() {
        tick.tick().await;
        if engine.cluster().is_none_or(|c| c.alone()) {
            continue;
        }
        let due = {
            let engine = engine.clone();
            tokio::task::spawn_blocking(move || engine.replicas_due(slot, SLOTS)).await
        };
        let due = match due {
            Ok(due) => due,
            Err(e) => {
                tracing::error!(error = %e, "replication failed");
                continue;
            }
        };
        // A new configuration must not be lost: the replicas after it do not carry it.
        let (full, light): (Vec<_>, Vec<_>) = due.into_iter().partition(|r| r.config.is_some());
        if !full.is_empty() {
            send(&session, &prefix, &engine, full, Vec::new(), true).await;
        }
        if !light.is_empty() {
            send(&session, &prefix, &engine, light, Vec::new(), false).await;
        }
    }
}

/// Acts on what the callbacks heard: takes over the sessions of services that went, and
/// gives up sessions another service serves at a higher epoch.
pub(super) async fn follow(engine: Arc<Engine>, mut heard: mpsc::UnboundedReceiver<Heard>) {
    let Some(cluster) = engine.cluster().cloned() else {
        return;
    };
    while let Some(h) = heard.recv().await {
        // On a consensus store, the store decides (`crate::consensus`).
        if engine.fence().is_some() {
            continue;
        }
        match h {
            Heard::ServiceDown => {
                tokio::time::sleep(SETTLE).await;
                for replica in cluster.orphans() {
                    let id = replica.id.clone();
                    if let Err(e) = engine.adopt(replica) {
                        tracing::warn!(session = %id, error = %e, "session not taken over");
                    }
                }
            }
            Heard::Owner(id) => {
                if let Some(epoch) = engine.epoch(&id)
                    && cluster.yields(&id, epoch)
                {
                    let _ = engine.yield_session(&id);
                }
            }
        }
    }
}

/// Answers a starting service's `get` on `<prefix>/replication/*` with every session here.
pub(super) async fn answer_replicas(
    engine: Arc<Engine>,
    queryable: zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<zenoh::query::Query>>,
    prefix: String,
) {
    while let Ok(query) = queryable.recv_async().await {
        let Some(cluster) = engine.cluster() else {
            continue;
        };
        let all = Replication {
            service: cluster.me().to_string(),
            replicas: engine.replicas_now(),
            deleted: Vec::new(),
        };
        let key = keys::replication(&prefix, cluster.me());
        if let Ok(bytes) = serde_json::to_vec(&all)
            && let Err(e) = query.reply(key, bytes).await
        {
            tracing::warn!(error = %e, "replication reply not sent");
        }
    }
}

/// The other services' session lists, for a list from this service's HTTP door that
/// covers them all.
pub(super) struct Remote {
    pub(super) session: zenoh::Session,
    pub(super) prefix: String,
}

impl OtherServices for Remote {
    fn sessions(&self, timeout: Duration) -> BoxFuture<'_, anyhow::Result<Vec<SessionSummary>>> {
        Box::pin(async move {
            let replies = self
                .session
                .get(keys::sessions(&self.prefix))
                .consolidation(ConsolidationMode::None)
                .allowed_destination(Locality::Remote)
                .timeout(timeout)
                .await
                .map_err(z)?;
            let mut all = Vec::new();
            while let Ok(reply) = replies.recv_async().await {
                let Ok(sample) = reply.result() else {
                    continue;
                };
                match serde_json::from_slice::<proto::SessionList>(&sample.payload().to_bytes()) {
                    Ok(list) => all.extend(list.sessions),
                    Err(e) => tracing::warn!(error = %e, "an unreadable session list: skipped"),
                }
            }
            Ok(all)
        })
    }
}
