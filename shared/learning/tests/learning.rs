//! Learning works: a table trained headless clearly beats a random policy in the same
//! world. Run with `--release` (the test trains 2·10⁶ steps).

use pushq_learning::{Config, Trainer};

fn mean_reward(trainer: &mut Trainer, steps: u64) -> f64 {
    (0..steps).map(|_| trainer.step().0).sum::<f64>() / steps as f64
}

#[test]
fn trained_agent_beats_random_policy() {
    let config = Config::default();
    let mut trainer = Trainer::new(&config, None, 3);
    trainer.run(2_000_000, |_| {}, || true);
    let table = trainer.into_table();

    let mut greedy_cfg = config.clone();
    greedy_cfg.agent.epsilon = 0.1;
    let mut trained = Trainer::new(&greedy_cfg, Some(table), 99);
    trained.set_learning(false);
    let trained_reward = mean_reward(&mut trained, 200_000);

    let mut random_cfg = config.clone();
    random_cfg.agent.epsilon = 1.0;
    let mut random = Trainer::new(&random_cfg, None, 99);
    random.set_learning(false);
    let random_reward = mean_reward(&mut random, 200_000);

    assert!(
        random_reward < 0.05,
        "a random walk rarely pushes: {random_reward}"
    );
    assert!(
        trained_reward > 0.3 && trained_reward > 10.0 * random_reward,
        "trained {trained_reward} vs random {random_reward}"
    );
}

#[test]
fn config_file_errors_name_the_file_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.toml");
    std::fs::write(&path, "[agent]\nalpha = 1.5\n").unwrap();
    let e = Config::load(&path).unwrap_err().to_string();
    assert!(
        e.ends_with("bad.toml: agent.alpha: expected a value in (0, 1], got 1.5"),
        "{e}"
    );
    std::fs::write(&path, "[world]\nstep = \"big\"\n").unwrap();
    let e = Config::load(&path).unwrap_err().to_string();
    assert!(e.contains("bad.toml:2:") && !e.contains('\n'), "{e}");
    std::fs::write(&path, "[wrld]\n").unwrap();
    let e = Config::load(&path).unwrap_err().to_string();
    assert!(e.contains("unknown field `wrld`"), "{e}");
    std::fs::write(&path, "[reward]\nrule = \"cone\"\nhalf_angle_deg = 22.5\n").unwrap();
    assert!(Config::load(&path).is_ok());
}
