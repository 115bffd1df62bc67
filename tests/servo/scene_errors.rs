//! Broken scene files, each with the exact error it must produce: file, line, column, field,
//! and what is wrong. Never a panic.

use crate::common;

use servo::scene::Scene;
use std::path::Path;

/// Replaces `from` (which must occur) in the base scene.
fn edit(from: &str, to: &str) -> String {
    let base = common::scene_text("position = [0.1, 0.0, -0.3]", "");
    assert!(
        base.contains(from),
        "test bug: {from:?} not in the base scene"
    );
    base.replacen(from, to, 1)
}

fn error(text: &str) -> String {
    match Scene::parse(Path::new("bad.toml"), text) {
        Ok(_) => panic!("scene accepted:\n{text}"),
        Err(e) => {
            let full = e.to_string();
            full.lines().next().unwrap().to_string()
        }
    }
}

#[test]
fn each_broken_scene_gives_its_error() {
    let cases: Vec<(String, &str)> = vec![
        (edit("fx = 800.0", "fxx = 800.0"), "bad.toml:6:1: unknown field `fxx`"),
        (edit("fx = 800.0", "fx = \"800\""), "bad.toml:6:6: camera.fx: invalid type: string \"800\", expected f64"),
        (edit("features = { grid = [4, 4] }", "features = { grid = [4, 4.5] }"), "bad.toml:17:25: plane[0].features.grid[1]: invalid type: floating point `4.5`, expected u32"),
        (edit("fx = 800.0", "fx = -800.0"), "bad.toml:6:6: camera.fx: must be positive, got -800"),
        (edit("fy = 800.0", "fy = 0.0"), "bad.toml:7:6: camera.fy: must be positive, got 0"),
        (edit("features = { grid = [4, 4] }", "features = { grid = [100000, 100000] }"), "bad.toml:17:21: plane[0].features.grid: 10000000000 features on one plane; at most 10000 (a servo loop tracks tens to hundreds a plane)"),
        (edit("features = { grid = [4, 4] }", "features = { random = 200000 }"), "bad.toml:17:23: plane[0].features.random: 200000 features on one plane; at most 10000 (a servo loop tracks tens to hundreds a plane)"),
        (format!("{}\n[control]\ndt = 1e308\n", edit("fx = 800.0", "fx = 800.0")), "bad.toml:25:6: control.dt: a control period of at most 1 s, got 1e308 s"),
        (edit("fx = 800.0", "fx = nan"), "bad.toml:6:6: camera.fx: expected a finite number, got NaN"),
        (edit("cx = 320.0", "cx = inf"), "bad.toml:8:6: camera.cx: expected a finite number, got inf"),
        (edit("width = 640", "width = 0"), "bad.toml:4:9: camera.width: must be a positive number of pixels"),
        // Audit items 13 and 14: ranges whose sampling, or whose derived speed limit, overflows.
        (format!("{}\n[batch]\nposition_box = [1e308, 1e308, 1e308]\n", edit("fx = 800.0", "fx = 800.0")), "bad.toml:25:17: batch.position_box[0]: at most 1000000 m, got 1e308"),
        (format!("{}\n[control]\ndesired_depth = 1e308\n", edit("fx = 800.0", "fx = 800.0")), "bad.toml:25:17: control.desired_depth: at most 1000000 m, got 1e308"),
        // Audit item 19: a polygon too far away to compute with is named for that, not "not convex".
        (edit("[-0.3, -0.2, 1.0], [0.0, -0.2, 1.1]", "[-0.3, -0.2, 1e150], [0.0, -0.2, 1.1]"), "bad.toml:16:13: plane[0].vertices[0]: coordinates within 1000000 m of the origin, got 1e150"),
        // Audit item 9: a camera servo cannot render is refused, not run into an abort.
        (edit("width = 640", "width = 4294967295"), "bad.toml:4:9: camera.width: at most 8192 pixels, got 4294967295"),
        (edit("width = 640", "width = 40000"), "bad.toml:4:9: camera.width: at most 8192 pixels, got 40000"),
        (edit("width = 640\nheight = 480", "width = 8000\nheight = 8000"), "bad.toml:5:10: camera.height: 8000 x 8000 = 64000000 pixels, more than the 16777216 servo renders"),
        (
            edit("[0.0, -0.2, 1.1], [0.0, 0.2, 1.1]", "[0.0, -0.2, 1.1], [-0.15, 0.0, 1.05], [0.0, 0.2, 1.1]"),
            "bad.toml:16:12: plane[0].vertices: the polygon is not convex",
        ),
        (
            edit("vertices = [[-0.3, -0.2, 1.0], [0.0, -0.2, 1.1], [0.0, 0.2, 1.1], [-0.3, 0.2, 1.0]]", "vertices = [[-0.3, -0.2, 1.0], [0.0, -0.2, 1.1]]"),
            "bad.toml:16:12: plane[0].vertices: a polygon needs at least 3 vertices, got 2",
        ),
        (
            edit("[0.0, 0.2, 1.1], [-0.3, 0.2, 1.0]]", "[0.0, 0.2, 1.1], [-0.3, 0.2, 1.05]]"),
            "bad.toml:16:12: plane[0].vertices: the vertices are not coplanar: a vertex lies",
        ),
        (
            edit("vertices = [[-0.3, -0.2, 1.0], [0.0, -0.2, 1.1], [0.0, 0.2, 1.1], [-0.3, 0.2, 1.0]]", "vertices = [[0.0, 0.0, 1.0], [0.1, 0.0, 1.0], [0.2, 0.0, 1.0]]"),
            "bad.toml:16:12: plane[0].vertices: the vertices are collinear or repeated",
        ),
        (
            edit("features = { grid = [4, 4] }", "features = { points = [[-0.2, 0.0, 1.5], [-0.1, 0.0, 1.0], [-0.2, 0.1, 1.0], [-0.1, 0.1, 1.0]] }"),
            "bad.toml:17:24: plane[0].features.points[0]: the point lies",
        ),
        (
            edit("features = { grid = [4, 4] }", "features = { points = [[-0.2, 0.0, 1.0333333333333333], [-0.1, 0.0, 1.0666666666666667], [-0.2, 0.1, 1.0333333333333333]] }"),
            "bad.toml:17:12: plane[0].features: plane \"A\" has 3 feature(s); a homography needs at least 4",
        ),
        (
            edit("features = { grid = [4, 4] }", "features = { grid = [1, 2] }"),
            "bad.toml:17:12: plane[0].features: plane \"A\" has 2 feature(s)",
        ),
        (
            edit("features = { grid = [4, 4] }", "features = { hexagon = 4 }"),
            "bad.toml:17:14: plane[0].features: unknown variant `hexagon`, expected one of `grid`, `random`, `points`",
        ),
        (edit("name = \"B\"", "name = \"A\""), "bad.toml:19:8: plane[1].name: plane name \"A\" is already used by plane[0]"),
        (edit("position = [0.1, 0.0, -0.3]", "position = [0.1, 0.0, -0.3]\nlook_at = [0.1, 0.0, -0.3]"), "bad.toml:14:11: start.look_at: look_at must differ from position"),
        (
            edit("position = [0.1, 0.0, -0.3]", "position = [0.1, 0.0, -0.3]\ntheta_u_deg = [0.0, 180.0, 0.0]"),
            "bad.toml:12:1: start: the start camera sees no plane",
        ),
        (
            edit("[goal]\nposition = [0.0, 0.0, 0.0]", "[goal]\nposition = [0.0, 0.0, 0.0]\ntheta_u_deg = [0.0, 30.0, 0.0]"),
            "bad.toml:15:1: plane[0]: the goal camera sees 0 of the 16 features of plane \"A\"",
        ),
        (edit("[[plane]]\nname = \"A\"", "[control]\nlaw = \"magic\"\n[[plane]]\nname = \"A\""), "bad.toml:15:7: control.law: unknown law \"magic\"; expected one of: pbvs-oracle, proposed, pbvs, 2.5d, single-plane, ibvs, virtual-parallax"),
        (edit("[[plane]]\nname = \"A\"", "[control]\ndt = -0.1\n[[plane]]\nname = \"A\""), "bad.toml:15:6: control.dt: must be positive, got -0.1"),
        (edit("[[plane]]\nname = \"A\"", "[noise]\npixel_sigma = -1.0\n[[plane]]\nname = \"A\""), "bad.toml:15:15: noise.pixel_sigma: must be zero or positive, got -1"),
        (edit("[[plane]]\nname = \"A\"", "[stop]\ntranslation = -1e-3\n[[plane]]\nname = \"A\""), "bad.toml:15:15: stop.translation: must be zero or positive, got -0.001"),
        (edit("position = [0.1, 0.0, -0.3]", "position = [0.1, 0.0]"), "bad.toml:13:12: start.position: invalid length 2, expected an array of length 3"),
        (edit("[camera]", "[camera"), "bad.toml:3:8: invalid table header"),
        (edit("name = \"test\"", "name = \"../up\""), "bad.toml:2:8: name: \"../up\" has '/': use ASCII letters, digits, '-', '_' or '.'"),
        (edit("name = \"test\"", "name = \"my scene, v2\""), "bad.toml:2:8: name: \"my scene, v2\" has ' ': use ASCII letters, digits, '-', '_' or '.'"),
        (edit("name = \"test\"", "name = \"a\\u0000b\""), "bad.toml:2:8: name: \"a\\0b\" has '\\0': use ASCII letters, digits, '-', '_' or '.'"),
        (edit("name = \"test\"", "name = \"-rf\""), "bad.toml:2:8: name: \"-rf\" must not begin with '-' or '.'"),
        (edit("name = \"test\"", &format!("name = \"{}\"", "x".repeat(300))), "bad.toml:2:8: name: must have 1 to 64 characters, got 300"),
        (
            edit("position = [0.1, 0.0, -0.3]", "position = [0.1, 0.0, -0.3]\ntheta_u_deg = [0.0, 0.0, 0.0]\nlook_at = [0.0, 0.0, 1.0]"),
            "bad.toml:15:11: start.look_at: give either theta_u_deg or look_at, not both",
        ),
        (
            edit("position = [0.1, 0.0, -0.3]", "position = [0.1, 0.0, -0.3]\nup = [0.0, -1.0, 0.0]"),
            "bad.toml:14:6: start.up: up goes with look_at",
        ),
        (
            edit("position = [0.1, 0.0, -0.3]", "position = [0.1, 0.0, -0.3]\nlook_at = [0.1, 0.0, 1.0]\nup = [0.0, 0.0, 1.0]"),
            "bad.toml:14:11: start.look_at: up is parallel to the viewing direction",
        ),
        (
            edit("[goal]\nposition = [0.0, 0.0, 0.0]", "[goal]\nposition = [-0.15, 0.0, 1.05]"),
            "bad.toml:16:12: plane[0].vertices: the goal camera lies in the plane of \"A\"",
        ),
        (
            edit("features = { grid = [4, 4] }", "features = { grid = [0, 4] }"),
            "bad.toml:17:21: plane[0].features.grid: grid needs at least one point along each side",
        ),
        (
            edit("[[plane]]\nname = \"A\"", "[control]\nreference_feature = 40\n[[plane]]\nname = \"A\""),
            "bad.toml:15:21: control.reference_feature: feature 40 does not exist: the scene has 32",
        ),
        (edit("[[plane]]\nname = \"A\"", "[control]\nmax_steps = 0\n[[plane]]\nname = \"A\""), "bad.toml:15:13: control.max_steps: must be at least 1"),
        (edit("[[plane]]\nname = \"A\"", "[control]\ngain_xy = -1.0\n[[plane]]\nname = \"A\""), "bad.toml:15:11: control.gain_xy: must be positive, got -1"),
        (edit("[[plane]]\nname = \"A\"", "[control]\nswitch_det = -0.5\n[[plane]]\nname = \"A\""), "bad.toml:15:14: control.switch_det: must be zero or positive, got -0.5"),
        (edit("[[plane]]\nname = \"A\"", "[weights]\ndet_sigma = 0.0\n[[plane]]\nname = \"A\""), "bad.toml:15:13: weights.det_sigma: must be positive, got 0"),
        (edit("[[plane]]\nname = \"A\"", "[weights]\nmax_bases = 0\n[[plane]]\nname = \"A\""), "bad.toml:15:13: weights.max_bases: must be at least 1"),
        (edit("[[plane]]\nname = \"A\"", "[vision]\nestimator = \"best\"\n[[plane]]\nname = \"A\""), "bad.toml:15:13: vision.estimator: unknown variant `best`, expected one of `joint`, `fused`, `filtered`"),
        (edit("[[plane]]\nname = \"A\"", "[vision]\nfilter_pixel_sigma = 0.0\n[[plane]]\nname = \"A\""), "bad.toml:15:22: vision.filter_pixel_sigma: must be positive, got 0"),
        (edit("[[plane]]\nname = \"A\"", "[vision]\nfilter_drift_sigma = -1.0\n[[plane]]\nname = \"A\""), "bad.toml:15:22: vision.filter_drift_sigma: must be zero or positive, got -1"),
        (edit("[[plane]]\nname = \"A\"", "[vision]\nfilter_start_images = -1\n[[plane]]\nname = \"A\""), "bad.toml:15:23: vision.filter_start_images: invalid value: integer `-1`"),
        (
            edit("[[plane]]\nname = \"A\"", "[batch]\nposition_box = [0.1, -0.1, 0.1]\n[[plane]]\nname = \"A\""),
            "bad.toml:15:22: batch.position_box[1]: must be zero or positive, got -0.1",
        ),
        (edit("[[plane]]\nname = \"A\"", "[batch]\nmax_rotation_deg = 200.0\n[[plane]]\nname = \"A\""), "bad.toml:15:20: batch.max_rotation_deg: at most 180 degrees, got 200"),
        (edit("[[plane]]\nname = \"A\"", "[noise]\ndrift_sigma = nan\n[[plane]]\nname = \"A\""), "bad.toml:15:15: noise.drift_sigma: expected a finite number, got NaN"),
        (edit("name = \"B\"", "name = \"\""), "bad.toml:19:8: plane[1].name: must have 1 to 64 characters, got 0"),
        (edit("name = \"B\"", "name = \"=1+2\""), "bad.toml:19:8: plane[1].name: \"=1+2\" has '=': use ASCII letters, digits, '-', '_' or '.'"),
        (edit("name = \"B\"", "name = \"-B\""), "bad.toml:19:8: plane[1].name: \"-B\" must not begin with '-' or '.'"),

        (
            edit("[[plane]]\nname = \"A\"", "[control]\nplane = \"Z\"\n[[plane]]\nname = \"A\""),
            "bad.toml:15:9: control.plane: no plane is named \"Z\"; the planes are: A, B",
        ),
        (
            edit("[[plane]]\nname = \"A\"", "[control]\ntriplet = [0, 1, 99]\n[[plane]]\nname = \"A\""),
            "bad.toml:15:11: control.triplet: feature 99 does not exist: the scene has 32",
        ),
        (
            edit("[[plane]]\nname = \"A\"", "[control]\ntriplet = [0, 1, 1]\n[[plane]]\nname = \"A\""),
            "bad.toml:15:11: control.triplet: the triplet needs three different features",
        ),
        (
            edit("[[plane]]\nname = \"A\"", "[control]\nhomography = \"both\"\n[[plane]]\nname = \"A\""),
            "bad.toml:15:14: control.homography: unknown variant `both`, expected `plane` or `fused`",
        ),
    ];
    let mut failures = Vec::new();
    for (text, expected) in &cases {
        let got = error(text);
        if !got.starts_with(expected) {
            failures.push(format!("expected: {expected}\n     got: {got}"));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases differ:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
}

#[test]
fn errors_show_the_source_line_with_a_caret() {
    let e = Scene::parse(Path::new("bad.toml"), &edit("fx = 800.0", "fx = -800.0")).unwrap_err();
    assert_eq!(
        e.to_string(),
        "bad.toml:6:6: camera.fx: must be positive, got -800\n  | fx = -800.0\n  |      ^"
    );
}

#[test]
fn a_missing_file_is_an_error_not_a_panic() {
    let e = Scene::load(Path::new("/nonexistent/scene.toml")).unwrap_err();
    assert!(
        e.to_string()
            .starts_with("/nonexistent/scene.toml: cannot read the scene file"),
        "{e}"
    );
}

#[test]
fn the_shipped_scenes_are_valid() {
    for entry in std::fs::read_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join("configs")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml")
            && path.file_name().unwrap() != "baseline.toml"
        {
            Scene::load(&path).unwrap_or_else(|e| panic!("{e}"));
        }
    }
}

/// A validated scene changes only through methods that keep it valid: `with` writes TOML over
/// its text and validates again (a refused value is a located `SceneError`, the scene itself
/// untouched), keeps the start and seed set by `with_start`/`with_seed` unless it sets them,
/// and its `source` (the run folder's `scene.toml`) says what was changed; `with_start`
/// refuses a pose that is not finite.
#[test]
fn a_scene_changes_only_into_another_valid_scene() {
    let scene = common::shipped("paper-fig4.toml");
    let moved = *scene.world_from_goal() * nalgebra::Isometry3::translation(0.01, 0.0, 0.0);
    let base = scene.with_start(moved).unwrap().with_seed(77);
    let quiet = base
        .with("[noise]\npixel_sigma = 0.0\n[control]\nmax_steps = 12")
        .unwrap();
    assert_eq!(quiet.noise().pixel_sigma, 0.0);
    assert_eq!(quiet.noise().drift_sigma, scene.noise().drift_sigma);
    assert_eq!(quiet.control().max_steps, 12);
    assert_eq!((*quiet.world_from_start(), quiet.noise().seed), (moved, 77));
    assert_eq!(quiet.name(), scene.name());
    let reparsed = servo::scene::Scene::parse(Path::new("x.toml"), quiet.source()).unwrap();
    assert_eq!(reparsed.noise().pixel_sigma, 0.0);
    assert_eq!(reparsed.control().max_steps, 12);
    // Setting them in the change wins.
    let set = base
        .with("[noise]\nseed = 5\n[start]\nposition = [0.0, 0.0, -0.1]")
        .unwrap();
    assert_eq!(set.noise().seed, 5);
    assert_ne!(*set.world_from_start(), moved);
    // Refused values, located in the changed text; the scene is unchanged.
    for (change, words) in [
        (
            "[control]\ndt = -0.04",
            "control.dt: must be positive, got -0.04",
        ),
        (
            "[noise]\npixel_sigma = -1.0",
            "noise.pixel_sigma: must be zero or positive",
        ),
        (
            "[control]\nmax_steps = 0",
            "control.max_steps: must be at least 1",
        ),
        ("[control\nmax_steps = 3", "paper-fig4 (changed)"),
    ] {
        let e = base.with(change).unwrap_err().to_string();
        assert!(e.contains(words), "{change:?}: {e}");
    }
    assert_eq!(base.control().max_steps, scene.control().max_steps);
    let nan = nalgebra::Isometry3::translation(f64::NAN, 0.0, 0.0);
    let e = scene.with_start(nan).unwrap_err().to_string();
    assert!(e.contains("start") && e.contains("finite"), "{e}");
}

/// Issue 34.8: a scene of more than [`servo::scene::MAX_PLANES`] planes is refused at the first
/// plane past the cap, before any plane is built (20,000 planes took 5.3 GB and aborted); one
/// of 1,000 planes validates, every plane's 4 features seen from the goal (the view checks,
/// from one viewpoint a pose now, not one a plane). The occlusion test these scenes rely on is
/// checked against an independent segment test in `visibility::`.
#[test]
fn a_scene_of_too_many_planes_is_refused_and_one_of_a_thousand_validates() {
    let plane = |i: usize, z: f64| {
        let (x, y) = (
            (i % 40) as f64 * 0.019 - 0.38,
            (i / 40) as f64 * 0.019 - 0.24,
        );
        format!(
            "[[plane]]\nname = \"P{i}\"\nvertices = [[{x}, {y}, {z}], [{}, {y}, {z}], [{}, {}, {z}], [{x}, {}, {z}]]\nfeatures = {{ grid = [2, 2] }}\n",
            x + 0.015,
            x + 0.015,
            y + 0.015,
            y + 0.015
        )
    };
    let head = "[camera]\nwidth = 640\nheight = 480\nfx = 800.0\nfy = 800.0\ncx = 320.0\ncy = 240.0\n[goal]\nposition = [0.0, 0.0, 0.0]\n[start]\nposition = [0.005, 0.0, -0.01]\n";
    let many: String = (0..1025)
        .map(|i| plane(i % 1000, 1.0 + 0.001 * i as f64))
        .collect();
    let why = common::refusal(&format!("{head}{many}"));
    assert!(
        why.contains("plane[1024]") && why.contains("at most 1024"),
        "{why}"
    );
    let planes: String = (0..1000)
        .map(|i| plane(i, 1.0 + 0.001 * (i % 7) as f64))
        .collect();
    let scene = common::parse(&format!("{head}{planes}"));
    let seen = scene.world().seen_per_plane(scene.world_from_goal());
    assert_eq!(seen, vec![4; 1000]);
}
