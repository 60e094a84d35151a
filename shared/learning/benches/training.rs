//! Headless training speed: environment steps/s and Q backups/s at N = 1, 10, 30 balls,
//! on one thread. `cargo bench -p pushq-learning --bench training`.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use pushq_learning::{Config, Trainer};

/// Steps per measured iteration: long enough that the table's cache behaviour is that
/// of a real run, short enough for criterion's sampling.
const STEPS: u64 = 100_000;

fn trained(objects: usize) -> Trainer {
    let mut config = Config::default();
    config.world.objects = objects;
    let mut trainer = Trainer::new(&config, None, 1);
    // Warm up past the take-off, so the benchmark times a learning, pushing agent.
    trainer.run(1_500_000, |_| {}, || true);
    trainer
}

fn bench(c: &mut Criterion) {
    for objects in [1usize, 10, 30] {
        let mut trainer = trained(objects);
        let mut group = c.benchmark_group("env_steps");
        group.throughput(Throughput::Elements(STEPS));
        group.bench_with_input(BenchmarkId::from_parameter(objects), &objects, |b, _| {
            b.iter(|| trainer.run(STEPS, |_| {}, || true))
        });
        group.finish();
        let mut group = c.benchmark_group("backups");
        group.throughput(Throughput::Elements(STEPS * objects as u64));
        group.bench_with_input(BenchmarkId::from_parameter(objects), &objects, |b, _| {
            b.iter(|| trainer.run(STEPS, |_| {}, || true))
        });
        group.finish();
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = bench
}
criterion_main!(benches);
