//! The output contract: byte-identical logs for a seed, an MCAP file Foxglove can index, and
//! a folder that is complete or absent.

use crate::common;

use mcap::MessageStream;
use servo::control::LawKind;
use servo::experiment::{self, RunOptions};
use servo::log::Compression;
use std::collections::BTreeMap;
use std::path::Path;

fn run_into(dir: &Path, seed: u64) -> experiment::RunReport {
    let scene = common::shipped("paper-fig4.toml").with_seed(seed);
    let opts = RunOptions {
        out: Some(dir.to_path_buf()),
        force: false,
        progress: false,
        logs: Default::default(),
    };
    experiment::run(&scene, LawKind::PbvsOracle, &opts, None).unwrap()
}

#[test]
fn same_seed_same_bytes_other_seed_differs() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b, c) = (
        tmp.path().join("a"),
        tmp.path().join("b"),
        tmp.path().join("c"),
    );
    run_into(&a, 7);
    run_into(&b, 7);
    run_into(&c, 8);
    for f in [
        "steps.csv",
        "features.csv",
        "weights.csv",
        "summary.json",
        "run.mcap",
    ] {
        let (x, y) = (
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
        );
        assert!(x == y, "{f} differs between two runs with the same seed");
    }
    let x = std::fs::read(a.join("features.csv")).unwrap();
    let z = std::fs::read(c.join("features.csv")).unwrap();
    assert_ne!(x, z, "another seed must give other measurements");
}

#[test]
fn csv_tables_have_the_contract_columns_and_one_row_a_step() {
    let tmp = tempfile::tempdir().unwrap();
    let r = run_into(&tmp.path().join("run"), 7);
    let header = |f: &str| {
        let mut rd = csv::Reader::from_path(r.dir.join(f)).unwrap();
        let h: Vec<String> = rd.headers().unwrap().iter().map(String::from).collect();
        (h, rd.records().count())
    };
    let (h, rows) = header("steps.csv");
    assert_eq!(
        h.join(","),
        "step,t,x,y,z,qw,qx,qy,qz,vx,vy,vz,wx,wy,wz,err_t,err_r_deg,err_px,visible,source"
    );
    assert_eq!(rows as u32, r.summary.steps);
    let (h, rows) = header("features.csv");
    assert_eq!(
        h.join(","),
        "step,feature,plane,visible,u,v,u_true,v_true,u_goal,v_goal"
    );
    assert_eq!(rows, r.summary.steps as usize * 79);
    let (h, _) = header("weights.csv");
    assert_eq!(
        h.join(","),
        "step,plane,lambda,w_reproj,w_det,w_area,reproj_err,det,area_rate,points,selected"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(r.dir.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["status"], "converged");
    assert_eq!(summary["law"], "pbvs-oracle");
    for key in [
        "path_length_ratio",
        "max_path_deviation",
        "mean_image_deviation_px",
        "max_image_deviation_px",
        "min_border_distance_px",
        "lost_feature_steps",
        "max_twist_jump",
    ] {
        assert!(summary["metrics"][key].is_number(), "metric {key} missing");
    }
}

/// `features.csv`'s pixel columns have six decimals and are the simulated pixels to half a
/// micro-pixel: `u_true, v_true` against the projection of each feature from the pose in the
/// same step's row of `steps.csv` (exact floats), `u_goal, v_goal` from the goal pose, and the
/// measured `u, v` within the noise of the exact ones.
#[test]
fn feature_pixels_have_six_decimals_and_are_the_projections() {
    use nalgebra::{Quaternion, UnitQuaternion, Vector3};
    let tmp = tempfile::tempdir().unwrap();
    let r = run_into(&tmp.path().join("run"), 7);
    let scene = common::shipped("paper-fig4.toml");
    let k = scene.believed_camera();
    let project = |q: &UnitQuaternion<f64>, c: &Vector3<f64>, f: usize| {
        let p = q.inverse() * (scene.features()[f].position - c);
        (k.fx * p.x / p.z + k.cx, k.fy * p.y / p.z + k.cy)
    };
    let mut steps = csv::Reader::from_path(r.dir.join("steps.csv")).unwrap();
    let poses: Vec<(UnitQuaternion<f64>, Vector3<f64>)> = steps
        .records()
        .map(|row| {
            let x: Vec<f64> = (2..9)
                .map(|i| row.as_ref().unwrap()[i].parse().unwrap())
                .collect();
            let q = Quaternion::new(x[3], x[4], x[5], x[6]);
            (
                UnitQuaternion::from_quaternion(q),
                Vector3::new(x[0], x[1], x[2]),
            )
        })
        .collect();
    let goal = (
        scene.world_from_goal().rotation,
        scene.world_from_goal().translation.vector,
    );
    let mut features = csv::Reader::from_path(r.dir.join("features.csv")).unwrap();
    let (mut checked, mut worst) = (0, 0.0f64);
    for row in features.records() {
        let row = row.unwrap();
        let (step, f): (usize, usize) = (row[0].parse().unwrap(), row[1].parse().unwrap());
        if row[3] == *"0" {
            assert!(row[4].is_empty() && row[6].is_empty());
            continue;
        }
        for (column, (q, c), noise) in
            [(4, poses[step], 5.0), (6, poses[step], 0.0), (8, goal, 0.0)]
        {
            let (u, v) = project(&q, &c, f);
            for (text, exact) in [(&row[column], u), (&row[column + 1], v)] {
                assert_eq!(text.split('.').nth(1).map(str::len), Some(6), "{text}");
                let error = (text.parse::<f64>().unwrap() - exact).abs();
                if noise == 0.0 {
                    // Half a micro-pixel, and the rounding of two projections of 640 px.
                    assert!(
                        error <= 0.5e-6 + 1e-9,
                        "step {step} feature {f}: {text} vs {exact}"
                    );
                    worst = worst.max(error);
                } else {
                    assert!(error <= noise, "step {step} feature {f}: {text} vs {exact}");
                }
            }
        }
        checked += 1;
    }
    assert!(checked > 1000, "{checked} rows");
    assert!(worst > 1e-7, "the decimals are rounded: {worst}");
}

#[test]
fn mcap_reads_back_indexed_with_the_expected_channels() {
    let tmp = tempfile::tempdir().unwrap();
    let r = run_into(&tmp.path().join("run"), 7);
    let bytes = std::fs::read(r.dir.join("run.mcap")).unwrap();
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("summary section present");
    assert!(!summary.chunk_indexes.is_empty(), "chunk indexes present");
    let stats = summary.stats.expect("statistics present");
    let schemas: BTreeMap<String, String> = summary
        .channels
        .values()
        .map(|c| {
            (
                c.topic.clone(),
                c.schema
                    .as_ref()
                    .map(|s| s.name.clone())
                    .unwrap_or_default(),
            )
        })
        .collect();
    let expected = [
        ("/tf", "foxglove.FrameTransforms"),
        ("/camera/calibration", "foxglove.CameraCalibration"),
        ("/camera/annotations", "foxglove.ImageAnnotations"),
        ("/camera/goal", "foxglove.ImageAnnotations"),
        ("/camera/trails", "foxglove.ImageAnnotations"),
        ("/scene", "foxglove.SceneUpdate"),
        ("/camera_path", "foxglove.SceneUpdate"),
        ("/events", "foxglove.Log"),
        ("/twist", "servotwist.ServoTwist"),
        ("/errors", "servoerrors.ServoErrors"),
        ("/weights", "servoweights.ServoWeights"),
        ("/camera/image", "foxglove.CompressedImage"),
    ];
    for (topic, schema) in expected {
        assert_eq!(
            schemas.get(topic).map(String::as_str),
            Some(schema),
            "channel {topic}"
        );
    }
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    let mut last: BTreeMap<String, u64> = BTreeMap::new();
    let mut total = 0;
    for msg in MessageStream::new(&bytes).unwrap() {
        let msg = msg.unwrap();
        let topic = msg.channel.topic.clone();
        let prev = last.insert(topic.clone(), msg.log_time).unwrap_or(0);
        assert!(msg.log_time >= prev, "log time went backwards on {topic}");
        *counts.entry(topic).or_default() += 1;
        total += 1;
    }
    assert_eq!(stats.message_count, total);
    for topic in [
        "/tf",
        "/camera/calibration",
        "/camera/annotations",
        "/twist",
        "/errors",
        "/weights",
    ] {
        assert_eq!(
            counts[topic], r.summary.steps as u64,
            "one message a step on {topic}"
        );
    }
    assert_eq!(counts["/events"], 1);
    // The slow topics: every 50 steps (goal points, static scene), every 5 (trails).
    let steps = r.summary.steps as u64;
    assert_eq!(counts["/camera/goal"], steps.div_ceil(50));
    assert_eq!(counts["/camera/trails"], steps.div_ceil(5));
    // The rendered view: every 10 steps and at the last.
    let last = steps - 1;
    assert_eq!(
        counts["/camera/image"],
        last / 10 + 1 + u64::from(!last.is_multiple_of(10))
    );
}

/// A run of `scene` with `law` and these log options, into `dir`.
fn run_with(
    dir: &Path,
    scene: &servo::scene::Scene,
    law: LawKind,
    logs: servo::log::LogOptions,
) -> experiment::RunReport {
    let opts = RunOptions {
        out: Some(dir.to_path_buf()),
        logs,
        ..Default::default()
    };
    experiment::run(scene, law, &opts, None).unwrap()
}

#[test]
fn the_camera_image_is_the_rendered_view_every_n_steps_and_at_the_last() {
    use foxglove::Decode;
    let tmp = tempfile::tempdir().unwrap();
    let scene = common::shipped("paper-fig4.toml");
    let every = |n| servo::log::LogOptions {
        image_every: n,
        ..Default::default()
    };
    let r = run_with(
        &tmp.path().join("seven"),
        &scene,
        LawKind::Proposed,
        every(7),
    );
    let dt_ns = (scene.control().dt * 1e9).round() as u64;
    let images: Vec<_> = messages(&r.dir.join("run.mcap"))
        .into_iter()
        .filter(|m| m.0 == "/camera/image")
        .collect();
    let last = r.summary.steps as u64 - 1;
    let mut want: Vec<u64> = (0..=last).step_by(7).collect();
    if !last.is_multiple_of(7) {
        want.push(last);
    }
    let steps: Vec<u64> = images.iter().map(|m| (m.1 + dt_ns / 2) / dt_ns).collect();
    assert_eq!(steps, want, "the steps pictured");
    let mut renderer = scene.renderer();
    for (k, (_, _, data)) in images.iter().enumerate() {
        let msg = foxglove::schemas::CompressedImage::decode(&data[..]).unwrap();
        assert_eq!(
            (msg.format.as_str(), msg.frame_id.as_str()),
            ("png", "camera")
        );
        let png = image::load_from_memory_with_format(&msg.data, image::ImageFormat::Png)
            .unwrap()
            .to_rgb8();
        assert_eq!(
            png.dimensions(),
            (
                scene.believed_camera().width,
                scene.believed_camera().height
            )
        );
        if k == 0 {
            // The first picture is the view from the start pose, pixel for pixel.
            let view = renderer.render(scene.world_from_start());
            let want: Vec<u8> = (0..view.height)
                .flat_map(|j| (0..view.width).flat_map(move |i| view.rgb(i, j)))
                .collect();
            assert_eq!(png.as_raw(), &want);
        }
    }
    let none = run_with(
        &tmp.path().join("none"),
        &scene,
        LawKind::Proposed,
        every(0),
    );
    let topics: std::collections::BTreeSet<String> = messages(&none.dir.join("run.mcap"))
        .into_iter()
        .map(|m| m.0)
        .collect();
    assert!(!topics.contains("/camera/image") && topics.contains("/twist"));
}

#[test]
fn log_every_thins_the_rows_but_keeps_every_event_and_the_last_step() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = common::shipped("paper-fig3.toml");
    let law = LawKind::SinglePlane; // it switches planes: steps with events
    let full = run_with(&tmp.path().join("full"), &scene, law, Default::default());
    let thin = run_with(
        &tmp.path().join("thin"),
        &scene,
        law,
        servo::log::LogOptions {
            log_every: 10,
            ..Default::default()
        },
    );
    let read = |dir: &Path, f: &str| std::fs::read_to_string(dir.join(f)).unwrap();
    assert_eq!(
        read(&full.dir, "summary.json"),
        read(&thin.dir, "summary.json"),
        "the summary covers every step either way"
    );
    // Events of the full run (but how it ended, at the last step): the steps of their log times.
    let dt_ns = (scene.control().dt * 1e9).round() as u64;
    let full_msgs = messages(&full.dir.join("run.mcap"));
    let event_steps: Vec<u64> = full_msgs
        .iter()
        .filter(|m| m.0 == "/events")
        .map(|m| (m.1 + dt_ns / 2) / dt_ns)
        .collect();
    let last = full.summary.steps as u64 - 1;
    assert!(
        event_steps.iter().any(|&s| s < last),
        "the scene must switch planes: {event_steps:?}"
    );
    let kept = |step: u64| step.is_multiple_of(10) || step == last || event_steps.contains(&step);
    for table in ["steps.csv", "features.csv", "weights.csv"] {
        let (f, t) = (read(&full.dir, table), read(&thin.dir, table));
        let want: Vec<&str> = f
            .lines()
            .enumerate()
            .filter(|(k, line)| *k == 0 || kept(line.split(',').next().unwrap().parse().unwrap()))
            .map(|(_, line)| line)
            .collect();
        assert_eq!(t.lines().collect::<Vec<_>>(), want, "{table}");
    }
    // The per-step topics hold the same steps, with the same messages.
    let per_step = |msgs: &[(String, u64, Vec<u8>)]| -> Vec<(u64, Vec<u8>)> {
        msgs.iter()
            .filter(|m| m.0 == "/twist" || m.0 == "/errors")
            .map(|m| (m.1, m.2.clone()))
            .collect()
    };
    let thin_msgs = messages(&thin.dir.join("run.mcap"));
    let want: Vec<_> = per_step(&full_msgs)
        .into_iter()
        .filter(|(ns, _)| kept((ns + dt_ns / 2) / dt_ns))
        .collect();
    assert_eq!(per_step(&thin_msgs), want);
    let events = |msgs: &[(String, u64, Vec<u8>)]| msgs.iter().filter(|m| m.0 == "/events").count();
    assert_eq!(events(&thin_msgs), events(&full_msgs));
}

#[test]
fn an_existing_folder_is_kept_without_force_and_only_a_run_folder_is_replaced_with_it() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    std::fs::create_dir(&dir).unwrap();
    std::fs::write(dir.join("keep.txt"), "mine").unwrap();
    let scene = common::shipped("planar.toml");
    let opts = RunOptions {
        out: Some(dir.clone()),
        force: false,
        progress: false,
        logs: Default::default(),
    };
    let err = experiment::run(&scene, LawKind::PbvsOracle, &opts, None).unwrap_err();
    assert!(err.to_string().contains("--force"), "{err}");
    assert!(dir.join("keep.txt").exists());
    // --force replaces only a folder servo wrote: this one holds a user's file.
    let opts = RunOptions {
        force: true,
        ..opts
    };
    let err = experiment::run(&scene, LawKind::PbvsOracle, &opts, None).unwrap_err();
    assert!(err.to_string().contains("keep.txt"), "{err}");
    assert!(dir.join("keep.txt").exists());
    std::fs::remove_dir_all(&dir).unwrap();
    experiment::run(&scene, LawKind::PbvsOracle, &opts, None).unwrap();
    let first = std::fs::read(dir.join("steps.csv")).unwrap();
    experiment::run(&scene, LawKind::Proposed, &opts, None).unwrap();
    assert_ne!(std::fs::read(dir.join("steps.csv")).unwrap(), first);
    assert!(dir.join("summary.json").exists());
    // No temporary folder is left beside it.
    let names: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, vec![std::ffi::OsString::from("run")]);
}

#[test]
fn compare_tabulates_every_law_of_a_scene() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = common::shipped("planar.toml");
    for law in [
        LawKind::Proposed,
        LawKind::PbvsOracle,
        LawKind::VirtualParallax,
    ] {
        let opts = RunOptions {
            out: Some(tmp.path().join(law.name())),
            force: false,
            progress: false,
            logs: Default::default(),
        };
        experiment::run(&scene, law, &opts, None).unwrap();
    }
    let rows = servo::compare::collect(tmp.path()).unwrap();
    let laws: Vec<&str> = rows.iter().map(|r| r.law.as_str()).collect();
    assert_eq!(laws, ["pbvs-oracle", "proposed", "virtual-parallax"]);
    assert_eq!(rows[2].status, "unsupported");
    let [csv_path, md_path] = servo::compare::write(tmp.path(), &rows).unwrap();
    let mut rd = csv::Reader::from_path(csv_path).unwrap();
    assert_eq!(
        rd.headers().unwrap().iter().collect::<Vec<_>>(),
        servo::compare::header(&rows)
    );
    // The metric columns are named as in a batch's runs.csv (that of a batch on images, which
    // has the tracking columns), and a run on points has no tracking columns.
    let runs = servo::batch::runs_header(&servo::batch::Columns {
        tracking: true,
        varied: Vec::new(),
    });
    for column in &servo::compare::header(&rows)[3..] {
        assert!(runs.contains(column), "{column} is not a runs.csv column");
    }
    assert_eq!(rd.records().count(), 3);
    let md = std::fs::read_to_string(md_path).unwrap();
    assert_eq!(md.lines().count(), 5, "{md}");
    assert!(
        servo::compare::collect(&tmp.path().join("proposed")).is_err(),
        "a folder without runs is an error"
    );
}

#[test]
fn an_unwritable_output_folder_is_a_clear_error_and_leaves_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    // A regular file where a folder must go: creating the run folder fails (even as root).
    std::fs::write(tmp.path().join("blocker"), "not a folder").unwrap();
    let out = tmp.path().join("blocker").join("run");
    let scene = common::shipped("planar.toml");
    let opts = RunOptions {
        out: Some(out),
        force: false,
        progress: false,
        logs: Default::default(),
    };
    let err = experiment::run(&scene, LawKind::Proposed, &opts, None).unwrap_err();
    assert!(err.to_string().contains("cannot create"), "{err}");
    let names: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, vec![std::ffi::OsString::from("blocker")]);
    // An output folder outside the working tree works.
    let outside = tmp.path().join("elsewhere").join("run");
    let opts = RunOptions {
        out: Some(outside.clone()),
        force: false,
        progress: false,
        logs: Default::default(),
    };
    experiment::run(&scene, LawKind::Proposed, &opts, None).unwrap();
    assert!(outside.join("summary.json").is_file());
}

/// The messages of an MCAP file: (topic, log time, data), in file order.
fn messages(path: &Path) -> Vec<(String, u64, Vec<u8>)> {
    let bytes = std::fs::read(path).unwrap();
    MessageStream::new(&bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            (m.channel.topic.clone(), m.log_time, m.data.into_owned())
        })
        .collect()
}

#[test]
fn every_mcap_compression_holds_the_same_messages() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = common::shipped("paper-fig4.toml");
    let run = |name: &str, compression: Compression| {
        let opts = RunOptions {
            out: Some(tmp.path().join(name)),
            logs: servo::log::LogOptions {
                compression,
                ..Default::default()
            },
            ..Default::default()
        };
        experiment::run(&scene, LawKind::Proposed, &opts, None)
            .unwrap()
            .dir
            .join("run.mcap")
    };
    let plain = run("none", Compression::None);
    let expected = messages(&plain);
    assert!(expected.len() > 1000);
    let plain_size = std::fs::metadata(&plain).unwrap().len();
    for (name, compression, tag) in [
        ("lz4", Compression::Lz4, "lz4"),
        ("zstd", Compression::Zstd, "zstd"),
        ("zstd-again", Compression::Zstd, "zstd"),
    ] {
        let path = run(name, compression);
        assert!(messages(&path) == expected, "{name}: other messages");
        let bytes = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        assert!(summary.chunk_indexes.iter().all(|c| c.compression == tag));
        let size = bytes.len() as u64;
        assert!(
            size < plain_size * 3 / 4,
            "{name}: {size} bytes against {plain_size}"
        );
    }
    let zstd = |n: &str| std::fs::read(tmp.path().join(n).join("run.mcap")).unwrap();
    assert!(
        zstd("zstd") == zstd("zstd-again"),
        "zstd output is reproducible"
    );
    let bytes = std::fs::read(&plain).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert!(summary
        .chunk_indexes
        .iter()
        .all(|c| c.compression.is_empty()));
}

#[test]
fn the_reconstructed_planes_are_drawn_on_the_scene_topic() {
    use foxglove::Decode;
    let tmp = tempfile::tempdir().unwrap();
    let scene = common::shipped("paper-fig4.toml");
    let opts = RunOptions {
        out: Some(tmp.path().join("run")),
        ..Default::default()
    };
    let r = experiment::run(&scene, LawKind::Proposed, &opts, None).unwrap();
    let last = messages(&r.dir.join("run.mcap"))
        .into_iter()
        .rfind(|m| m.0 == "/scene")
        .unwrap();
    let update = foxglove::schemas::SceneUpdate::decode(&last.2[..]).unwrap();
    let ids: Vec<&str> = update.entities.iter().map(|e| e.id.as_str()).collect();
    let planes: Vec<String> = scene
        .planes()
        .iter()
        .map(|p| format!("reconstruction/{}", p.name))
        .collect();
    assert_eq!(ids, planes);
    // Each drawn point lies on its plane as estimated in summary.json (goal camera frame).
    assert_eq!(r.summary.reconstruction.len(), scene.planes().len());
    for (entity, plane) in update.entities.iter().zip(&r.summary.reconstruction) {
        assert_eq!(entity.frame_id, "goal_camera");
        assert!(!entity.spheres.is_empty());
        for s in &entity.spheres {
            let p = s.pose.as_ref().unwrap().position.as_ref().unwrap();
            let n = plane.normal;
            let along = n[0] * p.x + n[1] * p.y + n[2] * p.z;
            assert!((along - plane.distance).abs() < 1e-9 * plane.distance.abs().max(1.0));
        }
    }
}

#[test]
fn the_cli_takes_a_compression_and_refuses_an_unknown_one() {
    let tmp = tempfile::tempdir().unwrap();
    let servo = |compression: &str, out: &str| {
        std::process::Command::new(env!("CARGO_BIN_EXE_servo"))
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .args(["run", "configs/planar.toml", "--quiet", "--out"])
            .arg(tmp.path().join(out))
            .args(["--mcap-compression", compression])
            .output()
            .unwrap()
    };
    let bad = servo("gzip", "bad");
    assert_eq!(bad.status.code(), Some(2));
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        err.contains("invalid value 'gzip' for '--mcap-compression <MCAP_COMPRESSION>': expected none, lz4 or zstd"),
        "{err}"
    );
    assert!(!tmp.path().join("bad").exists());
    let good = servo("zstd", "good");
    assert!(
        good.status.success(),
        "{}",
        String::from_utf8_lossy(&good.stderr)
    );
    let bytes = std::fs::read(tmp.path().join("good").join("run.mcap")).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert!(summary
        .chunk_indexes
        .iter()
        .all(|c| c.compression == "zstd"));
}

/// `max_reference_deviation_px` is the largest distance of ONE feature's true pixel from its
/// straight image line, recomputed here from `features.csv` (six decimals): the feature seen
/// at the start and the goal whose goal pixel is nearest the principal point, the same for
/// every law; on paper-fig5 the proposed law keeps it within 0.5 px, pbvs does not.
#[test]
fn the_reference_deviation_follows_one_feature_the_same_for_every_law() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = common::shipped("paper-fig5.toml");
    let mut deviations = Vec::new();
    for law in [LawKind::Proposed, LawKind::Pbvs] {
        let opts = common::run_options(tmp.path().join(law.name()));
        let r = experiment::run(&scene, law, &opts, None).unwrap();
        let mut rd = csv::Reader::from_path(r.dir.join("features.csv")).unwrap();
        // step, feature, plane, visible, u, v, u_true, v_true, u_goal, v_goal
        let rows: Vec<Vec<String>> = rd
            .records()
            .map(|r| r.unwrap().iter().map(String::from).collect())
            .collect();
        let num = |s: &str| s.parse::<f64>().ok();
        let (cx, cy) = (scene.believed_camera().cx, scene.believed_camera().cy);
        let first: Vec<&Vec<String>> = rows.iter().filter(|r| r[0] == "0").collect();
        let reference = first
            .iter()
            .filter(|r| num(&r[6]).is_some() && num(&r[8]).is_some())
            .min_by(|a, b| {
                let d =
                    |r: &Vec<String>| (num(&r[8]).unwrap() - cx).hypot(num(&r[9]).unwrap() - cy);
                d(a).total_cmp(&d(b))
            })
            .expect("a feature seen at the start and the goal");
        let f = reference[1].clone();
        let start = (num(&reference[6]).unwrap(), num(&reference[7]).unwrap());
        let goal = (num(&reference[8]).unwrap(), num(&reference[9]).unwrap());
        let (dx, dy) = (goal.0 - start.0, goal.1 - start.1);
        let mut worst: f64 = 0.0;
        for r in rows.iter().filter(|r| r[1] == f) {
            let (Some(u), Some(v)) = (num(&r[6]), num(&r[7])) else {
                continue;
            };
            let s =
                (((u - start.0) * dx + (v - start.1) * dy) / (dx * dx + dy * dy)).clamp(0.0, 1.0);
            worst = worst.max((u - start.0 - s * dx).hypot(v - start.1 - s * dy));
        }
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(r.dir.join("summary.json")).unwrap())
                .unwrap();
        let logged = summary["metrics"]["max_reference_deviation_px"]
            .as_f64()
            .unwrap();
        assert!(
            (logged - worst).abs() < 1e-4,
            "{law}: summary {logged} px, features.csv {worst} px"
        );
        deviations.push(logged);
    }
    assert!(deviations[0] < 0.5, "proposed: {} px", deviations[0]);
    assert!(deviations[1] > 10.0, "pbvs: {} px", deviations[1]);
}

/// Issue 22.1: a run folder says what produced it: `summary.json` and `run.mcap`'s metadata
/// record `servo` carry the scene's name and SHA-256 (checked against `sha256sum`), the servo
/// version and git commit, the law and seed; `run.mcap` holds the scene as read as the
/// attachment `scene.toml`.
#[test]
fn a_run_records_its_provenance_in_the_summary_and_the_mcap() {
    let tmp = tempfile::tempdir().unwrap();
    let r = run_into(&tmp.path().join("run"), 7);
    let scene_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/paper-fig4.toml");
    let out = std::process::Command::new("sha256sum")
        .arg(&scene_path)
        .output()
        .expect("sha256sum (coreutils) runs");
    let expected = String::from_utf8(out.stdout).unwrap();
    let expected = expected.split_whitespace().next().unwrap().to_string();
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(r.dir.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["scene"], "paper-fig4");
    assert_eq!(summary["scene_sha256"], expected.as_str());
    assert_eq!(summary["servo_version"], env!("CARGO_PKG_VERSION"));
    let commit = summary["git_commit"].as_str().unwrap();
    assert!(!commit.is_empty());
    let bytes = std::fs::read(r.dir.join("run.mcap")).unwrap();
    let index = mcap::read::Summary::read(&bytes)
        .unwrap()
        .expect("a summary section");
    let metadata: Vec<_> = index
        .metadata_indexes
        .iter()
        .map(|i| mcap::read::metadata(&bytes, i).unwrap())
        .collect();
    let servo = metadata
        .iter()
        .find(|m| m.name == "servo")
        .expect("servo metadata");
    for (key, value) in [
        ("scene", "paper-fig4"),
        ("scene_sha256", expected.as_str()),
        ("servo_version", env!("CARGO_PKG_VERSION")),
        ("git_commit", commit),
        ("law", "pbvs-oracle"),
        ("seed", "7"),
    ] {
        assert_eq!(
            servo.metadata.get(key).map(String::as_str),
            Some(value),
            "{key}"
        );
    }
    let attachments: Vec<_> = index
        .attachment_indexes
        .iter()
        .map(|i| mcap::read::attachment(&bytes, i).unwrap())
        .collect();
    let scene = attachments
        .iter()
        .find(|a| a.name == "scene.toml")
        .expect("the scene attachment");
    assert!(&scene.data[..] == std::fs::read(&scene_path).unwrap().as_slice());
}

/// `configs/foxglove-layout.json`: every panel of the layout tree has its configuration, and
/// every topic a panel reads (plot paths, the log panel's topic, the image panel's calibration
/// and annotations, the 3D panel's topics) is a channel of a run's `run.mcap`, the `/events` log and the image error
/// among them; the weights plot covers `MAX_JOINT_PLANES` planes.
/// The topics a Foxglove layout's panels read (plot paths up to the first `.`, the image and
/// calibration topics, annotations, 3D topics, the log panel's topic), and its configurations.
fn layout_reads(layout: &serde_json::Value) -> Vec<String> {
    let configs = layout["configById"].as_object().unwrap();
    fn panels(node: &serde_json::Value, out: &mut Vec<String>) {
        match node {
            serde_json::Value::String(id) => out.push(id.clone()),
            serde_json::Value::Object(m) => {
                for k in ["first", "second"] {
                    panels(&m[k], out);
                }
            }
            other => panic!("not a layout node: {other}"),
        }
    }
    let mut ids = Vec::new();
    panels(&layout["layout"], &mut ids);
    assert!(ids.len() >= 7, "{ids:?}");
    let mut read = Vec::new();
    for id in &ids {
        let config = configs
            .get(id)
            .unwrap_or_else(|| panic!("{id} has no configuration"));
        for p in config["paths"].as_array().into_iter().flatten() {
            let value = p["value"].as_str().unwrap();
            read.push(value[..value.find('.').unwrap_or(value.len())].to_string());
        }
        for t in [
            &config["topicToRender"],
            &config["imageMode"]["calibrationTopic"],
            &config["imageMode"]["imageTopic"],
        ] {
            read.extend(t.as_str().map(String::from));
        }
        read.extend(
            config["imageMode"]["annotations"]
                .as_object()
                .into_iter()
                .flat_map(|m| m.keys().cloned()),
        );
        read.extend(
            config["topics"]
                .as_object()
                .into_iter()
                .flat_map(|m| m.keys().cloned()),
        );
    }
    read
}

/// Both layouts, the shipped one and the run folder's, read only topics the run writes, and
/// every panel topic that matters; the run's weights plot has one series a plane, each picked
/// by a name that the rows of `/weights` carry.
#[test]
fn the_foxglove_layout_reads_only_topics_a_run_writes() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = common::shipped("paper-fig3.toml");
    let r = run_with(
        &tmp.path().join("run"),
        &scene,
        LawKind::Proposed,
        Default::default(),
    );
    let bytes = std::fs::read(r.dir.join("run.mcap")).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let topics: std::collections::BTreeSet<String> =
        summary.channels.values().map(|c| c.topic.clone()).collect();
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/foxglove-layout.json");
    let own = r.dir.join("foxglove-layout.json");
    for path in [&shipped, &own] {
        let layout: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        let read = layout_reads(&layout);
        for topic in &read {
            assert!(
                topics.contains(topic),
                "{}: the layout reads {topic}, not in {topics:?}",
                path.display()
            );
        }
        for topic in [
            "/events",
            "/errors",
            "/weights",
            "/twist",
            "/camera/goal",
            "/camera/image",
        ] {
            assert!(read.iter().any(|t| t == topic), "no panel reads {topic}");
        }
        let values: Vec<&str> = layout["configById"]
            .as_object()
            .unwrap()
            .values()
            .flat_map(|c| c["paths"].as_array().into_iter().flatten())
            .filter_map(|p| p["value"].as_str())
            .collect();
        assert!(values.contains(&"/errors.image_px") && values.contains(&"/errors.visible"));
    }
    let weights = |path: &Path| -> Vec<(String, String)> {
        let layout: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        layout["configById"]["Plot!weights"]["paths"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| {
                let s = |k: &str| p[k].as_str().unwrap().to_string();
                (s("value"), s("label"))
            })
            .collect()
    };
    assert_eq!(
        weights(&shipped).len(),
        servo::vision::subspace::MAX_JOINT_PLANES,
        "the shipped weights plot"
    );
    // The planes weighed (the rows of weights.csv are those of /weights, whose `plane` field
    // is the name: tested with the encoder in src/log/protobuf.rs).
    let mut rd = csv::Reader::from_path(r.dir.join("weights.csv")).unwrap();
    let names: std::collections::BTreeSet<String> = rd
        .records()
        .map(|row| row.unwrap()[1].to_string())
        .collect();
    let own = weights(&own);
    assert_eq!(own.len(), scene.planes().len());
    for ((value, label), plane) in own.iter().zip(scene.planes()) {
        assert_eq!(
            value,
            &format!("/weights.planes[:]{{plane==\"{}\"}}.lambda", plane.name)
        );
        assert_eq!(label, &plane.name);
        assert!(
            names.contains(&plane.name),
            "{} never in /weights",
            plane.name
        );
    }
}

/// Issue 22.6: `compare` names the file it cannot read (a law folder's `summary.json` that is
/// not UTF-8), exit 1.
#[test]
fn compare_names_a_summary_it_cannot_read() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::create_dir(tmp.path().join("proposed")).unwrap();
    std::fs::write(tmp.path().join("proposed/summary.json"), [0xff, 0xfe]).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_servo"))
        .args(["compare", tmp.path().to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("proposed/summary.json") && err.contains("UTF-8"),
        "{err}"
    );
}

/// `compare.csv` holds the summaries' values at full precision (each cell reads back as the
/// same `f64` as in `summary.json`); only the terminal table and `compare.md` round.
#[test]
fn compare_csv_keeps_the_summaries_full_precision() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = common::shipped("paper-fig4.toml");
    for law in [LawKind::Proposed, LawKind::Pbvs] {
        let opts = common::run_options(tmp.path().join(law.name()));
        servo::experiment::run(&scene, law, &opts, None).unwrap();
    }
    let rows = servo::compare::collect(tmp.path()).unwrap();
    servo::compare::write(tmp.path(), &rows).unwrap();
    let mut rd = csv::Reader::from_path(tmp.path().join("compare.csv")).unwrap();
    let header: Vec<String> = rd.headers().unwrap().iter().map(String::from).collect();
    let mut seen = 0;
    for record in rd.records() {
        let record = record.unwrap();
        let law = &record[0];
        let text = std::fs::read_to_string(tmp.path().join(law).join("summary.json")).unwrap();
        let summary: serde_json::Value = serde_json::from_str(&text).unwrap();
        let value = |column: &str| match column {
            "err_t" => summary["final_errors"]["translation"].as_f64(),
            "err_r_deg" => summary["final_errors"]["rotation_deg"].as_f64(),
            other => summary["metrics"][other].as_f64(),
        };
        // Every real-valued column (after law, status, steps; view_exits is a count).
        for column in servo::compare::header(&rows)[3..]
            .iter()
            .filter(|&&c| c != "view_exits")
        {
            let at = header.iter().position(|h| h == column).unwrap();
            let cell: f64 = record[at].parse().unwrap();
            let want = value(column).unwrap_or_else(|| panic!("{law} {column} not in summary"));
            assert_eq!(
                cell.to_bits(),
                want.to_bits(),
                "{law} {column}: {cell} vs {want}"
            );
            seen += 1;
        }
    }
    assert_eq!(seen, 16);
    // The readable table rounds.
    let md = std::fs::read_to_string(tmp.path().join("compare.md")).unwrap();
    assert!(md.lines().count() == 4, "{md}");
}

/// The CSV tables' fast writers (rows assembled from fixed-size pieces, cached fields, digits
/// stored without formatting) write the same bytes as a plain `csv::Writer` fed every step's
/// values: floats in their shortest round-trip form, pixels with six decimals by the
/// documented rule (`|v| 10^6` rounded to an integer, ties to even, no sign on zero).
#[test]
fn the_csv_tables_are_the_bytes_of_a_plain_csv_writer() {
    use servo::log::RunLog;
    use servo::sim::{Recorder, StepRecord};

    fn shortest(v: f64) -> String {
        zmij::Buffer::new().format(v).to_string()
    }
    fn micro(v: f64) -> String {
        let scaled = v.abs() * 1e6;
        // Not finite, or too large for six decimals: the shortest form.
        if scaled.is_nan() || scaled >= 4_503_599_627_370_496.0 {
            return shortest(v);
        }
        let n = scaled.round_ties_even() as u64;
        let sign = if v < 0.0 && n != 0 { "-" } else { "" };
        format!("{sign}{}.{:06}", n / 1_000_000, n % 1_000_000)
    }
    fn pixel(p: Option<servo::geometry::Pixel>) -> [String; 2] {
        p.map_or([String::new(), String::new()], |p| [micro(p.x), micro(p.y)])
    }

    struct Tee {
        log: RunLog,
        names: Vec<String>,
        plane_of: Vec<usize>,
        steps: csv::Writer<Vec<u8>>,
        features: csv::Writer<Vec<u8>>,
        weights: csv::Writer<Vec<u8>>,
    }
    impl Recorder for Tee {
        fn record(&mut self, rec: &StepRecord) -> std::io::Result<()> {
            self.log.record(rec)?;
            let (p, q, tw, e) = (
                rec.world_from_camera.translation.vector,
                rec.world_from_camera.rotation,
                rec.twist,
                rec.errors,
            );
            let mut row = vec![rec.step.to_string()];
            for v in [rec.t, p.x, p.y, p.z, q.w, q.i, q.j, q.k] {
                row.push(shortest(v));
            }
            row.extend(tw.to_array().iter().map(|&v| shortest(v)));
            for v in [e.translation, e.rotation_deg, e.image_px] {
                row.push(shortest(v));
            }
            row.push(rec.frame.measured.visible.to_string());
            row.push(rec.source.text(&self.names));
            self.steps.write_record(&row)?;
            for f in 0..self.plane_of.len() {
                let mut row = vec![
                    rec.step.to_string(),
                    f.to_string(),
                    self.names[self.plane_of[f]].clone(),
                    (rec.frame.true_px[f].is_some() as u8).to_string(),
                ];
                row.extend(pixel(rec.frame.measured.px[f]));
                row.extend(pixel(rec.frame.true_px[f]));
                row.extend(pixel(rec.goal_px[f]));
                self.features.write_record(&row)?;
            }
            for w in rec.weights {
                let mut row = vec![rec.step.to_string(), self.names[w.plane].clone()];
                row.extend(w.numbers().iter().map(|&v| shortest(v)));
                row.push(w.points.to_string());
                row.push((w.selected as u8).to_string());
                self.weights.write_record(&row)?;
            }
            Ok(())
        }
    }

    let tmp = tempfile::tempdir().unwrap();
    // Switches and lost features (paper-fig3, single-plane), noise and every plane weighed
    // (four-planes, proposed), a triplet law (paper-fig5, virtual-parallax).
    for (file, law) in [
        ("paper-fig3.toml", LawKind::SinglePlane),
        ("four-planes.toml", LawKind::Proposed),
        ("paper-fig5.toml", LawKind::VirtualParallax),
    ] {
        let scene = common::shipped(file);
        let dir = tmp.path().join(file);
        std::fs::create_dir(&dir).unwrap();
        let header = |file: &str| {
            let text = std::fs::read_to_string(dir.join(file)).unwrap();
            text.lines()
                .next()
                .unwrap()
                .split(',')
                .map(String::from)
                .collect::<Vec<_>>()
        };
        let options = servo::log::LogOptions {
            image_every: 0,
            ..Default::default()
        };
        let log = RunLog::create(&dir, &scene, law.name(), &options).unwrap();
        let mut writers = [(); 3].map(|_| csv::Writer::from_writer(Vec::new()));
        for (w, file) in writers
            .iter_mut()
            .zip(["steps.csv", "features.csv", "weights.csv"])
        {
            w.write_record(header(file)).unwrap();
        }
        let [steps, features, weights] = writers;
        let mut tee = Tee {
            log,
            names: scene.planes().iter().map(|p| p.name.clone()).collect(),
            plane_of: scene.features().iter().map(|f| f.plane).collect(),
            steps,
            features,
            weights,
        };
        let mut c = servo::control::make_controller(law, &scene.setup());
        let out = servo::sim::run(&scene, c.as_mut(), &mut tee, None).unwrap();
        let level = foxglove::schemas::log::Level::Info;
        tee.log
            .finish(&scene, c.reconstruction(), level, out.reason.clone())
            .unwrap();
        for (name, w) in [
            ("steps.csv", tee.steps),
            ("features.csv", tee.features),
            ("weights.csv", tee.weights),
        ] {
            let want = w.into_inner().unwrap();
            let got = std::fs::read(dir.join(name)).unwrap();
            // (Virtual parallax weighs no plane: its weights.csv is the header alone.)
            let rows_expected = name != "weights.csv" || law != LawKind::VirtualParallax;
            assert_eq!(
                got.len() > 1000,
                rows_expected,
                "{file} {name}: {} bytes",
                got.len()
            );
            if got != want {
                let (g, w) = (
                    String::from_utf8_lossy(&got),
                    String::from_utf8_lossy(&want),
                );
                let line = g.lines().zip(w.lines()).position(|(a, b)| a != b);
                panic!(
                    "{file} {name} differs from the plain writer at line {line:?}: {:?} vs {:?}",
                    line.map(|l| g.lines().nth(l)),
                    line.map(|l| w.lines().nth(l))
                );
            }
        }
    }
}

/// `summary.json` reads back into the `Summary` it was written from (`null` numbers as NaN):
/// written again, the same bytes; `compare` and `check` read it so, and a file that is not a
/// summary is refused with the field it lacks.
#[test]
fn a_summary_reads_back_to_the_same_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    let mut nulls = 0;
    for (file, law, at_goal) in [
        ("paper-fig4.toml", LawKind::Proposed, false),
        ("paper-fig3.toml", LawKind::SinglePlane, false),
        ("planar.toml", LawKind::VirtualParallax, false),
        // Started at the goal: the path length ratio is undefined (NaN, `null`).
        ("four-planes.toml", LawKind::Pbvs, true),
    ] {
        let mut scene = common::shipped(file);
        if at_goal {
            scene = scene.with_start(*scene.world_from_goal()).unwrap();
        }
        let r = experiment::run(
            &scene,
            law,
            &common::run_options(tmp.path().join(file)),
            None,
        )
        .unwrap();
        let path = r.dir.join("summary.json");
        let text = std::fs::read_to_string(&path).unwrap();
        nulls += text.matches("null").count();
        let back = servo::log::Summary::read(&path).unwrap();
        assert_eq!(back.to_json(), text, "{file}");
        assert_eq!(back.law, law.name());
    }
    assert!(
        nulls > 0,
        "no summary with an undefined metric: the NaN path is untested"
    );
    let bad = tmp.path().join("bad.json");
    std::fs::write(&bad, "{\"law\": \"proposed\"}").unwrap();
    let err = servo::log::Summary::read(&bad).unwrap_err().to_string();
    assert!(
        err.contains("bad.json") && err.contains("missing field"),
        "{err}"
    );
}
