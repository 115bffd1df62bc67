//! Criterion benchmarks of the servo step: each stage of the proposed law on the shipped
//! benchmark scene (4 planes x 25 features), the full step of every law, and how the cost
//! grows with the number of features (DLT points, features per plane).
//!
//! `cargo bench --bench step` (see BENCHMARKS.md).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use servo::bench::StagedLoop;
use servo::control::{make_controller, LawKind};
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

/// The proposed law's loop run stage by stage (`servo::bench::StagedLoop`, what `servo bench`
/// times), advanced `warmup` steps.
fn staged(scene: &Scene, warmup: usize) -> StagedLoop {
    let mut l = StagedLoop::new(scene, LawKind::Proposed);
    let mut row = [0u64; 6];
    for _ in 0..warmup {
        l.step(&mut row);
    }
    l
}

/// One step of `l`: the time of stage `k`, or of the whole step (`k = None`).
fn step_time(l: &mut StagedLoop, k: Option<usize>) -> Duration {
    let mut row = [0u64; 8];
    let row = &mut row[..l.stages().len()];
    l.step(row);
    Duration::from_nanos(k.map_or(row.iter().sum(), |k| row[k]))
}

/// Each stage of the proposed step, timed alone inside the running loop (every iteration is a
/// new step, so the stages see the frames of real runs, not one frame over and over).
fn stages(c: &mut Criterion) {
    let mut g = c.benchmark_group("stage");
    let mut l = staged(&shipped("four-planes.toml"), 0);
    for (k, (name, _)) in l.stages().iter().enumerate() {
        g.bench_function(*name, |b| {
            b.iter_custom(|iters| (0..iters).map(|_| step_time(&mut l, Some(k))).sum())
        });
    }
    g.finish();
}

fn full_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("step");
    let scene = shipped("four-planes.toml");
    let mut l = staged(&scene, 40);
    g.bench_function("proposed", |b| {
        b.iter_custom(|iters| (0..iters).map(|_| step_time(&mut l, None)).sum())
    });
    // Every law through the loop itself (sim::run without logs, metrics included): 200 steps
    // (virtual-parallax stops `unsupported` after 5 on this scene).
    for law in LawKind::ALL {
        let mut s = scene.clone();
        s.control.max_steps = 200;
        s.stop.translation = 0.0;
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
                let p = nalgebra::Point2::new(
                    -0.2 + 0.4 * i as f64 / side as f64,
                    -0.15 + 0.3 * j as f64 / side as f64,
                );
                let y = h * nalgebra::Vector3::new(p.x, p.y, 1.0);
                let wiggle = 6e-4 * (((i * 7 + j * 3) % 5) as f64 - 2.0);
                cur.push(p);
                goal.push(nalgebra::Point2::new(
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
        let mut l = staged(&with_grid(grid), 40);
        g.throughput(Throughput::Elements((4 * grid * grid) as u64));
        g.bench_with_input(
            BenchmarkId::new("step-features", 4 * grid * grid),
            &grid,
            |b, _| b.iter_custom(|iters| (0..iters).map(|_| step_time(&mut l, None)).sum()),
        );
    }
    g.finish();
}

criterion_group!(benches, stages, full_step, scaling);
criterion_main!(benches);
