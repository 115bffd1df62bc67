//! What a plane's surface looks like: its texture as a mip-mapped grid of grey levels in the
//! plane's own coordinates, and its trilinear sampling.
//!
//! A plane's texel `(i, j)` of level 0 covers the square `[x0 + i s, x0 + (i + 1) s] x
//! [y0 + j s, y0 + (j + 1) s]` of its flat coordinates ([`crate::geometry::Polygon::to_flat`]:
//! `x` along `e1`, from its first vertex towards its second, `y` along `e2 = n x e1`), `s` the
//! texel side, `(x0, y0)` the lower corner of the polygon's flat bounding box. A procedural
//! pattern fills that box; an image of `size_m` repeats over the plane from that corner, its
//! columns along `x` and its rows along `y`. Level `L` halves level `L - 1` (texel side
//! `s 2^L`, each texel the mean of its 2 x 2 parents, clamped at an odd edge) down to one
//! texel. A sample of footprint `f` metres reads level `log2(f / s)` (clamped), bilinearly in
//! the two levels about it and linearly between them: a grazing plane is blurred, not
//! aliased.

use super::float_int;
use crate::geometry::Polygon;
use crate::model::{Pattern, Texture};
use nalgebra::Point2;
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

/// Points [`MipMap::sample_lanes`] samples at once.
pub const LANES: usize = 8;

/// The largest squared footprint, in texels^2, that [`MipMap::reads_finest`] accepts.
const FINEST_MARGIN: f64 = 0.999;

/// Most texels along a side of a procedural texture's level 0.
pub const MAX_TEXELS_ACROSS: usize = 2048;

/// Texels of level 0 across one period of a procedural pattern (`scale_m`), at most.
const TEXELS_PER_SCALE: f64 = 8.0;

/// The grey level of a pattern's mid tone, and of its full swing at contrast 1.
const MID_GREY: f32 = 128.0;
const SWING: f32 = 127.0;

/// One level of a [`MipMap`]: `width x height` grey levels, row-major.
#[derive(Debug, Clone)]
struct Level {
    width: usize,
    height: usize,
    texels: Vec<f32>,
}

/// A [`Level`] laid out for sampling: each of its rows followed by one more texel, and its rows
/// by one more row, holding what a bilinear sample reads past the last texel (the last one's
/// value for a pattern, which holds its edge; the first one's for an image, which repeats), so
/// that a sample's four texels are `i`, `i + 1`, `i + stride` and `i + stride + 1` wherever it
/// falls.
#[derive(Debug, Clone)]
struct Padded {
    width: usize,
    height: usize,
    /// `width + 1`.
    stride: usize,
    /// `(width + 1) x (height + 1)` grey levels, row-major.
    texels: Vec<f32>,
}

impl Padded {
    fn of(l: &Level, repeats: bool) -> Self {
        let beyond = |n: usize| if repeats { 0 } else { n - 1 };
        let column = |i: usize| if i < l.width { i } else { beyond(l.width) };
        let row = |j: usize| if j < l.height { j } else { beyond(l.height) };
        let texels = (0..=l.height)
            .flat_map(|j| (0..=l.width).map(move |i| l.texels[row(j) * l.width + column(i)]))
            .collect();
        Self {
            width: l.width,
            height: l.height,
            stride: l.width + 1,
            texels,
        }
    }

    /// The four texels about texel `i` (row-major in the padded grid): `(i, i + 1)` and the
    /// same one row up.
    #[inline(always)]
    fn quad(&self, i: usize) -> [f32; 4] {
        let t = &self.texels[i..i + self.stride + 2];
        [t[0], t[1], t[self.stride], t[self.stride + 1]]
    }
}

/// A plane's texture, ready to sample (see the module's conventions).
#[derive(Debug, Clone)]
pub struct MipMap {
    levels: Vec<Padded>,
    /// `(x0, y0)`: the flat coordinates of level 0's lower corner, metres.
    origin: Point2<f64>,
    /// Level 0's texel side `s`, metres.
    texel_m: f64,
    /// `1 / s` and `1 / s^2`.
    per_texel: f64,
    per_texel2: f64,
    /// Whether the texture repeats (an image) or holds its edge (a pattern over the polygon).
    repeats: bool,
}

/// `log2(x)` for `x >= 1`, exact at powers of two and linear in between (the float's exponent
/// plus its mantissa's fraction; at most 0.086 below the logarithm): a mip level needs no more,
/// and integer arithmetic gives the same level on every machine.
#[inline]
pub fn log2_approx(x: f32) -> f32 {
    let bits = x.to_bits();
    let exponent = ((bits >> 23) & 0xff) as i32 - 127;
    let fraction = (bits & 0x7f_ffff) as i32 as f32 / (1u32 << 23) as f32;
    exponent as f32 + fraction
}

impl MipMap {
    /// The mip map of `texture` on `polygon`.
    pub fn bake(texture: &Texture, polygon: &Polygon) -> Self {
        let flat = polygon.flat_vertices();
        let (lo, hi) = flat.iter().fold(
            (
                Point2::new(f64::INFINITY, f64::INFINITY),
                Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY),
            ),
            |(lo, hi), p| {
                (
                    Point2::new(lo.x.min(p.x), lo.y.min(p.y)),
                    Point2::new(hi.x.max(p.x), hi.y.max(p.y)),
                )
            },
        );
        let (base, texel_m, repeats) = match texture {
            Texture::Image {
                luma,
                width,
                height,
                size_m,
            } => {
                let (w, h) = (*width as usize, *height as usize);
                let texels = luma.iter().map(|&v| v as f32).collect();
                // Square texels: the image's own aspect is kept along x, its rows stretched to
                // `size_m[1]` (a `size_m` of another aspect squeezes the image).
                let texel_m = size_m[0] / w as f64;
                let level = Level {
                    width: w,
                    height: h,
                    texels,
                };
                let level = stretch_rows(level, (size_m[1] / texel_m).round().max(1.0) as usize);
                (level, texel_m, true)
            }
            Texture::Pattern {
                pattern,
                scale_m,
                contrast,
                seed,
            } => {
                let extent = (hi.x - lo.x).max(hi.y - lo.y);
                let texel_m = (scale_m / TEXELS_PER_SCALE).max(extent / MAX_TEXELS_ACROSS as f64);
                let width = (((hi.x - lo.x) / texel_m).ceil() as usize).clamp(1, MAX_TEXELS_ACROSS);
                let height =
                    (((hi.y - lo.y) / texel_m).ceil() as usize).clamp(1, MAX_TEXELS_ACROSS);
                let texels = paint(*pattern, width, height, texel_m, *scale_m, *contrast, *seed);
                (
                    Level {
                        width,
                        height,
                        texels,
                    },
                    texel_m,
                    false,
                )
            }
        };
        let mut levels = vec![base];
        while let Some(last) = levels.last().filter(|l| l.width > 1 || l.height > 1) {
            levels.push(halve(last));
        }
        Self {
            levels: levels.iter().map(|l| Padded::of(l, repeats)).collect(),
            origin: lo,
            texel_m,
            per_texel: 1.0 / texel_m,
            per_texel2: 1.0 / (texel_m * texel_m),
            repeats,
        }
    }

    /// Level 0's texel side, metres.
    pub fn texel_m(&self) -> f64 {
        self.texel_m
    }

    /// The grey level at flat coordinates `(x, y)` (metres) for a pixel whose footprint on the
    /// plane is `sqrt(footprint2_m2)` metres: trilinear, level `log2(footprint / s)` clamped to
    /// the pyramid ([`log2_approx`]).
    #[inline(always)]
    pub fn sample(&self, x: f64, y: f64, footprint2_m2: f64) -> f32 {
        let u = ((x - self.origin.x) * self.per_texel) as f32;
        let v = ((y - self.origin.y) * self.per_texel) as f32;
        let lod = 0.5 * log2_approx(((footprint2_m2 * self.per_texel2) as f32).max(1.0));
        let top = (self.levels.len() - 1) as f32;
        if lod >= top {
            return self.bilinear(self.levels.len() - 1, u, v);
        }
        let level = lod as usize;
        let t = lod - level as f32;
        let a = self.bilinear(level, u, v);
        if t == 0.0 {
            return a;
        }
        let b = self.bilinear(level + 1, u, v);
        a + (b - a) * t
    }

    /// [`MipMap::sample`] of [`LANES`] points at once, into `out` (the same values, bit for bit):
    /// where every lane reads the same level below the pyramid's top from a pattern, the
    /// coordinates, cells and blends are worked out lane by lane in arrays (which the compiler
    /// keeps in vector registers) and only the texel reads are one at a time; elsewhere each
    /// lane is sampled on its own.
    #[inline(always)]
    pub fn sample_lanes(
        &self,
        x: &[f64; LANES],
        y: &[f64; LANES],
        footprint2_m2: &[f64; LANES],
        out: &mut [f32; LANES],
    ) {
        let mut u = [0.0f32; LANES];
        let mut v = [0.0f32; LANES];
        let mut lod = [0.0f32; LANES];
        for k in 0..LANES {
            u[k] = ((x[k] - self.origin.x) * self.per_texel) as f32;
            v[k] = ((y[k] - self.origin.y) * self.per_texel) as f32;
            lod[k] = 0.5 * log2_approx(((footprint2_m2[k] * self.per_texel2) as f32).max(1.0));
        }
        let top = (self.levels.len() - 1) as f32;
        let level = lod[0] as usize;
        let shared = (0..LANES)
            .all(|k| lod[k] < top && lod[k] as usize == level && !u[k].is_nan() && !v[k].is_nan());
        if self.repeats || !shared {
            for k in 0..LANES {
                out[k] = self.sample(x[k], y[k], footprint2_m2[k]);
            }
            return;
        }
        let mut t = [0.0f32; LANES];
        for k in 0..LANES {
            t[k] = lod[k] - level as f32;
        }
        let a = self.bilinear_lanes(level, &u, &v);
        if t.iter().all(|&t| t == 0.0) {
            *out = a;
            return;
        }
        let b = self.bilinear_lanes(level + 1, &u, &v);
        for k in 0..LANES {
            // `a + (b - a) 0` is `a`: the lanes at a level's exact footprint are as sampled.
            out[k] = a[k] + (b[k] - a[k]) * t[k];
        }
    }

    /// Whether a sample whose squared footprint is at most `footprint2_m2` reads the finest
    /// level alone: below a texel by a margin that no rounding of the footprint it bounds
    /// crosses, so that its level is exactly 0.
    #[inline(always)]
    pub fn reads_finest(&self, footprint2_m2: f64) -> bool {
        footprint2_m2 * self.per_texel2 < FINEST_MARGIN
    }

    /// [`MipMap::sample_lanes`] of points whose footprints all read the finest level alone
    /// ([`MipMap::reads_finest`]): the same values, bit for bit.
    #[inline(always)]
    pub fn sample_finest_lanes(&self, x: &[f64; LANES], y: &[f64; LANES], out: &mut [f32; LANES]) {
        let mut u = [0.0f32; LANES];
        let mut v = [0.0f32; LANES];
        for k in 0..LANES {
            u[k] = ((x[k] - self.origin.x) * self.per_texel) as f32;
            v[k] = ((y[k] - self.origin.y) * self.per_texel) as f32;
        }
        if self.repeats || (0..LANES).any(|k| u[k].is_nan() || v[k].is_nan()) {
            for k in 0..LANES {
                out[k] = self.sample(x[k], y[k], 0.0);
            }
            return;
        }
        *out = self.bilinear_lanes(0, &u, &v);
    }

    /// [`MipMap::bilinear`] of [`LANES`] points of one level of a pattern (the edge held).
    #[inline(always)]
    fn bilinear_lanes(&self, level: usize, u: &[f32; LANES], v: &[f32; LANES]) -> [f32; LANES] {
        let l = &self.levels[level];
        let scale = 1.0 / (1u32 << level) as f32;
        let (stride, last_u, last_v) =
            (l.stride as f32, (l.width - 1) as f32, (l.height - 1) as f32);
        let mut at = [0.0f32; LANES];
        let mut tu = [0.0f32; LANES];
        let mut tv = [0.0f32; LANES];
        for k in 0..LANES {
            // In float arithmetic throughout (exact on these integers), which vectorises where
            // a float's conversion to an integer, with its saturation, does not.
            let fu = (u[k] * scale - 0.5).clamp(0.0, last_u);
            let fv = (v[k] * scale - 0.5).clamp(0.0, last_v);
            let (u0, v0) = (float_int::truncate(fu), float_int::truncate(fv));
            tu[k] = fu - u0;
            tv[k] = fv - v0;
            at[k] = v0 * stride + u0;
        }
        let mut texel = [[0.0f32; LANES]; 4];
        for k in 0..LANES {
            let quad = l.quad(float_int::integer(at[k]) as usize);
            for c in 0..4 {
                texel[c][k] = quad[c];
            }
        }
        let mut out = [0.0f32; LANES];
        for k in 0..LANES {
            let top = texel[0][k] + (texel[1][k] - texel[0][k]) * tu[k];
            let bottom = texel[2][k] + (texel[3][k] - texel[2][k]) * tu[k];
            out[k] = top + (bottom - top) * tv[k];
        }
        out
    }

    /// Bilinear grey level of `level` at level-0 texel coordinates `(u, v)` (texel `(i, j)`'s
    /// centre at `(i + 0.5, j + 0.5)`).
    #[inline(always)]
    fn bilinear(&self, level: usize, u: f32, v: f32) -> f32 {
        let l = &self.levels[level];
        let scale = 1.0 / (1u32 << level) as f32;
        let (u0, tu) = axis(u * scale - 0.5, l.width, self.repeats);
        let (v0, tv) = axis(v * scale - 0.5, l.height, self.repeats);
        let t = l.quad(v0 * l.stride + u0);
        let top = t[0] + (t[1] - t[0]) * tu;
        let bottom = t[2] + (t[3] - t[2]) * tu;
        top + (bottom - top) * tv
    }
}

/// The first of the two texels about coordinate `f` along a side of `n` texels (texel `i`'s
/// centre at `i`; the second is the next, [`Padded`]) and the second one's weight: repeated,
/// or clamped to the edge texels (the coordinate held in `[0, n - 1]`, which gives the edge
/// texel's value beyond it).
#[inline(always)]
fn axis(f: f32, n: usize, repeats: bool) -> (usize, f32) {
    if repeats {
        let side = n as f32;
        let f = (f - floor(f / side) as f32 * side).clamp(0.0, side);
        let i = (f as usize).min(n - 1);
        (i, f - i as f32)
    } else {
        // (NaN, from a degenerate footprint, is held at 0.)
        let f = f.clamp(0.0, (n - 1) as f32);
        let i = f as i32 as usize;
        (i, f - i as f32)
    }
}

// A pattern's padded texel index is exact in `f32` arithmetic ([`float_int`]).
const _: () = assert!((MAX_TEXELS_ACROSS + 1) * (MAX_TEXELS_ACROSS + 1) < float_int::EXACT_BELOW);

/// `floor(x)` as an integer (saturating far outside `i64`), without a call into libm.
#[inline]
fn floor(x: f32) -> i64 {
    let i = x as i64;
    if (i as f32) > x {
        i - 1
    } else {
        i
    }
}

/// Level `l` resampled to `rows` rows (nearest row), for an image whose `size_m` is not its
/// pixel aspect.
fn stretch_rows(l: Level, rows: usize) -> Level {
    if rows == l.height {
        return l;
    }
    let texels = (0..rows)
        .flat_map(|j| {
            let from = ((j as f64 + 0.5) * l.height as f64 / rows as f64) as usize;
            l.texels[from.min(l.height - 1) * l.width..][..l.width].to_vec()
        })
        .collect();
    Level {
        width: l.width,
        height: rows,
        texels,
    }
}

/// The next level: each texel the mean of its 2 x 2 parents (an odd edge's last texel repeated).
fn halve(l: &Level) -> Level {
    let (width, height) = (l.width.div_ceil(2), l.height.div_ceil(2));
    let at = |i: usize, j: usize| l.texels[j.min(l.height - 1) * l.width + i.min(l.width - 1)];
    let texels = (0..height)
        .flat_map(|j| {
            (0..width).map(move |i| {
                0.25 * (at(2 * i, 2 * j)
                    + at(2 * i + 1, 2 * j)
                    + at(2 * i, 2 * j + 1)
                    + at(2 * i + 1, 2 * j + 1))
            })
        })
        .collect();
    Level {
        width,
        height,
        texels,
    }
}

/// The grey levels of a procedural `pattern` of period `scale_m` over `width x height` texels of
/// side `texel_m`, each sampled at its centre: `128 + 127 contrast p`, `p` in `[-1, 1]`.
/// - `noise`: value noise, uniform values on a lattice of spacing `scale_m` blended by the
///   quintic `6t^5 - 15t^4 + 10t^3`, plus a second octave of half the spacing and half the
///   amplitude (corners at two scales for a tracker's pyramid);
/// - `checker`: squares of side `scale_m`, `p = +-1`;
/// - `blobs`: on a mid-grey ground, discs of radius 0.25 to 0.5 `scale_m`, as many as
///   `area / scale_m^2`, each `p = +-1` at random, with an edge one texel wide.
fn paint(
    pattern: Pattern,
    width: usize,
    height: usize,
    texel_m: f64,
    scale_m: f64,
    contrast: f64,
    seed: u64,
) -> Vec<f32> {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let amplitude = SWING * contrast as f32;
    let centre = |i: usize| (i as f64 + 0.5) * texel_m;
    match pattern {
        Pattern::Checker => (0..height)
            .flat_map(|j| {
                (0..width).map(move |i| {
                    let cell =
                        (centre(i) / scale_m).floor() as i64 + (centre(j) / scale_m).floor() as i64;
                    MID_GREY
                        + if cell.rem_euclid(2) == 0 {
                            amplitude
                        } else {
                            -amplitude
                        }
                })
            })
            .collect(),
        Pattern::Noise => {
            let fine = Lattice::new(
                &mut rng,
                width as f64 * texel_m,
                height as f64 * texel_m,
                scale_m / 2.0,
            );
            let coarse = Lattice::new(
                &mut rng,
                width as f64 * texel_m,
                height as f64 * texel_m,
                scale_m,
            );
            (0..height)
                .flat_map(|j| {
                    let (coarse, fine) = (&coarse, &fine);
                    (0..width).map(move |i| {
                        let (x, y) = (centre(i), centre(j));
                        let p = (coarse.at(x, y) + 0.5 * fine.at(x, y)) / 1.5;
                        MID_GREY + amplitude * p as f32
                    })
                })
                .collect()
        }
        Pattern::Blobs => {
            let mut texels = vec![MID_GREY; width * height];
            let (w_m, h_m) = (width as f64 * texel_m, height as f64 * texel_m);
            let count = ((w_m * h_m) / (scale_m * scale_m)).ceil() as usize;
            for _ in 0..count {
                let (cx, cy) = (rng.gen::<f64>() * w_m, rng.gen::<f64>() * h_m);
                let r = scale_m * (0.25 + 0.25 * rng.gen::<f64>());
                let value = MID_GREY
                    + if rng.gen::<bool>() {
                        amplitude
                    } else {
                        -amplitude
                    };
                let span = |c: f64, n: usize| {
                    let lo = ((c - r) / texel_m - 1.0).floor().max(0.0) as usize;
                    let hi = (((c + r) / texel_m + 1.0).ceil() as usize).min(n);
                    lo..hi
                };
                for j in span(cy, height) {
                    for i in span(cx, width) {
                        let d = ((centre(i) - cx).hypot(centre(j) - cy) - r) / texel_m;
                        // Inside at d <= -0.5, outside at d >= 0.5: a one-texel ramp.
                        let cover = (0.5 - d).clamp(0.0, 1.0) as f32;
                        let t = &mut texels[j * width + i];
                        *t += (value - *t) * cover;
                    }
                }
            }
            texels
        }
    }
}

/// Uniform values in `[-1, 1]` on a square lattice of spacing `spacing_m` covering
/// `width_m x height_m`, and their quintic blend.
struct Lattice {
    values: Vec<f64>,
    across: usize,
    spacing_m: f64,
}

impl Lattice {
    fn new(rng: &mut Xoshiro256PlusPlus, width_m: f64, height_m: f64, spacing_m: f64) -> Self {
        let across = (width_m / spacing_m).ceil() as usize + 2;
        let down = (height_m / spacing_m).ceil() as usize + 2;
        let values = (0..across * down)
            .map(|_| 2.0 * rng.gen::<f64>() - 1.0)
            .collect();
        Self {
            values,
            across,
            spacing_m,
        }
    }

    fn at(&self, x: f64, y: f64) -> f64 {
        let (u, v) = (x / self.spacing_m, y / self.spacing_m);
        let (i, j) = (u.floor() as usize, v.floor() as usize);
        let (s, t) = (quintic(u - i as f64), quintic(v - j as f64));
        let value = |i: usize, j: usize| self.values[j * self.across + i];
        let top = value(i, j) + (value(i + 1, j) - value(i, j)) * s;
        let bottom = value(i, j + 1) + (value(i + 1, j + 1) - value(i, j + 1)) * s;
        top + (bottom - top) * t
    }
}

/// `6t^5 - 15t^4 + 10t^3`: 0 and 1 at the ends with zero first and second derivatives.
fn quintic(t: f64) -> f64 {
    t * t * t * (t * (6.0 * t - 15.0) + 10.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(side: f64) -> Polygon {
        Polygon::new(vec![
            nalgebra::Vector3::new(0.0, 0.0, 1.0),
            nalgebra::Vector3::new(side, 0.0, 1.0),
            nalgebra::Vector3::new(side, side, 1.0),
            nalgebra::Vector3::new(0.0, side, 1.0),
        ])
        .unwrap()
    }

    /// Value noise of period 0.05 m: 64 texels across a 0.4 m square.
    fn noise() -> Texture {
        Texture::Pattern {
            pattern: Pattern::Noise,
            scale_m: 0.05,
            contrast: 0.8,
            seed: 3,
        }
    }

    #[test]
    fn each_level_keeps_the_mean_of_a_power_of_two_texture() {
        let t = noise();
        let m = MipMap::bake(&t, &square(0.4));
        assert_eq!(m.levels[0].width, 64);
        let mean = |l: &Padded| {
            let texels =
                (0..l.height).flat_map(|j| (0..l.width).map(move |i| l.texels[j * l.stride + i]));
            texels.map(|v| v as f64).sum::<f64>() / (l.width * l.height) as f64
        };
        let m0 = mean(&m.levels[0]);
        for l in &m.levels {
            assert!((mean(l) - m0).abs() < 1e-3, "{} vs {m0}", mean(l));
        }
        let top = m.levels.last().unwrap();
        assert_eq!((top.width, top.height), (1, 1));
    }

    #[test]
    fn the_level_logarithm_is_exact_at_powers_of_two_and_at_most_0_086_below() {
        for k in 0..40 {
            assert_eq!(log2_approx((1u64 << k) as f32), k as f32);
        }
        let mut x = 1.0f32;
        while x < 1e9 {
            let below = x.log2() - log2_approx(x);
            assert!((-1e-6..=0.0861).contains(&below), "{x}: {below}");
            x *= 1.0137;
        }
    }

    #[test]
    fn a_sample_at_a_texel_centre_is_that_texel() {
        let t = Texture::Pattern {
            pattern: Pattern::Checker,
            scale_m: 0.1,
            contrast: 0.5,
            seed: 0,
        };
        let m = MipMap::bake(&t, &square(0.4));
        let s = m.texel_m();
        for (i, j) in [(0, 0), (3, 9), (20, 17), (31, 31)] {
            let want = m.levels[0].texels[j * m.levels[0].stride + i];
            let got = m.sample(
                m.origin.x + (i as f64 + 0.5) * s,
                m.origin.y + (j as f64 + 0.5) * s,
                0.25 * s * s,
            );
            assert!((got - want).abs() < 1e-3, "({i}, {j}): {got} vs {want}");
        }
    }

    /// The same bits, NaN for NaN.
    fn same(a: f32, b: f32) -> bool {
        a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
    }

    #[test]
    fn the_lanes_give_each_sample_bit_for_bit() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(11);
        let image = Texture::Image {
            luma: (0..35u8).map(|v| v * 7).collect(),
            width: 7,
            height: 5,
            size_m: [0.07, 0.06],
        };
        let textures = [
            (
                Texture::Pattern {
                    pattern: Pattern::Noise,
                    scale_m: 0.02,
                    contrast: 0.9,
                    seed: 1,
                },
                0.4,
            ),
            (
                Texture::Pattern {
                    pattern: Pattern::Blobs,
                    scale_m: 0.05,
                    contrast: 1.0,
                    seed: 2,
                },
                0.3,
            ),
            // One texel: a single level.
            (
                Texture::Pattern {
                    pattern: Pattern::Checker,
                    scale_m: 8.0,
                    contrast: 0.5,
                    seed: 0,
                },
                0.5,
            ),
            (image, 0.4),
        ];
        let (mut laned, mut finest) = (0, 0);
        for (texture, side) in &textures {
            let m = MipMap::bake(texture, &square(*side));
            let s = m.texel_m();
            for group in 0..20_000 {
                // Footprints within one level (the lanes' own path) or anywhere from a tenth of
                // a texel to past the top; points over the texture and beyond its edges.
                let levels = -3.0..m.levels.len() as f64 + 1.0;
                let level = rng.gen_range(levels.clone()).floor();
                let mut footprint2: [f64; LANES] = std::array::from_fn(|_| {
                    let l = if group % 2 == 0 {
                        level + rng.gen::<f64>()
                    } else {
                        rng.gen_range(levels.clone())
                    };
                    (s * l.exp2()).powi(2)
                });
                let mut x: [f64; LANES] =
                    std::array::from_fn(|_| m.origin.x + rng.gen_range(-0.2..1.2) * side);
                let y: [f64; LANES] =
                    std::array::from_fn(|_| m.origin.y + rng.gen_range(-0.2..1.2) * side);
                if group % 97 == 0 {
                    x[group % LANES] = f64::NAN;
                }
                if group % 89 == 0 {
                    footprint2[(group / 89) % LANES] = f64::NAN;
                }
                let mut out = [0.0; LANES];
                m.sample_lanes(&x, &y, &footprint2, &mut out);
                for k in 0..LANES {
                    let want = m.sample(x[k], y[k], footprint2[k]);
                    assert!(same(out[k], want), "{k}: {} vs {want}", out[k]);
                }
                laned += 1;
                let bound = footprint2.iter().copied().fold(0.0, f64::max);
                if m.reads_finest(bound) {
                    m.sample_finest_lanes(&x, &y, &mut out);
                    for k in 0..LANES {
                        let want = m.sample(x[k], y[k], footprint2[k]);
                        assert!(same(out[k], want), "finest {k}: {} vs {want}", out[k]);
                    }
                    finest += 1;
                }
            }
        }
        assert!(finest > 5_000 && laned == 80_000, "{finest} {laned}");
    }

    #[test]
    fn the_finest_level_is_read_exactly_where_the_footprint_is_below_a_texel() {
        let m = MipMap::bake(&noise(), &square(0.4));
        let s2 = m.texel_m() * m.texel_m();
        assert!(m.reads_finest(0.998 * s2) && !m.reads_finest(0.9995 * s2));
        assert!(!m.reads_finest(f64::NAN));
        // At the bound, the level of the sample is 0: the sample at any smaller footprint.
        let (x, y) = (m.origin.x + 0.1234, m.origin.y + 0.2345);
        assert_eq!(
            m.sample(x, y, 0.998 * s2).to_bits(),
            m.sample(x, y, 0.0).to_bits()
        );
        assert_ne!(
            m.sample(x, y, 4.0 * s2).to_bits(),
            m.sample(x, y, 0.0).to_bits()
        );
    }

    #[test]
    fn the_padding_holds_the_edge_of_a_pattern_and_wraps_an_image() {
        let image = Texture::Image {
            luma: (0..12u8).map(|v| 10 * v).collect(),
            width: 4,
            height: 3,
            size_m: [0.04, 0.03],
        };
        let m = MipMap::bake(&image, &square(0.2));
        let l = &m.levels[0];
        let at = |i: usize, j: usize| l.texels[j * l.stride + i];
        for j in 0..3 {
            assert_eq!(at(4, j), at(0, j));
        }
        assert_eq!(at(2, 3), at(2, 0));
        assert_eq!(at(4, 3), at(0, 0));
        let pattern = noise();
        let m = MipMap::bake(&pattern, &square(0.4));
        let l = &m.levels[1];
        let at = |i: usize, j: usize| l.texels[j * l.stride + i];
        let (w, h) = (l.width, l.height);
        assert_eq!(at(w, 5), at(w - 1, 5));
        assert_eq!(at(7, h), at(7, h - 1));
        assert_eq!(at(w, h), at(w - 1, h - 1));
    }
}
