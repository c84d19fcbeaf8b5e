//! `servo-bench`: the control path measured against the network floor, and at fleet scale.
//!
//! In one run, on loopback, with the real `servo-server` process:
//! 1. the floor: a zenoh ping-pong with a separate process that echoes from its subscriber
//!    callback (as the service answers from its own), and an HTTP echo route on the same
//!    axum stack; payloads are the benchmark's measurement, in JSON and (zenoh) compact;
//! 2. the service's round trip, measurement out and twist back, for one session, over zenoh
//!    (JSON, and compact both ways) and over HTTP, as latency histograms, with the ratio of
//!    each percentile to the floor of the same payload;
//! 3. N simulated robots at 12.5 Hz each against one service ([`fleet`]): per-robot round
//!    trips, twists lost (never answered) or late (answered more than a period after the
//!    measurement), the CPU of the service and of the robots, and, for each encoding
//!    (JSON, compact measurements, compact both ways), the largest N that keeps p99 below
//!    5 ms with nothing lost or late;
//! 4. what dashboards cost ([`viewers`]): one robot's round trip with ten dashboards on its
//!    session beside none, and a fleet's service CPU with a dashboard on the list, or on
//!    every session's steps, beside none; and what cameras cost ([`cameras`]): the same
//!    round trip while four cameras send their sessions frames at 12.5 Hz, beside none;
//!    and what seeing frames costs ([`frames_seen`]): a camera's round trip and another
//!    session's, with the camera's session watched on the dashboard or recorded, beside
//!    neither;
//! 5. what recording costs (every session recorded to MCAP, beside none), and what a fleet
//!    spread over two services costs (`--spread-fleet`: one service, two replicating, two
//!    not replicating).
//!
//! `cargo run --release -p servo-bench -- --robots 100,1000,5000`
//! (`--quick` is the small case the test suite runs).

mod cameras;
mod fleet;
mod frames_seen;
mod viewers;

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::{Parser, Subcommand};
use hdrhistogram::Histogram;
use servo_client::{Client, ZenohOptions};
use servo_testkit::{camera, free_port};
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

#[derive(Debug, Parser)]
#[command(name = "servo-bench")]
struct Args {
    /// Round trips per single-session measurement.
    #[arg(long, default_value_t = 2000)]
    samples: usize,
    /// Fleet sizes to run, robots at 12.5 Hz each.
    #[arg(long, value_delimiter = ',', default_value = "100,1000")]
    robots: Vec<usize>,
    /// Seconds each fleet size runs.
    #[arg(long, default_value_t = 10.0)]
    duration: f64,
    /// zenoh's express flag for the fleets, on the service and the robots. Off by default
    /// there, as a fleet should run (zenoh batches under load); the single-robot round
    /// trips always use the service's default, on.
    #[arg(long, default_value_t = false, action = clap::ArgAction::Set)]
    fleet_express: bool,
    /// How the fleets' robots and the service encode messages: `json`, `compact`
    /// (`proto::compact` both ways), `compact-measurements` (compact measurements, JSON
    /// results), or several, each fleet size run once per encoding.
    #[arg(long, value_delimiter = ',', default_value = "json")]
    fleet_encoding: Vec<fleet::Encoding>,
    /// Robots that share one zenoh session (one TCP link), as robots behind one zenoh
    /// router would.
    #[arg(long, default_value_t = 250)]
    robots_per_link: usize,
    /// The fleet whose service CPU is measured with and without dashboards (compact, as
    /// the fleet rows); 0 to skip.
    #[arg(long, default_value_t = 1000)]
    dashboard_fleet: usize,
    /// The fleet whose round trip and rate are measured with every session recorded to
    /// MCAP and without; 0 to skip.
    #[arg(long, default_value_t = 100)]
    record_fleet: usize,
    /// The fleet run on one service, then spread over two services on this machine (with
    /// replication, and with replication as good as off): what spreading and replication
    /// cost; 0 to skip.
    #[arg(long, default_value_t = 1000)]
    spread_fleet: usize,
    /// Frames of each kind (plain, watched, recorded) in the measurement of what seeing a
    /// camera's frames costs; 0 to skip.
    #[arg(long, default_value_t = 500)]
    seen_frames: usize,
    /// Another build's `servo-server`: one robot's round trips (compact, JSON, HTTP) against
    /// it and against this build's, in alternating blocks of one run, so that the machine's
    /// drift falls on both alike (a change measured before and after).
    #[arg(long, value_name = "PATH")]
    baseline_server: Option<std::path::PathBuf>,
    /// The small case: 200 samples, 5 robots for 1 s in each encoding.
    #[arg(long)]
    quick: bool,
    /// Also write the results as JSON here.
    #[arg(long)]
    json: Option<std::path::PathBuf>,
    #[command(subcommand)]
    role: Option<Role>,
}

#[derive(Debug, Subcommand)]
enum Role {
    /// The floor's far side (started by the benchmark itself): zenoh pong and HTTP echo.
    Floor {
        #[arg(long)]
        zenoh: String,
        #[arg(long)]
        http: String,
    },
    /// One block of the Rust client's round trips (JSON over zenoh, lock step) on session
    /// `id` of the service at `connect`, configured afresh, printed as JSON
    /// `{"round_trips_us": [...]}`, after a tenth as many unprinted: what another client is
    /// compared with in the same run (python/bench/round_trip.py).
    ClientSteps {
        #[arg(long)]
        connect: String,
        #[arg(long)]
        id: String,
        #[arg(long)]
        samples: usize,
    },
}

const PERIOD: Duration = Duration::from_millis(80);

fn zenoh_config(listen: Option<&str>, connect: Option<&str>) -> anyhow::Result<zenoh::Config> {
    let (listen, connect): (Vec<String>, Vec<String>) = (
        listen.into_iter().map(str::to_string).collect(),
        connect.into_iter().map(str::to_string).collect(),
    );
    Ok(proto::zenoh_config::Join {
        mode: "peer",
        listen: Some(&listen),
        connect: Some(&connect),
        multicast_scouting: false,
        file: None,
        login: None,
    }
    .config()?)
}

/// A publisher with the QoS the service gives twists (real-time, express, drop on
/// congestion), so that the floor pays what the service's path pays.
async fn realtime_publisher(
    session: &zenoh::Session,
    key: &'static str,
) -> anyhow::Result<zenoh::pubsub::Publisher<'static>> {
    session
        .declare_publisher(key)
        .priority(Priority::RealTime)
        .express(true)
        .congestion_control(CongestionControl::Drop)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
}

/// The far side of the floor measurements.
async fn floor(zenoh_listen: String, http: String) -> anyhow::Result<()> {
    let session = zenoh::open(zenoh_config(Some(&zenoh_listen), None)?)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let pong = realtime_publisher(&session, "bench/pong").await?;
    let _ping = session
        .declare_subscriber("bench/ping")
        .callback(move |sample| {
            let _ = pong.put(sample.payload().clone()).wait();
        })
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let app = axum::Router::new().route(
        "/echo",
        axum::routing::post(
            |axum::Json(v): axum::Json<serde_json::Value>| async move { axum::Json(v) },
        ),
    );
    let listener = tokio::net::TcpListener::bind(&http).await?;
    println!("floor ready");
    axum::serve(listener, app).await?;
    Ok(())
}

struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn wait_ready(child: &mut Child, line: &str) -> anyhow::Result<()> {
    servo_testkit::wait_until_ready(child, line, Duration::from_secs(30))?;
    Ok(())
}

/// This build's `servo-server`, beside the benchmark.
fn our_server() -> anyhow::Result<std::path::PathBuf> {
    let exe = std::env::current_exe()?;
    Ok(exe.parent().context("target dir")?.join("servo-server"))
}

/// The service on loopback; `express` is its `--zenoh-express`; recording into
/// `recordings` when given.
fn spawn_server(
    http: u16,
    zenoh: u16,
    express: bool,
    recordings: Option<&std::path::Path>,
    extra: &[String],
) -> anyhow::Result<Killed> {
    spawn_server_from(&our_server()?, http, zenoh, express, recordings, extra)
}

/// [`spawn_server`] from the binary `server`.
fn spawn_server_from(
    server: &std::path::Path,
    http: u16,
    zenoh: u16,
    express: bool,
    recordings: Option<&std::path::Path>,
    extra: &[String],
) -> anyhow::Result<Killed> {
    let mut command = Command::new(server);
    if let Some(dir) = recordings {
        command.arg("--recordings").arg(dir);
    }
    let mut child = command
        .args([
            "--http-listen",
            &format!("127.0.0.1:{http}"),
            "--zenoh-listen",
            &format!("tcp/127.0.0.1:{zenoh}"),
        ])
        .args(["--no-store", "--max-sessions", "100000"])
        .args(["--zenoh-express", &express.to_string()])
        .args(extra)
        .env("RUST_LOG", "error")
        .stdout(Stdio::piped())
        .spawn()
        .with_context(|| {
            format!(
                "starting {} (build it: cargo build --release -p servo-server)",
                server.display()
            )
        })?;
    wait_ready(&mut child, "servo-server ready")?;
    Ok(Killed(child))
}

/// CPU seconds (user + system) the process has used.
fn cpu_seconds(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let fields: Vec<&str> = stat.rsplit(')').next()?.split_whitespace().collect();
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 60_000_000, 3).expect("histogram bounds")
}

fn us(d: Duration) -> u64 {
    (d.as_nanos() / 1000).max(1) as u64
}

#[derive(serde::Serialize, Clone, Copy, Default)]
struct Percentiles {
    p50_us: u64,
    p99_us: u64,
    p999_us: u64,
    max_us: u64,
}

fn percentiles(h: &Histogram<u64>) -> Percentiles {
    Percentiles {
        p50_us: h.value_at_quantile(0.5),
        p99_us: h.value_at_quantile(0.99),
        p999_us: h.value_at_quantile(0.999),
        max_us: h.max(),
    }
}

fn scene(shift: f64) -> Vec<[f64; 2]> {
    (0..12)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / 12.0;
            let r = if i % 2 == 0 { 0.08 } else { 0.05 };
            let z = 0.4 + 0.04 * ((i % 3) as f64 - 1.0);
            [
                800.0 * (r * a.cos() + shift) / z + 320.0,
                800.0 * (r * a.sin()) / z + 240.0,
            ]
        })
        .collect()
}

fn session_config(id: &str) -> proto::SessionConfig {
    let mut c = proto::SessionConfig::new(camera(), 12);
    c.id = Some(id.into());
    c.setpoint = Some(scene(0.0));
    c.watchdog = 5.0;
    c.history = 16;
    c
}

fn measurement(seq: u64) -> proto::Measurement {
    let shift = 0.01 + 0.0005 * (seq % 2) as f64;
    proto::Measurement {
        seq,
        points: scene(shift).into_iter().map(Some).collect(),
        depths: None,
        velocity: None,
        stamp_ns: None,
        depth_priors: None,
        tool_pose: None,
    }
}

async fn zenoh_floor(
    endpoint: &str,
    samples: usize,
    payload: &[u8],
) -> anyhow::Result<Histogram<u64>> {
    let session = zenoh::open(zenoh_config(None, Some(endpoint))?)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<()>();
    let _pong = session
        .declare_subscriber("bench/pong")
        .callback(move |_| {
            let _ = tx.send(());
        })
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let ping = realtime_publisher(&session, "bench/ping").await?;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut h = histogram();
    for i in 0..samples + samples / 10 {
        let t = Instant::now();
        ping.put(payload.to_vec())
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        tokio::time::timeout(Duration::from_secs(2), rx.recv())
            .await
            .context("pong within 2 s")?;
        if i >= samples / 10 {
            h.record(us(t.elapsed()))?;
        }
    }
    let _ = session.close().await;
    Ok(h)
}

async fn http_floor(
    base: &str,
    samples: usize,
    body: &serde_json::Value,
) -> anyhow::Result<Histogram<u64>> {
    let client = servo_client::http::HttpTransport::new(base, None)?;
    let mut h = histogram();
    for i in 0..samples + samples / 10 {
        let t = Instant::now();
        let _: Option<serde_json::Value> = client
            .call(
                hyper::Method::POST,
                "/echo",
                Some(body),
                None,
                Duration::from_secs(2),
            )
            .await?;
        if i >= samples / 10 {
            h.record(us(t.elapsed()))?;
        }
    }
    Ok(h)
}

/// `Role::ClientSteps`: the session configured afresh, then the block.
async fn client_steps(connect: &str, id: &str, samples: usize) -> anyhow::Result<()> {
    let client = Client::zenoh(&ZenohOptions::connect(connect)).await?;
    client.configure(id, &session_config(id)).await?;
    let mut round_trips = Vec::with_capacity(samples);
    for k in 0..(samples + samples / 10) {
        let m = measurement(k as u64);
        let t = Instant::now();
        client.step(id, &m, Duration::from_secs(2)).await?;
        if k >= samples / 10 {
            round_trips.push(t.elapsed().as_secs_f64() * 1e6);
        }
    }
    client.close().await;
    println!("{}", serde_json::json!({ "round_trips_us": round_trips }));
    Ok(())
}

async fn service_round_trips(
    client: &Client,
    id: &str,
    samples: usize,
) -> anyhow::Result<Histogram<u64>> {
    service_round_trips_of(client, &session_config(id), samples).await
}

async fn service_round_trips_of(
    client: &Client,
    config: &proto::SessionConfig,
    samples: usize,
) -> anyhow::Result<Histogram<u64>> {
    let id = config.id.as_deref().unwrap_or_default();
    client.configure(id, config).await?;
    let mut h = histogram();
    for seq in 0..(samples + samples / 10) as u64 {
        let m = measurement(seq);
        let t = Instant::now();
        client.step(id, &m, Duration::from_secs(2)).await?;
        if seq as usize >= samples / 10 {
            h.record(us(t.elapsed()))?;
        }
    }
    Ok(h)
}

/// The compact round trip of a session that is also a ROS 2 node, with a subscriber of its
/// `TwistStamped` in the robot's zenoh session (as a ROS 2 node on the robot's host would
/// be); also returns how many of those it received.
async fn ros2_round_trips(client: &Client, samples: usize) -> anyhow::Result<(Percentiles, u64)> {
    let mut config = session_config("bench-ros2");
    let ros2 = proto::Ros2Config {
        domain_id: 0,
        distro: proto::Ros2Distro::Jazzy,
        node: "bench_servo".into(),
        namespace: "/".into(),
        twist_topic: "/bench/delta_twist_cmds".into(),
        frame_id: "camera_optical_frame".into(),
        tool_frame_id: None,
        base_frame_id: None,
        features_topic: None,
        image_topic: None,
        compressed: false,
        camera_info_topic: None,
    };
    let key = proto::ros2::graph::data_key(
        0,
        ros2.distro,
        &ros2.twist_topic,
        proto::ros2::graph::TWIST_STAMPED,
    );
    config.ros2 = Some(ros2);
    let received = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let counter = received.clone();
    let session = client
        .zenoh_transport()
        .ok_or_else(|| anyhow::anyhow!("a zenoh client"))?
        .session();
    let subscriber = session
        .declare_subscriber(key)
        .callback(move |_| {
            counter.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        })
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    // The service declares the node's publisher after the session is created.
    client.configure("bench-ros2", &config).await?;
    tokio::time::sleep(Duration::from_millis(200)).await;
    let h = service_round_trips_of(client, &config, samples).await?;
    tokio::time::sleep(Duration::from_millis(100)).await;
    drop(subscriber);
    Ok((
        percentiles(&h),
        received.load(std::sync::atomic::Ordering::Relaxed),
    ))
}

fn ratio(a: Percentiles, floor: Percentiles) -> [f64; 4] {
    let r = |x: u64, y: u64| x as f64 / y.max(1) as f64;
    [
        r(a.p50_us, floor.p50_us),
        r(a.p99_us, floor.p99_us),
        r(a.p999_us, floor.p999_us),
        r(a.max_us, floor.max_us),
    ]
}

#[tokio::main(flavor = "multi_thread")]
async fn main() -> anyhow::Result<()> {
    let mut args = Args::parse();
    match args.role {
        Some(Role::Floor { zenoh, http }) => return floor(zenoh, http).await,
        Some(Role::ClientSteps {
            connect,
            id,
            samples,
        }) => return client_steps(&connect, &id, samples).await,
        None => {}
    }
    if args.quick {
        quick(&mut args);
    }
    let floors = floors(args.samples).await?;
    let singles = single_robot(args.samples).await?;
    print_round_trips(args.samples, &floors, &singles);
    let seen = match args.seen_frames {
        0 => None,
        n => Some(frames_seen::measure(n).await?),
    };
    if let Some(seen) = &seen {
        print_frames_seen(seen);
    }
    let baseline = match &args.baseline_server {
        Some(path) => Some(baseline_round_trips(path, args.samples).await?),
        None => None,
    };
    let (fleets, failed_fleets) = fleet_rows(&args).await?;
    let holding = largest_holding(&args, &fleets);
    let dashboards = dashboard_fleets(&args).await?;
    let recorded = recorded_fleets(&args).await?;
    let spread = spread_fleets(&args).await?;
    if let Some(path) = &args.json {
        let out = serde_json::json!({
            "watched_round_trips": singles.watched, "filmed_round_trips": singles.filmed,
            "access_control_round_trips": singles.guarded, "frames_seen": seen,
            "dashboard_fleets": dashboards, "recorded_fleets": recorded, "spread_fleets": spread,
            "zenoh_floor": floors.zenoh_json, "zenoh_service": singles.json,
            "zenoh_compact_floor": floors.zenoh_compact, "zenoh_compact_service": singles.compact,
            "http_floor": floors.http, "http_service": singles.http,
            "baseline_round_trips": baseline,
            "fleets": fleets, "failed_fleets": failed_fleets, "largest_fleet_holding": holding,
        });
        std::fs::write(path, serde_json::to_vec_pretty(&out)?)?;
    }
    Ok(())
}

/// `--quick`: the small case the test suite runs.
fn quick(args: &mut Args) {
    args.samples = 200;
    args.robots = vec![5];
    args.dashboard_fleet = 5;
    args.record_fleet = 5;
    args.spread_fleet = 5;
    args.seen_frames = 30;
    args.duration = 1.0;
    args.fleet_encoding = vec![
        fleet::Encoding::Json,
        fleet::Encoding::CompactMeasurements,
        fleet::Encoding::Compact,
    ];
}

/// The network's own round trips, with the benchmark's measurement as the payload.
struct Floors {
    zenoh_json: Percentiles,
    zenoh_compact: Percentiles,
    http: Percentiles,
}

/// A zenoh ping-pong and an HTTP echo against a process of the benchmark's own, which
/// answers as the service does (from its subscriber callback, on the same axum stack).
async fn floors(samples: usize) -> anyhow::Result<Floors> {
    let payload = serde_json::to_vec(&measurement(1))?;
    let compact_payload = measurement(1).to_compact(proto::compact::Reply::Compact)?;
    let body: serde_json::Value = serde_json::from_slice(&payload)?;
    let (fz, fh) = (free_port(), free_port());
    let mut far = Command::new(std::env::current_exe()?)
        .args([
            "floor",
            "--zenoh",
            &format!("tcp/127.0.0.1:{fz}"),
            "--http",
            &format!("127.0.0.1:{fh}"),
        ])
        .stdout(Stdio::piped())
        .spawn()?;
    wait_ready(&mut far, "floor ready")?;
    let _far = Killed(far);
    let far_zenoh = format!("tcp/127.0.0.1:{fz}");
    Ok(Floors {
        zenoh_json: percentiles(&zenoh_floor(&far_zenoh, samples, &payload).await?),
        zenoh_compact: percentiles(&zenoh_floor(&far_zenoh, samples, &compact_payload).await?),
        http: percentiles(&http_floor(&format!("http://127.0.0.1:{fh}"), samples, &body).await?),
    })
}

/// One robot's round trips through the service, each way it can be driven.
struct Singles {
    json: Percentiles,
    compact: Percentiles,
    http: Percentiles,
    ros2: Percentiles,
    ros2_twists: u64,
    watched: Watched,
    filmed: Filmed,
    guarded: Guarded,
}

async fn single_robot(samples: usize) -> anyhow::Result<Singles> {
    let (hp, zp) = (free_port(), free_port());
    let server = spawn_server(hp, zp, true, None, &[])?;
    let service_zenoh = ZenohOptions::connect(format!("tcp/127.0.0.1:{zp}"));
    let zc = Client::zenoh(&service_zenoh).await?;
    let zcc = Client::zenoh(&ZenohOptions {
        compact: true,
        ..service_zenoh.clone()
    })
    .await?;
    let hc = Client::http(&format!("http://127.0.0.1:{hp}"), None)?;
    let json = percentiles(&service_round_trips(&zc, "bench-zenoh", samples).await?);
    let compact = percentiles(&service_round_trips(&zcc, "bench-compact", samples).await?);
    let http = percentiles(&service_round_trips(&hc, "bench-http", samples).await?);
    let (ros2, ros2_twists) = ros2_round_trips(&zcc, samples).await?;
    let watched = watched_round_trips(&zcc, hp, samples).await?;
    let filmed = filmed_round_trips(&zcc, &service_zenoh, samples).await?;
    zc.close().await;
    zcc.close().await;
    drop(server);
    let guarded = access_control_round_trips(samples).await?;
    Ok(Singles {
        json,
        compact,
        http,
        ros2,
        ros2_twists,
        watched,
        filmed,
        guarded,
    })
}

/// A table row: the percentiles, and their ratios to a floor when given.
fn row(name: &str, p: Percentiles, floor: Option<Percentiles>) {
    let r = floor.map(|f| ratio(p, f)).map_or("-".to_string(), |r| {
        format!("{:.2} / {:.2} / {:.2} / {:.2}", r[0], r[1], r[2], r[3])
    });
    println!(
        "| {name} | {} | {} | {} | {} | {r} |",
        p.p50_us, p.p99_us, p.p999_us, p.max_us
    );
}

/// Two interleaved rows of compact round trips over zenoh, without and with something,
/// and how the second's percentiles differ from the first's.
fn paired(
    without: (&str, Percentiles),
    with: (&str, Percentiles),
    floor: Option<Percentiles>,
    what: &str,
    note: &str,
) {
    let name = |s: &str| format!("service over zenoh, compact, {s}");
    row(
        &name(&format!("{} (interleaved with the next row)", without.0)),
        without.1,
        floor,
    );
    row(&name(with.0), with.1, floor);
    let note = if note.is_empty() {
        String::new()
    } else {
        format!("; {note}")
    };
    println!(
        "({what} against none: p50 {:+.1} %, p99 {:+.1} %{note})",
        change(with.1.p50_us, without.1.p50_us),
        change(with.1.p99_us, without.1.p99_us),
    );
}

fn print_round_trips(samples: usize, floors: &Floors, singles: &Singles) {
    let (zf, zcf) = (Some(floors.zenoh_json), Some(floors.zenoh_compact));
    println!("round trips on loopback, {samples} samples each, microseconds:");
    println!("| path | p50 | p99 | p99.9 | max | ratio to floor (p50 / p99 / p99.9 / max) |");
    println!("| --- | --- | --- | --- | --- | --- |");
    row(
        "zenoh ping-pong, JSON measurement (floor)",
        floors.zenoh_json,
        None,
    );
    row("service over zenoh, JSON", singles.json, zf);
    row(
        "zenoh ping-pong, compact measurement (floor)",
        floors.zenoh_compact,
        None,
    );
    row("service over zenoh, compact", singles.compact, zcf);
    row(
        "service over zenoh, compact, the session a ROS 2 node",
        singles.ros2,
        zcf,
    );
    println!(
        "(the ROS 2 node's TwistStamped went to a subscriber beside the robot: {} received)",
        singles.ros2_twists
    );
    let watched = &singles.watched;
    paired(
        ("no dashboard", watched.none),
        ("ten dashboards on the session", watched.ten),
        zcf,
        "ten dashboards",
        &format!("they read {} step events", watched.events),
    );
    let filmed = &singles.filmed;
    paired(
        ("no camera", filmed.none),
        (
            &format!(
                "{} cameras sending frames at 12.5 Hz to sessions of their own",
                filmed.camera_count
            ),
            filmed.cameras,
        ),
        zcf,
        "cameras",
        &format!(
            "{} frames stepped, {} refused or unanswered",
            filmed.frames_stepped, filmed.frames_failed
        ),
    );
    let guarded = &singles.guarded;
    paired(
        ("no login or access control", guarded.open),
        ("a robot logged in, under access control", guarded.guarded),
        zcf,
        "logins and access control",
        "",
    );
    row("HTTP echo (floor)", floors.http, None);
    row("service over HTTP", singles.http, Some(floors.http));
}

fn print_frames_seen(seen: &frames_seen::FramesSeen) {
    println!(
        "\na camera's frames seen: 640 x 480 mono8 frames at 25 Hz in blocks plain, watched and recorded in turn, and a robot of points stepping every 10 ms beside them, microseconds:"
    );
    println!(
        "| round trip | during the camera's blocks | p50 | p99 | p99.9 | max | p50 / p99 against plain |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- |");
    for (whose, kinds) in [
        ("the camera's frames", seen.camera),
        ("the robot of points' steps", seen.points),
    ] {
        for (name, p) in [
            ("plain", kinds.plain),
            (
                "watched (its event stream and its frame fetched)",
                kinds.watched,
            ),
            ("recorded", kinds.recorded),
        ] {
            println!(
                "| {whose} | {name} | {} | {} | {} | {} | {:+.1} % / {:+.1} % |",
                p.p50_us,
                p.p99_us,
                p.p999_us,
                p.max_us,
                change(p.p50_us, kinds.plain.p50_us),
                change(p.p99_us, kinds.plain.p99_us),
            );
        }
    }
    println!(
        "({} frames stepped, {} refused or unanswered; the dashboard read {} events and {} frames; the recording wrote {} messages and lost {})",
        seen.frames_stepped,
        seen.frames_failed,
        seen.events,
        seen.images,
        seen.recorded_messages,
        seen.recording_dropped
    );
}

/// A fleet that could not start or keep up: a row that says so, and the next still runs.
#[derive(serde::Serialize)]
struct FailedFleet {
    robots: usize,
    wire: fleet::Wire,
    error: String,
}

/// Every fleet size in every encoding, a row each.
async fn fleet_rows(args: &Args) -> anyhow::Result<(Vec<fleet::FleetResult>, Vec<FailedFleet>)> {
    println!(
        "\nrobots at 12.5 Hz over zenoh, {} s each, express {}, {} robots to a link:",
        args.duration, args.fleet_express, args.robots_per_link
    );
    println!(
        "| robots | encoding | twists/s back | p50 us | p99 us | p99.9 us | max us | sent | stepped by the service | lost | late | service CPU | robots CPU | keys ready |"
    );
    println!(
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
    );
    let (mut fleets, mut failed) = (Vec::new(), Vec::new());
    for &n in &args.robots {
        for &encoding in &args.fleet_encoding {
            let wire = fleet::Wire {
                express: args.fleet_express,
                encoding,
                robots_per_link: args.robots_per_link,
            };
            let none = viewers::Viewing::None;
            let f = match fleet::run(n, args.duration, wire, none, false, fleet::Spread::ONE).await
            {
                Ok(f) => f,
                Err(e) => {
                    let error = format!("{e:#}");
                    println!("| {n} | {} | did not run: {error} |", encoding.name());
                    failed.push(FailedFleet {
                        robots: n,
                        wire,
                        error,
                    });
                    continue;
                }
            };
            println!(
                "| {} | {} | {:.0} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.1} s |",
                f.robots,
                encoding.name(),
                f.steps_per_second,
                f.round_trip.p50_us,
                f.round_trip.p99_us,
                f.round_trip.p999_us,
                f.round_trip.max_us,
                f.sent,
                f.service_steps,
                f.lost,
                f.late,
                f.service_cpu_percent
                    .map_or("-".into(), |c| format!("{c:.0} %")),
                f.robots_cpu_percent
                    .map_or("-".into(), |c| format!("{c:.0} %")),
                f.keys_ready_s
            );
            fleets.push(f);
        }
    }
    Ok((fleets, failed))
}

/// For each encoding, the largest fleet run with p99 below 5 ms and nothing lost or late.
fn largest_holding(
    args: &Args,
    fleets: &[fleet::FleetResult],
) -> serde_json::Map<String, serde_json::Value> {
    let mut holding = serde_json::Map::new();
    for &encoding in &args.fleet_encoding {
        let largest = fleets
            .iter()
            .filter(|f| f.wire.encoding == encoding)
            .filter(|f| f.round_trip.p99_us < 5000 && f.lost == 0 && f.late == 0)
            .map(|f| f.robots)
            .max();
        println!(
            "\nlargest fleet with p99 < 5 ms and nothing lost or late, {}: {}",
            encoding.name(),
            largest.map_or("none of those run".into(), |n| n.to_string())
        );
        holding.insert(encoding.name().into(), largest.into());
    }
    holding
}

/// One robot's round trips to this build's service and to the baseline's, each way.
#[derive(serde::Serialize)]
struct Baseline {
    compact: [Percentiles; 2],
    json: [Percentiles; 2],
    http: [Percentiles; 2],
}

/// This build's service and `baseline`'s side by side: the same robot's compact, JSON and
/// HTTP round trips, in blocks of 100 that alternate between the two (and which goes first),
/// so that the machine's drift falls on both alike.
async fn baseline_round_trips(
    baseline: &std::path::Path,
    samples: usize,
) -> anyhow::Result<Baseline> {
    let ours = our_server()?;
    let mut services = Vec::new();
    let mut clients = Vec::new();
    for server in [ours.as_path(), baseline] {
        let (hp, zp) = (free_port(), free_port());
        services.push(spawn_server_from(server, hp, zp, true, None, &[])?);
        let zenoh = ZenohOptions::connect(format!("tcp/127.0.0.1:{zp}"));
        let compact = Client::zenoh(&ZenohOptions {
            compact: true,
            ..zenoh.clone()
        })
        .await?;
        let json = Client::zenoh(&zenoh).await?;
        let http = Client::http(&format!("http://127.0.0.1:{hp}"), None)?;
        for (client, id) in [(&compact, "compact"), (&json, "json"), (&http, "http")] {
            client.configure(id, &session_config(id)).await?;
        }
        clients.push([(compact, "compact"), (json, "json"), (http, "http")]);
    }
    let mut h: Vec<[Histogram<u64>; 3]> = (0..2).map(|_| [(); 3].map(|()| histogram())).collect();
    let warm = (samples / 10).max(10) as u64;
    let mut seq = 0u64;
    let mut round = 0usize;
    while h[1][2].len() < samples as u64 {
        for way in 0..3 {
            // Each build goes first every other round: what follows a switch of service
            // (colder caches) falls on both alike.
            for turn in 0..2 {
                let build = (turn + round) % 2;
                let (client, id) = &clients[build][way];
                for i in 0..100u64 {
                    let m = measurement(seq + i);
                    let t = Instant::now();
                    client.step(id, &m, Duration::from_secs(2)).await?;
                    if seq + i >= warm {
                        h[build][way].record(us(t.elapsed()))?;
                    }
                }
            }
        }
        seq += 100;
        round += 1;
    }
    for [(compact, _), (json, _), _] in clients {
        compact.close().await;
        json.close().await;
    }
    drop(services);
    let p = |build: usize, way: usize| percentiles(&h[build][way]);
    let result = Baseline {
        compact: [p(0, 0), p(1, 0)],
        json: [p(0, 1), p(1, 1)],
        http: [p(0, 2), p(1, 2)],
    };
    println!(
        "\none robot's round trips, this build against {}, interleaved, {samples} samples each, microseconds:",
        baseline.display()
    );
    println!(
        "| path | p50 | p99 | p99.9 | max | ratio to the baseline (p50 / p99 / p99.9 / max) |"
    );
    println!("| --- | --- | --- | --- | --- | --- |");
    for (way, [now, before]) in [
        ("compact", result.compact),
        ("JSON", result.json),
        ("HTTP", result.http),
    ] {
        row(&format!("baseline, {way}"), before, None);
        row(&format!("this build, {way}"), now, Some(before));
    }
    Ok(result)
}

fn change(now: u64, before: u64) -> f64 {
    100.0 * (now as f64 - before as f64) / before.max(1) as f64
}

/// One robot's round trips with ten dashboards on its session, beside none.
#[derive(serde::Serialize)]
struct Guarded {
    open: Percentiles,
    guarded: Percentiles,
}

/// The compact round trip to a service with no authentication, and to one whose robots log
/// in and whose zenoh door applies access rules (docs/security.md), in alternating blocks of
/// 100 so that both see the same host.
async fn access_control_round_trips(samples: usize) -> anyhow::Result<Guarded> {
    let dir = std::env::temp_dir().join(format!("servo-bench-acl-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let users = dir.join("users.txt");
    std::fs::write(&users, "ops:ops-pw\nrobot:robot-pw\n")?;
    let settings = dir.join("servo.toml");
    std::fs::write(
        &settings,
        format!(
            "[zenoh.auth]\nusers_file = {:?}\noperators = [\"ops\"]\nrobots = [{{ user = \"robot\", sessions = [\"bench-acl\"] }}]\n",
            users.display().to_string()
        ),
    )?;
    let (hp, zp) = (free_port(), free_port());
    let (ghp, gzp) = (free_port(), free_port());
    let open_server = spawn_server(hp, zp, true, None, &[])?;
    let guarded_server = spawn_server(
        ghp,
        gzp,
        true,
        None,
        &["--config".into(), settings.display().to_string()],
    )?;
    let login = |endpoint: String, user: &str, password: &str| {
        let mut o = ZenohOptions::connect(endpoint);
        o.compact = true;
        o.credentials = Some(servo_client::Credentials {
            user: user.into(),
            password: password.into(),
        });
        o
    };
    let open = Client::zenoh(&ZenohOptions {
        compact: true,
        ..ZenohOptions::connect(format!("tcp/127.0.0.1:{zp}"))
    })
    .await?;
    let operator = Client::zenoh(&login(format!("tcp/127.0.0.1:{gzp}"), "ops", "ops-pw")).await?;
    let robot = Client::zenoh(&login(format!("tcp/127.0.0.1:{gzp}"), "robot", "robot-pw")).await?;
    let config = session_config("bench-acl");
    open.configure("bench-acl", &config).await?;
    operator.configure("bench-acl", &config).await?;
    let (mut h_open, mut h_guarded) = (histogram(), histogram());
    let warm = (samples / 10).max(10) as u64;
    let mut seq = 0u64;
    while h_guarded.len() < samples as u64 {
        for (client, h) in [(&open, &mut h_open), (&robot, &mut h_guarded)] {
            for i in 0..100u64 {
                let m = measurement(seq + i);
                let t = Instant::now();
                client.step("bench-acl", &m, Duration::from_secs(2)).await?;
                if seq + i >= warm {
                    h.record(us(t.elapsed()))?;
                }
            }
        }
        seq += 100;
    }
    for c in [open, operator, robot] {
        c.close().await;
    }
    drop((open_server, guarded_server));
    let _ = std::fs::remove_dir_all(&dir);
    Ok(Guarded {
        open: percentiles(&h_open),
        guarded: percentiles(&h_guarded),
    })
}

#[derive(serde::Serialize)]
struct Watched {
    none: Percentiles,
    ten: Percentiles,
    /// Events the dashboards read.
    events: u64,
}

/// Blocks without and with the ten dashboards, alternately, so that drift of the machine
/// falls on both alike. The robot sends every 10 ms (eight times the paper's rate), not
/// back to back: a camera has a frame rate, and a dashboard draws what a frame brings.
async fn watched_round_trips(
    client: &Client,
    http_port: u16,
    samples: usize,
) -> anyhow::Result<Watched> {
    let id = "bench-watched";
    client.configure(id, &session_config(id)).await?;
    let streams = vec![format!("/v1/sessions/{id}/events"); 10];
    let mut events = 0;
    let (none, ten) = interleaved(
        client,
        id,
        samples,
        async || viewers::Viewers::open(http_port, &streams).await,
        |dashboards| events += dashboards.events(),
    )
    .await?;
    Ok(Watched {
        none: percentiles(&none),
        ten: percentiles(&ten),
        events,
    })
}

#[derive(serde::Serialize)]
struct Filmed {
    none: Percentiles,
    cameras: Percentiles,
    /// How many cameras sent frames, and what became of the frames.
    camera_count: usize,
    frames_stepped: u64,
    frames_failed: u64,
}

/// The same, with cameras on sessions of their own (over a zenoh session of their own, as
/// robots of their own) sending frames through the blocks with load.
async fn filmed_round_trips(
    client: &Client,
    service: &ZenohOptions,
    samples: usize,
) -> anyhow::Result<Filmed> {
    let id = "bench-filmed";
    client.configure(id, &session_config(id)).await?;
    let cameras = cameras::Cameras::configure(Client::zenoh(service).await?, 4).await?;
    let mut seq = 0u64;
    let (none, with) = interleaved(
        client,
        id,
        samples,
        async || {
            seq += 1000;
            Ok(cameras.stream(seq))
        },
        drop,
    )
    .await?;
    Ok(Filmed {
        none: percentiles(&none),
        cameras: percentiles(&with),
        camera_count: cameras.count(),
        frames_stepped: cameras.stepped(),
        frames_failed: cameras.failed(),
    })
}

/// One session's round trips in blocks without and with a load (`start` makes it, `end`
/// is handed it after its block and a pause), alternately, ten of each after a block of
/// warm-up. The robot sends every 10 ms.
async fn interleaved<L>(
    client: &Client,
    id: &str,
    samples: usize,
    mut start: impl AsyncFnMut() -> anyhow::Result<L>,
    mut end: impl FnMut(L),
) -> anyhow::Result<(Histogram<u64>, Histogram<u64>)> {
    let block = (samples / 10).max(20);
    let (mut without, mut with) = (histogram(), histogram());
    let mut seq = 0u64;
    let mut frames = tokio::time::interval(Duration::from_millis(10));
    frames.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut step = async |h: Option<&mut Histogram<u64>>| -> anyhow::Result<()> {
        frames.tick().await;
        let m = measurement(seq);
        seq += 1;
        let t = Instant::now();
        client.step(id, &m, Duration::from_secs(2)).await?;
        if let Some(h) = h {
            h.record(us(t.elapsed()))?;
        }
        Ok(())
    };
    for _ in 0..block {
        step(None).await?;
    }
    for _ in 0..10 {
        for _ in 0..block {
            step(Some(&mut without)).await?;
        }
        let load = start().await?;
        for _ in 0..block {
            step(Some(&mut with)).await?;
        }
        // Longer than a viewer's wait between two looks at its session's events.
        tokio::time::sleep(Duration::from_millis(100)).await;
        end(load);
    }
    Ok((without, with))
}

/// The fleet rows' link settings, compact both ways.
fn compact_wire(args: &Args) -> fleet::Wire {
    fleet::Wire {
        express: args.fleet_express,
        encoding: fleet::Encoding::Compact,
        robots_per_link: args.robots_per_link,
    }
}

/// The same compact fleet with nobody watching, a dashboard on the list, and one client on
/// every session's steps: what watching costs the service.
async fn dashboard_fleets(args: &Args) -> anyhow::Result<Vec<fleet::FleetResult>> {
    if args.dashboard_fleet == 0 {
        return Ok(Vec::new());
    }
    let wire = compact_wire(args);
    println!(
        "\nwhat dashboards cost: {} robots at 12.5 Hz, compact, {} s each:",
        args.dashboard_fleet, args.duration
    );
    println!(
        "| watching | service CPU | more than nobody watching (% of one core) | p50 us | p99 us | lost | late | events read |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- | --- |");
    let mut runs: Vec<fleet::FleetResult> = Vec::new();
    for viewing in [
        viewers::Viewing::None,
        viewers::Viewing::List,
        viewers::Viewing::EverySession,
    ] {
        let n = args.dashboard_fleet;
        let f = fleet::run(n, args.duration, wire, viewing, false, fleet::Spread::ONE).await?;
        let cpu = |f: &fleet::FleetResult| f.service_cpu_percent.unwrap_or(f64::NAN);
        let extra = runs.first().map_or(0.0, |none| cpu(&f) - cpu(none));
        println!(
            "| {} | {:.1} % | {:+.1} | {} | {} | {} | {} | {} |",
            viewing.name(),
            cpu(&f),
            extra,
            f.round_trip.p50_us,
            f.round_trip.p99_us,
            f.lost,
            f.late,
            f.viewer_events
        );
        runs.push(f);
    }
    Ok(runs)
}

/// The same compact fleet unrecorded and with every session recorded, twice each in turn:
/// what recording costs the control loop.
async fn recorded_fleets(args: &Args) -> anyhow::Result<Vec<fleet::FleetResult>> {
    if args.record_fleet == 0 {
        return Ok(Vec::new());
    }
    let wire = compact_wire(args);
    println!(
        "\nwhat recording costs: {} robots at 12.5 Hz, compact, {} s each:",
        args.record_fleet, args.duration
    );
    println!("| recorded | steps/s | p50 us | p99 us | lost | late | service CPU |");
    println!("| --- | --- | --- | --- | --- | --- | --- |");
    let mut runs = Vec::new();
    for recorded in [false, true, false, true] {
        let f = fleet::run(
            args.record_fleet,
            args.duration,
            wire,
            viewers::Viewing::None,
            recorded,
            fleet::Spread::ONE,
        )
        .await?;
        println!(
            "| {} | {:.0} | {} | {} | {} | {} | {:.1} % |",
            if recorded { "every session" } else { "no" },
            f.steps_per_second,
            f.round_trip.p50_us,
            f.round_trip.p99_us,
            f.lost,
            f.late,
            f.service_cpu_percent.unwrap_or(f64::NAN)
        );
        runs.push(f);
    }
    Ok(runs)
}

/// The same compact fleet on one service, spread over two replicating every 0.2 s, and
/// over two replicating once an hour (as good as off): what a second service and
/// replication cost.
async fn spread_fleets(args: &Args) -> anyhow::Result<Vec<fleet::FleetResult>> {
    if args.spread_fleet == 0 {
        return Ok(Vec::new());
    }
    let wire = compact_wire(args);
    println!(
        "\nspread over services: {} robots at 12.5 Hz, compact, {} s each:",
        args.spread_fleet, args.duration
    );
    println!(
        "| services | replicas every | ownership | steps/s | p50 us | p99 us | p99.9 us | lost | late | CPU of the services | replicas/s | replicas per session per s |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    let mut runs = Vec::new();
    for spread in [
        fleet::Spread::ONE,
        fleet::Spread {
            services: 2,
            replicate_interval: 0.2,
            etcd: false,
        },
        fleet::Spread {
            services: 2,
            replicate_interval: 3600.0,
            etcd: false,
        },
        fleet::Spread {
            services: 2,
            replicate_interval: 0.2,
            etcd: true,
        },
    ] {
        let n = args.spread_fleet;
        let f = match fleet::run(
            n,
            args.duration,
            wire,
            viewers::Viewing::None,
            false,
            spread,
        )
        .await
        {
            Ok(f) => f,
            // A row that says why, and the next row still runs.
            Err(e) => {
                println!(
                    "| {} | {} s | {} | did not run: {e:#} |",
                    spread.services,
                    spread.replicate_interval,
                    if spread.etcd { "etcd" } else { "zenoh" }
                );
                continue;
            }
        };
        let per_s = f.replicas_sent as f64 / args.duration;
        println!(
            "| {} | {} s | {} | {:.0} | {} | {} | {} | {} | {} | {:.1} % | {:.0} | {:.2} |",
            spread.services,
            spread.replicate_interval,
            if spread.etcd { "etcd" } else { "zenoh" },
            f.steps_per_second,
            f.round_trip.p50_us,
            f.round_trip.p99_us,
            f.round_trip.p999_us,
            f.lost,
            f.late,
            f.service_cpu_percent.unwrap_or(f64::NAN),
            per_s,
            per_s / n as f64,
        );
        runs.push(f);
    }
    Ok(runs)
}
