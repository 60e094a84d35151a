//! The runs behind each figure, and running them all on every core with rayon.
//! Every run is headless training from an empty table with its own seed.

use crate::analysis::{Spread, convergence_step, learned, plateau};
use pushq_learning::{Config, Trainer};
use rayon::prelude::*;
use std::sync::atomic::{AtomicUsize, Ordering};

/// How much to run: the full reproduction, or the quick one the tests use.
#[derive(Clone, Debug)]
pub struct Plan {
    pub base: Config,
    pub seeds: Vec<u64>,
    /// Fig. 8: steps of the learning curve at N = 10.
    pub fig8_steps: u64,
    pub fig9_alphas: Vec<f64>,
    pub fig10_gammas: Vec<f64>,
    /// Figs. 9 and 10: steps of each run; the plateau is its last quarter.
    pub sweep_steps: u64,
    pub fig11_objects: Vec<usize>,
    /// Fig. 11: steps of a run with N objects are `fig11_budget / N` (at least
    /// `fig11_min_steps`): convergence takes about 1/N as long.
    pub fig11_budget: u64,
    pub fig11_min_steps: u64,
}

impl Plan {
    /// The full reproduction: 3 seeds a point, 81 runs, 1.55·10⁹ steps (647 s measured on
    /// 2 shared cores, docs/reproduction.md).
    pub fn full(base: Config) -> Plan {
        Plan {
            base,
            seeds: vec![1, 2, 3],
            fig8_steps: 4_000_000,
            fig9_alphas: vec![0.01, 0.03, 0.06, 0.1, 0.2, 0.5, 0.8, 1.0],
            fig10_gammas: vec![0.1, 0.2, 0.3, 0.5, 0.7, 0.8, 0.9, 0.99],
            sweep_steps: 10_000_000,
            fig11_objects: (1..=10).collect(),
            fig11_budget: 120_000_000,
            fig11_min_steps: 8_000_000,
        }
    }

    /// A smaller run with the same structure (2 seeds, fewer steps), for the tests.
    pub fn quick(base: Config) -> Plan {
        Plan {
            seeds: vec![1, 2],
            fig8_steps: 3_000_000,
            sweep_steps: 3_000_000,
            fig11_objects: vec![1, 2, 5, 10],
            fig11_budget: 30_000_000,
            fig11_min_steps: 3_000_000,
            ..Plan::full(base)
        }
    }

    fn fig11_steps(&self, objects: usize) -> u64 {
        (self.fig11_budget / objects as u64).max(self.fig11_min_steps)
    }

    fn jobs(&self) -> Vec<Job> {
        let mut jobs = Vec::new();
        for &seed in &self.seeds {
            jobs.push(Job {
                figure: Figure::Fig8,
                x: 10.0,
                seed,
                steps: self.fig8_steps,
                config: self.base.clone(),
            });
            for &alpha in &self.fig9_alphas {
                let mut config = self.base.clone();
                config.agent.alpha = alpha;
                jobs.push(Job {
                    figure: Figure::Fig9,
                    x: alpha,
                    seed,
                    steps: self.sweep_steps,
                    config,
                });
            }
            for &gamma in &self.fig10_gammas {
                let mut config = self.base.clone();
                config.agent.gamma = gamma;
                jobs.push(Job {
                    figure: Figure::Fig10,
                    x: gamma,
                    seed,
                    steps: self.sweep_steps,
                    config,
                });
            }
            for &n in &self.fig11_objects {
                let mut config = self.base.clone();
                config.world.objects = n;
                jobs.push(Job {
                    figure: Figure::Fig11,
                    x: n as f64,
                    seed,
                    steps: self.fig11_steps(n),
                    config,
                });
            }
        }
        jobs
    }

    pub fn total_steps(&self) -> u64 {
        self.jobs().iter().map(|j| j.steps).sum()
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Figure {
    Fig8,
    Fig9,
    Fig10,
    Fig11,
}

#[derive(Clone, Debug)]
struct Job {
    figure: Figure,
    x: f64,
    seed: u64,
    steps: u64,
    config: Config,
}

/// One training run's learning curve.
#[derive(Clone, Debug)]
pub struct Run {
    pub figure: Figure,
    /// The swept value: N for Figs. 8 and 11, α for Fig. 9, γ for Fig. 10.
    pub x: f64,
    pub seed: u64,
    pub window: u64,
    pub curve: Vec<f64>,
    pub seconds: f64,
}

impl Run {
    pub fn plateau(&self) -> f64 {
        plateau(&self.curve)
    }

    pub fn convergence_step(&self) -> Option<u64> {
        convergence_step(&self.curve, self.window)
    }
}

/// Every run of a plan.
#[derive(Clone, Debug)]
pub struct Results {
    pub runs: Vec<Run>,
    pub seconds: f64,
}

/// One point of a figure over its seeds.
#[derive(Clone, Debug)]
pub struct Point {
    pub x: f64,
    pub plateau: Spread,
    /// Convergence steps of the seeds that converged.
    pub convergence: Vec<u64>,
    /// Seeds whose plateau stayed below the learned floor.
    pub not_learned: usize,
    pub seeds: usize,
}

impl Results {
    pub fn of(&self, figure: Figure) -> impl Iterator<Item = &Run> {
        self.runs.iter().filter(move |r| r.figure == figure)
    }

    /// The figure's points, in increasing x, each over its seeds.
    pub fn points(&self, figure: Figure) -> Vec<Point> {
        let mut xs: Vec<f64> = self.of(figure).map(|r| r.x).collect();
        xs.sort_by(f64::total_cmp);
        xs.dedup();
        xs.into_iter()
            .map(|x| {
                let runs: Vec<&Run> = self.of(figure).filter(|r| r.x == x).collect();
                let plateaus: Vec<f64> = runs.iter().map(|r| r.plateau()).collect();
                Point {
                    x,
                    plateau: Spread::of(&plateaus),
                    convergence: runs.iter().filter_map(|r| r.convergence_step()).collect(),
                    not_learned: runs.iter().filter(|r| !learned(&r.curve)).count(),
                    seeds: runs.len(),
                }
            })
            .collect()
    }
}

/// Runs every job of the plan on rayon's pool (one thread per core), longest first so
/// that the cores finish together. `progress(done, total)` is called after each run.
pub fn run_plan(plan: &Plan, progress: impl Fn(usize, usize) + Sync) -> Results {
    let started = std::time::Instant::now();
    let mut jobs = plan.jobs();
    jobs.sort_by_key(|j| std::cmp::Reverse(j.steps * (j.config.world.objects as u64 + 4)));
    let done = AtomicUsize::new(0);
    let total = jobs.len();
    let runs = jobs
        .into_par_iter()
        .map(|job| {
            let t = std::time::Instant::now();
            let mut trainer = Trainer::new(&job.config, None, job.seed);
            let mut curve = Vec::with_capacity((job.steps / job.config.training.window) as usize);
            trainer.run(job.steps, |p| curve.push(p.avg_reward), || true);
            progress(done.fetch_add(1, Ordering::SeqCst) + 1, total);
            Run {
                figure: job.figure,
                x: job.x,
                seed: job.seed,
                window: job.config.training.window,
                curve,
                seconds: t.elapsed().as_secs_f64(),
            }
        })
        .collect();
    Results {
        runs,
        seconds: started.elapsed().as_secs_f64(),
    }
}
