//! `servo record` (a running session's live events to an MCAP file) and `servo replay` (a
//! recording through a law, beside what was recorded).

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use plotters::prelude::*;
use proto::{SessionInfo, Setpoint, StepEvent};
use servo_client::Client;
use servo_law::replay::{self, Replay};
use servo_record::Writer;
use servo_record::plot::{Series, panel, register_font};

use crate::Failure;

fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

fn local(what: &str, path: &Path, e: impl std::fmt::Display) -> Failure {
    Failure(1, format!("{what} {}: {e}", path.display()))
}

fn data<T: serde::de::DeserializeOwned>(name: &str, data: &str) -> Result<T, Failure> {
    serde_json::from_str(data).map_err(|e| Failure(3, format!("a `{name}` event: {e}")))
}

/// How a recording from the command line ended.
pub struct Recorded {
    pub steps: u64,
    pub messages: u64,
    pub dropped: u64,
    pub why: &'static str,
}

/// Records session `id` into `out` until Ctrl-C, the session's end, or `steps` steps.
pub async fn record(
    client: &Client,
    id: &str,
    out: &Path,
    steps: Option<u64>,
) -> Result<Recorded, Failure> {
    let mut events = client.events(id).await?;
    let first = events
        .next()
        .await?
        .ok_or_else(|| Failure(3, "the stream ended before it began".into()))?;
    let info: SessionInfo = data(&first.name, &first.data)?;
    let file = File::create(out).map_err(|e| local("cannot create", out, e))?;
    let write_failed = |e: servo_record::WriteError| local("cannot write", out, e);
    let mut writer =
        Writer::new(BufWriter::new(file), &info.config, now_ns()).map_err(write_failed)?;
    if info.steps > 0 {
        // The service's exact estimates are not on the wire; the depths it shows are.
        let inverse: Vec<f64> = info
            .depths
            .iter()
            .map(|d| d.map_or(0.0, |z| 1.0 / z))
            .collect();
        writer
            .estimates(now_ns(), &inverse, info.steps)
            .map_err(write_failed)?;
    }
    let (mut seen, mut dropped) = (0u64, 0u64);
    let why = loop {
        if steps.is_some_and(|n| seen >= n) {
            break "the steps asked for";
        }
        let next = tokio::select! {
            next = events.next() => next?,
            _ = tokio::signal::ctrl_c() => break "Ctrl-C",
        };
        let Some(event) = next else {
            break "the stream ended";
        };
        match event.name.as_str() {
            "step" => {
                writer
                    .step(&data::<StepEvent>("step", &event.data)?)
                    .map_err(write_failed)?;
                seen += 1;
            }
            "setpoint" => {
                let s: Setpoint = data("setpoint", &event.data)?;
                writer.setpoint(now_ns(), &s.points).map_err(write_failed)?;
            }
            "reset" => writer.reset(now_ns()).map_err(write_failed)?,
            "lagged" => {
                let l: proto::Lagged = data("lagged", &event.data)?;
                dropped += l.skipped;
                writer.dropped(now_ns(), l.skipped).map_err(write_failed)?;
            }
            "configured" => break "the session was reconfigured",
            "deleted" => break "the session was deleted",
            _ => {}
        }
    };
    let messages = writer.messages();
    writer.finish().map_err(write_failed)?;
    Ok(Recorded {
        steps: seen,
        messages,
        dropped,
        why,
    })
}

/// Reads `file`, or as much of it as can be read when `partial`.
pub fn read(file: &Path, partial: bool) -> Result<servo_record::Recording, Failure> {
    let bytes = std::fs::read(file).map_err(|e| local("cannot read", file, e))?;
    match servo_record::read(&bytes) {
        Ok(recording) => Ok(recording),
        Err(damaged) => match damaged.before {
            Some(before) if partial => {
                eprintln!(
                    "servo: {} is damaged at {}; replaying the {} messages before",
                    file.display(),
                    damaged.error,
                    before.entries.len()
                );
                Ok(*before)
            }
            Some(_) => Err(Failure(
                1,
                format!(
                    "{} is damaged at {} (--partial replays what comes before)",
                    file.display(),
                    damaged.error
                ),
            )),
            None => Err(Failure(1, format!("{}: {}", file.display(), damaged.error))),
        },
    }
}

/// Runs a recording through its law, or another.
pub fn replay(
    recording: &servo_record::Recording,
    law: Option<&str>,
    sets: &[String],
    redetect: bool,
) -> Result<Replay, Failure> {
    let refused = |e: servo_law::LawError| Failure(2, e.to_string());
    let config = replay::with_overrides(&recording.config, law, sets).map_err(refused)?;
    if !redetect {
        return replay::replay(recording, &config).map_err(refused);
    }
    // The points found again in the recorded frames, by the detector the configuration
    // (overrides included) describes.
    let Some(proto::Features::Apriltag(features)) = &config.features else {
        return Err(Failure(
            2,
            "--redetect: the session has no `features`: its points did not come from frames".into(),
        ));
    };
    let vision = servo_vision::session::SessionVision::new(features, &config)
        .map_err(|e| Failure(2, format!("--redetect: features: {e}")))?;
    let mut measure = |header: &proto::frame::FrameHeader, image: &[u8]| {
        vision
            .measure(header, image)
            .map(|seen| seen.measurement)
            .map_err(|e| e.to_string())
    };
    replay::replay_with(recording, &config, Some(&mut measure)).map_err(refused)
}

/// The replay beside the recording, as text: a line per `every` steps and a summary.
pub fn print(replay: &Replay, every: usize) {
    let same = replay.steps.iter().filter(|s| s.same_twist()).count();
    let recorded = replay.steps.iter().filter(|s| s.recorded.is_some()).count();
    println!(
        "{:>8} {:>12} {:>12} {:>14} {:>14}",
        "SEQ", "RMS_REC", "RMS_REPLAY", "|V|_REC", "|V|_REPLAY"
    );
    let norm = |t: &proto::Twist| t.linear.iter().map(|x| x * x).sum::<f64>().sqrt();
    // "-" where there is no result, or no point was in view.
    let rms = |r: Option<&proto::StepResult>| {
        r.and_then(|r| r.image_error)
            .map_or("-".to_string(), |e| format!("{:.3}", e.rms_px))
    };
    for (k, s) in replay.steps.iter().enumerate() {
        if k % every.max(1) != 0 && k + 1 != replay.steps.len() {
            continue;
        }
        let rec = s.recorded.as_ref();
        println!(
            "{:>8} {:>12} {:>12} {:>14} {:>14.6}",
            s.seq,
            rms(rec),
            rms(Some(&s.replayed)),
            rec.map_or("-".into(), |r| format!("{:.6}", norm(&r.twist))),
            norm(&s.replayed.twist),
        );
    }
    println!(
        "\n{} steps replayed with law {}; {same} of {recorded} recorded twists reproduced bit for bit",
        replay.steps.len(),
        replay.config.law.kind()
    );
    if replay.joined_after > 0 {
        println!(
            "the recording joined the session after {} steps: its first steps may differ",
            replay.joined_after
        );
    }
    if replay.dropped > 0 {
        println!("the recording lost {} events", replay.dropped);
    }
}

/// The recorded and the replayed run side by side: image error, depths, twist.
pub fn plot(replay: &Replay, out: &Path) -> Result<(), Failure> {
    register_font();
    let t0 = replay.steps.first().map_or(0, |s| s.log_time);
    let t = |s: &replay::ReplayedStep| (s.log_time - t0) as f64 * 1e-9;
    type Line = Vec<(f64, f64)>;
    let series = |f: &dyn Fn(&proto::StepResult) -> f64| -> (Line, Line) {
        let rec = replay
            .steps
            .iter()
            .filter_map(|s| s.recorded.as_ref().map(|r| (t(s), f(r))))
            .collect();
        let rep = replay
            .steps
            .iter()
            .map(|s| (t(s), f(&s.replayed)))
            .collect();
        (rec, rep)
    };
    let pair = |name: &str, f: &dyn Fn(&proto::StepResult) -> f64| -> Series {
        let (rec, rep) = series(f);
        vec![
            (format!("{name} recorded"), rec, false),
            (format!("{name} replayed (dashed)"), rep, true),
        ]
    };
    // No point in view: no error, a gap in the line.
    let error = pair("rms", &|r| {
        r.image_error
            .map_or(f64::NAN, |e| e.rms_px.max(1e-6).log10())
    });
    // A few points' depths: two lines each, more would hide one another.
    let n = replay.config.points.min(4);
    let mut depths: Series = Vec::new();
    for i in 0..n {
        let (rec, rep) = series(&|r| r.depths.get(i).copied().flatten().unwrap_or(f64::NAN));
        let label = |s: &str| if i == 0 { s.to_string() } else { String::new() };
        depths.push((label("recorded"), rec, false));
        depths.push((label("replayed (dashed)"), rep, true));
    }
    let mut twist: Series = Vec::new();
    for k in 0..3 {
        let name = ["vx", "vy", "vz"][k];
        twist.extend(pair(name, &|r| r.twist.linear[k] * 1e3));
    }
    let drawn = (|| {
        let root = BitMapBackend::new(out, (1200, 1000)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let root = root
            .titled(
                &format!("recorded and replayed ({})", replay.config.law.kind()),
                ("sans-serif", 22),
            )
            .map_err(|e| e.to_string())?;
        let areas = root.split_evenly((3, 1));
        panel(&areas[0], "image error", "log10 px", &error)?;
        panel(
            &areas[1],
            &format!("depths of the first {n} points"),
            "m",
            &depths,
        )?;
        panel(&areas[2], "camera velocity", "mm/s", &twist)?;
        root.present().map_err(|e| e.to_string())
    })();
    drawn.map_err(|e| local("cannot draw", out, e))
}
