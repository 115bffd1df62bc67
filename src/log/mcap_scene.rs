//! What `run.mcap` draws of the scene: the static scene (planes, features, camera frusta), the
//! camera calibration, the path's entity, and poses and times in Foxglove's types.

use super::mcap_log::PATH_CAP;
use crate::geometry::{Intrinsics, Pose};
use crate::scene::Scene;
use crate::world::PLANE_COLORS;
use foxglove::schemas::{
    line_primitive, CameraCalibration, Color, FrameTransform, LinePrimitive, Point3,
    Pose as FxPose, Quaternion, SceneEntity, SceneUpdate, SpherePrimitive, TextPrimitive,
    Timestamp, TriangleListPrimitive, Vector3,
};
use foxglove::Encode;
use std::io;

/// An RGBA colour.
pub(super) fn color(r: f64, g: f64, b: f64, a: f64) -> Option<Color> {
    Some(Color { r, g, b, a })
}

/// The timestamp of simulated time `t` seconds, to the nanosecond.
pub(super) fn stamp(t: f64) -> Timestamp {
    let ns = (t * 1e9).round().max(0.0) as u64;
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

/// A pose as Foxglove's.
pub(super) fn fx_pose(p: &Pose) -> FxPose {
    let (t, q) = (p.translation.vector, p.rotation);
    FxPose {
        position: Some(Vector3 {
            x: t.x,
            y: t.y,
            z: t.z,
        }),
        orientation: Some(Quaternion {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        }),
    }
}

/// A point as Foxglove's.
pub(super) fn point3(v: &nalgebra::Vector3<f64>) -> Point3 {
    Point3 {
        x: v.x,
        y: v.y,
        z: v.z,
    }
}

pub(super) fn transform(t: f64, child: &str, p: &Pose) -> FrameTransform {
    let pose = fx_pose(p);
    FrameTransform {
        timestamp: Some(stamp(t)),
        parent_frame_id: "world".into(),
        child_frame_id: child.into(),
        translation: pose.position,
        rotation: pose.orientation,
    }
}

/// The bytes of the static scene's message.
pub(super) fn encoded_scene(scene: &Scene) -> io::Result<Vec<u8>> {
    let mut bytes = Vec::new();
    static_scene(scene)
        .encode(&mut bytes)
        .map_err(|e| io::Error::other(format!("cannot encode the static scene: {e}")))?;
    Ok(bytes)
}

/// The path entity of `/camera_path`, empty.
pub(super) fn path_update() -> SceneUpdate {
    SceneUpdate {
        deletions: vec![],
        entities: vec![SceneEntity {
            frame_id: "world".into(),
            id: "camera_path".into(),
            lines: vec![LinePrimitive {
                r#type: line_primitive::Type::LineStrip as i32,
                pose: Some(fx_pose(&Pose::identity())),
                thickness: 2.0,
                scale_invariant: true,
                points: Vec::with_capacity(PATH_CAP),
                color: color(1.0, 0.6, 0.0, 1.0),
                ..Default::default()
            }],
            ..Default::default()
        }],
    }
}

/// The camera's calibration (its timestamp set at each step).
pub(super) fn calibration(c: &Intrinsics) -> CameraCalibration {
    CameraCalibration {
        timestamp: None,
        frame_id: "camera".into(),
        width: c.width,
        height: c.height,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: vec![c.fx, 0.0, c.cx, 0.0, c.fy, c.cy, 0.0, 0.0, 1.0],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![
            c.fx, 0.0, c.cx, 0.0, 0.0, c.fy, c.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
    }
}

/// A camera frustum (image corners at depth `depth`) as a line list in the camera frame.
pub(super) fn frustum(
    c: &Intrinsics,
    depth: f64,
    (id, frame, label): (&str, &str, &str),
    rgb: (f64, f64, f64),
    label_corner: usize,
) -> SceneEntity {
    let corner = |u: f64, v: f64| {
        point3(&(nalgebra::Vector3::new((u - c.cx) / c.fx, (v - c.cy) / c.fy, 1.0) * depth))
    };
    let (w, h) = (c.width as f64, c.height as f64);
    let corners = [
        corner(0.0, 0.0),
        corner(w, 0.0),
        corner(w, h),
        corner(0.0, h),
    ];
    let o = Point3 {
        x: 0.0,
        y: 0.0,
        z: 0.0,
    };
    let mut points = Vec::new();
    for i in 0..4 {
        points.extend([o, corners[i], corners[i], corners[(i + 1) % 4]]);
    }
    // The label at a corner of its own, so that the two cameras' labels stay apart when the
    // frusta coincide (at the goal).
    let at = corners[label_corner % 4];
    let mut label_pose = Pose::identity();
    label_pose.translation.vector = nalgebra::Vector3::new(at.x, at.y, at.z);
    SceneEntity {
        frame_id: frame.into(),
        id: id.into(),
        frame_locked: true,
        texts: vec![TextPrimitive {
            pose: Some(fx_pose(&label_pose)),
            billboard: true,
            font_size: 13.0,
            scale_invariant: true,
            color: color(rgb.0, rgb.1, rgb.2, 1.0),
            text: label.into(),
        }],
        lines: vec![LinePrimitive {
            r#type: line_primitive::Type::LineList as i32,
            pose: Some(fx_pose(&Pose::identity())),
            thickness: 2.0,
            scale_invariant: true,
            points,
            color: color(rgb.0, rgb.1, rgb.2, 1.0),
            ..Default::default()
        }],
        ..Default::default()
    }
}

/// The static scene: each plane as a translucent triangle fan with its outline and name, the
/// feature points as small spheres, and both camera frusta.
pub(super) fn static_scene(scene: &Scene) -> SceneUpdate {
    let mut entities = Vec::new();
    let extent = scene
        .features
        .iter()
        .map(|f| (f.position - scene.world_from_goal.translation.vector).norm())
        .fold(0.0, f64::max);
    for (i, plane) in scene.planes.iter().enumerate() {
        let [r, g, b] = PLANE_COLORS[i % PLANE_COLORS.len()].map(|c| c as f64 / 255.0);
        let v = plane.polygon.vertices();
        let mut tri = Vec::new();
        for k in 1..v.len() - 1 {
            tri.extend([point3(&v[0]), point3(&v[k]), point3(&v[k + 1])]);
        }
        let centroid = v.iter().sum::<nalgebra::Vector3<f64>>() / v.len() as f64;
        let mut label = Pose::identity();
        label.translation.vector = centroid;
        entities.push(SceneEntity {
            frame_id: "world".into(),
            id: format!("plane/{}", plane.name),
            triangles: vec![TriangleListPrimitive {
                pose: Some(fx_pose(&Pose::identity())),
                points: tri,
                color: color(r, g, b, 0.35),
                ..Default::default()
            }],
            lines: vec![LinePrimitive {
                r#type: line_primitive::Type::LineLoop as i32,
                pose: Some(fx_pose(&Pose::identity())),
                thickness: 2.0,
                scale_invariant: true,
                points: v.iter().map(point3).collect(),
                color: color(r, g, b, 1.0),
                ..Default::default()
            }],
            texts: vec![TextPrimitive {
                pose: Some(fx_pose(&label)),
                billboard: true,
                font_size: 14.0,
                scale_invariant: true,
                color: color(1.0, 1.0, 1.0, 1.0),
                text: plane.name.clone(),
            }],
            spheres: scene.features[plane.features.clone()]
                .iter()
                .map(|f| {
                    let mut at = Pose::identity();
                    at.translation.vector = f.position;
                    let s = 0.01 * extent.max(0.1);
                    SpherePrimitive {
                        pose: Some(fx_pose(&at)),
                        size: Some(Vector3 { x: s, y: s, z: s }),
                        color: color(r, g, b, 1.0),
                    }
                })
                .collect(),
            ..Default::default()
        });
    }
    let depth = 0.15 * extent.max(0.1);
    entities.push(frustum(
        &scene.camera,
        depth,
        ("frustum/camera", "camera", "camera"),
        (1.0, 0.6, 0.0),
        2,
    ));
    entities.push(frustum(
        &scene.camera,
        depth,
        ("frustum/goal", "goal_camera", "goal"),
        (0.2, 0.5, 1.0),
        0,
    ));
    SceneUpdate {
        deletions: vec![],
        entities,
    }
}

/// The reconstructed planes (section 5) in the goal camera frame: each plane's goal-image
/// features back-projected onto its estimated plane.
pub(super) fn reconstruction_entities(
    scene: &Scene,
    planes: &[crate::control::PlaneReconstruction],
) -> Vec<SceneEntity> {
    let world = scene.world();
    let goal = world.viewpoint(&scene.world_from_goal);
    planes
        .iter()
        .map(|r| {
            let plane = &scene.planes[r.plane];
            let spheres = plane
                .features
                .clone()
                .filter_map(|f| world.observe_from(&goal, f))
                .filter_map(|px| {
                    let m = scene.camera.ray_of(&px)?;
                    let ray = nalgebra::Vector3::new(m.x, m.y, 1.0);
                    let along = r.normal.dot(&ray);
                    (along > 1e-9).then(|| ray * (r.distance / along))
                })
                .map(|p| {
                    let mut at = Pose::identity();
                    at.translation.vector = p;
                    SpherePrimitive {
                        pose: Some(fx_pose(&at)),
                        // Magenta, unlike any plane's colour, and seen on a light background
                        // as on a dark one.
                        size: Some(Vector3 {
                            x: 0.016,
                            y: 0.016,
                            z: 0.016,
                        }),
                        color: color(0.85, 0.1, 0.65, 1.0),
                    }
                })
                .collect();
            SceneEntity {
                frame_id: "goal_camera".into(),
                id: format!("reconstruction/{}", plane.name),
                frame_locked: true,
                spheres,
                ..Default::default()
            }
        })
        .collect()
}
