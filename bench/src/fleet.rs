//! The fleet: N robots at 12.5 Hz, each its own session, against one service over zenoh.
//!
//! The robots speak the service's wire protocol (a measurement put on the session's
//! features key as JSON or in the compact encoding, the result, JSON or compact, taken from
//! its twist key), but are driven lean, because they share the service's two cores: one
//! task puts every robot's measurement when it falls due (robots share links, a few
//! hundred to a link, as robots behind one zenoh router would), and each robot's twist
//! subscriber timestamps the result in zenoh's callback and reads it as the
//! `proto::StepReply` a robot acts on. A robot per tokio task through the client library (a timer, a timeout and a
//! oneshot channel per step) cost more CPU than the service it was measuring.
//!
//! A measurement whose result never comes back is lost; a result back later than one
//! period is late; a refusal counts as lost.
//!
//! The fleet may be spread over several services on one zenoh network ([`Spread`]): each
//! session is created on the service placement gives it, and every link connects to all
//! of them, as robots do when any service may take their sessions over.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use hdrhistogram::Histogram;
use servo_client::Client;
use zenoh::Wait;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};

use servo_testkit::free_port;

use crate::viewers::{Viewers, Viewing};

use super::{
    PERIOD, Percentiles, cpu_seconds, histogram, measurement, percentiles, session_config,
    spawn_server, us, zenoh_config,
};

/// Send times kept per robot, by `seq % SLOTS`: a result up to this many periods old still
/// gets its round trip measured.
const SLOTS: usize = 8;

/// How a fleet's robots and the service encode measurements and results.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Encoding {
    /// JSON both ways.
    Json,
    /// Compact measurements (`proto::compact`), JSON results.
    CompactMeasurements,
    /// Compact both ways.
    Compact,
}

impl Encoding {
    /// As on the command line and in the JSON report.
    pub fn name(self) -> &'static str {
        match self {
            Self::Json => "json",
            Self::CompactMeasurements => "compact-measurements",
            Self::Compact => "compact",
        }
    }

    fn compact_measurements(self) -> bool {
        self != Self::Json
    }

    fn reply(self) -> proto::compact::Reply {
        match self {
            Self::Compact => proto::compact::Reply::Compact,
            _ => proto::compact::Reply::Json,
        }
    }
}

/// How many services the fleet is spread over, and how often they replicate.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Spread {
    pub services: usize,
    /// Seconds between replicas of each changed session.
    pub replicate_interval: f64,
    /// Ownership decided on etcd (one member on loopback, 1 s leases): what leases and
    /// claims cost the step's round trip.
    pub etcd: bool,
}

impl Spread {
    /// One service, as every row but the spread ones.
    pub const ONE: Spread = Spread {
        services: 1,
        replicate_interval: 0.2,
        etcd: false,
    };
}

/// One etcd member on loopback, its data in a fresh directory.
fn start_etcd() -> anyhow::Result<(super::Killed, String)> {
    let (client, peer) = (free_port(), free_port());
    let dir =
        std::env::temp_dir().join(format!("servo-bench-etcd-{}-{client}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let url = format!("http://127.0.0.1:{client}");
    let peer = format!("http://127.0.0.1:{peer}");
    let child = servo_testkit::etcd_member("bench", &dir, &url, &peer, &format!("bench={peer}"))
        .stderr(std::process::Stdio::null())
        .spawn()
        .context("starting etcd (Debian's etcd-server; tests/install-deps.sh installs it)")?;
    Ok((super::Killed(child), url))
}

/// How the fleet's robots talk to the service.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Wire {
    /// zenoh's express flag, on the robots' measurements and the service's twists.
    pub express: bool,
    pub encoding: Encoding,
    /// Robots that share one zenoh session (one TCP link).
    pub robots_per_link: usize,
}

#[derive(serde::Serialize)]
pub struct FleetResult {
    pub wire: Wire,
    pub robots: usize,
    pub steps_per_second: f64,
    pub round_trip: Percentiles,
    pub sent: u64,
    /// Measurements the service stepped: `sent - service_steps` were lost on the way in.
    pub service_steps: u64,
    pub lost: u64,
    pub late: u64,
    pub service_cpu_percent: Option<f64>,
    /// CPU of the benchmark process itself (the robots) over the same time.
    pub robots_cpu_percent: Option<f64>,
    /// Seconds from the first warm-up step until the service had declared every session's keys.
    pub keys_ready_s: f64,
    /// The service's count of sessions with declared keys when the clock started.
    pub declared_sessions: usize,
    /// Who watched the run live, and how many events they read.
    pub viewing: Viewing,
    pub viewer_events: u64,
    /// Every session recorded to MCAP.
    pub recorded: bool,
    /// What the recordings took on disk.
    pub recorded_bytes: u64,
    pub spread: Spread,
    /// Replicas the services sent to each other during the measured run.
    pub replicas_sent: u64,
}

/// One robot as the fleet sees it: its publisher, and when its recent measurements left.
struct Robot {
    features: Publisher<'static>,
    /// Nanoseconds since the fleet's epoch at which measurement `seq` was put, at `seq % SLOTS`.
    sent_ns: [AtomicU64; SLOTS],
    /// The newest `seq` put.
    latest: AtomicU64,
}

impl Robot {
    /// Puts measurement `seq`, noting when it left.
    fn put(&self, seq: u64, bytes: Vec<u8>, epoch: Instant) -> anyhow::Result<()> {
        self.sent_ns[seq as usize % SLOTS].store(since(epoch), Ordering::Release);
        self.latest.store(seq, Ordering::Release);
        self.features
            .put(bytes)
            .wait()
            .map_err(|e| anyhow::anyhow!("putting a measurement: {e}"))
    }

    /// Counts the result for measurement `seq`, received at `now` (ns since the epoch).
    fn tally(&self, tally: &Mutex<Tally>, seq: u64, now: u64) {
        let mut t = locked(tally);
        if seq == 0 {
            t.warm += 1;
            return;
        }
        t.received += 1;
        if self.latest.load(Ordering::Acquire).saturating_sub(seq) >= SLOTS as u64 {
            t.late += 1;
            return;
        }
        let sent = self.sent_ns[seq as usize % SLOTS].load(Ordering::Acquire);
        let rtt = Duration::from_nanos(now.saturating_sub(sent));
        if rtt > PERIOD {
            t.late += 1;
        }
        let _ = t.round_trips.record(us(rtt));
    }
}

/// What a link's twist callbacks have seen; one lock per link, taken by its receive thread.
struct Tally {
    round_trips: Histogram<u64>,
    /// Results for measured steps (`seq >= 1`), refusals not included.
    received: u64,
    late: u64,
    /// Results for the warm-up step (`seq == 0`).
    warm: u64,
}

struct Link {
    session: zenoh::Session,
    /// Robots `index`, `index + links`, ... of the fleet, for link `index` of `links`.
    robots: Vec<Arc<Robot>>,
    tally: Arc<Mutex<Tally>>,
    _subscribers: Vec<Subscriber<()>>,
}

fn locked<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

fn robot_id(i: usize) -> String {
    format!("r{i}")
}

fn since(epoch: Instant) -> u64 {
    epoch.elapsed().as_nanos() as u64
}

impl Link {
    async fn open(
        endpoints: &[String],
        (index, links): (usize, usize),
        robots: usize,
        wire: Wire,
        epoch: Instant,
    ) -> anyhow::Result<Self> {
        let z = |e: zenoh::Error| anyhow::anyhow!("zenoh: {e}");
        let prefix = proto::keys::DEFAULT_PREFIX;
        let mut config = zenoh_config(None, None)?;
        config
            .insert_json5("connect/endpoints", &serde_json::to_string(endpoints)?)
            .map_err(|e| anyhow::anyhow!("connect/endpoints: {e}"))?;
        let session = zenoh::open(config).await.map_err(z)?;
        let tally = Arc::new(Mutex::new(Tally {
            round_trips: histogram(),
            received: 0,
            late: 0,
            warm: 0,
        }));
        let (mut members, mut subscribers) = (Vec::new(), Vec::new());
        for i in (index..robots).step_by(links) {
            let id = robot_id(i);
            // As the client library does: the key declared once, then a publisher on it.
            let key = session
                .declare_keyexpr(proto::keys::features(prefix, &id))
                .await
                .map_err(z)?;
            let mut features = session
                .declare_publisher(key)
                .priority(Priority::RealTime)
                .express(wire.express)
                .congestion_control(CongestionControl::Drop);
            if wire.encoding.compact_measurements() {
                features = features.encoding(proto::compact::MEASUREMENT_ENCODING);
            }
            let features = features.await.map_err(z)?;
            let robot = Arc::new(Robot {
                features,
                sent_ns: Default::default(),
                latest: AtomicU64::new(0),
            });
            let (r, t) = (robot.clone(), tally.clone());
            let compact = zenoh::bytes::Encoding::from(proto::compact::RESULT_ENCODING);
            let subscriber = session
                .declare_subscriber(proto::keys::twist(prefix, &id))
                .callback(move |sample| {
                    let now = since(epoch);
                    let bytes = sample.payload().to_bytes();
                    let reply = if sample.encoding() == &compact {
                        proto::StepReply::from_compact(&bytes).ok()
                    } else {
                        serde_json::from_slice::<proto::StepReply>(&bytes).ok()
                    };
                    let Some(seq) = reply.filter(|r| r.error.is_none()).and_then(|r| r.seq) else {
                        return;
                    };
                    r.tally(&t, seq, now);
                })
                .await
                .map_err(z)?;
            members.push(robot);
            subscribers.push(subscriber);
        }
        Ok(Self {
            session,
            robots: members,
            tally,
            _subscribers: subscribers,
        })
    }
}

/// Puts `frames` measurements for each robot of the fleet, robot `i` (robot `i / links` of
/// link `i % links`) at `start + i / robots` of a period into each frame. One task for the
/// whole fleet: it wakes once a millisecond (tokio's timer resolution) whatever the number
/// of links. Returns how many it put.
async fn drive(
    fleet: &[Arc<Link>],
    frames: u64,
    (start, epoch): (tokio::time::Instant, Instant),
    encoding: Encoding,
) -> anyhow::Result<u64> {
    let links = fleet.len();
    let robots: usize = fleet.iter().map(|l| l.robots.len()).sum();
    // Two measurements that differ as the single-session ones do; only `seq` changes.
    let shapes = [Template::new(0, encoding)?, Template::new(1, encoding)?];
    let mut sent = 0;
    for seq in 1..=frames {
        let frame = start + PERIOD * (seq - 1) as u32;
        for i in 0..robots {
            let due = frame + PERIOD.mul_f64(i as f64 / robots as f64);
            if due > tokio::time::Instant::now() {
                tokio::time::sleep_until(due).await;
            }
            let bytes = shapes[seq as usize % 2].with_seq(seq);
            fleet[i % links].robots[i / links].put(seq, bytes, epoch)?;
            sent += 1;
        }
    }
    Ok(sent)
}

/// A measurement's encoding with its `seq` left to fill in: the robots' points do not
/// change between frames, so the benchmark encodes them once instead of 62 500 times a
/// second (1 us each in JSON) on the cores the service needs.
enum Template {
    /// Everything after `{"seq":<n>`.
    Json { rest: Vec<u8> },
    /// The whole measurement; `seq` is its first 8 bytes.
    Compact(Vec<u8>),
}

impl Template {
    const HEAD: &[u8] = b"{\"seq\":";

    /// The template of `measurement(shape)`, checked against the real encoder.
    fn new(shape: u64, encoding: Encoding) -> anyhow::Result<Self> {
        let compact = encoding.compact_measurements();
        let template = if compact {
            Self::Compact(measurement(shape).to_compact(encoding.reply())?)
        } else {
            let encoded = serde_json::to_vec(&measurement(shape))?;
            let digits = shape.to_string();
            let rest = encoded
                .strip_prefix(Self::HEAD)
                .and_then(|r| r.strip_prefix(digits.as_bytes()))
                .context("a measurement's JSON starts with its seq")?;
            Self::Json {
                rest: rest.to_vec(),
            }
        };
        for seq in [shape, shape + 2, 1_234_567 * 2 + shape] {
            let mut m = measurement(shape);
            m.seq = seq;
            let real = if compact {
                m.to_compact(encoding.reply())?
            } else {
                serde_json::to_vec(&m)?
            };
            anyhow::ensure!(
                template.with_seq(seq) == real,
                "the measurement template differs from the encoder's bytes"
            );
        }
        Ok(template)
    }

    fn with_seq(&self, seq: u64) -> Vec<u8> {
        match self {
            Self::Json { rest } => {
                use std::io::Write;
                let mut bytes = Vec::with_capacity(Self::HEAD.len() + 20 + rest.len());
                bytes.extend_from_slice(Self::HEAD);
                let _ = write!(bytes, "{seq}");
                bytes.extend_from_slice(rest);
                bytes
            }
            Self::Compact(whole) => {
                let mut bytes = whole.clone();
                bytes[..8].copy_from_slice(&seq.to_le_bytes());
                bytes
            }
        }
    }
}

/// Waits (bounded) until `done` holds; an error that says `what` did not happen in time.
async fn eventually(
    limit: Duration,
    what: &str,
    mut done: impl FnMut() -> bool,
) -> anyhow::Result<()> {
    let held = servo_testkit::eventually(limit, async || done()).await;
    anyhow::ensure!(held, "{what}: not within {limit:?}");
    Ok(())
}

/// The services of a run: each one's HTTP port and process.
struct Services {
    ids: Vec<String>,
    http_ports: Vec<u16>,
    endpoints: Vec<String>,
    processes: Vec<super::Killed>,
    /// The etcd member, when ownership is on etcd: its CPU is not the services'.
    store: Option<super::Killed>,
}

impl Services {
    /// `spread.services` services, each connected to those started before it, once they
    /// all see each other.
    async fn start(
        spread: Spread,
        express: bool,
        recordings: Option<&std::path::Path>,
    ) -> anyhow::Result<Self> {
        let mut services = Services {
            ids: Vec::new(),
            http_ports: Vec::new(),
            endpoints: Vec::new(),
            processes: Vec::new(),
            store: None,
        };
        let etcd = match spread.etcd {
            true => {
                let (process, url) = start_etcd()?;
                services.store = Some(process);
                Some(url)
            }
            false => None,
        };
        for k in 0..spread.services.max(1) {
            let (hp, zp) = (free_port(), free_port());
            let id = format!("bench-{k}");
            let mut extra = vec![
                "--service-id".to_string(),
                id.clone(),
                "--replicate-interval".into(),
                spread.replicate_interval.to_string(),
            ];
            if let Some(url) = &etcd {
                extra.extend(["--etcd".into(), url.clone(), "--lease".into(), "1".into()]);
            }
            if !services.endpoints.is_empty() {
                extra.push("--zenoh-connect".into());
                extra.push(services.endpoints.join(","));
            }
            services
                .processes
                .push(spawn_server(hp, zp, express, recordings, &extra)?);
            services.ids.push(id);
            services.http_ports.push(hp);
            services.endpoints.push(format!("tcp/127.0.0.1:{zp}"));
        }
        let n = services.ids.len() as f64;
        for &port in &services.http_ports {
            let deadline = Instant::now() + Duration::from_secs(30);
            while metric(port, "servo_services_live").await? != n {
                anyhow::ensure!(
                    Instant::now() < deadline,
                    "the services did not see each other"
                );
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
            while etcd.is_some() && metric(port, "servo_commanding").await? != 1.0 {
                anyhow::ensure!(
                    Instant::now() < deadline,
                    "the services did not lease on etcd"
                );
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        }
        Ok(services)
    }

    /// The HTTP client of the service placement gives session `id`.
    fn owner_of(&self, id: &str, clients: &[Client]) -> usize {
        let ids = self.ids.iter().map(String::as_str);
        let owner = proto::placement::place(id, ids).unwrap_or_default();
        self.ids
            .iter()
            .position(|s| s == owner)
            .unwrap_or(0)
            .min(clients.len() - 1)
    }

    /// The sum of a metric over the services.
    async fn sum(&self, name: &str) -> anyhow::Result<f64> {
        let mut total = 0.0;
        for &port in &self.http_ports {
            total += metric(port, name).await?;
        }
        Ok(total)
    }

    fn cpu_seconds(&self) -> Option<f64> {
        self.processes.iter().map(|p| cpu_seconds(p.0.id())).sum()
    }
}

pub async fn run(
    robots: usize,
    duration: f64,
    wire: Wire,
    viewing: Viewing,
    recorded: bool,
    spread: Spread,
) -> anyhow::Result<FleetResult> {
    let recordings =
        std::env::temp_dir().join(format!("servo-bench-recordings-{}", std::process::id()));
    let services = Services::start(
        spread,
        wire.express,
        recorded.then_some(recordings.as_path()),
    )
    .await?;
    let hp = services.http_ports[0];
    let clients = services
        .http_ports
        .iter()
        .map(|p| Client::http(&format!("http://127.0.0.1:{p}"), None))
        .collect::<Result<Vec<_>, _>>()?;
    let http = &clients[0];
    let links = robots.div_ceil(wire.robots_per_link.max(1));
    for i in 0..robots {
        let id = robot_id(i);
        let mut config = session_config(&id);
        config.record = recorded;
        clients[services.owner_of(&id, &clients)]
            .create(&config)
            .await?;
    }
    let epoch = Instant::now();
    let mut fleet = Vec::with_capacity(links);
    for l in 0..links {
        let link = Link::open(&services.endpoints, (l, links), robots, wire, epoch).await?;
        fleet.push(Arc::new(link));
    }
    // One step of every robot before the clock starts, and the service's declaration of
    // every session's keys (it declares them after a session's first step, one at a time).
    // A link at a time: thousands of first steps at once would be a burst no fleet in
    // phase ever sends, and could overflow a queue that the measured run never fills.
    let declaring = Instant::now();
    let first = Template::new(0, wire.encoding)?.with_seq(0);
    let mut up = 0;
    for (l, link) in fleet.iter().enumerate() {
        for robot in &link.robots {
            robot.put(0, first.clone(), epoch)?;
        }
        let members = link.robots.len() as u64;
        let warm = || locked(&link.tally).warm;
        if eventually(Duration::from_secs(30), "", || warm() >= members)
            .await
            .is_err()
        {
            anyhow::bail!(
                "{} of {robots} robots came up: link {} of {links} had {} of its {members} \
                 first steps answered within 30 s",
                up + warm(),
                l + 1,
                warm()
            );
        }
        up += members;
    }
    let declared_sessions = wait_for_declared_keys(&services, robots).await?;
    let keys_ready = declaring.elapsed().as_secs_f64();
    let streams: Vec<String> = match viewing {
        Viewing::None => vec![],
        Viewing::List => vec!["/v1/events?interval_ms=500".into()],
        Viewing::EverySession => (0..robots)
            .map(|i| format!("/v1/sessions/{}/events", robot_id(i)))
            .collect(),
    };
    let viewers = Viewers::open(hp, &streams).await?;

    let own = std::process::id();
    let replicas_before = services.sum("servo_replicas_sent_total").await?;
    let cpu_before = (services.cpu_seconds(), cpu_seconds(own));
    let started = Instant::now();
    let frames = (duration / PERIOD.as_secs_f64()).round() as u64;
    let start = tokio::time::Instant::now() + Duration::from_millis(10);
    let sent = drive(&fleet, frames, (start, epoch), wire.encoding).await?;
    // The last frame's results, or what is left of them after two periods.
    let received = || fleet.iter().map(|l| locked(&l.tally).received).sum::<u64>();
    let _ = eventually(2 * PERIOD, "", || received() >= sent).await;
    let elapsed = started.elapsed().as_secs_f64();
    let cpu_after = (services.cpu_seconds(), cpu_seconds(own));
    let replicas_sent = (services.sum("servo_replicas_sent_total").await? - replicas_before) as u64;
    let viewer_events = viewers.events();
    drop(viewers);

    let mut all = histogram();
    let (mut received, mut late) = (0, 0);
    for link in &fleet {
        let t = locked(&link.tally);
        all.add(&t.round_trips)?;
        received += t.received;
        late += t.late;
    }
    // What the service itself stepped (the warm-up step of each session not counted).
    let service_steps: u64 = http
        .list()
        .await?
        .sessions
        .iter()
        .map(|s| s.steps)
        .sum::<u64>()
        - robots as u64;
    for link in fleet {
        let _ = tokio::time::timeout(Duration::from_secs(3), link.session.close()).await;
    }
    drop(services);
    let recorded_bytes = dir_bytes(&recordings);
    let _ = std::fs::remove_dir_all(&recordings);
    let percent =
        |before: Option<f64>, after: Option<f64>| Some(100.0 * (after? - before?) / elapsed);
    Ok(FleetResult {
        wire,
        robots,
        steps_per_second: received as f64 / elapsed,
        round_trip: percentiles(&all),
        sent,
        service_steps,
        lost: sent.saturating_sub(received),
        late,
        service_cpu_percent: percent(cpu_before.0, cpu_after.0),
        robots_cpu_percent: percent(cpu_before.1, cpu_after.1),
        keys_ready_s: keys_ready,
        declared_sessions,
        viewing,
        viewer_events,
        recorded,
        recorded_bytes,
        spread,
        replicas_sent,
    })
}

/// Bytes in the files of `dir` (0 when there is none).
fn dir_bytes(dir: &std::path::Path) -> u64 {
    std::fs::read_dir(dir).map_or(0, |entries| {
        entries
            .filter_map(|e| e.ok()?.metadata().ok())
            .map(|m| m.len())
            .sum()
    })
}

/// One sample of a service's `/metrics`.
async fn metric(http_port: u16, name: &str) -> anyhow::Result<f64> {
    servo_testkit::metric(&format!("http://127.0.0.1:{http_port}"), name)
        .await
        .with_context(|| format!("no {name} in /metrics"))
}

/// Polls the services' `/metrics` until their zenoh doors have declared `sessions`
/// sessions' keys between them; returns the count it last read.
async fn wait_for_declared_keys(services: &Services, sessions: usize) -> anyhow::Result<usize> {
    let deadline = Instant::now() + Duration::from_secs(300);
    loop {
        let declared = services.sum("servo_zenoh_declared_sessions").await? as usize;
        if declared >= sessions {
            return Ok(declared);
        }
        anyhow::ensure!(
            Instant::now() < deadline,
            "only {declared} of {sessions} sessions' keys declared after 300 s"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}
