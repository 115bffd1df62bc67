//! Lens distortion (`[camera] distortion`, `[calibration] distortion`): the forward models
//! against OpenCV's, their inversion, the scene's refusals, and the loop's correction of the
//! measurements with the believed lens.

use crate::common;
use nalgebra::Vector3;
use servo::control::{ControlError, Controller, Diagnostics, Observation};
use servo::geometry::{Brown, Distortion, Fisheye, Intrinsics, Normalized, Pixel, Pose, Twist};
use servo::model::TrueCamera;
use servo::scene::Scene;

fn intrinsics(fx: f64, fy: f64, cx: f64, cy: f64) -> Intrinsics {
    Intrinsics {
        width: 640,
        height: 480,
        fx,
        fy,
        cx,
        cy,
    }
}

/// Every pixel of OpenCV 4.10's `projectPoints` (brown) and `fisheye::projectPoints` over 5
/// lenses x 24 points (tests/servo/data/opencv_distortion.py made the table) is servo's
/// within 1e-9 px.
#[test]
fn the_models_image_points_where_opencv_does() {
    let table = include_str!("data/opencv-distortion.csv");
    let mut rows = 0;
    for line in table.lines().skip(1) {
        let (model, rest) = line.split_once(',').unwrap();
        let v: Vec<f64> = rest.split(',').map(|x| x.parse().unwrap()).collect();
        let lens = match model {
            "brown" => Distortion::Brown(Brown {
                k1: v[0],
                k2: v[1],
                k3: v[2],
                p1: v[4],
                p2: v[5],
            }),
            "fisheye" => Distortion::Fisheye(Fisheye {
                k1: v[0],
                k2: v[1],
                k3: v[2],
                k4: v[3],
            }),
            other => panic!("model {other}"),
        };
        let camera = TrueCamera::with_lens(intrinsics(v[6], v[7], v[8], v[9]), Some(lens));
        let px = camera.image_of(&Vector3::new(v[10], v[11], v[12])).unwrap();
        let err = (px - Pixel::new(v[13], v[14])).norm();
        assert!(err < 1e-9, "{line}: {px} ({err:e} px)");
        rows += 1;
    }
    assert_eq!(rows, 120);
}

/// Strong lenses of both models, each accepted by a scene (invertible over its image).
fn strong_lenses() -> [(&'static str, Distortion); 4] {
    [
        (
            "model = \"brown\", k1 = -0.4, k2 = 0.25, k3 = -0.08, p1 = -0.002, p2 = 0.003",
            Distortion::Brown(Brown {
                k1: -0.4,
                k2: 0.25,
                k3: -0.08,
                p1: -0.002,
                p2: 0.003,
            }),
        ),
        (
            "model = \"brown\", k1 = 0.3, k2 = 0.1, p1 = 0.004",
            Distortion::Brown(Brown {
                k1: 0.3,
                k2: 0.1,
                p1: 0.004,
                ..Brown::default()
            }),
        ),
        (
            "model = \"fisheye\", k1 = 0.12, k2 = -0.08, k3 = 0.03, k4 = -0.005",
            Distortion::Fisheye(Fisheye {
                k1: 0.12,
                k2: -0.08,
                k3: 0.03,
                k4: -0.005,
            }),
        ),
        (
            "model = \"fisheye\", k1 = -0.3, k2 = 0.1",
            Distortion::Fisheye(Fisheye {
                k1: -0.3,
                k2: 0.1,
                ..Fisheye::default()
            }),
        ),
    ]
}

fn lens_scene(camera_lens: &str, extra: &str) -> Scene {
    let text = common::scene_text("position = [0.05, -0.03, -0.2]", extra).replace(
        "cy = 240.0\n",
        &format!("cy = 240.0\ndistortion = {{ {camera_lens} }}\n"),
    );
    common::parse(&text)
}

/// Over the whole image (a pixel every 4 in each direction, the border included), a pixel's
/// ray imaged again lands on the pixel within 1e-9 px, cold-started from the pixel itself; and
/// a pinhole point distorted and inverted again is the point within 1e-9 px.
#[test]
fn the_inversion_round_trips_within_a_nanopixel_over_the_image() {
    for (toml, lens) in strong_lenses() {
        let scene = lens_scene(toml, "");
        let camera = *scene.true_camera();
        assert_eq!(camera.lens(), Some(&lens), "{toml}");
        let mut worst: f64 = 0.0;
        for j in (0..=480).step_by(4) {
            for i in (0..=640).step_by(4) {
                let px = Pixel::new(i as f64, j as f64);
                let ray = camera.ray_of(&px).unwrap_or_else(|| panic!("{toml}: {px}"));
                let back = camera.image_of(&Vector3::new(ray.x, ray.y, 1.0)).unwrap();
                worst = worst.max((back - px).norm());
                // The other way: the pinhole point, distorted, inverted from afar.
                let distorted = lens.distort(&ray);
                let again = lens
                    .undistort(&distorted, &Normalized::new(0.0, 0.0))
                    .unwrap();
                worst = worst.max(800.0 * (again - ray).norm());
            }
        }
        assert!(worst < 1e-9, "{toml}: {worst:e} px");
    }
}

#[test]
fn a_broken_lens_gives_its_located_error() {
    let camera = |lens: &str| {
        common::scene_text("position = [0.05, -0.03, -0.2]", "").replace(
            "cy = 240.0\n",
            &format!("cy = 240.0\ndistortion = {{ {lens} }}\n"),
        )
    };
    let calibration = |lens: &str| {
        common::scene_text(
            "position = [0.05, -0.03, -0.2]",
            &format!("[calibration]\ndistortion = {{ {lens} }}"),
        )
    };
    for (text, want) in [
        (
            camera("model = \"kannala\""),
            "camera.distortion.model: expected \"brown\", \"fisheye\" or \"none\", got \"kannala\"",
        ),
        (
            camera("model = \"brown\", k4 = 0.1"),
            "camera.distortion.k4: model \"brown\" has no coefficient k4 (it takes k1, k2, k3, p1, p2)",
        ),
        (
            camera("model = \"fisheye\", p1 = 0.1"),
            "camera.distortion.p1: model \"fisheye\" has no coefficient p1 (it takes k1, k2, k3, k4)",
        ),
        (
            camera("model = \"brown\", k1 = nan"),
            "camera.distortion.k1: expected a finite number, got NaN",
        ),
        (
            camera("model = \"brown\", k1 = -1.0"),
            "camera.distortion: this brown lens folds over inside the image",
        ),
        (
            camera("model = \"brown\", p1 = 0.4"),
            "camera.distortion: this brown lens cannot be inverted at pixel",
        ),
        (
            calibration("model = \"fisheye\", k1 = -0.9"),
            "calibration.distortion: this fisheye lens folds over inside the image",
        ),
        (camera("k1 = 0.1"), "missing field `model`"),
    ] {
        let got = common::refusal(&text);
        assert!(got.contains(want), "{got}\n  wanted {want}");
    }
}

/// A law that records what it reads and commands nothing.
#[derive(Default)]
struct Reader(Vec<Vec<Option<Pixel>>>, Vec<Option<Pixel>>);

impl Controller for Reader {
    fn compute(&mut self, obs: &Observation, _: &mut Diagnostics) -> Result<Twist, ControlError> {
        self.0.push(obs.measured.px.clone());
        self.1 = obs.goal_px.to_vec();
        Ok(Twist::zeros())
    }
}

/// What a law reads is the sensor's pixel corrected with the believed lens and intrinsics,
/// `K_b D_b^-1(K_b^-1 u)`, whatever the truth: here a true brown lens believed a fisheye with
/// other intrinsics, the correction computed independently by a cold-started inversion, at every
/// step of tracks that move by noise and jump by outliers (the warm starts' two cases).
#[test]
fn a_law_reads_the_pixels_corrected_with_the_believed_lens() {
    let s = lens_scene(
        strong_lenses()[0].0,
        "[noise]\npixel_sigma = 0.3\nseed = 3\noutlier_rate = 0.2\noutlier_radius_px = 40.0\n\
         [control]\nmax_steps = 31\n\
         [calibration]\nfx_error = 0.1\ncx_error = 12.0\n\
         distortion = { model = \"fisheye\", k1 = -0.05, k2 = 0.01 }",
    );
    let believed = *s.believed_camera();
    let lens = *believed.lens().unwrap();
    let mut law = Reader::default();
    let mut raw = Raw(Vec::new(), Vec::new());
    servo::sim::run(&s, &mut law, &mut raw, None).unwrap();
    let correct = |px: &Pixel| {
        let d = believed.to_normalized(px);
        believed.to_pixel(&lens.undistort(&d, &d).unwrap())
    };
    assert_eq!(law.0.len(), 30);
    let mut checked = 0;
    for (read, sensed) in law.0.iter().zip(&raw.0) {
        for (r, m) in read.iter().zip(sensed) {
            assert_eq!(r.is_some(), m.is_some());
            if let (Some(r), Some(m)) = (r, m) {
                let want = correct(m);
                assert!((*r - want).norm() < 1e-9, "{r} vs {want}");
                assert!((*r - *m).norm() > 1e-3, "uncorrected");
                checked += 1;
            }
        }
    }
    for (r, g) in law.1.iter().zip(&raw.1) {
        assert!((r.unwrap() - correct(&g.unwrap())).norm() < 1e-9);
    }
    assert!(checked > 600, "{checked}");
}

/// The sensor's measured pixels and goal image, by step.
struct Raw(Vec<Vec<Option<Pixel>>>, Vec<Option<Pixel>>);

impl servo::sim::Recorder for Raw {
    fn record(&mut self, rec: &servo::sim::StepRecord) -> std::io::Result<()> {
        self.0.push(rec.frame.measured.px.clone());
        self.1 = rec.goal_px.to_vec();
        Ok(())
    }
}

/// The camera pose of every row.
struct Poses(Vec<Pose>);

impl servo::sim::Recorder for Poses {
    fn record(&mut self, rec: &servo::sim::StepRecord) -> std::io::Result<()> {
        self.0.push(*rec.world_from_camera);
        Ok(())
    }
}

/// A lens the law knows exactly changes nothing but rounding: noise-free, every feature in
/// view, each law's path through a strongly distorting lens (each model) is its path through
/// a pinhole within 1e-9 m and 1e-9 rad at every step. (The proposed law's reference point is
/// set: the grid's features nearest the principal point tie, and rounding would pick one.)
#[test]
fn a_lens_known_exactly_is_a_pinhole_to_the_laws() {
    let fixed = "[control]\nreference_feature = 21";
    let pinhole = common::parse(&common::scene_text("position = [0.05, -0.03, -0.2]", fixed));
    for law in ["pbvs", "proposed", "2.5d", "ibvs"] {
        let kind: servo::control::LawKind = law.parse().unwrap();
        let path = |s: &Scene| {
            let mut c = servo::control::make_controller(kind, &s.setup());
            let mut poses = Poses(Vec::new());
            let out = servo::sim::run(s, c.as_mut(), &mut poses, None).unwrap();
            (out.status, poses.0)
        };
        let (status, want) = path(&pinhole);
        assert_eq!(status, servo::sim::Status::Converged, "{law}");
        for (toml, _) in [strong_lenses()[0], strong_lenses()[2]] {
            let (got_status, got) = path(&lens_scene(toml, fixed));
            assert_eq!(got_status, status, "{law} {toml}");
            assert_eq!(got.len(), want.len(), "{law} {toml}");
            for (k, (a, b)) in got.iter().zip(&want).enumerate() {
                let (dp, dr) = (
                    (a.translation.vector - b.translation.vector).norm(),
                    a.rotation.angle_to(&b.rotation),
                );
                assert!(
                    dp < 1e-9 && dr < 1e-9,
                    "{law} {toml} step {k}: {dp:e} m {dr:e} rad"
                );
            }
        }
    }
}
