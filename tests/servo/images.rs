//! The image mode against ground truth: the grey renderer against an independent ray cast and
//! the texture it samples, the Lucas-Kanade tracker on frames of known motion, and a closed
//! loop on images whose logged tracking error is measured minus true.

use crate::common;

use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use servo::geometry::{exp_se3, Pose, Twist};
use servo::model::{Photometric, SensorKind};
use servo::scene::Scene;
use servo::world::{Aligned, Camera, EsmTracker, Frame, MipMap, Sensor};

/// The scene text of one fronto-parallel textured square at `z = 1` seen by a camera of focal
/// `f` pixels.
fn fronto_parallel(f: f64, texture: &str) -> String {
    format!(
        r#"
name = "flat"
[camera]
width = 160
height = 120
fx = {f}
fy = {f}
cx = 80.0
cy = 60.0
[goal]
position = [0.0, 0.0, 0.0]
[start]
position = [0.0, 0.0, 0.0]
[[plane]]
name = "A"
vertices = [[-0.05, -0.04, 1.0], [0.05, -0.04, 1.0], [0.05, 0.04, 1.0], [-0.05, 0.04, 1.0]]
features = {{ grid = [3, 3] }}
texture = {texture}
"#
    )
}

/// A fronto-parallel plane seen one texel a pixel renders as the texture resampled: at every
/// pixel the grey level of the texture at the ray's hit, at level 0, to the rounding of 8 bits,
/// and, the pixel centres on the texel centres, the texels themselves.
#[test]
fn a_fronto_parallel_texture_renders_as_the_texture_resampled() {
    // scale 0.01 m: texels of 1.25 mm; at z = 1 a pixel of focal 800 covers 1.25 mm.
    for texture in [
        r#"{ pattern = "noise", scale_m = 0.01, seed = 3 }"#,
        r#"{ pattern = "checker", scale_m = 0.01 }"#,
        r#"{ pattern = "blobs", scale_m = 0.01, seed = 4 }"#,
    ] {
        let scene = common::parse(&fronto_parallel(800.0, texture));
        let plane = &scene.planes()[0];
        let mip = MipMap::bake(&plane.texture, &plane.polygon);
        assert!((mip.texel_m() - 1.25e-3).abs() < 1e-15);
        let mut camera = Camera::new(
            *scene.true_camera(),
            scene.planes(),
            Photometric::default(),
            0,
        );
        let mut image = vec![0u8; 160 * 120];
        camera.shoot(scene.world_from_goal(), None, 0.0, 0.04, &mut image);
        let (mut checked, mut off) = (0, 0);
        for j in 0..120 {
            for i in 0..160 {
                let Some(hit) = common::nearest_hit(
                    &scene,
                    scene.world_from_goal(),
                    i as f64 + 0.5,
                    j as f64 + 0.5,
                ) else {
                    continue;
                };
                let Some((_, _, q)) = hit else {
                    assert_eq!(image[j * 160 + i] as f32, servo::world::BACKGROUND_GREY);
                    continue;
                };
                let texel = mip.texel_m();
                let want = mip.sample(q.x, q.y, texel * texel);
                checked += 1;
                // Rounding of the 8-bit output, and of a hit computed another way.
                if (image[j * 160 + i] as f32 - want).abs() > 0.5 + 1e-3 {
                    off += 1;
                }
            }
        }
        assert!(checked > 4000, "{checked}");
        assert_eq!(
            off, 0,
            "{texture}: {off} of {checked} pixels differ from the texture"
        );
    }
}

/// Each pixel's plane and grey level against an independent ray cast, over random poses and
/// through a pinhole and a distorting lens: the plane the nearest hit is on, and the texture
/// sampled at that hit with the footprint measured from the neighbouring pixels' hits (within
/// 2 grey levels in 99% of the pixels: the two footprints differ by their approximations).
#[test]
fn each_pixel_shows_the_texture_where_an_independent_ray_cast_meets_it() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(11);
    for (name, lens) in [
        ("paper-fig4.toml", ""),
        (
            "paper-fig4.toml",
            "[camera.distortion]\nmodel = \"brown\"\nk1 = -0.2\nk2 = 0.05\n",
        ),
    ] {
        let base = common::shipped(name);
        let scene = if lens.is_empty() {
            base
        } else {
            base.with(lens).unwrap()
        };
        let mut camera = Camera::new(
            *scene.true_camera(),
            scene.planes(),
            Photometric::default(),
            0,
        );
        let mips: Vec<MipMap> = scene
            .planes()
            .iter()
            .map(|p| MipMap::bake(&p.texture, &p.polygon))
            .collect();
        let (w, h) = (640usize, 480usize);
        let mut image = vec![0u8; w * h];
        for _ in 0..4 {
            let axis = Vector3::new(
                rng.gen_range(-1.0..1.0),
                rng.gen_range(-1.0..1.0),
                rng.gen_range(-1.0..1.0),
            );
            let pose = *scene.world_from_goal()
                * Pose::from_parts(
                    Vector3::new(
                        rng.gen_range(-0.1..0.1),
                        rng.gen_range(-0.1..0.1),
                        rng.gen_range(-0.3..0.1),
                    )
                    .into(),
                    UnitQuaternion::from_scaled_axis(axis.normalize() * rng.gen_range(0.0..0.4)),
                );
            camera.shoot(&pose, None, 0.0, 0.04, &mut image);
            let seen = camera.planes_seen(&pose).to_vec();
            let (mut checked, mut plane_off, mut grey_off) = (0, 0, 0);
            for j in (1..h - 1).step_by(5) {
                for i in (1..w - 1).step_by(5) {
                    let c = |di: f64, dj: f64| {
                        common::nearest_hit(&scene, &pose, i as f64 + 0.5 + di, j as f64 + 0.5 + dj)
                    };
                    let Some(hit) = c(0.0, 0.0) else { continue };
                    checked += 1;
                    let want_plane = hit.map_or(0, |(p, ..)| p as u16 + 1);
                    if seen[j * w + i] != want_plane {
                        plane_off += 1;
                        continue;
                    }
                    let Some((p, _, q)) = hit else { continue };
                    // The footprint from the hits of the pixels beside: the longer step.
                    let step =
                        |other: Option<Option<(usize, f64, nalgebra::Point2<f64>)>>| match other {
                            Some(Some((other, _, r))) if other == p => Some((r - q).norm()),
                            _ => None,
                        };
                    let (Some(du), Some(dv)) = (step(c(1.0, 0.0)), step(c(0.0, 1.0))) else {
                        continue;
                    };
                    let footprint = du.max(dv);
                    let want = mips[p].sample(q.x, q.y, footprint * footprint);
                    if (image[j * w + i] as f32 - want).abs() > 2.0 {
                        grey_off += 1;
                    }
                }
            }
            assert!(checked > 5000, "{checked}");
            assert!(
                plane_off * 2000 <= checked,
                "{name} {lens}: {plane_off} of {checked} pixels on another plane"
            );
            assert!(
                grey_off * 100 <= checked,
                "{name} {lens}: {grey_off} of {checked} grey levels off by more than 2"
            );
        }
    }
}

/// A random pose about `goal` (up to 5 cm and 0.1 rad a component) and the pose one control
/// period (40 ms) of a twist of up to 0.15 m/s and 0.3 rad/s later.
fn known_motion(rng: &mut impl Rng, goal: &Pose) -> (Pose, Pose) {
    let start = *goal
        * exp_se3(&Twist::from_array(std::array::from_fn(|k| {
            rng.gen_range(-1.0..1.0) * if k < 3 { 0.05 } else { 0.1 }
        })));
    let motion = Twist::from_array(std::array::from_fn(|k| {
        rng.gen_range(-1.0..1.0) * if k < 3 { 0.15 } else { 0.3 }
    }));
    (start, start * exp_se3(&(motion * 0.04)))
}

/// Tracked positions on noise-free frames of known motion (random small twists from random
/// poses about the goal of two shipped scenes, each feature's truth its exact projection):
/// median error below 0.05 px and 95th percentile below 0.2 px, the issue's accuracy target.
#[test]
fn the_tracker_follows_known_motion_within_a_twentieth_of_a_pixel() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let mut errors = vec![];
    for name in ["paper-fig4-images.toml", "four-planes.toml"] {
        let scene = common::shipped(name)
            .with("[sensor]\nkind = \"klt\"\nread_noise = 0.0\nfull_well = 0.0\n[noise]\npixel_sigma = 0.0\ndrift_sigma = 0.0\n")
            .unwrap();
        let world = scene.world();
        for _ in 0..6 {
            let mut sensor = scene.sensor();
            let (start, next) = known_motion(&mut rng, scene.world_from_goal());
            let mut frame = Frame::with_features(world.features().len());
            sensor.measure(&world, &start, &mut frame);
            sensor.measure(&world, &next, &mut frame);
            for (m, t) in frame.measured.px.iter().zip(&frame.true_px) {
                if let (Some(m), Some(t)) = (m, t) {
                    errors.push((*m - *t).norm());
                }
            }
        }
    }
    assert_within_the_tracking_targets(errors);
}

/// The sensor of `scene` replayed over the first `steps` poses of the run in `run`: every
/// tracking error `features.csv` logs is the measured pixel minus the true one the sensor
/// reports, and a feature not measured is logged without pixels. The measurements checked and
/// their largest error, px.
fn logged_tracking_errors(scene: &Scene, run: &std::path::Path, steps: usize) -> (usize, f64) {
    let table = std::fs::read_to_string(run.join("features.csv")).unwrap();
    let poses = std::fs::read_to_string(run.join("steps.csv")).unwrap();
    let world = scene.world();
    let mut sensor = scene.sensor();
    sensor.goal_image(&world, scene.world_from_goal());
    let mut rows = table
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect::<Vec<_>>());
    let mut frame = Frame::with_features(world.features().len());
    let (mut checked, mut largest) = (0, 0.0f64);
    for line in poses.lines().skip(1).take(steps) {
        let c: Vec<f64> = line
            .split(',')
            .take(9)
            .map(|v| v.parse().unwrap())
            .collect();
        let pose = Pose::from_parts(
            Vector3::new(c[2], c[3], c[4]).into(),
            UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(c[5], c[6], c[7], c[8])),
        );
        sensor.measure(&world, &pose, &mut frame);
        for f in 0..world.features().len() {
            let row = rows.next().unwrap();
            let cell = |k: usize| row[k].parse::<f64>().ok();
            match (frame.measured.px[f], frame.true_px[f]) {
                (Some(m), Some(t)) => {
                    let logged = nalgebra::Vector2::new(
                        cell(4).unwrap() - cell(6).unwrap(),
                        cell(5).unwrap() - cell(7).unwrap(),
                    );
                    assert!(
                        (logged - (m - t)).norm() < 2e-6,
                        "step {}, feature {f}",
                        c[0]
                    );
                    checked += 1;
                    largest = largest.max((m - t).norm());
                }
                _ => assert!(
                    cell(4).is_none(),
                    "step {}, feature {f}: logged but not measured",
                    c[0]
                ),
            }
        }
    }
    (checked, largest)
}

/// The ESM tracker of `scene` (a shipped scene made `kind = "esm"`, noise-free unless `noisy`),
/// its goal image taught.
fn esm_tracker(name: &str, noisy: bool) -> (Scene, servo::world::World, EsmTracker) {
    let quiet = if noisy {
        ""
    } else {
        "read_noise = 0.0\nfull_well = 0.0\n"
    };
    let scene = common::shipped(name)
        .with(&format!(
            "[sensor]\nkind = \"esm\"\n{quiet}[noise]\npixel_sigma = 0.0\ndrift_sigma = 0.0\n"
        ))
        .unwrap();
    let SensorKind::Esm(params) = *scene.sensor_kind() else {
        panic!("not an ESM scene")
    };
    let world = scene.world();
    let mut tracker = EsmTracker::new(
        *scene.true_camera(),
        scene.planes(),
        world.features().len(),
        params,
        0.04,
        3,
    );
    tracker.goal_image(&world, scene.world_from_goal());
    (scene, world, tracker)
}

/// ESM on noise-free frames of known motion (random poses about the goal of two shipped
/// scenes, one control period of a random twist, each plane started at its true homography):
/// its features, carried by their plane's aligned homography, against their exact projections
/// in the second frame: median below 0.05 px and 95th percentile below 0.2 px, the issue's
/// accuracy target; and each aligned homography against the true one at the plane's features.
#[test]
fn the_esm_tracker_follows_known_motion_within_a_twentieth_of_a_pixel() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(8);
    let mut errors = vec![];
    for name in [
        "paper-fig4-esm.toml",
        "four-planes.toml",
        "four-planes-lens.toml",
    ] {
        for _ in 0..6 {
            let (scene, world, mut tracker) = esm_tracker(name, false);
            let (start, next) = known_motion(&mut rng, scene.world_from_goal());
            let mut frame = Frame::with_features(world.features().len());
            tracker.measure(&world, &start, &mut frame);
            tracker.measure(&world, &next, &mut frame);
            for (i, plane) in scene.planes().iter().enumerate() {
                let Some(h) = tracker.homography(i) else {
                    continue;
                };
                let truth = tracker.true_homography(i, &next);
                for f in plane.features.clone() {
                    let (Some(m), Some(t)) = (frame.measured.px[f], frame.true_px[f]) else {
                        continue;
                    };
                    errors.push((m - t).norm());
                    // The carried pixel is the aligned homography's image of the goal pixel,
                    // and the true homography carries it onto the exact projection.
                    let goal = world.observe(scene.world_from_goal(), f).unwrap();
                    let carry = |h| tracker.carry(h, &goal).unwrap();
                    assert!((carry(&h) - m).norm() < 1e-9, "feature {f}");
                    assert!((carry(&truth) - t).norm() < 1e-6, "feature {f}");
                }
            }
        }
    }
    assert_within_the_tracking_targets(errors);
}

/// At the goal, on frames with the shipped scene's read and shot noise, the aligned planes
/// stay on the truth: the four well-textured patches' features within 0.05 px, frame after
/// frame. Aligning on the unsmoothed frame fails it (0.10-0.19 px on A, B and D): a bilinear
/// sample's noise variance is four times lower at a cell's centre than on a pixel, which pulls
/// an alignment towards half-pixel shifts.
#[test]
fn noise_does_not_pull_the_esm_alignment_off_the_truth() {
    let (scene, world, mut tracker) = esm_tracker("paper-fig4-esm.toml", true);
    let mut frame = Frame::with_features(world.features().len());
    let goal = *scene.world_from_goal();
    let mut worst = [0.0f64; 5];
    for _ in 0..6 {
        tracker.measure(&world, &goal, &mut frame);
        for (i, plane) in scene.planes().iter().enumerate() {
            assert!(
                matches!(tracker.outcomes()[i], Some(Aligned::Kept { .. })),
                "plane {i}: {:?}",
                tracker.outcomes()[i]
            );
            for f in plane.features.clone() {
                let (m, t) = (frame.measured.px[f].unwrap(), frame.true_px[f].unwrap());
                worst[i] = worst[i].max((m - t).norm());
            }
        }
    }
    assert!(worst[..4].iter().all(|&e| e < 0.05), "{worst:?}");
    // The faint strip E (contrast 0.06) is the least precise, but stays within a pixel.
    assert!(worst[4] < 1.0, "{worst:?}");
}

/// The shipped ESM scene: proposed, pbvs and 2.5d all converge within its 5 mm / 0.3 deg stop,
/// and every logged tracking error is the measured pixel minus the true one the sensor reported;
/// through a distorting lens, proposed converges too.
#[test]
fn an_esm_run_converges_and_logs_its_tracking_error() {
    let dir = tempfile::tempdir().unwrap();
    // A run of `law` on `scene` into `name`, converged: its tracking errors.
    let converged = |scene: &Scene, law: servo::control::LawKind, name: &str| {
        let options = common::run_options(dir.path().join(name));
        let report = servo::experiment::run(scene, law, &options, None).unwrap();
        assert_eq!(
            report.summary.status,
            servo::sim::Status::Converged,
            "{name}: {}",
            report.summary.reason
        );
        report.summary.metrics.tracking.expect("tracking errors")
    };
    let scene = common::shipped("paper-fig4-esm.toml");
    for law in [
        servo::control::LawKind::Proposed,
        servo::control::LawKind::Pbvs,
        servo::control::LawKind::TwoHalfD,
    ] {
        let tracking = converged(&scene, law, &law.to_string());
        assert!(tracking.mean_px < 0.1, "{law}: {tracking:?}");
    }
    let (checked, _) = logged_tracking_errors(&scene, &dir.path().join("proposed"), 40);
    // Through a distorting lens (four-planes-lens: Brown, k1 = -0.28), the warp runs on the
    // rays' pinhole coordinates: the loop converges within 2 mm and 0.2 deg on aligned points.
    let lens = common::shipped("four-planes-lens.toml")
        .with(
            "[sensor]\nkind = \"esm\"\nread_noise = 1.0\nfull_well = 10000.0\n\
             [noise]\npixel_sigma = 0.0\ndrift_sigma = 0.0\n\
             [stop]\ntranslation = 0.002\nrotation_deg = 0.2\n[control]\nmax_steps = 1000\n",
        )
        .unwrap();
    let tracking = converged(&lens, servo::control::LawKind::Proposed, "lens");
    assert!(tracking.final_mean_px < 0.05, "{tracking:?}");
    assert!(checked > 1000, "{checked} measurements checked");
}

/// The shipped scene on images: proposed converges, the same seed gives the same bytes, and
/// every logged tracking error (features.csv) is the measured pixel minus the true one the
/// sensor reported, while the tracks do drift.
#[test]
fn a_textured_run_converges_and_logs_its_tracking_error() {
    let dir = tempfile::tempdir().unwrap();
    let scene = common::shipped("paper-fig4-images.toml");
    let law = servo::control::LawKind::Proposed;
    for d in ["a", "b"] {
        let options = common::run_options(dir.path().join(d));
        let report = servo::experiment::run(&scene, law, &options, None).unwrap();
        assert_eq!(
            report.summary.status,
            servo::sim::Status::Converged,
            "{}",
            report.summary.reason
        );
    }
    let read = |d: &str| std::fs::read(dir.path().join(d).join("features.csv")).unwrap();
    assert_eq!(
        read("a"),
        read("b"),
        "the same scene and seed gave other bytes"
    );
    // `/camera/image` shows the tracker's grey frames (PNG colour type 0), the last one at
    // the final step, never the coloured view of a points scene (type 3, indexed).
    let bytes = std::fs::read(dir.path().join("a/run.mcap")).unwrap();
    let images: Vec<(u64, u8)> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(Result::unwrap)
        .filter(|m| m.channel.topic == "/camera/image")
        .map(|m| {
            let png = m
                .data
                .windows(4)
                .position(|w| w == b"\x89PNG")
                .expect("a PNG");
            (m.log_time, m.data[png + 25])
        })
        .collect();
    let steps = std::fs::read_to_string(dir.path().join("a/steps.csv")).unwrap();
    let final_t: f64 = steps
        .lines()
        .last()
        .unwrap()
        .split(',')
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    assert!(images.len() > 10, "{} images", images.len());
    assert!(images.iter().all(|&(_, colour)| colour == 0), "{images:?}");
    let last_ns = images.last().unwrap().0 as f64;
    assert!(
        (last_ns * 1e-9 - final_t).abs() < 1e-6,
        "last image at {last_ns} ns, run ends at {final_t} s"
    );
    // `servo plot` adds the tracking error, plane by plane, to a run on images.
    let files = servo::plot::plot(&dir.path().join("a"), &Default::default()).unwrap();
    let svg = files
        .iter()
        .find(|f| f.ends_with("tracking-error.svg"))
        .unwrap_or_else(|| panic!("no tracking-error figure in {files:?}"));
    let svg = std::fs::read_to_string(svg).unwrap();
    for text in ["tracking error, plane by plane", "A: median", "E: largest"] {
        assert!(svg.contains(text), "the figure lacks {text:?}");
    }
    // The frames the sensor reports, step by step, against the table.
    let (_, drift) = logged_tracking_errors(&scene, &dir.path().join("a"), 40);
    let text = String::from_utf8(read("a")).unwrap();
    assert!(drift > 0.2, "the tracks did not drift ({drift} px)");
    // summary.json's tracking errors are those of features.csv's rows, and `servo compare`
    // reports them.
    let (mut sum, mut count, mut max) = (0.0, 0u64, 0.0f64);
    let mut last = (u64::MAX, 0.0, 0u64);
    for row in text.lines().skip(1) {
        let c: Vec<&str> = row.split(',').collect();
        let cell = |k: usize| c[k].parse::<f64>().ok();
        let (Some(u), Some(v), Some(ut), Some(vt)) = (cell(4), cell(5), cell(6), cell(7)) else {
            continue;
        };
        let e = (u - ut).hypot(v - vt);
        let step: u64 = c[0].parse().unwrap();
        if step != last.0 {
            last = (step, 0.0, 0);
        }
        (sum, count, max) = (sum + e, count + 1, max.max(e));
        (last.1, last.2) = (last.1 + e, last.2 + 1);
    }
    let summary = servo::log::Summary::read(&dir.path().join("a/summary.json")).unwrap();
    let tracking = summary
        .metrics
        .tracking
        .expect("a run on images has tracking errors");
    for (got, want) in [
        (tracking.mean_px, sum / count as f64),
        (tracking.max_px, max),
        (tracking.final_mean_px, last.1 / last.2 as f64),
    ] {
        assert!(
            (got - want).abs() < 1e-5,
            "{got} against features.csv's {want}"
        );
    }
    assert!(
        tracking.mean_px > 0.01 && tracking.max_px > drift,
        "{tracking:?}"
    );
    let rows = servo::compare::collect(dir.path()).unwrap();
    let header = servo::compare::header(&rows);
    assert_eq!(&header[header.len() - 3..], servo::compare::TRACKING);
    let table = servo::compare::text_table(&rows);
    assert!(
        table.contains(&format!("{:.4}", tracking.mean_px)),
        "{table}"
    );
}

/// The image mode's fields, each refused with its location and what to do.
#[test]
fn the_image_fields_are_refused_where_they_are_wrong() {
    let base = |extra: &str| common::scene_text("position = [0.0, 0.0, -0.1]", extra);
    let cases = [
        ("[sensor]\nkind = \"cameras\"\n", "unknown sensor"),
        (
            "[sensor]\nkind = \"klt\"\nwindow_px = 20\n",
            "sensor.window_px",
        ),
        ("[sensor]\nkind = \"klt\"\nlevels = 0\n", "sensor.levels"),
        (
            "[sensor]\nkind = \"klt\"\nfeatures = \"sift\"\n",
            "unknown feature source",
        ),
        (
            "[sensor]\nkind = \"klt\"\n[noise]\npixel_sigma = 0.5\n",
            "noise.pixel_sigma",
        ),
        (
            "[sensor]\nkind = \"klt\"\ngain_amplitude = 1.5\n",
            "sensor.gain_amplitude",
        ),
        (
            "[sensor]\nkind = \"klt\"\nfeatures = \"detected\"\n",
            "remove this plane's features",
        ),
        (
            "[sensor]\nkind = \"esm\"\nlevels = 4\n",
            "levels is the klt tracker's",
        ),
        (
            "[sensor]\nkind = \"klt\"\npixels_per_plane = 500\n",
            "pixels_per_plane is the esm tracker's",
        ),
        (
            "[sensor]\nkind = \"esm\"\npixels_per_plane = 10\n",
            "sensor.pixels_per_plane",
        ),
        (
            "[sensor]\nkind = \"esm\"\nmin_correlation = 1.0\n",
            "sensor.min_correlation",
        ),
        (
            "[sensor]\nkind = \"esm\"\nmin_visible = 0.0\n",
            "sensor.min_visible",
        ),
        (
            "[sensor]\nkind = \"esm\"\n[noise]\ndrift_sigma = 0.1\n",
            "noise.drift_sigma",
        ),
    ];
    for (extra, want) in cases {
        let why = common::refusal(&base(extra));
        assert!(why.contains(want), "{extra}: {why}");
    }
    let texture = |t: &str| {
        common::scene_text("position = [0.0, 0.0, -0.1]", "").replacen(
            "features = { grid = [4, 4] }",
            &format!("features = {{ grid = [4, 4] }}\ntexture = {t}"),
            1,
        )
    };
    for (t, want) in [
        (
            r#"{ pattern = "stripes", scale_m = 0.01 }"#,
            "unknown pattern",
        ),
        (r#"{ pattern = "noise" }"#, "needs scale_m"),
        (
            r#"{ pattern = "noise", scale_m = 0.01, contrast = 2.0 }"#,
            "plane[0].texture.contrast",
        ),
        (r#"{ image = "x.png", pattern = "noise" }"#, "not both"),
        (r#"{ image = "x.png" }"#, "needs size_m"),
        (
            r#"{ image = "missing.png", size_m = [0.1, 0.1] }"#,
            "cannot read the texture",
        ),
    ] {
        let why = common::refusal(&texture(t));
        assert!(why.contains(want), "{t}: {why}");
    }
}

/// An image texture read from a PNG next to the scene file: its grey levels on the plane.
#[test]
fn an_image_texture_is_read_relative_to_the_scene_file() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (40u32, 32u32);
    let luma: Vec<u8> = (0..w * h).map(|k| ((k * 37) % 251) as u8).collect();
    {
        let file = std::fs::File::create(dir.path().join("wall.png")).unwrap();
        let mut e = png::Encoder::new(file, w, h);
        e.set_color(png::ColorType::Grayscale);
        e.write_header().unwrap().write_image_data(&luma).unwrap();
    }
    let text = fronto_parallel(800.0, r#"{ image = "wall.png", size_m = [0.05, 0.04] }"#);
    std::fs::write(dir.path().join("flat.toml"), &text).unwrap();
    let scene = Scene::load(&dir.path().join("flat.toml")).unwrap();
    match &scene.planes()[0].texture {
        servo::model::Texture::Image {
            luma: read,
            width,
            height,
            ..
        } => {
            assert_eq!((*width, *height), (w, h));
            assert_eq!(&read[..], &luma[..]);
        }
        other => panic!("{other:?}"),
    }
    // A file that is not a PNG is refused where it is named.
    std::fs::write(dir.path().join("wall.png"), b"not a png").unwrap();
    let why = Scene::load(&dir.path().join("flat.toml"))
        .unwrap_err()
        .to_string();
    assert!(
        why.contains("plane[0].texture.image") && why.contains("not a PNG"),
        "{why}"
    );
}

/// The photometric chain, each effect against its own definition on `paper-fig4`'s view:
/// the gain scales every pixel, read and shot noise have their variances, the defocus is the
/// Gaussian convolution, and motion blur is the mean of the renders along the motion.
#[test]
fn each_photometric_effect_is_what_it_says() {
    let scene = common::shipped("paper-fig4.toml");
    let (w, h) = (640usize, 480usize);
    let pose = *scene.world_from_goal();
    let shoot = |p: Photometric, pose: &Pose, previous: Option<&Pose>, t: f64| {
        let mut camera = Camera::new(*scene.true_camera(), scene.planes(), p, 9);
        let mut out = vec![0u8; w * h];
        camera.shoot(pose, previous, t, 0.04, &mut out);
        out
    };
    let clean = shoot(Photometric::default(), &pose, None, 0.0);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    // Gain 1 + a sin(2 pi t / T) at t = T / 4: 1 + a.
    let gain = Photometric {
        gain_amplitude: 0.3,
        gain_period_s: 2.0,
        ..Default::default()
    };
    let bright = shoot(gain, &pose, None, 0.5);
    for (b, c) in bright.iter().zip(&clean) {
        let want = (*c as f64 * 1.3).min(255.0);
        assert!(
            (*b as f64 - want).abs() <= 0.5 * 1.3 + 0.5 + 1e-9,
            "{b} vs {want}"
        );
    }
    // Read noise alone: the differences' standard deviation is read_noise (within 2% over
    // 300,000 pixels, away from the clamps); with shot noise, the variance grows by E 255 / N.
    let spread = |p: Photometric| {
        let noisy = shoot(p, &pose, None, 0.0);
        let d: Vec<(f64, f64)> = noisy
            .iter()
            .zip(&clean)
            .filter(|(_, &c)| (20..=235).contains(&c))
            .map(|(&n, &c)| (n as f64 - c as f64, c as f64))
            .collect();
        let m = mean(&d.iter().map(|x| x.0).collect::<Vec<_>>());
        let var = mean(&d.iter().map(|x| (x.0 - m) * (x.0 - m)).collect::<Vec<_>>());
        (m, var, mean(&d.iter().map(|x| x.1).collect::<Vec<_>>()))
    };
    let read = Photometric {
        read_noise: 3.0,
        ..Default::default()
    };
    let (m, var, _) = spread(read);
    // The 8-bit rounding of both adds 1/12 + 1/12 at most; the noise's variance is 9.
    assert!(
        m.abs() < 0.05 && (var - 9.0).abs() < 0.03 * 9.0 + 1.0 / 6.0,
        "{m} {var}"
    );
    let shot = Photometric {
        full_well: 2000.0,
        ..Default::default()
    };
    let (m, var, signal) = spread(shot);
    let want = signal * 255.0 / 2000.0;
    assert!(
        m.abs() < 0.05 && (var - want).abs() < 0.04 * want + 1.0 / 6.0,
        "{var} vs {want}"
    );
    // Defocus: the separable Gaussian of sigma 1.5 px (radius 5), at pixels away from the
    // image border, against a direct 2D convolution of the clean irradiance's 8-bit image.
    let sigma = 1.5;
    let blurred = shoot(
        Photometric {
            defocus_sigma_px: sigma,
            ..Default::default()
        },
        &pose,
        None,
        0.0,
    );
    let weights: Vec<f64> = (-5i64..=5)
        .map(|x| (-(x * x) as f64 / (2.0 * sigma * sigma)).exp())
        .collect();
    let total: f64 = weights.iter().sum();
    for (i, j) in [
        (100usize, 100usize),
        (320, 240),
        (200, 300),
        (500, 150),
        (420, 400),
    ] {
        let mut sum = 0.0;
        for (a, wa) in weights.iter().enumerate() {
            for (b, wb) in weights.iter().enumerate() {
                sum += wa * wb * clean[(j + b - 5) * w + i + a - 5] as f64;
            }
        }
        let want = sum / (total * total);
        assert!(
            (blurred[j * w + i] as f64 - want).abs() <= 1.0,
            "({i}, {j}): {} vs {want}",
            blurred[j * w + i]
        );
    }
    // Motion blur over the whole period, 4 samples: the mean of the renders at the poses
    // 0, 1/3, 2/3 and all of the way along the twist (both ends of the exposure).
    let twist = Twist::from_array([0.2, -0.1, 0.1, 0.3, 0.2, -0.4]);
    let next = pose * exp_se3(&(twist * 0.04));
    let smeared = shoot(
        Photometric {
            exposure_s: 0.04,
            blur_samples: 4,
            ..Default::default()
        },
        &next,
        Some(&pose),
        0.0,
    );
    let renders: Vec<Vec<u8>> = [0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0]
        .iter()
        .map(|s| {
            shoot(
                Photometric::default(),
                &(pose * exp_se3(&(twist * (0.04 * s)))),
                None,
                0.0,
            )
        })
        .collect();
    let off = (0..w * h)
        .filter(|&k| {
            let want = renders.iter().map(|r| r[k] as f64).sum::<f64>() / 4.0;
            (smeared[k] as f64 - want).abs() > 1.0
        })
        .count();
    assert_eq!(
        off, 0,
        "{off} pixels are not the mean of the renders along the motion"
    );
}

/// A batch on images has each run's tracking errors in `runs.csv`, after the metrics, exactly
/// its `summary.json`'s `metrics.tracking`; two shards merge to the whole batch's tables.
#[test]
fn a_batch_on_images_tables_its_tracking_errors() {
    let scene = common::shipped("paper-fig4-images.toml")
        .with("[control]\nmax_steps = 12")
        .unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let options = |out: std::path::PathBuf, shard: (u64, u64)| servo::batch::BatchOptions {
        runs: 3,
        laws: vec![servo::control::LawKind::Proposed.into()],
        shard,
        logs: servo::batch::Logs::Summary,
        ..common::batch_options(out)
    };
    let whole = tmp.path().join("whole");
    servo::batch::run_batch(&scene, &options(whole.clone(), (1, 1)), None).unwrap();
    let text = std::fs::read_to_string(whole.join("runs.csv")).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let first = header
        .iter()
        .position(|h| *h == "mean_tracking_error_px")
        .expect("the tracking columns");
    assert_eq!(
        header[first..first + 3],
        [
            "mean_tracking_error_px",
            "max_tracking_error_px",
            "final_tracking_error_px"
        ]
    );
    assert_eq!(header[first - 1], "max_twist_jump_w", "after the metrics");
    let rows = servo::batch::read_runs(&whole.join("runs.csv")).unwrap();
    assert_eq!(rows.len(), 3);
    for (row, line) in rows.iter().zip(text.lines().skip(1)) {
        let summary: serde_json::Value = serde_json::from_slice(
            &std::fs::read(servo::batch::run_dir(&whole, row.run, "proposed").join("summary.json"))
                .unwrap(),
        )
        .unwrap();
        let tracking = &summary["metrics"]["tracking"];
        let cells: Vec<&str> = line.split(',').collect();
        for (k, key) in ["mean_px", "max_px", "final_mean_px"].iter().enumerate() {
            let want = tracking[key].as_f64().expect("a tracking error");
            assert!(want > 0.0 && want < 20.0, "{key}: {want}");
            assert_eq!(
                cells[first + k].parse::<f64>().unwrap(),
                want,
                "run {}",
                row.run
            );
            assert_eq!(row.tracking.unwrap()[k], Some(want));
        }
    }
    let shards: Vec<std::path::PathBuf> = (1..=2)
        .map(|k| tmp.path().join(format!("shard{k}")))
        .collect();
    for (k, dir) in shards.iter().enumerate() {
        servo::batch::run_batch(&scene, &options(dir.clone(), (k as u64 + 1, 2)), None).unwrap();
    }
    let merged = tmp.path().join("merged");
    servo::batch::merge(&shards, &merged, false, false).unwrap();
    for f in ["runs.csv", "aggregate.csv"] {
        assert_eq!(
            std::fs::read(whole.join(f)).unwrap(),
            std::fs::read(merged.join(f)).unwrap(),
            "{f}"
        );
    }
}

/// The images issue's targets for a tracker on noise-free known motion: more than 300 tracked
/// positions, their median error below 0.05 px and their 95th percentile below 0.2 px.
fn assert_within_the_tracking_targets(mut errors: Vec<f64>) {
    errors.sort_by(f64::total_cmp);
    let (median, p95) = (errors[errors.len() / 2], errors[errors.len() * 95 / 100]);
    assert!(errors.len() > 300, "{} tracks", errors.len());
    assert!(
        median < 0.05 && p95 < 0.2,
        "median {median:.4} px, p95 {p95:.4} px"
    );
}
