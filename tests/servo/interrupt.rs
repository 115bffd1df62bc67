//! Ctrl-C on real `servo` processes: the run or batch stops cleanly, its files are complete and
//! say so, and an interrupted batch resumes to the same results.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn servo() -> Command {
    Command::new(env!("CARGO_BIN_EXE_servo"))
}

/// A long noise-free run of the shipped multi-plane scene (it never reaches its stop).
fn long_scene(dir: &Path) -> std::path::PathBuf {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/paper-fig4.toml"),
    )
    .unwrap();
    let text = text
        .replace("max_steps = 2000", "max_steps = 100000000")
        .replace("translation = 0.02", "translation = 1e-12")
        .replace("rotation_deg = 1.0", "rotation_deg = 1e-12");
    let path = dir.join("long.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// Starts `servo run` on the long scene into `out` and waits until it is at work.
fn start_run(tmp: &Path, out: &Path) -> std::process::Child {
    let scene = long_scene(tmp);
    let child = servo()
        .args([
            "run",
            scene.to_str().unwrap(),
            "--law",
            "proposed",
            "--out",
            out.to_str().unwrap(),
            "--quiet",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let name = out.file_name().unwrap().to_string_lossy();
    wait_for(
        &tmp.join(format!(".{name}.partial-{}", child.id()))
            .join("steps.csv"),
    );
    child
}

fn sigint(pid: u32) {
    let ok = Command::new("kill")
        .args(["-INT", &pid.to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill -INT failed");
}

/// Waits until `path` exists (the child is at work), at most 60 s.
fn wait_for(path: &Path) {
    let t = Instant::now();
    while !path.exists() {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "{} never appeared",
            path.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn an_interrupted_run_writes_complete_logs_that_say_so() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    let mut child = start_run(tmp.path(), &out);
    std::thread::sleep(Duration::from_millis(300));
    sigint(child.id());
    let status = child.wait().unwrap();
    assert_eq!(
        status.code(),
        Some(130),
        "the first Ctrl-C ends the run, its logs closed, with the exit status of an interrupt"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["status"], "interrupted");
    let steps = summary["steps"].as_u64().unwrap();
    assert!(steps > 0);
    let rows = csv::Reader::from_path(out.join("steps.csv"))
        .unwrap()
        .records()
        .count() as u64;
    assert_eq!(rows, steps);
    let bytes = std::fs::read(out.join("run.mcap")).unwrap();
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("the MCAP file has its summary");
    assert!(!summary.chunk_indexes.is_empty());
    let partials: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .contains("partial")
        })
        .collect();
    assert!(partials.is_empty(), "no temporary folder is left");
}

#[test]
fn an_interrupted_batch_resumes_to_the_same_results() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/paper-fig4.toml");
    let scene = scene.to_str().unwrap();
    let args = |out: &Path| -> Vec<String> {
        [
            "batch",
            scene,
            "--runs",
            "300",
            "--seed",
            "9",
            "--law",
            "proposed",
            "--jobs",
            "2",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };
    let cut = tmp.path().join("cut");
    let mut child = servo()
        .args(args(&cut))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    sigint(child.id());
    let status = child.wait().unwrap();
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(cut.join("batch.json")).unwrap()).unwrap();
    if state["complete"] == false {
        assert_eq!(
            status.code(),
            Some(130),
            "an interrupted batch says so in its exit status"
        );
        assert!(state["done"].as_u64().unwrap() < 300);
        // Without --resume (or --force) the folder is not touched.
        assert!(!servo().args(args(&cut)).status().unwrap().success());
        let mut resume = args(&cut);
        resume.push("--resume".into());
        assert!(servo().args(&resume).status().unwrap().success());
    }
    let whole = tmp.path().join("whole");
    assert!(servo().args(args(&whole)).status().unwrap().success());
    for f in ["runs.csv", "aggregate.csv", "aggregate.md", "batch.json"] {
        assert_eq!(
            std::fs::read(cut.join(f)).unwrap(),
            std::fs::read(whole.join(f)).unwrap(),
            "{f} differs after resuming"
        );
    }
}

#[test]
fn a_second_ctrl_c_exits_at_once_and_leaves_nothing_that_looks_complete() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    let mut child = start_run(tmp.path(), &out);
    sigint(child.id());
    sigint(child.id());
    let status = child.wait().unwrap();
    // Exit 130 either way: the second signal came first (only the .partial folder remains,
    // nothing under the final name) or the run had already closed its files (a complete folder
    // that says `interrupted`).
    assert_eq!(status.code(), Some(130));
    if out.exists() {
        let s = std::fs::read_to_string(out.join("summary.json"))
            .expect("a folder with the final name is complete");
        assert!(s.contains("\"interrupted\""));
        assert!(out.join("run.mcap").exists() && out.join("steps.csv").exists());
    }
}

/// Issue 22.4: a batch killed by SIGTERM or SIGHUP (what Slurm sends at its time limit) stops
/// like at a first Ctrl-C, and one killed by SIGKILL keeps every run it had finished (its
/// journal); `--resume` then gives the tables of the uninterrupted batch, byte for byte, in
/// every `--logs` mode.
#[test]
fn a_killed_batch_resumes_to_the_same_tables_in_every_logs_mode() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/paper-fig4.toml");
    let scene = scene.to_str().unwrap().to_string();
    let args = |out: &Path, logs: &str, runs: &str| -> Vec<String> {
        [
            "batch",
            &scene,
            "--runs",
            runs,
            "--seed",
            "4",
            "--law",
            "proposed,pbvs",
            "--jobs",
            "2",
            "--quiet",
            "--logs",
            logs,
            "--out",
            out.to_str().unwrap(),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };
    let mut cut_short = 0;
    for (logs, runs, signal) in [
        ("none", "300", "KILL"),
        ("none", "300", "TERM"),
        ("summary", "300", "HUP"),
        ("summary", "300", "KILL"),
        ("full", "24", "KILL"),
        ("full", "24", "TERM"),
    ] {
        let cut = tmp.path().join(format!("cut-{logs}-{signal}"));
        let mut child = servo()
            .args(args(&cut, logs, runs))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        // Kill once a few runs are journaled.
        let journal = cut.join("runs.journal");
        let t = Instant::now();
        while std::fs::read_to_string(&journal).map_or(0, |j| j.lines().count()) < 6 {
            assert!(
                t.elapsed() < Duration::from_secs(120),
                "{logs}: no run journaled"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
        let ok = Command::new("kill")
            .args([format!("-{signal}"), child.id().to_string()])
            .status()
            .unwrap()
            .success();
        assert!(ok, "kill -{signal}");
        let status = child.wait().unwrap();
        let state: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(cut.join("batch.json")).unwrap())
                .unwrap();
        if state["complete"] == true {
            continue; // it finished before the signal landed
        }
        cut_short += 1;
        match signal {
            "KILL" => {
                assert_eq!(status.code(), None, "{logs}: killed");
                // Audit item 16: `check --allow-incomplete` checks the journaled runs, with
                // the warning; without it, the incomplete batch is refused.
                let journaled = std::fs::read_to_string(&journal).unwrap().lines().count();
                let baseline = tmp.path().join("baseline.toml");
                std::fs::write(&baseline, "[proposed]\nruns = \">= 1\"\n").unwrap();
                let check = |extra: &[&str]| {
                    let out = servo()
                        .arg("check")
                        .arg(&cut)
                        .arg("--baseline")
                        .arg(&baseline)
                        .args(extra)
                        .output()
                        .unwrap();
                    let text = String::from_utf8_lossy(&out.stdout).into_owned()
                        + &String::from_utf8_lossy(&out.stderr);
                    (out.status.code(), text)
                };
                let (code, text) = check(&["--allow-incomplete"]);
                assert_eq!(code, Some(0), "{logs}: {journaled} journaled: {text}");
                assert!(text.contains("incomplete"), "{logs}: {text}");
                let (code, text) = check(&[]);
                assert_eq!(code, Some(2), "{logs}: {text}");
            }
            _ => {
                assert_eq!(
                    status.code(),
                    Some(130),
                    "{logs} {signal}: like a first Ctrl-C"
                );
                assert!(
                    cut.join("runs.csv").exists(),
                    "{logs} {signal}: tables written"
                );
            }
        }
        let mut resume = args(&cut, logs, runs);
        resume.push("--resume".into());
        let out = servo().args(&resume).output().unwrap();
        assert!(
            out.status.success(),
            "{logs} {signal}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(
            !journal.exists(),
            "{logs} {signal}: the journal is gone once complete"
        );
        let whole = tmp.path().join(format!("whole-{logs}-{signal}"));
        assert!(servo()
            .args(args(&whole, logs, runs))
            .status()
            .unwrap()
            .success());
        for f in [
            "runs.csv",
            "aggregate.csv",
            "aggregate.md",
            "batch.json",
            "scene.toml",
        ] {
            assert!(
                std::fs::read(cut.join(f)).unwrap() == std::fs::read(whole.join(f)).unwrap(),
                "{logs} {signal}: {f} differs after resuming"
            );
        }
        if logs != "none" {
            let summary = "runs/000005/pbvs/summary.json";
            assert!(
                std::fs::read(cut.join(summary)).unwrap()
                    == std::fs::read(whole.join(summary)).unwrap(),
                "{logs} {signal}: {summary} differs"
            );
        }
    }
    assert!(
        cut_short >= 4,
        "only {cut_short} of 6 batches were cut short"
    );
}

/// Issue 22.4: two batches into one folder: while the first runs, a second (`--force` or
/// `--resume`) is refused, naming the first's pid; the first completes untouched.
#[test]
fn a_batch_folder_is_written_by_one_servo_at_a_time() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/paper-fig4.toml");
    let scene = scene.to_str().unwrap().to_string();
    let out = tmp.path().join("b");
    let args = |extra: &str| -> Vec<String> {
        let mut a: Vec<String> = [
            "batch",
            &scene,
            "--runs",
            "200",
            "--seed",
            "4",
            "--law",
            "proposed",
            "--jobs",
            "1",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        if !extra.is_empty() {
            a.push(extra.into());
        }
        a
    };
    let mut first = servo()
        .args(args(""))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_for(&out.join("batch.lock"));
    for extra in ["--force", "--resume"] {
        let second = servo().args(args(extra)).output().unwrap();
        let err = String::from_utf8_lossy(&second.stderr);
        assert!(!second.status.success(), "{extra}: {err}");
        assert!(err.contains(&first.id().to_string()), "{extra}: {err}");
    }
    assert!(first.wait().unwrap().success());
    assert!(!out.join("batch.lock").exists());
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("batch.json")).unwrap()).unwrap();
    assert_eq!(state["complete"], true);
    assert_eq!(state["done"], 200);
}

/// Issue 22.4: a batch whose own output fails (here a run's log folder blocked by a planted
/// file) stops with exit 1 and a message naming the path; it is not called complete, and once
/// the cause is removed `--resume` completes it to the tables of an uninterrupted batch.
#[test]
fn a_batch_whose_run_logs_cannot_be_written_fails_and_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/paper-fig4.toml");
    let scene = scene.to_str().unwrap().to_string();
    let args = |out: &Path, resume: bool| -> Vec<String> {
        let mut a: Vec<String> = [
            "batch",
            &scene,
            "--runs",
            "300",
            "--seed",
            "6",
            "--law",
            "proposed",
            "--jobs",
            "2",
            "--quiet",
            "--logs",
            "summary",
            "--out",
            out.to_str().unwrap(),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        if resume {
            a.push("--resume".into());
        }
        a
    };
    let cut = tmp.path().join("cut");
    let mut child = servo()
        .args(args(&cut, false))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_for(&cut.join("runs.journal"));
    sigint(child.id());
    child.wait().unwrap();
    let complete = |dir: &Path| {
        let state: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("batch.json")).unwrap())
                .unwrap();
        state["complete"] == true
    };
    if complete(&cut) {
        return; // finished before the interrupt: nothing left to fail
    }
    let blocker = cut.join("runs").join("000299").join("proposed");
    std::fs::create_dir_all(blocker.parent().unwrap()).unwrap();
    std::fs::write(&blocker, "not a folder").unwrap();
    let out = servo().args(args(&cut, true)).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("000299"), "{err}");
    assert!(!complete(&cut), "a failed batch is not complete");
    std::fs::remove_file(&blocker).unwrap();
    assert!(servo().args(args(&cut, true)).status().unwrap().success());
    let whole = tmp.path().join("whole");
    assert!(servo()
        .args(args(&whole, false))
        .status()
        .unwrap()
        .success());
    for f in ["runs.csv", "aggregate.csv", "batch.json"] {
        assert!(
            std::fs::read(cut.join(f)).unwrap() == std::fs::read(whole.join(f)).unwrap(),
            "{f} differs"
        );
    }
}

/// Issue 22.6: a `run` of several laws cut by one Ctrl-C ends its current law cleanly, runs no
/// other, says which were not run, and exits 130.
#[test]
fn an_interrupted_multi_law_run_says_which_laws_it_did_not_run() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = long_scene(tmp.path());
    let out = tmp.path().join("runs");
    let child = servo()
        .args([
            "run",
            scene.to_str().unwrap(),
            "--law",
            "proposed,pbvs,2.5d",
            "--out",
            out.to_str().unwrap(),
            "--quiet",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_for(
        &out.join(format!(".proposed.partial-{}", child.id()))
            .join("steps.csv"),
    );
    std::thread::sleep(Duration::from_millis(200));
    sigint(child.id());
    let output = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(130), "{err}");
    assert!(err.contains("not run: pbvs, 2.5d"), "{err}");
    let summary = std::fs::read_to_string(out.join("proposed/summary.json")).unwrap();
    assert!(summary.contains("\"interrupted\""));
    assert!(!out.join("pbvs").exists() && !out.join("2.5d").exists());
}

/// Issue 34.15: `servo bench --logs` stopped by Ctrl-C while it writes its timed logs exits
/// 130 and leaves nothing in the temporary folder (it left up to 830 MB of logs).
#[test]
fn an_interrupted_bench_removes_its_temporary_logs() {
    let tmp = tempfile::tempdir().unwrap();
    let scratch = tmp.path().join("tmp");
    std::fs::create_dir(&scratch).unwrap();
    let child = servo()
        .args(["bench", "--logs", "--steps", "50000"])
        .env("TMPDIR", &scratch)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t = Instant::now();
    while std::fs::read_dir(&scratch).unwrap().next().is_none() {
        assert!(
            t.elapsed() < Duration::from_secs(120),
            "the bench never wrote its logs"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    sigint(child.id());
    let out = child.wait_with_output().unwrap();
    assert_eq!(
        out.status.code(),
        Some(130),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let left: Vec<_> = std::fs::read_dir(&scratch)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}
