//! Convex planar polygons in 3D: the planar patches of a scene.

use nalgebra::{Point2, Vector2, Vector3};
use std::fmt;

/// Why a list of vertices is not a convex planar polygon.
#[derive(Debug, Clone, PartialEq)]
pub enum PolygonError {
    /// Fewer than 3 vertices (how many there are).
    TooFewVertices(usize),
    /// The vertices span no plane (all equal or collinear).
    Degenerate,
    /// A vertex is off the best plane by more than the tolerance.
    NotCoplanar {
        /// Largest distance of a vertex to the best plane, metres.
        residual: f64,
        /// The distance accepted, metres.
        tolerance: f64,
    },
    /// The boundary turns the wrong way or doubles back.
    NotConvex {
        /// Index of the vertex where it does.
        vertex: usize,
    },
}

impl fmt::Display for PolygonError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::TooFewVertices(n) => write!(f, "a polygon needs at least 3 vertices, got {n}"),
            Self::Degenerate => write!(f, "the vertices are collinear or repeated: they span no plane"),
            Self::NotCoplanar { residual, tolerance } => write!(
                f,
                "the vertices are not coplanar: a vertex lies {residual:.3e} m from the best plane \
                 (tolerance {tolerance:.1e} m)"
            ),
            Self::NotConvex { vertex } => write!(
                f,
                "the polygon is not convex (or its vertices are not in boundary order) at vertex {vertex}"
            ),
        }
    }
}

/// A convex polygon `n^T P = offset` with its vertices in boundary order (world frame).
///
/// The normal's orientation is set by the scene (towards the goal camera); [`Polygon::flip`]
/// reverses it.
#[derive(Debug, Clone)]
pub struct Polygon {
    vertices: Vec<Vector3<f64>>,
    normal: Vector3<f64>,
    offset: f64,
    /// In-plane orthonormal basis `(e1, e2)` with `e1 x e2 = normal`.
    e1: Vector3<f64>,
    e2: Vector3<f64>,
    /// Vertices in the `(e1, e2)` basis, counter-clockwise about `normal`.
    flat: Vec<Point2<f64>>,
    /// Per edge of `flat`, its start and unit direction (the inside is on the left).
    edges: Vec<(Point2<f64>, Vector2<f64>)>,
}

/// The edges of a convex loop: start and unit direction.
fn edges(flat: &[Point2<f64>]) -> Vec<(Point2<f64>, Vector2<f64>)> {
    let n = flat.len();
    (0..n)
        .map(|i| (flat[i], (flat[(i + 1) % n] - flat[i]).normalize()))
        .collect()
}

impl Polygon {
    /// Builds a polygon, checking that it has 3+ vertices that are coplanar (to `1e-6` of the
    /// polygon's size, at least 1e-6 m) and form a convex boundary.
    pub fn new(vertices: Vec<Vector3<f64>>) -> Result<Self, PolygonError> {
        let n = vertices.len();
        if n < 3 {
            return Err(PolygonError::TooFewVertices(n));
        }
        // Newell's method: robust normal for a planar or nearly planar loop.
        let mut normal = Vector3::zeros();
        for i in 0..n {
            let (a, b) = (vertices[i], vertices[(i + 1) % n]);
            normal += Vector3::new(
                (a.y - b.y) * (a.z + b.z),
                (a.z - b.z) * (a.x + b.x),
                (a.x - b.x) * (a.y + b.y),
            );
        }
        let centroid = vertices.iter().sum::<Vector3<f64>>() / n as f64;
        let extent = vertices
            .iter()
            .map(|v| (v - centroid).norm())
            .fold(0.0, f64::max);
        if normal.norm() <= 1e-12 * extent.max(1e-300) * extent {
            return Err(PolygonError::Degenerate);
        }
        let normal = normal.normalize();
        let tolerance = 1e-6 * extent.max(1.0);
        let residual = vertices
            .iter()
            .map(|v| normal.dot(&(v - centroid)).abs())
            .fold(0.0, f64::max);
        if residual > tolerance {
            return Err(PolygonError::NotCoplanar {
                residual,
                tolerance,
            });
        }
        let e1 = (vertices[1] - vertices[0]).normalize();
        let e1 = (e1 - normal * normal.dot(&e1)).normalize();
        let e2 = normal.cross(&e1);
        let flat: Vec<Point2<f64>> = vertices
            .iter()
            .map(|v| Point2::new(e1.dot(v), e2.dot(v)))
            .collect();
        // Newell's normal makes the loop counter-clockwise: every turn must be to the left.
        for i in 0..n {
            let (a, b, c) = (flat[i], flat[(i + 1) % n], flat[(i + 2) % n]);
            let cross = (b - a).perp(&(c - b));
            if cross <= 1e-12 * extent * extent {
                return Err(PolygonError::NotConvex {
                    vertex: (i + 1) % n,
                });
            }
        }
        let offset = normal.dot(&centroid);
        Ok(Self {
            vertices,
            normal,
            offset,
            e1,
            e2,
            edges: edges(&flat),
            flat,
        })
    }

    /// The vertices, in order (world frame).
    pub fn vertices(&self) -> &[Vector3<f64>] {
        &self.vertices
    }

    /// Unit normal `n` of `n^T P = offset`.
    pub fn normal(&self) -> &Vector3<f64> {
        &self.normal
    }

    /// The offset `c` of the support plane `n^T X = c` (unit normal `n`).
    pub fn offset(&self) -> f64 {
        self.offset
    }

    /// Reverses the normal (and the in-plane basis), keeping the same set of points.
    pub fn flip(&mut self) {
        self.normal = -self.normal;
        self.offset = -self.offset;
        std::mem::swap(&mut self.e1, &mut self.e2);
        for p in &mut self.flat {
            *p = Point2::new(p.y, p.x);
        }
        self.flat.reverse();
        self.edges = edges(&self.flat);
    }

    /// Signed distance of a point to the plane, positive on the normal's side.
    pub fn signed_distance(&self, p: &Vector3<f64>) -> f64 {
        self.normal.dot(p) - self.offset
    }

    /// In-plane coordinates of a point (its projection onto the plane).
    pub fn to_flat(&self, p: &Vector3<f64>) -> Point2<f64> {
        Point2::new(self.e1.dot(p), self.e2.dot(p))
    }

    /// The 3D point of in-plane coordinates.
    pub fn from_flat(&self, q: &Point2<f64>) -> Vector3<f64> {
        self.e1 * q.x + self.e2 * q.y + self.normal * self.offset
    }

    /// In-plane vertices, counter-clockwise about the normal.
    pub fn flat_vertices(&self) -> &[Point2<f64>] {
        &self.flat
    }

    /// Whether the projection of `p` onto the plane is inside the polygon, with a margin
    /// (positive margin shrinks the polygon).
    pub fn contains_flat(&self, q: &Point2<f64>, margin: f64) -> bool {
        self.edges
            .iter()
            .all(|(a, dir)| dir.perp(&(q - a)) >= margin)
    }

    /// Whether the open segment `a -> b` crosses the polygon's interior strictly between its
    /// ends (the ends themselves, within `1e-9` of the segment length, do not count).
    pub fn blocks_segment(&self, a: &Vector3<f64>, b: &Vector3<f64>) -> bool {
        self.blocks_segment_from(a, b, self.signed_distance(a), self.signed_distance(b))
    }

    /// [`Polygon::blocks_segment`] with the ends' signed distances `da`, `db` already known.
    pub fn blocks_segment_from(
        &self,
        a: &Vector3<f64>,
        b: &Vector3<f64>,
        da: f64,
        db: f64,
    ) -> bool {
        if da * db >= 0.0 {
            return false;
        }
        let s = da / (da - db);
        if !(1e-9..=1.0 - 1e-9).contains(&s) {
            return false;
        }
        let hit = a + (b - a) * s;
        self.contains_flat(&self.to_flat(&hit), 0.0)
    }
}
