//! Diagnostic: the online learner fed with the world's exact positions in one process (no
//! pipeline, no tracker), to tell what the online rules do apart from tracking and timing.
//! `cargo run --release -p pushq-learning --example online_truth -- OBJECTS STEPS TABLE_DIR`
//! prints the windowed reward every 10,000 steps.

use pushq_learning::{Agent, Config, OnlineConfig, OnlineLearner, SeenBall, table_file};
use pushq_world::World;
use rand::SeedableRng;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    assert_eq!(a.len(), 4, "usage: online_truth OBJECTS STEPS TABLE_DIR");
    let objects: usize = a[1].parse().unwrap();
    let steps: u64 = a[2].parse().unwrap();
    let mut config = Config::default();
    config.world.objects = objects;
    let grid = pushq_learning::Grid::new(config.grid, &config.world);
    let (table, _) = table_file::load(std::path::Path::new(&a[3]), config.grid).unwrap();
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(1);
    let mut world = World::new(config.world.clone(), &mut rng).unwrap();
    let mut l = OnlineLearner::new(
        Agent::new(table, config.agent),
        grid,
        config.reward,
        OnlineConfig::default(),
        config.world.clone(),
        2500,
        1,
    );
    let mut ids: Vec<u32> = (0..objects as u32).collect();
    let mut next_id = objects as u32;
    let mut seen = Vec::new();
    for _ in 0..steps {
        seen.clear();
        seen.extend(
            world
                .balls()
                .iter()
                .zip(&ids)
                .map(|(b, &id)| SeenBall { id, at: *b }),
        );
        let (action, point) = l.observe(world.tool(), &seen);
        if let Some(p) = point
            && p.step % 10_000 == 0
        {
            println!("{} {:.3}", p.step, p.avg_reward);
        }
        let report = world.step(action, &mut rng);
        for (i, id) in ids.iter_mut().enumerate() {
            if report.was_replaced(i) {
                *id = next_id;
                next_id += 1;
            }
        }
    }
}
