//! Batches: results independent of jobs and shards, merges byte for byte, baseline checks.

use crate::common;

use servo::batch::{self, BatchOptions};
use servo::geometry::Pixel;
use std::path::{Path, PathBuf};
use std::process::Command;

fn options(out: PathBuf, shard: (u64, u64), jobs: usize) -> BatchOptions {
    BatchOptions {
        shard,
        jobs,
        ..common::batch_options(out)
    }
}

fn tables(dir: &Path) -> Vec<Vec<u8>> {
    ["runs.csv", "aggregate.csv", "aggregate.md"]
        .iter()
        .map(|f| std::fs::read(dir.join(f)).unwrap())
        .collect()
}

#[test]
fn jobs_and_shards_do_not_change_the_results() {
    let scene = common::shipped("paper-fig4.toml");
    let tmp = tempfile::tempdir().unwrap();
    let whole = tmp.path().join("whole");
    let done = batch::run_batch(&scene, &options(whole.clone(), (1, 1), 2), None).unwrap();
    let rows = batch::read_runs(&whole.join("runs.csv")).unwrap();
    assert_eq!((rows.len(), done.state.done), (24, 24));
    let serial = tmp.path().join("serial");
    batch::run_batch(&scene, &options(serial.clone(), (1, 1), 1), None).unwrap();
    assert_eq!(
        tables(&whole),
        tables(&serial),
        "--jobs changed the results"
    );
    let shards: Vec<PathBuf> = (1..=3)
        .map(|k| tmp.path().join(format!("shard{k}")))
        .collect();
    for (k, dir) in shards.iter().enumerate() {
        batch::run_batch(&scene, &options(dir.clone(), (k as u64 + 1, 3), 2), None).unwrap();
    }
    let merged = tmp.path().join("merged");
    batch::merge(&shards, &merged, false, false).unwrap();
    assert_eq!(
        tables(&whole),
        tables(&merged),
        "the merge of 3 shards differs from the whole batch"
    );
    for f in ["batch.json", "scene.toml"] {
        assert_eq!(
            std::fs::read(whole.join(f)).unwrap(),
            std::fs::read(merged.join(f)).unwrap(),
            "{f} of the merge differs from the whole batch's"
        );
    }
    // Merging a shard twice is refused.
    let twice = [shards[0].clone(), shards[0].clone()];
    assert!(matches!(
        batch::merge(&twice, &tmp.path().join("bad"), false, false),
        Err(batch::MergeError::Refused(_))
    ));
    // Each run's seed depends on (seed, run) only, and the aggregate counts every run.
    let agg = batch::aggregate(&rows);
    assert_eq!(
        agg.iter().map(|a| a.get("runs").unwrap()).sum::<f64>(),
        24.0
    );
    assert!(rows.iter().all(|r| r.seed == batch::run_seed(5, r.run)));
}

fn servo(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_servo"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr),
    )
}

#[test]
fn check_exits_0_1_2_for_holds_regressed_malformed() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("b");
    let scene = common::shipped("paper-fig4.toml");
    batch::run_batch(&scene, &options(dir.clone(), (1, 1), 2), None).unwrap();
    let d = dir.to_str().unwrap();
    let write = |name: &str, text: &str| {
        let p = tmp.path().join(name);
        std::fs::write(&p, text).unwrap();
        p.to_str().unwrap().to_string()
    };
    let good = write("good.toml", "[proposed]\nconvergence_rate = \">= 0.5\"\nruns = \"== 12\"\n[pbvs]\nmedian_steps = \"> 10\"\n");
    let (code, out) = servo(&["check", d, "--baseline", &good]);
    assert_eq!(code, 0, "{out}");
    let bad = write("bad.toml", "[proposed]\nconvergence_rate = \">= 1.5\"\n");
    let (code, out) = servo(&["check", d, "--baseline", &bad]);
    assert_eq!(code, 1, "{out}");
    assert!(
        out.contains("proposed | convergence_rate | >= 1.5 |"),
        "{out}"
    );
    for (name, text, says) in [
        ("law.toml", "[magic]\nruns = \">= 1\"\n", "unknown law"),
        (
            "metric.toml",
            "[proposed]\nspeed = \">= 1\"\n",
            "unknown metric",
        ),
        (
            "op.toml",
            "[proposed]\nruns = \"about 12\"\n",
            "expected a comparison",
        ),
        ("type.toml", "[proposed]\nruns = 12\n", "must be a string"),
        // A truncated baseline fails instead of passing with 0 bounds.
        ("empty.toml", "", "no bounds"),
        ("comment.toml", "# nothing\n", "no bounds"),
        ("bare.toml", "[proposed]\n", "[proposed] has no bounds"),
    ] {
        let p = write(name, text);
        let (code, out) = servo(&["check", d, "--baseline", &p]);
        assert_eq!(code, 2, "{name}: {out}");
        assert!(out.contains(says), "{name}: {out}");
    }
    // An incomplete batch (interrupted: batch.json says so) fails, unless allowed, with a word.
    let state = std::fs::read_to_string(dir.join("batch.json")).unwrap();
    std::fs::write(
        dir.join("batch.json"),
        state.replace("\"complete\": true", "\"complete\": false"),
    )
    .unwrap();
    let (code, out) = servo(&["check", d, "--baseline", &good]);
    assert_eq!(code, 2, "{out}");
    assert!(
        out.contains("incomplete batch") && out.contains("--allow-incomplete"),
        "{out}"
    );
    let (code, out) = servo(&["check", d, "--baseline", &good, "--allow-incomplete"]);
    assert_eq!(code, 0, "{out}");
    assert!(
        out.contains("warning:") && out.contains("incomplete batch"),
        "{out}"
    );
    std::fs::write(dir.join("batch.json"), state).unwrap();
    // A single run's folder can be checked too.
    let run = tmp.path().join("run");
    let (code, out) = servo(&[
        "run",
        "configs/planar.toml",
        "--law",
        "proposed",
        "--out",
        run.to_str().unwrap(),
        "--quiet",
    ]);
    assert_eq!(code, 0, "{out}");
    let one = write("one.toml", "[proposed]\nconvergence_rate = \"== 1\"\n");
    let (code, out) = servo(&["check", run.to_str().unwrap(), "--baseline", &one]);
    assert_eq!(code, 0, "{out}");
}

/// Every row of `runs.csv` keeps its run's own reason (a panicked run's is its message: the
/// unit tests of `batch` catch one).
#[test]
fn every_row_of_runs_csv_has_its_runs_reason() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = common::shipped("paper-fig4.toml");
    let mut opts = options(tmp.path().join("b"), (1, 1), 2);
    opts.runs = 4;
    let done = batch::run_batch(&scene, &opts, None).unwrap();
    assert!(done.state.complete);
    assert_eq!(done.state.done, 8);
    let rows = servo::batch::read_runs(&tmp.path().join("b/runs.csv")).unwrap();
    assert_eq!(rows.len(), 8);
    for r in &rows {
        // The reason of the run itself, run again on its own.
        let s = batch::run_scene(&scene, opts.seed, r.run).unwrap();
        let law: servo::control::LawKind = r.law.name().parse().unwrap();
        let mut c = servo::control::make_controller(law, &s.setup());
        let out = servo::sim::run(&s, c.as_mut(), &mut servo::sim::NoRecorder, None).unwrap();
        assert_eq!(r.reason, out.reason, "run {} {}", r.run, r.law);
        assert!(!r.reason.is_empty(), "run {} {}: no reason", r.run, r.law);
    }
    assert!(
        rows.iter().any(|r| r.reason.contains("stop thresholds")),
        "{rows:?}"
    );
}

/// Whether some 4 of the pixel pairs are in general position in both images: every triangle
/// of the 4 at least 1 px^2 (no three on a line), so that they determine a homography.
fn general_position(pairs: &[(Pixel, Pixel)]) -> bool {
    let area = |a: &Pixel, b: &Pixel, c: &Pixel| 0.5 * (*b - *a).perp(&(*c - *a)).abs();
    let n = pairs.len();
    let triangle = |i: usize, j: usize, k: usize| {
        area(&pairs[i].0, &pairs[j].0, &pairs[k].0) >= 1.0
            && area(&pairs[i].1, &pairs[j].1, &pairs[k].1) >= 1.0
    };
    (0..n).any(|a| {
        (a + 1..n).any(|b| {
            (b + 1..n).any(|c| {
                triangle(a, b, c)
                    && (c + 1..n)
                        .any(|d| triangle(a, b, d) && triangle(a, c, d) && triangle(b, c, d))
            })
        })
    })
}

/// Every drawn start has a plane in view: 4 of its features seen from the start and in the
/// goal image, no three on a line. Runs 30 and 31 of the CI batch (`paper-fig4`, seed 2026)
/// drew starts that saw only rows of grids (and one feature off a row) before the draw asked
/// for a homography of the plane: no law had anything to start from, and they ended `lost` at
/// the first step.
#[test]
fn every_drawn_start_has_a_plane_in_general_position() {
    let scene = common::shipped("paper-fig4.toml");
    let world = scene.world();
    let goal_view = world.viewpoint(scene.world_from_goal());
    for i in 0..64 {
        let start = batch::draw_start(&scene, scene.batch(), batch::run_seed(2026, i))
            .unwrap_or_else(|| panic!("run {i}: no start"));
        let view = world.viewpoint(&start);
        let in_view = scene.planes().iter().any(|p| {
            let pairs: Vec<_> = p
                .features
                .clone()
                .filter_map(|f| {
                    Some((
                        world.observe_from(&view, f)?,
                        world.observe_from(&goal_view, f)?,
                    ))
                })
                .collect();
            general_position(&pairs)
        });
        assert!(in_view, "run {i}: no plane in view from {start:?}");
    }
}

/// Arguments that would make a batch of nothing, or count a law twice, are refused before any
/// run, with exit code 2 and what to do; `servo run` refuses a law named twice the same way,
/// and `servo bench` a benchmark of no step.
#[test]
fn empty_batches_zero_jobs_laws_named_twice_and_empty_benchmarks_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("b");
    let o = out.to_str().unwrap();
    let scene = "configs/four-planes.toml";
    for (args, says) in [
        (
            vec!["batch", scene, "--runs", "0", "--out", o],
            "invalid value '0' for '--runs <RUNS>': a batch needs at least one run",
        ),
        (
            vec!["batch", scene, "--runs", "2", "--jobs", "0", "--out", o],
            "invalid value '0' for '--jobs <JOBS>': expected at least 1",
        ),
        (
            vec![
                "batch",
                scene,
                "--runs",
                "2",
                "--law",
                "pbvs,2.5d,pbvs",
                "--out",
                o,
            ],
            "pbvs is listed twice",
        ),
        (
            vec!["run", scene, "--law", "proposed,proposed", "--out", o],
            "proposed is listed twice",
        ),
        (
            vec!["bench", scene, "--steps", "0"],
            "invalid value '0' for '--steps <STEPS>'",
        ),
        (
            vec!["bench", scene, "--steps", "100000000"],
            "expected 1 to 1000000 steps",
        ),
    ] {
        let (code, text) = servo(&args);
        assert_eq!(code, 2, "{args:?}: {text}");
        assert!(text.contains(says), "{args:?}: {text}");
        assert!(!out.exists(), "{args:?} wrote {}", out.display());
    }
}

/// `servo run --batch-run S:I` replays run `I` of the batch seeded `S`: every log byte for byte
/// as the batch's own full logs of that run, not another run's; a malformed `SEED:RUN` is
/// refused before anything is written.
#[test]
fn servo_run_replays_one_run_of_a_batch() {
    let tmp = tempfile::tempdir().unwrap();
    let (batch_dir, replay) = (tmp.path().join("b"), tmp.path().join("r"));
    let (b, r) = (batch_dir.to_str().unwrap(), replay.to_str().unwrap());
    let scene = "configs/four-planes.toml";
    let (code, text) = servo(&[
        "batch", scene, "--runs", "3", "--seed", "11", "--law", "2.5d", "--logs", "full", "--out",
        b, "-q",
    ]);
    assert_eq!(code, 0, "{text}");
    let (code, text) = servo(&[
        "run",
        scene,
        "--law",
        "2.5d",
        "--batch-run",
        "11:2",
        "--out",
        r,
        "-q",
    ]);
    assert_eq!(code, 0, "{text}");
    let logged = |run: &str, file: &str| {
        std::fs::read(batch_dir.join("runs").join(run).join("2.5d").join(file)).unwrap()
    };
    for file in [
        "steps.csv",
        "features.csv",
        "weights.csv",
        "summary.json",
        "scene.toml",
        "run.mcap",
    ] {
        let replayed = std::fs::read(replay.join(file)).unwrap();
        assert!(logged("000002", file) == replayed, "{file} differs");
    }
    assert!(logged("000001", "steps.csv") != std::fs::read(replay.join("steps.csv")).unwrap());
    let refused = tmp.path().join("refused");
    for bad in ["11", "11:x", "-1:2", "11:2:3", ":2"] {
        let arg = format!("--batch-run={bad}");
        let (code, text) = servo(&["run", scene, &arg, "--out", refused.to_str().unwrap()]);
        assert_eq!(code, 2, "{bad}: {text}");
        assert!(text.contains("expected SEED:RUN"), "{bad}: {text}");
        assert!(!refused.exists(), "{bad} wrote {}", refused.display());
    }
}

/// A run whose start cannot be drawn (`invalid_start` in `runs.csv`: every plane must be in
/// view, and the starts, within 0.5 deg of a camera turned away from plane B, never see it)
/// cannot be replayed either: `servo run --batch-run` says so and writes nothing.
#[test]
fn a_batch_run_without_a_start_is_not_replayed() {
    let text = common::scene_text(
        "position = [0.0, 0.0, 0.0]\ntheta_u_deg = [0.0, -20.0, 0.0]",
        "[batch]\naround = \"start\"\nposition_box = [0.01, 0.01, 0.01]\nmax_rotation_deg = 0.5\nall_planes_visible = true\n",
    );
    let tmp = tempfile::tempdir().unwrap();
    let scene = tmp.path().join("scene.toml");
    std::fs::write(&scene, text).unwrap();
    let (b, r) = (tmp.path().join("b"), tmp.path().join("r"));
    let s = scene.to_str().unwrap();
    let (code, text) = servo(&[
        "batch",
        s,
        "--runs",
        "2",
        "--seed",
        "3",
        "--out",
        b.to_str().unwrap(),
        "-q",
    ]);
    assert_eq!(code, 0, "{text}");
    let rows = std::fs::read_to_string(b.join("runs.csv")).unwrap();
    assert_eq!(rows.matches(",invalid_start,").count(), 2, "{rows}");
    let (code, text) = servo(&["run", s, "--batch-run", "3:1", "--out", r.to_str().unwrap()]);
    assert_eq!(code, 2, "{text}");
    assert!(text.contains("invalid_start"), "{text}");
    assert!(!r.exists(), "wrote {}", r.display());
}

/// Sizes that once hung or exhausted memory: the last of 2^64 - 1 shards of 2^64 - 1 runs is
/// one run (the shard's runs are stepped through, not filtered from all); a billion runs in one
/// process is refused (exit 2) with the way out; 100,000 jobs are clamped to a sane pool.
#[test]
fn huge_batch_options_are_bounded() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("b");
    let o = out.to_str().unwrap();
    let max = u64::MAX.to_string();
    let shard = format!("{max}/{max}");
    let (code, err) = servo(&[
        "batch",
        "configs/planar.toml",
        "--runs",
        &max,
        "--shard",
        &shard,
        "--seed",
        "1",
        "--out",
        o,
        "--quiet",
    ]);
    assert_eq!(code, 0, "{err}");
    let rows = batch::read_runs(&out.join("runs.csv")).unwrap();
    assert_eq!(rows.len(), 1);
    assert_eq!(rows[0].run, u64::MAX - 1);
    let (code, err) = servo(&[
        "batch",
        "configs/planar.toml",
        "--runs",
        "1000000000",
        "--seed",
        "1",
        "--out",
        &format!("{o}2"),
        "--quiet",
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("cut the batch into more shards"), "{err}");
    let (code, err) = servo(&[
        "batch",
        "configs/planar.toml",
        "--runs",
        "4",
        "--jobs",
        "100000",
        "--seed",
        "1",
        "--out",
        &format!("{o}3"),
        "--quiet",
    ]);
    assert_eq!(code, 0, "{err}");
}

/// Issue 22.1: every batch records what produced it (the scene's name and SHA-256, the build),
/// and `merge` refuses with exit 2 and a message naming the mismatch: shards of different
/// scenes (same name, other content), seeds, laws or run counts, an incomplete shard, a
/// missing shard (unless `--partial`, which the merged batch.json then says); `--resume`
/// refuses an edited scene.
#[test]
fn merge_and_resume_refuse_what_is_not_one_batch() {
    let tmp = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("configs/planar.toml")).unwrap();
    let scene = tmp.path().join("scene.toml");
    std::fs::write(&scene, &text).unwrap();
    let edited = tmp.path().join("edited.toml");
    std::fs::write(
        &edited,
        text.replace("law = \"proposed\"", "law = \"proposed\"\ngain = 0.4"),
    )
    .unwrap();
    assert!(std::fs::read(&scene).unwrap() != std::fs::read(&edited).unwrap());
    let p = |name: &str| tmp.path().join(name).to_string_lossy().into_owned();
    let shard = |file: &Path, out: &str, seed: &str, k: &str, laws: &str| {
        let (code, err) = servo(&[
            "batch",
            file.to_str().unwrap(),
            "--runs",
            "4",
            "--seed",
            seed,
            "--shard",
            k,
            "--law",
            laws,
            "--out",
            &p(out),
            "--quiet",
        ]);
        assert_eq!(code, 0, "{err}");
    };
    shard(&scene, "s1", "1", "1/2", "proposed");
    shard(&scene, "s2", "1", "2/2", "proposed");
    shard(&edited, "e2", "1", "2/2", "proposed");
    shard(&scene, "seed2", "2", "2/2", "proposed");
    shard(&scene, "law2", "1", "2/2", "pbvs");
    let sha = |dir: &str| {
        let j: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(tmp.path().join(dir).join("batch.json")).unwrap(),
        )
        .unwrap();
        j["scene_sha256"].as_str().unwrap().to_string()
    };
    // The recorded hash is the SHA-256 of the file's bytes (against coreutils' sha256sum).
    let out = Command::new("sha256sum")
        .arg(&scene)
        .output()
        .expect("sha256sum runs");
    let expected = String::from_utf8(out.stdout).unwrap();
    assert_eq!(sha("s1"), expected.split_whitespace().next().unwrap());
    assert_ne!(sha("s1"), sha("e2"));
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(tmp.path().join("s1/batch.json")).unwrap())
            .unwrap();
    for key in [
        "scene",
        "servo_version",
        "git_commit",
        "seed",
        "laws",
        "runs",
        "shard",
        "complete",
    ] {
        assert!(!j[key].is_null(), "batch.json has no {key}");
    }
    assert!(
        std::fs::read(tmp.path().join("s1/scene.toml")).unwrap() == text.as_bytes(),
        "the batch folder keeps the scene as read"
    );
    let merge = |dirs: &[&str], out: &str, extra: &[&str]| {
        let mut args = vec!["merge".to_string()];
        args.extend(dirs.iter().map(|d| p(d)));
        args.extend(["--out".to_string(), p(out)]);
        args.extend(extra.iter().map(|s| s.to_string()));
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        servo(&args)
    };
    for (dirs, why) in [
        (&["s1", "e2"][..], "scene_sha256"),
        (&["s1", "seed2"][..], "seed"),
        (&["s1", "law2"][..], "laws"),
        (&["s1"][..], "missing"),
        (&["s1", "s1"][..], "twice"),
    ] {
        let (code, err) = merge(dirs, "m", &[]);
        assert_eq!(code, 2, "{dirs:?}: {err}");
        assert!(err.contains(why), "{dirs:?}: {err}");
        assert!(!tmp.path().join("m").exists(), "{dirs:?} left an output");
    }
    // An incomplete shard (as an interrupt leaves it) is refused.
    let state = tmp.path().join("s2/batch.json");
    let complete = std::fs::read_to_string(&state).unwrap();
    std::fs::write(
        &state,
        complete.replace("\"complete\": true", "\"complete\": false"),
    )
    .unwrap();
    let (code, err) = merge(&["s1", "s2"], "m", &[]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("incomplete"), "{err}");
    std::fs::write(&state, &complete).unwrap();
    // --partial merges what is there and says so.
    let (code, err) = merge(&["s1"], "part", &["--partial"]);
    assert_eq!(code, 0, "{err}");
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(tmp.path().join("part/batch.json")).unwrap())
            .unwrap();
    assert_eq!(j["partial"], true);
    assert_eq!(j["complete"], false);
    assert_eq!(j["shard"], "1/2");
    // Audit item 19: `check` calls it a partial merge, not "incomplete: 2 of 2 runs".
    let baseline = tmp.path().join("baseline.toml");
    std::fs::write(&baseline, "[proposed]\nruns = \">= 1\"\n").unwrap();
    let (code, out) = servo(&[
        "check",
        &p("part"),
        "--baseline",
        baseline.to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{out}");
    assert!(out.contains("is a partial merge: shards 1/2 only"), "{out}");
    let (code, err) = merge(&["s1", "s2"], "whole", &[]);
    assert_eq!(code, 0, "{err}");
    // --resume into a batch of the scene file after it was edited is refused.
    std::fs::write(
        &state,
        complete.replace("\"complete\": true", "\"complete\": false"),
    )
    .unwrap();
    let (code, err) = servo(&[
        "batch",
        edited.to_str().unwrap(),
        "--runs",
        "4",
        "--seed",
        "1",
        "--shard",
        "2/2",
        "--law",
        "proposed",
        "--out",
        &p("s2"),
        "--quiet",
        "--resume",
    ]);
    assert_eq!(code, 2, "a refused resume is exit 2: {err}");
    assert!(err.contains("scene_sha256"), "{err}");
}

/// The help of `run` and `batch` names every law, and that of `check` every metric a baseline
/// can bound (the lists are written out in the help: this keeps them complete).
#[test]
fn the_help_names_every_law_and_every_metric() {
    let words = |args: &[&str]| -> std::collections::BTreeSet<String> {
        servo(args)
            .1
            .split(|c: char| c.is_whitespace() || ",:;()".contains(c))
            .map(|w| w.trim_end_matches('.').to_string())
            .collect()
    };
    for command in ["run", "batch"] {
        let help = words(&[command, "--help"]);
        for law in servo::control::LawKind::ALL {
            assert!(
                help.contains(law.name()),
                "`servo {command} --help` does not name {}",
                law.name()
            );
        }
    }
    let help = words(&["check", "--help"]);
    for metric in &batch::aggregate_header()[1..] {
        assert!(
            help.contains(*metric),
            "`servo check --help` does not name {metric}"
        );
    }
    let (_, merge) = servo(&["merge", "--help"]);
    assert!(
        merge.contains("--force      Replace") && merge.contains("--quiet"),
        "{merge}"
    );
}

/// `runs.csv` is read back into typed rows: a law or status servo does not know, or a cell
/// that is not a number, is an error naming the file, the row and the column.
#[test]
fn a_runs_csv_with_an_unknown_law_status_or_number_is_refused_with_its_place() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = common::shipped("paper-fig4.toml");
    let mut opts = options(tmp.path().join("b"), (1, 1), 2);
    opts.runs = 2;
    batch::run_batch(&scene, &opts, None).unwrap();
    let path = tmp.path().join("b/runs.csv");
    let text = std::fs::read_to_string(&path).unwrap();
    let rows = servo::batch::read_runs(&path).unwrap();
    assert_eq!(rows.len(), 4);
    assert!(rows.iter().all(|r| r.status.converged()), "{rows:?}");
    let second = text.lines().nth(1).unwrap();
    let cells: Vec<&str> = second.split(',').collect();
    for (column, at, value) in [
        ("law", 1, "pbvs2"),
        ("status", 10, "done"),
        ("steps", 11, "x"),
    ] {
        let mut bad = cells.clone();
        bad[at] = value;
        let broken = text.replacen(second, &bad.join(","), 1);
        let file = tmp.path().join(format!("{column}.csv"));
        std::fs::write(&file, broken).unwrap();
        let err = servo::batch::read_runs(&file).unwrap_err().to_string();
        assert!(
            err.contains(&format!("{column}.csv")) && err.contains("row 2") && err.contains(column),
            "{column}: {err}"
        );
    }
}

/// A law made outside the crate (a Python law) runs in a batch beside built-in ones: the
/// built-in law's rows are those of a batch without it, the outside law's (here the oracle made
/// by a factory) are the oracle's but for their name; its name is read back because the
/// batch's `batch.json` lists it, and a `runs.csv` without one refuses it.
#[test]
fn a_law_made_outside_the_crate_runs_in_a_batch_beside_built_in_ones() {
    use servo::batch::{BatchLaw, LawName};
    use servo::control::{make_controller, LawKind};
    let tmp = tempfile::tempdir().unwrap();
    let scene = common::shipped("paper-fig4.toml");
    let outside = BatchLaw::External {
        name: "outside-oracle".into(),
        make: std::sync::Arc::new(|setup| make_controller(LawKind::PbvsOracle, setup)),
    };
    let mut mixed = common::batch_options(tmp.path().join("mixed"));
    mixed.runs = 4;
    mixed.laws = vec![LawKind::Proposed.into(), outside];
    let mut alone = common::batch_options(tmp.path().join("alone"));
    alone.runs = 4;
    alone.laws = vec![LawKind::Proposed.into(), LawKind::PbvsOracle.into()];
    batch::run_batch(&scene, &mixed, None).unwrap();
    batch::run_batch(&scene, &alone, None).unwrap();
    let read = |d: &str| batch::read_runs(&tmp.path().join(d).join("runs.csv")).unwrap();
    let (mixed_rows, alone_rows) = (read("mixed"), read("alone"));
    assert_eq!(mixed_rows.len(), 8);
    for (m, a) in mixed_rows.iter().zip(&alone_rows) {
        match &m.law {
            LawName::BuiltIn(k) => assert_eq!((m, *k), (a, LawKind::Proposed)),
            LawName::External(name) => {
                assert_eq!(
                    (name.as_str(), &a.law),
                    ("outside-oracle", &LawKind::PbvsOracle.into())
                );
                let renamed = servo::batch::RunRow {
                    law: a.law.clone(),
                    ..m.clone()
                };
                assert_eq!(&renamed, a);
            }
        }
    }
    let bare = tmp.path().join("bare");
    std::fs::create_dir(&bare).unwrap();
    std::fs::copy(tmp.path().join("mixed/runs.csv"), bare.join("runs.csv")).unwrap();
    let err = batch::read_runs(&bare.join("runs.csv"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("unknown law \"outside-oracle\""), "{err}");
}

/// A batch folder another servo holds (the kernel's lock on its `batch.lock`) is refused, with
/// exit 2 and the holder named by its pid and host, whether resumed or replaced; the folder is
/// left as it was. Issue 34.7: a lock file naming a live but unrelated process, and no lock
/// held on it (a stale pid reused), is taken over.
#[test]
fn a_batch_folder_another_servo_holds_is_refused_with_exit_2() {
    let tmp = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let scene = root.join("configs/planar.toml");
    let out = tmp.path().join("b");
    let args = |extra: &str| {
        let mut a = vec![
            "batch".to_string(),
            scene.to_string_lossy().into_owned(),
            "--runs".into(),
            "2".into(),
            "--out".into(),
            out.to_string_lossy().into_owned(),
            "--quiet".into(),
        ];
        a.push(extra.into());
        a
    };
    let run = |a: &[String]| servo(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(run(&args("--force")).0, 0);
    let before = std::fs::read(out.join("runs.csv")).unwrap();
    // A stale lock: the text names this live test process, but no lock is held on the file.
    std::fs::write(
        out.join("batch.lock"),
        format!("{} elsewhere\n", std::process::id()),
    )
    .unwrap();
    let (code, err) = run(&args("--resume"));
    assert_eq!(code, 0, "a stale lock was not taken over: {err}");
    assert!(!out.join("batch.lock").exists());
    // A held lock: this process holds the kernel's lock on the file, as a running servo does.
    let held = std::fs::File::create(out.join("batch.lock")).unwrap();
    held.lock().unwrap();
    std::fs::write(
        out.join("batch.lock"),
        format!("{} node7\n", std::process::id()),
    )
    .unwrap();
    for extra in ["--resume", "--force"] {
        let (code, err) = run(&args(extra));
        assert_eq!(code, 2, "{extra}: {err}");
        assert!(
            err.contains(&format!(
                "another servo (pid {} on node7)",
                std::process::id()
            )),
            "{extra}: {err}"
        );
        assert!(
            err.contains("remove") && err.contains("by hand"),
            "{extra}: {err}"
        );
        assert_eq!(
            std::fs::read(out.join("runs.csv")).unwrap(),
            before,
            "{extra}"
        );
    }
}

/// `[batch.vary]`: every run draws its values from its own seed, uniform in the ranges; they
/// are columns of `runs.csv` (the metrics before, the reason after), the same whole or
/// sharded, and the run's scene is the scene with them (its summary's image noise follows
/// `pixel_sigma`); `servo run --batch-run` replays a run with its values. The start poses are
/// those of the batch without `[batch.vary]`.
#[test]
fn a_varied_batch_draws_each_runs_values_from_its_seed() {
    let base = common::shipped("paper-fig4.toml");
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/paper-fig4.toml"),
    )
    .unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("varied.toml");
    std::fs::write(
        &file,
        text + "\n[batch.vary]\nfx_error = [-0.3, 0.3]\npixel_sigma = [0.0, 2.0]\n",
    )
    .unwrap();
    let scene = servo::scene::Scene::load(&file).unwrap();
    let whole = tmp.path().join("whole");
    batch::run_batch(&scene, &options(whole.clone(), (1, 1), 2), None).unwrap();
    let rows = batch::read_runs(&whole.join("runs.csv")).unwrap();
    batch::run_batch(&base, &options(tmp.path().join("plain"), (1, 1), 2), None).unwrap();
    let plain = batch::read_runs(&tmp.path().join("plain/runs.csv")).unwrap();
    let csv = std::fs::read_to_string(whole.join("runs.csv")).unwrap();
    let header = csv.lines().next().unwrap();
    assert!(
        header.ends_with(",max_twist_jump_w,fx_error,pixel_sigma,reason"),
        "{header}"
    );
    let mut values = Vec::new();
    for (r, p) in rows.iter().zip(&plain) {
        assert_eq!(
            (r.run, r.law.name(), r.start),
            (p.run, p.law.name(), p.start)
        );
        let v: Vec<(&str, f64)> = r.varied.clone();
        assert_eq!(
            v.iter().map(|x| x.0).collect::<Vec<_>>(),
            ["fx_error", "pixel_sigma"]
        );
        assert!(
            (-0.3..=0.3).contains(&v[0].1) && (0.0..=2.0).contains(&v[1].1),
            "{v:?}"
        );
        // The run's scene is the varied one: its believed camera and its noise.
        let s = batch::run_scene(&scene, common::batch_options(whole.clone()).seed, r.run).unwrap();
        let fx = s.true_camera().fx * (1.0 + v[0].1);
        assert!((s.believed_camera().fx - fx).abs() < 1e-9);
        assert_eq!(s.noise().pixel_sigma, v[1].1);
        values.push(v[1].1);
    }
    values.dedup();
    assert!(
        values.len() > 4,
        "the values do not change from run to run: {values:?}"
    );
    // Read back, and sharded, the same tables.
    assert_eq!(batch::read_runs(&whole.join("runs.csv")).unwrap(), rows);
    let shards: Vec<PathBuf> = (1..=2).map(|k| tmp.path().join(format!("s{k}"))).collect();
    for (k, dir) in shards.iter().enumerate() {
        batch::run_batch(&scene, &options(dir.clone(), (k as u64 + 1, 2), 1), None).unwrap();
    }
    let merged = tmp.path().join("merged");
    batch::merge(&shards, &merged, false, false).unwrap();
    assert_eq!(tables(&whole), tables(&merged));
}

#[test]
fn a_broken_vary_table_gives_its_located_error() {
    let base = common::scene_text("position = [0.1, 0.0, -0.3]", "");
    for (table, want) in [
        (
            "fx_err = [0.0, 1.0]",
            "batch.vary: \"fx_err\" is not a parameter a batch varies; one of: fx_error,",
        ),
        (
            "fx_error = [0.3, -0.3]",
            "batch.vary.fx_error: expected [lo, hi], finite, lo <= hi, got [0.3, -0.3]",
        ),
        (
            "fx_error = [-1.0, 0.3]",
            "batch.vary.fx_error: the range [-1, 0.3] must be above -1",
        ),
        (
            "outlier_rate = [0.0, 1.5]",
            "batch.vary.outlier_rate: the range [0, 1.5] must be in [0, 1]",
        ),
        (
            "gain = [0.0, 1.0]",
            "batch.vary.gain: the range [0, 1] must be positive",
        ),
    ] {
        let text = format!("{base}\n[batch.vary]\n{table}\n");
        let err = common::refusal(&text);
        assert!(err.contains(want), "{table}: {err}");
    }
    let text = format!("{base}\n[calibration]\nfx = 700.0\n[batch.vary]\nfx_error = [0.0, 0.1]\n");
    let err = common::refusal(&text);
    assert!(
        err.contains("[calibration] sets fx: vary fx_error with fx unset"),
        "{err}"
    );
}

/// Copies the files of `from` (a shard without per-run logs) into the new folder `to`.
fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        if e.file_type().unwrap().is_file() {
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }
}

/// Audit item 6: `batch.json` records the per-run logs (`--logs`, and for full logs
/// `--mcap-compression`, `--image-every`, `--log-every`); a resume asking for other logs, or a
/// merge of shards with other logs, is refused before any work (exit 2), so a batch never ends
/// complete with runs logged two ways. Without per-run logs nothing is recorded.
#[test]
fn resume_and_merge_refuse_other_log_options() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/planar.toml");
    let s = scene.to_str().unwrap();
    let p = |name: &str| tmp.path().join(name).to_string_lossy().into_owned();
    let batch = |out: &str, shard: &str, extra: &[&str]| {
        let mut args = vec![
            "batch",
            s,
            "--runs",
            "4",
            "--shard",
            shard,
            "--out",
            &p(out),
            "--quiet",
        ]
        .into_iter()
        .map(String::from)
        .collect::<Vec<_>>();
        args.extend(extra.iter().map(|a| a.to_string()));
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        servo(&args)
    };
    let full = ["--logs", "full", "--image-every", "5"];
    let (code, err) = batch("b", "1/2", &full);
    assert_eq!(code, 0, "{err}");
    let state = tmp.path().join("b/batch.json");
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&state).unwrap()).unwrap();
    assert_eq!(j["logs"]["logs"], "full");
    assert_eq!(j["logs"]["image_every"], 5);
    assert_eq!(j["logs"]["mcap_compression"], "none");
    assert_eq!(j["logs"]["log_every"], 1);
    // Made resumable (as an interrupt leaves it), then resumed with other logs.
    let text = std::fs::read_to_string(&state).unwrap();
    std::fs::write(
        &state,
        text.replace("\"complete\": true", "\"complete\": false"),
    )
    .unwrap();
    let before = std::fs::read(tmp.path().join("b/runs.csv")).unwrap();
    for other in [
        &["--logs", "summary"][..],
        &["--logs", "none"][..],
        &["--logs", "full"][..],
        &[
            "--logs",
            "full",
            "--image-every",
            "5",
            "--mcap-compression",
            "zstd",
        ][..],
        &["--logs", "full", "--image-every", "5", "--log-every", "3"][..],
    ] {
        let mut args = other.to_vec();
        args.push("--resume");
        let (code, err) = batch("b", "1/2", &args);
        assert_eq!(code, 2, "{other:?}: {err}");
        assert!(err.contains("same log options"), "{other:?}: {err}");
        assert_eq!(
            std::fs::read(tmp.path().join("b/runs.csv")).unwrap(),
            before
        );
    }
    let mut same = full.to_vec();
    same.push("--resume");
    let (code, err) = batch("b", "1/2", &same);
    assert_eq!(code, 0, "{err}");
    // Shards of other logs do not merge.
    let (code, err) = batch("c", "2/2", &["--logs", "summary"]);
    assert_eq!(code, 0, "{err}");
    let (code, err) = servo(&["merge", &p("b"), &p("c"), "--out", &p("m")]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("log options differ"), "{err}");
    // Without per-run logs, batch.json is as it was: no record.
    let (code, err) = batch("plain", "1/1", &[]);
    assert_eq!(code, 0, "{err}");
    let plain = std::fs::read_to_string(tmp.path().join("plain/batch.json")).unwrap();
    assert!(!plain.contains("\"logs\""), "{plain}");
}

/// Audit item 4: `merge` and `check` accept only the tables a batch wrote: a shard whose
/// `runs.csv` lost a row or had a value edited (its SHA-256 is not `batch.json`'s
/// `runs_sha256`), whose `batch.json` claims rows it does not hold, or whose rows (digest
/// recomputed) are not the runs of its shard (a seed that is not the run's), is refused, and
/// nothing is written.
#[test]
fn merge_and_check_refuse_tables_that_lost_or_changed_rows() {
    let scene = common::shipped("planar.toml");
    let tmp = tempfile::tempdir().unwrap();
    let shards: Vec<PathBuf> = (1..=2)
        .map(|k| tmp.path().join(format!("shard{k}")))
        .collect();
    for (k, dir) in shards.iter().enumerate() {
        batch::run_batch(&scene, &options(dir.clone(), (k as u64 + 1, 2), 2), None).unwrap();
    }
    let baseline = tmp.path().join("baseline.toml");
    std::fs::write(&baseline, "[proposed]\nruns = \">= 1\"\n").unwrap();
    assert!(batch::check(&shards[0], &baseline, false).is_ok());
    let runs = shards[1].join("runs.csv");
    let state = shards[1].join("batch.json");
    let (runs_text, state_text) = (
        std::fs::read_to_string(&runs).unwrap(),
        std::fs::read_to_string(&state).unwrap(),
    );
    let sha = |text: &str| servo::log::scene_sha256(text.as_bytes());
    let with_digest = |table: &str| state_text.replace(&sha(&runs_text), &sha(table));
    let lines: Vec<&str> = runs_text.lines().collect();
    let truncated = lines[..lines.len() - 1].join("\n") + "\n";
    let edited = runs_text.replacen(",converged,", ",max_steps,", 1);
    // A row whose seed is not its run's, the digest recomputed to match.
    let mut cells: Vec<String> = lines[1].split(',').map(str::to_string).collect();
    cells[2] = "12345".into();
    let forged = [lines[0].to_string(), cells.join(",")]
        .into_iter()
        .chain(lines[2..].iter().map(|l| l.to_string()))
        .collect::<Vec<_>>()
        .join("\n")
        + "\n";
    for (case, table, json, says) in [
        (
            "truncated",
            truncated.clone(),
            state_text.clone(),
            "SHA-256 differs",
        ),
        ("edited", edited, state_text.clone(), "SHA-256 differs"),
        (
            "truncated, digest recomputed",
            truncated.clone(),
            with_digest(&truncated),
            "rows",
        ),
        (
            "forged seed",
            forged.clone(),
            with_digest(&forged),
            "not a run of this shard",
        ),
    ] {
        std::fs::write(&runs, &table).unwrap();
        std::fs::write(&state, &json).unwrap();
        let out = tmp.path().join("merged");
        match batch::merge(&shards, &out, false, false) {
            Err(batch::MergeError::Refused(why)) => assert!(why.contains(says), "{case}: {why}"),
            other => panic!("{case}: merged: {other:?}"),
        }
        assert!(!out.exists(), "{case}: wrote a merge");
        if case != "forged seed" {
            assert!(
                batch::check(&shards[1], &baseline, false).is_err(),
                "{case}: checked"
            );
        }
    }
    std::fs::write(&runs, &runs_text).unwrap();
    std::fs::write(&state, &state_text).unwrap();
    batch::merge(&shards, &tmp.path().join("merged"), false, false).unwrap();
}

/// Audit item 5: `merge` refuses a shard whose `scene.toml` was edited (gain 9.9: it no longer
/// hashes to its `batch.json`'s `scene_sha256`), and writes nothing.
#[test]
fn merge_refuses_a_shard_whose_scene_toml_was_edited() {
    let scene = common::shipped("planar.toml");
    let tmp = tempfile::tempdir().unwrap();
    let shards: Vec<PathBuf> = (1..=3)
        .map(|k| tmp.path().join(format!("shard{k}")))
        .collect();
    for (k, dir) in shards.iter().enumerate() {
        batch::run_batch(&scene, &options(dir.clone(), (k as u64 + 1, 3), 2), None).unwrap();
    }
    let edited = tmp.path().join("edited");
    copy_dir(&shards[1], &edited);
    let text = std::fs::read_to_string(edited.join("scene.toml")).unwrap();
    std::fs::write(
        edited.join("scene.toml"),
        text.replacen("[control]\n", "[control]\ngain = 9.9\n", 1),
    )
    .unwrap();
    let out = tmp.path().join("merged-edited");
    match batch::merge(
        &[shards[0].clone(), edited.clone(), shards[2].clone()],
        &out,
        false,
        false,
    ) {
        Err(batch::MergeError::Refused(why)) => {
            assert!(
                why.contains("scene.toml") && why.contains("edited"),
                "{why}"
            )
        }
        Err(other) => panic!("refused for another reason: {other:?}"),
        Ok(_) => panic!("an edited scene.toml merged"),
    }
    assert!(!out.exists());
    batch::merge(&shards, &tmp.path().join("merged"), false, false).unwrap();
}

/// `servo batch` holds no row a run (issue 34.10: 0.9 KB a row, 9 GB at the cap): the
/// largest resident memory of a batch of 160,000 runs is that of one of 20,000 (the rows
/// merged from the journal through a bounded window, the quantiles found over passes of
/// `runs.csv`): 1.6 MB apart on a quiet machine, within 32 MB whatever the load (holding its
/// rows, the larger took 130 MB more).
#[test]
fn a_batch_of_160000_runs_holds_the_memory_of_20000() {
    let tmp = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string("configs/paper-fig4.toml").unwrap();
    let scene = tmp.path().join("short.toml");
    // Two steps a run: the batch's own bookkeeping is what is measured.
    assert!(text.contains("max_steps = 2000"));
    std::fs::write(&scene, text.replace("max_steps = 2000", "max_steps = 2")).unwrap();
    // (Reaped by `wait4`, which also reports the child's largest resident size.)
    #[allow(clippy::zombie_processes)]
    let peak_kb = |runs: u64, out: &str| -> i64 {
        let child = Command::new(env!("CARGO_BIN_EXE_servo"))
            .args([
                "batch",
                scene.to_str().unwrap(),
                "--law",
                "proposed",
                "--logs",
                "none",
            ])
            .args([
                "--jobs",
                "2",
                "--quiet",
                "--runs",
                &runs.to_string(),
                "--out",
            ])
            .arg(tmp.path().join(out))
            .spawn()
            .unwrap();
        let (mut status, mut usage) = (0, unsafe { std::mem::zeroed::<libc::rusage>() });
        // SAFETY: waits for the child just spawned, into locals of the right types.
        let pid = unsafe { libc::wait4(child.id() as i32, &mut status, 0, &mut usage) };
        assert_eq!(pid, child.id() as i32);
        assert!(libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0);
        usage.ru_maxrss
    };
    let small = peak_kb(20_000, "small");
    let large = peak_kb(160_000, "large");
    assert!(
        large - small < 32_000,
        "160,000 runs peaked at {large} KB, 20,000 at {small} KB"
    );
    let rows = batch::read_runs(&tmp.path().join("large/runs.csv")).unwrap();
    assert_eq!(rows.len(), 160_000);
    assert!(rows.windows(2).all(|w| w[0].run < w[1].run));
}
