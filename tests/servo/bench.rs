//! `servo bench`: the stage table and its JSON, through the binary and the library.

use crate::common;

use servo::bench::{bench, BenchOptions};
use servo::control::LawKind;
use std::process::Command;

/// The default scene is built in: `servo bench` runs from any folder (here an empty one).
#[test]
fn bench_json_lists_every_stage_of_the_proposed_step() {
    let anywhere = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_servo"))
        .current_dir(anywhere.path())
        .args(["bench", "--steps", "300", "--json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["scene"], "four-planes");
    assert_eq!(report["law"], "proposed");
    assert_eq!(report["features"], 100);
    let stages: Vec<&str> = report["stages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["stage"].as_str().unwrap())
        .collect();
    assert_eq!(
        stages,
        [
            "measure",
            "dlts",
            "plane-measures",
            "weights",
            "motion",
            "control",
            "integrate"
        ]
    );
    let sum: f64 = report["stages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["mean_ns"].as_f64().unwrap())
        .sum();
    let step = report["step"]["mean_ns"].as_f64().unwrap();
    assert!(
        step > 0.0 && (sum - step).abs() <= 1e-6 * step,
        "{sum} vs {step}"
    );
    for s in report["stages"].as_array().unwrap() {
        assert!(s["p90_ns"].as_f64().unwrap() >= s["median_ns"].as_f64().unwrap());
    }
    // The loop's two figures are one measurement: steps/s = 1e9 / (ns a step).
    let (ns, rate) = (
        report["loop_ns_per_step"].as_f64().unwrap(),
        report["loop_steps_per_s"].as_f64().unwrap(),
    );
    assert!(ns.is_finite() && ns > 0.0, "{ns}");
    assert!(
        (rate * ns / 1e9 - 1.0).abs() < 1e-9,
        "{rate} steps/s at {ns} ns a step"
    );
    assert!(report["full_logs_ns_per_step"].is_null());
}

#[test]
fn bench_times_any_law_and_the_loop_with_logs() {
    let scene = common::shipped("paper-fig3.toml");
    let options = BenchOptions {
        steps: 200,
        warmup: 10,
        loop_steps: 200,
        logs: true,
        interrupt: None,
    };
    let r = bench(&scene, LawKind::Pbvs, &options);
    let stages: Vec<&str> = r.stages.iter().map(|s| s.stage).collect();
    assert_eq!(stages, ["measure", "law", "integrate"]);
    assert_eq!(r.steps, 200);
    let logs = r.full_logs_ns_per_step.unwrap();
    let overhead = r.full_logs_overhead.unwrap();
    assert!(
        logs.is_finite() && logs > 0.0 && overhead.is_finite(),
        "{logs} {overhead}"
    );
    assert!((r.loop_steps_per_s * r.loop_ns_per_step / 1e9 - 1.0).abs() < 1e-9);
    // The table prints the report's own figures.
    let table = r.table();
    assert!(table.contains("| law |"), "{table}");
    let line = format!(
        "with full logs (CSV + MCAP): {:.2} us a step, {:+.0}% over the bare loop",
        logs / 1e3,
        overhead * 100.0
    );
    assert!(table.contains(&line), "{line} not in\n{table}");
    assert!(
        table.contains(&format!("{:.2} us a step", r.loop_ns_per_step / 1e3)),
        "{table}"
    );
}

#[test]
fn bench_reports_a_bad_scene_like_run() {
    let out = Command::new(env!("CARGO_BIN_EXE_servo"))
        .args(["bench", "no-such-scene.toml"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no-such-scene.toml"));
}

/// The stages are timed inside the loop users run: `sim::run_timed` ends a run exactly as
/// `sim::run` does, with one row of stage times a step, and every stage of the proposed law's
/// pipeline takes time at some step.
#[test]
fn the_timed_loop_is_the_loop_users_run() {
    use servo::control::{make_controller, Stage};
    use servo::sim::{self, NoRecorder};
    let scene = common::shipped("paper-fig4.toml");
    for law in [LawKind::Proposed, LawKind::Pbvs] {
        let plain = sim::run(
            &scene,
            make_controller(law, &scene.setup()).as_mut(),
            &mut NoRecorder,
            None,
        )
        .unwrap();
        let mut times = Vec::with_capacity(10_000);
        let timed = sim::run_timed(
            &scene,
            make_controller(law, &scene.setup()).as_mut(),
            &mut NoRecorder,
            &mut times,
        )
        .unwrap();
        assert_eq!(format!("{timed:?}"), format!("{plain:?}"), "{law}");
        assert_eq!(times.len(), plain.steps as usize, "{law}");
        let total = |s: Stage| times.iter().map(|r| r[s.index()]).sum::<u64>();
        assert!(
            total(Stage::Measure) > 0 && total(Stage::Integrate) > 0,
            "{law}"
        );
        if law == LawKind::Proposed {
            for s in [
                Stage::Dlts,
                Stage::PlaneMeasures,
                Stage::Weights,
                Stage::Motion,
                Stage::Control,
            ] {
                assert!(total(s) > 0, "{law}: {s:?} never timed");
            }
        }
    }
    // With no room, no row (and no allocation in the loop).
    let mut none = Vec::new();
    let mut c = make_controller(LawKind::Proposed, &scene.setup());
    sim::run_timed(&scene, c.as_mut(), &mut NoRecorder, &mut none).unwrap();
    assert!(none.is_empty());
}

/// Each table of reported stages counts every stage of the step once: their sum is the step.
#[test]
fn the_reported_stages_partition_the_step() {
    use servo::bench::reported_stages;
    use servo::control::Stage;
    for (law, images) in [
        (LawKind::Proposed, false),
        (LawKind::Pbvs, false),
        (LawKind::Proposed, true),
        (LawKind::Pbvs, true),
    ] {
        let table = reported_stages(law, images);
        let mut parts: Vec<usize> = table
            .iter()
            .flat_map(|(_, _, parts)| parts.iter().map(|p| p.index()))
            .collect();
        parts.sort();
        assert_eq!(
            parts,
            (0..Stage::ALL.len()).collect::<Vec<_>>(),
            "{table:?}"
        );
    }
}
