//! `sim-robot eval`: every law on the same random starts, in process and in lock step.
//!
//! Each start is a random rigid target of 12 points in front of a camera (its depth, size
//! and relief drawn at random) and a start pose displaced from the goal by up to 5 cm and
//! 30 degrees with every point in view. Each start runs under eight conditions: initial
//! depths 0.5x and 1.5x the true ones, pixel noise 0 and 0.5 px, with and without a 56 ms
//! actuation delay (the session told of it, as a user who knows their arm would). The
//! camera flies free (no arm), so a law is judged on itself; the robot reports the twist it
//! really moved with, as `sim-robot` does.
//!
//! Every law is built from a session configuration through the service's own code
//! (`servo_law::proto_conversion::law_and_state`), at the session defaults but for the law and its
//! initial depths. A run succeeds when the true (noise-free) RMS image error falls below
//! 0.5 px within 20 s without losing a point.

use std::path::Path;

use nalgebra::{Rotation3, Unit, Vector3};
use plotters::prelude::*;
use proto::{
    AdaptiveConfig, AdaptiveGainConfig, InteractionAt, LawConfig, ObserverLawConfig, SessionConfig,
};
use servo_law::proto_conversion::{Estimator, law_and_state};
use servo_law::{CameraTwist, Observation, ServoLaw, ServoState};

use crate::noise::Gaussian;

/// Focal length and image of the evaluation's camera (pixels).
const F: f64 = 800.0;
const WIDTH: f64 = 640.0;
const HEIGHT: f64 = 480.0;
/// Points must stay this far inside the image to count as seen.
const MARGIN: f64 = 5.0;
const PERIOD: f64 = 0.08;
/// 20 s of simulated time.
const STEPS: usize = 250;
const TOLERANCE: f64 = 0.5;
const POINTS: usize = 12;
const DELAY: f64 = 0.056;

/// Starts of `sim-robot eval --quick`, the size the tests run.
pub const QUICK_STARTS: usize = 12;

/// The laws compared, as a session names them; `+gain` with [`ADAPTIVE_GAIN`] in place
/// of the fixed gain.
pub const LAWS: [&str; 8] = [
    "known_depth",
    "fixed_current",
    "fixed_desired",
    "fixed_mean",
    "adaptive",
    "observer",
    "known_depth+gain",
    "observer+gain",
];

/// The adaptive gain of the `+gain` rows: far from the goal the session's default gain
/// (0.1), at the goal five times it, the excess halved every 10 px of RMS error. Not tuned
/// to these starts: the two ends are the default and a gain still well inside (0, 2).
pub const ADAPTIVE_GAIN: AdaptiveGainConfig = AdaptiveGainConfig {
    at_zero: 0.5,
    at_infinity: 0.1,
    slope_at_zero: 0.4 * std::f64::consts::LN_2 / 10.0,
};

/// One start: the target in the goal camera's frame and the start pose.
#[derive(Debug, Clone)]
pub struct Start {
    /// The points in the goal camera frame, m.
    target: Vec<Vector3<f64>>,
    /// The start camera in the goal camera frame: a point `X` of the goal frame is at
    /// `rotation^T (X - translation)` in the start camera's frame.
    rotation: Rotation3<f64>,
    translation: Vector3<f64>,
}

/// The conditions a start is run under.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Condition {
    pub depth_factor: f64,
    pub noise: f64,
    pub delay: f64,
}

/// The eight conditions of every start.
pub fn conditions() -> Vec<Condition> {
    let mut all = Vec::new();
    for depth_factor in [0.5, 1.5] {
        for noise in [0.0, 0.5] {
            for delay in [0.0, DELAY] {
                all.push(Condition {
                    depth_factor,
                    noise,
                    delay,
                });
            }
        }
    }
    all
}

/// What one run of one law did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunResult {
    pub converged: bool,
    /// The first step with the true RMS error below the tolerance.
    pub steps: Option<usize>,
    /// Mean of `|z_est - z| / z` over the points at the end, per cent.
    pub depth_error: f64,
    /// The two-view triangulation limit for this run, per cent (mean over the points).
    pub depth_bound: f64,
    /// How far the camera moved across the rays, m.
    pub across: f64,
    pub lost_point: bool,
}

fn in_view(p: &Vector3<f64>) -> bool {
    if p.z <= 0.05 {
        return false;
    }
    let (u, v) = (F * p.x / p.z + WIDTH / 2.0, F * p.y / p.z + HEIGHT / 2.0);
    (MARGIN..WIDTH - MARGIN).contains(&u) && (MARGIN..HEIGHT - MARGIN).contains(&v)
}

fn pixel(p: &Vector3<f64>) -> [f64; 2] {
    [F * p.x / p.z + WIDTH / 2.0, F * p.y / p.z + HEIGHT / 2.0]
}

/// A random start, every point in view at the goal and at the start.
pub fn start(rng: &mut Gaussian) -> Start {
    loop {
        let depth = 0.15 + 0.45 * rng.uniform();
        let half = depth * (0.08 + 0.12 * rng.uniform());
        let relief = depth * 0.25 * rng.uniform();
        let target: Vec<Vector3<f64>> = (0..POINTS)
            .map(|i| {
                let (row, col) = ((i / 4) as f64, (i % 4) as f64);
                Vector3::new(
                    half * (col / 1.5 - 1.0) + 0.1 * half * (rng.uniform() - 0.5),
                    half * 0.75 * (row - 1.0) + 0.1 * half * (rng.uniform() - 0.5),
                    depth + relief * (rng.uniform() - 0.5),
                )
            })
            .collect();
        let axis = Unit::new_normalize(Vector3::new(
            rng.uniform() - 0.5,
            rng.uniform() - 0.5,
            rng.uniform() - 0.5,
        ));
        let angle = 30f64.to_radians() * rng.uniform();
        let direction = Vector3::new(
            rng.uniform() - 0.5,
            rng.uniform() - 0.5,
            rng.uniform() - 0.5,
        )
        .normalize();
        let s = Start {
            rotation: Rotation3::from_axis_angle(&axis, angle),
            translation: direction * 0.05 * rng.uniform(),
            target,
        };
        if s.target.iter().all(in_view) && s.at_start().iter().all(in_view) {
            return s;
        }
    }
}

impl Start {
    fn at_start(&self) -> Vec<Vector3<f64>> {
        self.target
            .iter()
            .map(|x| self.rotation.inverse() * (x - self.translation))
            .collect()
    }

    /// The camera's displacement from start to goal across the ray to the target's centre.
    fn across_rays(&self) -> f64 {
        let centre = self.target.iter().sum::<Vector3<f64>>() / self.target.len() as f64;
        let ray = centre.normalize();
        let d = self.translation;
        (d - ray * d.dot(&ray)).norm()
    }
}

/// The session's law for `law` (a name of [`LAWS`]) from `initial` depths.
pub(crate) fn law_config(law: &str, initial: &[f64]) -> LawConfig {
    let mean = initial.iter().sum::<f64>() / initial.len() as f64;
    let fixed = |at| LawConfig::FixedDepth { depth: mean, at };
    match law.trim_end_matches("+gain") {
        "known_depth" => LawConfig::KnownDepth,
        "fixed_current" => fixed(InteractionAt::Current),
        "fixed_desired" => fixed(InteractionAt::Desired),
        "fixed_mean" => fixed(InteractionAt::Mean),
        "adaptive" => LawConfig::Adaptive(AdaptiveConfig {
            initial_depths: Some(initial.to_vec()),
            ..AdaptiveConfig::default()
        }),
        _ => LawConfig::Observer(ObserverLawConfig {
            initial_depths: Some(initial.to_vec()),
            ..ObserverLawConfig::default()
        }),
    }
}

/// Moves the camera-frame points by a constant twist for `dt`.
fn fly(points: &mut [Vector3<f64>], twist: &CameraTwist, dt: f64) {
    if dt <= 0.0 {
        return;
    }
    let (r, t) = twist.motion_over(dt);
    for x in points {
        *x = r * *x - t;
    }
}

/// Runs `law` from `start` under `condition`, the noise drawn from `seed`.
pub fn run(law: &str, start: &Start, condition: Condition, seed: u64) -> RunResult {
    let mut points = start.at_start();
    let initial: Vec<f64> = points
        .iter()
        .map(|x| x.z * condition.depth_factor)
        .collect();
    let setpoint: Vec<[f64; 2]> = start.target.iter().map(pixel).collect();
    let mut config = SessionConfig::new(
        proto::Camera::pinhole(F, F, WIDTH / 2.0, HEIGHT / 2.0),
        POINTS,
    );
    config.law = law_config(law, &initial);
    config.adaptive_gain = law.ends_with("+gain").then_some(ADAPTIVE_GAIN);
    config.actuation_delay = condition.delay;
    config.setpoint = Some(setpoint.clone());
    let (servo, mut state): (ServoLaw, ServoState<Estimator>) =
        law_and_state(&config).expect("the evaluation's configurations are valid");
    let mut noise = Gaussian::new(seed, condition.noise);
    let mut applied = CameraTwist::ZERO;
    let mut measured = CameraTwist::ZERO;
    let mut steps = None;
    let mut lost_point = false;
    let mut seen = vec![None; POINTS];
    let mut depths = vec![None; POINTS];
    for k in 0..STEPS {
        if !points.iter().all(in_view) {
            lost_point = true;
            break;
        }
        let mut true_sq = 0.0;
        for (i, x) in points.iter().enumerate() {
            let p = pixel(x);
            true_sq += (p[0] - setpoint[i][0]).powi(2) + (p[1] - setpoint[i][1]).powi(2);
            seen[i] = Some([p[0] + noise.sample(), p[1] + noise.sample()]);
            depths[i] = Some(x.z);
        }
        if steps.is_none() && (true_sq / POINTS as f64).sqrt() < TOLERANCE {
            steps = Some(k);
        }
        let observation = Observation {
            sequence: k as u64,
            points: &seen,
            depths: Some(&depths),
            velocity: Some(measured),
        };
        let next = match servo.step(&mut state, &observation) {
            Ok(out) => out.twist,
            Err(_) => CameraTwist::ZERO,
        };
        // The arm keeps the old twist for the delay, then takes the new one; it reports
        // the mean twist of the period, which is what moved it.
        let d = condition.delay.min(PERIOD);
        fly(&mut points, &applied, d);
        fly(&mut points, &next, PERIOD - d);
        let a = d / PERIOD;
        measured = CameraTwist {
            linear: applied.linear * a + next.linear * (1.0 - a),
            angular: applied.angular * a + next.angular * (1.0 - a),
        };
        applied = next;
    }
    let thetas = state.inverse_depths();
    let depth_error = 100.0
        * points
            .iter()
            .zip(thetas)
            .map(|(x, t)| {
                if *t > 0.0 {
                    (1.0 / t - x.z).abs() / x.z
                } else {
                    0.0
                }
            })
            .sum::<f64>()
        / POINTS as f64;
    let across = start.across_rays();
    let depth_bound = 100.0
        * points
            .iter()
            .map(|x| std::f64::consts::SQRT_2 * 0.5 * x.z / (F * across.max(1e-9)))
            .sum::<f64>()
        / POINTS as f64;
    RunResult {
        converged: steps.is_some() && !lost_point,
        steps: steps.filter(|_| !lost_point),
        depth_error,
        depth_bound,
        across,
        lost_point,
    }
}

/// Per law, the results of every run, in the order of the starts and conditions.
#[derive(Debug, Clone)]
pub struct Evaluation {
    pub starts: usize,
    pub results: Vec<(String, Vec<(Condition, RunResult)>)>,
}

/// Runs every law on `starts` starts from `seed`, over `threads` threads; `progress` is
/// called with the fraction done.
pub fn evaluate(
    starts: usize,
    seed: u64,
    threads: usize,
    progress: &(dyn Fn(f64) + Sync),
) -> Evaluation {
    let mut rng = Gaussian::new(seed, 1.0);
    let all: Vec<Start> = (0..starts).map(|_| start(&mut rng)).collect();
    let conditions = conditions();
    let jobs: Vec<(usize, usize)> = (0..starts)
        .flat_map(|s| (0..conditions.len()).map(move |c| (s, c)))
        .collect();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let threads = threads.max(1);
    let chunks: Vec<Vec<(usize, usize, Vec<RunResult>)>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let (jobs, all, conditions, done) = (&jobs, &all, &conditions, &done);
                scope.spawn(move || {
                    jobs.iter()
                        .skip(t)
                        .step_by(threads)
                        .map(|&(s, c)| {
                            let runs = LAWS
                                .iter()
                                .map(|law| {
                                    run(law, &all[s], conditions[c], seed ^ ((s * 8 + c) as u64))
                                })
                                .collect();
                            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                            if n % (jobs.len() / 100).max(1) == 0 {
                                progress(n as f64 / jobs.len() as f64);
                            }
                            (s, c, runs)
                        })
                        .collect()
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("an evaluation thread panicked"))
            .collect()
    });
    let mut flat: Vec<(usize, usize, Vec<RunResult>)> = chunks.into_iter().flatten().collect();
    flat.sort_by_key(|(s, c, _)| (*s, *c));
    let results = LAWS
        .iter()
        .enumerate()
        .map(|(l, law)| {
            (
                law.to_string(),
                flat.iter()
                    .map(|(_, c, runs)| (conditions[*c], runs[l]))
                    .collect(),
            )
        })
        .collect();
    Evaluation { starts, results }
}

/// One law's figures.
#[derive(Debug, Clone, PartialEq)]
pub struct LawSummary {
    pub law: String,
    pub runs: usize,
    pub success_rate: f64,
    /// Runs that lost a point from view (the others that failed ran out of time).
    pub lost_point: usize,
    pub median_steps: Option<f64>,
    pub p90_steps: Option<f64>,
    /// Median final depth error over every run, per cent.
    pub median_depth_error: f64,
    /// With 0.5 px noise, over the runs that moved at least 2 cm across the rays: the
    /// median final depth error and the median two-view limit, per cent.
    pub noisy_depth_error: Option<f64>,
    /// How many runs those two figures are over.
    pub noisy_runs: usize,
    pub noisy_depth_bound: Option<f64>,
}

fn quantile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    Some(sorted[i])
}

fn sorted(mut v: Vec<f64>) -> Vec<f64> {
    v.sort_by(f64::total_cmp);
    v
}

impl Evaluation {
    pub fn summaries(&self) -> Vec<LawSummary> {
        self.results
            .iter()
            .map(|(law, runs)| {
                let steps = sorted(
                    runs.iter()
                        .filter_map(|(_, r)| r.steps.map(|s| s as f64))
                        .collect(),
                );
                let depth = sorted(runs.iter().map(|(_, r)| r.depth_error).collect());
                let noisy: Vec<&RunResult> = runs
                    .iter()
                    .filter(|(c, r)| c.noise > 0.0 && r.across >= 0.02)
                    .map(|(_, r)| r)
                    .collect();
                LawSummary {
                    law: law.clone(),
                    runs: runs.len(),
                    success_rate: runs.iter().filter(|(_, r)| r.converged).count() as f64
                        / runs.len().max(1) as f64,
                    lost_point: runs.iter().filter(|(_, r)| r.lost_point).count(),
                    median_steps: quantile(&steps, 0.5),
                    p90_steps: quantile(&steps, 0.9),
                    median_depth_error: quantile(&depth, 0.5).unwrap_or(f64::NAN),
                    noisy_runs: noisy.len(),
                    noisy_depth_error: quantile(
                        &sorted(noisy.iter().map(|r| r.depth_error).collect()),
                        0.5,
                    ),
                    noisy_depth_bound: quantile(
                        &sorted(noisy.iter().map(|r| r.depth_bound).collect()),
                        0.5,
                    ),
                }
            })
            .collect()
    }

    /// The table in Markdown, as docs/control-law.md shows it.
    pub fn table(&self) -> String {
        let f = |v: Option<f64>, d: usize, unit: &str| {
            v.map_or("-".to_string(), |v| format!("{v:.d$}{unit}"))
        };
        let mut out = String::from(
            "| law | success | lost a point | median steps | 90th pct steps | median depth error | depth error, 0.5 px, >= 2 cm across | two-view limit |\n| --- | --- | --- | --- | --- | --- | --- | --- |\n",
        );
        for s in self.summaries() {
            out.push_str(&format!(
                "| {} | {:.1} % | {} | {} | {} | {:.1} % | {} | {} |\n",
                s.law,
                100.0 * s.success_rate,
                s.lost_point,
                f(s.median_steps, 0, ""),
                f(s.p90_steps, 0, ""),
                s.median_depth_error,
                f(s.noisy_depth_error, 2, " %"),
                f(s.noisy_depth_bound, 2, " %"),
            ));
        }
        out
    }

    /// The picture: the distribution of steps to converge per law (cumulative), and the
    /// median final depth error per law.
    pub fn plot(&self, path: &Path) -> Result<(), String> {
        servo_record::plot::register_font();
        let root = BitMapBackend::new(path, (1200, 520)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let (left, right) = root.split_horizontally(700);
        let total = self.results.first().map_or(1, |(_, r)| r.len()).max(1) as f64;
        let mut chart = ChartBuilder::on(&left)
            .caption(
                "Converged within k steps (share of runs)",
                ("sans-serif", 18),
            )
            .margin(10)
            .x_label_area_size(32)
            .y_label_area_size(48)
            .build_cartesian_2d(0.0..STEPS as f64, 0.0..1.0)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("steps (80 ms)")
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(|e| e.to_string())?;
        for (i, (law, runs)) in self.results.iter().enumerate() {
            let steps = sorted(
                runs.iter()
                    .filter_map(|(_, r)| r.steps.map(|s| s as f64))
                    .collect(),
            );
            let colour = Palette99::pick(i).to_rgba();
            let curve: Vec<(f64, f64)> = steps
                .iter()
                .enumerate()
                .map(|(k, s)| (*s, (k + 1) as f64 / total))
                .collect();
            chart
                .draw_series(LineSeries::new(curve, colour.stroke_width(2)))
                .map_err(|e| e.to_string())?
                .label(law.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], colour));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::LowerRight)
            .label_font(("sans-serif", 12))
            .draw()
            .map_err(|e| e.to_string())?;
        let summaries = self.summaries();
        let top = summaries
            .iter()
            .map(|s| s.median_depth_error)
            .fold(1.0f64, f64::max)
            * 1.15;
        let mut bars = ChartBuilder::on(&right)
            .caption("Median final depth error (%)", ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(32)
            .y_label_area_size(48)
            .build_cartesian_2d((0..summaries.len()).into_segmented(), 0.0..top)
            .map_err(|e| e.to_string())?;
        bars.configure_mesh()
            .x_label_formatter(&|x| match x {
                SegmentValue::CenterOf(i) => summaries.get(*i).map_or(String::new(), |s| {
                    s.law
                        .replace("fixed_", "f-")
                        .replace("known_depth", "known")
                }),
                _ => String::new(),
            })
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(|e| e.to_string())?;
        bars.draw_series(summaries.iter().enumerate().map(|(i, s)| {
            let colour = Palette99::pick(i).to_rgba();
            Rectangle::new(
                [
                    (SegmentValue::Exact(i), 0.0),
                    (SegmentValue::Exact(i + 1), s.median_depth_error),
                ],
                colour.filled(),
            )
        }))
        .map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())
    }
}
