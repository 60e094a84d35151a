//! The agent: one backup by hand, the global value Q(S,a) = max_i q(s_i,a), ε-greedy.

use pushq_learning::{Agent, AgentParams, QTable, StateIndex};
use pushq_world::Action;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;

#[test]
fn one_backup_computed_by_hand() {
    let mut table = QTable::zeros(4);
    table.set(StateIndex(1), Action::East, 0.40);
    table.set(StateIndex(2), Action::North, 0.80);
    table.set(StateIndex(2), Action::West, 0.30);
    let params = AgentParams {
        alpha: 0.1,
        gamma: 0.5,
        epsilon: 0.1,
    };
    let mut agent = Agent::new(table, params);
    agent.backup(StateIndex(1), Action::East, 1.0, Some(StateIndex(2)));
    // 0.40 + 0.1 × (1 + 0.5 × max(0.80, 0.30, 0…) − 0.40) = 0.40 + 0.1 × 1.0 = 0.50
    assert!((agent.table().get(StateIndex(1), Action::East) - 0.50).abs() < 1e-15);
    // The episode of a re-placed ball ends: target = r.
    agent.backup(StateIndex(2), Action::North, 0.0, None);
    assert!((agent.table().get(StateIndex(2), Action::North) - 0.72).abs() < 1e-15);
    // Nothing else changed.
    assert_eq!(agent.table().get(StateIndex(1), Action::West), 0.0);
    assert_eq!(agent.table().get(StateIndex(2), Action::West), 0.30);
}

#[test]
fn global_value_is_the_max_over_balls() {
    let mut table = QTable::zeros(3);
    table.set(StateIndex(0), Action::East, 0.2);
    table.set(StateIndex(1), Action::East, 0.1);
    table.set(StateIndex(1), Action::South, 0.9);
    let agent = Agent::new(table, AgentParams::default());
    let q = agent.global_values(&[StateIndex(0), StateIndex(1), StateIndex(2)]);
    assert_eq!(q[Action::East.index()], 0.2);
    assert_eq!(q[Action::South.index()], 0.9);
    assert_eq!(q[Action::West.index()], 0.0);
    let mut rng = Pcg64Mcg::seed_from_u64(5);
    assert_eq!(
        agent.greedy(&[StateIndex(0), StateIndex(1)], &mut rng),
        Action::South
    );
}

#[test]
fn ties_are_broken_uniformly_and_epsilon_explores() {
    let mut table = QTable::zeros(2);
    table.set(StateIndex(0), Action::East, 0.5);
    table.set(StateIndex(0), Action::West, 0.5);
    let greedy = Agent::new(
        table.clone(),
        AgentParams {
            epsilon: 0.0,
            ..AgentParams::default()
        },
    );
    let mut rng = Pcg64Mcg::seed_from_u64(9);
    let mut counts = [0u32; 8];
    for _ in 0..10_000 {
        counts[greedy.greedy(&[StateIndex(0)], &mut rng).index()] += 1;
    }
    assert_eq!(
        counts.iter().sum::<u32>(),
        counts[0] + counts[4],
        "only the tied best actions"
    );
    assert!(
        (4_500..5_500).contains(&counts[0]),
        "east {} of 10,000",
        counts[0]
    );

    let explorer = Agent::new(
        table,
        AgentParams {
            epsilon: 0.2,
            ..AgentParams::default()
        },
    );
    let mut other = 0;
    for _ in 0..20_000 {
        let a = explorer.act(&[StateIndex(0)], &mut rng);
        if a != Action::East && a != Action::West {
            other += 1;
        }
    }
    // ε × 6/8 of steps pick a non-best action: 0.15 × 20,000 = 3,000.
    assert!((2_700..3_300).contains(&other), "{other}");
}
