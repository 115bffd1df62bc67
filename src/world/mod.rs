//! The simulated world: which features a camera sees, what its images show, and the trackers
//! that measure them (synthetic noise on exact projections, or Lucas-Kanade and ESM on rendered
//! images).

mod esm;
mod float_int;
mod klt;
mod photo;
mod render;
mod sensor;
mod texture;

pub use esm::{Aligned, EsmTracker};
pub use klt::{detect_features, KltTracker, TooFewCorners};
pub use photo::{Camera, BACKGROUND_GREY};
pub use render::{Picture, Renderer, PALETTE_LEN, PLANE_COLORS};
pub use sensor::{Frame, Measurement, Sensor, SensorImage, SyntheticTracker};
pub use texture::{MipMap, MAX_TEXELS_ACROSS};

use crate::geometry::Pixel;
use crate::geometry::Pose;
use crate::model::{Feature, Plane, TrueCamera};
use nalgebra::{Matrix3, Point2, Vector3};

/// Whether a feature is measured, and why not.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Sight {
    /// In view and not hidden: its exact pixel.
    Measured(Pixel),
    /// Behind the camera or outside the image.
    OutOfView,
    /// In the image but on its plane's hidden side or behind another polygon.
    Hidden,
}

/// The static scene as the simulator sees it: camera model, planar patches and feature points.
#[derive(Debug, Clone)]
pub struct World {
    camera: TrueCamera,
    planes: Vec<Plane>,
    features: Vec<Feature>,
    /// `side_range[i * planes + j]`: the least and greatest `side` of plane `i`'s features to
    /// plane `j` (whether any of them lies on a given side of `j`).
    side_range: Vec<(f64, f64)>,
    /// Per plane, where its features are: the corners of their bounding rectangle in the
    /// plane's own coordinates, and their largest distance to the plane (`None`: no features).
    reach: Vec<Option<Reach>>,
    /// Where each polygon's cone faces start in [`Viewpoint`]'s list (one face an edge).
    face_start: Vec<usize>,
}

/// The corners of a bounding rectangle of a plane's features, and their largest distance to
/// the plane.
type Reach = ([Vector3<f64>; 4], f64);

/// A camera pose prepared for classifying many features: `cRw`, `ctw`, the centre, the centre's
/// signed distance to every plane, and which polygons can hide features of which plane.
/// [`World::update_viewpoint`] refills it without allocating.
#[derive(Debug, Clone, Default)]
pub struct Viewpoint {
    rotation_camera_from_world: Matrix3<f64>,
    translation_camera_from_world: Vector3<f64>,
    centre: Vector3<f64>,
    /// `centre_side[j]`: signed distance of the centre to plane `j`.
    centre_side: Vec<f64>,
    /// The polygons `j` that can cross a line of sight to a feature of plane `i`,
    /// `occluders[occluder_start[i]..occluder_start[i + 1]]` (never `i`). A pair not listed is
    /// not tested feature by feature.
    occluders: Vec<u32>,
    occluder_start: Vec<usize>,
    /// The screen bins that find the pairs worth testing ([`Bins`]).
    bins: Bins,
    /// The faces of the cone of rays from the centre through each polygon, as unit normals
    /// pointing into the cone (zero for a degenerate face), polygon `j`'s from
    /// `World::face_start[j]`.
    faces: Vec<Vector3<f64>>,
}

/// A box of normalised image coordinates `(x/z, y/z)` of the camera: `[lo, hi]`.
#[derive(Debug, Clone, Copy)]
struct ScreenBox {
    lo: Point2<f64>,
    hi: Point2<f64>,
}

/// Nearest depth a box is made for: a polygon or a plane's features with a point nearer the
/// camera's plane (or behind it) may be anywhere on the screen.
const BOX_NEAR: f64 = 1e-6;

/// The box of `points` (camera frame) on the screen, widened for points within `pad` metres
/// of their convex hull; `None` when a point is nearer than [`BOX_NEAR`] (or than twice `pad`).
fn screen_box(points: impl Iterator<Item = Vector3<f64>>, pad: f64) -> Option<ScreenBox> {
    let mut b = ScreenBox {
        lo: Point2::new(f64::INFINITY, f64::INFINITY),
        hi: Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY),
    };
    let mut near = f64::INFINITY;
    for p in points {
        if p.z.is_nan() || p.z <= BOX_NEAR {
            return None;
        }
        near = near.min(p.z);
        let q = Point2::new(p.x / p.z, p.y / p.z);
        b.lo = b.lo.inf(&q);
        b.hi = b.hi.sup(&q);
    }
    // A point within `pad` of the hull moves its image by at most about `pad (1 + |q|) / z`:
    // twice that, at the nearest depth less `pad`.
    if near <= 2.0 * pad {
        return None;
    }
    let reach = b.lo.coords.abs().sup(&b.hi.coords.abs()).max();
    let widen = 2.0 * pad * (1.0 + reach) / (near - pad);
    b.lo -= nalgebra::Vector2::repeat(widen);
    b.hi += nalgebra::Vector2::repeat(widen);
    (b.lo.x <= b.hi.x && b.lo.y <= b.hi.y).then_some(b)
}

/// A grid over the screen of the polygons' boxes, rebuilt each viewpoint: polygon `j` can hide
/// a feature `f` only if `f`'s ray meets it, so (both in front of the camera) `f`'s image lies
/// in `j`'s image, and a plane's features are tested against the polygons whose boxes meet
/// theirs. A polygon or a feature box without a box (reaching behind the camera) meets all.
#[derive(Debug, Clone, Default)]
struct Bins {
    /// Per polygon, its box (`None`: anywhere).
    polygons: Vec<Option<ScreenBox>>,
    /// Per plane, the box of its features (`None`: anywhere, or no feature).
    features: Vec<Option<ScreenBox>>,
    /// The grid: `side x side` cells over `[lo, lo + side cell]`.
    lo: Point2<f64>,
    cell: f64,
    side: usize,
    /// Per cell, its polygons `items[start[c]..start[c + 1]]`.
    start: Vec<usize>,
    items: Vec<u32>,
    /// Polygons without a box.
    anywhere: Vec<u32>,
    /// Per cell, where its next polygon goes while the grid is filled.
    fill: Vec<usize>,
    /// The plane each polygon was last listed for (deduplication).
    stamp: Vec<usize>,
}

impl Bins {
    /// The cells a box covers, clamped to the grid.
    fn cells(
        &self,
        b: &ScreenBox,
    ) -> (
        std::ops::RangeInclusive<usize>,
        std::ops::RangeInclusive<usize>,
    ) {
        let index =
            |v: f64, lo: f64| (((v - lo) / self.cell).floor().max(0.0) as usize).min(self.side - 1);
        (
            index(b.lo.x, self.lo.x)..=index(b.hi.x, self.lo.x),
            index(b.lo.y, self.lo.y)..=index(b.hi.y, self.lo.y),
        )
    }

    /// Fills the grid with the polygons' boxes, over the features' boxes.
    fn build(&mut self) {
        let n = self.polygons.len();
        self.anywhere.clear();
        self.anywhere.reserve(n);
        self.stamp.clear();
        self.stamp.resize(n, usize::MAX);
        let (mut lo, mut hi) = (
            Point2::new(f64::INFINITY, f64::INFINITY),
            Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY),
        );
        for b in self.features.iter().flatten() {
            lo = lo.inf(&b.lo);
            hi = hi.sup(&b.hi);
        }
        let extent = (hi - lo).max();
        // About one polygon a cell: sqrt(n) cells a side, at most 64.
        self.side = ((n as f64).sqrt().ceil() as usize).clamp(1, 64);
        self.lo = lo;
        self.cell = if extent.is_finite() && extent > 0.0 {
            extent / self.side as f64
        } else {
            1.0
        };
        let cells = self.side * self.side;
        self.start.clear();
        self.start.resize(cells + 1, 0);
        for (j, b) in self.polygons.iter().enumerate() {
            match b {
                None => self.anywhere.push(j as u32),
                Some(b) => {
                    let (xs, ys) = self.cells(b);
                    for y in ys {
                        for x in xs.clone() {
                            self.start[y * self.side + x + 1] += 1;
                        }
                    }
                }
            }
        }
        for c in 0..cells {
            self.start[c + 1] += self.start[c];
        }
        self.items.clear();
        // (Room for every polygon in every cell, once: no step reallocates it.)
        self.items.reserve(n * cells);
        self.items.resize(self.start[cells], 0);
        self.fill.clear();
        self.fill.extend_from_slice(&self.start);
        for (j, b) in self.polygons.iter().enumerate() {
            if let Some(b) = b {
                let (xs, ys) = self.cells(b);
                for y in ys {
                    for x in xs.clone() {
                        let c = y * self.side + x;
                        self.items[self.fill[c]] = j as u32;
                        self.fill[c] += 1;
                    }
                }
            }
        }
    }

    /// Calls `each` once for every polygon whose box may meet plane `i`'s features' box.
    fn candidates(&mut self, i: usize, mut each: impl FnMut(usize)) {
        let Some(b) = self.features[i] else {
            (0..self.polygons.len()).for_each(each);
            return;
        };
        for &j in &self.anywhere {
            each(j as usize);
        }
        let (xs, ys) = self.cells(&b);
        for y in ys {
            for x in xs.clone() {
                let c = y * self.side + x;
                for &j in &self.items[self.start[c]..self.start[c + 1]] {
                    let j = j as usize;
                    if self.stamp[j] != i
                        && self.polygons[j].is_some_and(|p| {
                            p.lo.x <= b.hi.x
                                && b.lo.x <= p.hi.x
                                && p.lo.y <= b.hi.y
                                && b.lo.y <= p.hi.y
                        })
                    {
                        self.stamp[j] = i;
                        each(j);
                    }
                }
            }
        }
    }
}

/// Relative margin of the cone test of [`World::update_viewpoint`]: a pair is ruled out only
/// when the features are outside the cone by far more than rounding (and than the scene's
/// tolerance for features on their polygon).
const CONE_MARGIN: f64 = 1e-6;

impl World {
    /// The world of a camera with intrinsics `camera` looking at `planes` and their `features`
    /// (the scene model: [`crate::scene::Scene::world`] builds it from a scene).
    pub fn new(camera: TrueCamera, planes: &[Plane], features: &[Feature]) -> Self {
        let n = planes.len();
        let mut side_range = Vec::with_capacity(n * n);
        for plane in planes {
            for other in planes {
                let range = features[plane.features.clone()]
                    .iter()
                    .map(|f| other.polygon.signed_distance(&f.position));
                side_range.push(range.fold((f64::INFINITY, f64::NEG_INFINITY), |r, d| {
                    (r.0.min(d), r.1.max(d))
                }));
            }
        }
        let reach = planes
            .iter()
            .map(|plane| reach(&plane.polygon, &features[plane.features.clone()]))
            .collect();
        let face_start = planes
            .iter()
            .scan(0, |start, p| {
                let first = *start;
                *start += p.polygon.vertices().len();
                Some(first)
            })
            .collect();
        Self {
            camera,
            planes: planes.to_vec(),
            features: features.to_vec(),
            side_range,
            reach,
            face_start,
        }
    }

    /// The viewpoint of the camera pose `wTc` (see [`World::update_viewpoint`]).
    pub fn viewpoint(&self, world_from_camera: &Pose) -> Viewpoint {
        let mut view = Viewpoint::default();
        self.update_viewpoint(world_from_camera, &mut view);
        view
    }

    /// Prepares `view` for the camera pose `wTc`, once a step, so that the per-feature
    /// occlusion test runs only for the pairs of planes where it can succeed. The pairs are
    /// those whose screen boxes meet (`Bins`: near-linear in the planes), then polygon `j`
    /// can hide a feature of plane `i` only if (1) the centre and some of those features are
    /// strictly on opposite sides of `j`'s plane (the per-feature test's first condition, from
    /// the scene's constant sides), and (2) those features can be inside the cone of rays from
    /// the centre through `j`: not when the corners of their bounding rectangle are all
    /// clearly outside one face of the cone ([`CONE_MARGIN`]). Both rule a pair out only when
    /// the per-feature test fails for every feature of the plane, so the classification is the
    /// same as testing every pair.
    pub fn update_viewpoint(&self, world_from_camera: &Pose, view: &mut Viewpoint) {
        let rotation_camera_from_world = world_from_camera
            .rotation
            .to_rotation_matrix()
            .matrix()
            .transpose();
        let centre = world_from_camera.translation.vector;
        view.rotation_camera_from_world = rotation_camera_from_world;
        view.translation_camera_from_world = -(rotation_camera_from_world * centre);
        view.centre = centre;
        let n = self.planes.len();
        view.centre_side.clear();
        view.centre_side.extend(
            self.planes
                .iter()
                .map(|p| p.polygon.signed_distance(&centre)),
        );
        view.faces.clear();
        for plane in &self.planes {
            cone_faces(&centre, plane.polygon.vertices(), &mut view.faces);
        }
        // The screen boxes of the polygons and of each plane's features (their rectangle,
        // widened by its slack), in the camera's normalised coordinates.
        let to_camera = |p: &Vector3<f64>| rotation_camera_from_world * (p - centre);
        let bins = &mut view.bins;
        bins.polygons.clear();
        bins.polygons.extend(
            self.planes
                .iter()
                .map(|p| screen_box(p.polygon.vertices().iter().map(to_camera), 0.0)),
        );
        bins.features.clear();
        bins.features.extend(self.reach.iter().map(|r| {
            r.as_ref()
                .and_then(|(corners, slack)| screen_box(corners.iter().map(to_camera), *slack))
        }));
        bins.build();
        view.occluders.clear();
        // (Room for every pair, once: no step reallocates it.)
        view.occluders.reserve(n * n);
        view.occluder_start.clear();
        view.occluder_start.push(0);
        for i in 0..n {
            let reach = self.reach[i]
                .as_ref()
                .map(|reach| (reach.0, cone_margin(&centre, reach)));
            let (occluders, faces_all) = (&mut view.occluders, &view.faces);
            let side = &view.centre_side;
            let first = occluders.len();
            view.bins.candidates(i, |j| {
                let (da, (lo, hi)) = (side[j], self.side_range[i * n + j]);
                let faces =
                    &faces_all[self.face_start[j]..][..self.planes[j].polygon.vertices().len()];
                let may = i != j
                    && ((da > 0.0 && lo < 0.0) || (da < 0.0 && hi > 0.0))
                    && reach.is_some_and(|(corners, margin)| {
                        !outside_cone(faces, &centre, &corners, margin)
                    });
                if may {
                    occluders.push(j as u32);
                }
            });
            // In polygon order, as every pair was tested.
            occluders[first..].sort_unstable();
            view.occluder_start.push(occluders.len());
        }
    }

    /// Every feature of the scene.
    pub fn features(&self) -> &[Feature] {
        &self.features
    }

    /// The exact pixel of feature `f` seen from the camera pose `wTc`, or `None` when it is not
    /// measured: behind the camera, outside the image, on the hidden side of its plane (unless
    /// the plane is two-sided), or hidden by another polygon on the line of sight.
    /// For a single feature: to observe many from one pose, prepare the [`Viewpoint`] once
    /// ([`World::viewpoint`]) and call [`World::observe_from`].
    pub fn observe(&self, world_from_camera: &Pose, f: usize) -> Option<Pixel> {
        self.observe_from(&self.viewpoint(world_from_camera), f)
    }

    /// How many features of each plane a camera at `wTc` measures (in view and not hidden),
    /// from one viewpoint: the scene's view checks ask this of the goal and the start.
    pub fn seen_per_plane(&self, world_from_camera: &Pose) -> Vec<usize> {
        let view = self.viewpoint(world_from_camera);
        self.planes
            .iter()
            .map(|plane| {
                plane
                    .features
                    .clone()
                    .filter(|&f| self.observe_from(&view, f).is_some())
                    .count()
            })
            .collect()
    }

    /// [`World::observe`] from a prepared viewpoint.
    pub fn observe_from(&self, view: &Viewpoint, f: usize) -> Option<Pixel> {
        match self.classify_from(view, f) {
            Sight::Measured(px) => Some(px),
            Sight::OutOfView | Sight::Hidden => None,
        }
    }

    /// Why feature `f` is or is not measured from `view` (see [`World::observe`]).
    pub fn classify_from(&self, view: &Viewpoint, f: usize) -> Sight {
        let feature = &self.features[f];
        let plane = &self.planes[feature.plane];
        let in_camera =
            view.rotation_camera_from_world * feature.position + view.translation_camera_from_world;
        let in_view = self
            .camera
            .image_of(&in_camera)
            .filter(|px| self.camera.contains(px));
        let Some(px) = in_view else {
            return Sight::OutOfView;
        };
        if !plane.two_sided && view.centre_side[feature.plane] <= 0.0 {
            return Sight::Hidden;
        }
        let i = feature.plane;
        let occluders = &view.occluders[view.occluder_start[i]..view.occluder_start[i + 1]];
        let occluded = occluders.iter().any(|&j| {
            let j = j as usize;
            self.planes[j].polygon.blocks_segment_from(
                &view.centre,
                &feature.position,
                view.centre_side[j],
                self.planes[j].polygon.signed_distance(&feature.position),
            )
        });
        if occluded {
            Sight::Hidden
        } else {
            Sight::Measured(px)
        }
    }
}

/// Where the `features` of `polygon` are: the corners of their bounding rectangle in the
/// polygon's coordinates and their largest distance to its plane (`None` without features).
fn reach(polygon: &crate::geometry::Polygon, features: &[Feature]) -> Option<Reach> {
    let first = polygon.to_flat(&features.first()?.position);
    let (lo, hi, off) = features.iter().fold((first, first, 0.0f64), |r, f| {
        let q = polygon.to_flat(&f.position);
        (
            Point2::new(r.0.x.min(q.x), r.0.y.min(q.y)),
            Point2::new(r.1.x.max(q.x), r.1.y.max(q.y)),
            r.2.max(polygon.signed_distance(&f.position).abs()),
        )
    });
    let corners = [(lo.x, lo.y), (hi.x, lo.y), (hi.x, hi.y), (lo.x, hi.y)]
        .map(|(x, y)| polygon.from_flat(&Point2::new(x, y)));
    Some((corners, off))
}

/// Appends the faces of the cone of rays from `apex` through the convex polygon `vertices`:
/// per edge, the unit normal of the plane through `apex` and the edge, oriented towards the
/// polygon's centroid (into the cone), or zero when the face is degenerate (the apex on the
/// edge's line, or in the polygon's plane). A point outside one face is not on any segment
/// from `apex` through the polygon.
fn cone_faces(apex: &Vector3<f64>, vertices: &[Vector3<f64>], faces: &mut Vec<Vector3<f64>>) {
    let centroid = vertices.iter().sum::<Vector3<f64>>() / vertices.len() as f64;
    for (k, a) in vertices.iter().enumerate() {
        let b = vertices[(k + 1) % vertices.len()];
        let normal = (a - apex).cross(&(b - apex));
        let inward = normal.dot(&(centroid - apex));
        let len = normal.norm();
        faces.push(if inward != 0.0 && len > 0.0 && inward.is_finite() {
            normal * (inward.signum() / len)
        } else {
            Vector3::zeros()
        });
    }
}

/// Whether the points `corners` are all more than `margin` outside one of the cone `faces`
/// (from [`cone_faces`] at `apex`).
fn outside_cone(
    faces: &[Vector3<f64>],
    apex: &Vector3<f64>,
    corners: &[Vector3<f64>; 4],
    margin: f64,
) -> bool {
    faces.iter().any(|face| {
        *face != Vector3::zeros() && corners.iter().all(|c| face.dot(&(c - apex)) < -margin)
    })
}

/// How far outside a cone face the corners of a plane's feature rectangle must be for the
/// plane's features to be outside it: their slack off the plane, plus [`CONE_MARGIN`] of the
/// rectangle's size and distance.
fn cone_margin(apex: &Vector3<f64>, (corners, slack): &Reach) -> f64 {
    let far = corners
        .iter()
        .map(|c| (c - apex).norm())
        .fold(0.0, f64::max);
    slack + CONE_MARGIN * (far + (corners[2] - corners[0]).norm())
}
