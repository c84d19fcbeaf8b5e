//! `sim-robot`: runs a scenario and leaves a step log, a Fig. 2 picture and a summary.
//!
//! With neither `--zenoh-connect` nor `--http` it starts a service inside the process (zenoh on a
//! free loopback port, sessions in memory), so one command runs the whole loop.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use servo_client::{Client, ZenohOptions};
use servo_server::service::Service;
use servo_server::settings::Settings;
use sim_robot::run::{self, Pace};
use sim_robot::scenario::{BUILT_IN, Scenario};

#[derive(Debug, Parser)]
#[command(
    name = "sim-robot",
    version,
    about = "A simulated PUMA 560 with an eye-in-hand camera, servoing through servo-server."
)]
struct Args {
    /// A built-in scenario (paper-fig2, observer, observer-shaped, known-depth, fixed-depth,
    /// tag) or a scenario file.
    #[arg(long, default_value = "paper-fig2")]
    scenario: String,
    /// What the camera sends: `points` (the tags' corners, exactly) or `images` (frames the
    /// service finds the tags in). Default: the scenario's `render.images`.
    #[arg(long, value_parser = ["points", "images"])]
    camera: Option<String>,
    /// The frame the arm takes its twists in and measures its velocity in: `camera`,
    /// `tool` (the flange) or `base`, as a real arm's interface does. Default: the
    /// scenario's `session.twist_frame` (`camera`).
    #[arg(long, value_parser = ["camera", "tool", "base"])]
    twist_frame: Option<String>,
    /// Lock step: the next frame as soon as the twist is back (for tests and batch runs).
    #[arg(long)]
    fast: bool,
    /// A running servo-server's zenoh endpoint, e.g. tcp/127.0.0.1:7447; several, comma
    /// separated, to stay connected when one of several services goes.
    /// (`--connect` is the old name, kept for now.)
    #[arg(
        long,
        env = "SERVO_ZENOH_CONNECT",
        alias = "connect",
        conflicts_with = "http",
        value_delimiter = ','
    )]
    zenoh_connect: Vec<String>,
    /// A running servo-server's HTTP address instead, e.g. http://127.0.0.1:8700.
    #[arg(long)]
    http: Option<String>,
    /// The bearer token of a service that needs one (over HTTP).
    #[arg(long, env = "SERVO_TOKEN", hide_env_values = true, requires = "http")]
    token: Option<String>,
    /// Over https://, the certificate (PEM) of the authority that signed the service's.
    #[arg(long, env = "SERVO_CA", requires = "http")]
    ca: Option<PathBuf>,
    /// The zenoh user to log in as (a robot of the service's [zenoh.auth]).
    #[arg(long, env = "SERVO_ZENOH_USER", requires = "zenoh_connect")]
    zenoh_user: Option<String>,
    /// Its password.
    #[arg(
        long,
        env = "SERVO_ZENOH_PASSWORD",
        hide_env_values = true,
        requires = "zenoh_user"
    )]
    zenoh_password: Option<String>,
    /// zenoh mode: peer (default) or client. A robot behind a service's access control is
    /// a client: everything it hears then comes through the service.
    #[arg(long, default_value = "peer", requires = "zenoh_connect")]
    zenoh_mode: String,
    /// Act only on twists from these services (their ids, comma separated).
    #[arg(long, value_delimiter = ',', requires = "zenoh_connect")]
    trust_service: Vec<String>,
    /// Do not configure the session: an operator made it (from --print-config).
    #[arg(long)]
    attach: bool,
    /// Print the session configuration the scenario asks for, as JSON, and exit.
    #[arg(long)]
    print_config: bool,
    /// Over zenoh, exchange measurements and results in the compact binary encodings
    /// instead of JSON.
    #[arg(long, conflicts_with = "http")]
    compact: bool,
    /// zenoh key prefix.
    #[arg(long, default_value = proto::keys::DEFAULT_PREFIX)]
    prefix: String,
    /// The session id (default: the scenario's name).
    #[arg(long)]
    session: Option<String>,
    /// Where the log, picture and summary go.
    #[arg(long, default_value = "sim-output")]
    out: PathBuf,
    /// Override the scenario's duration, simulated seconds.
    #[arg(long)]
    duration: Option<f64>,
    /// Stop the arm when no twist comes back within this many milliseconds.
    #[arg(long, default_value_t = 160)]
    timeout_ms: u64,
    /// List the built-in scenarios and exit.
    #[arg(long)]
    list: bool,
    /// Leave the measured camera twist out of the measurements (the service then credits
    /// each image motion to the twist it commanded).
    #[arg(long)]
    no_measured_velocity: bool,
    /// Leave the true depths out of the measurements (only the known-depth law needs them;
    /// the dashboard plots them when they come).
    #[arg(long)]
    no_true_depths: bool,
    /// Where the embedded service's HTTP door (the dashboard) listens; another free port
    /// on loopback if this one is taken.
    #[arg(long, default_value = "127.0.0.1:8700", conflicts_with_all = ["zenoh_connect", "http"])]
    dashboard: std::net::SocketAddr,
    /// After the run, keep the embedded service (and its dashboard) up until Ctrl-C.
    #[arg(long, conflicts_with_all = ["zenoh_connect", "http"])]
    hold: bool,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Debug, clap::Subcommand)]
enum Command {
    /// Every law on the same seeded random starts, in process: success rate, steps to
    /// converge, final depth error; a table and a picture.
    Eval(EvalArgs),
}

#[derive(Debug, clap::Args)]
struct EvalArgs {
    /// Random starts; each runs under 8 conditions for every law (default 1000), or, with
    /// `--camera images`, under 4 for the observer and known depth (default 50).
    #[arg(long)]
    starts: Option<usize>,
    /// A small run (12 starts, 3 with images), the size the tests run.
    #[arg(long, conflicts_with = "starts")]
    quick: bool,
    /// `points`: every law on exact points. `images`: the observer and known depth through
    /// rendered frames and the detector, against the same starts on exact points.
    #[arg(long, default_value = "points", value_parser = ["points", "images"])]
    camera: String,
    #[arg(long, default_value_t = 2026)]
    seed: u64,
    /// Where the table (eval.md), the figures (eval.json) and the picture (eval.png) go.
    #[arg(long, default_value = "sim-output")]
    out: PathBuf,
}

/// A progress bar on stderr.
fn progress(done: f64) {
    let width = 40;
    let filled = (done * width as f64).round() as usize;
    eprint!(
        "\r[{}{}] {:>3.0} %",
        "#".repeat(filled),
        " ".repeat(width - filled.min(width)),
        100.0 * done
    );
}

fn eval(args: &EvalArgs) -> anyhow::Result<()> {
    if args.camera == "images" {
        return eval_frames(args);
    }
    let starts = match (args.quick, args.starts) {
        (true, _) => sim_robot::eval::QUICK_STARTS,
        (false, starts) => starts.unwrap_or(1000),
    };
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let began = std::time::Instant::now();
    let evaluation = sim_robot::eval::evaluate(starts, args.seed, threads, &progress);
    eprintln!();
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let table = evaluation.table();
    std::fs::write(args.out.join("eval.md"), &table)?;
    let summaries: Vec<serde_json::Value> = evaluation
        .summaries()
        .iter()
        .map(|s| {
            serde_json::json!({
                "law": s.law, "runs": s.runs, "success_rate": s.success_rate,
                "lost_point": s.lost_point,
                "median_steps": s.median_steps, "p90_steps": s.p90_steps,
                "median_depth_error_percent": s.median_depth_error,
                "noisy_runs": s.noisy_runs,
                "noisy_depth_error_percent": s.noisy_depth_error,
                "noisy_depth_bound_percent": s.noisy_depth_bound,
            })
        })
        .collect();
    std::fs::write(
        args.out.join("eval.json"),
        serde_json::to_vec_pretty(&serde_json::json!({
            "starts": starts, "seed": args.seed, "laws": summaries,
        }))?,
    )?;
    let picture = args.out.join("eval.png");
    evaluation
        .plot(&picture)
        .map_err(|e| anyhow::anyhow!("drawing {}: {e}", picture.display()))?;
    print!("{table}");
    println!(
        "{starts} starts x 8 conditions x {} laws in {:.1} s; picture: {}",
        sim_robot::eval::LAWS.len(),
        began.elapsed().as_secs_f64(),
        picture.display()
    );
    Ok(())
}

/// `eval --camera images`: the observer and known depth through frames and on points.
fn eval_frames(args: &EvalArgs) -> anyhow::Result<()> {
    use sim_robot::eval_frames as frames;
    let starts = match (args.quick, args.starts) {
        (true, _) => frames::QUICK_STARTS,
        (false, starts) => starts.unwrap_or(50),
    };
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let began = std::time::Instant::now();
    let pairs = frames::evaluate(starts, args.seed, threads, &progress);
    eprintln!();
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let summaries = frames::summaries(&pairs);
    let table = frames::table(&summaries);
    std::fs::write(args.out.join("eval-images.md"), &table)?;
    std::fs::write(
        args.out.join("eval-images.json"),
        serde_json::to_vec_pretty(&serde_json::json!({
            "starts": starts, "seed": args.seed, "laws": summaries,
        }))?,
    )?;
    print!("{table}");
    println!(
        "{starts} starts x {} conditions x {} laws, on points and through frames, in {:.1} s",
        frames::conditions().len(),
        frames::LAWS.len(),
        began.elapsed().as_secs_f64(),
    );
    Ok(())
}

#[tokio::main(flavor = "multi_thread")]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    tracing_subscriber::fmt()
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stdout()))
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "warn,sim_robot=info".into()),
        )
        .init();
    if let Some(Command::Eval(e)) = &args.command {
        return eval(e);
    }
    if args.list {
        for (name, _) in BUILT_IN {
            let s = Scenario::load(name)?;
            println!("{name:<14} {}", s.description);
        }
        return Ok(());
    }
    let scenario = scenario_of(&args)?;
    let id = args
        .session
        .clone()
        .unwrap_or_else(|| scenario.name.clone());
    if args.print_config {
        println!(
            "{}",
            serde_json::to_string_pretty(&scenario.session_config(&id)?)?
        );
        return Ok(());
    }
    let (client, embedded) = connect(&args, &id).await?;
    // Over zenoh the robot announces itself: if it dies, the service knows at once.
    let alive = client
        .zenoh_transport()
        .map(|z| z.declare_robot(&id))
        .transpose()?;
    let (pace, timeout) = match args.fast {
        true => (Pace::Fast, Duration::from_secs(5)),
        false => (Pace::RealTime, Duration::from_millis(args.timeout_ms)),
    };
    let setup = match args.attach {
        true => run::Setup::Attach,
        false => run::Setup::Configure,
    };
    let outcome = run::run(&client, &id, &scenario, setup, pace, timeout).await?;
    write_outputs(&args.out, &scenario, &id, &outcome)?;
    drop(alive);
    if args.hold
        && let Some(addr) = embedded.as_ref().and_then(|s| s.http_addr)
    {
        println!("the service stays up for the dashboard at http://{addr}/ until Ctrl-C");
        tokio::signal::ctrl_c().await?;
    }
    client.close().await;
    if let Some(service) = embedded {
        service.shutdown().await?;
    }
    Ok(())
}

/// The scenario the flags name, with what they change in it.
fn scenario_of(args: &Args) -> anyhow::Result<Scenario> {
    let mut scenario = Scenario::load(&args.scenario)?;
    if let Some(d) = args.duration {
        scenario.duration = d;
    }
    if args.no_measured_velocity {
        scenario.robot.measured_velocity = false;
    }
    if args.no_true_depths {
        scenario.robot.send_true_depths = false;
    }
    if let Some(camera) = &args.camera {
        scenario.render.images = camera == "images";
    }
    if let Some(frame) = &args.twist_frame {
        scenario.session.twist_frame = serde_json::from_value(serde_json::json!(frame))?;
    }
    Ok(scenario)
}

/// The client of the service the flags name: over zenoh, over HTTP, or (with neither) of
/// a service started in this process, which is returned too.
async fn connect(args: &Args, id: &str) -> anyhow::Result<(Client, Option<Service>)> {
    if let Some(endpoint) = args.zenoh_connect.first() {
        let mut o = ZenohOptions::connect(endpoint.clone());
        o.connect.clone_from(&args.zenoh_connect);
        o.prefix = args.prefix.clone();
        o.compact = args.compact;
        o.mode.clone_from(&args.zenoh_mode);
        o.services.clone_from(&args.trust_service);
        o.credentials =
            servo_client::Credentials::of(args.zenoh_user.clone(), args.zenoh_password.clone());
        return Ok((Client::zenoh(&o).await?, None));
    }
    if let Some(url) = &args.http {
        let client = Client::https(url, args.token.clone(), args.ca.as_deref())?;
        return Ok((client, None));
    }
    let (service, endpoint) = embedded_service(args).await?;
    if let Some(addr) = service.http_addr {
        println!("dashboard: http://{addr}/#/s/{id}");
    }
    let mut o = ZenohOptions::connect(endpoint);
    o.prefix = args.prefix.clone();
    o.compact = args.compact;
    Ok((Client::zenoh(&o).await?, Some(service)))
}

/// A service in this process: zenoh on a free loopback port, sessions in memory, its
/// dashboard on `--dashboard` (another free port if that one is taken); and its endpoint.
async fn embedded_service(args: &Args) -> anyhow::Result<(Service, String)> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let mut settings = Settings::loopback(args.dashboard.port(), port);
    settings.http.listen = args.dashboard;
    settings.zenoh.prefix = args.prefix.clone();
    // The recordings are sim-robot's own (`<out>/<scenario>.mcap`).
    let service = match Service::start(&settings).await {
        Ok(service) => service,
        Err(e) => {
            tracing::info!(error = %e, "the dashboard goes on another port");
            settings.http.listen.set_port(0);
            Service::start(&settings)
                .await
                .context("starting the embedded service")?
        }
    };
    Ok((service, format!("tcp/127.0.0.1:{port}")))
}

/// The step log, the summary, the recording and the Fig. 2 picture, into `out`.
fn write_outputs(
    out: &Path,
    scenario: &Scenario,
    id: &str,
    outcome: &run::Outcome,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let log_path = out.join(format!("{}.jsonl", scenario.name));
    let mut log = std::io::BufWriter::new(std::fs::File::create(&log_path)?);
    for r in &outcome.records {
        serde_json::to_writer(&mut log, r)?;
        log.write_all(b"\n")?;
    }
    log.flush()?;
    std::fs::write(
        out.join(format!("{}-summary.json", scenario.name)),
        serde_json::to_vec_pretty(&outcome.summary)?,
    )?;
    let mcap_path = out.join(format!("{}.mcap", scenario.name));
    run::write_recording(&mcap_path, &scenario.session_config(id)?, outcome)?;
    if let Some((image, found)) = &outcome.first_frame {
        let setpoint = scenario.session_config(id)?.setpoint.unwrap_or_default();
        let path = out.join(format!("{}-frame.png", scenario.name));
        std::fs::write(&path, sim_robot::frames::picture(image, found, &setpoint)?)?;
        println!("first frame: {}", path.display());
    }
    let stem = format!("{}-fig2", scenario.name);
    sim_robot::plot::write(out, &stem, &scenario.description, &outcome.records)?;
    println!("{}", outcome.summary.line());
    println!("log: {}", log_path.display());
    println!("recording: {}", mcap_path.display());
    println!("picture: {}", out.join(format!("{stem}.png")).display());
    Ok(())
}
