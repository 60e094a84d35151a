//! The runs behind each figure, and running them all on every core with rayon.
//! Every run is headless training from an empty table with its own seed.

use crate::analysis::{Spread, convergence_step, learned, plateau};
use pushq_learning::{Config, MethodConfig, ModelParams, SweepParams, Trainer};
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
    /// The methods figure: `dyna` and `ps` at each N of Fig. 11 (whose runs are `q`'s),
    /// with their own seeds and `methods_budget / N` steps (at least `methods_min_steps`).
    pub methods: Vec<MethodConfig>,
    pub methods_objects: Vec<usize>,
    pub methods_seeds: Vec<u64>,
    pub methods_budget: u64,
    pub methods_min_steps: u64,
    /// The figures to run; the methods figure also runs Fig. 11 (its `q`).
    pub figures: Vec<Figure>,
}

/// The methods figure's steps at N objects are `METHODS_BUDGET / N`, at least
/// `METHODS_MIN_STEPS`: 2.4× `dyna`'s and `ps`'s convergence step at N = 1 and 6.6× at
/// N = 10 (docs/reproduction.md), so that every N converges before its plateau tail.
pub const METHODS_BUDGET: u64 = 10_000_000;
pub const METHODS_MIN_STEPS: u64 = 1_000_000;

/// `dyna` and `ps` as the methods figure runs them: h = 10 outcomes, K = 100.
pub fn planning_methods() -> Vec<MethodConfig> {
    let model = ModelParams::default();
    let planning_steps = pushq_learning::method::DEFAULT_PLANNING_STEPS;
    vec![
        MethodConfig::Dyna {
            model,
            planning_steps,
        },
        MethodConfig::Ps {
            model,
            planning_steps,
            sweep: SweepParams::default(),
        },
    ]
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
            methods: planning_methods(),
            methods_objects: (1..=10).collect(),
            methods_seeds: vec![1, 2, 3],
            methods_budget: METHODS_BUDGET,
            methods_min_steps: METHODS_MIN_STEPS,
            figures: Figure::ALL.to_vec(),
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
            methods_objects: vec![10],
            methods_seeds: vec![1],
            methods_budget: 3_000_000,
            methods_min_steps: 300_000,
            ..Plan::full(base)
        }
    }

    /// Whether the plan runs `figure`'s jobs.
    pub fn runs(&self, figure: Figure) -> bool {
        self.figures.contains(&figure)
            || (figure == Figure::Fig11 && self.figures.contains(&Figure::Methods))
    }

    fn fig11_steps(&self, objects: usize) -> u64 {
        (self.fig11_budget / objects as u64).max(self.fig11_min_steps)
    }

    pub fn methods_steps(&self, objects: usize) -> u64 {
        (self.methods_budget / objects as u64).max(self.methods_min_steps)
    }

    fn jobs(&self) -> Vec<Job> {
        let mut jobs = Vec::new();
        let job = |figure, x, seed, steps, config| Job {
            figure,
            x,
            seed,
            steps,
            config,
        };
        for &seed in &self.seeds {
            if self.runs(Figure::Fig8) {
                jobs.push(job(
                    Figure::Fig8,
                    10.0,
                    seed,
                    self.fig8_steps,
                    self.base.clone(),
                ));
            }
            if self.runs(Figure::Fig9) {
                for &alpha in &self.fig9_alphas {
                    let mut config = self.base.clone();
                    config.agent.alpha = alpha;
                    jobs.push(job(Figure::Fig9, alpha, seed, self.sweep_steps, config));
                }
            }
            if self.runs(Figure::Fig10) {
                for &gamma in &self.fig10_gammas {
                    let mut config = self.base.clone();
                    config.agent.gamma = gamma;
                    jobs.push(job(Figure::Fig10, gamma, seed, self.sweep_steps, config));
                }
            }
            if self.runs(Figure::Fig11) {
                for &n in &self.fig11_objects {
                    let mut config = self.base.clone();
                    config.world.objects = n;
                    jobs.push(job(
                        Figure::Fig11,
                        n as f64,
                        seed,
                        self.fig11_steps(n),
                        config,
                    ));
                }
            }
        }
        if self.runs(Figure::Methods) {
            for &seed in &self.methods_seeds {
                for method in &self.methods {
                    for &n in &self.methods_objects {
                        let mut config = self.base.clone();
                        config.world.objects = n;
                        config.method = *method;
                        jobs.push(job(
                            Figure::Methods,
                            n as f64,
                            seed,
                            self.methods_steps(n),
                            config,
                        ));
                    }
                }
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
    /// Beyond the paper (issue 12): real steps to converge of `q`, `dyna` and `ps` vs N.
    Methods,
}

impl Figure {
    pub const ALL: [Figure; 5] = [
        Figure::Fig8,
        Figure::Fig9,
        Figure::Fig10,
        Figure::Fig11,
        Figure::Methods,
    ];

    /// Its name on the command line and in file names: `fig8` … `fig11`, `methods`.
    pub fn name(self) -> &'static str {
        match self {
            Figure::Fig8 => "fig8",
            Figure::Fig9 => "fig9",
            Figure::Fig10 => "fig10",
            Figure::Fig11 => "fig11",
            Figure::Methods => "methods",
        }
    }
}

#[derive(Clone, Debug)]
struct Job {
    figure: Figure,
    x: f64,
    seed: u64,
    steps: u64,
    config: Config,
}

impl Job {
    /// Relative run time: a `q` step costs about N + 4 table rows, and a planning
    /// backup about 50 of those (measured: `dyna`, K = 100, ≈ 400× a `q` step at N = 10).
    fn cost(&self) -> u64 {
        let planning = match self.config.method {
            MethodConfig::Q => 0,
            MethodConfig::Dyna { planning_steps, .. } | MethodConfig::Ps { planning_steps, .. } => {
                planning_steps as u64
            }
        };
        self.steps * (self.config.world.objects as u64 + 4 + 50 * planning)
    }
}

/// One training run's learning curve.
#[derive(Clone, Debug)]
pub struct Run {
    pub figure: Figure,
    /// The swept value: N for Figs. 8, 11 and the methods, α for Fig. 9, γ for Fig. 10.
    pub x: f64,
    /// `q`, `dyna` or `ps`.
    pub method: &'static str,
    pub seed: u64,
    pub window: u64,
    pub curve: Vec<f64>,
    pub steps: u64,
    /// Backups made, direct and planned.
    pub backups: u64,
    /// Wall time of the run on one thread (beside the plan's other runs).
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
    pub fn of(&self, figure: Figure) -> impl Iterator<Item = &Run> + Clone {
        self.runs.iter().filter(move |r| r.figure == figure)
    }

    /// The runs of one learning method vs N: Fig. 11's for `q`, the methods figure's for
    /// the others.
    pub fn of_method<'a>(&'a self, method: &'a str) -> impl Iterator<Item = &'a Run> + Clone {
        let figure = if method == "q" {
            Figure::Fig11
        } else {
            Figure::Methods
        };
        self.of(figure).filter(move |r| r.method == method)
    }

    /// The figure's points, in increasing x, each over its seeds.
    pub fn points(&self, figure: Figure) -> Vec<Point> {
        Self::points_of(self.of(figure))
    }

    /// [`Results::points`] of one method's runs vs N.
    pub fn method_points(&self, method: &str) -> Vec<Point> {
        Self::points_of(self.of_method(method))
    }

    fn points_of<'a>(runs: impl Iterator<Item = &'a Run> + Clone) -> Vec<Point> {
        let mut xs: Vec<f64> = runs.clone().map(|r| r.x).collect();
        xs.sort_by(f64::total_cmp);
        xs.dedup();
        xs.into_iter()
            .map(|x| {
                let runs: Vec<&Run> = runs.clone().filter(|r| r.x == x).collect();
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
    jobs.sort_by_key(|j| std::cmp::Reverse(j.cost()));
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
                method: job.config.method.name(),
                seed: job.seed,
                window: job.config.training.window,
                curve,
                steps: job.steps,
                backups: trainer.learner().backups(),
                seconds: t.elapsed().as_secs_f64(),
            }
        })
        .collect();
    Results {
        runs,
        seconds: started.elapsed().as_secs_f64(),
    }
}
