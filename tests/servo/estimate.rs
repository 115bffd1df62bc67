//! `servo estimate`: every estimator on the same measurements, deterministic, and the joint
//! estimate at the maximum-likelihood optimum's accuracy.

use crate::common;

use servo::estimate::{self, EstimateOptions, EstimateRow, SUMMARY_HEADER};
use std::process::Command;

fn options(draws: u64, seed: u64, jobs: usize) -> EstimateOptions {
    EstimateOptions {
        draws,
        seed,
        jobs,
        out: std::path::PathBuf::new(),
        force: false,
    }
}

/// Mean rotation and translation-direction errors of `estimator`.
fn means(rows: &[EstimateRow], estimator: &str) -> (f64, f64) {
    let summary = estimate::summarize(rows);
    let (_, _, failed, v) = summary
        .iter()
        .find(|s| s.0 == estimator)
        .unwrap_or_else(|| panic!("no {estimator}"));
    assert_eq!(*failed, 0, "{estimator} failed on some draws");
    (v[0].unwrap(), v[3].unwrap())
}

/// Targets on generic 4- and 5-plane scenes whose poses see every plane, at 0.3 and 0.5 px:
/// the joint estimate's mean rotation and translation-direction errors within 1.25 times the
/// optimum's (the refinement started at the truth), and at least twice smaller than the best
/// single plane's (chosen knowing the truth). 1000 draws each.
#[test]
fn the_joint_estimate_is_near_the_optimum_and_far_better_than_any_plane() {
    for name in ["four-planes.toml", "paper-fig4.toml"] {
        for sigma in [0.3, 0.5] {
            let scene = common::shipped(name)
                .with(&format!(
                    "[noise]\npixel_sigma = {sigma:?}\ndrift_sigma = 0.0\n[batch]\nall_planes_visible = true"
                ))
                .unwrap();
            let rows = estimate::run_draws(&scene, &options(1000, 1, 2)).unwrap();
            let (jr, jt) = means(&rows, "joint");
            let (or, ot) = means(&rows, "optimum");
            let (br, bt) = means(&rows, "best-plane");
            eprintln!(
                "{name} at {sigma} px: joint {jr:.3} deg / {jt:.3} deg, optimum {or:.3} / {ot:.3}, best plane {br:.3} / {bt:.3}"
            );
            assert!(
                jr <= 1.25 * or && jt <= 1.25 * ot,
                "{name} at {sigma} px: joint ({jr}, {jt}) against the optimum ({or}, {ot})"
            );
            assert!(
                2.0 * jr <= br && 2.0 * jt <= bt,
                "{name} at {sigma} px: joint ({jr}, {jt}) against the best plane ({br}, {bt})"
            );
        }
    }
}

/// Draw `i` depends on `(seed, i)` only: the same rows with 1 or 2 jobs, a prefix of a longer
/// experiment, and other rows with another seed. Every estimator has a row per draw, in the
/// documented order.
#[test]
fn draws_are_deterministic_and_complete() {
    let scene = common::shipped("paper-fig4.toml");
    let one = estimate::run_draws(&scene, &options(40, 7, 1)).unwrap();
    let two = estimate::run_draws(&scene, &options(40, 7, 2)).unwrap();
    assert_eq!(one, two);
    let longer = estimate::run_draws(&scene, &options(50, 7, 2)).unwrap();
    assert_eq!(&longer[..one.len()], &one[..]);
    let other = estimate::run_draws(&scene, &options(40, 8, 2)).unwrap();
    assert_ne!(one, other);
    let names: Vec<&str> = one
        .iter()
        .filter(|r| r.draw == 0)
        .map(|r| r.estimator.as_str())
        .collect();
    assert_eq!(
        names,
        [
            "joint",
            "fused",
            "plane:A",
            "plane:B",
            "plane:C",
            "plane:D",
            "plane:E",
            "best-plane",
            "optimum"
        ]
    );
    assert_eq!(one.len(), 40 * names.len());
    // The seed of a draw is the seed of the same run of `servo batch`.
    assert!(one
        .iter()
        .all(|r| r.seed == servo::batch::run_seed(7, r.draw)));
    // best-plane is, per draw, one of the planes' rows.
    for draw in 0..40 {
        let rows: Vec<&EstimateRow> = one.iter().filter(|r| r.draw == draw).collect();
        let best = rows.iter().find(|r| r.estimator == "best-plane").unwrap();
        assert!(rows.iter().any(|r| r.estimator.starts_with("plane:")
            && r.err_r_deg == best.err_r_deg
            && r.err_tdir_deg == best.err_tdir_deg));
    }
}

/// Through the binary: the table on stdout, `estimates.csv` with its documented columns and
/// the same bytes whatever `--jobs`, the summary files, and an existing folder refused without
/// `--force`.
#[test]
fn servo_estimate_writes_its_tables() {
    let tmp = tempfile::tempdir().unwrap();
    let scene =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/estimate-planes.toml");
    let run = |out: &str, jobs: &str, extra: &[&str]| {
        let mut args = vec![
            "estimate",
            scene.to_str().unwrap(),
            "--draws",
            "30",
            "--seed",
            "3",
            "--jobs",
            jobs,
            "--out",
            out,
        ];
        args.extend_from_slice(extra);
        Command::new(env!("CARGO_BIN_EXE_servo"))
            .current_dir(tmp.path())
            .args(args)
            .output()
            .unwrap()
    };
    let out = run("a", "1", &[]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let table = String::from_utf8(out.stdout).unwrap();
    assert!(
        table.starts_with(&format!("| {} |", SUMMARY_HEADER.join(" | "))),
        "{table}"
    );
    assert_eq!(table.lines().count(), 2 + 8, "{table}");
    assert!(run("b", "2", &["--quiet"]).status.success());
    let read = |p: &str| std::fs::read(tmp.path().join(p)).unwrap();
    assert_eq!(read("a/estimates.csv"), read("b/estimates.csv"));
    let csv = String::from_utf8(read("a/estimates.csv")).unwrap();
    assert_eq!(
        csv.lines().next().unwrap(),
        "draw,seed,estimator,err_r_deg,err_tdir_deg,cost,error"
    );
    assert_eq!(csv.lines().count(), 1 + 30 * 8);
    let summary = String::from_utf8(read("a/estimate.csv")).unwrap();
    assert_eq!(summary.lines().next().unwrap(), SUMMARY_HEADER.join(","));
    assert!(tmp.path().join("a/estimate.md").is_file());
    // An existing folder: refused, then replaced with --force.
    let again = run("a", "2", &["--quiet"]);
    assert_eq!(again.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&again.stderr).contains("already exists"));
    assert!(run("a", "2", &["--quiet", "--force"]).status.success());
    assert_eq!(read("a/estimates.csv"), read("b/estimates.csv"));
}
