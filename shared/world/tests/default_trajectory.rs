//! The paper's world (no `[world.rig]`) steps exactly as it did before the rig options:
//! a fixed-seed trajectory, hashed bit for bit, against the hash computed on main
//! (a5c018d) before the rig dynamics existed. The reproduction's figures rest on it.

use pushq_world::{Action, Point, World, WorldConfig};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// FNV-1a over the bits of every position after every step, and the re-placements.
fn trajectory_hash(steps: usize, seed: u64) -> u64 {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let mut world = World::new(WorldConfig::default(), &mut rng).unwrap();
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |v: u64| {
        for b in v.to_le_bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    let eat_point = |p: Point, eat: &mut dyn FnMut(u64)| {
        eat(p.x.to_bits());
        eat(p.y.to_bits());
    };
    for _ in 0..steps {
        let a = Action::ALL[rng.random_range(0..Action::COUNT)];
        let replaced = world.step(a, &mut rng).replaced_count() as u64;
        eat(replaced);
        eat_point(world.magnet(), &mut eat);
        eat_point(world.tool(), &mut eat);
        for &b in world.balls() {
            eat_point(b, &mut eat);
        }
    }
    // The generator's state after the run: the same number of draws.
    eat(rng.random::<u64>());
    h
}

#[test]
fn the_default_world_steps_bit_for_bit_as_before_the_rig_options() {
    assert_eq!(trajectory_hash(200_000, 11), 4_600_995_461_874_517_139);
}
