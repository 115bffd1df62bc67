//! `servo estimate`: the accuracy of the motion estimators at fixed poses (the paper's Fig. 6),
//! every estimator on the same measurements.
//!
//! Draw `i` of seed `S` is the first frame of run `i` of `servo batch --seed S`: the camera at
//! the start pose drawn from `[batch]` with the seed `splitmix64(S, i)`, the scene's pixel noise
//! with that seed. Its result depends on `(S, i)` only, not on `--jobs`.
//!
//! Estimators (the `estimator` column):
//! - `joint`: the default pipeline (weights, subspace seed, joint maximum-likelihood refinement);
//! - `fused`: the paper's decomposition of `H_res` (`[vision] estimator = "fused"`);
//! - `plane:<name>`: that plane's homography alone, its solution chosen by the rule the
//!   single-homography laws use at their first step;
//! - `best-plane`: per draw, the plane whose chosen solution is nearest the truth (rotation
//!   error plus translation-direction error): a bound no law reaches, as it knows the truth;
//! - `optimum`: the joint refinement started at the true motion: what the data allow.
//!
//! Errors: `err_r_deg`, the angle of `R_est^T R_true`; `err_tdir_deg`, the angle between the
//! estimated and true translation directions (`t` of `C*TC`). `cost`: the joint
//! maximum-likelihood cost of the estimate's `(R, t^)` on the draw's measurements, each plane's
//! `m_i` at its best ([`start_cost`] of the joint estimate's plane models).

use crate::geometry::rotation_angle;
use crate::log::{Kind, OutputDir};
use crate::scene::Scene;
use crate::vision::subspace::{refine_best, start_cost};
use crate::vision::{EstimatorKind, Pipeline, PlaneChoice, Undistorter, VisionParams};
use crate::world::Frame;
use nalgebra::{Matrix3, Vector3};
use std::io;
use std::path::PathBuf;

/// What to estimate and where to write it.
#[derive(Debug, Clone)]
pub struct EstimateOptions {
    /// Poses drawn.
    pub draws: u64,
    /// The seed: draw `i` uses `splitmix64(seed, i)`.
    pub seed: u64,
    /// Worker threads.
    pub jobs: usize,
    /// The output folder.
    pub out: PathBuf,
    /// Replace an estimate folder servo wrote.
    pub force: bool,
}

/// One estimator's result on one draw; errors are `None` where it gave no estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimateRow {
    /// The draw's number.
    pub draw: u64,
    /// The draw's seed.
    pub seed: u64,
    /// The estimator (`joint`, `fused`, `plane:NAME`, `best-plane`, `optimum`).
    pub estimator: String,
    /// Rotation error against the truth, degrees.
    pub err_r_deg: Option<f64>,
    /// Angle between the estimated and true translation directions, degrees.
    pub err_tdir_deg: Option<f64>,
    /// The maximum-likelihood cost of the estimate.
    pub cost: Option<f64>,
    /// Why there is no estimate (empty when there is one).
    pub error: String,
}

/// Most draws of one `servo estimate`: its rows (one an estimator and a plane) are held until
/// the tables are written, 2.1 KB a draw on four-planes (8 rows), 210 MB at the cap.
pub const MAX_DRAWS: u64 = 100_000;

/// Header of `estimates.csv`.
pub const ESTIMATES_HEADER: [&str; 7] = [
    "draw",
    "seed",
    "estimator",
    "err_r_deg",
    "err_tdir_deg",
    "cost",
    "error",
];

/// Header of `estimate.csv` (one row an estimator).
pub const SUMMARY_HEADER: [&str; 12] = [
    "estimator",
    "draws",
    "failed",
    "mean_err_r_deg",
    "median_err_r_deg",
    "p95_err_r_deg",
    "mean_err_tdir_deg",
    "median_err_tdir_deg",
    "p95_err_tdir_deg",
    "mean_cost",
    "median_cost",
    "p95_cost",
];

/// The default folder of an estimate experiment, `runs/<scene>/estimate`.
pub fn default_out(scene: &Scene) -> PathBuf {
    PathBuf::from("runs").join(&scene.name).join("estimate")
}

/// The rows of draw `draw`: one per estimator, in the order of the module doc, planes in file
/// order. A draw whose start cannot be drawn has one row, `joint`, with the error.
pub fn draw_rows(scene: &Scene, seed: u64, draw: u64) -> Vec<EstimateRow> {
    let run_seed = crate::batch::run_seed(seed, draw);
    let Some(s) = crate::batch::run_scene(scene, seed, draw) else {
        return vec![EstimateRow {
            draw,
            seed: run_seed,
            estimator: "joint".into(),
            err_r_deg: None,
            err_tdir_deg: None,
            cost: None,
            error: "invalid_start: no start in view could be drawn".into(),
        }];
    };
    let world = s.world();
    let mut sensor = s.sensor();
    let goal_px = sensor.goal_image(&world, &s.world_from_goal);
    let mut frame = Frame::with_features(world.features().len());
    sensor.measure(&world, &s.world_from_start, &mut frame);
    // The estimators read the pixels corrected for the believed lens, if any.
    let (goal_px, measured) = match Undistorter::new(&s.believed, world.features().len()) {
        None => (goal_px, frame.measured),
        Some(mut u) => (u.image(&goal_px), u.correct(&frame.measured).clone()),
    };
    let truth = s.world_from_goal.inverse() * s.world_from_start;
    let r_true = *truth.rotation.to_rotation_matrix().matrix();
    let t_true = truth.translation.vector;
    let errors = |r: &Matrix3<f64>, t: &Vector3<f64>| {
        let err_r = rotation_angle(&(r.transpose() * r_true)).to_degrees();
        let cos = t.dot(&t_true) / (t.norm() * t_true.norm());
        let err_t = cos.clamp(-1.0, 1.0).acos().to_degrees();
        (err_r, (err_t.is_finite()).then_some(err_t))
    };
    let dt = s.control.dt;
    let params = |estimator: EstimatorKind| VisionParams {
        estimator,
        ..s.vision
    };
    let pipeline = |estimator: EstimatorKind, choice: PlaneChoice| {
        Pipeline::with_estimator(
            params(estimator),
            s.believed,
            s.plane_labels(),
            s.taught().goal_normals,
            estimator,
            choice,
        )
    };
    let all = PlaneChoice::Switching {
        first: None,
        switch_det: 0.0,
    };
    let motion = |e: Result<&crate::vision::Estimate, crate::vision::VisionError>| {
        e.map(|e| (e.motion.r, e.motion.t_over_d))
            .map_err(|e| e.to_string())
    };
    // The joint estimate, whose plane models give every estimate's cost.
    let mut joint = pipeline(EstimatorKind::Joint, all);
    let update = joint.update(&measured, &goal_px, dt);
    let models = update
        .estimate()
        .map(|e| e.joint_models().to_vec())
        .unwrap_or_default();
    let joint_est = motion(update.estimate());
    let cost = |r: &Matrix3<f64>, t: &Vector3<f64>| {
        (!models.is_empty() && t.norm() > 0.0).then(|| start_cost(&models, r, &t.normalize()))
    };
    let mut rows = Vec::new();
    let mut push = |estimator: &str, result: Result<(Matrix3<f64>, Vector3<f64>), String>| {
        let r = match result {
            Ok((r, t)) => {
                let (err_r, err_t) = errors(&r, &t);
                EstimateRow {
                    draw,
                    seed: run_seed,
                    estimator: estimator.to_string(),
                    err_r_deg: Some(err_r),
                    err_tdir_deg: err_t,
                    cost: cost(&r, &t),
                    error: String::new(),
                }
            }
            Err(e) => EstimateRow {
                draw,
                seed: run_seed,
                estimator: estimator.to_string(),
                err_r_deg: None,
                err_tdir_deg: None,
                cost: None,
                error: e,
            },
        };
        rows.push(r);
    };
    push("joint", joint_est);
    let mut fused = pipeline(EstimatorKind::Fused, all);
    push(
        "fused",
        motion(fused.update(&measured, &goal_px, dt).estimate()),
    );
    let mut best: Option<(f64, Matrix3<f64>, Vector3<f64>)> = None;
    for (i, plane) in s.planes.iter().enumerate() {
        let mut p = pipeline(EstimatorKind::SinglePlane, PlaneChoice::Pinned(i));
        let result = motion(p.update(&measured, &goal_px, dt).estimate());
        if let Ok((r, t)) = &result {
            let (err_r, err_t) = errors(r, t);
            let score = err_r + err_t.unwrap_or(180.0);
            if best.is_none_or(|b| score < b.0) {
                best = Some((score, *r, *t));
            }
        }
        push(&format!("plane:{}", plane.name), result);
    }
    push(
        "best-plane",
        best.map(|(_, r, t)| (r, t))
            .ok_or_else(|| "no plane has an estimate".to_string()),
    );
    let optimum = if models.is_empty() || t_true.norm() == 0.0 {
        Err("no joint refinement on this draw (one plane or none, or no translation)".to_string())
    } else {
        let mut m = vec![Vector3::zeros(); models.len()];
        refine_best(&[(r_true, t_true.normalize())], &models, &mut m)
            .map(|(r, t, _)| (r, t))
            .ok_or_else(|| "the refinement from the truth failed".to_string())
    };
    push("optimum", optimum);
    rows
}

/// Runs `opts.draws` draws in parallel (rows in draw order, whatever `jobs`).
pub fn run_draws(scene: &Scene, opts: &EstimateOptions) -> io::Result<Vec<EstimateRow>> {
    use rayon::prelude::*;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(opts.jobs.clamp(1, crate::batch::MAX_JOBS))
        .build()
        .map_err(|e| io::Error::other(e.to_string()))?;
    let rows: Vec<Vec<EstimateRow>> = pool.install(|| {
        (0..opts.draws)
            .into_par_iter()
            .map(|i| draw_rows(scene, opts.seed, i))
            .collect()
    });
    Ok(rows.into_iter().flatten().collect())
}

/// Per estimator (in the order they first appear): draws, failures, mean, median and p95
/// (nearest rank) of each error and of the cost. `None` where no draw has a value.
pub fn summarize(rows: &[EstimateRow]) -> Vec<(String, u64, u64, [Option<f64>; 9])> {
    let mut names: Vec<&str> = Vec::new();
    for r in rows {
        if !names.contains(&r.estimator.as_str()) {
            names.push(&r.estimator);
        }
    }
    names
        .iter()
        .map(|name| {
            let mine: Vec<&EstimateRow> = rows.iter().filter(|r| r.estimator == *name).collect();
            let failed = mine.iter().filter(|r| !r.error.is_empty()).count() as u64;
            let stats = |f: &dyn Fn(&EstimateRow) -> Option<f64>| {
                let v = crate::stats::sorted(mine.iter().filter_map(|r| f(r)).collect());
                [
                    crate::stats::mean(&v),
                    crate::stats::percentile(&v, 0.5),
                    crate::stats::percentile(&v, 0.95),
                ]
            };
            let [a, b, c] = stats(&|r| r.err_r_deg);
            let [d, e, f] = stats(&|r| r.err_tdir_deg);
            let [g, h, i] = stats(&|r| r.cost);
            (
                name.to_string(),
                mine.len() as u64,
                failed,
                [a, b, c, d, e, f, g, h, i],
            )
        })
        .collect()
}

fn cell(x: Option<f64>) -> String {
    x.map_or(String::new(), |v| format!("{v}"))
}

/// `v` with 4 significant digits (in exponent form below 1e-3: the costs).
fn significant(v: f64) -> String {
    if v != 0.0 && v.abs() < 1e-3 {
        format!("{v:.3e}")
    } else {
        format!("{v:.4}")
    }
}

/// The summary as a markdown table (4 significant digits).
pub fn markdown(summary: &[(String, u64, u64, [Option<f64>; 9])]) -> String {
    crate::log::markdown::table(
        &SUMMARY_HEADER,
        summary.iter().map(|(name, n, failed, v)| {
            [name.clone(), n.to_string(), failed.to_string()]
                .into_iter()
                .chain(v.iter().map(|x| x.map_or("-".to_string(), significant)))
        }),
    )
}

/// Writes `estimates.csv` (every row), `estimate.csv` and `estimate.md` (the summary) into
/// `dir`, then moves it into place.
fn write(rows: &[EstimateRow], dir: OutputDir) -> io::Result<PathBuf> {
    use std::io::Write;
    let csv_err = |e: csv::Error| io::Error::other(e.to_string());
    let mut w = csv::Writer::from_writer(crate::log::create_new(&dir.file("estimates.csv"))?);
    w.write_record(ESTIMATES_HEADER).map_err(csv_err)?;
    for r in rows {
        w.write_record([
            r.draw.to_string(),
            r.seed.to_string(),
            r.estimator.clone(),
            cell(r.err_r_deg),
            cell(r.err_tdir_deg),
            cell(r.cost),
            r.error.clone(),
        ])
        .map_err(csv_err)?;
    }
    w.flush()?;
    let summary = summarize(rows);
    let mut w = csv::Writer::from_writer(crate::log::create_new(&dir.file("estimate.csv"))?);
    w.write_record(SUMMARY_HEADER).map_err(csv_err)?;
    for (name, n, failed, v) in &summary {
        let mut record = vec![name.clone(), n.to_string(), failed.to_string()];
        record.extend(v.iter().map(|x| cell(*x)));
        w.write_record(record).map_err(csv_err)?;
    }
    w.flush()?;
    crate::log::create_new(&dir.file("estimate.md"))?.write_all(markdown(&summary).as_bytes())?;
    dir.commit()
}

/// `servo estimate` end to end: the output folder is checked first (a new folder, or with
/// `force` an estimate folder servo wrote), then the draws run, then the files are written.
/// Returns the rows and the folder.
pub fn run(scene: &Scene, opts: &EstimateOptions) -> io::Result<(Vec<EstimateRow>, PathBuf)> {
    let dir = OutputDir::create(&opts.out, opts.force, Kind::Estimate)?;
    let rows = run_draws(scene, opts)?;
    let dir = write(&rows, dir)?;
    Ok((rows, dir))
}
