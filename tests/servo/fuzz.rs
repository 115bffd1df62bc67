//! Bounded fuzzing (proptest) of the scene loader and the vision pipeline: arbitrary input gets
//! a result or an error, never a panic, a hang or a non-finite twist.

use crate::common;

use nalgebra::Matrix3;
use proptest::prelude::*;
use servo::control::{make_controller, LawKind};
use servo::geometry::{Normalized, Pixel};
use servo::scene::Scene;
use servo::vision::homography::estimate;
use servo::vision::parallax::virtual_plane;
use servo::vision::{decompose, Pipeline};
use servo::world::Frame;
use std::path::Path;

fn shipped_text(name: &str) -> String {
    std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("configs")
            .join(name),
    )
    .unwrap()
}

/// A mutation of a scene file: cut a range, insert a snippet, or swap a number for an
/// extreme value.
#[derive(Debug, Clone)]
enum Edit {
    Cut(usize, usize),
    Insert(usize, String),
    Number(usize, &'static str),
}

fn edit() -> impl Strategy<Value = Edit> {
    let snippet = prop::sample::select(vec![
        "[",
        "]",
        "{",
        "}",
        "=",
        "\"",
        ",",
        "\n",
        "[[plane]]\n",
        "nan",
        "-inf",
        "1e308",
        "-0.0",
        "0",
        "x = 1\n",
        "[control]\nlaw = \"pbvs\"\n",
        "features = { grid = [0, 0] }\n",
        "vertices = []\n",
        "ℓ",
    ]);
    let extreme = prop::sample::select(vec![
        "nan",
        "inf",
        "-1e308",
        "1e-320",
        "0",
        "-3",
        "123456789012345678901234567890",
    ]);
    prop_oneof![
        (0usize..4000, 0usize..200).prop_map(|(a, n)| Edit::Cut(a, n)),
        (0usize..4000, snippet).prop_map(|(a, s)| Edit::Insert(a, s.to_string())),
        (0usize..60, extreme).prop_map(|(k, v)| Edit::Number(k, v)),
    ]
}

fn apply(text: &str, edits: &[Edit]) -> String {
    let mut t = text.to_string();
    for e in edits {
        let at = |i: usize, t: &str| {
            let mut i = i.min(t.len());
            while !t.is_char_boundary(i) {
                i -= 1;
            }
            i
        };
        match e {
            Edit::Cut(a, n) => {
                let a = at(*a, &t);
                let b = at(a + n, &t);
                t.replace_range(a..b, "");
            }
            Edit::Insert(a, s) => {
                let a = at(*a, &t);
                t.insert_str(a, s);
            }
            Edit::Number(k, v) => {
                let spans: Vec<(usize, usize)> = t
                    .match_indices(|c: char| c.is_ascii_digit())
                    .map(|(i, _)| i)
                    .fold(Vec::new(), |mut acc: Vec<(usize, usize)>, i| {
                        match acc.last_mut() {
                            Some((_, end)) if *end == i => *end = i + 1,
                            _ => acc.push((i, i + 1)),
                        }
                        acc
                    });
                if let Some(&(a, b)) = spans.get(k % spans.len().max(1)) {
                    t.replace_range(a..b, v);
                }
            }
        }
    }
    t
}

proptest! {
    // Fixed seeds: CI explores the same 300 cases each time (a new seed explores new ones).
    #![proptest_config(ProptestConfig {
        cases: 300,
        failure_persistence: None,
        rng_seed: proptest::test_runner::RngSeed::Fixed(20261214),
        ..ProptestConfig::default()
    })]

    /// Any mutation of a shipped scene loads or gives an error; a scene that loads runs a few
    /// steps of every law with a status and finite twists.
    #[test]
    fn mutated_scenes_never_panic(file in prop::sample::select(vec!["paper-fig3.toml", "paper-fig4.toml", "planar.toml"]),
                                  edits in prop::collection::vec(edit(), 1..4)) {
        let text = apply(&shipped_text(file), &edits);
        if let Ok(scene) = Scene::parse(Path::new("fuzz.toml"), &text) {
            let scene = scene.with("[control]\nmax_steps = 4").unwrap();
            for law in LawKind::ALL {
                let mut c = make_controller(law, &scene.setup());
                struct Finite;
                impl servo::sim::Recorder for Finite {
                    fn record(&mut self, rec: &servo::sim::StepRecord) -> std::io::Result<()> {
                        assert!(rec.twist.is_finite(), "non-finite twist recorded");
                        Ok(())
                    }
                }
                servo::sim::run(&scene, c.as_mut(), &mut Finite, None).unwrap();
            }
        }
    }

    /// Arbitrary correspondences (duplicates, collinear, equal, huge, NaN): an estimate or
    /// None, and what comes out is finite.
    #[test]
    fn arbitrary_correspondences_never_panic(points in prop::collection::vec(
        (prop::sample::select(vec![0.0, 1.0, -1.0, 1e-300, 1e300, f64::NAN, f64::INFINITY, 0.5, -0.25]), -2.0..2.0f64,
         prop::sample::select(vec![0.0, 1.0, -1.0, 1e-300, 1e300, f64::NAN, 0.5, 0.3]), -2.0..2.0f64, any::<bool>()), 0..30)) {
        let cur: Vec<Normalized> = points.iter().map(|p| Normalized::new(if p.4 { p.0 } else { p.1 }, p.1)).collect();
        let goal: Vec<Normalized> = points.iter().map(|p| Normalized::new(if p.4 { p.2 } else { p.3 }, p.3)).collect();
        if let Some(h) = estimate(&cur, &goal) {
            prop_assert!(h.iter().all(|v| v.is_finite()));
            for m in decompose(&h).visible(&cur, &goal).iter() {
                prop_assert!(m.r.iter().chain(m.t_over_d.iter()).all(|v| v.is_finite()));
            }
        }
        if cur.len() >= 8 {
            let _ = virtual_plane(&[cur[0], cur[1], cur[2]], &[goal[0], goal[1], goal[2]], &cur[3..], &goal[3..]);
        }
    }

    /// Arbitrary matrices decompose without a panic.
    #[test]
    fn arbitrary_matrices_decompose(v in prop::collection::vec(prop::sample::select(vec![0.0, 1.0, -1.0, 2.5, 1e-12, 1e12, f64::NAN]), 9)) {
        let h = Matrix3::from_row_slice(&v);
        let _ = decompose(&h).len();
    }

    /// The pipeline on arbitrary frames of the shipped scene: an estimate or an error.
    #[test]
    fn arbitrary_frames_never_panic(pixels in prop::collection::vec(prop::option::of((-1e6..1e6f64, -1e6..1e6f64)), 79)) {
        let scene = common::shipped("paper-fig4.toml");
        let world = scene.world();
        let goal: Vec<Option<Pixel>> = (0..world.features().len()).map(|f| world.observe(scene.world_from_goal(), f)).collect();
        let mut frame = Frame::with_features(world.features().len());
        for (f, p) in pixels.iter().enumerate() {
            frame.measured.px[f] = p.map(|(u, v)| Pixel::new(u, v));
            frame.true_px[f] = frame.measured.px[f];
        }
        let mut pipeline = Pipeline::new(scene.vision(), *scene.believed_camera(), scene.plane_labels(), scene.taught().goal_normals);
        if let Ok(est) = pipeline.update(&frame.measured, &goal, 0.04).estimate() {
            prop_assert!(est.motion.r.iter().all(|v| v.is_finite()));
        }
    }
}

/// Found by `mutated_scenes_never_panic`: a non-finite image point made the inverse of
/// `L_wxy` fail (a panic); now the twist is non-finite and the loop says `diverged`.
#[test]
fn regression_point_rotation_with_a_non_finite_point() {
    let w = servo::control::point_rotation(
        &Normalized::new(f64::NAN, 0.1),
        &Normalized::new(0.0, 0.0),
        1.0,
        &nalgebra::Vector3::new(0.1, 0.0, 0.0),
        0.0,
        0.5,
    );
    assert!(w.iter().any(|v| !v.is_finite()));
}

/// Found by `arbitrary_frames_never_panic`: features a million pixels away gave a non-finite
/// rotation; the pipeline now returns an error instead.
#[test]
fn regression_pipeline_with_absurd_pixels() {
    let scene = common::shipped("paper-fig4.toml");
    let world = scene.world();
    let goal: Vec<Option<Pixel>> = (0..world.features().len())
        .map(|f| world.observe(scene.world_from_goal(), f))
        .collect();
    let mut frame = Frame::with_features(world.features().len());
    for f in 0..world.features().len() {
        let p = Pixel::new(
            -286813.93791627453 * (1.0 + f as f64 * 1e-3),
            812669.3806319108 - f as f64 * 7.0,
        );
        frame.measured.px[f] = Some(p);
        frame.true_px[f] = Some(p);
    }
    let mut pipeline = Pipeline::new(
        scene.vision(),
        *scene.believed_camera(),
        scene.plane_labels(),
        scene.taught().goal_normals,
    );
    match pipeline.update(&frame.measured, &goal, 0.04).estimate() {
        Ok(est) => assert!(est.motion.r.iter().all(|v| v.is_finite())),
        Err(e) => assert!(!e.to_string().is_empty()),
    }
}

/// Found by `arbitrary_correspondences_never_panic`: a homography from degenerate points
/// decomposed into non-finite solutions; they are now dropped.
#[test]
fn regression_degenerate_points_decompose_to_finite_solutions_or_none() {
    let cur = [
        Normalized::new(-1.167969384634127, -1.167969384634127),
        Normalized::new(0.0, 0.0),
        Normalized::new(1.0, 0.22454892227779144),
        Normalized::new(0.0, 0.3),
    ];
    let goal = [
        Normalized::new(-0.230313593597402, -0.230313593597402),
        Normalized::new(0.16733443704238324, 0.16733443704238324),
        Normalized::new(0.5, -0.21712051563244247),
        Normalized::new(0.0, 0.3),
    ];
    if let Some(h) = estimate(&cur, &goal) {
        for m in decompose(&h).iter() {
            assert!(m.r.iter().chain(m.t_over_d.iter()).all(|v| v.is_finite()));
        }
    }
    let singular = Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0);
    assert!(decompose(&singular)
        .iter()
        .all(|m| m.r.iter().all(|v| v.is_finite())));
}
