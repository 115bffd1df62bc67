//! The proposed law in the closed loop on the shipped multi-plane scene, against the oracle.

use crate::common;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use servo::control::{make_controller, LawKind};
use servo::scene::Scene;
use servo::sim::{self, Outcome, Recorder, Status, StepRecord};

/// Records the largest deviation of one feature's true image path from the straight line
/// between its start and goal pixels.
struct PointPath {
    feature: usize,
    start: Option<servo::geometry::Pixel>,
    max_dev: f64,
}

impl Recorder for PointPath {
    fn record(&mut self, rec: &StepRecord) -> std::io::Result<()> {
        if let (Some(p), Some(g)) = (rec.frame.true_px[self.feature], rec.goal_px[self.feature]) {
            let a = *self.start.get_or_insert(p);
            let (ab, ap) = (g - a, p - a);
            let dev = if ab.norm() > 0.0 {
                ab.perp(&ap).abs() / ab.norm()
            } else {
                ap.norm()
            };
            self.max_dev = self.max_dev.max(dev);
        }
        Ok(())
    }
}

fn run_tracking(scene: &Scene, law: LawKind, feature: usize) -> (Outcome, f64) {
    let mut c = make_controller(law, &scene.setup());
    let mut rec = PointPath {
        feature,
        start: None,
        max_dev: 0.0,
    };
    let out = sim::run(scene, c.as_mut(), &mut rec, None).unwrap();
    (out, rec.max_dev)
}

fn run(scene: &Scene, law: LawKind) -> Outcome {
    run_tracking(scene, law, 0).0
}

/// The proposed law's default reference point: seen at the start and in the goal image, goal
/// pixel nearest the principal point.
fn reference_feature(s: &Scene) -> usize {
    let world = s.world();
    let centre = servo::geometry::Pixel::new(s.believed_camera().cx, s.believed_camera().cy);
    (0..s.features().len())
        .filter(|&f| world.observe(s.world_from_start(), f).is_some())
        .min_by(|&a, &b| {
            let d = |f| (world.observe(s.world_from_goal(), f).unwrap() - centre).norm();
            d(a).total_cmp(&d(b))
        })
        .unwrap()
}

/// Random starts around the goal that see at least two planes (4+ features each).
fn random_starts(base: &Scene, count: usize, seed: u64) -> Vec<Scene> {
    random_starts_seeing(base, count, seed, 2, 4, 25.0)
}

/// Random starts around the goal, rotated up to `max_angle_deg` about a random axis, that see
/// at least `planes` planes (`features`+ features each).
fn random_starts_seeing(
    base: &Scene,
    count: usize,
    seed: u64,
    planes: usize,
    features: usize,
    max_angle_deg: f64,
) -> Vec<Scene> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let world = base.world();
    let mut out = Vec::new();
    while out.len() < count {
        let p = Vector3::new(
            rng.gen_range(-0.2..0.2),
            rng.gen_range(-0.15..0.15),
            rng.gen_range(-0.4..0.1),
        );
        let axis = Vector3::new(
            rng.gen_range(-1.0..1.0),
            rng.gen_range(-1.0..1.0),
            rng.gen_range(-1.0..1.0),
        );
        let q = UnitQuaternion::from_scaled_axis(
            axis.normalize() * rng.gen_range(0.0..max_angle_deg.to_radians()),
        );
        let start = Isometry3::from_parts(Translation3::from(p), q);
        let planes_seen = base
            .planes()
            .iter()
            .filter(|pl| {
                pl.features
                    .clone()
                    .filter(|&f| world.observe(&start, f).is_some())
                    .count()
                    >= features
            })
            .count();
        if planes_seen >= planes {
            out.push(base.with_start(start).unwrap());
        }
    }
    out
}

fn noise_free(s: Scene) -> Scene {
    s.with("[noise]\npixel_sigma = 0.0\ndrift_sigma = 0.0\n[stop]\ntranslation = 1e-3\nrotation_deg = 0.1")
        .unwrap()
}

#[test]
fn converges_noise_free_from_random_starts_with_a_near_straight_path() {
    let base = noise_free(common::shipped("paper-fig4.toml"));
    let starts = random_starts(&base, 60, 11);
    let mut steps = Vec::new();
    let mut worst_path: f64 = 0.0;
    let mut worst_jump: f64 = 0.0;
    let (mut image_p, mut image_o) = (0.0, 0.0);
    let (mut ref_p, mut ref_o, mut straighter) = (0.0f64, 0.0f64, 0);
    for (i, s) in starts.iter().enumerate() {
        let f = reference_feature(s);
        let (p, dev_p) = run_tracking(s, LawKind::Proposed, f);
        let (o, dev_o) = run_tracking(s, LawKind::PbvsOracle, f);
        ref_p = ref_p.max(dev_p);
        ref_o = ref_o.max(dev_o);
        straighter += (dev_p <= dev_o) as usize;
        assert_eq!(p.status, Status::Converged, "start {i}: {}", p.reason);
        assert_eq!(o.status, Status::Converged);
        steps.push(p.steps);
        worst_path = worst_path.max(p.metrics.max_path_deviation / p.metrics.straight_distance);
        worst_jump = worst_jump.max(p.metrics.max_twist_jump);
        image_p += p.metrics.mean_image_deviation_px;
        image_o += o.metrics.mean_image_deviation_px;
    }
    steps.sort();
    eprintln!(
        "proposed, noise-free, {} starts: all converged, median {} steps, worst path deviation {:.4} of the distance, largest twist jump {:.4}, mean image deviation {:.2} px (oracle {:.2} px)",
        starts.len(),
        steps[steps.len() / 2],
        worst_path,
        worst_jump,
        image_p / starts.len() as f64,
        image_o / starts.len() as f64
    );
    // Features leaving the view: see keeps_features_in_view_where_the_3d_law_loses_them.

    assert!(
        worst_path < 0.02,
        "camera path deviates {worst_path} of its length"
    );
    eprintln!(
        "reference point image path: largest deviation {ref_p:.3} px (oracle {ref_o:.3} px); straighter than the oracle in {straighter} of {} starts",
        starts.len()
    );
    // Its worst image-path deviation is below the 3D law's. (Not a straight line: here d* = 1 m
    // is off the fused virtual plane's true goal distance by about 10%; see the planar test.)
    assert!(
        ref_p < ref_o,
        "reference point deviates {ref_p} px, the oracle's {ref_o} px"
    );
}

#[test]
fn converges_under_noise_and_drift_on_the_shipped_scene() {
    let base = common::shipped("paper-fig4.toml");
    let mut finals = Vec::new();
    for seed in 0..10 {
        let s = base.with_seed(seed);
        let out = run(&s, LawKind::Proposed);
        assert_eq!(out.status, Status::Converged, "seed {seed}: {}", out.reason);
        finals.push((
            out.final_errors.translation,
            out.final_errors.rotation_deg,
            out.steps,
        ));
    }
    eprintln!(
        "proposed, 0.5 px noise + 0.02 px/step drift, 10 seeds: (final m, deg, steps) {finals:?}"
    );
}

#[test]
fn with_the_exact_goal_distance_the_reference_point_moves_on_a_straight_image_line() {
    // planar.toml: one plane 1 m in front of the goal and desired_depth = 1 m, so d* is exact.
    let base = noise_free(common::shipped("planar.toml"));
    let mut worst: f64 = 0.0;
    let mut worst_oracle: f64 = 0.0;
    for s in random_starts_seeing(&base, 30, 12, 1, 25, 25.0) {
        let f = reference_feature(&s);
        let (p, dev) = run_tracking(&s, LawKind::Proposed, f);
        assert_eq!(
            p.status,
            Status::Converged,
            "{} from {:?}",
            p.reason,
            s.world_from_start()
        );
        worst = worst.max(dev);
        worst_oracle = worst_oracle.max(run_tracking(&s, LawKind::PbvsOracle, f).1);
    }
    eprintln!("planar, exact d*: reference point deviates at most {worst:.4} px (oracle {worst_oracle:.3} px)");
    assert!(
        worst < 0.5,
        "reference point deviates {worst} px from its straight image line"
    );
}

#[test]
fn the_planes_are_reconstructed_up_to_one_scale() {
    use servo::log::ReconstructedPlane;
    let reconstruct = |noise: f64| -> Vec<ReconstructedPlane> {
        let s = common::shipped("paper-fig4.toml")
            .with(&format!(
                "[noise]\npixel_sigma = {noise:?}\ndrift_sigma = 0.0"
            ))
            .unwrap();
        let mut c = make_controller(LawKind::Proposed, &s.setup());
        sim::run(
            &s,
            c.as_mut(),
            &mut PointPath {
                feature: 0,
                start: None,
                max_dev: 0.0,
            },
            None,
        )
        .unwrap();
        c.reconstruction()
            .iter()
            .map(|r| ReconstructedPlane::new(&s, r))
            .collect()
    };
    let exact = reconstruct(0.0);
    assert_eq!(exact.len(), 5, "every plane is reconstructed");
    let mean_ratio = exact.iter().map(|r| r.distance_ratio).sum::<f64>() / exact.len() as f64;
    for r in &exact {
        assert!(
            r.normal_error_deg < 1e-4, // acos near 1 resolves angles to about 1e-6 deg only
            "plane {}: normal off by {} deg",
            r.plane,
            r.normal_error_deg
        );
        // One scale for all planes, to 1% (each plane's scale is that of the fused plane at
        // the steps it was seen, and the fused plane changes with the weights).
        assert!(
            (r.distance_ratio / mean_ratio - 1.0).abs() < 0.01,
            "plane {}: scale {}",
            r.plane,
            r.distance_ratio
        );
    }
    // Under noise the error is that of each small patch's normal, linear in the noise.
    let mean_error = |rows: &[ReconstructedPlane]| {
        rows.iter().map(|r| r.normal_error_deg).sum::<f64>() / rows.len() as f64
    };
    let (e_small, e_large) = (mean_error(&reconstruct(0.1)), mean_error(&reconstruct(0.5)));
    eprintln!(
        "reconstructed normals: mean error {e_small:.2} deg at 0.1 px, {e_large:.2} deg at 0.5 px"
    );
    assert!(
        e_small < 0.35 * e_large,
        "normal errors {e_small} (0.1 px) vs {e_large} (0.5 px)"
    );
}

#[test]
fn keeps_features_in_view_where_the_3d_law_loses_them() {
    // Starts turned about the optical axis by 60-120 deg and displaced: on the way back the
    // wide goal image turns through the narrower image height, and features leave it.
    let base = noise_free(common::shipped("paper-fig4.toml"));
    let world = base.world();
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let mut starts = Vec::new();
    while starts.len() < 40 {
        let eye = Vector3::new(
            rng.gen_range(-0.2..0.2),
            rng.gen_range(-0.15..0.15),
            rng.gen_range(-0.5..0.0),
        );
        let roll =
            rng.gen_range(60f64..120.0).to_radians() * if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
        let tilt = Vector3::new(rng.gen_range(-0.15..0.15), rng.gen_range(-0.15..0.15), roll);
        let start = Isometry3::from_parts(
            Translation3::from(eye),
            UnitQuaternion::from_scaled_axis(tilt),
        );
        let seen = |pl: &servo::scene::Plane| {
            pl.features
                .clone()
                .filter(|&f| world.observe(&start, f).is_some())
                .count()
        };
        if base.planes().iter().filter(|pl| seen(pl) >= 4).count() >= 2 {
            starts.push(base.with_start(start).unwrap());
        }
    }
    let (mut exits_p, mut exits_o, mut worse, mut converged) = (0, 0, 0, 0);
    for s in &starts {
        let (p, o) = (run(s, LawKind::Proposed), run(s, LawKind::PbvsOracle));
        exits_p += p.metrics.view_exits;
        exits_o += o.metrics.view_exits;
        worse += (p.metrics.view_exits > o.metrics.view_exits) as usize;
        converged += (p.status == Status::Converged) as usize;
    }
    eprintln!(
        "{} rolled starts: features leaving the view, proposed {exits_p}, oracle {exits_o}; proposed worse in {worse} starts; proposed converged in {converged}",
        starts.len()
    );
    assert!(
        exits_o > 0,
        "the test needs starts where the 3D law loses features"
    );
    assert!(
        exits_p < exits_o,
        "proposed: {exits_p} exits, oracle: {exits_o}"
    );
}
