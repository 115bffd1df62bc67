//! Figures: one SVG and one PNG per figure, named by content, for runs and batches.

use crate::common;

use servo::batch::{self, BatchOptions};
use servo::control::LawKind;
use servo::experiment::{self, RunOptions};
use servo::plot::{PlotError, PlotOptions};
use std::path::{Path, PathBuf};

/// Every figure of `expected` is in `files` as a real SVG and PNG under `dir/figures/`, the PNG
/// 8 to 11 inches wide at `dpi`, and nothing else was written.
fn check_files(dir: &Path, files: &[PathBuf], expected: &[&str], dpi: Option<u32>) {
    assert_eq!(files.len(), 2 * expected.len(), "{files:?}");
    for name in expected {
        assert!(
            servo::log::is_figure(name),
            "{name} is not a figure servo writes (--force would refuse the folder)"
        );
        for ext in ["svg", "png"] {
            let path = dir.join("figures").join(format!("{name}.{ext}"));
            assert!(
                files.contains(&path),
                "{} not written: {files:?}",
                path.display()
            );
            let bytes = std::fs::read(&path).unwrap();
            match ext {
                "png" => {
                    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{name}.png is not a PNG");
                    // IHDR: the width is the big-endian u32 at byte 16.
                    let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
                    if let Some(dpi) = dpi {
                        assert!(
                            w % dpi == 0 && (8..=11).contains(&(w / dpi)),
                            "{name}.png: {w} px wide at {dpi} dpi"
                        );
                    }
                }
                _ => assert!(
                    String::from_utf8_lossy(&bytes).contains("<svg"),
                    "{name}.svg is not an SVG"
                ),
            }
            assert!(bytes.len() > 2000, "{name}.{ext} is nearly empty");
        }
    }
}

/// The text of an SVG figure.
fn svg(dir: &Path, name: &str) -> String {
    std::fs::read_to_string(dir.join("figures").join(format!("{name}.svg"))).unwrap()
}

fn run_law(scene: &servo::scene::Scene, law: LawKind, out: &Path) {
    experiment::run(
        scene,
        law,
        &RunOptions {
            out: Some(out.to_path_buf()),
            force: false,
            progress: false,
            logs: Default::default(),
        },
        None,
    )
    .unwrap();
}

/// A run folder, a multi-law folder and a batch folder get their figures under `figures/`,
/// titled with the scene and the law; the run's logs are untouched and `--force` still
/// replaces a plotted run folder; `--dpi` sets the PNGs' size.
#[test]
fn runs_laws_and_batches_get_their_figures() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = common::shipped("paper-fig3.toml");
    let laws = tmp.path().join("laws");
    for law in [LawKind::Proposed, LawKind::PbvsOracle] {
        run_law(&scene, law, &laws.join(law.name()));
    }
    let run = laws.join("proposed");
    let files = servo::plot::plot(&run, &PlotOptions::default()).unwrap();
    check_files(
        &run,
        &files,
        &[
            "errors",
            "twist",
            "weights",
            "camera-path",
            "image-trajectories",
        ],
        Some(150),
    );
    for (name, text) in [
        ("errors", "paper-fig3 · proposed: errors"),
        ("errors", "stop threshold"),
        ("errors", "rotation error (deg)"),
        ("camera-path", "x (m)"),
        ("camera-path", "start"),
        ("camera-path", "goal"),
        ("camera-path", "optical axis"),
        ("weights", "plane A"),
        ("weights", "plane B"),
        ("image-trajectories", "image border"),
        ("image-trajectories", "reference feature"),
    ] {
        assert!(svg(&run, name).contains(text), "{name}.svg lacks {text:?}");
    }
    // The run folder keeps its logs and is still servo's: --force replaces it.
    let logs: Vec<String> = std::fs::read_dir(&run)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n != "figures")
        .collect();
    assert_eq!(logs.len(), servo::log::RUN_FILES.len(), "{logs:?}");
    experiment::run(
        &scene,
        LawKind::Proposed,
        &RunOptions {
            out: Some(run.clone()),
            force: true,
            progress: false,
            logs: Default::default(),
        },
        None,
    )
    .expect("--force replaces a plotted run folder");
    let files = servo::plot::plot(&laws, &PlotOptions { dpi: 100 }).unwrap();
    check_files(
        &laws,
        &files,
        &["errors", "twist", "camera-paths", "reference-point"],
        Some(100),
    );
    for law in ["proposed", "pbvs-oracle"] {
        for name in ["errors", "twist", "camera-paths", "reference-point"] {
            assert!(svg(&laws, name).contains(law), "{name}.svg lacks {law}");
        }
    }
    let out = tmp.path().join("batch");
    let opts = BatchOptions {
        runs: 6,
        seed: 1,
        ..common::batch_options(out.clone())
    };
    batch::run_batch(&common::shipped("paper-fig4.toml"), &opts, None).unwrap();
    let files = servo::plot::plot(&out, &PlotOptions::default()).unwrap();
    check_files(
        &out,
        &files,
        &[
            "steps-to-converge",
            "final-translation-error",
            "final-rotation-error",
            "domain-rotation-convergence",
            "domain-distance-convergence",
        ],
        None,
    );
    // The convergence domain of every batch: the rate against the start's offset from the goal.
    let domain = svg(&out, "domain-rotation-convergence");
    assert!(domain.contains("against initial rotation to the goal (deg)"));
    assert!(svg(&out, "domain-distance-convergence").contains("initial distance to the goal (m)"));
    let steps = svg(&out, "steps-to-converge");
    assert!(steps.contains("paper-fig4"), "untitled");
    assert!(
        steps.contains("proposed: ") && steps.contains(" of 6 converged"),
        "the failures are not counted"
    );
    assert!(svg(&out, "final-translation-error").contains("stop threshold"));
    // A batch with [batch.vary]: the robustness curves of each varied parameter besides.
    let varied = common::shipped("paper-fig4.toml")
        .with("[batch.vary]\nfx_error = [-0.2, 0.2]\noutlier_rate = [0.0, 0.1]")
        .unwrap();
    let out = tmp.path().join("varied");
    batch::run_batch(
        &varied,
        &BatchOptions {
            runs: 16,
            ..common::batch_options(out.clone())
        },
        None,
    )
    .unwrap();
    let files = servo::plot::plot(&out, &PlotOptions::default()).unwrap();
    check_files(
        &out,
        &files,
        &[
            "steps-to-converge",
            "final-translation-error",
            "final-rotation-error",
            "domain-rotation-convergence",
            "domain-distance-convergence",
            "vary-fx_error-convergence",
            "vary-fx_error-error",
            "vary-outlier_rate-convergence",
            "vary-outlier_rate-error",
        ],
        None,
    );
    let curve = svg(&out, "vary-outlier_rate-convergence");
    assert!(curve.contains("against outlier_rate") && curve.contains("95% interval"));
}

/// A folder that is neither a run, a multi-law nor a batch folder, a `--dpi` out of range and
/// a planted `figures` link are refused with the reason, and nothing is written.
#[test]
fn what_cannot_be_plotted_is_refused_and_nothing_is_written() {
    let tmp = tempfile::tempdir().unwrap();
    // What the command was given: `PlotError::Input` (exit 2).
    let err = servo::plot::plot(tmp.path(), &PlotOptions::default()).unwrap_err();
    assert!(matches!(err, PlotError::Input(_)), "{err:?}");
    assert!(
        err.to_string().contains("not a folder servo wrote"),
        "{err}"
    );
    let err = servo::plot::plot(tmp.path(), &PlotOptions { dpi: 5000 }).unwrap_err();
    assert!(matches!(err, PlotError::Input(_)), "{err:?}");
    assert!(err.to_string().contains("--dpi 5000"), "{err}");
    assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0);
    // A `figures` link planted in a run folder is refused, never written through.
    let elsewhere = tempfile::tempdir().unwrap();
    std::fs::write(tmp.path().join("steps.csv"), "step,t\n0,0\n").unwrap();
    std::os::unix::fs::symlink(elsewhere.path(), tmp.path().join("figures")).unwrap();
    // The output folder refused: an I/O error that keeps its kind.
    let err = servo::plot::plot(tmp.path(), &PlotOptions::default()).unwrap_err();
    assert!(matches!(err, PlotError::Io(_)), "{err:?}");
    assert!(err.to_string().contains("not a folder servo made"), "{err}");
    assert_eq!(std::fs::read_dir(elsewhere.path()).unwrap().count(), 0);
}

/// A font the user names is used or refused with its name, never passed over for the system's.
#[test]
fn a_missing_servo_font_is_an_error_that_names_it() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    experiment::run(
        &common::shipped("planar.toml"),
        LawKind::PbvsOracle,
        &RunOptions {
            out: Some(run.clone()),
            ..Default::default()
        },
        None,
    )
    .unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_servo"))
        .args(["plot", run.to_str().unwrap()])
        .env("SERVO_FONT", "/nope.ttf")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("SERVO_FONT=/nope.ttf: no such file"), "{err}");
    assert!(!run.join("figures").exists());
}

/// Audit item 12: a run's `steps.csv` or a batch's `runs.csv` holding an extreme error (a
/// subnormal 5e-324, or 1e308) is plotted in bounded time (the logarithmic axes are held within
/// 1e-100..1e100), not hung on: the `servo plot` process is given 60 s.
#[test]
fn extreme_values_are_plotted_in_bounded_time() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    run_law(&common::shipped("planar.toml"), LawKind::PbvsOracle, &run);
    let batch = tmp.path().join("batch");
    batch::run_batch(
        &common::shipped("planar.toml"),
        &BatchOptions {
            runs: 3,
            ..common::batch_options(batch.clone())
        },
        None,
    )
    .unwrap();
    // One value of err_t, in its column, replaced in each table.
    let edit = |file: &Path, rows: &[usize], values: &[&str]| {
        let text = std::fs::read_to_string(file).unwrap();
        let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
        let column = lines[0].split(',').position(|c| c == "err_t").unwrap();
        for (&r, v) in rows.iter().zip(values) {
            let mut cells: Vec<String> = lines[r].split(',').map(str::to_string).collect();
            cells[column] = v.to_string();
            lines[r] = cells.join(",");
        }
        std::fs::write(file, lines.join("\n") + "\n").unwrap();
    };
    edit(&run.join("steps.csv"), &[5, 9], &["5e-324", "1e308"]);
    edit(&batch.join("runs.csv"), &[1, 2], &["5e-324", "1e308"]);
    for dir in [&run, &batch] {
        let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_servo"))
            .arg("plot")
            .arg(dir)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        let start = std::time::Instant::now();
        let status = loop {
            if let Some(status) = child.try_wait().unwrap() {
                break status;
            }
            if start.elapsed() > std::time::Duration::from_secs(60) {
                let _ = child.kill();
                panic!("servo plot {} still running after 60 s", dir.display());
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        };
        assert!(status.success(), "{}", dir.display());
        assert!(
            dir.join("figures/errors.svg").exists()
                || dir.join("figures/final-translation-error.svg").exists()
        );
    }
}
