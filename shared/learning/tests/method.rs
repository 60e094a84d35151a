//! The learning methods: a planning backup computed by hand over a small stored model,
//! the model's memory bound, and runs that repeat bit for bit per seed.

use pushq_learning::method::{Model, Pair};
use pushq_learning::train::TrainRng;
use pushq_learning::{
    Agent, AgentParams, BallTransition, Config, Learner, MethodConfig, ModelParams, QTable,
    StateIndex, SweepParams, Trainer,
};
use pushq_world::Action;
use rand::SeedableRng;

/// q(2,·) peaks at 0.8 and q(3,·) at 0.4; α = 0.1, γ = 0.5.
fn agent() -> Agent {
    let mut table = QTable::zeros(4);
    table.set(StateIndex(2), Action::North, 0.8);
    table.set(StateIndex(2), Action::West, 0.3);
    table.set(StateIndex(3), Action::South, 0.4);
    table.set(StateIndex(1), Action::East, 0.2);
    Agent::new(table, AgentParams::default())
}

fn model(planning_alpha: f64) -> Model {
    Model::new(
        4,
        ModelParams {
            outcomes: 3,
            planning_alpha,
        },
    )
}

#[test]
fn a_planning_backup_is_the_mean_over_the_stored_outcomes() {
    let mut m = model(1.0);
    let (s, a) = (StateIndex(1), Action::East);
    m.record(s, a, 1.0, Some(StateIndex(2))); // 1 + 0.5 · 0.8 = 1.4
    m.record(s, a, 0.0, Some(StateIndex(3))); // 0 + 0.5 · 0.4 = 0.2
    m.record(s, a, 1.0, None); //               the episode ended: 1
    let mut agent = agent();
    let pair = Pair::new(s, a);
    assert!((m.target(&agent, pair) - 2.6 / 3.0).abs() < 1e-15);
    // Relative priority: |0.8667 − 0.2| / 0.8667.
    assert!((m.priority(&agent, pair) - (2.6 / 3.0 - 0.2) / (2.6 / 3.0)).abs() < 1e-15);
    m.plan(&mut agent, pair);
    assert!((agent.table().get(s, a) - 2.6 / 3.0).abs() < 1e-15);
    assert!(m.priority(&agent, pair) < 1e-15, "nothing left to change");

    // A fourth outcome replaces the oldest (1.4): (0.2 + 1 + 0.4) / 3.
    m.record(s, a, 0.0, Some(StateIndex(2)));
    let mut agent = self::agent();
    assert!((m.target(&agent, pair) - 1.6 / 3.0).abs() < 1e-15);
    // With a planning step size of 0.5 from q = 0.2: halfway to the target.
    let mut half = model(0.5);
    for (next, r) in m.outcomes(pair).collect::<Vec<_>>() {
        half.record(s, a, r, next);
    }
    half.plan(&mut agent, pair);
    assert!((agent.table().get(s, a) - (0.2 + 0.5 * (1.6 / 3.0 - 0.2))).abs() < 1e-15);
}

#[test]
fn dyna_makes_the_direct_backups_then_k_planning_backups() {
    let method = MethodConfig::Dyna {
        model: ModelParams {
            outcomes: 3,
            planning_alpha: 1.0,
        },
        planning_steps: 5,
    };
    let mut learner = Learner::new(&method, 4);
    let mut agent = agent();
    let mut rng = TrainRng::seed_from_u64(1);
    let ball = BallTransition {
        state: StateIndex(1),
        reward: 1.0,
        next: Some(StateIndex(2)),
    };
    learner.step(&mut agent, Action::East, &[ball], &mut rng);
    assert_eq!(learner.backups(), 1 + 5);
    // Direct: 0.2 + 0.1 (1.4 − 0.2) = 0.32; then the only seen pair is planned to its
    // one outcome's target, 1.4.
    assert!((agent.table().get(StateIndex(1), Action::East) - 1.4).abs() < 1e-15);
    assert_eq!(learner.model().unwrap().pairs_seen(), 1);
}

#[test]
fn the_model_never_holds_more_than_h_outcomes_per_pair() {
    let h = 4;
    let states = 20;
    let mut m = Model::new(
        states,
        ModelParams {
            outcomes: h,
            planning_alpha: 1.0,
        },
    );
    for round in 0..50u32 {
        for s in 0..states as u32 {
            for a in Action::ALL {
                let next = (round % 5 != 0).then_some(StateIndex((s + round) % states as u32));
                m.record(StateIndex(s), a, f64::from(round % 2), next);
                assert!(m.bytes() <= Model::max_bytes(states, h));
            }
        }
    }
    assert_eq!(m.pairs_seen(), states * Action::COUNT);
    assert_eq!(m.bytes(), Model::max_bytes(states, h));
    // The predecessor lists hold exactly the stored outcomes that have a next state.
    let mut links = 0;
    for s in 0..states as u32 {
        m.for_each_predecessor(StateIndex(s), |_| links += 1);
    }
    let stored: usize = (0..states as u32)
        .flat_map(|s| Action::ALL.map(|a| Pair::new(StateIndex(s), a)))
        .map(|p| {
            let outcomes: Vec<_> = m.outcomes(p).collect();
            assert_eq!(outcomes.len(), h);
            outcomes.iter().filter(|o| o.0.is_some()).count()
        })
        .sum();
    assert_eq!(links, stored);
    // The default grid's bound, documented on `Model`: 151 MB at h = 10.
    let bound = Model::max_bytes(110_495, 10);
    assert!((150e6..152e6).contains(&(bound as f64)), "{bound}");
}

fn run(method: MethodConfig, seed: u64) -> (QTable, u64) {
    let config = Config {
        method,
        ..Config::default()
    };
    let mut trainer = Trainer::new(&config, None, seed);
    trainer.run(20_000, |_| {}, || true);
    let backups = trainer.learner().backups();
    (trainer.into_table(), backups)
}

#[test]
fn every_method_repeats_bit_for_bit_per_seed() {
    let model = ModelParams::default();
    for method in [
        MethodConfig::Q,
        MethodConfig::Dyna {
            model,
            planning_steps: 10,
        },
        MethodConfig::Ps {
            model,
            planning_steps: 10,
            sweep: SweepParams::default(),
        },
    ] {
        let (a, backups) = run(method, 5);
        let (b, _) = run(method, 5);
        assert!(
            a == b,
            "{} differs between two runs of seed 5",
            method.name()
        );
        assert!(
            a != run(method, 6).0,
            "{}: seeds 5 and 6 agree",
            method.name()
        );
        assert!(
            backups >= 20_000 * 10,
            "{}: {backups} backups",
            method.name()
        );
    }
}
