//! Output folders on real `servo` processes: `--force` replaces only what servo wrote, whole,
//! and nothing is ever written through a planted link.

use std::os::unix::fs::symlink;
use std::path::Path;
use std::process::Command;

/// Runs `servo ARGS` in `cwd`: (exit code, stderr).
fn servo(cwd: &Path, args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_servo"))
        .current_dir(cwd)
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn scene() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("configs/planar.toml")
        .to_string_lossy()
        .into_owned()
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// No temporary folder or file of servo's is left beside `dir`'s entries.
fn no_leftovers(dir: &Path) {
    for e in std::fs::read_dir(dir).unwrap() {
        let name = e.unwrap().file_name().to_string_lossy().into_owned();
        assert!(
            !name.contains(".partial") && !name.contains(".old-"),
            "left behind: {}",
            dir.join(name).display()
        );
    }
}

#[test]
fn force_refuses_a_folder_servo_did_not_write() {
    let tmp = tempfile::tempdir().unwrap();
    let project = tmp.path().join("project");
    std::fs::create_dir_all(project.join("src")).unwrap();
    std::fs::write(project.join("NOTES.md"), "mine").unwrap();
    std::fs::write(project.join("src/lib.rs"), "// mine").unwrap();
    let s = scene();
    // The folder itself, the same with a trailing `/.`, and run from inside it.
    for (cwd, out) in [
        (tmp.path(), "project"),
        (tmp.path(), "project/."),
        (project.as_path(), "."),
    ] {
        let (code, err) = servo(cwd, &["run", &s, "--out", out, "--force", "--quiet"]);
        assert_ne!(code, 0, "{out}: {err}");
        assert!(
            err.contains("servo wrote") || err.contains("names no folder"),
            "{out}: {err}"
        );
        assert_eq!(read(&project.join("NOTES.md")), "mine");
        assert_eq!(read(&project.join("src/lib.rs")), "// mine");
    }
    no_leftovers(tmp.path());
    // A run folder a user added a file to is no longer only servo's.
    let run = tmp.path().join("run");
    let out = run.to_str().unwrap();
    assert_eq!(
        servo(tmp.path(), &["run", &s, "--out", out, "--quiet"]).0,
        0
    );
    std::fs::write(run.join("notes.txt"), "mine").unwrap();
    let (code, err) = servo(tmp.path(), &["run", &s, "--out", out, "--force", "--quiet"]);
    assert_ne!(code, 0);
    assert!(err.contains("notes.txt"), "{err}");
    assert_eq!(read(&run.join("notes.txt")), "mine");
    // A file, and a link to a run folder, are not replaced either.
    std::fs::write(tmp.path().join("file"), "mine").unwrap();
    let (code, _) = servo(
        tmp.path(),
        &["run", &s, "--out", "file", "--force", "--quiet"],
    );
    assert_ne!(code, 0);
    assert_eq!(read(&tmp.path().join("file")), "mine");
    std::fs::remove_file(run.join("notes.txt")).unwrap();
    symlink(&run, tmp.path().join("link")).unwrap();
    let (code, err) = servo(
        tmp.path(),
        &["run", &s, "--out", "link", "--force", "--quiet"],
    );
    assert_ne!(code, 0);
    assert!(err.contains("symbolic link"), "{err}");
    assert!(run.join("summary.json").is_file());
}

#[test]
fn force_replaces_a_run_folder_whole() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let out = run.to_str().unwrap();
    let s = scene();
    assert_eq!(
        servo(tmp.path(), &["run", &s, "--out", out, "--quiet"]).0,
        0
    );
    let first = read(&run.join("steps.csv"));
    // Figures are servo's too: the folder stays replaceable after `servo plot`.
    if std::path::Path::new("/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf").is_file() {
        assert_eq!(servo(tmp.path(), &["plot", out]).0, 0);
    }
    // Without --force: refused, untouched.
    let (code, err) = servo(tmp.path(), &["run", &s, "--out", out, "--quiet"]);
    assert_ne!(code, 0);
    assert!(err.contains("already exists"), "{err}");
    // With --force, every file is the new run's (the same scene and seed: the same bytes).
    let (code, err) = servo(tmp.path(), &["run", &s, "--out", out, "--force", "--quiet"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(read(&run.join("steps.csv")), first);
    assert!(!run.join("weights.png").exists(), "old figures survived");
    no_leftovers(tmp.path());
}

#[test]
fn batch_force_replaces_the_whole_batch_and_refuses_other_folders() {
    let tmp = tempfile::tempdir().unwrap();
    let s = scene();
    let out = tmp.path().join("b");
    let o = out.to_str().unwrap();
    let batch = |seed: &str, runs: &str, extra: &[&str]| {
        let mut args = vec![
            "batch", &s, "--runs", runs, "--seed", seed, "--out", o, "--quiet", "--logs", "summary",
        ];
        args.extend_from_slice(extra);
        servo(tmp.path(), &args)
    };
    assert_eq!(batch("1", "3", &[]).0, 0);
    let (code, err) = batch("99", "2", &["--force"]);
    assert_eq!(code, 0, "{err}");
    // Only the new batch's runs: no run 2 left from the old one, every summary of seed 99.
    let mut runs: Vec<String> = std::fs::read_dir(out.join("runs"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    runs.sort();
    assert_eq!(runs, ["000000", "000001"]);
    let seeds = read(&out.join("runs.csv"));
    for r in 0..2u64 {
        let summary = read(&out.join(format!("runs/{r:06}/proposed/summary.json")));
        let seed = servo::batch::run_seed(99, r).to_string();
        assert!(summary.contains(&seed) && seeds.contains(&seed), "run {r}");
    }
    no_leftovers(tmp.path());
    // A folder holding a user's files (no runs.csv) is never written into.
    let user = tmp.path().join("user");
    std::fs::create_dir(&user).unwrap();
    std::fs::write(user.join("aggregate.md"), "mine").unwrap();
    for extra in [&[][..], &["--force"][..]] {
        let mut args = vec![
            "batch", &s, "--runs", "2", "--seed", "1", "--out", "user", "--quiet",
        ];
        args.extend_from_slice(extra);
        let (code, err) = servo(tmp.path(), &args);
        assert_ne!(code, 0, "{extra:?}");
        assert!(err.contains("user"), "{err}");
        assert_eq!(read(&user.join("aggregate.md")), "mine");
        assert_eq!(std::fs::read_dir(&user).unwrap().count(), 1);
    }
    // merge --force replaces only a batch folder too.
    let (code, _) = servo(tmp.path(), &["merge", o, "--out", "user", "--force"]);
    assert_ne!(code, 0);
    assert_eq!(read(&user.join("aggregate.md")), "mine");
    let (code, err) = servo(tmp.path(), &["merge", o, "--out", "merged"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(read(&tmp.path().join("merged/runs.csv")), seeds);
}

/// `servo batch` of 2 runs with `--logs summary` into `cwd/b`, with `extra` options.
fn summary_batch(cwd: &Path, extra: &[&str]) -> (i32, String) {
    let s = scene();
    let mut args = vec![
        "batch", &s, "--runs", "2", "--out", "b", "--quiet", "--logs", "summary",
    ];
    args.extend_from_slice(extra);
    servo(cwd, &args)
}

/// Audit item 1: `batch --force` refuses, before any work, a batch folder where a user put a
/// file or a folder inside `runs/NNNNNN/` or `runs/NNNNNN/LAW/`, and leaves every byte of it.
#[test]
fn batch_force_refuses_a_batch_holding_a_users_file_inside_its_runs() {
    let tmp = tempfile::tempdir().unwrap();
    let batch = |extra: &[&str]| summary_batch(tmp.path(), extra);
    assert_eq!(batch(&[]).0, 0);
    let runs = tmp.path().join("b/runs/000001");
    for (planted, is_dir) in [
        (runs.join("notes.txt"), false),
        (runs.join("proposed/analysis.ipynb"), false),
        (runs.join("proposed/plots"), true),
        (runs.join("mine"), true),
    ] {
        if is_dir {
            std::fs::create_dir(&planted).unwrap();
        } else {
            std::fs::write(&planted, "mine").unwrap();
        }
        let before = read(&tmp.path().join("b/runs.csv"));
        let (code, err) = batch(&["--force"]);
        assert_eq!(code, 2, "{}: {err}", planted.display());
        let name = planted.file_name().unwrap().to_string_lossy().into_owned();
        assert!(
            err.contains("not a batch folder servo wrote") && err.contains(&name),
            "{err}"
        );
        assert!(planted.exists(), "{} deleted", planted.display());
        assert_eq!(read(&tmp.path().join("b/runs.csv")), before);
        if is_dir {
            std::fs::remove_dir(&planted).unwrap();
        } else {
            std::fs::remove_file(&planted).unwrap();
        }
    }
    // Once servo's own again, --force replaces it.
    let (code, err) = batch(&["--force"]);
    assert_eq!(code, 0, "{err}");
}

/// Audit item 2: a folder is recognised as servo's batch or estimate folder by its files'
/// contents, not their names: a user's `runs.csv`, a `batch.json` of `{"mine": 1}`, or an
/// `estimates.csv` of their own are never replaced by `--force`.
#[test]
fn force_recognises_servos_folders_by_their_contents_not_their_names() {
    let tmp = tempfile::tempdir().unwrap();
    let s = scene();
    let cases: [(&str, &[(&str, &str)]); 4] = [
        ("batch", &[("runs.csv", "name,score\nalice,3\n")]),
        ("batch", &[("batch.json", "{\"mine\": 1}")]),
        (
            "batch",
            &[("batch.json", "{\"mine\": 1}"), ("runs.csv", "a,b\n")],
        ),
        ("estimate", &[("estimates.csv", "x,y\n1,2\n")]),
    ];
    for (k, (command, files)) in cases.iter().enumerate() {
        let dir = tmp.path().join(format!("user{k}"));
        std::fs::create_dir(&dir).unwrap();
        for (name, text) in *files {
            std::fs::write(dir.join(name), text).unwrap();
        }
        let o = dir.to_str().unwrap();
        let args: Vec<&str> = match *command {
            "batch" => vec!["batch", &s, "--runs", "2", "--out", o, "--quiet", "--force"],
            _ => vec![
                "estimate", &s, "--draws", "2", "--out", o, "--quiet", "--force",
            ],
        };
        let (code, err) = servo(tmp.path(), &args);
        assert_eq!(code, 2, "{command} {files:?}: {err}");
        assert!(err.contains("is not servo's"), "{err}");
        for (name, text) in *files {
            assert_eq!(read(&dir.join(name)), *text, "{name} changed");
        }
    }
    // servo's own tables begin as the recogniser expects: its folders are replaced.
    for args in [
        ["batch", &s, "--runs", "2", "--out", "mine", "--quiet"],
        ["estimate", &s, "--draws", "2", "--out", "est", "--quiet"],
    ] {
        assert_eq!(servo(tmp.path(), &args).0, 0);
        let mut forced = args.to_vec();
        forced.push("--force");
        let (code, err) = servo(tmp.path(), &forced);
        assert_eq!(code, 0, "{err}");
    }
}

#[test]
fn planted_links_are_never_written_through() {
    let tmp = tempfile::tempdir().unwrap();
    let s = scene();
    let victim = tmp.path().join("victim.txt");
    std::fs::write(&victim, "victim").unwrap();
    // A resumable batch folder with links planted where servo writes its tables and runs.
    let out = tmp.path().join("b");
    let o = out.to_str().unwrap();
    let args = |extra: &[&'static str]| {
        let mut a = vec![
            "batch", &s, "--runs", "2", "--seed", "1", "--out", o, "--quiet", "--logs", "summary",
        ];
        a.extend_from_slice(extra);
        a.into_iter().map(String::from).collect::<Vec<_>>()
    };
    let run = |a: Vec<String>| {
        servo(
            tmp.path(),
            &a.iter().map(|s| s.as_str()).collect::<Vec<_>>(),
        )
    };
    assert_eq!(run(args(&[])).0, 0);
    let tables = read(&out.join("runs.csv"));
    // Links at the temporary names of the tables (the pid is not known in advance: plant the
    // links that an earlier servo used, `NAME.partial`), and over the tables themselves.
    for name in [
        "batch.partial",
        "runs.partial",
        "aggregate.partial",
        ".runs.csv.partial",
    ] {
        symlink(&victim, out.join(name)).unwrap();
    }
    std::fs::remove_file(out.join("runs.csv")).unwrap();
    symlink(&victim, out.join("runs.csv")).unwrap();
    // A resume refuses a folder with entries servo did not write, naming a link as one
    // (audit item 19).
    let (code, err) = run(args(&["--resume"]));
    assert_ne!(code, 0);
    assert!(err.contains("is a symbolic link"), "{err}");
    assert_eq!(read(&victim), "victim");
    // A run's summary.json replaced by a link, inside an otherwise genuine batch: not what
    // servo writes there, so --force refuses the folder, and never opens the link.
    for name in [
        "batch.partial",
        "runs.partial",
        "aggregate.partial",
        ".runs.csv.partial",
    ] {
        std::fs::remove_file(out.join(name)).unwrap();
    }
    std::fs::remove_file(out.join("runs.csv")).unwrap();
    std::fs::write(out.join("runs.csv"), &tables).unwrap();
    let summary = out.join("runs/000000/proposed/summary.json");
    std::fs::remove_file(&summary).unwrap();
    symlink(&victim, &summary).unwrap();
    let (code, err) = run(args(&["--force"]));
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("runs/000000/proposed/summary.json"), "{err}");
    assert_eq!(read(&victim), "victim");
    assert!(std::fs::symlink_metadata(&summary).unwrap().is_symlink());
    // A link as the runs folder of a batch being resumed: refused, nothing written through it.
    let elsewhere = tmp.path().join("elsewhere");
    std::fs::create_dir(&elsewhere).unwrap();
    std::fs::remove_dir_all(out.join("runs")).unwrap();
    symlink(&elsewhere, out.join("runs")).unwrap();
    let state = read(&out.join("batch.json")).replace("\"complete\": true", "\"complete\": false");
    std::fs::write(out.join("batch.json"), state).unwrap();
    let (code, _) = run(args(&["--resume"]));
    assert_ne!(code, 0);
    assert_eq!(std::fs::read_dir(&elsewhere).unwrap().count(), 0);
    // A link at a run folder's final name: `servo run` refuses to replace it.
    let (code, _) = servo(
        tmp.path(),
        &["run", &s, "--out", "victim.txt", "--quiet", "--force"],
    );
    assert_ne!(code, 0);
    assert_eq!(read(&victim), "victim");
}

/// A closed stdout (`servo ... | head`) ends the output, not the work: every law of a run is
/// written and the exit code is 0, as for `check` and `bench --json`.
#[test]
fn a_closed_stdout_is_the_end_of_the_output_not_a_panic() {
    use std::process::Stdio;
    let tmp = tempfile::tempdir().unwrap();
    let s = scene();
    let out = tmp.path().join("run");
    let baseline = tmp.path().join("baseline.toml");
    std::fs::write(&baseline, "[proposed]\nconvergence_rate = \">= 0.0\"\n").unwrap();
    let run_args: Vec<String> = vec![
        "run".into(),
        s.clone(),
        "--law".into(),
        "proposed,pbvs-oracle".into(),
        "--out".into(),
        out.to_string_lossy().into_owned(),
    ];
    let batch = tmp.path().join("b");
    let batch_args: Vec<String> = ["batch", &s, "--runs", "2", "--seed", "1", "--out"]
        .iter()
        .map(|a| a.to_string())
        .chain([batch.to_string_lossy().into_owned()])
        .collect();
    let check_args: Vec<String> = vec![
        "check".into(),
        batch.to_string_lossy().into_owned(),
        "--baseline".into(),
        baseline.to_string_lossy().into_owned(),
    ];
    for args in [run_args, batch_args, check_args] {
        let mut child = Command::new(env!("CARGO_BIN_EXE_servo"))
            .args(&args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        drop(child.stdout.take());
        let done = child.wait_with_output().unwrap();
        assert_eq!(
            done.status.code(),
            Some(0),
            "{args:?}: {}",
            String::from_utf8_lossy(&done.stderr)
        );
    }
    assert!(out.join("proposed/summary.json").is_file());
    assert!(out.join("pbvs-oracle/summary.json").is_file());
}

/// Issue 22.6: past `ulimit -f` a write fails with EFBIG, named with the folder, exit 1; no
/// SIGXFSZ kill, and nothing is left: neither the run folder nor its temporary one. A scene
/// file that never ends (`/dev/zero`) or is not text is refused at once, exit 2.
#[test]
fn a_file_size_limit_and_endless_scene_files_are_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let bin = env!("CARGO_BIN_EXE_servo");
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/paper-fig4.toml");
    let out = Command::new("sh")
        .current_dir(tmp.path())
        .arg("-c")
        .arg(format!(
            "ulimit -f 200; exec {bin} run {} --out run --quiet",
            scene.display()
        ))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("File too large") && err.contains("run"),
        "{err}"
    );
    assert_eq!(
        std::fs::read_dir(tmp.path()).unwrap().count(),
        0,
        "left behind"
    );
    let (code, err) = servo(tmp.path(), &["validate", "/dev/zero"]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("/dev/zero") && err.contains("larger than"),
        "{err}"
    );
    std::fs::write(tmp.path().join("bin.toml"), [0xff, 0xfe, 0x00]).unwrap();
    let (code, err) = servo(tmp.path(), &["validate", "bin.toml"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("not UTF-8"), "{err}");
}

/// Issue 22.6: a file-size limit met by `run.mcap` alone (above every CSV table, below the MCAP
/// log) names the MCAP file and the cause, not the library's generic I/O message; nothing is
/// left.
#[test]
fn a_log_that_cannot_be_finished_names_run_mcap_and_the_cause() {
    use std::os::unix::process::CommandExt;
    let tmp = tempfile::tempdir().unwrap();
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/paper-fig4.toml");
    let (code, err) = servo(
        tmp.path(),
        &["run", scene.to_str().unwrap(), "--out", "free", "--quiet"],
    );
    assert_eq!(code, 0, "{err}");
    let size = |f: &str| {
        std::fs::metadata(tmp.path().join("free").join(f))
            .unwrap()
            .len()
    };
    let (largest_csv, mcap) = (
        size("features.csv").max(size("weights.csv")),
        size("run.mcap"),
    );
    assert!(largest_csv < mcap, "{largest_csv} {mcap}");
    let limit = (largest_csv + mcap) / 2;
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_servo"));
    cmd.current_dir(tmp.path()).args([
        "run",
        scene.to_str().unwrap(),
        "--out",
        "limited",
        "--quiet",
    ]);
    // SAFETY: setrlimit and signal are async-signal-safe; nothing else runs in the child.
    unsafe {
        cmd.pre_exec(move || {
            let lim = libc::rlimit {
                rlim_cur: limit,
                rlim_max: limit,
            };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &lim) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let out = cmd.output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("run.mcap") && err.contains("File too large"),
        "{err}"
    );
    let left: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(left, ["free"], "{left:?}");
}

/// Issue 22.6: a batch whose own table cannot grow (its journal past `ulimit -f`, as on a full
/// disk) stops with exit 1 and the file's path; the folder never looks complete
/// (`"complete": false`, no `runs.csv`, no temporary file left), and `--resume` with room
/// again finishes it with the same `runs.csv`, byte for byte, as an uninterrupted batch.
#[test]
fn a_batch_whose_tables_cannot_be_written_stops_named_and_resumes_to_the_same_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    let bin = env!("CARGO_BIN_EXE_servo");
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/planar.toml");
    let batch = |out: &str| {
        format!(
            "{bin} batch {} --runs 300 --seed 5 --law pbvs-oracle --jobs 2 --logs none --quiet --out {out}",
            scene.display()
        )
    };
    // 40 blocks of 512 bytes (dash) or 1 KiB (bash): far below 300 journal rows.
    let out = Command::new("sh")
        .current_dir(tmp.path())
        .arg("-c")
        .arg(format!("ulimit -f 40; exec {}", batch("b")))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("runs.journal") && err.contains("File too large"),
        "{err}"
    );
    let dir = tmp.path().join("b");
    let status: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("batch.json")).unwrap()).unwrap();
    assert_eq!(status["complete"], serde_json::Value::Bool(false));
    let mut left: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    left.sort();
    assert_eq!(
        left,
        ["batch.json", "runs.journal", "scene.toml"],
        "{left:?}"
    );
    let args = |out: &str| batch(out)[bin.len() + 1..].to_string();
    let resume = args("b") + " --resume";
    let (code, err) = servo(tmp.path(), &resume.split(' ').collect::<Vec<_>>());
    assert_eq!(code, 0, "{err}");
    let whole = args("whole");
    let (code, err) = servo(tmp.path(), &whole.split(' ').collect::<Vec<_>>());
    assert_eq!(code, 0, "{err}");
    assert_eq!(
        std::fs::read(dir.join("runs.csv")).unwrap(),
        std::fs::read(tmp.path().join("whole/runs.csv")).unwrap()
    );
}

/// Issue 22.6: the temporary folders a killed servo left beside an output (`.NAME.partial-PID`,
/// `.NAME.old-PID`, their process gone) are removed when that output is written again; one
/// whose process lives, or that holds anything servo does not write, is kept.
#[test]
fn stale_temporary_folders_of_killed_runs_are_cleaned() {
    let tmp = tempfile::tempdir().unwrap();
    let dead = tmp.path().join(".run.partial-999999999");
    let dead_old = tmp.path().join(".run.old-999999998-1");
    let living = tmp.path().join(".run.partial-1");
    let foreign = tmp.path().join(".run.partial-999999997");
    for d in [&dead, &dead_old, &living, &foreign] {
        std::fs::create_dir(d).unwrap();
        std::fs::write(d.join("steps.csv"), "step\n").unwrap();
    }
    std::fs::write(foreign.join("notes.txt"), "mine").unwrap();
    let (code, err) = servo(
        tmp.path(),
        &[
            "run",
            &scene(),
            "--law",
            "pbvs-oracle",
            "--out",
            "run",
            "--quiet",
        ],
    );
    assert_eq!(code, 0, "{err}");
    assert!(!dead.exists() && !dead_old.exists(), "stale folders kept");
    assert!(living.exists(), "the folder of a live process was removed");
    assert!(
        foreign.join("notes.txt").exists(),
        "a folder with a user's file was removed"
    );
}

/// Issue 20.3: one exit-status rule for every command: 2 when it cannot start because of what
/// it was given (a missing input, an output folder that exists or is not servo's), before any
/// work; 1 only for a failure during the work.
#[test]
fn every_command_exits_2_for_what_it_was_given() {
    let tmp = tempfile::tempdir().unwrap();
    let s = scene();
    let user = tmp.path().join("user");
    std::fs::create_dir(&user).unwrap();
    std::fs::write(user.join("notes.txt"), "mine").unwrap();
    let (code, err) = servo(tmp.path(), &["run", &s, "--out", "r", "--quiet"]);
    assert_eq!(code, 0, "{err}");
    let u = user.to_str().unwrap();
    for args in [
        vec!["validate", "missing.toml"],
        vec!["run", "missing.toml"],
        vec!["run", &s, "--out", "r", "--quiet"],
        vec!["run", &s, "--out", u, "--force", "--quiet"],
        vec!["batch", &s, "--runs", "2", "--out", u, "--force", "--quiet"],
        vec![
            "estimate", &s, "--draws", "2", "--out", u, "--force", "--quiet",
        ],
        vec!["plot", "missing"],
        vec!["compare", "missing"],
        vec!["merge", "missing", "--out", "m"],
        vec!["check", "missing", "--baseline", "missing.toml"],
    ] {
        let (code, err) = servo(tmp.path(), &args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(err.starts_with("error: "), "{args:?}: {err}");
    }
    assert_eq!(
        std::fs::read_to_string(user.join("notes.txt")).unwrap(),
        "mine"
    );
}

/// Audit item 11: `--draws` beyond its cap, or beyond 2^64, is refused before any work (exit 2),
/// with the cap in the message, and nothing is left behind.
#[test]
fn estimate_draws_are_capped_before_any_work() {
    let tmp = tempfile::tempdir().unwrap();
    let s = scene();
    for draws in ["4294967296", "18446744073709551615", "100001"] {
        let (code, err) = servo(
            tmp.path(),
            &["estimate", &s, "--draws", draws, "--out", "e", "--quiet"],
        );
        assert_eq!(code, 2, "{draws}: {err}");
        assert!(err.contains("at most 100000"), "{err}");
        assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0, "{draws}");
    }
}

/// Audit item 17: with stdout on a full device, `validate`, `run` and `bench --json` fail (exit
/// 1, the cause named) instead of exiting 0 with their output lost; a closed pipe stays the end
/// of the output (`a_closed_stdout_is_the_end_of_the_output_not_a_panic`).
#[test]
fn a_full_stdout_is_an_error() {
    if !Path::new("/dev/full").exists() {
        return; // (Linux's device of a full disk; elsewhere nothing to test)
    }
    let tmp = tempfile::tempdir().unwrap();
    let s = scene();
    for args in [
        vec!["validate", &s],
        vec!["run", &s, "--out", "r", "--image-every", "0"],
        vec!["bench", &s, "--json", "--steps", "200"],
    ] {
        let full = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .unwrap();
        let out = Command::new(env!("CARGO_BIN_EXE_servo"))
            .current_dir(tmp.path())
            .args(&args)
            .stdout(full)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(
            err.contains("cannot write to standard output"),
            "{args:?}: {err}"
        );
    }
}

/// Audit item 3: `servo run --batch-run SEED:RUN` into its batch folder never writes through a
/// link planted at the folder's `runs/` or `runs/NNNNNN` (refused, exit 2, nothing written
/// there), and refuses a batch folder another live servo holds the lock of.
#[test]
fn a_replayed_batch_run_refuses_links_and_a_held_lock() {
    let s = scene();
    let replay = |cwd: &Path| {
        servo(
            cwd,
            &[
                "run",
                &s,
                "--law",
                "pbvs",
                "--batch-run",
                "7:3",
                "--quiet",
                "--image-every",
                "0",
            ],
        )
    };
    for planted in ["runs", "runs/000003"] {
        let tmp = tempfile::tempdir().unwrap();
        let batch = tmp.path().join("runs/planar/batch");
        let elsewhere = tmp.path().join("elsewhere");
        std::fs::create_dir_all(&elsewhere).unwrap();
        let link = batch.join(planted);
        std::fs::create_dir_all(link.parent().unwrap()).unwrap();
        symlink(&elsewhere, &link).unwrap();
        let (code, err) = replay(tmp.path());
        assert_eq!(code, 2, "{planted}: {err}");
        assert!(err.contains("not a folder servo made"), "{planted}: {err}");
        assert_eq!(
            std::fs::read_dir(&elsewhere).unwrap().count(),
            0,
            "{planted}"
        );
    }
    // A holder of batch.lock's kernel lock (here this test, standing for a running batch).
    let tmp = tempfile::tempdir().unwrap();
    let batch = tmp.path().join("runs/planar/batch");
    std::fs::create_dir_all(&batch).unwrap();
    let holder = std::fs::File::create(batch.join("batch.lock")).unwrap();
    holder.lock().unwrap();
    std::fs::write(
        batch.join("batch.lock"),
        format!("{} here", std::process::id()),
    )
    .unwrap();
    let (code, err) = replay(tmp.path());
    drop(holder);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains(&format!("pid {} on here", std::process::id())),
        "{err}"
    );
    assert!(
        !batch.join("runs").exists(),
        "the replay wrote into a locked batch"
    );
    // Once the holder is gone, the replay writes where the batch's full logs go.
    let (code, err) = replay(tmp.path());
    assert_eq!(code, 0, "{err}");
    assert!(batch.join("runs/000003/pbvs/summary.json").exists());
}

/// Audit item 15: a resumed batch removes the temporary files a killed servo left in its run
/// folders (`.summary.json.partial-PID` of a process gone), and only those: one of a live
/// process stays.
#[test]
fn a_resumed_batch_removes_what_a_killed_servo_left_in_its_runs() {
    let tmp = tempfile::tempdir().unwrap();
    let batch = |extra: &[&str]| summary_batch(tmp.path(), extra);
    assert_eq!(batch(&[]).0, 0);
    let mut gone = Command::new("true").spawn().unwrap();
    gone.wait().unwrap();
    let law = tmp.path().join("b/runs/000001/proposed");
    let stale = law.join(format!(".summary.json.partial-{}", gone.id()));
    let live = law.join(format!(".summary.json.partial-{}", std::process::id()));
    std::fs::write(&stale, "half").unwrap();
    std::fs::write(&live, "being written").unwrap();
    let state = tmp.path().join("b/batch.json");
    let text = std::fs::read_to_string(&state).unwrap();
    std::fs::write(
        &state,
        text.replace("\"complete\": true", "\"complete\": false"),
    )
    .unwrap();
    let (code, err) = batch(&["--resume"]);
    assert_eq!(code, 0, "{err}");
    assert!(!stale.exists(), "the killed write's file is left");
    assert_eq!(read(&live), "being written");
}

/// Issue 34.18: an output path under a file, `compare` of a file, and the second of two
/// batches started at once into one folder are refusals (exit 2, before any work or with
/// nothing kept), each with what to do; they exited 1, the last with a raw "Directory not
/// empty".
#[test]
fn an_output_under_a_file_and_a_folder_taken_meanwhile_are_refusals() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    std::fs::write(dir.join("notes.txt"), "mine").unwrap();
    let s = scene();
    for args in [
        vec!["run", &s, "--out", "notes.txt/run", "--quiet"],
        vec![
            "batch",
            &s,
            "--runs",
            "2",
            "--out",
            "notes.txt/b",
            "--quiet",
        ],
        vec![
            "estimate",
            &s,
            "--draws",
            "2",
            "--out",
            "notes.txt/e",
            "--quiet",
        ],
        vec!["merge", "x", "y", "--out", "notes.txt/m", "--quiet"],
    ] {
        let (code, err) = servo(dir, &args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(
            err.contains("notes.txt is a file, not a folder"),
            "{args:?}: {err}"
        );
    }
    let (code, err) = servo(dir, &["compare", "notes.txt"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("compare takes a folder"), "{err}");
    assert_eq!(read(&dir.join("notes.txt")), "mine");
    // Two batches into one folder at once: one writes it, the other is refused and keeps
    // nothing (whichever order they reach it in).
    for _ in 0..3 {
        let _ = std::fs::remove_dir_all(dir.join("two"));
        let start = || {
            Command::new(env!("CARGO_BIN_EXE_servo"))
                .current_dir(dir)
                .args(["batch", &s, "--runs", "40", "--out", "two", "--quiet"])
                .stderr(std::process::Stdio::piped())
                .spawn()
                .unwrap()
        };
        let (a, b) = (start(), start());
        let outs = [a.wait_with_output().unwrap(), b.wait_with_output().unwrap()];
        let mut codes: Vec<i32> = outs.iter().map(|o| o.status.code().unwrap_or(-1)).collect();
        codes.sort();
        let errs: Vec<String> = outs
            .iter()
            .map(|o| String::from_utf8_lossy(&o.stderr).into_owned())
            .collect();
        assert_eq!(codes, [0, 2], "{errs:?}");
        assert!(
            errs.iter().all(|e| !e.contains("Directory not empty")),
            "{errs:?}"
        );
        assert!(dir.join("two/runs.csv").is_file());
        let partial = std::fs::read_dir(dir)
            .unwrap()
            .filter_map(|e| e.ok())
            .any(|e| e.file_name().to_string_lossy().contains(".partial"));
        assert!(!partial, "a temporary folder was left");
    }
}
