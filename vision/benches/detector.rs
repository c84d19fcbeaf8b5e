//! The detector measured: how close its corners are to the truth, how many tags it finds,
//! and how long a frame takes, on frames the synthetic camera renders at random poses
//! (tags from 30 to 200 px across, tilted up to 50 degrees, turned any way, 1 grey level of
//! noise), at 640 x 480 and 1280 x 720, and at 640 x 480 through a strongly distorting lens
//! (ours told of the lens, and not); with `--features compare-c` and `compare-kornia`, the
//! C AprilTag 3 library and kornia-apriltag on the same frames beside it.
//!
//! `cargo bench -p servo-vision --bench detector [-- --frames 400]`

use std::time::Instant;

use nalgebra::{Rotation3, Vector3};
use servo_law::{Distortion, Intrinsics};
use servo_vision::render::{Camera, PlacedTag, Renderer, Rng, Scene};
use servo_vision::{Detector, DetectorConfig, FamilyKind, GrayImage, Lens};

/// One frame and the truth of the tag in it.
struct Frame {
    image: GrayImage,
    id: u32,
    truth: [[f64; 2]; 4],
    /// The tag's mean side, pixels.
    side: f64,
}

/// The lens of the distorted frames: barrel distortion as a wide-angle webcam has it (the
/// image's corners 40 px in from where a pinhole would put them).
const LENS: Distortion = Distortion {
    k1: -0.3,
    k2: 0.1,
    p1: 5e-4,
    p2: -3e-4,
    k3: 0.0,
};

fn camera(width: usize, height: usize, distortion: Distortion) -> Camera {
    let focal = 600.0 * width as f64 / 640.0;
    Camera {
        intrinsics: Intrinsics::new(
            focal,
            focal,
            (width as f64 - 1.0) / 2.0,
            (height as f64 - 1.0) / 2.0,
        )
        .expect("valid intrinsics"),
        distortion,
        width,
        height,
    }
}

fn frames(camera: Camera, n: usize, seed: u64) -> Vec<Frame> {
    let (width, height) = (camera.width, camera.height);
    let focal = camera.intrinsics.fx;
    let renderer = Renderer::new(camera, FamilyKind::Tag36h11);
    let mut rng = Rng::new(seed);
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let side_px = 30.0 + 170.0 * rng.uniform();
        let size = 0.1;
        let z = focal * size / side_px;
        let tilt = 50f64.to_radians() * rng.uniform();
        let azimuth = std::f64::consts::TAU * rng.uniform();
        let roll = std::f64::consts::TAU * rng.uniform();
        let axis = Vector3::new(azimuth.cos(), azimuth.sin(), 0.0);
        let rotation = Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), tilt)
            * Rotation3::from_axis_angle(&Vector3::z_axis(), roll);
        let spread = |rng: &mut Rng, half: f64| (rng.uniform() - 0.5) * 2.0 * half;
        let tag = PlacedTag {
            id: (rng.uniform() * 587.0) as u32,
            size,
            rotation: *rotation.matrix(),
            translation: Vector3::new(
                spread(&mut rng, 0.3 * width as f64 / focal * z),
                spread(&mut rng, 0.3 * height as f64 / focal * z),
                z,
            ),
        };
        let truth = tag
            .corners()
            .map(|p| renderer.project(&p).expect("in front"));
        let inside = truth.iter().all(|c| {
            c[0] > 12.0 && c[1] > 12.0 && c[0] < width as f64 - 13.0 && c[1] < height as f64 - 13.0
        });
        if !inside {
            continue;
        }
        let side = (0..4)
            .map(|i| {
                (truth[i][0] - truth[(i + 1) % 4][0]).hypot(truth[i][1] - truth[(i + 1) % 4][1])
            })
            .sum::<f64>()
            / 4.0;
        let scene = Scene {
            family: FamilyKind::Tag36h11,
            tags: vec![tag.clone()],
            background: 40.0 + 150.0 * rng.uniform(),
            white: 215.0 + 25.0 * rng.uniform(),
            black: 15.0 + 20.0 * rng.uniform(),
        };
        let image = renderer.render(&scene, 1.0, rng.next_u64());
        out.push(Frame {
            image,
            id: tag.id,
            truth,
            side,
        });
    }
    out
}

/// What one detector did over the frames.
#[derive(Default)]
struct Tally {
    /// Every corner's distance from the truth, pixels, with its tag's side.
    errors: Vec<(f64, f64)>,
    found: usize,
    frames: usize,
    wrong: usize,
    millis: Vec<f64>,
}

impl Tally {
    fn add(&mut self, frame: &Frame, found: Option<[[f64; 2]; 4]>, others: usize, ms: f64) {
        self.frames += 1;
        self.millis.push(ms);
        self.wrong += others;
        if let Some(c) = found {
            self.found += 1;
            for (d, t) in c.iter().zip(&frame.truth) {
                self.errors
                    .push(((d[0] - t[0]).hypot(d[1] - t[1]), frame.side));
            }
        }
    }

    fn percentile(v: &[f64], q: f64) -> f64 {
        if v.is_empty() {
            return f64::NAN;
        }
        v[((v.len() - 1) as f64 * q).round() as usize]
    }

    fn row(&self, name: &str, from: f64, to: f64) -> String {
        let mut e: Vec<f64> = self
            .errors
            .iter()
            .filter(|(_, s)| *s >= from && *s < to)
            .map(|(e, _)| *e)
            .collect();
        e.sort_by(f64::total_cmp);
        let mut ms = self.millis.clone();
        ms.sort_by(f64::total_cmp);
        format!(
            "| {name} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {}/{} | {} | {:.2} | {:.2} |",
            if to > 1e6 {
                format!("{from:.0} px or more")
            } else {
                format!("{from:.0}-{to:.0} px")
            },
            Self::percentile(&e, 0.5),
            Self::percentile(&e, 0.9),
            Self::percentile(&e, 0.99),
            e.last().copied().unwrap_or(f64::NAN),
            self.found,
            self.frames,
            self.wrong,
            Self::percentile(&ms, 0.5),
            Self::percentile(&ms, 0.99),
        )
    }
}

/// Ours, as a session runs it (or with edge fitting alone), looking through `lens`.
fn ours(frames: &[Frame], config: DetectorConfig, lens: Option<Lens>) -> Tally {
    let detector = Detector::new(FamilyKind::Tag36h11, config).with_lens(lens);
    let mut tally = Tally::default();
    for f in frames {
        let t = Instant::now();
        let found = detector.detect(&f.image);
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let ours = found.iter().find(|d| d.id == f.id).map(|d| d.corners);
        tally.add(f, ours, found.iter().filter(|d| d.id != f.id).count(), ms);
    }
    tally
}

#[cfg(feature = "compare-c")]
fn c_library(frames: &[Frame], offset: f64) -> Tally {
    let mut detector = apriltag::DetectorBuilder::new()
        .add_family_bits(apriltag::Family::tag_36h11(), 2)
        .build()
        .expect("the C detector");
    detector.set_thread_number(1);
    detector.set_decimation(2.0);
    detector.set_refine_edges(true);
    let mut tally = Tally::default();
    for f in frames {
        let (w, h) = (f.image.width(), f.image.height());
        let mut image = apriltag::Image::zeros_with_stride(w, h, w).expect("an image");
        image.as_slice_mut()[..w * h].copy_from_slice(f.image.pixels());
        let t = Instant::now();
        let found = detector.detect(&image);
        let ms = t.elapsed().as_secs_f64() * 1e3;
        // Its corners go bottom-left, bottom-right, top-right, top-left as printed; ours
        // top-left first, clockwise on the image.
        let corners = found.iter().find(|d| d.id() as u32 == f.id).map(|d| {
            let c = d.corners();
            [c[3], c[2], c[1], c[0]].map(|p| [p[0] - offset, p[1] - offset])
        });
        let others = found.iter().filter(|d| d.id() as u32 != f.id).count();
        tally.add(f, corners, others, ms);
    }
    tally
}

/// One frame's look for its tag: the tag's corners if found, other tags found, ms.
#[cfg(feature = "compare-kornia")]
type Look = (Option<[[f64; 2]; 4]>, usize, f64);

/// kornia-apriltag's detections of each frame's tag, its corners as it gives them.
#[cfg(feature = "compare-kornia")]
fn kornia_raw(frames: &[Frame]) -> Vec<Look> {
    use kornia_apriltag::family::TagFamilyKind;
    use kornia_apriltag::{AprilTagDecoder, DecodeTagsConfig};
    use kornia_image::{Image, ImageSize};
    let size = |f: &Frame| ImageSize {
        width: f.image.width(),
        height: f.image.height(),
    };
    let config = DecodeTagsConfig::new(vec![TagFamilyKind::Tag36H11]).expect("a config");
    let mut decoder = AprilTagDecoder::new(config, size(&frames[0])).expect("the decoder");
    frames
        .iter()
        .map(|f| {
            let image = Image::<u8, 1>::new(size(f), f.image.pixels().to_vec()).expect("an image");
            let t = Instant::now();
            let found = decoder.decode(&image).unwrap_or_default();
            let ms = t.elapsed().as_secs_f64() * 1e3;
            let corners = found
                .iter()
                .find(|d| u32::from(d.id) == f.id)
                .map(|d| d.quad.corners.map(|p| [f64::from(p.x), f64::from(p.y)]));
            let others = found.iter().filter(|d| u32::from(d.id) != f.id).count();
            (corners, others, ms)
        })
        .collect()
}

/// kornia-apriltag, each true corner against its nearest detected one less the half-pixel
/// offset: its corners do not come in an order fixed to the tag (the order that fits one
/// set of frames best does not fit another), so only their places are compared.
#[cfg(feature = "compare-kornia")]
fn kornia(frames: &[Frame]) -> Tally {
    let mut tally = Tally::default();
    for ((c, others, ms), f) in kornia_raw(frames).into_iter().zip(frames) {
        let c = c.map(|c| {
            f.truth.map(|t| {
                *c.iter()
                    .map(|p| [p[0] - 0.5, p[1] - 0.5])
                    .collect::<Vec<_>>()
                    .iter()
                    .min_by(|a, b| {
                        (a[0] - t[0])
                            .hypot(a[1] - t[1])
                            .total_cmp(&(b[0] - t[0]).hypot(b[1] - t[1]))
                    })
                    .expect("four corners")
            })
        });
        tally.add(f, c, others, ms);
    }
    tally
}

/// The C library's mean offset from the truth, pixels: its pixel convention against ours.
#[cfg(feature = "compare-c")]
fn c_offset(frames: &[Frame]) -> [f64; 2] {
    let mut detector = apriltag::DetectorBuilder::new()
        .add_family_bits(apriltag::Family::tag_36h11(), 2)
        .build()
        .expect("the C detector");
    detector.set_thread_number(1);
    let (mut sx, mut sy, mut n) = (0.0, 0.0, 0.0);
    for f in frames {
        let (w, h) = (f.image.width(), f.image.height());
        let mut image = apriltag::Image::zeros_with_stride(w, h, w).expect("an image");
        image.as_slice_mut()[..w * h].copy_from_slice(f.image.pixels());
        for d in detector
            .detect(&image)
            .iter()
            .filter(|d| d.id() as u32 == f.id)
        {
            let c = d.corners();
            for (p, t) in [c[3], c[2], c[1], c[0]].iter().zip(&f.truth) {
                sx += p[0] - t[0];
                sy += p[1] - t[1];
                n += 1.0;
            }
        }
    }
    [sx / n, sy / n]
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let n = args
        .iter()
        .position(|a| a == "--frames")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(200);
    println!(
        "| detector | tag side | median px | p90 px | p99 px | max px | tags found (all sizes) | others | ms median | ms p99 |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    let cases = [
        (camera(640, 480, Distortion::default()), 1, ""),
        (camera(1280, 720, Distortion::default()), 2, ""),
        (camera(640, 480, LENS), 3, ", lens"),
    ];
    for (camera, seed, lensed) in cases {
        let (w, h) = (camera.width, camera.height);
        let lens = Lens::new(camera.intrinsics, camera.distortion);
        let frames = frames(camera, n, seed);
        let label = |name: &str| format!("{name}, {w}x{h}{lensed}");
        let pattern = ours(&frames, DetectorConfig::default(), lens);
        let edges = ours(
            &frames,
            DetectorConfig {
                fit_pattern: false,
                ..DetectorConfig::default()
            },
            lens,
        );
        // Through the lens, ours not told of it: what a point list detected without the
        // camera model is worth.
        let blind = lens.map(|_| ours(&frames, DetectorConfig::default(), None));
        #[cfg(feature = "compare-c")]
        let c = {
            let offset = c_offset(&frames[..frames.len().min(50)]);
            eprintln!("the C library's corners sit {offset:.3?} px from ours on average");
            c_library(&frames, 0.5)
        };
        #[cfg(feature = "compare-kornia")]
        let k = kornia(&frames);
        for (from, to) in [(30.0, 60.0), (60.0, 1e9)] {
            println!("{}", pattern.row(&label("ours"), from, to));
            println!("{}", edges.row(&label("ours, edges only"), from, to));
            if let Some(blind) = &blind {
                println!(
                    "{}",
                    blind.row(&label("ours, not told of the lens"), from, to)
                );
            }
            #[cfg(feature = "compare-c")]
            println!("{}", c.row(&label("C AprilTag 3, less 0.5 px"), from, to));
            #[cfg(feature = "compare-kornia")]
            println!(
                "{}",
                k.row(
                    &label("kornia-apriltag 0.2, less 0.5 px, nearest corner"),
                    from,
                    to
                )
            );
        }
    }
}
