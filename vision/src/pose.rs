//! A tag's pose in the camera frame, both ways: the pixels a pose puts its corners at (a
//! set-point from a desired pose), and the pose four seen corners say it has, with the depth
//! of each corner and how sure that is (depths to start a session's estimator from).
//!
//! A tag's own frame, as [`crate::render::PlacedTag`]'s: origin at its centre, x to the right
//! and y down as printed, z into it. A tag facing the camera square on has the camera's axes.

use nalgebra::{Matrix3, Matrix6, Point3, Rotation3, SMatrix, Vector3, Vector6};
use servo_law::{Distortion, Intrinsics};

use crate::homography::Homography;

/// The most a fit's residual may be (rms, px) for the corners to count as a square tag seen
/// by this camera: beyond it, the corners, the camera model or the tag's size are wrong.
pub const MAX_RESIDUAL: f64 = 2.0;

/// The tag's frame in the camera frame: a point `p` of the tag is at `rotation p + translation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TagPose {
    pub rotation: Rotation3<f64>,
    /// m.
    pub translation: Vector3<f64>,
}

impl TagPose {
    /// A tag square on to the camera, its centre `distance` metres along the optical axis
    /// and `offset` metres across it (x right, y down), turned by `roll` radians about the
    /// optical axis (from the camera's x toward its y: clockwise on the image).
    pub fn facing(distance: f64, offset: [f64; 2], roll: f64) -> Self {
        Self {
            rotation: Rotation3::from_axis_angle(&Vector3::z_axis(), roll),
            translation: Vector3::new(offset[0], offset[1], distance),
        }
    }

    /// The corners of a tag of side `size` (m) at this pose, camera frame, in the detector's
    /// order: top-left, top-right, bottom-right, bottom-left as printed.
    pub fn corners(&self, size: f64) -> [Point3<f64>; 4] {
        corners_of(size)
            .map(|[x, y]| Point3::from(self.rotation * Vector3::new(x, y, 0.0) + self.translation))
    }
}

/// The corners of a tag of side `size` in its own plane, detector order.
pub(crate) fn corners_of(size: f64) -> [[f64; 2]; 4] {
    let h = 0.5 * size;
    [[-h, -h], [h, -h], [h, h], [-h, h]]
}

/// Where the camera sees the corners of a tag of side `size` at `pose`, pixels through the
/// lens; `None` when a corner is not in front of the camera.
pub fn project_corners(
    pose: &TagPose,
    size: f64,
    intrinsics: &Intrinsics,
    distortion: &Distortion,
) -> Option<[[f64; 2]; 4]> {
    let c = pose.corners(size);
    Some([
        intrinsics.project_distorted(distortion, c[0].coords.into())?,
        intrinsics.project_distorted(distortion, c[1].coords.into())?,
        intrinsics.project_distorted(distortion, c[2].coords.into())?,
        intrinsics.project_distorted(distortion, c[3].coords.into())?,
    ])
}

/// What four seen corners say of their tag.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseFit {
    pub pose: TagPose,
    /// Root mean square distance between the seen corners and those of the fitted pose,
    /// ideal (undistorted) pixels: 2 of the 8 coordinates are not explained by a pose, so
    /// a frame's noise shows here.
    pub residual: f64,
    /// Each corner's depth (m, along the optical axis), detector order, then the centre's.
    pub depths: [f64; 5],
    /// The standard deviation of each depth (m), from the fit's covariance.
    pub depth_std: [f64; 5],
}

/// The pose of a tag of side `size` whose corners the camera saw at `corners` (pixels
/// through the lens, detector order): the plane's homography, made a rotation, then refined
/// to the least squares of the reprojection error. `pixel_noise` (px) is the least
/// standard deviation the seen corners are given; the fit's own residual raises it.
/// `None` when the corners cannot be a square in front of the camera (a residual above
/// [`MAX_RESIDUAL`]).
pub fn estimate(
    corners: &[[f64; 2]; 4],
    size: f64,
    intrinsics: &Intrinsics,
    distortion: &Distortion,
    pixel_noise: f64,
) -> Option<PoseFit> {
    let mut seen = [[0.0; 2]; 4];
    for (s, c) in seen.iter_mut().zip(corners) {
        *s = intrinsics.undistort_pixel(distortion, *c)?;
    }
    let normalised = seen.map(|[u, v]| {
        [
            (u - intrinsics.cx) / intrinsics.fx,
            (v - intrinsics.cy) / intrinsics.fy,
        ]
    });
    let plane = corners_of(size);
    let mut pose = from_homography(&Homography::from_points(&plane, &normalised)?)?;
    let mut last = f64::INFINITY;
    for _ in 0..30 {
        let (r, j) = residuals(&pose, &plane, &seen, intrinsics)?;
        let cost = r.norm_squared();
        let jtj = j.transpose() * j;
        let step = jtj.cholesky()?.solve(&(-j.transpose() * r));
        pose = TagPose {
            rotation: Rotation3::new(Vector3::new(step[0], step[1], step[2])) * pose.rotation,
            translation: pose.translation + Vector3::new(step[3], step[4], step[5]),
        };
        if step.norm() < 1e-12 || (last - cost).abs() <= 1e-15 * last.max(1e-30) {
            break;
        }
        last = cost;
    }
    let (r, j) = residuals(&pose, &plane, &seen, intrinsics)?;
    let residual = (r.norm_squared() / 8.0).sqrt();
    // Eight coordinates, six unknowns: the residual's own estimate of the noise has two
    // degrees of freedom.
    let sigma2 = (r.norm_squared() / 2.0).max(pixel_noise * pixel_noise);
    let covariance: Matrix6<f64> = (j.transpose() * j).try_inverse()? * sigma2;
    let mut depths = [pose.translation.z; 5];
    let mut depth_std = [covariance[(5, 5)].sqrt(); 5];
    for (k, c) in plane.iter().enumerate() {
        let a = pose.rotation * Vector3::new(c[0], c[1], 0.0);
        depths[k] = a.z + pose.translation.z;
        // d z / d (rotation, translation) for a rotation applied on the left.
        let g = Vector6::new(a.y, -a.x, 0.0, 0.0, 0.0, 1.0);
        depth_std[k] = (g.transpose() * covariance * g)[0].max(0.0).sqrt();
    }
    (residual <= MAX_RESIDUAL && depths.iter().all(|z| z.is_finite() && *z > 0.0)).then_some(
        PoseFit {
            pose,
            residual,
            depths,
            depth_std,
        },
    )
}

/// A homography from the tag's plane to normalised image coordinates made a pose: its
/// columns are a rotation's first two and the translation, up to scale.
fn from_homography(h: &Homography) -> Option<TagPose> {
    let m = h.0;
    let (h1, h2, h3) = (m.column(0), m.column(1), m.column(2));
    let scale = 2.0 / (h1.norm() + h2.norm());
    // The tag is in front of the camera.
    let scale = if h3.z < 0.0 { -scale } else { scale };
    let (r1, r2) = (h1 * scale, h2 * scale);
    let r = Matrix3::from_columns(&[r1.into_owned(), r2.into_owned(), r1.cross(&r2)]);
    // The rotation nearest to it.
    let svd = r.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut d = Matrix3::identity();
    d[(2, 2)] = (u * v_t).determinant().signum();
    let rotation = Rotation3::from_matrix_unchecked(u * d * v_t);
    let translation = h3 * scale;
    (translation.z > 0.0).then_some(TagPose {
        rotation,
        translation: translation.into_owned(),
    })
}

/// The reprojection errors (ideal pixels) of `pose` against `seen`, and their Jacobian in
/// a small rotation applied on the left and a translation.
fn residuals(
    pose: &TagPose,
    plane: &[[f64; 2]; 4],
    seen: &[[f64; 2]; 4],
    k: &Intrinsics,
) -> Option<(SMatrix<f64, 8, 1>, SMatrix<f64, 8, 6>)> {
    let mut r = SMatrix::<f64, 8, 1>::zeros();
    let mut j = SMatrix::<f64, 8, 6>::zeros();
    for (i, (p, s)) in plane.iter().zip(seen).enumerate() {
        let a = pose.rotation * Vector3::new(p[0], p[1], 0.0);
        let c = a + pose.translation;
        if c.z <= 0.0 {
            return None;
        }
        let (iz, x, y) = (1.0 / c.z, c.x / c.z, c.y / c.z);
        r[2 * i] = k.fx * x + k.cx - s[0];
        r[2 * i + 1] = k.fy * y + k.cy - s[1];
        let du = Vector3::new(k.fx * iz, 0.0, -k.fx * x * iz);
        let dv = Vector3::new(0.0, k.fy * iz, -k.fy * y * iz);
        // d c / d omega = -[a]x, d c / d t = I.
        let skew = -a.cross_matrix();
        let (du_w, dv_w) = (skew.transpose() * du, skew.transpose() * dv);
        for q in 0..3 {
            j[(2 * i, q)] = du_w[q];
            j[(2 * i + 1, q)] = dv_w[q];
            j[(2 * i, 3 + q)] = du[q];
            j[(2 * i + 1, 3 + q)] = dv[q];
        }
    }
    Some((r, j))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::Rng;

    fn camera() -> (Intrinsics, Distortion) {
        (
            Intrinsics::new(615.0, 612.0, 319.5, 239.5).unwrap(),
            Distortion {
                k1: -0.21,
                k2: 0.05,
                p1: 4e-4,
                p2: -2e-4,
                ..Distortion::default()
            },
        )
    }

    fn tilted() -> TagPose {
        TagPose {
            rotation: Rotation3::from_euler_angles(0.35, -0.25, 0.6),
            translation: Vector3::new(0.04, -0.03, 0.42),
        }
    }

    #[test]
    fn a_tag_facing_the_camera_projects_to_the_square_a_hand_computation_gives() {
        let k = Intrinsics::new(800.0, 800.0, 320.0, 240.0).unwrap();
        let none = Distortion::default();
        // 0.1 m at 0.5 m: half a side is 0.05 / 0.5 * 800 = 80 px.
        let c = project_corners(&TagPose::facing(0.5, [0.0; 2], 0.0), 0.1, &k, &none).unwrap();
        assert_eq!(
            c,
            [
                [240.0, 160.0],
                [400.0, 160.0],
                [400.0, 320.0],
                [240.0, 320.0]
            ]
        );
        // A quarter turn clockwise on the image takes top-left to top-right's place.
        let turned = TagPose::facing(0.5, [0.0; 2], std::f64::consts::FRAC_PI_2);
        let t = project_corners(&turned, 0.1, &k, &none).unwrap();
        for (got, want) in t.iter().zip([
            [400.0, 160.0],
            [400.0, 320.0],
            [240.0, 320.0],
            [240.0, 160.0],
        ]) {
            assert!(
                (got[0] - want[0]).abs() < 1e-9 && (got[1] - want[1]).abs() < 1e-9,
                "{t:?}"
            );
        }
        // Offset across the axis by 0.05 m: 80 px to the right.
        let right =
            project_corners(&TagPose::facing(0.5, [0.05, 0.0], 0.0), 0.1, &k, &none).unwrap();
        assert!((right[0][0] - 320.0).abs() < 1e-9);
        // Behind the camera there is nothing to see.
        assert!(project_corners(&TagPose::facing(-0.5, [0.0; 2], 0.0), 0.1, &k, &none).is_none());
    }

    #[test]
    fn the_pose_of_exact_corners_is_the_true_pose_and_their_depths_the_true_depths() {
        let (k, d) = camera();
        let truth = tilted();
        let corners = project_corners(&truth, 0.08, &k, &d).unwrap();
        let fit = estimate(&corners, 0.08, &k, &d, 0.1).unwrap();
        assert!(fit.residual < 1e-8, "{}", fit.residual);
        assert!((fit.pose.translation - truth.translation).norm() < 1e-9);
        assert!((fit.pose.rotation.matrix() - truth.rotation.matrix()).norm() < 1e-9);
        for (z, c) in fit.depths.iter().zip(truth.corners(0.08)) {
            assert!((z - c.z).abs() < 1e-9);
        }
        assert!((fit.depths[4] - truth.translation.z).abs() < 1e-9);
    }

    /// The reported standard deviations are the spread of the depths over noisy frames:
    /// about two thirds within one, nearly all within three.
    #[test]
    fn depth_uncertainty_matches_the_spread_of_depths_over_noisy_corners() {
        let (k, d) = camera();
        let truth = tilted();
        let exact = project_corners(&truth, 0.08, &k, &d).unwrap();
        let noise = 0.3;
        let mut rng = Rng::new(11);
        let (mut within1, mut within3, mut total) = (0, 0, 0);
        for _ in 0..400 {
            let noisy =
                exact.map(|[u, v]| [u + noise * rng.gaussian(), v + noise * rng.gaussian()]);
            let fit = estimate(&noisy, 0.08, &k, &d, noise).unwrap();
            for (i, c) in truth.corners(0.08).iter().enumerate() {
                let e = (fit.depths[i] - c.z).abs() / fit.depth_std[i];
                within1 += usize::from(e <= 1.0);
                within3 += usize::from(e <= 3.0);
                total += 1;
            }
        }
        let (f1, f3) = (within1 as f64 / total as f64, within3 as f64 / total as f64);
        assert!((0.55..=0.85).contains(&f1), "within one sigma: {f1}");
        assert!(f3 >= 0.97, "within three sigma: {f3}");
    }

    #[test]
    fn corners_that_cannot_be_a_square_have_no_pose() {
        let (k, d) = camera();
        let line = [
            [100.0, 100.0],
            [200.0, 200.0],
            [300.0, 300.0],
            [100.0, 300.0],
        ];
        let fit = estimate(&line, 0.08, &k, &d, 0.1);
        assert!(fit.is_none(), "{fit:?}");
    }
}
