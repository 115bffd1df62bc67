//! Criterion benchmarks of the servo step: each stage of the proposed law on the shipped
//! benchmark scene (4 planes x 25 features), the full step of every law, and how the cost
//! grows with the number of features (DLT points, features per plane).
//!
//! `cargo bench --bench step` (see BENCHMARKS.md).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use servo::bench::step_times;
use servo::control::{make_controller, LawKind, Stage};
use servo::scene::Scene;
use servo::vision::homography;
use std::hint::black_box;
use std::path::Path;
use std::time::Duration;

fn shipped(name: &str) -> Scene {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("configs")
        .join(name);
    Scene::load(&path).expect("shipped scene")
}

/// The four-planes scene with `grid x grid` features per plane.
fn with_grid(grid: usize) -> Scene {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/four-planes.toml");
    let text = std::fs::read_to_string(&path).expect("shipped scene");
    let text = text.replace("grid = [5, 5]", &format!("grid = [{grid}, {grid}]"));
    Scene::parse(&path, &text).expect("valid scene")
}

/// `iters` steps of the proposed law's loop on `scene` (`servo::bench::step_times`: the loop
/// users run, timed stage by stage): the time of the stages `parts`, or of the whole step.
fn step_time(scene: &Scene, iters: u64, parts: Option<&[Stage]>) -> Duration {
    let (rows, _) = step_times(scene, LawKind::Proposed, iters as usize);
    let ns: u64 = rows
        .iter()
        .map(|row| match parts {
            Some(parts) => parts.iter().map(|p| row[p.index()]).sum::<u64>(),
            None => row.iter().sum(),
        })
        .sum();
    Duration::from_nanos(ns)
}

/// Each stage of the proposed step, timed inside the running loop (every iteration is a step
/// of a real run, not one frame over and over).
fn stages(c: &mut Criterion) {
    let mut g = c.benchmark_group("stage");
    let scene = shipped("four-planes.toml");
    for (name, _, parts) in servo::bench::PROPOSED_STAGES {
        g.bench_function(name, |b| {
            b.iter_custom(|iters| step_time(&scene, iters, Some(parts)))
        });
    }
    g.finish();
}

fn full_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("step");
    let scene = shipped("four-planes.toml");
    g.bench_function("proposed", |b| {
        b.iter_custom(|iters| step_time(&scene, iters, None))
    });
    // Every law through the loop itself (sim::run without logs, metrics included): 200 steps
    // (virtual-parallax stops `unsupported` after 5 on this scene).
    for law in LawKind::ALL {
        let s = scene
            .with("[control]\nmax_steps = 200\n[stop]\ntranslation = 0.0")
            .unwrap();
        g.throughput(Throughput::Elements(200));
        g.bench_function(BenchmarkId::new("loop-200-steps", law.name()), |b| {
            b.iter(|| {
                let mut c = make_controller(law, &s.setup());
                servo::sim::run(&s, c.as_mut(), &mut servo::sim::NoRecorder, None).unwrap()
            })
        });
    }
    g.finish();
}

fn scaling(c: &mut Criterion) {
    let mut g = c.benchmark_group("scaling");
    // One DLT against its number of points (a plane seen from a moved camera, 0.5 px noise).
    let h = nalgebra::Matrix3::new(1.0, 0.05, 0.02, -0.03, 0.98, 0.01, 0.1, -0.05, 1.02);
    for n in [16usize, 25, 64, 256, 1024] {
        let side = (n as f64).sqrt() as usize;
        let (mut cur, mut goal) = (Vec::new(), Vec::new());
        for i in 0..side {
            for j in 0..side {
                let p = servo::geometry::Normalized::new(
                    -0.2 + 0.4 * i as f64 / side as f64,
                    -0.15 + 0.3 * j as f64 / side as f64,
                );
                let y = h * nalgebra::Vector3::new(p.x, p.y, 1.0);
                let wiggle = 6e-4 * (((i * 7 + j * 3) % 5) as f64 - 2.0);
                cur.push(p);
                goal.push(servo::geometry::Normalized::new(
                    y.x / y.z + wiggle,
                    y.y / y.z - wiggle,
                ));
            }
        }
        g.throughput(Throughput::Elements(n as u64));
        g.bench_with_input(BenchmarkId::new("dlt-points", n), &n, |b, _| {
            b.iter(|| homography::estimate(black_box(&cur), &goal).unwrap())
        });
    }
    // The proposed step against the features per plane (4 planes).
    for grid in [3usize, 5, 10, 20] {
        let scene = with_grid(grid);
        g.throughput(Throughput::Elements((4 * grid * grid) as u64));
        g.bench_with_input(
            BenchmarkId::new("step-features", 4 * grid * grid),
            &grid,
            |b, _| b.iter_custom(|iters| step_time(&scene, iters, None)),
        );
    }
    g.finish();
}

criterion_group!(benches, stages, full_step, scaling);
criterion_main!(benches);
