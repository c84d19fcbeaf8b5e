//! The zenoh transport: measurements and set-points put on the session's keys, twists taken
//! from its twist key, everything else as `get` on the service's queryables.
//!
//! Each session's twist key gets one subscriber, declared on first use and kept; a step
//! registers its sequence number and waits for the result that carries it. zenoh reconnects
//! by itself when the service comes back, and re-declares the subscribers.
//!
//! A twist counts only when it names the service that sent it (its attachment, which every
//! service sets: [`proto::twist_attachment`]) and, with [`ZenohOptions::services`], when
//! that is one of them. Anything else on a twist key is dropped, counted
//! ([`ZenohTransport::refused_twists`]) and logged: a robot never acts on it. Who may put on
//! twist keys at all is the service's access control (docs/security.md).
//!
//! Of the twists that count, one whose ownership epoch is below the highest this client has
//! seen for its session comes from a service that lost the session to another: it is
//! dropped too, and counted ([`ZenohTransport::stale_twists`]). A robot obeys one
//! controller, the latest owner, even while two answer it (docs/deployment.md).

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use proto::{StepResult, compact, keys, twist_attachment};
use serde::Serialize;
use serde::de::DeserializeOwned;
use tokio::sync::{mpsc, oneshot};
use zenoh::Wait;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};

use crate::error::ClientError;

/// A zenoh user name and password; `Debug` does not show the password.
#[derive(Clone, PartialEq, Eq)]
pub struct Credentials {
    /// The user name, a line of the service's users file.
    pub user: String,
    /// Its password.
    pub password: String,
}

impl Credentials {
    /// The login of `user`, when there is one, with `password` (empty when none is given).
    pub fn of(user: Option<String>, password: Option<String>) -> Option<Self> {
        user.map(|user| Self {
            user,
            password: password.unwrap_or_default(),
        })
    }
}

impl std::fmt::Debug for Credentials {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Credentials {{ user: {:?}, password: <redacted> }}",
            self.user
        )
    }
}

/// How the client joins zenoh.
#[derive(Debug, Clone)]
pub struct ZenohOptions {
    /// Endpoints of the service (or a router), e.g. `tcp/127.0.0.1:7447`.
    pub connect: Vec<String>,
    /// `peer` (default) or `client`.
    pub mode: String,
    /// Multicast scouting; off by default.
    pub multicast_scouting: bool,
    /// Key prefix; default `servo`.
    pub prefix: String,
    /// Measurements with zenoh's express flag (each sent at once in a batch of its own);
    /// on by default. Off lets zenoh batch what is queued while the link is busy, for many
    /// robots sharing one session.
    pub express: bool,
    /// Measurements in the compact binary encoding (`proto::compact`) instead of JSON, and
    /// their results asked for in the compact form: the same values, read and written in a
    /// fraction of the time. Off by default. Results in either form are read either way.
    pub compact: bool,
    /// Logs in to the service with these (its `[zenoh.auth]`); none by default.
    pub credentials: Option<Credentials>,
    /// The ids of the services whose twists count; empty (the default): any service's.
    pub services: Vec<String>,
    /// A zenoh configuration file applied first (TLS certificates, say); the options
    /// above then override its mode, endpoints, scouting and login, and its link settings
    /// are kept (`proto::keys::LINK_TUNING` applies only without a file).
    pub config_file: Option<std::path::PathBuf>,
}

impl ZenohOptions {
    /// Options that connect to `endpoint` (e.g. `tcp/127.0.0.1:7447`), defaults otherwise.
    pub fn connect(endpoint: impl Into<String>) -> Self {
        Self {
            connect: vec![endpoint.into()],
            mode: "peer".into(),
            multicast_scouting: false,
            prefix: keys::DEFAULT_PREFIX.into(),
            express: true,
            compact: false,
            credentials: None,
            services: Vec::new(),
            config_file: None,
        }
    }

    /// The zenoh configuration, built as every program of the project builds one
    /// (`proto::zenoh_config`): a client connects and never listens, and its link tuning
    /// applies unless [`ZenohOptions::config_file`] is given.
    fn config(&self) -> Result<zenoh::Config, ClientError> {
        proto::zenoh_config::Join {
            mode: &self.mode,
            listen: Some(&[]),
            connect: Some(&self.connect),
            multicast_scouting: self.multicast_scouting,
            file: self.config_file.as_deref(),
            login: self
                .credentials
                .as_ref()
                .map(|c| (c.user.as_str(), c.password.as_str())),
        }
        .config()
        .map_err(|e| ClientError::InvalidArgument(e.to_string()))
    }
}

#[derive(Default)]
struct Waiters {
    by_seq: HashMap<u64, oneshot::Sender<StepResult>>,
    streams: Vec<mpsc::Sender<StepResult>>,
}

struct SessionTwists {
    waiters: Arc<Mutex<Waiters>>,
    /// Declared once, on a declared key expression: putting through it skips resolving the
    /// key each time.
    features: Publisher<'static>,
    _subscriber: Subscriber<()>,
}

/// Which twists count: see the module's doc.
struct Trust {
    services: Vec<String>,
    refused: AtomicU64,
    logged: AtomicU64,
    stale: AtomicU64,
    stale_logged: AtomicU64,
}

/// Whether `last`, a second of the clock, is this one; makes it so.
fn logged_this_second(last: &AtomicU64) -> bool {
    let second = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    last.swap(second, Ordering::Relaxed) == second
}

impl Trust {
    /// The epoch of a twist with `attachment`, if it comes from a service this client
    /// trusts.
    fn admits(&self, attachment: Option<&zenoh::bytes::ZBytes>) -> Option<u64> {
        let bytes = attachment.map(|a| a.to_bytes());
        let sender = bytes.as_deref().and_then(twist_attachment::decode);
        let admitted = sender
            .filter(|(_, id)| self.services.is_empty() || self.services.iter().any(|s| s == id));
        if admitted.is_none() {
            let n = self.refused.fetch_add(1, Ordering::Relaxed) + 1;
            if !logged_this_second(&self.logged) {
                tracing::warn!(
                    sender = sender.map_or("(none)", |(_, id)| id),
                    refused = n,
                    "a twist not from a trusted service: ignored"
                );
            }
        }
        admitted.map(|(epoch, _)| epoch)
    }

    /// Whether a twist of `epoch` is from the session's latest owner (`highest`, the
    /// highest epoch seen for it, follows); counts and logs one that is not.
    fn current(&self, highest: &AtomicU64, epoch: u64) -> bool {
        let seen = highest.fetch_max(epoch, Ordering::Relaxed);
        if epoch >= seen {
            return true;
        }
        let n = self.stale.fetch_add(1, Ordering::Relaxed) + 1;
        if !logged_this_second(&self.stale_logged) {
            tracing::warn!(
                epoch,
                highest = seen,
                stale = n,
                "a twist from a service that lost the session: ignored"
            );
        }
        false
    }
}

/// A connection to the service over zenoh.
pub struct ZenohTransport {
    session: zenoh::Session,
    prefix: String,
    express: bool,
    compact: bool,
    trust: Arc<Trust>,
    twists: tokio::sync::Mutex<HashMap<String, Arc<SessionTwists>>>,
}

fn locked<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl ZenohTransport {
    /// Opens a zenoh session as `options` say.
    pub async fn open(options: &ZenohOptions) -> Result<Self, ClientError> {
        if !keys::valid_prefix(&options.prefix) {
            return Err(ClientError::InvalidArgument(format!(
                "invalid prefix {:?}",
                options.prefix
            )));
        }
        let session = zenoh::open(options.config()?)
            .await
            .map_err(|e| ClientError::Unreachable(format!("opening zenoh: {e}")))?;
        Ok(Self {
            session,
            prefix: options.prefix.clone(),
            express: options.express,
            compact: options.compact,
            trust: Arc::new(Trust {
                services: options.services.clone(),
                refused: AtomicU64::new(0),
                logged: AtomicU64::new(0),
                stale: AtomicU64::new(0),
                stale_logged: AtomicU64::new(0),
            }),
            twists: tokio::sync::Mutex::new(HashMap::new()),
        })
    }

    /// How many samples on twist keys were not taken for twists: no service named as their
    /// sender, or one not in [`ZenohOptions::services`].
    pub fn refused_twists(&self) -> u64 {
        self.trust.refused.load(Ordering::Relaxed)
    }

    /// How many twists from trusted services were dropped because a higher ownership epoch
    /// had been seen for their session: twists of a service that lost it.
    pub fn stale_twists(&self) -> u64 {
        self.trust.stale.load(Ordering::Relaxed)
    }

    /// The key prefix in use.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The zenoh session, for what the client does not wrap.
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    async fn twists(&self, id: &str) -> Result<Arc<SessionTwists>, ClientError> {
        let mut map = self.twists.lock().await;
        if let Some(t) = map.get(id) {
            return Ok(t.clone());
        }
        let waiters: Arc<Mutex<Waiters>> = Arc::default();
        let w = waiters.clone();
        let trust = self.trust.clone();
        let highest = AtomicU64::new(0);
        let compact_result = zenoh::bytes::Encoding::from(compact::RESULT_ENCODING);
        let subscriber = self
            .session
            .declare_subscriber(keys::twist(&self.prefix, id))
            .callback(move |sample| {
                let Some(epoch) = trust.admits(sample.attachment()) else {
                    return;
                };
                if !trust.current(&highest, epoch) {
                    return;
                }
                let bytes = sample.payload().to_bytes();
                let result = if sample.encoding() == &compact_result {
                    StepResult::from_compact(&bytes).map_err(|e| e.to_string())
                } else {
                    serde_json::from_slice::<StepResult>(&bytes).map_err(|e| e.to_string())
                };
                let result = match result {
                    Ok(result) => result,
                    Err(e) => return tracing::warn!(error = %e, "unreadable result skipped"),
                };
                let mut w = locked(&w);
                w.streams.retain(|tx| !tx.is_closed());
                for tx in &w.streams {
                    // A slow reader loses old twists rather than holding up zenoh.
                    let _ = tx.try_send(result.clone());
                }
                // The waiting step, if any, takes the result itself.
                if let Some(tx) = result.seq.and_then(|s| w.by_seq.remove(&s)) {
                    let _ = tx.send(result);
                }
            })
            .await
            .map_err(|e| ClientError::Unreachable(format!("subscribing to twists: {e}")))?;
        let declare = |e: zenoh::Error| {
            ClientError::Unreachable(format!("declaring the measurement publisher: {e}"))
        };
        // A declared key expression, as zenoh advises for a key put at a high rate: it lets
        // zenoh refer to the key by a number instead of resolving the string each time.
        let key = self
            .session
            .declare_keyexpr(keys::features(&self.prefix, id))
            .await
            .map_err(declare)?;
        let mut features = self
            .session
            .declare_publisher(key)
            .priority(Priority::RealTime)
            .express(self.express)
            .congestion_control(CongestionControl::Drop);
        if self.compact {
            features = features.encoding(compact::MEASUREMENT_ENCODING);
        }
        let features = features.await.map_err(declare)?;
        let t = Arc::new(SessionTwists {
            waiters,
            features,
            _subscriber: subscriber,
        });
        map.insert(id.to_string(), t.clone());
        Ok(t)
    }

    /// Puts a measurement and waits for the result with its `seq`.
    pub async fn step(
        &self,
        id: &str,
        m: &proto::Measurement,
        timeout: Duration,
    ) -> Result<StepResult, ClientError> {
        // Encoded first: a measurement that cannot be sent leaves no waiter behind.
        let payload = if self.compact {
            m.to_compact(compact::Reply::Compact)
                .map_err(|e| ClientError::InvalidArgument(e.to_string()))?
        } else {
            serde_json::to_vec(m).map_err(|e| ClientError::InvalidArgument(e.to_string()))?
        };
        let twists = self.twists(id).await?;
        let (tx, rx) = oneshot::channel();
        locked(&twists.waiters).by_seq.insert(m.seq, tx);
        let sent = twists.features.put(payload).await;
        if let Err(e) = sent {
            locked(&twists.waiters).by_seq.remove(&m.seq);
            return Err(ClientError::Unreachable(format!(
                "putting the measurement: {e}"
            )));
        }
        self.answer(id, m.seq, &twists, rx, timeout).await
    }

    /// Puts a camera frame (`header`, then `image`) and waits for the result with its
    /// `seq`.
    pub async fn step_frame(
        &self,
        id: &str,
        header: &proto::frame::FrameHeader,
        image: &[u8],
        timeout: Duration,
    ) -> Result<StepResult, ClientError> {
        let twists = self.twists(id).await?;
        let (tx, rx) = oneshot::channel();
        locked(&twists.waiters).by_seq.insert(header.seq, tx);
        let sent = self
            .session
            .put(keys::image(&self.prefix, id), header.encode(image))
            .priority(Priority::RealTime)
            .express(self.express)
            .congestion_control(CongestionControl::Drop)
            .await;
        if let Err(e) = sent {
            locked(&twists.waiters).by_seq.remove(&header.seq);
            return Err(ClientError::Unreachable(format!("putting the frame: {e}")));
        }
        self.answer(id, header.seq, &twists, rx, timeout).await
    }

    /// The result a step waits for, or why none came.
    async fn answer(
        &self,
        id: &str,
        seq: u64,
        twists: &SessionTwists,
        rx: oneshot::Receiver<StepResult>,
        timeout: Duration,
    ) -> Result<StepResult, ClientError> {
        let outcome = tokio::time::timeout(timeout, rx).await;
        locked(&twists.waiters).by_seq.remove(&seq);
        match outcome {
            Ok(Ok(result)) => match (&result.error, result.status) {
                (Some(detail), proto::StepStatus::Rejected) => {
                    Err(ClientError::from_detail(detail.clone(), Some(id)))
                }
                _ => Ok(result),
            },
            Ok(Err(_)) => Err(ClientError::Protocol("twist subscriber closed".into())),
            Err(_) => Err(ClientError::Timeout(timeout)),
        }
    }

    /// Every result published for the session from now on (rejections included).
    pub async fn subscribe(&self, id: &str) -> Result<mpsc::Receiver<StepResult>, ClientError> {
        let twists = self.twists(id).await?;
        let (tx, rx) = mpsc::channel(64);
        locked(&twists.waiters).streams.push(tx);
        Ok(rx)
    }

    /// A `get` on one of the service's queryables; the first reply wins.
    pub async fn query<B: Serialize, T: DeserializeOwned>(
        &self,
        key: String,
        body: Option<&B>,
        session: Option<&str>,
        timeout: Duration,
    ) -> Result<T, ClientError> {
        let payload = body
            .map(serde_json::to_vec)
            .transpose()
            .map_err(|e| ClientError::InvalidArgument(e.to_string()))?;
        self.query_bytes(key, payload, session, timeout).await
    }

    /// [`ZenohTransport::query`] with a payload as it is.
    pub async fn query_bytes<T: DeserializeOwned>(
        &self,
        key: String,
        payload: Option<Vec<u8>>,
        session: Option<&str>,
        timeout: Duration,
    ) -> Result<T, ClientError> {
        let mut get = self.session.get(&key).timeout(timeout);
        if let Some(p) = payload {
            get = get.payload(p);
        }
        let replies = get
            .await
            .map_err(|e| ClientError::Unreachable(format!("querying {key}: {e}")))?;
        let Ok(reply) = replies.recv_async().await else {
            return Err(ClientError::Unreachable(format!(
                "no service answered {key} within {timeout:?}"
            )));
        };
        match reply.result() {
            Ok(sample) => serde_json::from_slice(&sample.payload().to_bytes())
                .map_err(|e| ClientError::Protocol(format!("{key}: {e}"))),
            Err(err) => match serde_json::from_slice::<proto::ErrorBody>(&err.payload().to_bytes())
            {
                Ok(body) => Err(ClientError::from_detail(body.error, session)),
                Err(e) => Err(ClientError::Protocol(format!("{key}: {e}"))),
            },
        }
    }

    /// The sessions of every service that answers `<prefix>/sessions` within `timeout`,
    /// merged and sorted by id: several services may share the prefix, each serving some.
    pub async fn list(&self, timeout: Duration) -> Result<proto::SessionList, ClientError> {
        let key = keys::sessions(&self.prefix);
        let replies = self
            .session
            .get(&key)
            .consolidation(zenoh::query::ConsolidationMode::None)
            .timeout(timeout)
            .await
            .map_err(|e| ClientError::Unreachable(format!("querying {key}: {e}")))?;
        let (mut sessions, mut answered) = (Vec::new(), 0);
        while let Ok(reply) = replies.recv_async().await {
            let Ok(sample) = reply.result() else {
                continue;
            };
            let list: proto::SessionList = serde_json::from_slice(&sample.payload().to_bytes())
                .map_err(|e| ClientError::Protocol(format!("{key}: {e}")))?;
            sessions.extend(list.sessions);
            answered += 1;
        }
        if answered == 0 {
            return Err(ClientError::Unreachable(format!(
                "no service answered {key} within {timeout:?}"
            )));
        }
        sessions.sort_by(|a: &proto::SessionSummary, b| {
            a.id.cmp(&b.id).then_with(|| a.service.cmp(&b.service))
        });
        Ok(proto::SessionList { sessions })
    }

    /// Declares this robot alive for the session: when the token goes (the process ends or
    /// the network drops) the service marks the session stale at once.
    pub fn declare_robot(
        &self,
        id: &str,
    ) -> Result<zenoh::liveliness::LivelinessToken, ClientError> {
        self.session
            .liveliness()
            .declare_token(keys::robot(&self.prefix, id))
            .wait()
            .map_err(|e| ClientError::Unreachable(format!("declaring liveliness: {e}")))
    }

    /// Closes the zenoh session (bounded in time).
    pub async fn close(&self) {
        let _ = tokio::time::timeout(Duration::from_secs(3), self.session.close()).await;
    }
}
