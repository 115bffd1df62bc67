//! Criterion benchmark of a whole batch: 40 random starts of the benchmark scene under the
//! proposed law, no logs, on every core (`servo batch --logs none`), and on one.
//!
//! `cargo bench --bench batch` (see BENCHMARKS.md).

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use servo::batch::{run_batch, BatchOptions, Logs};
use servo::control::LawKind;
use servo::scene::Scene;
use std::path::Path;

fn batch(c: &mut Criterion) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/four-planes.toml");
    let scene = Scene::load(&path).expect("shipped scene");
    let out = tempfile::tempdir().expect("temporary folder");
    let mut g = c.benchmark_group("batch");
    g.sample_size(10);
    g.throughput(Throughput::Elements(40));
    for jobs in [1, 2] {
        g.bench_function(format!("40-runs-proposed-jobs-{jobs}"), |b| {
            b.iter(|| {
                let opts = BatchOptions {
                    runs: 40,
                    seed: 1,
                    laws: vec![LawKind::Proposed.into()],
                    shard: (1, 1),
                    jobs,
                    out: out.path().join("batch"),
                    logs: Logs::None,
                    log_options: Default::default(),
                    force: true,
                    resume: false,
                    progress: false,
                };
                run_batch(&scene, &opts, None).expect("the batch runs")
            })
        });
    }
    g.finish();
}

criterion_group!(benches, batch);
criterion_main!(benches);
