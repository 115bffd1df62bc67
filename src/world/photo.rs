//! The camera's grey image of the textured planes: what an image sensor records, for a
//! tracker to measure features on.
//!
//! Each pixel `(i, j)` shows the plane the [`Renderer`]'s depth buffer puts on the ray through
//! its centre `(i + 0.5, j + 0.5)`, sampled from that plane's [`MipMap`] at the point the ray
//! meets (an 8-bit image in the end). Through a pinhole the map from pixel to flat plane
//! coordinates is a homography `q = G (u, v, 1)`, `G = [d R^T e1 + (e1 . c) n; d R^T e2 +
//! (e2 . c) n; n^T] K^-1` for the plane `n . P = d` in the camera frame, the camera centre `c`
//! and the plane's in-plane axes `e1, e2` (world frame); the sample's footprint is the longer
//! column of its Jacobian `dq/d(u, v)`. Through a distorting lens the ray of each pixel is the
//! renderer's, `q = A r / (n . r)` with the same rows, and the footprint is the pixel's angular
//! size times the distance over the cosine of incidence.
//!
//! The photometric chain, each step optional ([`Photometric`]): the irradiance averaged over
//! the exposure (motion blur: `blur_samples` poses interpolated on SE(3) over the last
//! `exposure_s` of the motion since the previous image), a Gaussian defocus of standard
//! deviation `defocus_sigma_px`, a gain `1 + a sin(2 pi t / T)`, then shot noise (Gaussian of
//! variance `E 255 / full_well` grey levels^2 for a signal `E`, Poisson's in the limit) and read
//! noise (`read_noise` grey levels), rounded and clamped to `[0, 255]`. Each pixel's standard
//! normal is one of a fixed table of 65,536 normal draws (mean 0 and variance 1 exactly), picked
//! by 16 bits of one xoshiro256++ stream seeded by `[noise] seed`, in pixel order: the same
//! scene and seed give the same bytes.

use super::render::Renderer;
use super::texture::MipMap;
use crate::geometry::{exp_se3, log_se3, Pose};
use crate::model::{Photometric, Plane, TrueCamera};
use nalgebra::Matrix3;
use rand::{RngCore, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use rand_xoshiro::Xoshiro256PlusPlus;

/// The grey level of what no plane covers.
pub const BACKGROUND_GREY: f32 = 40.0;

/// A [`Camera`] taking one frame every `period_s` seconds, as an image sensor does: the time of
/// each frame, the pose of the last (whose motion the next blurs over), and how long the last
/// took to render (`servo bench`'s render stage).
#[derive(Debug, Clone)]
pub(super) struct Shutter {
    camera: Camera,
    period_s: f64,
    last_pose: Option<Pose>,
    frames: u64,
    render_ns: u64,
}

impl Shutter {
    /// A shutter on `camera`, one frame every `period_s` seconds.
    pub(super) fn new(camera: Camera, period_s: f64) -> Self {
        Self {
            camera,
            period_s,
            last_pose: None,
            frames: 0,
            render_ns: 0,
        }
    }

    /// The next frame, taken at `wTc`, into `out` (`width x height` bytes, row by row).
    pub(super) fn take(&mut self, world_from_camera: &Pose, out: &mut [u8]) {
        let t = self.frames as f64 * self.period_s;
        let started = std::time::Instant::now();
        self.camera.shoot(
            world_from_camera,
            self.last_pose.as_ref(),
            t,
            self.period_s,
            out,
        );
        self.render_ns = started.elapsed().as_nanos() as u64;
        self.last_pose = Some(*world_from_camera);
        self.frames += 1;
    }

    /// Frames taken so far.
    pub(super) fn frames(&self) -> u64 {
        self.frames
    }

    /// Nanoseconds the last frame took to render.
    pub(super) fn render_ns(&self) -> u64 {
        self.render_ns
    }

    /// The plane each pixel of the last frame shows, as [`Camera::planes_seen`].
    pub(super) fn seen(&self) -> &[u16] {
        self.camera.seen()
    }
}

/// Renders grey frames of a scene's textured planes (buffers made once).
#[derive(Debug, Clone)]
pub struct Camera {
    renderer: Renderer,
    camera: TrueCamera,
    textures: Vec<MipMap>,
    photometric: Photometric,
    /// Per pixel, the angular size of its footprint (radians), through a distorting lens.
    pixel_angle: Vec<f32>,
    /// The irradiance of the frame being made, then its blurred copy.
    irradiance: Vec<f32>,
    accumulated: Vec<f32>,
    scratch: Vec<f32>,
    /// The defocus kernel (normalised, odd length).
    kernel: Vec<f32>,
    /// Per plane, its map from rays and from pixels (a pinhole's) at the current pose.
    maps: Vec<PlaneMap>,
    pixel_maps: Vec<Matrix3<f64>>,
    rng: Xoshiro256PlusPlus,
    /// [`NORMALS`] standard normal draws, scaled to mean 0 and variance 1 exactly.
    normals: Vec<f32>,
}

/// Size of the table the pixel noise is picked from, 2^16: a pixel's standard normal is one of
/// its values, picked uniformly by 16 random bits (a quarter of a draw of the generator, where a
/// ziggurat sample takes at least one draw and a table lookup of its own).
const NORMALS: usize = 1 << 16;

/// The seed of the table's draws (fixed: the scene's seed picks from it).
const NORMALS_SEED: u64 = 0x5e7f_00a1;

/// The noise table: [`NORMALS`] standard normal draws, moved to mean 0 and scaled to variance 1.
fn normal_table() -> Vec<f32> {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(NORMALS_SEED);
    let draws: Vec<f64> = (0..NORMALS)
        .map(|_| StandardNormal.sample(&mut rng))
        .collect();
    let mean = draws.iter().sum::<f64>() / NORMALS as f64;
    let var = draws.iter().map(|d| (d - mean) * (d - mean)).sum::<f64>() / NORMALS as f64;
    draws
        .iter()
        .map(|d| ((d - mean) / var.sqrt()) as f32)
        .collect()
}

/// Per plane, what maps a pixel to the plane's flat coordinates (see the module).
#[derive(Debug, Clone, Copy)]
struct PlaneMap {
    /// Rows `g1, g2` of the map and its denominator row `g3` (pixel or ray coordinates).
    g: Matrix3<f64>,
    /// `d`: the plane's distance to the camera centre.
    distance: f64,
}

impl Camera {
    /// The camera of `camera` over `planes`, their textures baked, with `photometric` effects
    /// and the noise seed `seed`.
    pub fn new(camera: TrueCamera, planes: &[Plane], photometric: Photometric, seed: u64) -> Self {
        let renderer = Renderer::new(camera, planes);
        let (width, height) = (camera.width as usize, camera.height as usize);
        let rays = renderer.pixel_rays();
        let pixel_angle = if rays.is_empty() {
            Vec::new()
        } else {
            (0..height)
                .flat_map(|j| (0..width).map(move |i| (i, j)))
                .map(|(i, j)| {
                    let r = rays[j * width + i];
                    let across = rays[j * width + if i + 1 < width { i + 1 } else { i - 1 }];
                    let down = rays[if j + 1 < height { j + 1 } else { j - 1 } * width + i];
                    (r - across).norm().max((r - down).norm()) as f32
                })
                .collect()
        };
        let sigma = photometric.defocus_sigma_px;
        let kernel = if sigma > 0.0 {
            let radius = (3.0 * sigma).ceil() as i64;
            let k: Vec<f32> = (-radius..=radius)
                .map(|x| (-(x * x) as f64 / (2.0 * sigma * sigma)).exp() as f32)
                .collect();
            let sum: f32 = k.iter().sum();
            k.into_iter().map(|v| v / sum).collect()
        } else {
            Vec::new()
        };
        Self {
            renderer,
            camera,
            textures: planes
                .iter()
                .map(|p| MipMap::bake(&p.texture, &p.polygon))
                .collect(),
            photometric,
            pixel_angle,
            irradiance: vec![0.0; width * height],
            accumulated: vec![0.0; width * height],
            scratch: vec![0.0; width * height],
            kernel,
            maps: Vec::with_capacity(planes.len()),
            pixel_maps: Vec::with_capacity(planes.len()),
            rng: Xoshiro256PlusPlus::seed_from_u64(seed),
            normals: if photometric.read_noise > 0.0 || photometric.full_well > 0.0 {
                normal_table()
            } else {
                Vec::new()
            },
        }
    }

    /// The camera's width and height, pixels.
    pub fn size(&self) -> (u32, u32) {
        (self.camera.width, self.camera.height)
    }

    /// The plane each pixel seen from `wTc` shows, its index + 1 (0: none), row by row.
    pub fn planes_seen(&mut self, world_from_camera: &Pose) -> &[u16] {
        self.renderer.planes_seen(world_from_camera)
    }

    /// The plane each pixel of the last frame shows, as [`Camera::planes_seen`].
    pub(super) fn seen(&self) -> &[u16] {
        self.renderer.seen()
    }

    /// The frame taken at `wTc` at time `t_s` into `out` (`width x height` bytes, row by row),
    /// `previous` the pose of the image before (the motion blurred over, if any).
    pub fn shoot(
        &mut self,
        world_from_camera: &Pose,
        previous: Option<&Pose>,
        t_s: f64,
        period_s: f64,
        out: &mut [u8],
    ) {
        let p = self.photometric;
        let samples = match previous {
            Some(_) if p.exposure_s > 0.0 && p.blur_samples > 1 => p.blur_samples,
            _ => 1,
        };
        if samples == 1 {
            self.irradiate(world_from_camera);
        } else {
            let from = previous.expect("a blurred frame has a previous pose");
            let motion = log_se3(&(from.inverse() * world_from_camera));
            let share = (p.exposure_s / period_s).min(1.0);
            self.accumulated.fill(0.0);
            for k in 0..samples {
                // From `1 - share` to 1 of the way: the last `exposure_s` of the motion.
                let s = 1.0 - share * (1.0 - k as f64 / (samples - 1) as f64);
                let pose = from * exp_se3(&(motion * s));
                self.irradiate(&pose);
                for (a, e) in self.accumulated.iter_mut().zip(&self.irradiance) {
                    *a += e;
                }
            }
            let n = samples as f32;
            for (e, a) in self.irradiance.iter_mut().zip(&self.accumulated) {
                *e = a / n;
            }
        }
        if !self.kernel.is_empty() {
            self.defocus();
        }
        let gain = if p.gain_amplitude > 0.0 {
            (1.0 + p.gain_amplitude * (std::f64::consts::TAU * t_s / p.gain_period_s).sin()) as f32
        } else {
            1.0
        };
        let shot = if p.full_well > 0.0 {
            (255.0 / p.full_well) as f32
        } else {
            0.0
        };
        let read2 = (p.read_noise * p.read_noise) as f32;
        let noisy = shot > 0.0 || read2 > 0.0;
        // Four pixels a draw: each takes 16 of its bits to pick its normal from the table.
        for (o, e) in out.chunks_mut(4).zip(self.irradiance.chunks(4)) {
            let mut bits = if noisy { self.rng.next_u64() } else { 0 };
            for (o, e) in o.iter_mut().zip(e) {
                let mut v = e * gain;
                if noisy {
                    let sigma = (v.max(0.0) * shot + read2).sqrt();
                    v += sigma * self.normals[(bits & 0xffff) as usize];
                    bits >>= 16;
                }
                // Rounded half up (the value clamped first: no call into libm).
                *o = (v.clamp(0.0, 255.0) + 0.5) as u8;
            }
        }
    }

    /// The irradiance of the view from `wTc`, unblurred, into `self.irradiance`.
    fn irradiate(&mut self, world_from_camera: &Pose) {
        let (width, height) = (self.camera.width as usize, self.camera.height as usize);
        self.maps.clear();
        self.maps.extend(
            self.renderer
                .planes()
                .iter()
                .map(|plane| plane_map(plane, world_from_camera)),
        );
        self.renderer.cover(world_from_camera);
        let (seen, rays) = (self.renderer.seen(), self.renderer.pixel_rays());
        let k_inv = {
            let c = &self.camera;
            Matrix3::new(
                1.0 / c.fx,
                0.0,
                -c.cx / c.fx,
                0.0,
                1.0 / c.fy,
                -c.cy / c.fy,
                0.0,
                0.0,
                1.0,
            )
        };
        // Through a pinhole, each plane's map acts on pixels: G K^-1.
        self.pixel_maps.clear();
        self.pixel_maps
            .extend(self.maps.iter().map(|m| m.g * k_inv));
        let (maps, pixel_maps) = (&self.maps, &self.pixel_maps);
        let textures = &self.textures;
        for j in 0..height {
            let row = j * width;
            let seen = &seen[row..row + width];
            let out = &mut self.irradiance[row..row + width];
            let mut i = 0;
            // Span by span of one plane (or of none).
            while i < width {
                let id = seen[i];
                let end = seen[i..]
                    .iter()
                    .position(|&s| s != id)
                    .map_or(width, |n| i + n);
                let span = &mut out[i..end];
                if id == 0 {
                    span.fill(BACKGROUND_GREY);
                } else if rays.is_empty() {
                    let plane = id as usize - 1;
                    pinhole_span(&textures[plane], &pixel_maps[plane], i, j, span);
                } else {
                    let plane = id as usize - 1;
                    let (texture, m) = (&textures[plane], &maps[plane]);
                    let rays = &rays[row + i..row + end];
                    let angles = &self.pixel_angle[row + i..row + end];
                    for ((o, r), &angle) in span.iter_mut().zip(rays).zip(angles) {
                        let h = m.g * r;
                        let (x, y) = (h.x / h.z, h.y / h.z);
                        // Distance along the unit ray d / (n . r), stretched by
                        // 1 / cos(incidence).
                        let cos2 = h.z * h.z;
                        let footprint = angle as f64 * m.distance / cos2;
                        *o = texture.sample(x, y, footprint * footprint);
                    }
                }
                i = end;
            }
        }
    }

    /// The separable Gaussian defocus of `self.irradiance` (edges clamped).
    fn defocus(&mut self) {
        let (width, height) = (self.camera.width as usize, self.camera.height as usize);
        let r = (self.kernel.len() / 2) as i64;
        for j in 0..height {
            let row = &self.irradiance[j * width..][..width];
            for i in 0..width {
                let mut sum = 0.0;
                for (k, w) in self.kernel.iter().enumerate() {
                    let x = (i as i64 + k as i64 - r).clamp(0, width as i64 - 1) as usize;
                    sum += w * row[x];
                }
                self.scratch[j * width + i] = sum;
            }
        }
        for j in 0..height {
            for i in 0..width {
                let mut sum = 0.0;
                for (k, w) in self.kernel.iter().enumerate() {
                    let y = (j as i64 + k as i64 - r).clamp(0, height as i64 - 1) as usize;
                    sum += w * self.scratch[y * width + i];
                }
                self.irradiance[j * width + i] = sum;
            }
        }
    }
}

/// The grey levels of the pixels `i0..` of row `j` that see the plane of `texture` through a
/// pinhole, `g` its map from pixels (module doc), into `out`. Along a row the map's three
/// rows are affine in `u`, stepped by their `u` column.
#[inline]
fn pinhole_span(texture: &MipMap, g: &Matrix3<f64>, i0: usize, j: usize, out: &mut [f32]) {
    let (u, v) = (i0 as f64 + 0.5, j as f64 + 0.5);
    let mut hx = g[(0, 0)] * u + g[(0, 1)] * v + g[(0, 2)];
    let mut hy = g[(1, 0)] * u + g[(1, 1)] * v + g[(1, 2)];
    let mut hz = g[(2, 0)] * u + g[(2, 1)] * v + g[(2, 2)];
    let (gx, gy, gz) = (g[(0, 0)], g[(1, 0)], g[(2, 0)]);
    let (gxv, gyv, gzv) = (g[(0, 1)], g[(1, 1)], g[(2, 1)]);
    for o in out {
        let w = 1.0 / hz;
        let (x, y) = (hx * w, hy * w);
        // dq/du = (g1u - x g3u, g2u - y g3u) / w, and the same for v.
        let (xu, yu) = (gx - x * gz, gy - y * gz);
        let (xv, yv) = (gxv - x * gzv, gyv - y * gzv);
        let footprint2 = (xu * xu + yu * yu).max(xv * xv + yv * yv) * w * w;
        *o = texture.sample(x, y, footprint2);
        hx += gx;
        hy += gy;
        hz += gz;
    }
}

/// The map from a ray `r` (camera frame) to `plane`'s flat coordinates seen from `wTc`,
/// `q = A r / (n . r)` (module doc).
fn plane_map(plane: &Plane, world_from_camera: &Pose) -> PlaneMap {
    let (n, d) = plane.in_camera(world_from_camera);
    let c = world_from_camera.translation.vector;
    let r = world_from_camera.rotation.to_rotation_matrix();
    // A point P = r d / (n . r) of the camera frame is X = R P + c in the world, whose flat
    // coordinates are (e . X) for e = e1, e2: (d (R^T e) . r + (e . c) (n . r)) / (n . r).
    let axis = |k: usize| {
        let mut q = nalgebra::Point2::origin();
        q[k] = 1.0;
        plane.polygon.from_flat(&q) - plane.polygon.from_flat(&nalgebra::Point2::origin())
    };
    let row = |k: usize| {
        let e = axis(k);
        (r.inverse() * e * d + n * e.dot(&c)).transpose()
    };
    PlaneMap {
        g: Matrix3::from_rows(&[row(0), row(1), n.transpose()]),
        distance: d.abs(),
    }
}
