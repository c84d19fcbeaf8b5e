//! The zenoh door: a thin adapter between the key space of `proto::keys` and the engine.
//!
//! - Every step result, whichever door the measurement came through, is published on the
//!   session's twist key (so `servo watch` over zenoh sees a robot that uses HTTP).
//! - Measurements arrive on `<prefix>/sessions/*/features`, as JSON or, when the sample's
//!   encoding says so, in the compact binary form (`proto::compact`), and are stepped in
//!   the subscriber callback itself (a step is microseconds; a hop through a task would
//!   cost more than the work). The result goes out on `<prefix>/sessions/<id>/twist`
//!   through a publisher declared once per session, with real-time priority, express
//!   delivery (configurable, see [`ZenohSettings::express`]) and drop-on-congestion: a late
//!   twist is worth less than the next one. It is JSON (encoding `application/json`) unless
//!   the compact measurement asked for the compact result (`proto::compact::Reply`);
//!   results of steps through HTTP, and refusals of payloads that cannot be read, are JSON.
//! - For each session it has stepped, the door declares the twist publisher and the
//!   features key (`Declared` says why the key) and undeclares both when the session
//!   is deleted through either door; `/metrics` counts them.
//! - A measurement that cannot be read or is refused gets a `rejected` result with a zero
//!   twist on the twist key: a robot never waits on silence.
//! - Set-points arrive on `<prefix>/sessions/*/setpoint`.
//! - Queryables answer `<prefix>/sessions`, `<prefix>/sessions/*/{state,config,history,
//!   setpoint,delete,reset}`; `config` with a payload creates or reconfigures the session,
//!   `setpoint` with a payload sets it and confirms (a plain put does not).
//! - A liveliness token `<prefix>/service` announces the service; a robot's token
//!   `<prefix>/robots/<id>` going away marks its session stale at once.

use std::sync::Arc;

use proto::compact::{self, Reply};
use proto::{ErrorBody, ErrorDetail, StepResult, keys};
use serde::Serialize;
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::Query;
use zenoh::sample::SampleKind;

use crate::engine::{Door, Engine, EngineObserver};
use crate::error::ServiceError;
use crate::sharded_map::ShardedMap;

/// Room for a 12-point result in JSON (about 800 bytes) so that encoding does not regrow
/// the buffer; the compact form is about 220.
const RESULT_BYTES: usize = 1024;

/// How the service joins zenoh.
#[derive(Debug, Clone, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct ZenohSettings {
    /// `peer` or `client`.
    pub mode: String,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`.
    pub listen: Vec<String>,
    /// Endpoints to connect to.
    pub connect: Vec<String>,
    /// Multicast scouting (off by default: endpoints are explicit).
    pub multicast_scouting: bool,
    /// A zenoh configuration file (JSON5 or YAML), applied first. Its link settings are
    /// kept: `proto::keys::LINK_TUNING` is applied only without a file.
    pub config_file: Option<std::path::PathBuf>,
    /// Key prefix, default `servo`.
    pub prefix: String,
    /// Twists with zenoh's express flag: each sent at once in a batch of its own. On by
    /// default. A large fleet on a busy host does better with it off: zenoh then batches
    /// what is queued while the link is busy, and still sends at once when it is idle
    /// (docs/benchmarks.md has both).
    pub express: bool,
}

impl Default for ZenohSettings {
    fn default() -> Self {
        Self {
            mode: "peer".into(),
            listen: vec!["tcp/127.0.0.1:7447".into()],
            connect: Vec::new(),
            multicast_scouting: false,
            config_file: None,
            prefix: keys::DEFAULT_PREFIX.into(),
            express: true,
        }
    }
}

impl ZenohSettings {
    /// The zenoh configuration these settings describe.
    pub fn to_config(&self) -> anyhow::Result<zenoh::Config> {
        use anyhow::Context;
        let mut config = match &self.config_file {
            Some(path) => zenoh::Config::from_file(path)
                .map_err(|e| anyhow::anyhow!("{e}"))
                .with_context(|| format!("reading zenoh config {}", path.display()))?,
            None => zenoh::Config::default(),
        };
        let set = |config: &mut zenoh::Config, key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|e| anyhow::anyhow!("zenoh config {key} = {value}: {e}"))
        };
        set(&mut config, "mode", serde_json::to_string(&self.mode)?)?;
        if !self.listen.is_empty() {
            set(
                &mut config,
                "listen/endpoints",
                serde_json::to_string(&self.listen)?,
            )?;
        }
        if !self.connect.is_empty() {
            set(
                &mut config,
                "connect/endpoints",
                serde_json::to_string(&self.connect)?,
            )?;
        }
        set(
            &mut config,
            "scouting/multicast/enabled",
            self.multicast_scouting.to_string(),
        )?;
        // A zenoh configuration file of the user's owns the link settings; without one the
        // service applies the tuning both ends share.
        if self.config_file.is_none() {
            for (key, value) in keys::LINK_TUNING {
                set(&mut config, key, value.to_string())?;
            }
        }
        Ok(config)
    }
}

/// The running zenoh door; dropping it undeclares everything, [`ZenohDoor::close`] also
/// closes the session.
pub struct ZenohDoor {
    session: zenoh::Session,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    _declared: Vec<Box<dyn Send + Sync>>,
}

struct Twists {
    session: zenoh::Session,
    prefix: String,
    express: bool,
    /// The encodings of results, JSON and compact.
    json: Encoding,
    compact: Encoding,
    publishers: ShardedMap<Arc<Declared>>,
    /// Sessions whose keys are to be declared or undeclared. Declaring from inside a
    /// subscriber callback can stall zenoh's receive path, so a task of ours does it, in
    /// order; until it has, twists go out through `Session::put` with the same QoS.
    keys: tokio::sync::mpsc::UnboundedSender<KeyChange>,
    /// Sessions asked for and not yet declared: every measurement of such a session would
    /// otherwise queue another request (and allocate its id) until the task gets to it.
    requested: ShardedMap<()>,
}

enum KeyChange {
    Declare(String),
    Undeclare(String),
}

/// What the door declares for each session it has seen a message for.
struct Declared {
    /// On a declared key expression, as zenoh advises for a key put at a high rate: it lets
    /// zenoh refer to the key by a number instead of resolving the string each time.
    twist: Publisher<'static>,
    /// The session's features key, declared only so that zenoh keeps a resource for it:
    /// a measurement on a key without one is routed by walking every resource under
    /// `sessions/` (the wildcard subscriber's matches), which made each measurement cost
    /// time in proportion to the number of sessions. With it, the route is cached.
    features: zenoh::key_expr::KeyExpr<'static>,
}

impl Twists {
    /// `result` as `reply` asks, or as JSON when it has no compact form.
    fn encode(&self, id: &str, result: &StepResult, reply: Reply) -> Option<(Vec<u8>, Reply)> {
        // The buffer goes to zenoh as the payload.
        let mut bytes = Vec::with_capacity(RESULT_BYTES);
        if reply == Reply::Compact {
            match result.encode_compact(&mut bytes) {
                Ok(()) => return Some((bytes, Reply::Compact)),
                Err(e) => {
                    tracing::warn!(session = %id, error = %e, "result sent as JSON");
                    bytes.clear();
                }
            }
        }
        match serde_json::to_writer(&mut bytes, result) {
            Ok(()) => Some((bytes, Reply::Json)),
            Err(e) => {
                tracing::error!(session = %id, error = %e, "cannot encode result");
                None
            }
        }
    }

    /// Publishes a result on the session's twist key. Only a stepped session asks for its
    /// keys to be declared: a refusal may be for an id nobody created, and declaring keys
    /// for every id a sender makes up would grow without bound.
    fn send(&self, id: &str, result: &StepResult, reply: Reply, declare_if_missing: bool) {
        let Some((bytes, reply)) = self.encode(id, result, reply) else {
            return;
        };
        let encoding = match reply {
            Reply::Json => self.json.clone(),
            Reply::Compact => self.compact.clone(),
        };
        let sent = match self.publishers.get(id) {
            Some(declared) => declared.twist.put(bytes).encoding(encoding).wait(),
            None => {
                if declare_if_missing && self.requested.get(id).is_none() {
                    let first = self
                        .requested
                        .with_shard(id, |ids| ids.insert(id.to_string(), ()).is_none());
                    if first {
                        let _ = self.keys.send(KeyChange::Declare(id.to_string()));
                    }
                }
                self.session
                    .put(keys::twist(&self.prefix, id), bytes)
                    .encoding(encoding)
                    .priority(Priority::RealTime)
                    .express(self.express)
                    .congestion_control(CongestionControl::Drop)
                    .wait()
            }
        };
        if let Err(e) = sent {
            tracing::warn!(session = %id, error = %e, "twist not sent");
        }
    }

    async fn maintain_keys(
        self: Arc<Self>,
        mut changes: tokio::sync::mpsc::UnboundedReceiver<KeyChange>,
        engine: Arc<Engine>,
    ) {
        while let Some(change) = changes.recv().await {
            match change {
                KeyChange::Declare(id) => {
                    if self.publishers.get(&id).is_none() {
                        self.declare(&id).await;
                    }
                    // Declared, or failed and to be asked for again by a later step.
                    self.requested.remove(&id);
                }
                KeyChange::Undeclare(id) => self.undeclare(&id).await,
            }
            engine.metrics.set_zenoh_declared(self.publishers.len());
        }
    }

    async fn declare(&self, id: &str) {
        let twist = match self
            .session
            .declare_keyexpr(keys::twist(&self.prefix, id))
            .await
        {
            Ok(key) => {
                self.session
                    .declare_publisher(key)
                    .priority(Priority::RealTime)
                    .express(self.express)
                    .congestion_control(CongestionControl::Drop)
                    .await
            }
            Err(e) => Err(e),
        };
        let features = self
            .session
            .declare_keyexpr(keys::features(&self.prefix, id))
            .await;
        match (twist, features) {
            (Ok(twist), Ok(features)) => {
                self.publishers
                    .insert(id.to_string(), Arc::new(Declared { twist, features }));
            }
            (Err(e), _) | (_, Err(e)) => {
                tracing::warn!(session = %id, error = %e, "cannot declare the session's keys")
            }
        }
    }

    async fn undeclare(&self, id: &str) {
        if let Some(declared) = self.publishers.remove(id)
            && let Err(e) = self.session.undeclare(declared.features.clone()).await
        {
            tracing::warn!(session = %id, error = %e, "cannot undeclare the features key");
        }
    }
}

impl EngineObserver for Twists {
    fn stepped(&self, id: &str, result: &StepResult, door: Door) {
        // The zenoh door's own steps are sent by its subscriber, as the robot asked.
        if door != Door::Zenoh {
            self.send(id, result, Reply::Json, true);
        }
    }

    fn deleted(&self, id: &str) {
        let _ = self.keys.send(KeyChange::Undeclare(id.to_string()));
    }
}

fn bad_json(e: &serde_json::Error) -> ErrorDetail {
    ErrorDetail {
        code: "bad_json".into(),
        message: e.to_string(),
    }
}

fn bad_compact(e: &compact::CompactError) -> ErrorDetail {
    ErrorDetail {
        code: "bad_compact".into(),
        message: e.to_string(),
    }
}

/// The `seq` of a payload that is JSON but not a valid measurement, so the refusal can say
/// which sample it refuses.
fn seq_of(bytes: &[u8]) -> Option<u64> {
    serde_json::from_slice::<serde_json::Value>(bytes)
        .ok()?
        .get("seq")?
        .as_u64()
}

impl ZenohDoor {
    pub async fn start(engine: Arc<Engine>, settings: &ZenohSettings) -> anyhow::Result<Self> {
        anyhow::ensure!(
            keys::valid_prefix(&settings.prefix),
            "invalid key prefix {:?}",
            settings.prefix
        );
        let session = zenoh::open(settings.to_config()?)
            .await
            .map_err(|e| anyhow::anyhow!("opening the zenoh session: {e}"))?;
        let prefix = settings.prefix.clone();
        let (keys_tx, keys_rx) = tokio::sync::mpsc::unbounded_channel();
        let twists = Arc::new(Twists {
            session: session.clone(),
            prefix: prefix.clone(),
            express: settings.express,
            json: Encoding::APPLICATION_JSON,
            compact: Encoding::from(compact::RESULT_ENCODING),
            publishers: ShardedMap::default(),
            keys: keys_tx,
            requested: ShardedMap::default(),
        });
        let mut tasks = vec![tokio::spawn(
            twists.clone().maintain_keys(keys_rx, engine.clone()),
        )];
        engine.observe(Box::new(twists.clone()));
        let z = |e: zenoh::Error| anyhow::anyhow!("zenoh: {e}");
        let mut declared: Vec<Box<dyn Send + Sync>> = Vec::new();

        let (eng, tw, pre) = (engine.clone(), twists.clone(), prefix.clone());
        let compact = Encoding::from(compact::MEASUREMENT_ENCODING);
        let features = session
            .declare_subscriber(keys::any_session(&prefix, "features"))
            .callback(move |sample| {
                let key = sample.key_expr().as_str();
                let Some(id) = keys::session_of(&pre, key) else {
                    return;
                };
                let bytes = sample.payload().to_bytes();
                let measurement = if sample.encoding() == &compact {
                    proto::Measurement::from_compact(&bytes)
                        .map_err(|e| (compact::seq_of(&bytes), bad_compact(&e)))
                } else {
                    serde_json::from_slice::<proto::Measurement>(&bytes)
                        .map(|m| (m, Reply::Json))
                        .map_err(|e| (seq_of(&bytes), bad_json(&e)))
                };
                match measurement {
                    Ok((m, reply)) => match eng.step(id, &m, Door::Zenoh) {
                        Ok(result) => tw.send(id, &result, reply, true),
                        Err(e) => {
                            let refusal = StepResult::rejected(id, Some(m.seq), e.detail());
                            tw.send(id, &refusal, reply, false)
                        }
                    },
                    Err((seq, detail)) => {
                        eng.metrics.count_error();
                        tw.send(
                            id,
                            &StepResult::rejected(id, seq, detail),
                            Reply::Json,
                            false,
                        );
                    }
                }
            })
            .await
            .map_err(z)?;
        declared.push(Box::new(features));

        let (eng, tw, pre) = (engine.clone(), twists.clone(), prefix.clone());
        let setpoints = session
            .declare_subscriber(keys::any_session(&prefix, "setpoint"))
            .callback(move |sample| {
                let Some(id) = keys::session_of(&pre, sample.key_expr().as_str()) else {
                    return;
                };
                let outcome =
                    serde_json::from_slice::<proto::Setpoint>(&sample.payload().to_bytes())
                        .map_err(|e| bad_json(&e))
                        .and_then(|s| eng.set_setpoint(id, &s.points).map_err(|e| e.detail()));
                if let Err(detail) = outcome {
                    tracing::info!(session = %id, error = %detail.message, "set-point refused");
                    let refusal = StepResult::rejected(id, None, detail);
                    tw.send(id, &refusal, Reply::Json, false);
                }
            })
            .await
            .map_err(z)?;
        declared.push(Box::new(setpoints));

        let robots = session
            .liveliness()
            .declare_subscriber(format!("{prefix}/robots/*"))
            .callback({
                let (eng, pre) = (engine.clone(), prefix.clone());
                move |sample| {
                    if sample.kind() == SampleKind::Delete
                        && let Some(id) = keys::robot_of(&pre, sample.key_expr().as_str())
                        && eng.mark_stale(id).is_ok()
                    {
                        tracing::info!(session = %id, "robot left: session stale");
                    }
                }
            })
            .await
            .map_err(z)?;
        declared.push(Box::new(robots));

        let token = session
            .liveliness()
            .declare_token(keys::service(&prefix))
            .await
            .map_err(z)?;
        declared.push(Box::new(token));

        for leaf in ["state", "config", "setpoint", "history", "delete", "reset"] {
            let queryable = session
                .declare_queryable(keys::any_session(&prefix, leaf))
                .await
                .map_err(z)?;
            let (eng, pre) = (engine.clone(), prefix.clone());
            tasks.push(tokio::spawn(async move {
                while let Ok(query) = queryable.recv_async().await {
                    answer_session_query(&eng, &pre, leaf, &query).await;
                }
            }));
        }
        let list = session
            .declare_queryable(keys::sessions(&prefix))
            .await
            .map_err(z)?;
        let eng = engine.clone();
        tasks.push(tokio::spawn(async move {
            while let Ok(query) = list.recv_async().await {
                let body = proto::SessionList {
                    sessions: eng.list(),
                };
                reply(&query, Ok::<_, ServiceError>(body)).await;
            }
        }));
        tracing::info!(prefix = %prefix, listen = ?settings.listen, connect = ?settings.connect, "zenoh door open");
        Ok(Self {
            session,
            tasks,
            _declared: declared,
        })
    }

    /// Closes the zenoh session (bounded in time).
    pub async fn close(self) {
        for task in &self.tasks {
            task.abort();
        }
        drop(self._declared);
        let closing = self.session.close();
        if tokio::time::timeout(std::time::Duration::from_secs(3), closing)
            .await
            .is_err()
        {
            tracing::warn!("zenoh session did not close within 3 s");
        }
    }
}

async fn reply<T: Serialize>(query: &Query, outcome: Result<T, ServiceError>) {
    let sent = match outcome.map(|body| serde_json::to_vec(&body)) {
        Ok(Ok(bytes)) => query.reply(query.key_expr().clone(), bytes).await,
        Ok(Err(e)) => {
            query
                .reply_err(
                    serde_json::to_vec(&ErrorBody::new("internal", e.to_string()))
                        .unwrap_or_default(),
                )
                .await
        }
        Err(e) => {
            let body = ErrorBody { error: e.detail() };
            query
                .reply_err(serde_json::to_vec(&body).unwrap_or_default())
                .await
        }
    };
    if let Err(e) = sent {
        tracing::warn!(key = %query.key_expr(), error = %e, "query reply not sent");
    }
}

async fn answer_session_query(engine: &Engine, prefix: &str, leaf: &str, query: &Query) {
    let Some(id) = keys::session_of(prefix, query.key_expr().as_str()) else {
        return reply(
            query,
            Err::<(), _>(ServiceError::InvalidId(query.key_expr().to_string())),
        )
        .await;
    };
    let payload = query
        .payload()
        .map(|p| p.to_bytes().into_owned())
        .filter(|p| !p.is_empty());
    match leaf {
        "state" => reply(query, engine.info(id)).await,
        "config" => match payload {
            None => reply(query, engine.info(id)).await,
            Some(bytes) => match serde_json::from_slice::<proto::SessionConfig>(&bytes) {
                Ok(config) => reply(query, engine.configure(id, config)).await,
                Err(e) => {
                    reply(
                        query,
                        Err::<(), _>(ServiceError::InvalidConfig(e.to_string())),
                    )
                    .await
                }
            },
        },
        "history" => {
            let last = payload
                .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
                .and_then(|v| v.get("last").and_then(|l| l.as_u64()))
                .map_or(usize::MAX, |l| l as usize);
            let history = engine.history(id, last).map(|steps| proto::History {
                session: id.to_string(),
                steps,
            });
            reply(query, history).await
        }
        "delete" => {
            let outcome = engine.delete(id);
            reply(query, outcome.map(|()| serde_json::json!({"deleted": id}))).await
        }
        "reset" => {
            reply(
                query,
                engine.reset(id).map(|()| serde_json::json!({"reset": id})),
            )
            .await
        }
        "setpoint" => {
            let outcome = match payload.map(|b| serde_json::from_slice::<proto::Setpoint>(&b)) {
                Some(Ok(s)) => engine.set_setpoint(id, &s.points),
                Some(Err(e)) => Err(ServiceError::InvalidConfig(format!("set-point: {e}"))),
                None => Err(ServiceError::InvalidConfig(
                    "a set-point query needs a payload".into(),
                )),
            };
            reply(query, outcome.map(|()| serde_json::json!({"setpoint": id}))).await
        }
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const WAIT: &str = "transport/link/tx/queue/congestion_control/drop/wait_before_drop";

    #[test]
    fn the_link_tuning_applies_unless_the_user_gives_a_zenoh_file() {
        let tuned = ZenohSettings::default().to_config().unwrap();
        assert_eq!(tuned.get_json(WAIT).unwrap(), "20000");
        let file = std::env::temp_dir().join(format!("servo-zenoh-{}.json5", std::process::id()));
        std::fs::write(&file, "{}").unwrap();
        let own = ZenohSettings {
            config_file: Some(file.clone()),
            ..ZenohSettings::default()
        }
        .to_config()
        .unwrap();
        let _ = std::fs::remove_file(&file);
        assert_eq!(
            own.get_json(WAIT).unwrap(),
            zenoh::Config::default().get_json(WAIT).unwrap()
        );
    }
}
