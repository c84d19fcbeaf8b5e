//! A synthetic camera: tags on planes, seen through a pinhole camera with lens distortion,
//! each pixel the mean of the light over its area (supersampled where an edge crosses it),
//! with optional grey-level noise and motion blur over the exposure. What `sim-robot`'s
//! camera sees, and what the detector's tests and benchmarks measure against: the true
//! corners are [`Renderer::project`] of the tags' own corners.

use nalgebra::{Matrix3, Point3, Vector3};
use servo_law::{Distortion, Intrinsics};

use crate::apriltag::{Family, FamilyKind};
use crate::image::GrayImage;

/// A tag in the scene. Its own frame: origin at its centre, x to the right and y down as
/// printed, z into it (so a tag facing the camera square on has the camera's axes). `size`
/// is the side of its black square, metres.
#[derive(Debug, Clone, PartialEq)]
pub struct PlacedTag {
    pub id: u32,
    pub size: f64,
    /// Its frame in the camera frame: a point `p` of the tag is at `rotation p + translation`.
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
}

impl PlacedTag {
    /// The tag's corners in the camera frame, in the detector's order: top-left, top-right,
    /// bottom-right, bottom-left as printed.
    pub fn corners(&self) -> [Point3<f64>; 4] {
        crate::pose::corners_of(self.size)
            .map(|[x, y]| Point3::from(self.rotation * Vector3::new(x, y, 0.0) + self.translation))
    }

    /// Its centre in the camera frame.
    pub fn centre(&self) -> Point3<f64> {
        Point3::from(self.translation)
    }
}

/// What the camera looks at.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    pub family: FamilyKind,
    pub tags: Vec<PlacedTag>,
    /// Grey levels of the background, a tag's white and a tag's black.
    pub background: f64,
    pub white: f64,
    pub black: f64,
}

/// A camera and its image size.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    pub intrinsics: Intrinsics,
    pub distortion: Distortion,
    pub width: usize,
    pub height: usize,
}

/// Renders scenes through one camera.
pub struct Renderer {
    camera: Camera,
    family: Family,
    /// Normalised pinhole coordinates of every pixel corner, `(width + 1) x (height + 1)`,
    /// when the lens distorts: a sub-sample inside a pixel is interpolated from its pixel's
    /// four, which the smooth distortion allows.
    corners: Option<Vec<[f64; 2]>>,
    /// Sub-samples per pixel along each axis where an edge crosses it.
    pub supersampling: usize,
}

/// What a ray from the camera hits first: a tag's module, or nothing.
#[derive(Clone, Copy, PartialEq)]
enum Hit {
    Background,
    Module {
        tag: u16,
        column: i8,
        row: i8,
        white: bool,
    },
}

impl Renderer {
    pub fn new(camera: Camera, family: FamilyKind) -> Self {
        let corners = (!camera.distortion.is_none()).then(|| {
            let k = camera.intrinsics;
            let mut out = Vec::with_capacity((camera.width + 1) * (camera.height + 1));
            for y in 0..=camera.height {
                for x in 0..=camera.width {
                    // Pixel corners are at half-integers.
                    let d = [
                        (x as f64 - 0.5 - k.cx) / k.fx,
                        (y as f64 - 0.5 - k.cy) / k.fy,
                    ];
                    out.push(camera.distortion.undistort(d).unwrap_or([f64::NAN; 2]));
                }
            }
            out
        });
        Self {
            camera,
            family: Family::new(family),
            corners,
            supersampling: 4,
        }
    }

    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// Where the camera sees a point of its frame, pixels (lens included).
    pub fn project(&self, p: &Point3<f64>) -> Option<[f64; 2]> {
        self.camera
            .intrinsics
            .project_distorted(&self.camera.distortion, [p.x, p.y, p.z])
    }

    /// The normalised pinhole coordinates of the ray through image point `(u, v)`.
    #[inline]
    fn ray(&self, u: f64, v: f64) -> [f64; 2] {
        let k = &self.camera.intrinsics;
        match &self.corners {
            None => [(u - k.cx) / k.fx, (v - k.cy) / k.fy],
            Some(c) => {
                let w = self.camera.width + 1;
                let (gx, gy) = (u + 0.5, v + 0.5);
                let (x0, y0) = (
                    (gx.floor() as usize).min(self.camera.width - 1),
                    (gy.floor() as usize).min(self.camera.height - 1),
                );
                let (fx, fy) = (gx - x0 as f64, gy - y0 as f64);
                let at = |x: usize, y: usize| c[y * w + x];
                let (a, b, cc, d) = (
                    at(x0, y0),
                    at(x0 + 1, y0),
                    at(x0, y0 + 1),
                    at(x0 + 1, y0 + 1),
                );
                std::array::from_fn(|i| {
                    (a[i] * (1.0 - fx) + b[i] * fx) * (1.0 - fy)
                        + (cc[i] * (1.0 - fx) + d[i] * fx) * fy
                })
            }
        }
    }

    fn hit(&self, scene: &Scene, u: f64, v: f64) -> Hit {
        let [x, y] = self.ray(u, v);
        if !(x.is_finite() && y.is_finite()) {
            return Hit::Background;
        }
        let d = Vector3::new(x, y, 1.0);
        let mut nearest = (f64::INFINITY, Hit::Background);
        for (index, tag) in scene.tags.iter().enumerate() {
            let normal = tag.rotation.column(2);
            let denominator = normal.dot(&d);
            if denominator.abs() < 1e-12 {
                continue;
            }
            let t = normal.dot(&tag.translation) / denominator;
            if !(t > 0.0 && t < nearest.0) {
                continue;
            }
            let local = tag.rotation.transpose() * (d * t - tag.translation);
            // The black square spans modules 0 to 8; the white ring -1 to 9.
            let grid = f64::from(self.family.grid);
            let (mx, my) = (
                (local.x / tag.size + 0.5) * grid,
                (local.y / tag.size + 0.5) * grid,
            );
            if !(-1.0..grid + 1.0).contains(&mx) || !(-1.0..grid + 1.0).contains(&my) {
                continue;
            }
            let (column, row) = (mx.floor() as i32, my.floor() as i32);
            nearest = (
                t,
                Hit::Module {
                    tag: index as u16,
                    column: column as i8,
                    row: row as i8,
                    white: self.family.is_white(tag.id, column, row),
                },
            );
        }
        nearest.1
    }

    fn level(scene: &Scene, hit: Hit) -> f64 {
        match hit {
            Hit::Background => scene.background,
            Hit::Module { white: true, .. } => scene.white,
            Hit::Module { white: false, .. } => scene.black,
        }
    }

    /// The light on each pixel, before noise: a sample at its centre, and the mean of
    /// `supersampling`^2 sub-samples where a neighbour's centre saw something else.
    fn light(&self, scene: &Scene) -> Vec<f64> {
        let (w, h) = (self.camera.width, self.camera.height);
        let hits: Vec<Hit> = (0..h)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .map(|(x, y)| self.hit(scene, x as f64, y as f64))
            .collect();
        let s = self.supersampling.max(1);
        let mut out = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                let here = hits[y * w + x];
                let edge = (y.saturating_sub(1)..(y + 2).min(h)).any(|ny| {
                    (x.saturating_sub(1)..(x + 2).min(w)).any(|nx| hits[ny * w + nx] != here)
                });
                if !edge || s == 1 {
                    out.push(Self::level(scene, here));
                    continue;
                }
                let mut sum = 0.0;
                let sf = s as f64;
                for j in 0..s {
                    for i in 0..s {
                        // A sheared grid: the s^2 sub-samples fall in s^2 different columns
                        // and rows, so that an edge along a row or a column (a tag square on)
                        // is placed to 1/s^2 of a pixel, not 1/s.
                        let u = x as f64 - 0.5 + (i as f64 + (j as f64 + 0.5) / sf) / sf;
                        let v = y as f64 - 0.5 + (j as f64 + (i as f64 + 0.5) / sf) / sf;
                        sum += Self::level(scene, self.hit(scene, u, v));
                    }
                }
                out.push(sum / (s * s) as f64);
            }
        }
        out
    }

    /// The frame the camera takes of `scene`, with Gaussian noise of `noise` grey levels.
    pub fn render(&self, scene: &Scene, noise: f64, seed: u64) -> GrayImage {
        self.expose(std::slice::from_ref(scene), noise, seed)
    }

    /// The frame of an exposure during which the scene went through `scenes` (the camera
    /// or the tags moving): the mean of their light, then the noise. Motion blur.
    pub fn expose(&self, scenes: &[Scene], noise: f64, seed: u64) -> GrayImage {
        let (w, h) = (self.camera.width, self.camera.height);
        let mut light = vec![0.0; w * h];
        for scene in scenes {
            for (sum, l) in light.iter_mut().zip(self.light(scene)) {
                *sum += l;
            }
        }
        let n = scenes.len().max(1) as f64;
        let mut rng = Rng::new(seed);
        let pixels = light
            .into_iter()
            .map(|l| {
                let v = l / n
                    + if noise > 0.0 {
                        noise * rng.gaussian()
                    } else {
                        0.0
                    };
                v.round().clamp(0.0, 255.0) as u8
            })
            .collect();
        GrayImage::from_pixels(w, h, pixels).unwrap_or_else(|_| GrayImage::filled(w, h, 0))
    }
}

/// A small seeded generator (xorshift64*), so that a rendered frame is the same on every
/// machine.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }

    pub fn next_u64(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    /// Uniform in `[0, 1)`.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Standard normal (Box-Muller).
    pub fn gaussian(&mut self) -> f64 {
        let (u1, u2) = (self.uniform().max(1e-300), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}
