//! Real steps/s and backups/s of each learning method (q, dyna, ps) at N = 10 on one
//! thread: `cargo bench -p pushq-learning --bench methods`. Dyna and ps make K = 100
//! planning backups a step over an h = 10 model, the figures docs/reproduction.md uses.
//! `online/<method>` is the pipeline learner's cost per frame with that method (its
//! `observe`, fed the world's exact positions, plus the world's step): the budget at
//! 25 frames/s is 40 ms.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use pushq_learning::{
    Agent, Config, Grid, MethodConfig, ModelParams, OnlineConfig, OnlineLearner, SeenBall,
    SweepParams, Trainer,
};
use pushq_world::World;
use rand::SeedableRng;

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

/// The online learner's frame: what `pushq-learner run` spends between a tracked state and
/// its command, once the model is as full as after the warm-up's frames.
fn online(c: &mut Criterion) {
    let mut group = c.benchmark_group("online");
    group.throughput(Throughput::Elements(1));
    for (method, warm_up, _) in methods() {
        let config = Config::default();
        let grid = Grid::new(config.grid, &config.world);
        let mut learner = OnlineLearner::new(
            Agent::new(pushq_learning::QTable::zeros(grid.states()), config.agent),
            grid,
            config.reward,
            OnlineConfig::default(),
            config.world.clone(),
            2500,
            1,
        );
        learner.set_method(&method);
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(1);
        let mut world = World::new(config.world.clone(), &mut rng).unwrap();
        let (mut ids, mut next_id): (Vec<u32>, u32) = ((0..10).collect(), 10);
        let mut seen = Vec::new();
        let mut frame = |learner: &mut OnlineLearner, world: &mut World| {
            seen.clear();
            seen.extend(
                world
                    .balls()
                    .iter()
                    .zip(&ids)
                    .map(|(b, &id)| SeenBall { id, at: *b }),
            );
            let (action, _) = learner.observe(world.tool(), &seen);
            let report = world.step(action, &mut rng);
            for (i, id) in ids.iter_mut().enumerate() {
                if report.was_replaced(i) {
                    *id = next_id;
                    next_id += 1;
                }
            }
        };
        // Fewer warm-up frames than the trainer's steps: the online learner is slower.
        for _ in 0..warm_up.min(200_000) {
            frame(&mut learner, &mut world);
        }
        group.bench_with_input(BenchmarkId::from_parameter(method.name()), &(), |b, _| {
            b.iter(|| frame(&mut learner, &mut world))
        });
    }
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = bench, online
}
criterion_main!(benches);
