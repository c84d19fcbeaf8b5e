//! `servo`: the operator's command line for `servo-server`.
//!
//! Exit codes, for scripts: 0 done; 1 a local problem (a file that cannot be read or
//! parsed); 2 bad usage; 3 the service cannot be reached or did not answer; 4 no such
//! session; 5 the service refused the input.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

mod record;

use clap::{Parser, Subcommand};
use proto::frame::{FrameHeader, ImageEncoding};
use proto::{SessionConfig, SessionInfo, Setpoint, StepResult};
use servo_client::{Client, ClientError, ZenohOptions};

#[derive(Debug, Parser)]
#[command(
    name = "servo",
    version,
    about = "Talk to servo-server: sessions, set-points, live view."
)]
struct Cli {
    /// The service's HTTP address (the default door).
    #[arg(
        long,
        env = "SERVO_HTTP",
        default_value = "http://127.0.0.1:8700",
        conflicts_with = "zenoh_connect"
    )]
    http: String,
    /// Use zenoh instead, connecting to this endpoint (e.g. tcp/127.0.0.1:7447); several,
    /// comma separated, to reach every service of a cluster. (`--zenoh` is the old name,
    /// kept for now.)
    #[arg(
        long,
        env = "SERVO_ZENOH_CONNECT",
        alias = "zenoh",
        value_delimiter = ','
    )]
    zenoh_connect: Vec<String>,
    /// zenoh key prefix.
    #[arg(long, env = "SERVO_PREFIX", default_value = proto::keys::DEFAULT_PREFIX)]
    prefix: String,
    /// Bearer token for a service that requires one.
    #[arg(long, env = "SERVO_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// Over https://, the certificate (PEM) of the authority that signed the service's.
    #[arg(long, env = "SERVO_CA")]
    ca: Option<std::path::PathBuf>,
    /// Over zenoh, the user to log in as (an operator or viewer of the service's
    /// [zenoh.auth]).
    #[arg(long, env = "SERVO_ZENOH_USER")]
    zenoh_user: Option<String>,
    /// Its password.
    #[arg(long, env = "SERVO_ZENOH_PASSWORD", hide_env_values = true)]
    zenoh_password: Option<String>,
    /// Print JSON instead of text.
    #[arg(long, global = true)]
    json: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// List the sessions.
    Sessions,
    /// Everything about one session.
    Show { id: String },
    /// Create a session from a TOML (or JSON) file of its configuration.
    Create {
        #[arg(long)]
        file: PathBuf,
    },
    /// Set a session's desired points from a JSON file: {"points": [[u, v], ...]}, [[u, v], ...],
    /// or its tags' poses, {"tags": [{"id": 7, "distance": 0.3, "roll_deg": 10}, ...]}.
    Setpoint {
        id: String,
        #[arg(long)]
        file: PathBuf,
    },
    /// Teach a session its set-point from a goal image (PNG or JPEG) of its tags, taken where
    /// the robot should end up.
    Teach {
        id: String,
        #[arg(long)]
        image: PathBuf,
    },
    /// Send one measurement from a JSON file ({"seq": 0, "points": [[u, v], null, ...]}, as
    /// docs/protocol.md has it) and print the twist that comes back.
    Step {
        id: String,
        #[arg(long)]
        file: PathBuf,
        /// How long to wait for the twist, seconds.
        #[arg(long, default_value_t = 2.0)]
        timeout: f64,
    },
    /// Delete a session.
    Delete { id: String },
    /// Reset a session's depth estimates.
    Reset { id: String },
    /// The last steps of a session.
    History {
        id: String,
        #[arg(long, default_value_t = 20)]
        last: usize,
    },
    /// A live view of a session, refreshed every step until Ctrl-C.
    Watch {
        id: String,
        /// Stop after this many steps.
        #[arg(long)]
        count: Option<u64>,
    },
    /// Record a running session to an MCAP file until Ctrl-C (over HTTP).
    Record {
        id: String,
        #[arg(long)]
        out: PathBuf,
        /// Stop after this many steps.
        #[arg(long)]
        steps: Option<u64>,
    },
    /// Run a recording through its law, or another, beside what was recorded.
    Replay {
        file: PathBuf,
        /// Another law (`known_depth`, `adaptive`, `observer`, `fixed_depth`), with its
        /// defaults.
        #[arg(long)]
        law: Option<String>,
        /// A field of the configuration, `key=value` (dotted: `law.gamma=0.5`).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
        /// Draw the recorded and the replayed run into this PNG.
        #[arg(long)]
        plot: Option<PathBuf>,
        /// Replay what comes before the damage of a damaged file.
        #[arg(long)]
        partial: bool,
        /// Find the points again in the recorded frames (a session of tags), with the
        /// detector the configuration and `--set features....` describe, rather than step
        /// on the recorded points.
        #[arg(long)]
        redetect: bool,
        /// A line every this many steps.
        #[arg(long, default_value_t = 25)]
        every: usize,
    },
}

/// A failure and the exit code it maps to.
struct Failure(u8, String);

impl From<ClientError> for Failure {
    fn from(e: ClientError) -> Self {
        let code = match &e {
            ClientError::Timeout(_) | ClientError::Unreachable(_) | ClientError::Protocol(_) => 3,
            ClientError::UnknownSession(_) => 4,
            // Not here: the message says which service serves it.
            ClientError::Rejected {
                code: proto::ErrorCode::ServedElsewhere,
                ..
            } => 4,
            ClientError::Rejected { .. } => 5,
            ClientError::InvalidArgument(_) => 2,
        };
        Failure(code, e.to_string())
    }
}

fn read_file(path: &Path) -> Result<String, Failure> {
    std::fs::read_to_string(path)
        .map_err(|e| Failure(1, format!("cannot read {}: {e}", path.display())))
}

fn parse_config(path: &Path) -> Result<SessionConfig, Failure> {
    let text = read_file(path)?;
    let parsed = if path.extension().is_some_and(|e| e == "json") {
        serde_json::from_str(&text).map_err(|e| e.to_string())
    } else {
        toml::from_str(&text).map_err(|e| e.to_string())
    };
    parsed.map_err(|e| Failure(1, format!("{}: {e}", path.display())))
}

fn parse_setpoint(path: &Path) -> Result<Setpoint, Failure> {
    let text = read_file(path)?;
    serde_json::from_str::<Setpoint>(&text)
        .or_else(|_| serde_json::from_str::<Vec<[f64; 2]>>(&text).map(Setpoint::points))
        .map_err(|e| {
            Failure(
                1,
                format!(
                    "{}: expected {{\"points\": [[u, v], ...]}} or {{\"tags\": [...]}}: {e}",
                    path.display()
                ),
            )
        })
}

fn parse_measurement(path: &Path) -> Result<proto::Measurement, Failure> {
    serde_json::from_str(&read_file(path)?)
        .map_err(|e| Failure(1, format!("{}: not a measurement: {e}", path.display())))
}

fn step_text(r: &StepResult) -> String {
    let (v, w) = (r.twist.linear, r.twist.angular);
    format!(
        "{}: v = ({:.6}, {:.6}, {:.6}) m/s, w = ({:.6}, {:.6}, {:.6}) rad/s, error {} px rms",
        wire_name(&r.status),
        v[0],
        v[1],
        v[2],
        w[0],
        w[1],
        w[2],
        or_dash(r.image_error.map(|e| e.rms_px), 3)
    )
}

/// `v` with `digits` decimals, or "-" when there is none (no point in view).
fn or_dash(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".to_string(), |v| format!("{v:.digits$}"))
}

/// A PNG or JPEG file, told apart by its first bytes.
fn read_goal_image(path: &Path) -> Result<(FrameHeader, Vec<u8>), Failure> {
    let bytes = std::fs::read(path)
        .map_err(|e| Failure(1, format!("cannot read {}: {e}", path.display())))?;
    let encoding = if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        ImageEncoding::Png
    } else if bytes.starts_with(&[0xff, 0xd8]) {
        ImageEncoding::Jpeg
    } else {
        return Err(Failure(
            1,
            format!("{}: not a PNG or JPEG file", path.display()),
        ));
    };
    Ok((FrameHeader::file(0, encoding), bytes))
}

fn setpoint_text(d: &proto::SetpointAccepted) -> String {
    let points: Vec<String> = d
        .points
        .iter()
        .map(|[u, v]| format!("({u:.2}, {v:.2})"))
        .collect();
    format!("set-point of {} set: {}", d.setpoint, points.join(" "))
}

fn print_json<T: serde::Serialize>(value: &T) {
    println!(
        "{}",
        serde_json::to_string_pretty(value).unwrap_or_default()
    );
}

fn depths(d: &[Option<f64>]) -> String {
    d.iter()
        .map(|z| z.map_or("-".to_string(), |z| format!("{z:.3}")))
        .collect::<Vec<_>>()
        .join(" ")
}

/// A status, a liveness, ...: as the wire spells it (`too_few_points`), so that what the
/// command prints is what a program reads.
fn wire_name<T: serde::Serialize>(value: &T) -> String {
    match serde_json::to_value(value) {
        Ok(serde_json::Value::String(s)) => s,
        _ => "?".into(),
    }
}

fn show(info: &SessionInfo) {
    println!("session      {}", info.id);
    println!("law          {}", info.config.law.kind());
    println!("points       {}", info.config.points);
    println!("liveness     {}", wire_name(&info.liveness));
    println!("steps        {} ({} refused)", info.steps, info.rejected);
    println!(
        "set-point    {}",
        if info.setpoint.is_some() {
            "set"
        } else {
            "not set"
        }
    );
    println!("depths (m)   {}", depths(&info.depths));
    if let Some(last) = &info.last {
        view(last);
    }
}

fn view(r: &StepResult) {
    let [vx, vy, vz] = r.twist.linear;
    let [wx, wy, wz] = r.twist.angular;
    println!(
        "seq          {}",
        r.seq.map_or("-".into(), |s| s.to_string())
    );
    println!("status       {}", wire_name(&r.status));
    println!(
        "image error  rms {} px, norm {} px",
        or_dash(r.image_error.map(|e| e.rms_px), 3),
        or_dash(r.image_error.map(|e| e.norm_px), 3)
    );
    println!(
        "V            {} ({})",
        or_dash(r.lyapunov, 3),
        match r.lyapunov_decreased {
            Some(true) => "falling",
            Some(false) => "rising",
            None => "-",
        }
    );
    println!(
        "condition    {}",
        r.condition_number
            .map_or("inf".into(), |c| format!("{c:.1}"))
    );
    println!("v (m/s)      {vx:+.5} {vy:+.5} {vz:+.5}");
    println!("w (rad/s)    {wx:+.5} {wy:+.5} {wz:+.5}");
    println!("depths (m)   {}", depths(&r.depths));
    if let Some(e) = &r.error {
        println!("error        {}: {}", e.code, e.message);
    }
}

async fn run(cli: Cli) -> Result<(), Failure> {
    if let Command::Replay { .. } = &cli.command {
        // In process: no service needed.
        return replay(&cli);
    }
    let client = connect(&cli).await?;
    let outcome = command(&cli, &client).await;
    client.close().await;
    outcome
}

/// The client the door flags ask for: zenoh when given an endpoint, else HTTP(S).
async fn connect(cli: &Cli) -> Result<Client, Failure> {
    Ok(match cli.zenoh_connect.first() {
        Some(endpoint) => {
            let mut options = ZenohOptions::connect(endpoint.clone());
            options.connect.clone_from(&cli.zenoh_connect);
            options.prefix = cli.prefix.clone();
            options.credentials =
                servo_client::Credentials::of(cli.zenoh_user.clone(), cli.zenoh_password.clone());
            Client::zenoh(&options).await?
        }
        None => Client::https(&cli.http, cli.token.clone(), cli.ca.as_deref())?,
    })
}

/// `value` as JSON with `--json`, else the line `text` makes.
fn report<T: serde::Serialize>(cli: &Cli, value: &T, text: impl FnOnce(&T) -> String) {
    if cli.json {
        print_json(value)
    } else {
        println!("{}", text(value))
    }
}

async fn command(cli: &Cli, client: &Client) -> Result<(), Failure> {
    match &cli.command {
        Command::Sessions => sessions(cli, &client.list().await?),
        Command::Show { id } => {
            let info = client.state(id).await?;
            if cli.json {
                print_json(&info)
            } else {
                show(&info)
            }
        }
        Command::Create { file } => {
            let info = client.create(&parse_config(file)?).await?;
            report(cli, &info, |i| format!("created {}", i.id));
        }
        Command::Setpoint { id, file } => {
            let done = client.set_setpoint(id, &parse_setpoint(file)?).await?;
            report(cli, &done, setpoint_text);
        }
        Command::Teach { id, image } => {
            let (header, bytes) = read_goal_image(image)?;
            let done = client.teach(id, &header, &bytes).await?;
            report(cli, &done, setpoint_text);
        }
        Command::Step { id, file, timeout } => {
            let m = parse_measurement(file)?;
            let timeout = Duration::try_from_secs_f64(*timeout)
                .map_err(|_| Failure(2, format!("--timeout {timeout}: seconds, not negative")))?;
            let result = client.step(id, &m, timeout).await?;
            report(cli, &result, step_text);
        }
        Command::Delete { id } => {
            client.delete(id).await?;
            let done = proto::Deleted {
                deleted: id.clone(),
            };
            report(cli, &done, |d| format!("deleted {}", d.deleted));
        }
        Command::Reset { id } => {
            client.reset(id).await?;
            report(cli, &proto::Reset { reset: id.clone() }, |d| {
                format!("reset {}", d.reset)
            });
        }
        Command::History { id, last } => history(cli, &client.history(id, *last).await?),
        Command::Record { id, out, steps } => {
            let done = record::record(client, id, out, *steps).await?;
            let summary = serde_json::json!({
                "session": id, "out": out, "steps": done.steps,
                "messages": done.messages, "dropped": done.dropped,
            });
            report(cli, &summary, |_| {
                format!(
                    "recorded {} steps of {id} to {} ({} messages, {} lost), until {}",
                    done.steps,
                    out.display(),
                    done.messages,
                    done.dropped,
                    done.why
                )
            });
        }
        Command::Replay { .. } => unreachable!("replayed without a client"),
        Command::Watch { id, count } => watch(cli, client, id, *count).await?,
    }
    Ok(())
}

/// `servo sessions`: a line per session.
fn sessions(cli: &Cli, list: &proto::SessionList) {
    if cli.json {
        return print_json(list);
    }
    println!(
        "{:<24} {:<12} {:>6} {:<8} {:>8} {:<14} {:>10}  SERVICE",
        "ID", "LAW", "POINTS", "LIVENESS", "STEPS", "STATUS", "RMS_PX"
    );
    for s in &list.sessions {
        println!(
            "{:<24} {:<12} {:>6} {:<8} {:>8} {:<14} {:>10}  {}",
            s.id,
            s.law,
            s.points,
            wire_name(&s.liveness),
            s.steps,
            s.last_status.map_or("-".into(), |st| wire_name(&st)),
            s.last_rms_px.map_or("-".into(), |r| format!("{r:.3}")),
            s.service.as_deref().unwrap_or("-")
        );
    }
}

/// `servo history`: a line per step.
fn history(cli: &Cli, history: &proto::History) {
    if cli.json {
        return print_json(history);
    }
    println!(
        "{:>8} {:<14} {:>10} {:>12}  depths (m)",
        "SEQ", "STATUS", "RMS_PX", "V"
    );
    for s in &history.steps {
        println!(
            "{:>8} {:<14} {:>10} {:>12}  {}",
            s.seq,
            wire_name(&s.status),
            or_dash(s.rms_px, 3),
            or_dash(s.lyapunov, 3),
            depths(&s.depths)
        );
    }
}

/// `servo watch`: every result as it comes, until Ctrl-C or `count` of them.
async fn watch(cli: &Cli, client: &Client, id: &str, count: Option<u64>) -> Result<(), Failure> {
    client.state(id).await?;
    let mut stream = client.subscribe(id).await?;
    let redraw = !cli.json && std::io::stdout().is_terminal();
    let mut seen = 0u64;
    loop {
        let next = tokio::select! {
            r = stream.next() => r,
            _ = tokio::signal::ctrl_c() => None,
        };
        let Some(result) = next else { break };
        if cli.json {
            println!("{}", serde_json::to_string(&result).unwrap_or_default());
        } else {
            if redraw {
                print!("\x1b[H\x1b[2J");
                println!("watching {id} (Ctrl-C to stop)\n");
            }
            view(&result);
            if !redraw {
                println!();
            }
        }
        seen += 1;
        if count.is_some_and(|c| seen >= c) {
            break;
        }
    }
    Ok(())
}

/// `servo replay`: a recording through its law or another, in process.
fn replay(cli: &Cli) -> Result<(), Failure> {
    let Command::Replay {
        file,
        law,
        sets,
        plot,
        partial,
        redetect,
        every,
    } = &cli.command
    else {
        return Ok(());
    };
    let (partial, every) = (*partial, *every);
    let recording = record::read(file, partial)?;
    let replay = record::replay(&recording, law.as_deref(), sets, *redetect)?;
    if cli.json {
        for s in &replay.steps {
            let line = serde_json::json!({
                "seq": s.seq, "recorded": s.recorded, "replayed": s.replayed,
                "same_twist": s.same_twist(),
            });
            println!("{line}");
        }
    } else {
        record::print(&replay, every);
    }
    if let Some(out) = plot {
        record::plot(&replay, out)?;
    }
    Ok(())
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli).await {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure(code, message)) => {
            eprintln!("servo: {message}");
            ExitCode::from(code)
        }
    }
}
