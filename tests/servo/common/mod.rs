//! Shared helpers for the integration tests.
#![allow(dead_code)]

use servo::scene::Scene;
use std::path::Path;

/// The test scenes' camera: 640 x 480, f = 800 px, centred.
pub const CAMERA: &str = "[camera]
width = 640
height = 480
fx = 800.0
fy = 800.0
cx = 320.0
cy = 240.0";

/// A noise-free two-plane scene; `start` and `extra` are TOML spliced in.
pub fn scene_text(start: &str, extra: &str) -> String {
    format!(
        r#"
name = "test"
{CAMERA}
[goal]
position = [0.0, 0.0, 0.0]
[start]
{start}
[[plane]]
name = "A"
vertices = [[-0.3, -0.2, 1.0], [0.0, -0.2, 1.1], [0.0, 0.2, 1.1], [-0.3, 0.2, 1.0]]
features = {{ grid = [4, 4] }}
[[plane]]
name = "B"
vertices = [[0.02, -0.2, 1.1], [0.3, -0.2, 0.95], [0.3, 0.2, 0.95], [0.02, 0.2, 1.1]]
features = {{ grid = [4, 4] }}
{extra}
"#
    )
}

/// The first line of the error a scene file `text` is refused with (its file, line, field and
/// what is wrong); panics when it is accepted.
pub fn refusal(text: &str) -> String {
    match Scene::parse(Path::new("bad.toml"), text) {
        Ok(_) => panic!("scene accepted:\n{text}"),
        Err(e) => e.to_string().lines().next().unwrap_or_default().to_string(),
    }
}

pub fn parse(text: &str) -> Scene {
    Scene::parse(Path::new("test.toml"), text).unwrap_or_else(|e| panic!("{e}"))
}

pub fn shipped(name: &str) -> Scene {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("configs")
        .join(name);
    Scene::load(&path).unwrap_or_else(|e| panic!("{e}"))
}

/// A 12-run batch of `proposed` and `pbvs` (seed 5, one shard, 2 jobs, no per-run logs) into
/// `out`; tests change the fields they are about.
pub fn batch_options(out: std::path::PathBuf) -> servo::batch::BatchOptions {
    servo::batch::BatchOptions {
        runs: 12,
        seed: 5,
        laws: vec![
            servo::control::LawKind::Proposed.into(),
            servo::control::LawKind::Pbvs.into(),
        ],
        shard: (1, 1),
        jobs: 2,
        out,
        logs: servo::batch::Logs::None,
        log_options: Default::default(),
        force: false,
        resume: false,
        progress: false,
    }
}

/// Options of a run with full logs written into `out` (default log options).
pub fn run_options(out: std::path::PathBuf) -> servo::experiment::RunOptions {
    servo::experiment::RunOptions {
        out: Some(out),
        force: false,
        progress: false,
        logs: Default::default(),
    }
}

/// What `law` observes at the first step of `scene` from `frame` (the truth for an oracle).
pub fn observation<'a>(
    scene: &'a Scene,
    frame: &'a servo::world::Frame,
    goal_px: &'a [Option<servo::geometry::Pixel>],
    law: &dyn servo::control::Controller,
) -> servo::control::Observation<'a> {
    servo::control::Observation {
        step: 0,
        camera: scene.believed_camera(),
        measured: &frame.measured,
        goal_px,
        truth: law.is_oracle().then_some(servo::control::Truth {
            world_from_camera: scene.world_from_start(),
            world_from_goal: scene.world_from_goal(),
        }),
    }
}

/// Image velocity of a static point `p` (camera frame) under the camera twist `xi`, by central
/// differences of the exact motion `exp(s xi)`.
pub fn image_velocity(
    p: &nalgebra::Vector3<f64>,
    xi: &servo::geometry::Twist,
) -> nalgebra::Vector2<f64> {
    let h = 1e-6;
    let at = |s: f64| {
        let cam: servo::geometry::Pose = servo::geometry::exp_se3(&(*xi * s));
        let q = cam.inverse_transform_point(&(*p).into());
        nalgebra::Vector2::new(q.x / q.z, q.y / q.z)
    };
    (at(h) - at(-h)) / (2.0 * h)
}

/// The nearest plane the ray through pixel centre `(u, v)` from `pose` meets, independently of
/// the renderer: its index, the hit's depth along the ray and its flat coordinates on the
/// plane; `Some(None)` for the background, `None` where rounding could decide (the ray within
/// 1e-7 of the depth of a polygon edge, or two surfaces at depths within 1e-5 of each other).
pub fn nearest_hit(
    scene: &Scene,
    pose: &servo::geometry::Pose,
    u: f64,
    v: f64,
) -> Option<Option<(usize, f64, nalgebra::Point2<f64>)>> {
    let m = scene
        .true_camera()
        .ray_of(&servo::geometry::Pixel::new(u, v))
        .expect("a lens the scene accepts is invertible over its image");
    let dir = pose.rotation * nalgebra::Vector3::new(m.x, m.y, 1.0);
    let centre = pose.translation.vector;
    let mut hits = vec![];
    for (i, plane) in scene.planes().iter().enumerate() {
        let (n, offset) = (plane.polygon.normal(), plane.polygon.offset());
        let along = n.dot(&dir);
        if along.abs() < 1e-12 {
            continue;
        }
        let depth = (offset - n.dot(&centre)) / along; // the camera frame's z of the hit
        if depth <= 1e-3 {
            continue;
        }
        let q = plane.polygon.to_flat(&(centre + dir * depth));
        let eps = 1e-7 * depth;
        match (
            plane.polygon.contains_flat(&q, eps),
            plane.polygon.contains_flat(&q, -eps),
        ) {
            (true, _) => hits.push((i, depth, q)),
            (false, true) => return None,
            (false, false) => {}
        }
    }
    hits.sort_by(|a, b| a.1.total_cmp(&b.1));
    if let [(_, d0, _), (_, d1, _), ..] = hits[..] {
        if (d1 - d0) < 1e-5 * d0 {
            return None;
        }
    }
    Some(hits.first().copied())
}
