//! The region tracker on images (`[sensor] kind = "esm"`): every frame rendered ([`Camera`]),
//! each plane's homography from the goal image to the frame aligned on its region's
//! intensities by the efficient second-order minimisation (ESM, Benhimane and Malis, 2004),
//! started from the previous frame's; the features of a plane are then its goal pixels carried
//! by that homography, and the laws see them as any tracker's.
//!
//! The model, plane by plane: template pixels `p` of the clean goal image `T` (a regular grid
//! over the plane's region, away from its border), each with its ray's pinhole coordinates
//! `m = D^-1(K^-1 p)` through the true lens (`D` the identity for a pinhole; servo's pixel
//! coordinates, the top-left pixel's centre at `(0.5, 0.5)`); the frame `I`; the homography `H`
//! from the goal's pinhole coordinates to the frame's (a plane's rays map by a homography
//! whatever the lens), so that `p` lands at `q = K D(pi(H m))`; and an affine change of
//! illumination `(a, b)`. The residual `r(p) = I(q) - a T(p) - b` is minimised (the
//! illumination on the clean template's side, so that the frame's noise does not shrink the
//! gain) over `H <- H N^-1 exp(sum_k x_k A_k) N` (`A_k` the eight generators of sl(3), so
//! `det H` stays 1; `N` moves the template's centroid to 0 and scales its RMS radius `s` to 1)
//! and `a <- a + x_9`, `b <- b + x_10`. ESM's Jacobian averages the warped frame's gradient and
//! the template's, `J_k = s (grad_m I_w + a grad_m T) / 2 . d_k` (`grad_m I_w = grad I(q)
//! dq/dm` of the warped frame, `grad_m T = grad T(p) K dD/dm` of the template, `d_k` the motion
//! of the normalised point under `A_k`): the Gauss-Newton step on it converges quadratically
//! without the Hessian's second derivatives. `I` and its gradient are those of the bilinear
//! interpolant (its four pixels), the template's gradient its central differences. Pixels
//! whose warped position leaves the image, or lands where the renderer shows another surface
//! (the simulator's knowledge that the region is occluded there), are left out.
//!
//! A plane starts at its true homography in the first frame that shows `min_visible` of its
//! template (as a detection against the goal image would place it) and is then only tracked.
//! It is lost, for good unless `redetect`, when fewer than `min_visible` of its template pixels
//! are seen, when the aligned frame and its template correlate by less than `min_correlation`
//! (zero-mean normalised cross-correlation, blind to the gain and bias and to the texture's
//! contrast), or when the step fails (a singular system, a non-finite homography). With
//! `redetect`, a lost plane starts again at its true homography once `min_visible` of its
//! template is seen.
//!
//! Each feature is measured while its plane is tracked, its point is seen (not out of view or
//! hidden) and its carried pixel `K D(pi(H m*))` lies in the image. A plane's carried points
//! are consistent with one homography by construction: the paper's reprojection weight sees no
//! error on them, while the determinant and area weights apply as on any tracker's points.

use super::photo::{Camera, Shutter};
use super::sensor::{Frame, Sensor, SensorImage};
use super::{Sight, Viewpoint, World};
use crate::geometry::{Normalized, Pixel, Pose};
use crate::model::{EsmParams, Plane, TrueCamera};
use nalgebra::{Matrix2, Matrix3, SMatrix, SVector, Vector3};

/// The unknowns of one plane's step: eight of the homography, the illumination's gain and bias.
const UNKNOWNS: usize = 10;

/// A template pixel keeps this many pixels of its own plane on every side (its gradient's
/// neighbours and a margin from the region's border).
const MARGIN: i64 = 2;

/// The step is converged when it moves the template by less than this, pixels (RMS radius
/// times the geometric step's norm).
const CONVERGED_PX: f64 = 1e-3;

/// One pixel of a plane's template.
#[derive(Debug, Clone, Copy)]
struct TemplatePixel {
    /// The pinhole coordinates `m = D^-1(K^-1 p)` of its centre's ray.
    mu: f64,
    mv: f64,
    /// Its template coordinates, `N m`.
    un: f64,
    vn: f64,
    /// Its grey level, and its gradient with respect to `m` (central differences in pixels,
    /// times `dp/dm = K dD/dm`).
    grey: f64,
    gu: f64,
    gv: f64,
}

/// A plane's template: its pixels and its normalisation `N` (centroid and RMS radius of their
/// pinhole coordinates).
#[derive(Debug, Clone, Default)]
struct Template {
    pixels: Vec<TemplatePixel>,
    centre: (f64, f64),
    scale: f64,
    /// The RMS radius in pixels (`scale` times the mean focal length).
    scale_px: f64,
}

/// A plane's tracked state.
#[derive(Debug, Clone, Copy)]
struct Alignment {
    /// The goal's pinhole coordinates to the frame's, `det = 1`.
    h: Matrix3<f64>,
    /// The illumination's gain and bias.
    gain: f64,
    bias: f64,
}

/// The outcome of aligning one plane on a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Aligned {
    /// Converged or out of iterations, its template and frame correlated by at least
    /// `min_correlation`.
    Kept {
        /// Its RMS residual, grey levels.
        rms: f64,
        /// The zero-mean normalised cross-correlation of the warped frame and the template.
        correlation: f64,
        /// Iterations taken.
        iterations: usize,
    },
    /// Too little of its template seen.
    Unseen,
    /// Its template and frame correlated by less than `min_correlation`.
    Uncorrelated(f64),
    /// A singular system or a non-finite homography.
    Failed,
}

/// The region tracker of `[sensor] kind = "esm"`.
pub struct EsmTracker {
    shutter: Shutter,
    true_camera: TrueCamera,
    planes: Vec<Plane>,
    params: EsmParams,
    /// The frame being aligned on, and its smoothed grey levels (and a buffer for them).
    frame: Vec<u8>,
    smooth: Vec<f32>,
    scratch: Vec<u16>,
    width: usize,
    height: usize,
    templates: Vec<Template>,
    /// Per plane, its alignment (`None`: not tracked).
    alignments: Vec<Option<Alignment>>,
    /// Per plane, how its last alignment ended.
    outcomes: Vec<Option<Aligned>>,
    /// Per plane, whether it was ever started (a plane starts once, unless `redetect`).
    acquired: Vec<bool>,
    /// Per feature, its plane, and the pinhole coordinates of its pixel in the goal image.
    plane_of: Vec<usize>,
    goal_ray: Vec<Option<Normalized>>,
    world_from_goal: Pose,
    /// Per feature, whether it was measured at the last frame, and whether it was lost on it.
    measured: Vec<bool>,
    lost: Vec<bool>,
    view: Viewpoint,
}

impl std::fmt::Debug for EsmTracker {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EsmTracker")
            .field("params", &self.params)
            .field("frames", &self.shutter.frames())
            .finish_non_exhaustive()
    }
}

impl EsmTracker {
    /// A tracker of `features` features on `planes` seen through `camera`, one image
    /// every `period_s` seconds, the noise seeded by `seed`.
    pub fn new(
        camera: TrueCamera,
        planes: &[Plane],
        features: usize,
        params: EsmParams,
        period_s: f64,
        seed: u64,
    ) -> Self {
        let mut plane_of = vec![0; features];
        for (i, p) in planes.iter().enumerate() {
            for f in p.features.clone() {
                plane_of[f] = i;
            }
        }
        let (width, height) = (camera.width as usize, camera.height as usize);
        Self {
            shutter: Shutter::new(
                Camera::new(camera, planes, params.photometric, seed),
                period_s,
            ),
            true_camera: camera,
            planes: planes.to_vec(),
            params,
            frame: vec![0; width * height],
            smooth: vec![0.0; width * height],
            scratch: vec![0; width * height],
            width,
            height,
            templates: vec![Template::default(); planes.len()],
            alignments: vec![None; planes.len()],
            outcomes: vec![None; planes.len()],
            acquired: vec![false; planes.len()],
            plane_of,
            goal_ray: vec![None; features],
            world_from_goal: Pose::identity(),
            measured: vec![false; features],
            lost: vec![false; features],
            view: Viewpoint::default(),
        }
    }

    /// How each plane's last alignment ended (`None`: not tracked at the last frame).
    pub fn outcomes(&self) -> &[Option<Aligned>] {
        &self.outcomes
    }

    /// Plane `i`'s homography from the goal's pinhole coordinates to the last frame's, if
    /// tracked.
    pub fn homography(&self, i: usize) -> Option<Matrix3<f64>> {
        self.alignments[i].map(|a| a.h)
    }

    /// Plane `i`'s true homography from the goal's pinhole coordinates to those of the view
    /// from `wTc`, `det = 1`: `R + t n^T / d`, `(R, t)` the camera from the goal and
    /// `n . P = d` the plane in the goal's frame.
    pub fn true_homography(&self, i: usize, world_from_camera: &Pose) -> Matrix3<f64> {
        let (n, d) = self.planes[i].in_camera(&self.world_from_goal);
        let camera_from_goal = world_from_camera.inverse() * self.world_from_goal;
        let r = camera_from_goal.rotation.to_rotation_matrix().into_inner();
        let t = camera_from_goal.translation.vector;
        unit_determinant(r + t * n.transpose() / d)
    }

    /// The frame's pixel where the homography `h` (pinhole coordinates) carries the goal pixel
    /// `px`: `K D(pi(h D^-1(K^-1 px)))` through the true lens.
    pub fn carry(&self, h: &Matrix3<f64>, px: &Pixel) -> Option<Pixel> {
        let m = self.true_camera.ray_of(px)?;
        self.carry_ray(h, &m)
    }

    /// The frame's pixel of the goal's pinhole point `m` carried by `h`.
    fn carry_ray(&self, h: &Matrix3<f64>, m: &Normalized) -> Option<Pixel> {
        self.true_camera
            .image_of(&(h * Vector3::new(m.x, m.y, 1.0)))
    }

    /// The share of plane `i`'s template that `h` carries onto the frame's pixels of that
    /// plane.
    fn seen_share(&self, i: usize, h: &Matrix3<f64>, seen: &[u16]) -> f64 {
        let t = &self.templates[i];
        if t.pixels.is_empty() {
            return 0.0;
        }
        let id = i as u16 + 1;
        let inside = t
            .pixels
            .iter()
            .filter(|p| self.lands(h, p.mu, p.mv, id, seen).is_some())
            .count();
        inside as f64 / t.pixels.len() as f64
    }

    /// Where `h` carries the goal's pinhole point `(u, v)` in the frame, if its bilinear cell
    /// lies in the image and the renderer shows plane `id` there.
    fn lands(&self, h: &Matrix3<f64>, u: f64, v: f64, id: u16, seen: &[u16]) -> Option<Landing> {
        let w = h[(2, 0)] * u + h[(2, 1)] * v + h[(2, 2)];
        if w.is_nan() || w <= 0.0 {
            return None;
        }
        let m = Normalized::new(
            (h[(0, 0)] * u + h[(0, 1)] * v + h[(0, 2)]) / w,
            (h[(1, 0)] * u + h[(1, 1)] * v + h[(1, 2)]) / w,
        );
        let (q, dq_dm) = pixel_of(&self.true_camera, &m);
        let (qu, qv) = (q.x, q.y);
        // The array's coordinates: pixel centres at integers.
        let (x, y) = (qu - 0.5, qv - 0.5);
        if !(x >= 0.0 && y >= 0.0 && x < (self.width - 1) as f64 && y < (self.height - 1) as f64) {
            return None;
        }
        let (x0, y0) = (x as usize, y as usize);
        let (cu, cv) = (qu as usize, qv as usize);
        if seen[cv * self.width + cu] != id {
            return None;
        }
        Some(Landing {
            mu: m.x,
            mv: m.y,
            w,
            dq_dm,
            cell: y0 * self.width + x0,
            fx: x - x0 as f64,
            fy: y - y0 as f64,
        })
    }

    /// Aligns plane `i` on the frame from `start`: Gauss-Newton steps on ESM's Jacobian, each
    /// halved (at most [`HALVINGS`] times) while it does not lower the residual, until a step
    /// moves the template by less than [`CONVERGED_PX`]; where no halving of ESM's step lowers
    /// it, on the cost's own Jacobian from the best alignment met, until that fails too.
    fn align(&self, i: usize, start: Alignment, seen: &[u16]) -> (Aligned, Alignment) {
        let t = &self.templates[i];
        let least = (self.params.min_visible * t.pixels.len() as f64).max(1.0);
        let mut a = start;
        // The best alignment met, its fit, and the step taken from it.
        let mut best: Option<(Fit, Alignment)> = None;
        let mut step = SVector::<f64, UNKNOWNS>::zeros();
        let mut halvings = 0;
        let mut jacobian = Jacobian::Esm;
        for iteration in 0..self.params.iterations {
            let (fit, jtj, jtr) = self.evaluate(i, &a, seen, jacobian);
            if (fit.count as f64) < least {
                return (Aligned::Unseen, a);
            }
            if let Some((b, from)) = best.filter(|(b, _)| fit.rms >= b.rms) {
                // ESM's step is not the cost's own Gauss-Newton step (half its Jacobian is the
                // template's): near the optimum it can overshoot and cycle.
                halvings += 1;
                step *= 0.5;
                if halvings > HALVINGS || t.scale_px * step.fixed_rows::<8>(0).norm() < CONVERGED_PX
                {
                    if jacobian == Jacobian::Esm {
                        // Where ESM's direction does not descend (a faint texture under noise),
                        // the cost's own Gauss-Newton steps go on from the best alignment.
                        (jacobian, a, best, halvings) = (Jacobian::GaussNewton, from, None, 0);
                        continue;
                    }
                    return self.judge(b, iteration, from);
                }
                match apply(t, &from, &step) {
                    Some(next) => a = next,
                    None => return (Aligned::Failed, a),
                }
                continue;
            }
            // The cost's own steps converge at first order only: they stop once a step gains
            // less than [`GAINED`] of the residual.
            let gained = best.map_or(f64::INFINITY, |(b, _)| (b.rms - fit.rms) / b.rms);
            if jacobian == Jacobian::GaussNewton && gained < GAINED {
                return self.judge(fit, iteration + 1, a);
            }
            best = Some((fit, a));
            halvings = 0;
            let Some(chol) = jtj.cholesky() else {
                return (Aligned::Failed, a);
            };
            step = -chol.solve(&jtr);
            if t.scale_px * step.fixed_rows::<8>(0).norm() < CONVERGED_PX {
                return self.judge(fit, iteration + 1, a);
            }
            match apply(t, &a, &step) {
                Some(next) => a = next,
                None => return (Aligned::Failed, a),
            }
        }
        match best {
            Some((fit, from)) => self.judge(fit, self.params.iterations, from),
            None => (Aligned::Failed, a),
        }
    }

    /// Plane `i`'s fit at `a` and its normal equations `J^T J`, `J^T r` on `jacobian`.
    fn evaluate(
        &self,
        i: usize,
        a: &Alignment,
        seen: &[u16],
        jacobian: Jacobian,
    ) -> (
        Fit,
        SMatrix<f64, UNKNOWNS, UNKNOWNS>,
        SVector<f64, UNKNOWNS>,
    ) {
        let t = &self.templates[i];
        let id = i as u16 + 1;
        let (frame, width, h) = (&self.smooth, self.width, &a.h);
        let mut jtj = SMatrix::<f64, UNKNOWNS, UNKNOWNS>::zeros();
        let mut jtr = SVector::<f64, UNKNOWNS>::zeros();
        let mut sums = Sums::default();
        for p in &t.pixels {
            let Some(l) = self.lands(h, p.mu, p.mv, id, seen) else {
                continue;
            };
            let grey = |k: usize| f64::from(frame[k]);
            let (i00, i10) = (grey(l.cell), grey(l.cell + 1));
            let (i01, i11) = (grey(l.cell + width), grey(l.cell + width + 1));
            let top = i00 + l.fx * (i10 - i00);
            let bottom = i01 + l.fx * (i11 - i01);
            let value = top + l.fy * (bottom - top);
            let iu = (1.0 - l.fy) * (i10 - i00) + l.fy * (i11 - i01);
            let iv = bottom - top;
            // The warped frame's gradient in the goal's pinhole coordinates:
            // grad I (dq/dm') (dm'/dm), `m' = pi(H m)`.
            let j = &l.dq_dm;
            let (su, sv) = (
                iu * j[(0, 0)] + iv * j[(1, 0)],
                iu * j[(0, 1)] + iv * j[(1, 1)],
            );
            let (a00, a01) = (
                (h[(0, 0)] - l.mu * h[(2, 0)]) / l.w,
                (h[(0, 1)] - l.mu * h[(2, 1)]) / l.w,
            );
            let (a10, a11) = (
                (h[(1, 0)] - l.mv * h[(2, 0)]) / l.w,
                (h[(1, 1)] - l.mv * h[(2, 1)]) / l.w,
            );
            let (wu, wv) = (su * a00 + sv * a10, su * a01 + sv * a11);
            let (gu, gv) = match jacobian {
                // The mean of the two gradients, the template's with the current gain.
                Jacobian::Esm => (
                    0.5 * t.scale * (wu + a.gain * p.gu),
                    0.5 * t.scale * (wv + a.gain * p.gv),
                ),
                Jacobian::GaussNewton => (t.scale * wu, t.scale * wv),
            };
            let (x, y) = (p.un, p.vn);
            // Motion of the normalised point under each generator of sl(3).
            let row: [f64; UNKNOWNS] = [
                gu,
                gv,
                gu * y,
                gv * x,
                gu * x - gv * y,
                -gu * x - 2.0 * gv * y,
                -(gu * x + gv * y) * x,
                -(gu * x + gv * y) * y,
                -p.grey,
                -1.0,
            ];
            let r = value - a.gain * p.grey - a.bias;
            for j in 0..UNKNOWNS {
                jtr[j] += row[j] * r;
                for k in j..UNKNOWNS {
                    jtj[(j, k)] += row[j] * row[k];
                }
            }
            sums.add(value, p.grey, r);
        }
        for j in 0..UNKNOWNS {
            for k in 0..j {
                jtj[(j, k)] = jtj[(k, j)];
            }
        }
        (sums.fit(), jtj, jtr)
    }

    /// A finished alignment, kept if its template and frame correlate by `min_correlation`.
    fn judge(&self, fit: Fit, iterations: usize, a: Alignment) -> (Aligned, Alignment) {
        if fit.correlation >= self.params.min_correlation {
            (
                Aligned::Kept {
                    rms: fit.rms,
                    correlation: fit.correlation,
                    iterations,
                },
                a,
            )
        } else {
            (Aligned::Uncorrelated(fit.correlation), a)
        }
    }
}

/// Most halvings of one step.
const HALVINGS: usize = 4;

/// A step on the cost's own Jacobian that lowers the RMS residual by less than this share of
/// it ends the alignment.
const GAINED: f64 = 1e-3;

/// The Jacobian a step is taken on.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Jacobian {
    /// ESM's: the mean of the warped frame's gradient and the template's.
    Esm,
    /// The cost's own: the warped frame's gradient alone (first order, but a descent
    /// direction).
    GaussNewton,
}

/// How well a plane's template matches the frame at an alignment.
#[derive(Debug, Clone, Copy)]
struct Fit {
    /// Root-mean-square residual `I - a T - b`, grey levels.
    rms: f64,
    /// Zero-mean normalised cross-correlation of the warped frame and the template.
    correlation: f64,
    /// Template pixels seen.
    count: usize,
}

/// Running sums of a fit.
#[derive(Debug, Clone, Copy, Default)]
struct Sums {
    n: f64,
    i: f64,
    t: f64,
    ii: f64,
    tt: f64,
    it: f64,
    rr: f64,
}

impl Sums {
    fn add(&mut self, i: f64, t: f64, r: f64) {
        self.n += 1.0;
        (self.i, self.t) = (self.i + i, self.t + t);
        (self.ii, self.tt, self.it) = (self.ii + i * i, self.tt + t * t, self.it + i * t);
        self.rr += r * r;
    }

    fn fit(&self) -> Fit {
        let n = self.n.max(1.0);
        let vi = n * self.ii - self.i * self.i;
        let vt = n * self.tt - self.t * self.t;
        let correlation = if vi > 0.0 && vt > 0.0 {
            (n * self.it - self.i * self.t) / (vi * vt).sqrt()
        } else {
            0.0
        };
        Fit {
            rms: (self.rr / n).sqrt(),
            correlation,
            count: self.n as usize,
        }
    }
}

/// `a` moved by the step `x`: `H N^-1 exp(sum x_k A_k) N`, the gain and bias by `x_9`, `x_10`
/// (`None` if the homography is not finite).
fn apply(t: &Template, a: &Alignment, x: &SVector<f64, UNKNOWNS>) -> Option<Alignment> {
    let generator = Matrix3::new(x[4], x[2], x[0], x[3], -x[4] - x[5], x[1], x[6], x[7], x[5]);
    let (s, (cu, cv)) = (t.scale, t.centre);
    let n = Matrix3::new(1.0 / s, 0.0, -cu / s, 0.0, 1.0 / s, -cv / s, 0.0, 0.0, 1.0);
    let n_inv = Matrix3::new(s, 0.0, cu, 0.0, s, cv, 0.0, 0.0, 1.0);
    let h = unit_determinant(a.h * n_inv * generator.exp() * n);
    h.iter().all(|v| v.is_finite()).then_some(Alignment {
        h,
        gain: a.gain + x[8],
        bias: a.bias + x[9],
    })
}

/// Where a template pixel lands in the frame: its pinhole coordinates `(mu, mv)`, the
/// homogeneous scale `w`, the Jacobian of the pixel with respect to `m`, the top-left pixel of
/// its bilinear cell and its fractions.
#[derive(Debug, Clone, Copy)]
struct Landing {
    mu: f64,
    mv: f64,
    w: f64,
    dq_dm: Matrix2<f64>,
    cell: usize,
    fx: f64,
    fy: f64,
}

/// `grey` smoothed by the binomial kernel `[1 4 6 4 1] / 16` along rows and columns (a Gaussian
/// of standard deviation 1 pixel, edges clamped) into `out`, through `scratch`. The frame's
/// noise is then correlated between neighbours, so a bilinear sample's noise variance hardly
/// depends on where in its cell it falls: unsmoothed, it is four times lower at a cell's centre
/// than on a pixel, which pulls a weakly textured plane's alignment towards half-pixel shifts.
fn smooth(grey: &[u8], out: &mut [f32], scratch: &mut [u16], width: usize) {
    let height = grey.len() / width;
    // In integers, exactly: a row's sums are at most 16 x 255, a column's of them 256 x 255.
    for (row, dst) in grey
        .chunks_exact(width)
        .zip(scratch.chunks_exact_mut(width))
    {
        let at = |x: isize| u16::from(row[x.clamp(0, width as isize - 1) as usize]);
        let tap = |x: isize| at(x - 2) + at(x + 2) + 4 * (at(x - 1) + at(x + 1)) + 6 * at(x);
        for x in (0..2).chain(width.saturating_sub(2)..width) {
            dst[x] = tap(x as isize);
        }
        if width > 4 {
            for (d, w) in dst[2..width - 2].iter_mut().zip(row.windows(5)) {
                let w: [u16; 5] = std::array::from_fn(|k| u16::from(w[k]));
                *d = w[0] + w[4] + 4 * (w[1] + w[3]) + 6 * w[2];
            }
        }
    }
    for (y, dst) in out.chunks_exact_mut(width).enumerate() {
        let row = |k: isize| {
            let r = (y as isize + k).clamp(0, height as isize - 1) as usize;
            &scratch[r * width..(r + 1) * width]
        };
        let (r0, r1, r2, r3, r4) = (row(-2), row(-1), row(0), row(1), row(2));
        for x in 0..width {
            let sum = u32::from(r0[x])
                + u32::from(r4[x])
                + 4 * (u32::from(r1[x]) + u32::from(r3[x]))
                + 6 * u32::from(r2[x]);
            dst[x] = sum as f32 / 256.0;
        }
    }
}

/// The pixel `K D(m)` where `camera` images the pinhole point `m`, and its Jacobian
/// `dq/dm = K dD/dm` (`K`'s focal lengths; `dD/dm` the identity for a pinhole).
fn pixel_of(camera: &TrueCamera, m: &Normalized) -> (Pixel, Matrix2<f64>) {
    let (distorted, lens) = match camera.lens() {
        Some(l) => l.distort_with_jacobian(m),
        None => (*m, Matrix2::identity()),
    };
    (
        camera.to_pixel(&distorted),
        Matrix2::new(camera.fx, 0.0, 0.0, camera.fy) * lens,
    )
}

/// `h` scaled to determinant 1 (its sign kept when positive).
fn unit_determinant(h: Matrix3<f64>) -> Matrix3<f64> {
    let det = h.determinant();
    h / det.cbrt()
}

/// The template of each plane from the clean goal image `grey` and its plane buffer `seen`,
/// seen through `camera`: the pixels keeping [`MARGIN`] pixels of their own plane on every
/// side, on a grid of stride `ceil(sqrt(region / most))`, each with its ray's pinhole
/// coordinates and its gradient with respect to them.
fn templates(
    grey: &[f32],
    seen: &[u16],
    camera: &TrueCamera,
    planes: usize,
    most: usize,
) -> Vec<Template> {
    let width = camera.width as usize;
    let height = grey.len() / width;
    let (w, h) = (width as i64, height as i64);
    let inside = |x: i64, y: i64, id: u16| {
        x >= MARGIN
            && y >= MARGIN
            && x + MARGIN < w
            && y + MARGIN < h
            && (y - MARGIN..=y + MARGIN)
                .all(|j| (x - MARGIN..=x + MARGIN).all(|i| seen[(j * w + i) as usize] == id))
    };
    let at = |x: i64, y: i64| f64::from(grey[(y * w + x) as usize]);
    // A pixel's ray and its grey level's gradient with respect to the ray's pinhole
    // coordinates, `grad_p T K dD/dm`.
    let pixel = |x: i64, y: i64| -> Option<(f64, f64, f64, f64, f64)> {
        let m = camera.ray_of(&Pixel::new(x as f64 + 0.5, y as f64 + 0.5))?;
        let j = pixel_of(camera, &m).1;
        let (gu, gv) = (
            0.5 * (at(x + 1, y) - at(x - 1, y)),
            0.5 * (at(x, y + 1) - at(x, y - 1)),
        );
        Some((
            m.x,
            m.y,
            at(x, y),
            gu * j[(0, 0)] + gv * j[(1, 0)],
            gu * j[(0, 1)] + gv * j[(1, 1)],
        ))
    };
    (0..planes)
        .map(|plane| {
            let id = plane as u16 + 1;
            let region = (0..h)
                .flat_map(|y| (0..w).map(move |x| (x, y)))
                .filter(|&(x, y)| seen[(y * w + x) as usize] == id && inside(x, y, id))
                .count();
            if region == 0 {
                return Template::default();
            }
            let stride = ((region as f64 / most as f64).sqrt().ceil() as i64).max(1);
            let pixels: Vec<(f64, f64, f64, f64, f64)> = (0..h)
                .step_by(stride as usize)
                .flat_map(|y| (0..w).step_by(stride as usize).map(move |x| (x, y)))
                .filter(|&(x, y)| inside(x, y, id))
                .filter_map(|(x, y)| pixel(x, y))
                .collect();
            if pixels.is_empty() {
                return Template::default();
            }
            let n = pixels.len() as f64;
            let centre = (
                pixels.iter().map(|p| p.0).sum::<f64>() / n,
                pixels.iter().map(|p| p.1).sum::<f64>() / n,
            );
            let focal = 0.5 * (camera.fx + camera.fy);
            let scale = (pixels
                .iter()
                .map(|p| (p.0 - centre.0).powi(2) + (p.1 - centre.1).powi(2))
                .sum::<f64>()
                / n)
                .sqrt()
                .max(1.0 / focal);
            Template {
                pixels: pixels
                    .iter()
                    .map(|&(mu, mv, grey, gu, gv)| TemplatePixel {
                        mu,
                        mv,
                        un: (mu - centre.0) / scale,
                        vn: (mv - centre.1) / scale,
                        grey,
                        gu,
                        gv,
                    })
                    .collect(),
                centre,
                scale,
                scale_px: scale * focal,
            }
        })
        .collect()
}

impl Sensor for EsmTracker {
    /// The features' exact pixels at the goal, and each plane's template from the clean goal
    /// image (no noise, no motion).
    fn goal_image(&mut self, world: &World, world_from_goal: &Pose) -> Vec<Option<Pixel>> {
        self.world_from_goal = *world_from_goal;
        let mut clean = self.params.photometric;
        (clean.read_noise, clean.full_well, clean.exposure_s) = (0.0, 0.0, 0.0);
        let mut photo = Camera::new(self.true_camera, &self.planes, clean, 0);
        let mut goal = vec![0u8; self.width * self.height];
        photo.shoot(world_from_goal, None, 0.0, 1.0, &mut goal);
        smooth(&goal, &mut self.smooth, &mut self.scratch, self.width);
        self.templates = templates(
            &self.smooth,
            photo.seen(),
            &self.true_camera,
            self.planes.len(),
            self.params.pixels_per_plane,
        );
        let view = world.viewpoint(world_from_goal);
        let goal_px: Vec<Option<Pixel>> = (0..world.features().len())
            .map(|f| world.observe_from(&view, f))
            .collect();
        self.goal_ray = goal_px
            .iter()
            .map(|px| self.true_camera.ray_of(px.as_ref()?))
            .collect();
        goal_px
    }

    fn measure(&mut self, world: &World, world_from_camera: &Pose, frame: &mut Frame) {
        self.shutter.take(world_from_camera, &mut self.frame);
        smooth(&self.frame, &mut self.smooth, &mut self.scratch, self.width);
        for i in 0..self.planes.len() {
            let start = match self.alignments[i] {
                Some(a) => Some(a),
                None if !self.acquired[i] || self.params.redetect => {
                    let h = self.true_homography(i, world_from_camera);
                    (self.seen_share(i, &h, self.shutter.seen()) >= self.params.min_visible)
                        .then_some(Alignment {
                            h,
                            gain: 1.0,
                            bias: 0.0,
                        })
                }
                None => None,
            };
            let Some(start) = start else {
                self.outcomes[i] = None;
                continue;
            };
            self.acquired[i] = true;
            let (outcome, aligned) = self.align(i, start, self.shutter.seen());
            self.outcomes[i] = Some(outcome);
            self.alignments[i] = matches!(outcome, Aligned::Kept { .. }).then_some(aligned);
        }
        world.update_viewpoint(world_from_camera, &mut self.view);
        frame.measured.visible = 0;
        let (w, h) = (self.width as f64, self.height as f64);
        for f in 0..world.features().len() {
            let sight = world.classify_from(&self.view, f);
            frame.out_of_view[f] = sight == Sight::OutOfView;
            let carried = match (sight, self.alignments[self.plane_of[f]], self.goal_ray[f]) {
                (Sight::Measured(_), Some(a), Some(m)) => self
                    .carry_ray(&a.h, &m)
                    .filter(|px| px.x >= 0.0 && px.y >= 0.0 && px.x < w && px.y < h),
                _ => None,
            };
            frame.measured.px[f] = carried;
            frame.true_px[f] = match sight {
                Sight::Measured(px) if carried.is_some() => Some(px),
                _ => None,
            };
            self.lost[f] = self.measured[f] && carried.is_none();
            self.measured[f] = carried.is_some();
            frame.measured.visible += usize::from(carried.is_some());
        }
    }

    fn render_ns(&self) -> u64 {
        self.shutter.render_ns()
    }

    fn image(&self) -> Option<SensorImage<'_>> {
        Some(SensorImage {
            luma: &self.frame,
            width: self.width as u32,
            height: self.height as u32,
            lost: &self.lost,
        })
    }
}
