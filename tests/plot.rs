//! Figures: one SVG and one PNG per figure, named by content, for runs and batches.

mod common;

use servo::batch::{self, BatchOptions, Logs};
use servo::control::LawKind;
use servo::experiment::{self, RunOptions};

fn check_files(files: &[std::path::PathBuf], expected: &[&str]) {
    for name in expected {
        for ext in ["svg", "png"] {
            let path = files
                .iter()
                .find(|f| f.file_name().unwrap().to_str().unwrap() == format!("{name}.{ext}"));
            let path = path.unwrap_or_else(|| panic!("{name}.{ext} not written: {files:?}"));
            let bytes = std::fs::read(path).unwrap();
            match ext {
                "png" => assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{name}.png is not a PNG"),
                _ => assert!(
                    String::from_utf8_lossy(&bytes).contains("<svg"),
                    "{name}.svg is not an SVG"
                ),
            }
            assert!(bytes.len() > 2000, "{name}.{ext} is nearly empty");
        }
    }
}

#[test]
fn a_run_and_a_batch_get_their_figures() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = common::shipped("paper-fig3.toml");
    let run = tmp.path().join("run");
    experiment::run(
        &scene,
        LawKind::Proposed,
        &RunOptions {
            out: Some(run.clone()),
            force: false,
            progress: false,
            compression: Default::default(),
        },
        None,
    )
    .unwrap();
    let files = servo::plot::plot(&run).unwrap();
    check_files(
        &files,
        &[
            "twist-linear",
            "twist-angular",
            "weights",
            "camera-path",
            "image-trajectories",
        ],
    );
    let out = tmp.path().join("batch");
    let opts = BatchOptions {
        runs: 6,
        seed: 1,
        laws: vec![LawKind::Proposed, LawKind::Pbvs],
        shard: (1, 1),
        jobs: 2,
        out: out.clone(),
        logs: Logs::None,
        compression: Default::default(),
        force: false,
        resume: false,
        progress: false,
        panic_on_run: None,
    };
    batch::run_batch(&common::shipped("paper-fig4.toml"), &opts, None).unwrap();
    let files = servo::plot::plot(&out).unwrap();
    check_files(
        &files,
        &[
            "histogram-steps",
            "histogram-final-translation-error",
            "histogram-final-rotation-error",
        ],
    );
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
    assert!(!run.join("weights.png").exists());
}
