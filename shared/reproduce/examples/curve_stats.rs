//! Plateau and convergence step of `pushq-learner train` runs, read with the
//! reproduction's own definitions (docs/reproduction.md), from each run's `curve.csv`:
//! `cargo run --release -p pushq-reproduce --example curve_stats -- runs/a runs/b ...`.

use pushq_reproduce::analysis::{convergence_step, plateau};
use std::path::Path;

fn main() -> Result<(), String> {
    println!("run,steps,window,plateau,convergence_step");
    for dir in std::env::args().skip(1) {
        let path = Path::new(&dir).join("curve.csv");
        let text =
            std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        let rows: Vec<(u64, f64)> = text
            .lines()
            .skip(1)
            .map(|l| {
                let (s, r) = l.split_once(',')?;
                Some((s.parse().ok()?, r.parse().ok()?))
            })
            .collect::<Option<_>>()
            .ok_or_else(|| format!("{}: not step,avg_reward rows", path.display()))?;
        let window = rows.first().map_or(1, |r| r.0);
        let curve: Vec<f64> = rows.iter().map(|r| r.1).collect();
        let converged = convergence_step(&curve, window).map_or("none".into(), |s| s.to_string());
        println!(
            "{dir},{},{window},{:.4},{converged}",
            rows.last().map_or(0, |r| r.0),
            plateau(&curve)
        );
    }
    Ok(())
}
