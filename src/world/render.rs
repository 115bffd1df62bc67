//! What the camera sees, as a picture of palette indices: every plane a flat convex polygon in
//! its own colour,
//! clipped at a near plane, the nearest surface winning at each pixel (a depth buffer on the
//! inverse depth, which is affine in the pixel on a plane). The side of a plane that hides its
//! features is drawn darker. For the eye only (`/camera/image` of `run.mcap`): the simulation
//! never reads it.

use crate::geometry::Pose;
use crate::model::{Plane, TrueCamera};
use nalgebra::Vector3;

/// The planes' colours, in scene order (repeating), also those of `/scene` in `run.mcap`.
pub const PLANE_COLORS: [[u8; 3]; 6] = [
    [230, 102, 77],
    [77, 179, 102],
    [77, 128, 230],
    [230, 204, 77],
    [179, 102, 230],
    [77, 204, 204],
];

/// The background (no plane on the line of sight).
const BACKGROUND: [u8; 3] = [38, 38, 42];

/// Share of its colour kept on the side of a plane that hides its features.
const BACK_SHADE: f32 = 0.45;

/// The colours of a picture, as RGB triples: the background (index 0), then each of
/// [`PLANE_COLORS`] in full (index `1 + 2 k`) and shaded (`2 + 2 k`).
pub const PALETTE_LEN: usize = 1 + 2 * PLANE_COLORS.len();

/// Nearest depth drawn, metres: a polygon is clipped to `z >= NEAR_M` in the camera frame.
const NEAR_M: f64 = 1e-3;

/// A rendered picture: `width x height` row-major indices into `palette`, [`PALETTE_LEN`] RGB
/// triples.
#[derive(Debug, Clone, Copy)]
pub struct Picture<'a> {
    /// Palette index of each pixel, row by row.
    pub indices: &'a [u8],
    /// RGB triples, one a palette index.
    pub palette: &'a [u8],
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
}

impl Picture<'_> {
    /// The RGB triple of pixel `(i, j)`.
    pub fn rgb(&self, i: u32, j: u32) -> [u8; 3] {
        let k = 3 * self.indices[(j * self.width + i) as usize] as usize;
        [self.palette[k], self.palette[k + 1], self.palette[k + 2]]
    }
}

/// Renders the planes of one scene into buffers made once (no allocation a picture).
#[derive(Debug, Clone)]
pub struct Renderer {
    camera: TrueCamera,
    planes: Vec<Plane>,
    /// Row-major palette indices, `width * height` bytes.
    picture: Vec<u8>,
    /// [`PALETTE_LEN`] RGB triples.
    palette: Vec<u8>,
    /// Inverse depth `1/z` of the surface drawn at each pixel (0: none).
    inverse_depth: Vec<f32>,
    /// The plane drawn at each pixel, its index + 1 (0: none).
    plane: Vec<u16>,
    /// The clipped polygon in the camera frame, then its pixels.
    clipped: Vec<Vector3<f64>>,
    projected: Vec<(f64, f64)>,
    /// The inward unit normals of a polygon's cone faces (a distorting lens's picture).
    faces: Vec<Vector3<f64>>,
    /// Through a distorting lens: the ray of every pixel and the tiles' bounds (empty for a
    /// pinhole, drawn by spans).
    rays: Rays,
}

/// Side of the square tiles a distorted picture is cast in, pixels.
const TILE: usize = 16;

/// The unit ray (camera frame) through every pixel's centre of a distorting lens, and per
/// [`TILE`] x [`TILE`] tile the unit ray through its middle and the largest distance of its
/// pixels' rays to it: a polygon's cone that clears the middle ray by more contains, or misses,
/// the whole tile.
#[derive(Debug, Clone, Default)]
struct Rays {
    pixel: Vec<Vector3<f64>>,
    tile: Vec<(Vector3<f64>, f64)>,
    tiles_across: usize,
}

impl Renderer {
    /// A renderer of `planes` seen through `camera`.
    pub fn new(camera: TrueCamera, planes: &[Plane]) -> Self {
        let pixels = camera.width as usize * camera.height as usize;
        Self {
            camera,
            planes: planes.to_vec(),
            picture: vec![0; pixels],
            palette: std::iter::once(BACKGROUND)
                .chain(
                    PLANE_COLORS
                        .iter()
                        .flat_map(|rgb| [*rgb, rgb.map(|c| (c as f32 * BACK_SHADE).round() as u8)]),
                )
                .flatten()
                .collect(),
            inverse_depth: vec![0.0; pixels],
            plane: vec![0; pixels],
            clipped: Vec::new(),
            projected: Vec::new(),
            faces: Vec::new(),
            rays: Rays::of(&camera),
        }
    }

    /// The picture seen from the camera pose `wTc`. A pixel `(i, j)` is the surface met by the
    /// ray through its centre `(i + 0.5, j + 0.5)`.
    pub fn render(&mut self, world_from_camera: &Pose) -> Picture<'_> {
        self.cover(world_from_camera);
        Picture {
            indices: &self.picture,
            palette: &self.palette,
            width: self.camera.width,
            height: self.camera.height,
        }
    }

    /// Fills the buffers of the view from `wTc`: each pixel's nearest surface, its plane and
    /// its palette colour.
    pub(super) fn cover(&mut self, world_from_camera: &Pose) {
        self.picture.fill(0);
        self.inverse_depth.fill(0.0);
        self.plane.fill(0);
        if self.rays.pixel.is_empty() {
            self.draw_spans(world_from_camera);
        } else {
            self.cast_rays(world_from_camera);
        }
    }

    /// The plane each pixel of the view from `wTc` sees, its index + 1 (0: none), row by row.
    pub fn planes_seen(&mut self, world_from_camera: &Pose) -> &[u16] {
        self.cover(world_from_camera);
        &self.plane
    }

    /// The planes it draws, in scene order.
    pub(super) fn planes(&self) -> &[Plane] {
        &self.planes
    }

    /// The plane of each pixel of the last view covered, as [`Renderer::planes_seen`].
    pub(super) fn seen(&self) -> &[u16] {
        &self.plane
    }

    /// The unit ray (camera frame) through each pixel's centre, row by row, when the lens
    /// distorts; empty for a pinhole.
    pub(super) fn pixel_rays(&self) -> &[Vector3<f64>] {
        &self.rays.pixel
    }

    /// Through a distorting lens, where straight edges are imaged as curves: every pixel the
    /// nearest polygon its ray meets. A ray `r` (unit, from the centre) meets the convex
    /// polygon of vertices `V_k` (camera frame) iff it lies inside the cone of faces
    /// `f_k = V_k x V_k+1` (all `s f_k . r >= 0`, `s` the sign that makes the centroid inside)
    /// and hits the plane `n . P = d` in front, at the distance `d / (n . r)`, past the near
    /// plane. Tiles wholly inside or outside a cone (by [`Rays`]' bound) skip the face tests.
    fn cast_rays(&mut self, world_from_camera: &Pose) {
        let c_from_w = world_from_camera.inverse();
        let width = self.camera.width as usize;
        let height = self.camera.height as usize;
        for i in 0..self.planes.len() {
            let (normal, d) = self.planes[i].in_camera(world_from_camera);
            if d.abs() < 1e-12 {
                continue; // seen edge-on
            }
            let front = d > 0.0 || self.planes[i].two_sided;
            let colour = (1 + 2 * (i % PLANE_COLORS.len()) + usize::from(!front)) as u8;
            let id = i as u16 + 1;
            self.clipped.clear();
            self.clipped.extend(
                self.planes[i]
                    .polygon
                    .vertices()
                    .iter()
                    .map(|v| (c_from_w * nalgebra::Point3::from(*v)).coords),
            );
            let vertices = &self.clipped;
            let centroid = vertices.iter().sum::<Vector3<f64>>() / vertices.len() as f64;
            self.faces.clear();
            self.faces.extend(
                (0..vertices.len())
                    .map(|k| vertices[k].cross(&vertices[(k + 1) % vertices.len()]))
                    .map(|f| {
                        let (len, s) = (f.norm(), f.dot(&centroid).signum());
                        if len > 0.0 {
                            f * (s / len)
                        } else {
                            f
                        }
                    }),
            );
            let (rays, faces, inverse_depth, picture, seen) = (
                &self.rays,
                &self.faces,
                &mut self.inverse_depth,
                &mut self.picture,
                &mut self.plane,
            );
            for (t, (middle, spread)) in rays.tile.iter().enumerate() {
                let (ti, tj) = (t % rays.tiles_across, t / rays.tiles_across);
                let clear = faces
                    .iter()
                    .map(|f| f.dot(middle))
                    .fold(f64::INFINITY, f64::min);
                if clear < -spread {
                    continue; // the whole tile misses the polygon
                }
                let inside = clear > *spread;
                for j in tj * TILE..((tj + 1) * TILE).min(height) {
                    for i in ti * TILE..((ti + 1) * TILE).min(width) {
                        let at = j * width + i;
                        let r = &rays.pixel[at];
                        if !inside && faces.iter().any(|f| f.dot(r) < 0.0) {
                            continue;
                        }
                        let along = normal.dot(r);
                        let distance = d / along;
                        if !(distance > 0.0 && distance * r.z >= NEAR_M) {
                            continue;
                        }
                        let here = (1.0 / distance) as f32;
                        if here > inverse_depth[at] {
                            inverse_depth[at] = here;
                            picture[at] = colour;
                            seen[at] = id;
                        }
                    }
                }
            }
        }
    }

    /// Through a pinhole: every polygon clipped at the near plane, projected, and filled row
    /// by row, the inverse depth interpolated affinely.
    fn draw_spans(&mut self, world_from_camera: &Pose) {
        let c_from_w = world_from_camera.inverse();
        for i in 0..self.planes.len() {
            let (normal, d) = self.planes[i].in_camera(world_from_camera);
            let front = d > 0.0 || self.planes[i].two_sided;
            let colour = (1 + 2 * (i % PLANE_COLORS.len()) + usize::from(!front)) as u8;
            self.clipped.clear();
            clip_near(
                self.planes[i]
                    .polygon
                    .vertices()
                    .iter()
                    .map(|v| c_from_w * nalgebra::Point3::from(*v))
                    .map(|p| p.coords),
                &mut self.clipped,
            );
            if self.clipped.len() < 3 || d.abs() < 1e-12 {
                continue; // behind the camera, or seen edge-on
            }
            let cam = self.camera;
            self.projected.clear();
            self.projected.extend(
                self.clipped
                    .iter()
                    .map(|p| (cam.fx * p.x / p.z + cam.cx, cam.fy * p.y / p.z + cam.cy)),
            );
            // 1/z = n . (x, y, 1) / d at normalised coordinates (x, y): affine in the pixel,
            // 1/z = a u + b v + c.
            let a = normal.x / (cam.fx * d);
            let b = normal.y / (cam.fy * d);
            let c = (normal.z - normal.x * cam.cx / cam.fx - normal.y * cam.cy / cam.fy) / d;
            let width = cam.width as usize;
            spans(&self.projected, cam.width, cam.height, |j, columns| {
                let row = j * width;
                let depth = &mut self.inverse_depth[row + columns.start..row + columns.end];
                let picture = &mut self.picture[row + columns.start..row + columns.end];
                let seen = &mut self.plane[row + columns.start..row + columns.end];
                let v = j as f64 + 0.5;
                let mut z = a * (columns.start as f64 + 0.5) + b * v + c;
                for ((at, px), seen) in depth.iter_mut().zip(picture).zip(seen) {
                    let here = z as f32;
                    if here > *at {
                        *at = here;
                        *px = colour;
                        *seen = i as u16 + 1;
                    }
                    z += a;
                }
            });
        }
    }
}

impl Renderer {
    /// Whether the pictures from `a` and `b` differ by less than `tolerance_px` at every polygon
    /// corner: every corner in front of both cameras (past the near plane) and projected
    /// within `tolerance_px` of its other projection. Corners bound their polygons' edges, so
    /// no edge moves by more.
    pub fn same_view(&self, a: &Pose, b: &Pose, tolerance_px: f64) -> bool {
        let (a_from_w, b_from_w) = (a.inverse(), b.inverse());
        let cam = &self.camera;
        let pixel = |p: nalgebra::Point3<f64>| {
            (p.z >= NEAR_M).then(|| (cam.fx * p.x / p.z + cam.cx, cam.fy * p.y / p.z + cam.cy))
        };
        self.planes
            .iter()
            .flat_map(|plane| plane.polygon.vertices())
            .all(|v| {
                let v = nalgebra::Point3::from(*v);
                match (pixel(a_from_w * v), pixel(b_from_w * v)) {
                    (Some(p), Some(q)) => (p.0 - q.0).hypot(p.1 - q.1) < tolerance_px,
                    _ => false,
                }
            })
    }
}

impl Rays {
    /// The rays of `camera`'s pixels when its lens distorts (none for a pinhole): each pixel's
    /// inversion started from its left neighbour's.
    fn of(camera: &TrueCamera) -> Self {
        let Some(lens) = camera.lens() else {
            return Self::default();
        };
        let (width, height) = (camera.width as usize, camera.height as usize);
        let mut pixel = Vec::with_capacity(width * height);
        for j in 0..height {
            let mut last: Option<crate::geometry::Normalized> = None;
            for i in 0..width {
                let px = crate::geometry::Pixel::new(i as f64 + 0.5, j as f64 + 0.5);
                let distorted = camera.to_normalized(&px);
                let x = lens.undistort(&distorted, &last.unwrap_or(distorted));
                last = x;
                // A pixel the lens cannot invert (validation keeps them out of the image)
                // sees nothing: a zero ray meets no cone.
                pixel.push(x.map_or(Vector3::zeros(), |x| {
                    Vector3::new(x.x, x.y, 1.0).normalize()
                }));
            }
        }
        let tiles_across = width.div_ceil(TILE);
        let tile = (0..height.div_ceil(TILE))
            .flat_map(|tj| (0..tiles_across).map(move |ti| (ti, tj)))
            .map(|(ti, tj)| {
                let rows = tj * TILE..((tj + 1) * TILE).min(height);
                let columns = ti * TILE..((ti + 1) * TILE).min(width);
                let of = |j: usize, i: usize| pixel[j * width + i];
                let middle = (of(rows.start, columns.start)
                    + of(rows.end - 1, columns.end - 1)
                    + of(rows.start, columns.end - 1)
                    + of(rows.end - 1, columns.start))
                .normalize();
                let spread = rows
                    .flat_map(|j| columns.clone().map(move |i| (j, i)))
                    .map(|(j, i)| (of(j, i) - middle).norm())
                    .fold(0.0, f64::max);
                // Margin for rounding, and for faces (unit) tested against unit rays.
                (middle, spread * (1.0 + 1e-9) + 1e-12)
            })
            .collect();
        Self {
            pixel,
            tile,
            tiles_across,
        }
    }
}

/// The part of a convex polygon (camera frame, in order) with `z >= NEAR_M` (Sutherland and
/// Hodgman's clipping against one plane), into `out`.
fn clip_near(vertices: impl Iterator<Item = Vector3<f64>> + Clone, out: &mut Vec<Vector3<f64>>) {
    let Some(last) = vertices.clone().last() else {
        return;
    };
    let mut prev = last;
    for v in vertices {
        let (inside_prev, inside) = (prev.z >= NEAR_M, v.z >= NEAR_M);
        if inside_prev != inside {
            let s = (NEAR_M - prev.z) / (v.z - prev.z);
            out.push(prev + (v - prev) * s);
        }
        if inside {
            out.push(v);
        }
        prev = v;
    }
}

/// Calls `span(j, columns)` for every row `j` of a `width x height` image with the columns
/// whose pixel centres `(i + 0.5, j + 0.5)` lie inside the convex polygon `poly` (pixels, in
/// order): the span between the polygon's edges at the row's centre line.
fn spans(
    poly: &[(f64, f64)],
    width: u32,
    height: u32,
    mut span: impl FnMut(usize, std::ops::Range<usize>),
) {
    let (lo, hi) = poly
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p.1), hi.max(p.1))
        });
    if !(lo.is_finite() && hi.is_finite()) {
        return;
    }
    let first = (lo - 0.5).ceil().max(0.0);
    let last = (hi - 0.5).floor().min(height as f64 - 1.0);
    if first > last {
        return;
    }
    for j in first as usize..=last as usize {
        let v = j as f64 + 0.5;
        let (mut left, mut right) = (f64::INFINITY, f64::NEG_INFINITY);
        for k in 0..poly.len() {
            let (a, b) = (poly[k], poly[(k + 1) % poly.len()]);
            if (a.1 <= v && v <= b.1) || (b.1 <= v && v <= a.1) {
                let (x0, x1) = if a.1 == b.1 {
                    (a.0.min(b.0), a.0.max(b.0))
                } else {
                    let x = a.0 + (v - a.1) / (b.1 - a.1) * (b.0 - a.0);
                    (x, x)
                };
                left = left.min(x0);
                right = right.max(x1);
            }
        }
        let i0 = (left - 0.5).ceil().max(0.0);
        let i1 = (right - 0.5).floor().min(width as f64 - 1.0);
        if i0 <= i1 {
            span(j, i0 as usize..i1 as usize + 1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_spans_cover_the_pixels_whose_centres_are_inside() {
        // The square [1.2, 4.7] x [0.4, 2.6] covers the centres of columns 1..=4 (1.5 .. 4.5)
        // and rows 0..=2 (0.5, 1.5, 2.5).
        let square = [(1.2, 0.4), (4.7, 0.4), (4.7, 2.6), (1.2, 2.6)];
        let mut hit = vec![];
        spans(&square, 8, 8, |j, columns| {
            hit.extend(columns.map(|i| (i, j)))
        });
        let want: Vec<_> = (0..=2).flat_map(|j| (1..=4).map(move |i| (i, j))).collect();
        assert_eq!(hit, want);
    }

    #[test]
    fn clipping_keeps_the_part_in_front() {
        let square = [
            Vector3::new(0.0, 0.0, -1.0),
            Vector3::new(1.0, 0.0, -1.0),
            Vector3::new(1.0, 0.0, 1.0),
            Vector3::new(0.0, 0.0, 1.0),
        ];
        let mut out = vec![];
        clip_near(square.iter().copied(), &mut out);
        assert_eq!(out.len(), 4);
        assert!(out.iter().all(|p| p.z >= NEAR_M - 1e-15));
        assert!(out.iter().any(|p| (p.z - NEAR_M).abs() < 1e-15));
    }
}
