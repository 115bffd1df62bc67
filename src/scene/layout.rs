//! The scene's geometry from its file: camera poses (theta-u or look-at), the planes'
//! polygons and the sampling of their features.

use super::build::{finite, Invalid};
use super::error::FieldPath;
use super::spec::{FeatureSpec, PlaneSpec, PoseSpec};
use super::{MAX_FEATURES, MAX_PLANE_FEATURES};
use crate::geometry::{exp_se3, Polygon, Pose, Twist};
use crate::model::Feature;
use nalgebra::{Matrix3, Point2, Rotation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};

/// A camera pose from a position and either theta-u (degrees) or a look-at target.
/// A point `v` within [`super::MAX_DISTANCE_M`] of the world's origin on every axis (beyond,
/// the geometry's products overflow and a polygon would be reported with the wrong fault).
fn within_reach(at: FieldPath, v: &[f64; 3]) -> Result<(), Invalid> {
    match v.iter().find(|c| c.abs() > super::MAX_DISTANCE_M) {
        None => Ok(()),
        Some(c) => Err((
            at,
            format!(
                "coordinates within {} m of the origin, got {c:?}",
                super::MAX_DISTANCE_M
            ),
        )),
    }
}

pub(super) fn pose(spec: &PoseSpec, at: FieldPath) -> Result<Pose, Invalid> {
    finite(at.key("position"), &spec.position)?;
    within_reach(at.key("position"), &spec.position)?;
    let position = Vector3::from(spec.position);
    let rotation = match (spec.theta_u_deg, spec.look_at) {
        (Some(_), Some(_)) => {
            return Err((
                at.key("look_at"),
                "give either theta_u_deg or look_at, not both".into(),
            ))
        }
        (Some(tu), None) => {
            finite(at.key("theta_u_deg"), &tu)?;
            if spec.up.is_some() {
                return Err((
                    at.key("up"),
                    "up goes with look_at, not with theta_u_deg".into(),
                ));
            }
            let w = Vector3::from(tu) * std::f64::consts::PI / 180.0;
            exp_se3(&Twist::rotation(w)).rotation
        }
        (None, Some(target)) => {
            finite(at.key("look_at"), &target)?;
            let up = spec.up.unwrap_or([0.0, -1.0, 0.0]);
            finite(at.key("up"), &up)?;
            look_at(&position, &Vector3::from(target), &Vector3::from(up))
                .map_err(|m| (at.key("look_at"), m))?
        }
        (None, None) if spec.up.is_some() => {
            return Err((
                at.key("up"),
                "up goes with look_at (give look_at, or remove up)".into(),
            ))
        }
        (None, None) => UnitQuaternion::identity(),
    };
    Ok(Pose::from_parts(position.into(), rotation))
}

/// The orientation whose optical axis (z) points from `eye` to `target`, with `up` appearing
/// upwards in the image (camera y points down, so `y` is `-up` made orthogonal to z).
fn look_at(
    eye: &Vector3<f64>,
    target: &Vector3<f64>,
    up: &Vector3<f64>,
) -> Result<UnitQuaternion<f64>, String> {
    let z = target - eye;
    if z.norm() < 1e-9 {
        return Err("look_at must differ from position".into());
    }
    let z = z.normalize();
    let down = -(up - z * z.dot(up));
    if down.norm() < 1e-9 * up.norm().max(1e-300) || up.norm() == 0.0 {
        return Err("up is parallel to the viewing direction (or zero): give another up".into());
    }
    let y = down.normalize();
    let x = y.cross(&z);
    let r = Matrix3::from_columns(&[x, y, z]);
    Ok(UnitQuaternion::from_rotation_matrix(
        &Rotation3::from_matrix_unchecked(r),
    ))
}

/// The plane's polygon, its normal turned towards the goal camera centre.
pub(super) fn polygon(p: &PlaneSpec, at: &FieldPath, goal: &Pose) -> Result<Polygon, Invalid> {
    for (j, v) in p.vertices.iter().enumerate() {
        finite(at.key("vertices").index(j), v)?;
        within_reach(at.key("vertices").index(j), v)?;
    }
    let vertices = p.vertices.iter().map(|v| Vector3::from(*v)).collect();
    let mut polygon = Polygon::new(vertices).map_err(|e| (at.key("vertices"), e.to_string()))?;
    let side = polygon.signed_distance(&goal.translation.vector);
    if side.abs() < 1e-6 {
        return Err((
            at.key("vertices"),
            format!(
                "the goal camera lies in the plane of {:?}: it must see the plane's front",
                p.name
            ),
        ));
    }
    if side < 0.0 {
        polygon.flip();
    }
    Ok(polygon)
}

pub(super) fn plane_features(
    spec: &FeatureSpec,
    name: &str,
    polygon: &Polygon,
    plane: usize,
    at: &FieldPath,
    out: &mut Vec<Feature>,
) -> Result<(), Invalid> {
    let at = at.key("features");
    // Sizes are checked before anything is allocated: a grid of 100000 x 100000 is a typo,
    // not 1e10 features.
    let (asked, key) = match spec {
        FeatureSpec::Grid([nx, ny]) => (*nx as u64 * *ny as u64, "grid"),
        FeatureSpec::Random(count) => (*count as u64, "random"),
        FeatureSpec::Points(points) => (points.len() as u64, "points"),
    };
    if asked > MAX_PLANE_FEATURES as u64 {
        return Err((
            at.key(key),
            format!(
                "{asked} features on one plane; at most {MAX_PLANE_FEATURES} (a servo loop \
                 tracks tens to hundreds a plane)"
            ),
        ));
    }
    if out.len() as u64 + asked > MAX_FEATURES as u64 {
        return Err((
            at.key(key),
            format!(
                "{} features in the scene with this plane's; at most {MAX_FEATURES}",
                out.len() as u64 + asked
            ),
        ));
    }
    let flat = polygon.flat_vertices();
    let (lo, hi) = flat.iter().fold(
        (
            Point2::new(f64::MAX, f64::MAX),
            Point2::new(f64::MIN, f64::MIN),
        ),
        |(lo, hi), q| {
            (
                Point2::new(lo.x.min(q.x), lo.y.min(q.y)),
                Point2::new(hi.x.max(q.x), hi.y.max(q.y)),
            )
        },
    );
    let mut push = |q: Point2<f64>| {
        out.push(Feature {
            position: polygon.from_flat(&q),
            plane,
        })
    };
    match spec {
        FeatureSpec::Grid([nx, ny]) => {
            if *nx == 0 || *ny == 0 {
                return Err((
                    at.key("grid"),
                    "grid needs at least one point along each side".into(),
                ));
            }
            // Cell centres of an nx x ny grid over the bounding rectangle, inside the polygon.
            for j in 0..*ny {
                for i in 0..*nx {
                    let q = Point2::new(
                        lo.x + (hi.x - lo.x) * (i as f64 + 0.5) / *nx as f64,
                        lo.y + (hi.y - lo.y) * (j as f64 + 0.5) / *ny as f64,
                    );
                    if polygon.contains_flat(&q, 0.0) {
                        push(q);
                    }
                }
            }
        }
        FeatureSpec::Random(count) => {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x5eed_f00d ^ plane as u64);
            let mut placed = 0;
            let mut tries = 0u64;
            while placed < *count {
                tries += 1;
                if tries > 1000 * (*count as u64 + 1) {
                    return Err((
                        at.key("random"),
                        "could not place random points inside the polygon".into(),
                    ));
                }
                let q = Point2::new(rng.gen_range(lo.x..=hi.x), rng.gen_range(lo.y..=hi.y));
                if polygon.contains_flat(&q, 0.0) {
                    push(q);
                    placed += 1;
                }
            }
        }
        FeatureSpec::Points(points) => {
            let extent = (hi - lo).norm().max(1.0);
            for (j, pt) in points.iter().enumerate() {
                let at = at.key("points").index(j);
                finite(at.clone(), pt)?;
                let v = Vector3::from(*pt);
                let off = polygon.signed_distance(&v).abs();
                if off > 1e-6 * extent {
                    return Err((
                        at,
                        format!("the point lies {off:.3e} m off the plane of {:?}", name),
                    ));
                }
                let q = polygon.to_flat(&v);
                if !polygon.contains_flat(&q, -1e-9 * extent) {
                    return Err((
                        at,
                        format!("the point is outside the polygon of {:?}", name),
                    ));
                }
                push(q);
            }
        }
    }
    Ok(())
}
