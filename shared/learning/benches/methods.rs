//! Real steps/s and backups/s of each learning method (q, dyna, ps) at N = 10 on one
//! thread: `cargo bench -p pushq-learning --bench methods`. Dyna and ps make K = 100
//! planning backups a step over an h = 10 model, the figures docs/reproduction.md uses.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use pushq_learning::{Config, MethodConfig, ModelParams, SweepParams, Trainer};

const PLANNING_STEPS: usize = 100;

/// Each method with its warm-up (past the take-off, so the model is as full as in a run
/// and the agent pushes) and its steps per measured iteration, sized to its speed.
fn methods() -> [(MethodConfig, u64, u64); 3] {
    let model = ModelParams::default();
    [
        (MethodConfig::Q, 1_500_000, 100_000),
        (
            MethodConfig::Dyna {
                model,
                planning_steps: PLANNING_STEPS,
            },
            200_000,
            2_000,
        ),
        (
            MethodConfig::Ps {
                model,
                planning_steps: PLANNING_STEPS,
                sweep: SweepParams::default(),
            },
            50_000,
            200,
        ),
    ]
}

fn bench(c: &mut Criterion) {
    for (method, warm_up, steps) in methods() {
        let config = Config {
            method,
            ..Config::default()
        };
        let mut trainer = Trainer::new(&config, None, 1);
        trainer.run(warm_up, |_| {}, || true);
        let before = trainer.learner().backups();
        trainer.run(steps, |_| {}, || true);
        let backups_per_iteration = trainer.learner().backups() - before;
        for (group, elements) in [("real_steps", steps), ("backups", backups_per_iteration)] {
            let mut group = c.benchmark_group(group);
            group.throughput(Throughput::Elements(elements));
            group.bench_with_input(BenchmarkId::from_parameter(method.name()), &(), |b, _| {
                b.iter(|| trainer.run(steps, |_| {}, || true))
            });
            group.finish();
        }
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = bench
}
criterion_main!(benches);
