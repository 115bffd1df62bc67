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

use super::float_int;
use super::render::Renderer;
use super::texture::{MipMap, LANES};
use crate::geometry::{exp_se3, log_se3, Pose};
use crate::model::{Photometric, Plane, TrueCamera};
use nalgebra::{Matrix3, Vector3};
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
    surfaces: Surfaces,
    camera: TrueCamera,
    photometric: Photometric,
    /// The irradiance of the frame being made, then its blurred copy.
    irradiance: Vec<f32>,
    /// The irradiance of [`BAND_ROWS`] rows, where nothing blurs it.
    band: Vec<f32>,
    accumulated: Vec<f32>,
    scratch: Vec<f32>,
    /// The defocus kernel (normalised, odd length).
    kernel: Vec<f32>,
    rng: Xoshiro256PlusPlus,
    /// [`NORMALS`] standard normal draws, scaled to mean 0 and variance 1 exactly.
    normals: Vec<f32>,
}

/// Size of the table the pixel noise is picked from, 2^16: a pixel's standard normal is one of
/// its values, picked uniformly by 16 random bits (a quarter of a draw of the generator, where a
/// ziggurat sample takes at least one draw and a table lookup of its own).
const NORMALS: usize = 1 << 16;

/// Rows irradiated and developed at once where nothing blurs the irradiance (a multiple of 4:
/// a band's pixels are a multiple of the four a noise draw serves, whatever the width).
const BAND_ROWS: usize = 4;

/// Pixels the noise is added to at once (a multiple of the four a draw serves).
const NOISE_BLOCK: usize = 64;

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
            surfaces: Surfaces {
                renderer,
                width,
                textures: planes
                    .iter()
                    .map(|p| MipMap::bake(&p.texture, &p.polygon))
                    .collect(),
                pixel_angle,
                maps: Vec::with_capacity(planes.len()),
                pixel_maps: Vec::with_capacity(planes.len()),
            },
            camera,
            photometric,
            irradiance: vec![0.0; width * height],
            band: vec![0.0; BAND_ROWS * width],
            accumulated: vec![0.0; width * height],
            scratch: vec![0.0; width * height],
            kernel,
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
        self.surfaces.renderer.planes_seen(world_from_camera)
    }

    /// The plane each pixel of the last frame shows, as [`Camera::planes_seen`].
    pub(super) fn seen(&self) -> &[u16] {
        self.surfaces.renderer.seen()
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
        let development = Development::of(&p, t_s);
        let width = self.camera.width as usize;
        if samples == 1 && self.kernel.is_empty() {
            // Band by band of BAND_ROWS rows, each irradiated then developed while in cache
            // (a band's pixels are a multiple of the four a noise draw serves).
            self.surfaces.prepare(&self.camera, world_from_camera);
            for (k, out) in out.chunks_mut(BAND_ROWS * width).enumerate() {
                let band = &mut self.band[..out.len()];
                self.surfaces.irradiate(k * BAND_ROWS, band);
                development.apply(&mut self.rng, &self.normals, band, out);
            }
            return;
        }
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
        development.apply(&mut self.rng, &self.normals, &self.irradiance, out);
    }

    /// The irradiance of the view from `wTc`, unblurred, into `self.irradiance`.
    fn irradiate(&mut self, world_from_camera: &Pose) {
        self.surfaces.prepare(&self.camera, world_from_camera);
        self.surfaces.irradiate(0, &mut self.irradiance);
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

/// The textured planes as the camera sees them: the plane each pixel shows (the renderer's
/// buffers), each plane's texture and its maps from rays and pixels at the current pose.
#[derive(Debug, Clone)]
struct Surfaces {
    renderer: Renderer,
    width: usize,
    textures: Vec<MipMap>,
    /// Per pixel, the angular size of its footprint (radians), through a distorting lens.
    pixel_angle: Vec<f32>,
    /// Per plane, its map from rays and from pixels (a pinhole's) at the current pose.
    maps: Vec<PlaneMap>,
    pixel_maps: Vec<Matrix3<f64>>,
}

impl Surfaces {
    /// The planes' maps and the renderer's buffers for the view of `camera` from `wTc`.
    fn prepare(&mut self, camera: &TrueCamera, world_from_camera: &Pose) {
        self.maps.clear();
        self.maps.extend(
            self.renderer
                .planes()
                .iter()
                .map(|plane| plane_map(plane, world_from_camera)),
        );
        self.renderer.cover(world_from_camera);
        let k_inv = {
            let c = camera;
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
    }

    /// The irradiance of the rows from `first` on into `out` (whole rows, row by row).
    fn irradiate(&self, first: usize, out: &mut [f32]) {
        let width = self.width;
        let (seen, rays) = (self.renderer.seen(), self.renderer.pixel_rays());
        for (j, out) in (first..).zip(out.chunks_exact_mut(width)) {
            let row = j * width;
            let seen = &seen[row..row + width];
            let mut i = 0;
            // Span by span of one plane (or of none).
            while i < width {
                let id = seen[i];
                let end = span_end(seen, i);
                let span = &mut out[i..end];
                if id == 0 {
                    span.fill(BACKGROUND_GREY);
                } else if rays.is_empty() {
                    let plane = id as usize - 1;
                    pinhole_span(&self.textures[plane], &self.pixel_maps[plane], i, j, span);
                } else {
                    let plane = id as usize - 1;
                    let rays = &rays[row + i..row + end];
                    let angles = &self.pixel_angle[row + i..row + end];
                    ray_span(&self.textures[plane], &self.maps[plane], rays, angles, span);
                }
                i = end;
            }
        }
    }
}

/// The end of the run of `seen[i]` from `i` on: 16 pixels at a time (compared all at once),
/// then one by one in the 16 that ended it.
#[inline]
fn span_end(seen: &[u16], i: usize) -> usize {
    let id = seen[i];
    let mut end = i;
    for chunk in seen[i..].chunks_exact(16) {
        if chunk.iter().fold(false, |other, &s| other | (s != id)) {
            break;
        }
        end += 16;
    }
    end + seen[end..]
        .iter()
        .position(|&s| s != id)
        .unwrap_or(seen.len() - end)
}

/// From irradiance to grey levels: the gain at the frame's time, then shot and read noise
/// (module doc).
#[derive(Debug, Clone, Copy)]
struct Development {
    gain: f32,
    /// `255 / full_well`: the shot noise's variance per grey level (0: none).
    shot: f32,
    /// The read noise's variance, grey levels^2.
    read2: f32,
}

impl Development {
    fn of(p: &Photometric, t_s: f64) -> Self {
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
        Self {
            gain,
            shot,
            read2: (p.read_noise * p.read_noise) as f32,
        }
    }

    /// The grey levels of `irradiance` into `out`, its noise drawn from `rng` and picked from
    /// `normals` ([`NORMALS`] of them, or none without noise). Four pixels a draw, each taking
    /// 16 of its bits, in pixel order: `irradiance` starts the image or a multiple of four
    /// pixels into it (a last short group's unused bits are dropped). Block by block, the
    /// draws first, then the arithmetic of all its pixels at once.
    fn apply(
        &self,
        rng: &mut Xoshiro256PlusPlus,
        normals: &[f32],
        irradiance: &[f32],
        out: &mut [u8],
    ) {
        let Self { gain, shot, read2 } = *self;
        if shot == 0.0 && read2 == 0.0 {
            for (o, e) in out.iter_mut().zip(irradiance) {
                *o = grey(e * gain);
            }
            return;
        }
        let normals: &[f32; NORMALS] = normals.try_into().expect("the noise table");
        let mut z = [0.0f32; NOISE_BLOCK];
        let mut v = [0.0f32; NOISE_BLOCK];
        for (o, e) in out
            .chunks_mut(NOISE_BLOCK)
            .zip(irradiance.chunks(NOISE_BLOCK))
        {
            for z in z[..e.len()].chunks_mut(4) {
                let bits = rng.next_u64();
                for (k, z) in z.iter_mut().enumerate() {
                    *z = normals[((bits >> (16 * k)) & 0xffff) as usize];
                }
            }
            for ((v, &e), &z) in v.iter_mut().zip(e).zip(&z) {
                let signal = e * gain;
                *v = signal + (signal.max(0.0) * shot + read2).sqrt() * z;
            }
            for (o, &v) in o.iter_mut().zip(&v) {
                *o = grey(v);
            }
        }
    }
}

/// An irradiance as an 8-bit grey level: clamped to `[0, 255]` (NaN to 0), then rounded half
/// up, in float arithmetic ([`float_int`]: no call into libm, four lanes at once).
#[inline(always)]
#[allow(clippy::manual_clamp)] // `max` takes NaN to 0 where `clamp` keeps it
fn grey(v: f32) -> u8 {
    float_int::integer(float_int::truncate(v.max(0.0).min(255.0) + 0.5)) as u8
}

/// The grey levels of the pixels `i0..` of row `j` that see the plane of `texture` through a
/// pinhole, `g` its map from pixels (module doc), into `out`. Along a row the map's three
/// rows `h = g (u, v, 1)` are affine in `u`, stepped by their `u` column. Pixels go
/// [`LANES`] at a time; where the largest footprint of a group reads the finest level alone
/// ([`Columns::footprint2_bound`]), their footprints are not worked out one by one.
#[inline]
fn pinhole_span(texture: &MipMap, g: &Matrix3<f64>, i0: usize, j: usize, out: &mut [f32]) {
    let (u, v) = (i0 as f64 + 0.5, j as f64 + 0.5);
    let mut hx = g[(0, 0)] * u + g[(0, 1)] * v + g[(0, 2)];
    let mut hy = g[(1, 0)] * u + g[(1, 1)] * v + g[(1, 2)];
    let mut hz = g[(2, 0)] * u + g[(2, 1)] * v + g[(2, 2)];
    let columns = Columns {
        u: [g[(0, 0)], g[(1, 0)], g[(2, 0)]],
        v: [g[(0, 1)], g[(1, 1)], g[(2, 1)]],
    };
    let [gx, gy, gz] = columns.u;
    let mut chunks = out.chunks_exact_mut(LANES);
    for chunk in &mut chunks {
        let (mut ax, mut ay, mut az) = ([0.0; LANES], [0.0; LANES], [0.0; LANES]);
        for k in 0..LANES {
            (ax[k], ay[k], az[k]) = (hx, hy, hz);
            hx += gx;
            hy += gy;
            hz += gz;
        }
        let (mut x, mut y, mut w) = ([0.0; LANES], [0.0; LANES], [0.0; LANES]);
        for k in 0..LANES {
            w[k] = 1.0 / az[k];
            (x[k], y[k]) = (ax[k] * w[k], ay[k] * w[k]);
        }
        let chunk: &mut [f32; LANES] = chunk.try_into().expect("a chunk of LANES");
        let last = LANES - 1;
        // `h3` keeps its sign along the group: it is affine in `u` and has it at both ends.
        if az[0] * az[last] > 0.0
            && texture.reads_finest(
                columns.footprint2_bound((x[0], y[0], w[0]), (x[last], y[last], w[last])),
            )
        {
            texture.sample_finest_lanes(&x, &y, chunk);
        } else {
            let mut footprint2 = [0.0; LANES];
            for k in 0..LANES {
                footprint2[k] = columns.footprint2(x[k], y[k], w[k]);
            }
            texture.sample_lanes(&x, &y, &footprint2, chunk);
        }
    }
    for o in chunks.into_remainder() {
        let w = 1.0 / hz;
        let (x, y) = (hx * w, hy * w);
        *o = texture.sample(x, y, columns.footprint2(x, y, w));
        hx += gx;
        hy += gy;
        hz += gz;
    }
}

/// The grey levels of the pixels of `rays` (unit, camera frame) and angular sizes `angles`
/// that see the plane of `texture` through a distorting lens, `m` its map from rays (module
/// doc), into `out`: [`LANES`] pixels at a time, then one by one.
#[inline]
fn ray_span(
    texture: &MipMap,
    m: &PlaneMap,
    rays: &[Vector3<f64>],
    angles: &[f32],
    out: &mut [f32],
) {
    let mut chunks = out.chunks_exact_mut(LANES);
    let (mut rays, mut angles) = (rays.chunks_exact(LANES), angles.chunks_exact(LANES));
    for ((chunk, rays), angles) in (&mut chunks).zip(&mut rays).zip(&mut angles) {
        let (mut x, mut y, mut footprint2) = ([0.0; LANES], [0.0; LANES], [0.0; LANES]);
        for k in 0..LANES {
            (x[k], y[k], footprint2[k]) = m.at_ray(&rays[k], angles[k]);
        }
        let chunk: &mut [f32; LANES] = chunk.try_into().expect("a chunk of LANES");
        texture.sample_lanes(&x, &y, &footprint2, chunk);
    }
    let rest = chunks.into_remainder().iter_mut();
    for ((o, r), &angle) in rest.zip(rays.remainder()).zip(angles.remainder()) {
        let (x, y, footprint2) = m.at_ray(r, angle);
        *o = texture.sample(x, y, footprint2);
    }
}

/// The `u` and `v` columns of a plane's map from pixels, `g_u = dh/du` and `g_v = dh/dv`.
#[derive(Debug, Clone, Copy)]
struct Columns {
    u: [f64; 3],
    v: [f64; 3],
}

impl Columns {
    /// The square of the footprint of the pixel at flat `(x, y)` whose `h3` is `1 / w`: the
    /// larger of `|dq/du|^2` and `|dq/dv|^2`, `dq/du = (g1u - x g3u, g2u - y g3u) w` (and the
    /// same for `v`).
    #[inline(always)]
    fn footprint2(&self, x: f64, y: f64, w: f64) -> f64 {
        let (xu, yu) = (self.u[0] - x * self.u[2], self.u[1] - y * self.u[2]);
        let (xv, yv) = (self.v[0] - x * self.v[2], self.v[1] - y * self.v[2]);
        (xu * xu + yu * yu).max(xv * xv + yv * yv) * w * w
    }

    /// At least [`Columns::footprint2`] of every pixel of a row between the pixels at
    /// `(x, y, w)` `a` and `b`, where `h3` keeps its sign between them. Along a row `x` and `y`
    /// are monotonic (ratios of affine functions without a pole), so each of `g1u - x g3u`,
    /// `g2u - y g3u`, ... (affine in `x` or `y`) is largest in size at an end, and `|w| = 1 /
    /// |h3|` is largest at the end nearer `h3`'s zero.
    #[inline(always)]
    fn footprint2_bound(&self, a: (f64, f64, f64), b: (f64, f64, f64)) -> f64 {
        let reach = |g: f64, g3: f64, s: f64, t: f64| (g - s * g3).abs().max((g - t * g3).abs());
        let square = |z: f64| z * z;
        let along = |c: &[f64; 3]| {
            square(reach(c[0], c[2], a.0, b.0)) + square(reach(c[1], c[2], a.1, b.1))
        };
        along(&self.u).max(along(&self.v)) * square(a.2.abs().max(b.2.abs()))
    }
}

impl PlaneMap {
    /// The flat coordinates `(x, y)` of the point the unit ray `r` of a pixel of angular size
    /// `angle` meets, and the square of its footprint: the distance along the ray `d / (n . r)`
    /// times the angle, stretched by `1 / cos(incidence)`.
    #[inline(always)]
    fn at_ray(&self, r: &Vector3<f64>, angle: f32) -> (f64, f64, f64) {
        let h = self.g * r;
        let (x, y) = (h.x / h.z, h.y / h.z);
        let cos2 = h.z * h.z;
        let footprint = angle as f64 * self.distance / cos2;
        (x, y, footprint * footprint)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Twist;
    use crate::model::{Pattern, Texture};
    use nalgebra::Vector3;
    use rand::Rng;

    /// A span's grey levels one pixel at a time: each pixel's map, footprint and sample (the
    /// module's definitions, nothing shared with the lanes).
    fn span_one_by_one(texture: &MipMap, g: &Matrix3<f64>, i0: usize, j: usize, out: &mut [f32]) {
        let (u, v) = (i0 as f64 + 0.5, j as f64 + 0.5);
        let (gu, gv) = (g.column(0).into_owned(), g.column(1).into_owned());
        // The same sums as the span's: `h` stepped by `g_u` along the row.
        let mut h = Vector3::new(
            g[(0, 0)] * u + g[(0, 1)] * v + g[(0, 2)],
            g[(1, 0)] * u + g[(1, 1)] * v + g[(1, 2)],
            g[(2, 0)] * u + g[(2, 1)] * v + g[(2, 2)],
        );
        for o in out {
            let w = 1.0 / h.z;
            let (x, y) = (h.x * w, h.y * w);
            let (xu, yu) = (gu.x - x * gu.z, gu.y - y * gu.z);
            let (xv, yv) = (gv.x - x * gv.z, gv.y - y * gv.z);
            *o = texture.sample(x, y, (xu * xu + yu * yu).max(xv * xv + yv * yv) * w * w);
            h.x += gu.x;
            h.y += gu.y;
            h.z += gu.z;
        }
    }

    /// The spans of textured planes, seen from random poses near and far, head-on
    /// and grazing, equal their pixels sampled one by one, bit for bit.
    #[test]
    fn a_span_is_its_pixels_sampled_one_by_one() {
        let intrinsics = crate::geometry::Intrinsics {
            width: 640,
            height: 480,
            fx: 800.0,
            fy: 800.0,
            cx: 320.0,
            cy: 240.0,
        };
        let true_camera = TrueCamera::new(intrinsics);
        let plane = |vertices: [[f64; 3]; 4], pattern: Pattern, scale_m: f64| Plane {
            name: "P".into(),
            polygon: crate::geometry::Polygon::new(
                vertices.iter().map(|v| Vector3::from(*v)).collect(),
            )
            .unwrap(),
            two_sided: false,
            features: 0..0,
            texture: Texture::Pattern {
                pattern,
                scale_m,
                contrast: 0.8,
                seed: 2,
            },
        };
        // Three of paper-fig4's patches and a wall seen at a slant.
        let planes = [
            plane(
                [
                    [0.12, -0.24, 1.1],
                    [0.34, -0.24, 1.0],
                    [0.34, -0.02, 1.0],
                    [0.12, -0.02, 1.1],
                ],
                Pattern::Blobs,
                0.03,
            ),
            plane(
                [
                    [-0.34, 0.02, 0.95],
                    [-0.12, 0.02, 0.95],
                    [-0.12, 0.24, 1.15],
                    [-0.34, 0.24, 1.15],
                ],
                Pattern::Checker,
                0.025,
            ),
            plane(
                [
                    [0.12, 0.02, 1.0],
                    [0.34, 0.02, 1.044],
                    [0.34, 0.24, 1.077],
                    [0.12, 0.24, 1.033],
                ],
                Pattern::Noise,
                0.015,
            ),
            plane(
                [
                    [-1.0, -0.5, 0.5],
                    [-1.0, 0.5, 0.5],
                    [-0.2, 0.5, 3.0],
                    [-0.2, -0.5, 3.0],
                ],
                Pattern::Noise,
                0.05,
            ),
        ];
        let goal = Pose::identity();
        let mut camera = Camera::new(true_camera, &planes, Photometric::default(), 1);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
        let (mut finest, mut coarser) = (0, 0);
        for _ in 0..60 {
            let twist = Twist::new(
                Vector3::from_fn(|_, _| rng.gen_range(-1.0..1.0))
                    .component_mul(&Vector3::new(0.3, 0.3, 3.0)),
                Vector3::from_fn(|_, _| rng.gen_range(-1.2..1.2)),
            );
            let pose = goal * exp_se3(&twist);
            camera.surfaces.prepare(&true_camera, &pose);
            for (texture, g) in camera
                .surfaces
                .textures
                .iter()
                .zip(&camera.surfaces.pixel_maps)
            {
                for _ in 0..20 {
                    let (i0, j) = (rng.gen_range(0..600), rng.gen_range(0..480));
                    let n = rng.gen_range(1..200);
                    let (mut got, mut want) = (vec![0.0; n], vec![0.0; n]);
                    pinhole_span(texture, g, i0, j, &mut got);
                    span_one_by_one(texture, g, i0, j, &mut want);
                    for (k, (a, b)) in got.iter().zip(&want).enumerate() {
                        assert!(
                            a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()),
                            "pixel {} of row {j}: {a} vs {b}",
                            i0 + k
                        );
                    }
                    // Which way the groups went: below a texel (the finest level alone) or not.
                    let columns = Columns {
                        u: [g[(0, 0)], g[(1, 0)], g[(2, 0)]],
                        v: [g[(0, 1)], g[(1, 1)], g[(2, 1)]],
                    };
                    let h = g * Vector3::new(i0 as f64 + 0.5, j as f64 + 0.5, 1.0);
                    let w = 1.0 / h.z;
                    if texture.reads_finest(columns.footprint2(h.x * w, h.y * w, w)) {
                        finest += 1;
                    } else {
                        coarser += 1;
                    }
                }
            }
        }
        assert!(finest > 500 && coarser > 500, "{finest} {coarser}");
    }

    /// The bound holds over every pixel between its two ends, on random maps.
    #[test]
    fn the_footprint_bound_is_above_every_footprint_between_its_ends() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(8);
        for _ in 0..2_000 {
            let g = Matrix3::from_fn(|_, _| rng.gen_range(-1.0..1.0));
            let columns = Columns {
                u: [g[(0, 0)], g[(1, 0)], g[(2, 0)]],
                v: [g[(0, 1)], g[(1, 1)], g[(2, 1)]],
            };
            let (u0, v) = (rng.gen_range(-5.0..5.0), rng.gen_range(-5.0..5.0));
            let at = |u: f64| {
                let h = g * Vector3::new(u, v, 1.0);
                let w = 1.0 / h.z;
                (h.x * w, h.y * w, w, h.z)
            };
            let length = rng.gen_range(0.1..3.0);
            let (a, b) = (at(u0), at(u0 + length));
            if a.3 * b.3 <= 0.0 {
                continue;
            }
            let bound = columns.footprint2_bound((a.0, a.1, a.2), (b.0, b.1, b.2));
            for k in 0..=50 {
                let p = at(u0 + length * k as f64 / 50.0);
                let f = columns.footprint2(p.0, p.1, p.2);
                assert!(f <= bound * (1.0 + 1e-9), "{f} > {bound}");
            }
        }
    }

    #[test]
    fn a_grey_level_is_the_irradiance_clamped_then_rounded_half_up() {
        let reference = |v: f32| (v.clamp(0.0, 255.0) + 0.5) as i32 as u8;
        let mut values = vec![
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            -0.0,
            1e30,
            -1e30,
        ];
        for i in -1000..=300_000 {
            let v = i as f32 / 1000.0;
            values.extend([
                v,
                f32::from_bits(v.to_bits() + 1),
                f32::from_bits(v.to_bits().wrapping_sub(1)),
            ]);
        }
        for h in 0..=256 {
            let v = h as f32 - 0.5;
            values.extend([
                v,
                f32::from_bits(v.to_bits() + 1),
                f32::from_bits(v.to_bits() - 1),
            ]);
        }
        for v in values {
            assert_eq!(grey(v), reference(v), "{v}");
        }
    }

    /// Developing an image band by band draws the same noise for the same pixels as developing
    /// it at once, whatever the width (a band's pixels are a multiple of four).
    #[test]
    fn developing_by_bands_gives_the_image_developed_at_once() {
        let normals = normal_table();
        let development = Development {
            gain: 1.1,
            shot: 0.03,
            read2: 2.0,
        };
        for (width, height) in [(640, 9), (637, 11), (3, 5)] {
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
            let irradiance: Vec<f32> = (0..width * height)
                .map(|_| rng.gen_range(-20.0..300.0))
                .collect();
            let (mut whole, mut banded) = (vec![0u8; width * height], vec![0u8; width * height]);
            development.apply(
                &mut Xoshiro256PlusPlus::seed_from_u64(9),
                &normals,
                &irradiance,
                &mut whole,
            );
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(9);
            for (e, o) in irradiance
                .chunks(BAND_ROWS * width)
                .zip(banded.chunks_mut(BAND_ROWS * width))
            {
                development.apply(&mut rng, &normals, e, o);
            }
            assert_eq!(whole, banded, "{width} x {height}");
            assert!(whole.iter().any(|&v| v != whole[0]));
        }
    }

    #[test]
    fn a_span_ends_where_its_plane_does() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(4);
        for _ in 0..2_000 {
            let width = rng.gen_range(1..700);
            let mut row = Vec::with_capacity(width);
            while row.len() < width {
                let id = rng.gen_range(0..4u16);
                let run = rng.gen_range(1..60).min(width - row.len());
                row.extend(std::iter::repeat_n(id, run));
            }
            let i = rng.gen_range(0..width);
            let want = row[i..]
                .iter()
                .position(|&s| s != row[i])
                .map_or(width, |n| i + n);
            assert_eq!(span_end(&row, i), want);
        }
    }
}
