//! Criterion benchmarks of the servo step: each stage of the proposed law on the shipped
//! benchmark scene (4 planes x 25 features), the full step of every law, and how the cost
//! grows with the number of features (DLT points, features per plane).
//!
//! `cargo bench --bench step` (see BENCHMARKS.md).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use servo::control::{
    make_controller, make_proposed, Controller, Diagnostics, LawKind, Observation, Proposed,
};
use servo::geometry::{exp_se3, Pose};
use servo::scene::Scene;
use servo::vision::homography;
use servo::world::{Frame, Sensor, World};
use std::hint::black_box;
use std::path::Path;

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

    /// One whole step: measure, the law, integrate.
    fn advance(&mut self) {
        self.sensor
            .measure(&self.world, &self.pose, &mut self.frame);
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
        let xi = self
            .law
            .compute(&obs, &mut self.diag)
            .expect("the law runs");
        self.pose *= exp_se3(&(xi * self.scene.control.dt));
        self.pose.rotation.renormalize();
        self.step += 1;
    }
}

fn stages(c: &mut Criterion) {
    let mut g = c.benchmark_group("stage");
    let mut l = Loop::new(shipped("four-planes.toml"), 40);
    let dt = l.scene.control.dt;
    g.bench_function("measure", |b| {
        b.iter(|| l.sensor.measure(&l.world, black_box(&l.pose), &mut l.frame))
    });
    g.bench_function("homographies", |b| {
        b.iter(|| {
            l.law
                .estimator_mut()
                .pipeline_mut()
                .homographies(black_box(&l.frame), &l.goal_px, dt)
        })
    });
    g.bench_function("weights", |b| {
        b.iter(|| l.law.estimator_mut().pipeline_mut().weights(black_box(dt)))
    });
    let obs = Observation {
        step: l.step,
        camera: &l.scene.camera,
        frame: &l.frame,
        goal_px: &l.goal_px,
        true_pose: &l.pose,
        true_goal: &l.scene.goal,
    };
    g.bench_function("motion", |b| {
        b.iter(|| {
            l.diag.source.clear();
            l.law
                .estimator_mut()
                .decide(black_box(&obs), &mut l.diag)
                .unwrap()
        })
    });
    let step = l.law.estimator_mut().decide(&obs, &mut l.diag).unwrap();
    g.bench_function("control", |b| {
        b.iter(|| l.law.control(black_box(&obs), &step).unwrap())
    });
    let xi = l.law.control(&obs, &step).unwrap() * dt;
    g.bench_function("integrate", |b| {
        b.iter(|| {
            let mut p = l.pose;
            p *= exp_se3(black_box(&xi));
            p.rotation.renormalize();
            p
        })
    });
    g.finish();
}

fn full_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("step");
    let scene = shipped("four-planes.toml");
    let mut l = Loop::new(scene.clone(), 40);
    g.bench_function("proposed", |b| {
        b.iter(|| {
            l.advance();
            if l.step > 300 {
                l = Loop::new(scene.clone(), 40);
            }
        })
    });
    // Every law through the loop itself (sim::run without logs, metrics included), per step.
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
        let scene = with_grid(grid);
        let mut l = Loop::new(scene.clone(), 40);
        g.throughput(Throughput::Elements((4 * grid * grid) as u64));
        g.bench_with_input(
            BenchmarkId::new("step-features", 4 * grid * grid),
            &grid,
            |b, _| {
                b.iter(|| {
                    l.advance();
                    if l.step > 300 {
                        l = Loop::new(scene.clone(), 40);
                    }
                })
            },
        );
    }
    g.finish();
}

criterion_group!(benches, stages, full_step, scaling);
criterion_main!(benches);
