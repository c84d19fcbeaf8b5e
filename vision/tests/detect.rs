//! The detector against the truth: tags rendered by the synthetic camera at known poses,
//! their corners found where the camera put them.

use nalgebra::{Rotation3, Vector3};
use servo_law::{Distortion, Intrinsics};
use servo_vision::render::{Camera, PlacedTag, Renderer, Rng, Scene};
use servo_vision::{Detector, DetectorConfig, FamilyKind, Lens};

fn camera(width: usize, height: usize, distortion: Distortion) -> Camera {
    Camera {
        intrinsics: Intrinsics::new(
            600.0,
            600.0,
            (width as f64 - 1.0) / 2.0,
            (height as f64 - 1.0) / 2.0,
        )
        .unwrap(),
        distortion,
        width,
        height,
    }
}

fn scene(tags: Vec<PlacedTag>) -> Scene {
    Scene {
        family: FamilyKind::Tag36h11,
        tags,
        background: 128.0,
        white: 230.0,
        black: 25.0,
    }
}

fn tag(id: u32, size: f64, roll: f64, pitch: f64, yaw: f64, at: [f64; 3]) -> PlacedTag {
    PlacedTag {
        id,
        size,
        rotation: *Rotation3::from_euler_angles(roll, pitch, yaw).matrix(),
        translation: Vector3::from(at),
    }
}

/// The largest distance, pixels, from each true corner to the detected one.
fn worst(renderer: &Renderer, truth: &PlacedTag, found: &[[f64; 2]; 4]) -> f64 {
    truth
        .corners()
        .iter()
        .zip(found)
        .map(|(p, f)| {
            let t = renderer.project(p).unwrap();
            (t[0] - f[0]).hypot(t[1] - f[1])
        })
        .fold(0.0, f64::max)
}

#[test]
fn a_tag_facing_the_camera_is_found_with_its_corners_in_order() {
    let r = Renderer::new(
        camera(640, 480, Distortion::default()),
        FamilyKind::Tag36h11,
    );
    let t = tag(7, 0.1, 0.0, 0.0, 0.0, [0.01, -0.02, 0.6]);
    let frame = r.render(&scene(vec![t.clone()]), 1.0, 1);
    let found = Detector::new(FamilyKind::Tag36h11, DetectorConfig::default()).detect(&frame);
    assert_eq!(found.len(), 1, "{found:?}");
    let d = found[0];
    assert_eq!((d.id, d.hamming), (7, 0));
    let error = worst(&r, &t, &d.corners);
    assert!(error < 0.2, "corners {error} px off: {:?}", d.corners);
    // The top-left corner as printed is up and to the left of the others on the image.
    assert!(d.corners[0][0] < d.corners[1][0] && d.corners[0][1] < d.corners[3][1]);
    assert!(d.decision_margin > 40.0, "{}", d.decision_margin);
}

#[test]
fn a_turned_tag_keeps_its_corner_order() {
    let r = Renderer::new(
        camera(640, 480, Distortion::default()),
        FamilyKind::Tag36h11,
    );
    for (k, yaw) in [0.5f64, 1.7, 3.0, -2.2].into_iter().enumerate() {
        let t = tag(42, 0.08, 0.2, -0.15, yaw, [0.0, 0.0, 0.5]);
        let frame = r.render(&scene(vec![t.clone()]), 1.0, k as u64);
        let found = Detector::new(FamilyKind::Tag36h11, DetectorConfig::default()).detect(&frame);
        assert_eq!(found.len(), 1, "yaw {yaw}: {found:?}");
        let error = worst(&r, &t, &found[0].corners);
        assert!(error < 0.3, "yaw {yaw}: corners {error} px off");
    }
}

/// Corner errors (the worst of each tag's four, sorted) over random poses across the whole
/// of a strongly distorted image, detected with and without the lens; and tags missed.
fn through_a_lens(lens_known: bool) -> (Vec<f64>, usize) {
    let lens = Distortion {
        k1: -0.3,
        k2: 0.1,
        p1: 5e-4,
        p2: -3e-4,
        k3: 0.0,
    };
    let r = Renderer::new(camera(640, 480, lens), FamilyKind::Tag36h11);
    let mut detector = Detector::new(FamilyKind::Tag36h11, DetectorConfig::default());
    if lens_known {
        detector = detector.with_lens(Lens::new(r.camera().intrinsics, lens));
    }
    let mut rng = Rng::new(11);
    let (mut errors, mut missed) = (Vec::new(), 0);
    for k in 0..40 {
        let z = 0.35 + 0.5 * rng.uniform();
        let t = tag(
            (rng.uniform() * 587.0) as u32,
            0.06 + 0.06 * rng.uniform(),
            0.6 * (rng.uniform() - 0.5),
            0.6 * (rng.uniform() - 0.5),
            std::f64::consts::TAU * rng.uniform(),
            // Out to where the lens bends most: the edges of the image.
            [
                0.7 * (rng.uniform() - 0.5) * z,
                0.5 * (rng.uniform() - 0.5) * z,
                z,
            ],
        );
        let frame = r.render(&scene(vec![t.clone()]), 1.0, k);
        let found = detector.detect(&frame);
        match found.iter().find(|d| d.id == t.id) {
            Some(d) => errors.push(worst(&r, &t, &d.corners)),
            None => missed += 1,
        }
        assert!(
            found.iter().all(|d| d.id == t.id),
            "only the tag there: {found:?}"
        );
    }
    errors.sort_by(f64::total_cmp);
    (errors, missed)
}

#[test]
fn through_a_distorting_lens_the_corners_are_found_where_the_camera_saw_them() {
    let (errors, missed) = through_a_lens(true);
    assert_eq!(missed, 0);
    let median = errors[errors.len() / 2];
    let max = errors[errors.len() - 1];
    assert!(
        median < 0.05 && max < 0.2,
        "median {median}, max {max}: {errors:?}"
    );
    // Without the lens the tag's bowed edges pull the corners off: the lens is what makes
    // the difference, not the poses.
    let (blind, _) = through_a_lens(false);
    let blind_median = blind[blind.len() / 2];
    assert!(
        blind_median > 4.0 * median,
        "with the lens {median}, without {blind_median}"
    );
}
