//! The starts of a batch's runs: each run's seed from the batch's, and its start pose drawn
//! from `[batch]` with it.

use crate::geometry::{exp_se3, Pose, Twist};
use crate::scene::{vary, BatchSpec, Scene};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The seed of run `i` of a batch seeded `seed` (SplitMix64 of the pair).
pub fn run_seed(seed: u64, i: u64) -> u64 {
    let mut z = seed
        ^ i.wrapping_mul(0x9e37_79b9_7f4a_7c15)
            .wrapping_add(0x6a09_e667_f3bc_c909);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A random start drawn from `[batch]` with the run's seed: `None` when 1000 draws all fail
/// the visibility constraint. A plane is in view at a start when a homography can be estimated
/// from its exact pixels: 4 or more of its features seen both from the start and in the goal
/// image, not all on a line (a start that sees one row of a grid gives no law anything to
/// start from).
pub fn draw_start(scene: &Scene, spec: &BatchSpec, seed: u64) -> Option<Pose> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(1);
    let world = scene.world();
    let goal_view = world.viewpoint(&scene.world_from_goal);
    let (mut cur, mut goal) = (Vec::new(), Vec::new());
    let mut in_view = |view: &crate::world::Viewpoint, features: std::ops::Range<usize>| {
        cur.clear();
        goal.clear();
        for f in features {
            let ray = |px: Option<crate::geometry::Pixel>| scene.camera.ray_of(&px?);
            if let (Some(p), Some(q)) = (
                ray(world.observe_from(view, f)),
                ray(world.observe_from(&goal_view, f)),
            ) {
                cur.push(p);
                goal.push(q);
            }
        }
        crate::vision::homography::estimate(&cur, &goal).is_some()
    };
    let centre = if spec.around_start {
        scene.world_from_start
    } else {
        scene.world_from_goal
    };
    let need = if spec.all_planes_visible {
        scene.planes.len()
    } else {
        1
    };
    for _ in 0..1000 {
        let b = spec.position_box;
        let offset = [
            rng.gen_range(-b[0]..=b[0]),
            rng.gen_range(-b[1]..=b[1]),
            rng.gen_range(-b[2]..=b[2]),
        ];
        // A uniform axis (normalised Gaussian) and a uniform angle.
        let axis: nalgebra::Vector3<f64> = loop {
            let v = nalgebra::Vector3::new(
                rng.gen_range(-1.0..1.0),
                rng.gen_range(-1.0..1.0),
                rng.gen_range(-1.0..1.0),
            );
            let n = v.norm();
            if n > 1e-3 && n <= 1.0 {
                break v / n;
            }
        };
        let angle: f64 = rng.gen_range(0.0..=spec.max_rotation_deg.to_radians());
        let w = axis * angle;
        let step = exp_se3(&Twist::translation(nalgebra::Vector3::from(offset)))
            * exp_se3(&Twist::rotation(w));
        let start = centre * step;
        let view = world.viewpoint(&start);
        let seen = scene
            .planes
            .iter()
            .filter(|p| in_view(&view, p.features.clone()))
            .count();
        if seen >= need {
            return Some(start);
        }
    }
    None
}

/// The values of `[batch.vary]` for run `run` of a batch seeded `seed` (empty without).
pub fn run_values(scene: &Scene, seed: u64, run: u64) -> Vec<f64> {
    vary::draw(&scene.batch.vary, run_seed(seed, run))
}

/// The scene of run `run` of a batch seeded `seed`, as the batch runs it: the start drawn from
/// `[batch]` with the run's seed, that seed for the noise, and the run's values of `[batch.vary]`
/// (`servo run --batch-run` replays a run of a batch with it). `None` when no start can be
/// drawn (the run's status is `invalid_start`).
pub fn run_scene(scene: &Scene, seed: u64, run: u64) -> Option<Scene> {
    let start = draw_start(scene, &scene.batch, run_seed(seed, run))?;
    let mut s = if scene.batch.vary.is_empty() {
        scene.clone()
    } else {
        let values = run_values(scene, seed, run);
        // The ranges were validated with the scene: a drawn value is a valid one.
        scene
            .with(&vary::overlay(&scene.batch.vary, &values))
            .unwrap_or_else(|e| panic!("a value of [batch.vary] the scene refuses: {e}"))
    };
    s.world_from_start = start;
    s.noise.seed = run_seed(seed, run);
    Some(s)
}
