//! The vision pipeline against the simulator's ground truth, over many random configurations.

use crate::common;

use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use servo::geometry::Normalized;
use servo::vision::decomposition::{compatible_pair, decompose, motion_distance, Motion};
use servo::vision::homography::{
    estimate, rank4_residual, reprojection_error, rms_transfer_px, scale_free_det,
};
use servo::world::Sensor as _;

/// A random view pair and plane: `(R, t) = C*TC`, plane `n^T P = d` in the current frame.
struct Case {
    r: Matrix3<f64>,
    t: Vector3<f64>,
    n: Vector3<f64>,
    d: f64,
}

impl Case {
    fn random(rng: &mut ChaCha8Rng) -> Self {
        let axis = Vector3::new(
            rng.gen_range(-1.0..1.0),
            rng.gen_range(-1.0..1.0),
            rng.gen_range(-1.0..1.0),
        );
        let r = *Rotation3::new(axis.normalize() * rng.gen_range(0.0..0.8)).matrix();
        let t = Vector3::new(
            rng.gen_range(-0.5..0.5),
            rng.gen_range(-0.5..0.5),
            rng.gen_range(-0.5..0.5),
        );
        // A plane facing the camera, tilted up to ~50 degrees.
        let n = Vector3::new(rng.gen_range(-0.6..0.6), rng.gen_range(-0.6..0.6), -1.0).normalize()
            * -1.0;
        Self {
            r,
            t,
            n,
            d: rng.gen_range(1.0..3.0),
        }
    }

    /// A random plane seen by the same view pair.
    fn other_plane(&self, rng: &mut ChaCha8Rng) -> Self {
        let p = Self::random(rng);
        Self {
            r: self.r,
            t: self.t,
            n: p.n,
            d: p.d,
        }
    }

    fn h(&self) -> Matrix3<f64> {
        self.r + self.t * self.n.transpose() / self.d
    }

    fn motion(&self) -> Motion {
        Motion {
            r: self.r,
            t_over_d: self.t / self.d,
            n: self.n,
        }
    }

    /// The point of the plane on the current ray `m` (`m.z = 1`): its depths in the current
    /// and goal views, and its normalised goal pixel.
    fn view(&self, m: &Vector3<f64>) -> (f64, f64, Normalized) {
        let z = self.d / self.n.dot(m);
        let q = self.r * (m * z) + self.t;
        (z, q.z, Normalized::new(q.x / q.z, q.y / q.z))
    }

    /// `count` points on the plane, in front of both cameras: normalised (current, goal) pairs.
    fn points(&self, rng: &mut ChaCha8Rng, count: usize) -> (Vec<Normalized>, Vec<Normalized>) {
        let (mut cur, mut goal) = (Vec::new(), Vec::new());
        while cur.len() < count {
            let m = Vector3::new(rng.gen_range(-0.4..0.4), rng.gen_range(-0.3..0.3), 1.0);
            let (z, z_goal, g) = self.view(&m);
            if z > 0.1 && z_goal > 0.1 {
                cur.push(Normalized::new(m.x, m.y));
                goal.push(g);
            }
        }
        (cur, goal)
    }
}

fn rot_err_deg(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    servo::geometry::rotation_angle(&(a.transpose() * b)).to_degrees()
}

fn dir_err_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.normalize()
        .dot(&b.normalize())
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

/// A `Homography` is normalised and signed however it is built: from a motion (its middle
/// singular value is 1, nalgebra's SVD to 1e-12, and `p*^T H p > 0` at the plane's points in
/// front of both cameras), and by `normalize` from any non-zero multiple of the true matrix
/// (the same matrix back, to 1e-12 of its norm), over 1,000 random view pairs and planes.
#[test]
fn a_homography_is_normalised_and_signed_however_it_is_built() {
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    for _ in 0..1000 {
        let case = Case::random(&mut rng);
        let h = servo::vision::Homography::from_motion(&case.motion());
        let s = h.matrix().svd(false, false).singular_values;
        let mut s: Vec<f64> = s.iter().copied().collect();
        s.sort_by(f64::total_cmp);
        assert!((s[1] - 1.0).abs() < 1e-12, "middle singular value {}", s[1]);
        assert!((h.matrix() - case.h()).norm() < 1e-12 * case.h().norm());
        let (cur, goal) = case.points(&mut rng, 6);
        for (p, q) in cur.iter().zip(&goal) {
            let side = q.to_homogeneous().dot(&(h.matrix() * p.to_homogeneous()));
            assert!(
                side > 0.0,
                "a point in front of both cameras on the wrong side"
            );
        }
        let k = rng.gen_range(0.01..100.0) * if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
        let back = servo::vision::homography::normalize(&(case.h() * k), &cur, &goal).unwrap();
        assert!(
            (back.matrix() - case.h()).norm() < 1e-12 * case.h().norm(),
            "k = {k}"
        );
    }
    assert!(servo::vision::homography::normalize(&Matrix3::zeros(), &[], &[]).is_none());
}

#[test]
fn dlt_recovers_the_true_homography_noise_free() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for _ in 0..2000 {
        let case = Case::random(&mut rng);
        let count = rng.gen_range(4..30);
        let (cur, goal) = case.points(&mut rng, count);
        let Some(h) = estimate(&cur, &goal).map(|h| *h) else {
            continue; // four random points can be nearly collinear: rejected, not wrong
        };
        let truth = case.h();
        assert!(
            (h - truth).norm() < 1e-9 * truth.norm(),
            "{count} points: |H - H_true| = {:e}, reference {:e}",
            (h - truth).norm(),
            (reference_dlt(&cur, &goal) - truth).norm()
        );
    }
}

/// Hartley's conditioning of points, written independently of the library: the centroid to the
/// origin, the mean distance to sqrt(2).
fn hartley(pts: &[Normalized]) -> Matrix3<f64> {
    let n = pts.len() as f64;
    let c = pts.iter().map(|p| p.coords).sum::<nalgebra::Vector2<f64>>() / n;
    let mean = pts.iter().map(|p| (p.coords - c).norm()).sum::<f64>() / n;
    let s = 2f64.sqrt() / mean;
    Matrix3::new(s, 0.0, -s * c.x, 0.0, s, -s * c.y, 0.0, 0.0, 1.0)
}

/// The textbook DLT, written independently of the library: Hartley conditioning, the stacked
/// 2n x 9 system, its right singular vector of the smallest singular value (dense SVD),
/// then the same metric normalisation (middle singular value 1) and sign.
fn reference_dlt(cur: &[Normalized], goal: &[Normalized]) -> Matrix3<f64> {
    let (t1, t2) = (hartley(cur), hartley(goal));
    let mut a = nalgebra::DMatrix::<f64>::zeros(2 * cur.len(), 9);
    for (k, (p, q)) in cur.iter().zip(goal).enumerate() {
        let x = t1 * Vector3::new(p.x, p.y, 1.0);
        let y = t2 * Vector3::new(q.x, q.y, 1.0);
        for j in 0..3 {
            a[(2 * k, 3 + j)] = -y.z * x[j];
            a[(2 * k, 6 + j)] = y.y * x[j];
            a[(2 * k + 1, j)] = y.z * x[j];
            a[(2 * k + 1, 6 + j)] = -y.x * x[j];
        }
    }
    // Pad to a square system so the SVD returns all nine right singular vectors.
    let rows = a.nrows().max(9);
    let a = a.resize(rows, 9, 0.0);
    let svd = a.svd(false, true);
    let v_t = svd.v_t.unwrap();
    let k = svd.singular_values.imin();
    let h = Matrix3::from_row_slice(v_t.row(k).transpose().as_slice());
    let h = t2.try_inverse().unwrap() * h * t1;
    let s = h.singular_values();
    let mut s: Vec<f64> = s.iter().copied().collect();
    s.sort_by(|a, b| b.total_cmp(a));
    let h = h / s[1];
    let side: f64 = cur
        .iter()
        .zip(goal)
        .map(|(p, q)| Vector3::new(q.x, q.y, 1.0).dot(&(h * Vector3::new(p.x, p.y, 1.0))))
        .sum();
    if side < 0.0 {
        -h
    } else {
        h
    }
}

#[test]
fn dlt_equals_the_svd_of_the_stacked_system_under_noise() {
    // The library solves the normal equations in block form by inverse iteration; the
    // reference takes the dense SVD of the stacked equations. Same minimiser: they agree to
    // rounding (relative 1e-9) at every noise level and point count.
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let mut worst: f64 = 0.0;
    for i in 0..3000 {
        let case = Case::random(&mut rng);
        let count = rng.gen_range(5..60);
        let sigma = [0.0, 0.1, 0.5, 2.0, 10.0][i % 5] / 800.0;
        let (cur, mut goal) = case.points(&mut rng, count);
        for q in &mut goal {
            let (a, b): (f64, f64) = (
                StandardNormal.sample(&mut rng),
                StandardNormal.sample(&mut rng),
            );
            *q += nalgebra::Vector2::new(a, b) * sigma;
        }
        let Some(fit) = servo::vision::homography::estimate_fit(&cur, &goal) else {
            continue;
        };
        let h = *fit.h;
        assert!(
            (fit.det - scale_free_det(&h)).abs() < 1e-12,
            "the fit's determinant is H's"
        );
        let reference = reference_dlt(&cur, &goal);
        let rel = (h - reference).norm() / reference.norm();
        worst = worst.max(rel);
        assert!(
            rel < 1e-9,
            "{count} points, sigma {sigma:e}: relative difference {rel:e}"
        );
    }
    println!("DLT vs dense SVD: worst relative difference {worst:e}");
}

#[test]
fn dlt_error_shrinks_with_more_points_under_noise() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let sigma = 0.5 / 800.0;
    let mean_err = |count: usize, rng: &mut ChaCha8Rng| {
        let mut total = 0.0;
        for _ in 0..300 {
            let case = Case::random(rng);
            let (cur, mut goal) = case.points(rng, count);
            for q in &mut goal {
                let (a, b): (f64, f64) = (StandardNormal.sample(rng), StandardNormal.sample(rng));
                *q += nalgebra::Vector2::new(a, b) * sigma;
            }
            let h = estimate(&cur, &goal).unwrap();
            total += (*h - case.h()).norm();
        }
        total / 300.0
    };
    let (e8, e32, e128) = (
        mean_err(8, &mut rng),
        mean_err(32, &mut rng),
        mean_err(128, &mut rng),
    );
    // Least squares: error ~ 1/sqrt(N); allow 30% slack on each halving.
    assert!(
        e32 < 0.65 * e8 && e128 < 0.65 * e32,
        "errors {e8:e} {e32:e} {e128:e}"
    );
}

#[test]
fn homographies_of_one_view_pair_have_rank_four() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..200 {
        let case = Case::random(&mut rng);
        let mut hs = Vec::new();
        for _ in 0..6 {
            let other = case.other_plane(&mut rng);
            let (cur, goal) = other.points(&mut rng, 12);
            hs.push(*estimate(&cur, &goal).unwrap() * rng.gen_range(-3.0..3.0));
        }
        assert!(
            rank4_residual(&hs) < 1e-10,
            "sigma5/sigma1 = {:e}",
            rank4_residual(&hs)
        );
        // Homographies of different view pairs are not in one 4-dimensional subspace.
        let mixed: Vec<Matrix3<f64>> = (0..6).map(|_| Case::random(&mut rng).h()).collect();
        assert!(rank4_residual(&mixed) > 1e-4);
    }
}

#[test]
fn the_decomposition_contains_the_truth_and_a_second_plane_picks_it() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut picked = 0;
    let total = 2000;
    for _ in 0..total {
        let a = Case::random(&mut rng);
        let mut b = Case::random(&mut rng);
        b.r = a.r;
        b.t = a.t;
        let all = decompose(&a.h());
        let best = all
            .iter()
            .map(|m| motion_distance(m, &a.motion()) + (m.n - a.n).norm())
            .fold(f64::MAX, f64::min);
        assert!(
            best < 1e-9,
            "the truth is not among the solutions: {best:e}"
        );
        let (ca, ga) = a.points(&mut rng, 10);
        let (cb, gb) = b.points(&mut rng, 10);
        let va = decompose(&a.h()).visible(&ca, &ga);
        let vb = decompose(&b.h()).visible(&cb, &gb);
        assert!(va.len() <= 2 && !va.is_empty());
        assert!(
            va.iter().any(|m| motion_distance(m, &a.motion()) < 1e-9),
            "visibility kept the truth"
        );
        let (m, _, _) = compatible_pair(&va, &vb).unwrap();
        if motion_distance(&m, &a.motion()) < 1e-9 {
            picked += 1;
        }
    }
    // Two planes fail to decide only when their normals nearly coincide.
    assert!(
        picked as f64 > 0.99 * total as f64,
        "second plane picked the truth in {picked} of {total}"
    );
}

#[test]
fn convex_combinations_of_normalised_homographies_decompose_to_the_truth_and_keep_their_weights() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut wrong_without = 0;
    let total = 1000;
    for _ in 0..total {
        let base = Case::random(&mut rng);
        let planes: Vec<Case> = (0..4)
            .map(|_| {
                let p = Case::random(&mut rng);
                Case {
                    r: base.r,
                    t: base.t,
                    n: p.n,
                    d: p.d,
                }
            })
            .collect();
        let mut w: Vec<f64> = (0..4).map(|_| rng.gen_range(0.0..1.0)).collect();
        let s: f64 = w.iter().sum();
        w.iter_mut().for_each(|x| *x /= s);
        // Estimated from points: normalised and sign-fixed by the DLT.
        let hs: Vec<Matrix3<f64>> = planes
            .iter()
            .map(|p| {
                let (c, g) = p.points(&mut rng, 8);
                *estimate(&c, &g).unwrap()
            })
            .collect();
        let fused: Matrix3<f64> = hs.iter().zip(&w).map(|(h, l)| h * *l).sum();
        let ok = decompose(&fused).iter().any(|m| {
            rot_err_deg(&m.r, &base.r) < 1e-6
                && (base.t.norm() < 1e-9 || dir_err_deg(&m.t_over_d, &base.t) < 1e-4)
        });
        assert!(
            ok,
            "the fused homography must decompose to the true (R, t/|t|)"
        );
        // The virtual plane of the fused homography is the weighted mean of the planes:
        // H_res - R = t m^T with m = sum lambda_i n_i / d_i (docs/conventions.md).
        let plane_of = |h: &Matrix3<f64>| (h - base.r).transpose() * base.t / base.t.norm_squared();
        let m_true: Vector3<f64> = planes.iter().zip(&w).map(|(p, l)| p.n / p.d * *l).sum();
        assert!((plane_of(&fused) - m_true).norm() < 1e-6 * m_true.norm());
        // Raw DLT null vectors (unit Frobenius norm, arbitrary sign) combined with the same
        // weights: a homography of some plane still (any combination of R + t m_i^T is one, up
        // to scale), but the effective weights are no longer lambda, so the weights do not
        // control which planes count.
        let raw: Matrix3<f64> = hs
            .iter()
            .zip(&w)
            .map(|(h, l)| h / h.norm() * *l * if rng.gen_bool(0.5) { 1.0 } else { -1.0 })
            .sum();
        let raw = *servo::vision::homography::normalize(&raw, &[], &[]).unwrap();
        let scale = if (raw - base.r).norm() < (raw + base.r).norm() {
            1.0
        } else {
            -1.0
        };
        let off = (plane_of(&(raw * scale)) - m_true).norm() / m_true.norm();
        wrong_without += (off > 0.1) as usize;
    }
    eprintln!("without normalisation {wrong_without} of {total} went wrong");
    assert!(
        wrong_without as f64 > 0.5 * total as f64,
        "without normalisation only {wrong_without} of {total} went wrong"
    );
}

#[test]
fn the_scale_free_determinant_falls_smoothly_to_zero_at_the_plane() {
    use servo::vision::one_sided;
    let p = servo::vision::VisionParams::default();
    // The camera centre moves towards the plane (the paper's Fig. 3 degeneracy) and edge-on.
    let n = Vector3::new(0.3, 0.0, -1.0).normalize() * -1.0;
    let mut last: Option<f64> = None;
    let mut fell_before = false;
    let steps = 400;
    for k in 0..steps {
        let d = 1.0 - k as f64 / steps as f64 * 0.999; // distance to the plane, 1 m -> 1 mm
                                                       // Goal 1 m from the plane; current camera d from it, displaced along n and sideways.
        let t = n * (1.0 - d) + Vector3::new(0.2, 0.0, 0.0) * (k as f64 / steps as f64);
        let h = Matrix3::identity() + t * n.transpose() / d;
        let w = one_sided(scale_free_det(&h), p.det_thres, p.det_sigma, false);
        if let Some(prev) = last {
            assert!(
                w <= prev + 1e-12,
                "the weight must not rise while approaching"
            );
            assert!(
                prev - w < 0.05,
                "the weight must fall smoothly: {prev} -> {w} at d = {d}"
            );
        }
        if w < 0.01 && d > 0.02 {
            fell_before = true;
        }
        last = Some(w);
    }
    assert!(
        fell_before,
        "the weight reaches its minimum before the camera reaches the plane"
    );
}

#[test]
fn depth_from_the_homography_matches_the_truth() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    for noisy in [false, true] {
        let (mut worst, mut sum, mut count) = (0.0f64, 0.0, 0);
        for _ in 0..500 {
            let case = Case::random(&mut rng);
            let (cur, mut goal) = case.points(&mut rng, 30);
            if noisy {
                for q in &mut goal {
                    let (a, b): (f64, f64) = (
                        StandardNormal.sample(&mut rng),
                        StandardNormal.sample(&mut rng),
                    );
                    *q += nalgebra::Vector2::new(a, b) * (0.5 / 800.0);
                }
            }
            let h = estimate(&cur, &goal).unwrap();
            let d_star = case.d + (case.r * case.n).dot(&case.t);
            // Noise-free, the decomposition's normal is the truth; eq. (8) with it.
            let m = decompose(&h)
                .visible(&cur, &goal)
                .iter()
                .copied()
                .min_by(|a, b| {
                    motion_distance(a, &case.motion())
                        .total_cmp(&motion_distance(b, &case.motion()))
                })
                .unwrap();
            for p in cur.iter().take(5) {
                let pv = Vector3::new(p.x, p.y, 1.0);
                let z_true = case.d / case.n.dot(&pv);
                let z = d_star / (h.determinant() * m.n.dot(&pv));
                let e = (z - z_true).abs() / z_true;
                worst = worst.max(e);
                sum += e;
                count += 1;
            }
        }
        // Noisy (0.5 px, 30 points on random planes): 1% on average, 15% at worst.
        let (mean_tol, worst_tol) = if noisy { (0.01, 0.15) } else { (1e-9, 1e-9) };
        let mean = sum / count as f64;
        assert!(
            mean < mean_tol && worst < worst_tol,
            "noisy = {noisy}: relative depth error mean {mean:e}, worst {worst:e}"
        );
    }
}

#[test]
fn reprojection_errors_vanish_for_the_truth_and_grow_with_noise() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for _ in 0..200 {
        let case = Case::random(&mut rng);
        let (cur, goal) = case.points(&mut rng, 20);
        assert!(reprojection_error(&case.h(), &cur, &goal) < 1e-12);
        assert!(rms_transfer_px(&case.h(), &cur, &goal, 800.0, 800.0) < 1e-9);
        // Shift one goal point by 2 px: the RMS transfer error of the true H is 2/sqrt(20) px.
        let mut moved = goal.clone();
        moved[0] += nalgebra::Vector2::new(2.0 / 800.0, 0.0);
        let rms = rms_transfer_px(&case.h(), &cur, &moved, 800.0, 800.0);
        assert!((rms - 2.0 / 20f64.sqrt()).abs() < 1e-9, "{rms}");
        // 2 px at f = 800 is 2.5e-3 in the image plane; on the unit sphere at least a quarter.
        assert!(reprojection_error(&case.h(), &cur, &moved) > 2.5e-3 / 4.0);
    }
}

/// The paper's central claim: on the shipped multi-plane scene under 0.5 px noise, the pose
/// decomposed from the fused homography is better than the best single plane's.
#[test]
fn fusion_beats_the_best_single_plane_under_noise() {
    use servo::vision::Pipeline;
    use servo::world::{Frame, Sensor, SyntheticTracker};
    let mut scene = common::shipped("paper-fig4.toml")
        .with("[noise]\ndrift_sigma = 0.0\npixel_sigma = 0.5")
        .unwrap()
        // A start that sees every plane.
        .with_start(nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(0.08, -0.05, -0.25),
            nalgebra::UnitQuaternion::from_scaled_axis(Vector3::new(0.05, -0.08, 0.15)),
        ))
        .unwrap();
    let world = scene.world();
    let truth = scene.world_from_goal().inverse() * scene.world_from_start();
    let (r_true, t_true) = (
        *truth.rotation.to_rotation_matrix().matrix(),
        truth.translation.vector,
    );
    let planes = scene.planes().len();
    let draws = 300;
    let (mut fused_r, mut fused_t) = (0.0, 0.0);
    let (mut paper_r, mut paper_t) = (0.0, 0.0);
    let mut single_r = vec![0.0; planes];
    let mut single_t = vec![0.0; planes];
    for seed in 0..draws {
        scene = scene.with_seed(seed);
        let mut sensor = SyntheticTracker::new(scene.noise(), world.features().len());
        let goal_px = sensor.goal_image(&world, scene.world_from_goal());
        let mut frame = Frame::with_features(world.features().len());
        sensor.measure(&world, scene.world_from_start(), &mut frame);
        assert!(
            frame.measured.visible == world.features().len(),
            "the start must see every feature"
        );
        let mut pipeline = Pipeline::new(
            scene.vision(),
            *scene.believed_camera(),
            scene.plane_labels(),
            scene.taught().goal_normals,
        );
        let step = pipeline.update(&frame.measured, &goal_px, scene.control().dt);
        let est = step.estimate().unwrap();
        fused_r += rot_err_deg(&est.motion.r, &r_true);
        fused_t += dir_err_deg(&est.motion.t_over_d, &t_true);
        let paper = servo::vision::VisionParams {
            estimator: servo::vision::EstimatorKind::Fused,
            ..scene.vision()
        };
        let mut fused = Pipeline::new(
            paper,
            *scene.believed_camera(),
            scene.plane_labels(),
            scene.taught().goal_normals,
        );
        let plain = fused.update(&frame.measured, &goal_px, scene.control().dt);
        let plain = plain.estimate().unwrap();
        paper_r += rot_err_deg(&plain.motion.r, &r_true);
        paper_t += dir_err_deg(&plain.motion.t_over_d, &t_true);
        for (i, (r_acc, t_acc)) in single_r.iter_mut().zip(single_t.iter_mut()).enumerate() {
            let h = *step.planes().homography(i).unwrap();
            // The single plane gets the solution nearest the truth: the most favourable choice.
            let err = |m: &Motion| rot_err_deg(&m.r, &r_true) + dir_err_deg(&m.t_over_d, &t_true);
            let best = decompose(&h)
                .iter()
                .copied()
                .min_by(|a, b| err(a).total_cmp(&err(b)))
                .unwrap();
            *r_acc += rot_err_deg(&best.r, &r_true);
            *t_acc += dir_err_deg(&best.t_over_d, &t_true);
        }
    }
    let n = draws as f64;
    let best_r = single_r.iter().cloned().fold(f64::MAX, f64::min) / n;
    let best_t = single_t.iter().cloned().fold(f64::MAX, f64::min) / n;
    let (fr, ft) = (fused_r / n, fused_t / n);
    eprintln!(
        "0.5 px noise, {draws} draws: mean rotation error fused {fr:.3} deg, best single plane {best_r:.3} deg (ratio {:.2}); translation direction fused {ft:.2} deg, best single {best_t:.2} deg (ratio {:.2}); per plane rotation {:?}",
        fr / best_r,
        ft / best_t,
        single_r.iter().map(|e| (e / n * 1000.0).round() / 1000.0).collect::<Vec<_>>()
    );
    eprintln!(
        "the paper's estimator (decompose H_res alone): rotation {:.3} deg, direction {:.2} deg",
        paper_r / n,
        paper_t / n
    );
    assert!(
        fr <= best_r && ft <= best_t,
        "fusion must be at least as good as the best single plane"
    );
    assert!(
        fr <= paper_r / n && ft <= paper_t / n,
        "the joint estimate must beat decomposing H_res alone"
    );
}

/// Near the goal the translation is a few centimetres and the planes' `m_i` are close to the
/// noise, but the joint estimate's translation must still point the true way: the sign of
/// `(t^, m_i)` comes from the points being in front of their planes, not from the start of the
/// refinement (which near the goal can be a decomposition of either sign). The camera moves
/// slowly on a circle of 2 cm around the goal, the pipeline warm-started step to step as in the
/// loop; the translation direction is checked against the truth at every step.
#[test]
fn near_the_goal_the_joint_translation_points_the_true_way() {
    use servo::vision::Pipeline;
    use servo::world::{Frame, Sensor, SyntheticTracker};
    let mut scene = common::shipped("paper-fig4.toml")
        .with("[noise]\ndrift_sigma = 0.0\npixel_sigma = 0.5")
        .unwrap();
    let world = scene.world();
    let dt = scene.control().dt;
    let (mut wrong, mut total) = (0, 0);
    for seed in 0..8 {
        scene = scene.with_seed(seed);
        let mut sensor = SyntheticTracker::new(scene.noise(), world.features().len());
        let goal_px = sensor.goal_image(&world, scene.world_from_goal());
        let mut frame = Frame::with_features(world.features().len());
        let mut pipeline = Pipeline::new(
            scene.vision(),
            *scene.believed_camera(),
            scene.plane_labels(),
            scene.taught().goal_normals,
        );
        let tilt = nalgebra::UnitQuaternion::from_scaled_axis(Vector3::new(0.004, -0.006, 0.002));
        let mut previous: Option<nalgebra::Isometry3<f64>> = None;
        for k in 0..150 {
            let a = 0.03 * k as f64 + seed as f64;
            let offset = Vector3::new(a.cos(), a.sin(), 0.5 * (2.0 * a).sin()) * 0.02;
            let pose = scene.world_from_goal()
                * nalgebra::Isometry3::from_parts(nalgebra::Translation3::from(offset), tilt);
            if let Some(p) = previous {
                // The rotation the loop would have commanded to get here.
                let step = (p.inverse() * pose).rotation.scaled_axis() / dt;
                pipeline.applied(&step, dt);
            }
            previous = Some(pose);
            sensor.measure(&world, &pose, &mut frame);
            let update = pipeline.update(&frame.measured, &goal_px, dt);
            let est = update.estimate().unwrap();
            let t_true = (scene.world_from_goal().inverse() * pose)
                .translation
                .vector;
            total += 1;
            if est.motion.t_over_d.dot(&t_true) < 0.0 {
                wrong += 1;
            }
        }
    }
    eprintln!("near the goal: translation the wrong way at {wrong} of {total} steps");
    assert!(
        wrong * 20 <= total,
        "the translation points away from the truth at {wrong} of {total} steps"
    );
}

/// A plane whose weights reject its homography takes no part in the joint estimate, and then
/// has no motion of its own: `plane_motion` must not answer with its decomposition, neither
/// from an earlier step nor from this one. Its features are moved by 10-30 px. With the
/// default pipeline, the first step, at the goal, has no translation and so no joint estimate:
/// every plane's own decomposition answers; at the second, translated, the joint estimate
/// comes from the subspace of the other planes. With one basis, the subspace needs two: the
/// joint estimate starts from the decomposition of every plane, the rejected one included.
#[test]
fn a_plane_rejected_by_its_weights_has_no_motion_beside_the_joint_estimate() {
    use servo::vision::{Pipeline, Rule};
    use servo::world::{Frame, Sensor, SyntheticTracker};
    let scene = common::shipped("paper-fig4.toml")
        .with("[noise]\npixel_sigma = 0.0\ndrift_sigma = 0.0")
        .unwrap();
    let world = scene.world();
    let dt = scene.control().dt;
    let mut sensor = SyntheticTracker::new(scene.noise(), world.features().len());
    let goal_px = sensor.goal_image(&world, scene.world_from_goal());
    let mut frame = Frame::with_features(world.features().len());
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let offsets: Vec<Vector3<f64>> = scene.planes()[0]
        .features
        .clone()
        .map(|_| {
            let (r, a) = (
                rng.gen_range(10.0..30.0),
                rng.gen_range(0.0..std::f64::consts::TAU),
            );
            Vector3::new(r * a.cos(), r * a.sin(), 0.0)
        })
        .collect();
    let moved = scene.world_from_goal()
        * nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(0.06, -0.04, 0.05),
            nalgebra::UnitQuaternion::from_scaled_axis(Vector3::new(0.02, 0.03, -0.01)),
        );
    let one_basis = servo::vision::VisionParams {
        max_bases: 1,
        ..scene.vision()
    };
    for (params, poses) in [
        (scene.vision(), vec![*scene.world_from_goal(), moved]),
        (one_basis, vec![moved]),
    ] {
        let mut pipeline = Pipeline::new(
            params,
            *scene.believed_camera(),
            scene.plane_labels(),
            scene.taught().goal_normals,
        );
        let mut motions = Vec::new();
        for pose in poses {
            sensor.measure(&world, &pose, &mut frame);
            for (f, o) in scene.planes()[0].features.clone().zip(&offsets) {
                if let Some(px) = &mut frame.measured.px[f] {
                    *px += o.xy();
                }
            }
            let step = pipeline.update(&frame.measured, &goal_px, dt);
            let (planes, est) = (step.planes(), step.estimate().unwrap());
            assert!(planes.row(0).w_reproj < 0.05, "{:?}", planes.row(0));
            motions.push((est.rule, est.plane_motion(0).is_some()));
            for i in 1..scene.planes().len() {
                assert!(est.plane_motion(i).is_some(), "plane {i}");
            }
        }
        if params.max_bases == 1 {
            assert_ne!(motions[0].0, Rule::Subspace);
            assert!(
                !motions[0].1,
                "one basis: the joint estimate, without the rejected plane"
            );
        } else {
            assert!(motions[0].1, "at the goal: the plane's own decomposition");
            assert_eq!(
                motions[1],
                (Rule::Subspace, false),
                "translated: the joint estimate, without the rejected plane"
            );
        }
    }
}

/// A plane beyond the joint estimate's [`MAX_JOINT_PLANES`] heaviest keeps a motion of its
/// own, from this step's decomposition of its homography: nine good planes (3 x 3 features
/// each, every one tilted its own way), noise-free, one step from a translated pose. The
/// motion of the plane left out must map its current features onto their goal image.
///
/// [`MAX_JOINT_PLANES`]: servo::vision::subspace::MAX_JOINT_PLANES
#[test]
fn a_plane_beyond_the_joint_estimates_cap_has_its_own_motion_of_this_step() {
    use servo::vision::subspace::MAX_JOINT_PLANES;
    use servo::vision::{Pipeline, Rule};
    use servo::world::{Frame, Sensor, SyntheticTracker};
    let mut planes = String::new();
    for k in 0..9 {
        let (x0, y0) = (-0.33 + 0.23 * (k % 3) as f64, -0.25 + 0.17 * (k / 3) as f64);
        let (x1, y1) = (x0 + 0.2, y0 + 0.15);
        let (a, b) = (
            0.4 * ((k % 3) as f64 - 1.0),
            0.3 * ((k / 3) as f64 - 1.0) + 0.05 * k as f64,
        );
        let z = |x: f64, y: f64| 1.0 + a * x + b * y;
        planes += &format!(
            "[[plane]]\nname = \"P{k}\"\nvertices = [[{x0}, {y0}, {}], [{x1}, {y0}, {}], [{x1}, {y1}, {}], [{x0}, {y1}, {}]]\nfeatures = {{ grid = [3, 3] }}\n",
            z(x0, y0), z(x1, y0), z(x1, y1), z(x0, y1)
        );
    }
    let text = common::scene_text("position = [0.0, 0.0, 0.0]", "")
        .split("[[plane]]")
        .next()
        .unwrap()
        .to_string()
        + &planes
        + "[noise]\npixel_sigma = 0.0\ndrift_sigma = 0.0\n";
    let scene = common::parse(&text);
    assert_eq!(scene.planes().len(), MAX_JOINT_PLANES + 1);
    let world = scene.world();
    let mut sensor = SyntheticTracker::new(scene.noise(), world.features().len());
    let goal_px = sensor.goal_image(&world, scene.world_from_goal());
    let mut frame = Frame::with_features(world.features().len());
    let mut pipeline = Pipeline::new(
        scene.vision(),
        *scene.believed_camera(),
        scene.plane_labels(),
        scene.taught().goal_normals,
    );
    let pose = scene.world_from_goal()
        * nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(0.03, -0.02, 0.04),
            nalgebra::UnitQuaternion::from_scaled_axis(Vector3::new(0.01, -0.02, 0.015)),
        );
    sensor.measure(&world, &pose, &mut frame);
    assert_eq!(frame.measured.visible, world.features().len());
    let step = pipeline.update(&frame.measured, &goal_px, scene.control().dt);
    let est = step.estimate().unwrap();
    assert_eq!(est.rule, Rule::Subspace);
    let last = scene.planes().len() - 1;
    let (_, m) = est
        .plane_motion(last)
        .expect("the plane beyond the cap has a motion");
    let h = m.r + m.t_over_d * m.n.transpose();
    for f in scene.planes()[last].features.clone() {
        let (p, q) = (
            scene
                .believed_camera()
                .to_normalized(&frame.measured.px[f].unwrap()),
            scene.believed_camera().to_normalized(&goal_px[f].unwrap()),
        );
        let y = h * Vector3::new(p.x, p.y, 1.0);
        let err = (Normalized::new(y.x / y.z, y.y / y.z) - q).norm();
        assert!(err < 1e-9, "feature {f}: transfer error {err:e}");
    }
}

/// An estimate carries every plane's motion of its own step: a plane's motion from the
/// estimate maps its current features onto their goal image (noise-free, every estimator),
/// and a plane the step's frame does not see has none, whatever an earlier step held.
#[test]
fn an_estimate_carries_the_plane_motions_of_its_own_step() {
    use servo::vision::{EstimatorKind, Pipeline, PlaneChoice};
    let scene = common::shipped("four-planes.toml")
        .with("[noise]\npixel_sigma = 0.0\ndrift_sigma = 0.0")
        .unwrap();
    let world = scene.world();
    let mut sensor = servo::world::SyntheticTracker::new(scene.noise(), world.features().len());
    let goal_px = sensor.goal_image(&world, scene.world_from_goal());
    let mut frame = servo::world::Frame::with_features(world.features().len());
    let dt = scene.control().dt;
    for kind in EstimatorKind::ALL {
        let mut pipeline = Pipeline::with_estimator(
            scene.vision(),
            *scene.believed_camera(),
            scene.plane_labels(),
            scene.taught().goal_normals,
            kind,
            PlaneChoice::Pinned(0),
        );
        sensor.measure(&world, scene.world_from_start(), &mut frame);
        let step = pipeline.update(&frame.measured, &goal_px, dt);
        let est = step.estimate().unwrap();
        for (i, plane) in scene.planes().iter().enumerate() {
            let (h, m) = est
                .plane_motion(i)
                .unwrap_or_else(|| panic!("{kind}: plane {i} has no motion"));
            let fitted = step
                .planes()
                .homography(i)
                .expect("a plane with a motion has a fit");
            let gap = (h.matrix() - fitted.matrix()).norm();
            assert!(
                gap < 1e-9,
                "{kind}: plane {i}: its homography is {gap:e} off its fit"
            );
            let h = m.r + m.t_over_d * m.n.transpose();
            let scale = h.svd(false, false).singular_values[1];
            for f in plane.features.clone() {
                let (Some(p), Some(q)) = (frame.measured.px[f], goal_px[f]) else {
                    continue;
                };
                let (p, q) = (
                    scene.believed_camera().to_normalized(&p),
                    scene.believed_camera().to_normalized(&q),
                );
                let y = h / scale * Vector3::new(p.x, p.y, 1.0);
                let err = (Normalized::new(y.x / y.z, y.y / y.z) - q).norm();
                assert!(
                    err < 1e-6,
                    "{kind}: plane {i}, feature {f}: transfer error {err:e}"
                );
            }
        }
        // The next step hides plane 1: its estimate has no motion for it.
        sensor.measure(&world, scene.world_from_start(), &mut frame);
        for f in scene.planes()[1].features.clone() {
            frame.measured.px[f] = None;
            frame.true_px[f] = None;
        }
        let step = pipeline.update(&frame.measured, &goal_px, dt);
        let est = step.estimate().unwrap();
        assert!(step.planes().homography(1).is_none());
        assert!(
            est.plane_motion(1).is_none(),
            "{kind}: a hidden plane answered"
        );
        assert!(est.plane_motion(0).is_some(), "{kind}");
    }
}

#[test]
fn joint_refinement_reaches_the_least_squares_optimum() {
    use servo::vision::subspace::{joint_motion, refine, PlaneModel};
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let sigma = 0.5 / 800.0;
    let (mut joint_err, mut init_err) = (0.0, 0.0);
    for _ in 0..200 {
        let base = Case::random(&mut rng);
        let (mut cur, mut goal, mut ranges, mut hs) = (vec![], vec![], vec![], vec![]);
        let mut planes = vec![];
        for _ in 0..4 {
            let c = base.other_plane(&mut rng);
            let (a, mut b) = c.points(&mut rng, 16);
            for q in &mut b {
                let (x, y): (f64, f64) = (
                    StandardNormal.sample(&mut rng),
                    StandardNormal.sample(&mut rng),
                );
                *q += nalgebra::Vector2::new(x, y) * sigma;
            }
            let start = cur.len();
            hs.push((estimate(&a, &b).unwrap(), 0.25));
            cur.extend(a);
            goal.extend(b);
            ranges.push((start..cur.len(), 1.0));
            planes.push(c);
        }
        let h_res: Matrix3<f64> = hs.iter().map(|(h, l)| h.matrix() * *l).sum();
        let init = joint_motion(&hs, &h_res, &cur).unwrap();
        let t_hat = init.t_over_d.normalize();
        let mut m: Vec<Vector3<f64>> = hs
            .iter()
            .map(|(h, _)| (h.matrix() - init.r).transpose() * t_hat)
            .collect();
        let models: Vec<PlaneModel> = ranges
            .iter()
            .zip(&hs)
            .map(|((range, w), (h, _))| {
                PlaneModel::new(h, &cur[range.clone()], &goal[range.clone()], *w)
            })
            .collect();
        let (r, t, _) = refine(&init.r, &t_hat, &models, &mut m);
        let cost = |r: &Matrix3<f64>, t: &Vector3<f64>, m: &[Vector3<f64>]| -> f64 {
            let mut c = 0.0;
            for ((range, _), mi) in ranges.iter().zip(m) {
                let h = r + t * mi.transpose();
                for (a, b) in cur[range.clone()].iter().zip(&goal[range.clone()]) {
                    let y = h * Vector3::new(a.x, a.y, 1.0);
                    c += (y.x / y.z - b.x).powi(2) + (y.y / y.z - b.y).powi(2);
                }
            }
            c
        };
        let tn = base.t.normalize();
        let m_true: Vec<Vector3<f64>> = planes.iter().map(|p| p.n / p.d * base.t.norm()).collect();
        let (c_opt, c_true) = (cost(&r, &t, &m), cost(&base.r, &tn, &m_true));
        assert!(
            c_opt <= c_true * (1.0 + 1e-6),
            "refined cost {c_opt:e} above the truth's {c_true:e}"
        );
        joint_err += rot_err_deg(&r, &base.r);
        init_err += rot_err_deg(&init.r, &base.r);
    }
    eprintln!(
        "joint refinement: mean rotation error {:.4} deg (subspace initial guess {:.4} deg)",
        joint_err / 200.0,
        init_err / 200.0
    );
}

#[test]
fn virtual_parallax_recovers_the_virtual_plane_and_the_epipole() {
    use servo::vision::parallax::{virtual_plane, ParallaxError};
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    let mut errors = Vec::new();
    for _ in 0..500 {
        let case = Case::random(&mut rng);
        // 3 + k points in front of both cameras, anywhere in depth (a non-planar scene).
        let k = rng.gen_range(5..12);
        let (mut cur, mut goal, mut pts) = (vec![], vec![], vec![]);
        while pts.len() < 3 + k {
            let m = Vector3::new(rng.gen_range(-0.4..0.4), rng.gen_range(-0.3..0.3), 1.0);
            let p = m * rng.gen_range(1.0..3.0);
            let q = case.r * p + case.t;
            if q.z > 0.2 {
                cur.push(Normalized::new(m.x, m.y));
                goal.push(Normalized::new(q.x / q.z, q.y / q.z));
                pts.push(p);
            }
        }
        let tri_c = [cur[0], cur[1], cur[2]];
        let tri_g = [goal[0], goal[1], goal[2]];
        let n = (pts[1] - pts[0]).cross(&(pts[2] - pts[0])).normalize();
        let (n, d) = if n.dot(&pts[0]) > 0.0 {
            (n, n.dot(&pts[0]))
        } else {
            (-n, -n.dot(&pts[0]))
        };
        let truth = case.r + case.t * n.transpose() / d;
        let truth = truth / servo::vision::homography::singular_values(&truth)[1];
        match virtual_plane(&tri_c, &tri_g, &cur[3..], &goal[3..]) {
            Ok(vp) => {
                errors.push((*vp.h - truth).norm() / truth.norm());
                // The epipole in the current image is the goal centre seen from the current
                // camera: -R^T t, up to sign.
                let e_true = -(case.r.transpose() * case.t).normalize();
                assert!(vp.epipole.dot(&e_true).abs() > 1.0 - 1e-9);
            }
            Err(ParallaxError::Collinear | ParallaxError::NoParallax) => {} // degenerate draws
            Err(e) => panic!("{e}"),
        }
    }
    // The null vector comes from the 6 x 6 normal matrix, which squares the condition number:
    // exact to 1e-10 typically, 1e-4 in the worst of these random draws.
    errors.sort_by(f64::total_cmp);
    let (median, worst) = (errors[errors.len() / 2], errors[errors.len() - 1]);
    assert!(
        errors.len() > 400 && median < 1e-10 && worst < 1e-4,
        "{} estimates, median {median:e}, worst {worst:e}",
        errors.len()
    );
    // A planar scene has no parallax: the estimation says so.
    let case = Case::random(&mut rng);
    let (cur, goal) = case.points(&mut rng, 12);
    let err = virtual_plane(
        &[cur[0], cur[1], cur[2]],
        &[goal[0], goal[1], goal[2]],
        &cur[3..],
        &goal[3..],
    )
    .unwrap_err();
    assert_eq!(err, ParallaxError::NoParallax);
}

#[test]
fn the_decomposition_handles_views_on_opposite_sides_of_the_plane() {
    // det H = d*/d < 0: the current camera and the goal see opposite sides (a two-sided plane).
    let mut rng = ChaCha8Rng::seed_from_u64(41);
    let mut tested = 0;
    for _ in 0..5000 {
        let mut case = Case::random(&mut rng);
        case.t *= 4.0;
        if case.h().determinant() >= -1e-3 {
            continue;
        }
        tested += 1;
        let best = decompose(&case.h())
            .iter()
            .map(|m| motion_distance(m, &case.motion()) + (m.n - case.n).norm())
            .fold(f64::MAX, f64::min);
        assert!(
            best < 1e-9,
            "the truth is not among the solutions: {best:e}"
        );
    }
    assert!(tested > 100, "only {tested} cases with det H < 0");
}

#[test]
fn sym3_eigen_matches_the_dense_solver() {
    use servo::vision::sym3::{eigen, eigenvalues};
    // Random symmetric matrices, including nearly repeated eigenvalues (near-rotation H^T H)
    // and rank-one ones (the translation scatter): eigenvalues to 1e-14 |A| of nalgebra's
    // solver, eigenvectors with residual |A v - l v| < 1e-13 |A| and orthonormal.
    let mut rng = ChaCha8Rng::seed_from_u64(41);
    for i in 0..5000 {
        let q = *Rotation3::new(Vector3::new(
            rng.gen_range(-3.0..3.0),
            rng.gen_range(-3.0..3.0),
            rng.gen_range(-3.0..3.0),
        ))
        .matrix();
        let spread = [1.0, 1e-4, 1e-9, 0.0][i % 4];
        let l = match i % 3 {
            0 => Vector3::new(1.0, 1.0 + spread, 1.0 - spread),
            1 => Vector3::new(rng.gen_range(0.0..5.0), spread, 0.0),
            _ => Vector3::new(
                rng.gen_range(-5.0..5.0),
                rng.gen_range(-5.0..5.0),
                rng.gen_range(-5.0..5.0),
            ),
        } * 10f64.powi(rng.gen_range(-6..6));
        let a = q * Matrix3::from_diagonal(&l) * q.transpose();
        let a = (a + a.transpose()) / 2.0;
        let (values, vectors) = eigen(&a);
        // The values alone are the same bits.
        assert_eq!(
            eigenvalues(&a).map(f64::to_bits),
            values.map(f64::to_bits),
            "case {i}"
        );
        let mut reference: Vec<f64> = a.symmetric_eigenvalues().iter().copied().collect();
        reference.sort_by(|x, y| y.total_cmp(x));
        let scale = a.norm().max(1e-300);
        for k in 0..3 {
            assert!(
                (values[k] - reference[k]).abs() <= 1e-14 * scale,
                "case {i}: eigenvalue {k}: {} vs {}",
                values[k],
                reference[k]
            );
            let v = vectors.column(k);
            assert!(
                (a * v - v * values[k]).norm() <= 1e-13 * scale,
                "case {i}: residual"
            );
        }
        assert!((vectors.transpose() * vectors - Matrix3::identity()).norm() < 1e-14);
        assert!(values[0] >= values[1] && values[1] >= values[2]);
    }
}

#[test]
fn singular_values_match_the_svd() {
    use servo::vision::homography::singular_values;
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    for i in 0..4000 {
        let case = Case::random(&mut rng);
        // Homographies near a rotation (t -> 0), near the plane (det -> 0), and generic.
        let h = match i % 4 {
            0 => case.r + case.t * case.n.transpose() * 1e-6,
            1 => Matrix3::from_fn(|_, _| rng.gen_range(-1.0..1.0)),
            // Badly conditioned (a garbage fit): singular values over up to 8 decades.
            2 => {
                let u = *Rotation3::new(Vector3::from_fn(|_, _| rng.gen_range(-3.0..3.0))).matrix();
                let v = *Rotation3::new(Vector3::from_fn(|_, _| rng.gen_range(-3.0..3.0))).matrix();
                let d = Vector3::new(
                    10f64.powf(rng.gen_range(0.0..4.0)),
                    1.0,
                    10f64.powf(-rng.gen_range(0.0..4.0)),
                );
                u * Matrix3::from_diagonal(&d) * v
            }
            _ => case.h(),
        };
        let s = singular_values(&h);
        let mut reference: Vec<f64> = h.singular_values().iter().copied().collect();
        reference.sort_by(|x, y| y.total_cmp(x));
        // From the eigenvalues of H^T H: absolute error ~ eps sigma_1^2 on sigma_k^2.
        for k in 0..2 {
            assert!(
                (s[k] - reference[k]).abs() <= 1e-14 * reference[0] * reference[0] / reference[k],
                "case {i}: sigma_{}: {} vs {}",
                k + 1,
                s[k],
                reference[k]
            );
        }
        // sigma_3 = |det H| / (sigma_1 sigma_2): relative to itself, with sigma_2's error.
        // (det H loses eps sigma_1^2 / (sigma_2 sigma_3) of itself when H is ill-conditioned.)
        let rel = 1e-14 * reference[0] * reference[0] / (reference[1] * reference[2]);
        assert!(
            (s[2] - reference[2]).abs() <= (1e-12 + rel) * reference[2] + 1e-15 * reference[0],
            "case {i}: sigma_3: {} vs {}",
            s[2],
            reference[2]
        );
    }
}

#[test]
fn degenerate_correspondences_give_no_homography() {
    // Collinear points leave a null space of dimension 2 or more: the fast solver must not
    // return one vector of it as if it were the homography.
    let mut rng = ChaCha8Rng::seed_from_u64(43);
    for i in 0..500 {
        let case = Case::random(&mut rng);
        let count = 4 + i % 20;
        let (a, dir) = (
            Vector3::new(rng.gen_range(-0.3..0.3), rng.gen_range(-0.2..0.2), 1.0),
            Vector3::new(rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0), 0.0).normalize(),
        );
        let (mut cur, mut goal) = (vec![], vec![]);
        for k in 0..count {
            let m = a + dir * (0.05 * k as f64 - 0.1);
            cur.push(Normalized::new(m.x, m.y));
            goal.push(case.view(&m).2);
        }
        assert!(
            estimate(&cur, &goal).is_none(),
            "{count} collinear points: a homography"
        );
        // Four on the line and one off it: still a one-parameter family.
        if count == 4 {
            let m = a + Vector3::new(-dir.y, dir.x, 0.0) * 0.1;
            cur.push(Normalized::new(m.x, m.y));
            goal.push(case.view(&m).2);
            assert!(
                estimate(&cur, &goal).is_none(),
                "4 collinear + 1: a homography"
            );
        }
    }
    // Exactly on the line y = 0 in both views (exact zeros in the normal matrix).
    for count in 4..12 {
        let cur: Vec<Normalized> = (0..count)
            .map(|k| Normalized::new(-0.3 + 0.07 * k as f64, 0.0))
            .collect();
        let goal: Vec<Normalized> = cur
            .iter()
            .map(|p| Normalized::new((1.1 * p.x + 0.05) / (0.2 * p.x + 1.0), 0.0))
            .collect();
        assert!(
            estimate(&cur, &goal).is_none(),
            "{count} points on y = 0: a homography"
        );
    }
}

#[test]
fn visible_keeps_the_solutions_with_fewest_points_behind_counted_one_by_one() {
    // Independent count: each solution's points behind the plane in either view, by its own
    // dot products (no pairing of twins), on noisy estimates and points of which some fail.
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let mut partial = 0;
    for _ in 0..500 {
        let case = Case::random(&mut rng);
        let (mut cur, mut goal) = case.points(&mut rng, 20);
        for q in &mut goal {
            let (a, b): (f64, f64) = (
                StandardNormal.sample(&mut rng),
                StandardNormal.sample(&mut rng),
            );
            *q += nalgebra::Vector2::new(a, b) * (3.0 / 800.0);
        }
        let Some(h) = estimate(&cur, &goal) else {
            continue;
        };
        // Points over a wide field, some beyond the planes' horizons: the counts differ.
        for _ in 0..4 {
            cur.push(Normalized::new(
                rng.gen_range(-4.0..4.0),
                rng.gen_range(-4.0..4.0),
            ));
            goal.push(Normalized::new(
                rng.gen_range(-4.0..4.0),
                rng.gen_range(-4.0..4.0),
            ));
        }
        let all = decompose(&h);
        let failures = |m: &Motion| {
            let side = (m.r + m.t_over_d * m.n.transpose()).determinant().signum();
            let behind =
                |n: Vector3<f64>, p: &Normalized| n.dot(&Vector3::new(p.x, p.y, 1.0)) <= 0.0;
            cur.iter().filter(|p| behind(m.n, p)).count()
                + goal.iter().filter(|q| behind(m.r * m.n * side, q)).count()
        };
        let counts: Vec<usize> = all.iter().map(failures).collect();
        let best = counts.iter().copied().min().unwrap();
        partial += (best > 0) as usize;
        let expected: Vec<&Motion> = all
            .iter()
            .zip(&counts)
            .filter(|(_, &c)| c == best)
            .map(|(m, _)| m)
            .collect();
        let got = all.visible(&cur, &goal);
        assert_eq!(got.len(), expected.len());
        for (g, e) in got.iter().zip(expected) {
            assert!(g.r == e.r && g.t_over_d == e.t_over_d && g.n == e.n);
        }
    }
    assert!(
        partial > 0,
        "some cases must have no solution that sees every point in front"
    );
}

/// The DLT's conditioned design matrix, written independently of the library (Hartley
/// conditioning, the rows `[a^T, 0, -x a^T]`, `[0, a^T, -y a^T]` of `b x (H a) = 0`), with the
/// conditionings `(T1, T2)`.
fn design_matrix(
    cur: &[Normalized],
    goal: &[Normalized],
) -> (nalgebra::DMatrix<f64>, Matrix3<f64>, Matrix3<f64>) {
    let (t1, t2) = (hartley(cur), hartley(goal));
    let mut a = nalgebra::DMatrix::<f64>::zeros(2 * cur.len().max(5), 9);
    for (k, (p, q)) in cur.iter().zip(goal).enumerate() {
        let x = t1 * Vector3::new(p.x, p.y, 1.0);
        let y = t2 * Vector3::new(q.x, q.y, 1.0);
        for j in 0..3 {
            a[(2 * k, j)] = x[j];
            a[(2 * k, 6 + j)] = -y.x * x[j];
            a[(2 * k + 1, 3 + j)] = x[j];
            a[(2 * k + 1, 6 + j)] = -y.y * x[j];
        }
    }
    (a, t1, t2)
}

/// Thin strips (1-40 px tall, the layouts where a Gram-matrix solver loses the null vector),
/// well-spread 4-point sets and near-collinear sets, noise-free and at 0.3 px: wherever the
/// data determine the homography (the reference's second smallest singular value above 1e-6 of
/// its largest) the DLT returns it, it is the reference's null vector to rounding (angle at
/// most 2e-10 plus 1e-12 times the reference's condition `sigma_1 / (sigma_8 - sigma_9)`), and
/// on exact data it maps every point onto its goal to 1e-6 px; where they do not (below 1e-10)
/// it returns `None`. The reference: the dense SVD of the design matrix, its right singular
/// vector of least `|A v|` (chosen by that residual, not by the index of a singular value).
#[test]
fn dlt_matches_an_svd_reference_on_thin_strips_four_points_and_near_collinear_sets() {
    let f = 800.0;
    let to_normalized = |u: f64, v: f64| Vector3::new((u - 320.0) / f, (v - 240.0) / f, 1.0);
    let mut rng = ChaCha8Rng::seed_from_u64(1909);
    let (mut checked, mut undetermined, mut worst_px) = (0, 0, 0.0f64);
    for i in 0..2400 {
        let case = Case::random(&mut rng);
        let family = i % 3;
        let pixels: Vec<(f64, f64)> = match family {
            // A strip of 25 points (a 5 x 5 grid or random), rotated in the image.
            0 => {
                let height = [1.0, 2.0, 4.0, 8.0, 16.0, 40.0][(i / 3) % 6];
                let length = rng.gen_range(100.0..500.0);
                let angle: f64 = rng.gen_range(0.0..std::f64::consts::PI);
                let (c, s) = (angle.cos(), angle.sin());
                let centre = (rng.gen_range(200.0..440.0), rng.gen_range(150.0..330.0));
                let grid = rng.gen_bool(0.5);
                (0..25)
                    .map(|k| {
                        let (a, b) = if grid {
                            ((k % 5) as f64 / 4.0 - 0.5, (k / 5) as f64 / 4.0 - 0.5)
                        } else {
                            (rng.gen_range(-0.5..0.5), rng.gen_range(-0.5..0.5))
                        };
                        let (x, y) = (a * length, b * height);
                        (centre.0 + c * x - s * y, centre.1 + s * x + c * y)
                    })
                    .collect()
            }
            // Four points spread over the image.
            1 => (0..4)
                .map(|_| (rng.gen_range(20.0..620.0), rng.gen_range(20.0..460.0)))
                .collect(),
            // Points on a line, one or two of them off it by 1e-4 .. 1 px.
            _ => {
                let count = rng.gen_range(5..20);
                let off = 10f64.powf(rng.gen_range(-4.0..0.0));
                let angle: f64 = rng.gen_range(0.0..std::f64::consts::PI);
                let (c, s) = (angle.cos(), angle.sin());
                let extra = rng.gen_range(1..3);
                (0..count)
                    .map(|k| {
                        let x = (k as f64 / (count - 1) as f64 - 0.5) * 400.0;
                        let y = if k < extra { off } else { 0.0 };
                        (320.0 + c * x - s * y, 240.0 + s * x + c * y)
                    })
                    .collect()
            }
        };
        let noise = if i % 2 == 0 { 0.0 } else { 0.3 };
        let (mut cur, mut goal) = (vec![], vec![]);
        let mut in_front = true;
        for &(u, v) in &pixels {
            let m = to_normalized(u, v);
            let (z, z_goal, g) = case.view(&m);
            in_front &= z > 0.1 && z_goal > 0.1;
            let (a, b): (f64, f64) = (
                StandardNormal.sample(&mut rng),
                StandardNormal.sample(&mut rng),
            );
            cur.push(Normalized::new(m.x, m.y));
            goal.push(g + nalgebra::Vector2::new(a, b) * (noise / f));
        }
        if !in_front {
            continue;
        }
        let (a, t1, t2) = design_matrix(&cur, &goal);
        let svd = a.clone().svd(true, true);
        let v_t = svd.v_t.unwrap();
        let mut sv: Vec<f64> = svd.singular_values.iter().copied().collect();
        sv.sort_by(f64::total_cmp);
        let mut v_ref = (0..9)
            .map(|k| v_t.row(k).transpose().normalize())
            .min_by(|x, y| (&a * x).norm().total_cmp(&(&a * y).norm()))
            .unwrap();
        // Polished by inverse iteration on A^T A, shifted just below its Rayleigh quotient
        // (the dense SVD's vectors are only as accurate as its convergence test).
        let gram = a.transpose() * &a;
        for _ in 0..3 {
            let rho = (&a * &v_ref).norm_squared();
            let shifted = &gram - nalgebra::DMatrix::<f64>::identity(9, 9) * (rho * (1.0 - 1e-6));
            match shifted.lu().solve(&v_ref) {
                Some(x) if x.iter().all(|x| x.is_finite()) => {
                    let x = x.normalize();
                    if (&a * &x).norm() <= (&a * &v_ref).norm() {
                        v_ref = x;
                    }
                }
                _ => break,
            }
        }
        let ratio = sv[1] / sv[8];
        let got = servo::vision::homography::estimate(&cur, &goal);
        let label =
            format!("case {i} (family {family}, noise {noise} px): sigma_8 / sigma_1 = {ratio:e}");
        if ratio < 1e-10 {
            assert!(
                got.is_none(),
                "{label}: a homography from undetermined data"
            );
            undetermined += 1;
            continue;
        }
        let Some(h) = got else {
            // Determined, but of rank one or less (noise on nearly collinear points): no
            // homography that can be normalised.
            let hv = v_ref.as_slice();
            let h_ref = t2.try_inverse().unwrap() * Matrix3::from_row_slice(hv) * t1;
            let s = h_ref.singular_values();
            assert!(
                ratio < 1e-6
                    || s.min() <= 1e-6 * s.max()
                    || s.sum() - s.min() - s.max() <= 1e-6 * s.max(),
                "{label}: no homography from determined data (singular values {s:?})"
            );
            continue;
        };
        // Our H in the reference's conditioned coordinates, as a unit 9-vector.
        let hc = t2 * *h * t1.try_inverse().unwrap();
        let hv = nalgebra::DVector::from_row_slice(&[
            hc[(0, 0)],
            hc[(0, 1)],
            hc[(0, 2)],
            hc[(1, 0)],
            hc[(1, 1)],
            hc[(1, 2)],
            hc[(2, 0)],
            hc[(2, 1)],
            hc[(2, 2)],
        ])
        .normalize();
        // At least as good a minimiser as the reference's: within rounding of its residual.
        let (ours, theirs) = ((&a * &hv).norm(), (&a * &v_ref).norm());
        assert!(
            ours <= theirs * (1.0 + 1e-9) + 1e-14 * sv[8],
            "{label}: |A h| = {ours:e} above the reference's {theirs:e}"
        );
        // The same vector: the angle (from the chord: acos loses half the digits near 0) within
        // the rounding bound of an eigenvector of A^T A, eps |A|^2 / (sigma_8^2 - sigma_9^2).
        let sign = hv.dot(&v_ref).signum();
        let angle = 2.0 * (0.5 * (&hv - &v_ref * sign).norm()).asin();
        let tolerance = 2e-10 + 1e-13 * sv[8].powi(2) / (sv[1].powi(2) - sv[0].powi(2));
        assert!(
            angle <= tolerance,
            "{label}: angle to the reference {angle:e} > {tolerance:e}"
        );
        if noise == 0.0 {
            let px = cur
                .iter()
                .zip(&goal)
                .map(|(p, q)| servo::vision::homography::transfer_px(&h, p, q, f, f))
                .fold(0.0, f64::max);
            worst_px = worst_px.max(px);
            assert!(
                px <= 1e-6,
                "{label}: transfer error {px:e} px on exact data"
            );
        }
        checked += 1;
    }
    assert!(
        checked > 1800 && undetermined > 0,
        "{checked} checked, {undetermined} undetermined"
    );
    assert!(worst_px <= 1e-6);
}

/// The joint estimate reaches the maximum-likelihood optimum: over random scenes of 2 to 5
/// planes at 0.5 px, seeded as the pipeline seeds it at its first step (the rank-one subspace
/// motion when the planes give one, otherwise every visible decomposition of `H_res` and of
/// each plane), [`refine_best`](servo::vision::subspace::refine_best) ends within 1% of the
/// optimum's cost (refined from the true motion, and polished from there) in at least 95% of
/// the draws (97.8%). The optimum's excess cost over the planes' own fits follows the
/// chi-square model of [`basin_bound`](servo::vision::subspace::basin_bound): its mean over
/// the draws within 30% of `5k - 5` noise variances (1.005 times), and the optimum within the
/// bound in at least 99% of the draws (99.8%).
#[test]
fn the_joint_estimate_reaches_the_optimum_cost_in_95_percent_of_noisy_draws() {
    use servo::vision::subspace::{basin_bound, joint_motion, refine, refine_best, PlaneModel};
    let mut rng = ChaCha8Rng::seed_from_u64(1919);
    let sigma = 0.5 / 800.0;
    let draws = 400;
    let (mut within, mut seed_only) = (0, 0);
    let (mut excess_ratio, mut in_bound) = (0.0, 0);
    for draw in 0..draws {
        let base = Case::random(&mut rng);
        let planes = 2 + draw % 4;
        let (mut hs, mut models, mut all_cur, mut all_goal) = (vec![], vec![], vec![], vec![]);
        let mut m_true = vec![];
        for _ in 0..planes {
            let c = base.other_plane(&mut rng);
            // A patch of the image (a plane of a piecewise planar scene covers a part of it).
            let (cx, cy, half) = (
                rng.gen_range(-0.25..0.25),
                rng.gen_range(-0.18..0.18),
                rng.gen_range(0.06..0.15),
            );
            let (mut a, mut b) = (vec![], vec![]);
            while a.len() < 16 {
                let m = Vector3::new(
                    cx + rng.gen_range(-half..half),
                    cy + rng.gen_range(-half..half),
                    1.0,
                );
                let (z, z_goal, g) = c.view(&m);
                if z > 0.1 && z_goal > 0.1 {
                    let (x, y): (f64, f64) = (
                        StandardNormal.sample(&mut rng),
                        StandardNormal.sample(&mut rng),
                    );
                    a.push(Normalized::new(m.x, m.y));
                    b.push(g + nalgebra::Vector2::new(x, y) * sigma);
                }
            }
            let Some(h) = estimate(&a, &b) else { continue };
            hs.push((h, 1.0 / planes as f64));
            models.push(PlaneModel::new(&h, &a, &b, 1.0));
            m_true.push(c.n / c.d * base.t.norm());
            all_cur.extend(a);
            all_goal.extend(b);
        }
        if hs.len() < 2 {
            continue;
        }
        let planes = hs.len();
        hs.iter_mut().for_each(|h| h.1 = 1.0 / planes as f64);
        let h_res: Matrix3<f64> = hs.iter().map(|(h, l)| h.matrix() * *l).sum();
        let mut seeds = vec![];
        match joint_motion(&hs, &h_res, &all_cur) {
            Some(init) => seeds.push((init.r, init.t_over_d.normalize())),
            None => {
                for h in std::iter::once(&h_res).chain(hs.iter().map(|(h, _)| h.matrix())) {
                    for s in decompose(h).visible(&all_cur, &all_goal).iter() {
                        if s.t_over_d.norm() > 1e-12 {
                            seeds.push((s.r, s.t_over_d.normalize()));
                        }
                    }
                }
            }
        }
        let mut m = vec![Vector3::zeros(); planes];
        let (_, _, cost) = refine_best(&seeds, &models, &mut m).unwrap();
        // The optimum: from the truth, polished until it stops moving.
        let (mut r, mut t) = (base.r, base.t.normalize());
        let mut mo = m_true.clone();
        let mut optimum = f64::INFINITY;
        for _ in 0..4 {
            let (r2, t2, c) = refine(&r, &t, &models, &mut mo);
            (r, t, optimum) = (r2, t2, c.min(optimum));
        }
        let optimum = optimum.min(cost);
        if cost <= 1.01 * optimum {
            within += 1;
        }
        // The chi-square model of `basin_bound`: the optimum's excess over the planes' own
        // fits, in units of the noise variance they estimate, against its 5k - 5 degrees of
        // freedom.
        let floor: f64 = models.iter().map(PlaneModel::fit_cost).sum();
        let dof: usize = models.iter().map(PlaneModel::fit_dof).sum();
        let excess_dof = 5.0 * planes as f64 - 5.0;
        excess_ratio += (optimum - floor) / (floor / dof as f64) / excess_dof;
        in_bound += (optimum <= basin_bound(&models)) as usize;
        if seeds.len() == 1 {
            seed_only += 1;
        }
    }
    let share = within as f64 / draws as f64;
    eprintln!("joint estimate within 1% of the optimum's cost: {share:.3} of {draws} draws ({seed_only} with the rank-one seed alone)");
    assert!(share >= 0.95, "{share}");
    let (excess_ratio, in_bound) = (excess_ratio / draws as f64, in_bound as f64 / draws as f64);
    eprintln!("optimum's excess over the own fits: {excess_ratio:.3} of its chi-square mean; within the basin bound in {in_bound:.3} of draws");
    assert!((0.7..=1.3).contains(&excess_ratio), "{excess_ratio}");
    assert!(in_bound >= 0.99, "{in_bound}");
}

/// The goal-normal prior (`vision/goal_normal.rs`): a plane's normal in the goal frame is a
/// constant of the run, so once known it picks the right decomposition of that plane's
/// homography alone, where the rules cannot (one plane: no second homography, no off-plane
/// points) and the rotation tracks accumulate noise.
/// Each trial, with the fused estimator: one step seeing every plane of paper-fig4 at a start
/// drawn like a batch start (the normals are learned there, or given with `truth`), then 40
/// steps on the straight path to the goal seeing one plane only (the fused homography is then
/// that plane's), 0.5 px noise. A step is ambiguous when its two visible solutions' normals
/// are more than 10 deg apart, and its pick wrong when the other's normal is nearer the plane's
/// true normal (the branch of the truth; under noise a small plane's rotation is a few degrees
/// off on either branch).
/// Measured (`cargo test --release --test servo vision::the_goal_normal -- --nocapture`): of
/// 1289 ambiguous steps, 16 wrong with the true normals, 1014 without (the rotation tracks
/// follow the branch nearest in rotation, the wrong one here), 281 with the learned ones: the
/// fused estimate teaches each plane the normal of its own decomposition, one noisy sample of
/// a small plane, 30 to 92 deg off in 9 of the 34 trials.
#[test]
fn the_goal_normal_picks_one_planes_decomposition_the_rules_cannot_decide() {
    use servo::vision::goal_normal::GoalNormalMode;
    use servo::vision::{Pipeline, VisionParams};
    use servo::world::{Frame, Sensor, SyntheticTracker};
    let scene = common::shipped("paper-fig4.toml")
        .with("[noise]\ndrift_sigma = 0.0\npixel_sigma = 0.5")
        .unwrap();
    let world = scene.world();
    let dt = scene.control().dt;
    let n = world.features().len();
    let mut wrong = [0usize; 3];
    let mut total = 0usize;
    let modes = [
        GoalNormalMode::Learned,
        GoalNormalMode::Truth,
        GoalNormalMode::Off,
    ];
    'trials: for trial in 0..60u64 {
        let Some(start) = servo::batch::draw_start(&scene, scene.batch(), 1000 + trial) else {
            continue;
        };
        let k = (trial as usize) % scene.planes().len();
        for (mode, wrong) in modes.iter().zip(wrong.iter_mut()) {
            let params = VisionParams {
                goal_normal: *mode,
                estimator: servo::vision::EstimatorKind::Fused,
                ..scene.vision()
            };
            let mut noise = scene.noise();
            noise.seed = trial;
            let mut sensor = SyntheticTracker::new(noise, n);
            let goal_px = sensor.goal_image(&world, scene.world_from_goal());
            let mut frame = Frame::with_features(n);
            // The true goal normals, taught under `truth`.
            let normals: Vec<Vector3<f64>> = scene
                .planes()
                .iter()
                .map(|p| p.in_camera(scene.world_from_goal()).0)
                .collect();
            let taught = (*mode == GoalNormalMode::Truth).then_some(&normals[..]);
            let mut pipeline = Pipeline::new(
                params,
                *scene.believed_camera(),
                scene.plane_labels(),
                taught,
            );
            sensor.measure(&world, &start, &mut frame);
            if pipeline
                .update(&frame.measured, &goal_px, dt)
                .estimate()
                .is_err()
            {
                continue;
            }
            // The comparison is over the trials whose first step taught plane k's normal.
            if *mode == GoalNormalMode::Learned && pipeline.goal_normal(k).is_none() {
                continue 'trials;
            }
            let displacement = scene.world_from_goal().inverse() * start;
            let mut previous = start;
            for s in 1..=40 {
                // Halfway to the goal along the straight path, rotation interpolated.
                let f = 0.5 * s as f64 / 40.0;
                let step = nalgebra::Isometry3::from_parts(
                    nalgebra::Translation3::from(displacement.translation.vector * (1.0 - f)),
                    nalgebra::UnitQuaternion::identity().slerp(&displacement.rotation, 1.0 - f),
                );
                let pose = scene.world_from_goal() * step;
                let w = (previous.inverse() * pose).rotation.scaled_axis() / dt;
                pipeline.applied(&w, dt);
                previous = pose;
                sensor.measure(&world, &pose, &mut frame);
                for f in 0..n {
                    if !scene.planes()[k].features.contains(&f) {
                        frame.measured.px[f] = None;
                    }
                }
                let step = pipeline.update(&frame.measured, &goal_px, dt);
                let Some(h) = step.planes().homography(k).copied() else {
                    continue;
                };
                let Ok(est) = step.estimate() else {
                    continue;
                };
                let range = scene.planes()[k].features.clone();
                let cur: Vec<_> = range
                    .clone()
                    .filter_map(|f| frame.measured.px[f])
                    .map(|p| scene.believed_camera().to_normalized(&p))
                    .collect();
                let goal: Vec<_> = range
                    .filter(|&f| frame.measured.px[f].is_some())
                    .filter_map(|f| goal_px[f])
                    .map(|p| scene.believed_camera().to_normalized(&p))
                    .collect();
                let visible = decompose(&h).visible(&cur, &goal);
                let mut it = visible.iter();
                let (Some(a), Some(b)) = (it.next(), it.next()) else {
                    continue;
                };
                // The true branch is the one whose normal is the plane's (current frame): under
                // noise a small plane's rotation is a few degrees off on either branch, its
                // normal tens of degrees off on the wrong one. Ambiguous: normals 10 deg apart.
                let n_true = scene.planes()[k].in_camera(&pose).0;
                let branch = |m: &Motion| m.n.dot(&n_true).clamp(-1.0, 1.0).acos().to_degrees();
                if a.n.dot(&b.n).clamp(-1.0, 1.0).acos().to_degrees() < 10.0 {
                    continue;
                }
                if *mode == GoalNormalMode::Learned {
                    total += 1;
                }
                if branch(&est.motion) > branch(a).min(branch(b)) + 1e-9 {
                    *wrong += 1;
                }
            }
        }
    }
    eprintln!(
        "wrong picks of {total} ambiguous one-plane steps: learned {}, truth {}, off {}",
        wrong[0], wrong[1], wrong[2]
    );
    assert!(total >= 600, "too few ambiguous steps ({total})");
    assert!(wrong[0] * 4 <= total, "learned prior: {} wrong", wrong[0]);
    assert!(wrong[1] * 50 <= total, "given prior: {} wrong", wrong[1]);
    assert!(
        wrong[2] * 3 >= total,
        "without the prior only {} wrong: the test no longer shows an ambiguity",
        wrong[2]
    );
}

/// The robust fit (`[vision] robust = true`) against real outliers: noise-free measurements, 5%
/// of them outliers up to 20 px for one step. Every plane's correspondences after the robust
/// fit are its measurements within the inlier threshold (2 px) of the truth at 80% of the
/// plane-steps or more (measured: 101 of 111; a plane of few points can absorb an outlier
/// into its fit), and then
/// its reprojection error is below that threshold; without `robust` a plane with an outlier
/// has an RMS error of pixels.
#[test]
fn the_robust_fit_leaves_the_outliers_out_of_the_planes_measures() {
    use servo::vision::Pipeline;
    use servo::world::{Frame, SyntheticTracker};
    let scene = common::shipped("paper-fig4.toml")
        .with("[noise]\npixel_sigma = 0.0\ndrift_sigma = 0.0\noutlier_rate = 0.05\noutlier_radius_px = 20.0")
        .unwrap();
    let world = scene.world();
    let n = world.features().len();
    let (mut checked, mut total, mut spoiled) = (0, 0, 0);
    for robust in [true, false] {
        let params = servo::vision::VisionParams {
            robust,
            ..scene.vision()
        };
        let mut sensor = SyntheticTracker::new(scene.noise(), n);
        let goal_px = sensor.goal_image(&world, scene.world_from_goal());
        let mut frame = Frame::with_features(n);
        let mut pipeline =
            Pipeline::new(params, *scene.believed_camera(), scene.plane_labels(), None);
        for _ in 0..30 {
            sensor.measure(&world, scene.world_from_start(), &mut frame);
            let step = pipeline.update(&frame.measured, &goal_px, scene.control().dt);
            let planes = step.planes();
            for (i, label) in scene.plane_labels().iter().enumerate() {
                if planes.homography(i).is_none() {
                    continue;
                }
                let clean: Vec<usize> = label
                    .features
                    .clone()
                    .filter(|&f| frame.measured.px[f].is_some() && goal_px[f].is_some())
                    .filter(|&f| {
                        (frame.measured.px[f].unwrap() - frame.true_px[f].unwrap()).norm() <= 2.0
                    })
                    .collect();
                if clean.len() < 4 {
                    continue;
                }
                let outliers = planes.row(i).points.max(clean.len()) - clean.len();
                let err = planes.row(i).reproj_err;
                if robust {
                    total += 1;
                    if planes.row(i).points != clean.len() {
                        continue;
                    }
                    let (cur, _) = planes.correspondences(i);
                    for (p, &f) in cur.iter().zip(&clean) {
                        let want = scene
                            .believed_camera()
                            .to_normalized(&frame.measured.px[f].unwrap());
                        assert_eq!(*p, want, "plane {i}, feature {f}");
                    }
                    assert!(err < 2.0, "plane {i}: {err} px");
                    checked += 1;
                } else if outliers > 0 {
                    assert!(err > 0.1, "plane {i}: an outlier, {err} px");
                    spoiled += 1;
                }
            }
        }
    }
    eprintln!("robust fit: the clean measurements exactly at {checked} of {total} plane-steps; {spoiled} spoiled without it");
    assert!(
        checked * 5 >= total * 4 && total >= 100 && spoiled >= 10,
        "{checked} of {total} robust, {spoiled} spoiled"
    );
}
