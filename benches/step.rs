//! Criterion benchmarks of the servo step: each stage of the proposed law on the shipped
//! benchmark scene (4 planes x 25 features), the full step of every law, and how the cost
//! grows with the number of features (DLT points, features per plane).
//!
//! `cargo bench --bench step` (see BENCHMARKS.md).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use servo::control::{make_controller, make_proposed, Diagnostics, LawKind, Observation, Proposed};
use servo::geometry::{exp_se3, Pose};
use servo::scene::Scene;
use servo::vision::homography;
use servo::world::{Frame, Sensor, World};
use std::hint::black_box;
use std::path::Path;
use std::time::{Duration, Instant};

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

/// A closed loop of the proposed law advanced to a representative step.
struct Loop {
    scene: Scene,
    world: World,
    sensor: Sensor,
    frame: Frame,
    goal_px: Vec<Option<nalgebra::Point2<f64>>>,
    pose: Pose,
    step: u32,
    law: Proposed,
    diag: Diagnostics,
}

impl Loop {
    fn new(scene: Scene, steps: u32) -> Self {
        let world = World::new(&scene);
        let mut sensor = Sensor::new(scene.noise, world.features().len());
        let goal_px = sensor.goal_image(&world, &scene.goal);
        let mut l = Self {
            frame: Frame::with_features(world.features().len()),
            law: make_proposed(&scene),
            diag: Diagnostics::for_planes(scene.planes.len()),
            pose: scene.start,
            step: 0,
            scene,
            world,
            sensor,
            goal_px,
        };
        for _ in 0..steps {
            l.advance();
        }
        l
    }

    /// One whole step, stage by stage (the stages of `servo bench`); returns the time of
    /// stage `timed` (0 measure, 1 homographies, 2 weights, 3 motion, 4 control, 5 integrate).
    /// Restarts from the start pose after 300 steps.
    fn advance_timed(&mut self, timed: usize) -> Duration {
        let dt = self.scene.control.dt;
        let mut clock = Clock::new(timed);
        self.sensor
            .measure(&self.world, &self.pose, &mut self.frame);
        clock.lap();
        self.diag.weights.clear();
        self.diag.source.clear();
        self.diag.events.clear();
        let obs = Observation {
            step: self.step,
            camera: &self.scene.camera,
            frame: &self.frame,
            goal_px: &self.goal_px,
            true_pose: &self.pose,
            true_goal: &self.scene.goal,
        };
        let estimator = self.law.estimator_mut();
        estimator
            .pipeline_mut()
            .homographies(&self.frame, &self.goal_px, dt);
        clock.lap();
        estimator.pipeline_mut().weights(dt);
        self.diag
            .weights
            .extend(estimator.pipeline().rows().cloned());
        clock.lap();
        let step = estimator.decide(&obs, &mut self.diag).expect("an estimate");
        clock.lap();
        let xi = self.law.control(&obs, &step).expect("a twist");
        clock.lap();
        self.pose *= exp_se3(&(xi * dt));
        self.pose.rotation.renormalize();
        clock.lap();
        self.step += 1;
        if self.step > 300 {
            *self = Loop::new(self.scene.clone(), 0);
        }
        clock.total
    }

    /// One whole step (no stage timed; the laps cost about 0.1 us).
    fn advance(&mut self) {
        self.advance_timed(usize::MAX);
    }
}

/// Accumulates the time of one lap (stage) of a step.
struct Clock {
    timed: usize,
    lap: usize,
    last: Instant,
    total: Duration,
}

impl Clock {
    fn new(timed: usize) -> Self {
        Self {
            timed,
            lap: 0,
            last: Instant::now(),
            total: Duration::ZERO,
        }
    }

    fn lap(&mut self) {
        let now = Instant::now();
        if self.lap == self.timed {
            self.total += now - self.last;
        }
        self.lap += 1;
        self.last = now;
    }
}

/// Each stage of the proposed step, timed alone inside the running loop (every iteration is a
/// new step, so the stages see the frames of real runs, not one frame over and over).
fn stages(c: &mut Criterion) {
    let mut g = c.benchmark_group("stage");
    let mut l = Loop::new(shipped("four-planes.toml"), 0);
    let names = [
        "measure",
        "homographies",
        "weights",
        "motion",
        "control",
        "integrate",
    ];
    for (k, name) in names.into_iter().enumerate() {
        g.bench_function(name, |b| {
            b.iter_custom(|iters| (0..iters).map(|_| l.advance_timed(k)).sum())
        });
    }
    g.finish();
}

fn full_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("step");
    let scene = shipped("four-planes.toml");
    let mut l = Loop::new(scene.clone(), 40);
    g.bench_function("proposed", |b| b.iter(|| l.advance()));
    // Every law through the loop itself (sim::run without logs, metrics included): 200 steps
    // (virtual-parallax stops `unsupported` after 5 on this scene).
    for law in LawKind::ALL {
        let mut s = scene.clone();
        s.control.max_steps = 200;
        s.stop.translation = 0.0;
        g.throughput(Throughput::Elements(200));
        g.bench_function(BenchmarkId::new("loop-200-steps", law.name()), |b| {
            b.iter(|| {
                let mut c = make_controller(law, &s);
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
    for n in [16usize, 64, 256, 1024] {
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
        let mut l = Loop::new(with_grid(grid), 40);
        g.throughput(Throughput::Elements((4 * grid * grid) as u64));
        g.bench_with_input(
            BenchmarkId::new("step-features", 4 * grid * grid),
            &grid,
            |b, _| b.iter(|| l.advance()),
        );
    }
    g.finish();
}

criterion_group!(benches, stages, full_step, scaling);
criterion_main!(benches);
