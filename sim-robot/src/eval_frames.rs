//! `sim-robot eval --camera images`: the closed loop through camera frames against the same
//! loop on exact points, on the same random starts, in process and in lock step.
//!
//! Each start is one to three AprilTags (36h11, random ids, sizes, tilts and turns) in front
//! of the camera at the goal, and a start pose displaced by up to 5 cm and 30 degrees with
//! every tag whole in view and at least 40 px across at both ends. Each start runs under
//! four conditions (initial depths 0.5x and 1.5x the true ones, with and without a 56 ms
//! actuation delay) for the observer and the known-depth law, three times: once on the
//! tags' exact corners, once on the corners the detector finds in the frames the synthetic
//! camera renders (640 x 480, one grey level of noise), through the service's own code
//! (`servo_vision`'s detector and `TagSet`, the law from `law_and_state`), and once more on
//! the frames with the depth estimates seeded from the tags' poses in the first frame, as a
//! session with `seed_depths` starts (a cold start is where the condition puts it).
//!
//! A run succeeds when the true RMS image error falls below 0.5 px within 20 s with every
//! tag in view; it stops 2 s after that, so that the final depth error is the one the law
//! holds once there.

use nalgebra::{Rotation3, Unit, Vector3};
use proto::SessionConfig;
use servo_law::proto_conversion::law_and_state;
use servo_law::{CameraTwist, Distortion, Intrinsics, Observation};
use servo_vision::render::{Camera, PlacedTag, Renderer, Scene};
use servo_vision::tags::{TagSet, TagSpec};
use servo_vision::{Detector, DetectorConfig, FamilyKind};

use crate::eval::law_config;
use crate::noise::Gaussian;

const F: f64 = 800.0;
const WIDTH: usize = 640;
const HEIGHT: usize = 480;
/// Corners must stay this far inside the image to count as seen.
const MARGIN: f64 = 10.0;
/// Fewest pixels a tag's side may be at the goal and at the start.
const MIN_SIDE: f64 = 40.0;
const PERIOD: f64 = 0.08;
const STEPS: usize = 250;
/// Steps run on after converging.
const AFTER: usize = 25;
const TOLERANCE: f64 = 0.5;
const DELAY: f64 = 0.056;
/// Grey-level noise of the rendered frames.
const GREY_NOISE: f64 = 1.0;
/// The least corner noise a tag's pose fit assumes, px: the observer's default.
const PIXEL_NOISE: f64 = 0.5;

/// Starts of `--quick`, the size the tests run.
pub const QUICK_STARTS: usize = 3;

/// The laws compared.
pub const LAWS: [&str; 2] = ["observer", "known_depth"];

/// What the camera gives the law.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// The tags' corners, exactly.
    Points,
    /// The corners the detector finds in rendered frames.
    Frames,
    /// The same, each point's depth estimate started from its tag's pose in the first
    /// frame, as a session with `seed_depths` does.
    SeededFrames,
}

/// One start: the tags in the goal camera's frame and the start pose.
#[derive(Debug, Clone)]
pub struct Start {
    tags: Vec<PlacedTag>,
    /// The start camera in the goal camera's frame: a point `X` of the goal frame is at
    /// `rotation^T (X - translation)` in the start camera's.
    rotation: Rotation3<f64>,
    translation: Vector3<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Condition {
    pub depth_factor: f64,
    pub delay: f64,
}

/// The four conditions of every start.
pub fn conditions() -> Vec<Condition> {
    let mut all = Vec::new();
    for depth_factor in [0.5, 1.5] {
        for delay in [0.0, DELAY] {
            all.push(Condition {
                depth_factor,
                delay,
            });
        }
    }
    all
}

/// What one run did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunResult {
    pub converged: bool,
    pub steps: Option<usize>,
    /// Mean of `|z_est - z| / z` over the points at the end, per cent.
    pub depth_error: f64,
    /// The same after the first step: where the estimates started.
    pub first_depth_error: f64,
    /// Over the frames, the median of the detected corners' distance to the true ones, px
    /// (0 on exact points).
    pub median_corner_error: f64,
    /// Frames in which a configured tag was not found.
    pub missed_frames: usize,
}

fn camera() -> Camera {
    Camera {
        intrinsics: Intrinsics::new(
            F,
            F,
            (WIDTH as f64 - 1.0) / 2.0,
            (HEIGHT as f64 - 1.0) / 2.0,
        )
        .expect("the evaluation's camera is valid"),
        distortion: Default::default(),
        width: WIDTH,
        height: HEIGHT,
    }
}

fn pixel(k: &Intrinsics, p: &nalgebra::Point3<f64>) -> Option<[f64; 2]> {
    k.project([p.x, p.y, p.z])
}

/// Whether every tag is whole in view, in front, and big enough.
fn all_in_view(k: &Intrinsics, tags: &[PlacedTag]) -> bool {
    tags.iter().all(|t| {
        let corners: Option<Vec<[f64; 2]>> = t
            .corners()
            .iter()
            .map(|c| (c.z > 0.05).then(|| pixel(k, c)).flatten())
            .collect();
        let Some(c) = corners else { return false };
        let inside = c.iter().all(|p| {
            (MARGIN..WIDTH as f64 - 1.0 - MARGIN).contains(&p[0])
                && (MARGIN..HEIGHT as f64 - 1.0 - MARGIN).contains(&p[1])
        });
        let side = (0..4)
            .map(|i| {
                let (a, b) = (c[i], c[(i + 1) % 4]);
                (a[0] - b[0]).hypot(a[1] - b[1])
            })
            .fold(f64::INFINITY, f64::min);
        inside && side >= MIN_SIDE
    })
}

/// A random start.
pub fn start(rng: &mut Gaussian) -> Start {
    let k = camera().intrinsics;
    loop {
        let count = 1 + (rng.uniform() * 3.0) as usize;
        let depth = 0.25 + 0.35 * rng.uniform();
        let mut tags: Vec<PlacedTag> = Vec::with_capacity(count);
        let mut ids: Vec<u32> = Vec::with_capacity(count);
        for _ in 0..count {
            let size = 0.04 + 0.04 * rng.uniform();
            let at = Vector3::new(
                depth * 0.24 * (rng.uniform() - 0.5),
                depth * 0.16 * (rng.uniform() - 0.5),
                depth * (1.0 + 0.2 * (rng.uniform() - 0.5)),
            );
            let clear = tags
                .iter()
                .all(|t| (t.translation - at).xy().norm() > 0.8 * (t.size + size));
            let id = (rng.uniform() * 587.0) as u32 % 587;
            if !clear || ids.contains(&id) {
                continue;
            }
            ids.push(id);
            tags.push(PlacedTag {
                id,
                size,
                rotation: *Rotation3::from_euler_angles(
                    0.6 * (rng.uniform() - 0.5),
                    0.6 * (rng.uniform() - 0.5),
                    std::f64::consts::TAU * rng.uniform(),
                )
                .matrix(),
                translation: at,
            });
        }
        let axis = Unit::new_normalize(Vector3::new(
            rng.uniform() - 0.5,
            rng.uniform() - 0.5,
            rng.uniform() - 0.5,
        ));
        let direction = Vector3::new(
            rng.uniform() - 0.5,
            rng.uniform() - 0.5,
            rng.uniform() - 0.5,
        )
        .normalize();
        let s = Start {
            tags,
            rotation: Rotation3::from_axis_angle(&axis, 30f64.to_radians() * rng.uniform()),
            translation: direction * 0.05 * rng.uniform(),
        };
        if all_in_view(&k, &s.tags) && all_in_view(&k, &s.at_start()) {
            return s;
        }
    }
}

impl Start {
    fn at_start(&self) -> Vec<PlacedTag> {
        let back = self.rotation.inverse();
        self.tags
            .iter()
            .map(|t| PlacedTag {
                rotation: back.matrix() * t.rotation,
                translation: back * (t.translation - self.translation),
                ..t.clone()
            })
            .collect()
    }

    /// How many tags it has.
    pub fn tag_count(&self) -> usize {
        self.tags.len()
    }
}

/// Moves the camera by a constant twist for `dt`: the tags, in its frame, the other way.
fn fly(tags: &mut [PlacedTag], twist: &CameraTwist, dt: f64) {
    if dt <= 0.0 {
        return;
    }
    let (r, t) = twist.motion_over(dt);
    for tag in tags {
        tag.rotation = r * tag.rotation;
        tag.translation = r * tag.translation - t;
    }
}

/// Runs `law` from `start` under `condition`, its points from `source`; frame noise from
/// `seed`.
pub fn run(law: &str, start: &Start, condition: Condition, source: Source, seed: u64) -> RunResult {
    let cam = camera();
    let k = cam.intrinsics;
    let renderer = Renderer::new(cam, FamilyKind::Tag36h11);
    let detector = Detector::new(FamilyKind::Tag36h11, DetectorConfig::default());
    let set = TagSet {
        tags: start
            .tags
            .iter()
            .map(|t| TagSpec {
                id: t.id,
                size: t.size,
            })
            .collect(),
        centres: false,
    };
    let corners_of = |tags: &[PlacedTag]| -> Vec<nalgebra::Point3<f64>> {
        tags.iter().flat_map(|t| t.corners()).collect()
    };
    let setpoint: Vec<[f64; 2]> = corners_of(&start.tags)
        .iter()
        .map(|c| pixel(&k, c).unwrap_or_default())
        .collect();
    let n = setpoint.len();
    let mut tags = start.at_start();
    let initial: Vec<f64> = corners_of(&tags)
        .iter()
        .map(|c| c.z * condition.depth_factor)
        .collect();
    let mut config = SessionConfig::new(proto::Camera::pinhole(k.fx, k.fy, k.cx, k.cy), n);
    config.law = law_config(law, &initial);
    config.actuation_delay = condition.delay;
    config.setpoint = Some(setpoint.clone());
    let (servo, mut state) =
        law_and_state(&config).expect("the evaluation's configurations are valid");
    let (mut applied, mut measured) = (CameraTwist::ZERO, CameraTwist::ZERO);
    let (mut steps, mut lost, mut missed_frames) = (None, false, 0);
    let mut corner_errors = Vec::new();
    let mut depths = vec![None; n];
    let mut last = STEPS;
    let mut k_step = 0;
    let mut first_depth_error = f64::NAN;
    while k_step < last {
        if !all_in_view(&k, &tags) {
            lost = true;
            break;
        }
        let corners = corners_of(&tags);
        let truth: Vec<[f64; 2]> = corners
            .iter()
            .map(|c| pixel(&k, c).unwrap_or_default())
            .collect();
        let true_sq: f64 = truth
            .iter()
            .zip(&setpoint)
            .map(|(p, d)| (p[0] - d[0]).powi(2) + (p[1] - d[1]).powi(2))
            .sum();
        if steps.is_none() && (true_sq / n as f64).sqrt() < TOLERANCE {
            steps = Some(k_step);
            last = (k_step + AFTER).min(STEPS);
        }
        let seen: Vec<Option<[f64; 2]>> = match source {
            Source::Points => truth.iter().map(|p| Some(*p)).collect(),
            Source::Frames | Source::SeededFrames => {
                let scene = Scene {
                    family: FamilyKind::Tag36h11,
                    tags: tags.clone(),
                    background: 120.0,
                    white: 225.0,
                    black: 25.0,
                };
                let frame = renderer.render(&scene, GREY_NOISE, seed.wrapping_add(k_step as u64));
                let detections = detector.detect(&frame);
                if source == Source::SeededFrames {
                    let priors = set.depths(&detections, &k, &Distortion::default(), PIXEL_NOISE);
                    state.seed_depths(priors.into_iter());
                }
                let points = set.measure(&detections).unwrap_or_else(|_| vec![None; n]);
                if points.iter().any(Option::is_none) {
                    missed_frames += 1;
                }
                for (p, t) in points.iter().zip(&truth) {
                    if let Some(p) = p {
                        corner_errors.push((p[0] - t[0]).hypot(p[1] - t[1]));
                    }
                }
                points
            }
        };
        for (d, c) in depths.iter_mut().zip(&corners) {
            *d = Some(c.z);
        }
        let observation = Observation {
            sequence: k_step as u64,
            points: &seen,
            depths: Some(&depths),
            velocity: Some(measured),
        };
        let next = servo
            .step(&mut state, &observation)
            .map_or(CameraTwist::ZERO, |out| out.twist);
        if k_step == 0 {
            first_depth_error = depth_error_of(&corners, state.inverse_depths());
        }
        let d = condition.delay.min(PERIOD);
        fly(&mut tags, &applied, d);
        fly(&mut tags, &next, PERIOD - d);
        let a = d / PERIOD;
        measured = CameraTwist {
            linear: applied.linear * a + next.linear * (1.0 - a),
            angular: applied.angular * a + next.angular * (1.0 - a),
        };
        applied = next;
        k_step += 1;
    }
    let depth_error = depth_error_of(&corners_of(&tags), state.inverse_depths());
    corner_errors.sort_by(f64::total_cmp);
    RunResult {
        converged: steps.is_some() && !lost,
        steps: steps.filter(|_| !lost),
        depth_error,
        first_depth_error,
        median_corner_error: corner_errors
            .get(corner_errors.len() / 2)
            .copied()
            .unwrap_or(0.0),
        missed_frames,
    }
}

/// Mean of `|z_est - z| / z` over the points, per cent.
fn depth_error_of(corners: &[nalgebra::Point3<f64>], thetas: &[f64]) -> f64 {
    100.0
        * corners
            .iter()
            .zip(thetas)
            .map(|(c, t)| {
                if *t > 0.0 {
                    (1.0 / t - c.z).abs() / c.z
                } else {
                    0.0
                }
            })
            .sum::<f64>()
        / corners.len() as f64
}

/// Every run of one start: per law and condition, on points and on frames.
#[derive(Debug, Clone)]
pub struct Pair {
    pub law: &'static str,
    pub condition: Condition,
    pub points: RunResult,
    pub frames: RunResult,
    /// On frames, the depths seeded from the tags' poses.
    pub seeded: RunResult,
}

/// Runs both laws on `starts` starts from `seed`, over `threads` threads; `progress` is
/// called with the fraction done.
pub fn evaluate(
    starts: usize,
    seed: u64,
    threads: usize,
    progress: &(dyn Fn(f64) + Sync),
) -> Vec<Pair> {
    let mut rng = Gaussian::new(seed, 1.0);
    let all: Vec<Start> = (0..starts).map(|_| start(&mut rng)).collect();
    let conditions = conditions();
    let jobs: Vec<(usize, usize, usize)> = (0..starts)
        .flat_map(|s| {
            (0..conditions.len()).flat_map(move |c| (0..LAWS.len()).map(move |l| (s, c, l)))
        })
        .collect();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let threads = threads.max(1);
    let mut out: Vec<(usize, Pair)> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let (jobs, all, conditions, done) = (&jobs, &all, &conditions, &done);
                scope.spawn(move || {
                    jobs.iter()
                        .enumerate()
                        .skip(t)
                        .step_by(threads)
                        .map(|(j, &(s, c, l))| {
                            let frame_seed = seed ^ ((j as u64) << 20);
                            let (law, condition) = (LAWS[l], conditions[c]);
                            let pair = Pair {
                                law,
                                condition,
                                points: run(law, &all[s], condition, Source::Points, frame_seed),
                                frames: run(law, &all[s], condition, Source::Frames, frame_seed),
                                seeded: run(
                                    law,
                                    &all[s],
                                    condition,
                                    Source::SeededFrames,
                                    frame_seed,
                                ),
                            };
                            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                            progress(n as f64 / jobs.len() as f64);
                            (j, pair)
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("an evaluation thread panicked"))
            .collect()
    });
    out.sort_by_key(|(j, _)| *j);
    out.into_iter().map(|(_, p)| p).collect()
}

/// One law's figures on one source.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Summary {
    pub law: String,
    pub source: String,
    pub runs: usize,
    pub success_rate: f64,
    pub median_steps: Option<f64>,
    pub p90_steps: Option<f64>,
    /// Over the runs both sources converged in: the median and the largest of the frames'
    /// steps over the points' (1 on points).
    pub median_step_ratio: Option<f64>,
    pub max_step_ratio: Option<f64>,
    pub median_depth_error: f64,
    /// Where the estimates started: the median depth error after the first step, per cent.
    pub median_first_depth_error: f64,
    pub median_corner_error: f64,
    pub missed_frames: usize,
}

fn quantile(sorted: &[f64], q: f64) -> Option<f64> {
    (!sorted.is_empty()).then(|| sorted[((sorted.len() - 1) as f64 * q).round() as usize])
}

fn sorted(mut v: Vec<f64>) -> Vec<f64> {
    v.sort_by(f64::total_cmp);
    v
}

/// Per law, the figures on points then on frames.
pub fn summaries(pairs: &[Pair]) -> Vec<Summary> {
    let mut out = Vec::new();
    for law in LAWS {
        let mine: Vec<&Pair> = pairs.iter().filter(|p| p.law == law).collect();
        for source in [Source::Points, Source::Frames, Source::SeededFrames] {
            let run_of = |p: &'_ Pair| -> RunResult {
                match source {
                    Source::Points => p.points,
                    Source::Frames => p.frames,
                    Source::SeededFrames => p.seeded,
                }
            };
            let ratios = sorted(
                mine.iter()
                    .filter_map(|p| Some(run_of(p).steps? as f64 / p.points.steps?.max(1) as f64))
                    .collect(),
            );
            let runs: Vec<RunResult> = mine.iter().map(|p| run_of(p)).collect();
            let steps = sorted(
                runs.iter()
                    .filter_map(|r| r.steps.map(|s| s as f64))
                    .collect(),
            );
            let frames = source != Source::Points;
            out.push(Summary {
                law: law.to_string(),
                source: match source {
                    Source::Points => "points",
                    Source::Frames => "frames",
                    Source::SeededFrames => "frames, seeded",
                }
                .into(),
                runs: runs.len(),
                success_rate: runs.iter().filter(|r| r.converged).count() as f64
                    / runs.len().max(1) as f64,
                median_steps: quantile(&steps, 0.5),
                p90_steps: quantile(&steps, 0.9),
                median_step_ratio: if frames {
                    quantile(&ratios, 0.5)
                } else {
                    Some(1.0)
                },
                max_step_ratio: if frames {
                    ratios.last().copied()
                } else {
                    Some(1.0)
                },
                median_depth_error: quantile(
                    &sorted(runs.iter().map(|r| r.depth_error).collect()),
                    0.5,
                )
                .unwrap_or(f64::NAN),
                median_first_depth_error: quantile(
                    &sorted(runs.iter().map(|r| r.first_depth_error).collect()),
                    0.5,
                )
                .unwrap_or(f64::NAN),
                median_corner_error: quantile(
                    &sorted(runs.iter().map(|r| r.median_corner_error).collect()),
                    0.5,
                )
                .unwrap_or(0.0),
                missed_frames: runs.iter().map(|r| r.missed_frames).sum(),
            });
        }
    }
    out
}

/// The table in Markdown, as docs/vision.md shows it.
pub fn table(summaries: &[Summary]) -> String {
    let f = |v: Option<f64>, d: usize| v.map_or("-".to_string(), |v| format!("{v:.d$}"));
    let mut out = String::from(
        "| law | camera | success | median steps | 90th pct steps | steps vs points, median / max | median depth error, first step | at the end | median corner error | frames with a tag missed |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n",
    );
    for s in summaries {
        out.push_str(&format!(
            "| {} | {} | {:.1} % | {} | {} | {} / {} | {:.2} % | {:.2} % | {:.3} px | {} |\n",
            s.law,
            s.source,
            100.0 * s.success_rate,
            f(s.median_steps, 0),
            f(s.p90_steps, 0),
            f(s.median_step_ratio, 2),
            f(s.max_step_ratio, 2),
            s.median_first_depth_error,
            s.median_depth_error,
            s.median_corner_error,
            s.missed_frames,
        ));
    }
    out
}
