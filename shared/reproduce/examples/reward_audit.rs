//! What the step reward of a trained run pays for, and how much each reading of the
//! paper that pushq could have made differently moves the plateau. Runs the headless
//! trainer's loop (`pushq_learning::Trainer::step`, re-written here so that it can be
//! instrumented and varied), trains for `--steps`, and tallies the last `--audit` steps:
//!
//! `cargo run --release -p pushq-reproduce --example reward_audit -- [--steps N]
//!  [--audit N] [--seed S] [--objects N] [--config FILE] [--bootstrap-replaced]
//!  [--reward-after-replacement] [--sum-reward] [--unit-diagonal]`
//!
//! With no variant flag the loop is the trainer's, bit for bit (same seed, same plateau).
//! The variants (docs/reproduction.md, "Is pushq's world kinder than the paper's?"):
//! `--bootstrap-replaced` backs a re-placed ball up towards its new state (Fig. 4 has no
//! episode end); `--reward-after-replacement` measures a ball's reward from where it was
//! put back; `--sum-reward` reads the step reward as the sum over balls (the curve only,
//! nothing learned changes); `--unit-diagonal` makes a diagonal one step long.

use pushq_learning::{Agent, BallTransition, Config, Grid, Learner, QTable, plateau};
use pushq_reproduce::analysis::SMOOTHING_STEPS;
use pushq_world::{Action, World};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

#[derive(Default)]
struct Tally {
    steps: u64,
    greedy_steps: u64,
    rewarded: u64,
    rewarded_greedy: u64,
    ball_rewards: u64,
    /// Rewarded steps by how many balls earned (1, 2, 3+).
    earners: [u64; 3],
    /// Earning balls: in contact with the tool after the step, or moved by balls only.
    earn_touching_tool: u64,
    earn_ball_only: u64,
    /// Earning balls by their x displacement in cells: < 1, 1–2, 2–3, ≥ 3.
    earn_dx: [u64; 4],
    /// Earning balls moved more along y than along x.
    earn_steep: u64,
    /// Earning balls that were also put back this step.
    earn_replaced: u64,
    /// Balls put back, by the edge they reached: right, left, top/bottom.
    exits: [u64; 3],
    /// Rewarded steps by action.
    by_action: [u64; 8],
    /// Steps in which the tool did not move.
    tool_still: u64,
    /// Steps after which some ball touches the tool, and of those the unrewarded ones.
    contact: u64,
    contact_unrewarded: u64,
    /// Greedy steps on which the best value of Q(S, ·) was shared by several actions.
    greedy_ties: u64,
}

fn main() -> Result<(), String> {
    let mut steps: u64 = 4_000_000;
    let mut audit: u64 = 1_000_000;
    let mut seed: u64 = 1;
    let mut objects: Option<usize> = None;
    let mut config = Config::default();
    let mut bootstrap_replaced = false;
    let mut reward_after = false;
    let mut sum_reward = false;
    let mut unit_diagonal = false;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = || args.next().ok_or(format!("{a} needs a value"));
        match a.as_str() {
            "--steps" => steps = value()?.parse().map_err(|e| format!("{e}"))?,
            "--audit" => audit = value()?.parse().map_err(|e| format!("{e}"))?,
            "--seed" => seed = value()?.parse().map_err(|e| format!("{e}"))?,
            "--objects" => objects = Some(value()?.parse().map_err(|e| format!("{e}"))?),
            "--config" => {
                config = Config::load(std::path::Path::new(&value()?)).map_err(|e| e.to_string())?
            }
            "--bootstrap-replaced" => bootstrap_replaced = true,
            "--reward-after-replacement" => reward_after = true,
            "--sum-reward" => sum_reward = true,
            "--unit-diagonal" => unit_diagonal = true,
            other => return Err(format!("unknown argument {other}")),
        }
    }
    if let Some(n) = objects {
        config.world.objects = n;
    }
    config.validate().map_err(|(f, m)| format!("{f}: {m}"))?;

    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let mut world = World::new(config.world.clone(), &mut rng).map_err(|e| e.to_string())?;
    let grid = Grid::new(config.grid, &config.world);
    let mut agent = Agent::new(QTable::zeros(grid.states()), config.agent);
    let mut learner = Learner::new(&config.method, grid.states());
    let reward = config.reward;
    let cfg = config.world.clone();
    let reach = cfg.tool_radius() + cfg.ball_radius();
    let (cells_per_mm, _) = grid.cells_per_mm();
    let eps = config.agent.epsilon;

    let state_of = |world: &World| {
        let tool = world.tool();
        world
            .balls()
            .iter()
            .map(|&b| grid.state(b, tool))
            .collect::<Vec<_>>()
    };
    let mut states = state_of(&world);
    let mut transitions = Vec::new();
    let window = config.training.window;
    let mut curve = Vec::new();
    let (mut win_sum, mut win_n) = (0.0, 0u64);
    let mut t = Tally::default();
    let audit_from = steps.saturating_sub(audit);

    for step in 0..steps {
        // Agent::act, with the exploration draw visible.
        let explore = eps > 0.0 && rng.random::<f64>() < eps;
        if step >= steps.saturating_sub(audit) && !explore {
            let q = agent.global_values(&states);
            let best = q.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            if q.iter().filter(|&&v| v == best).count() > 1 {
                t.greedy_ties += 1;
            }
        }
        let action = if explore {
            Action::ALL[rng.random_range(0..Action::COUNT)]
        } else {
            agent.greedy(&states, &mut rng)
        };
        let tool_before = world.tool();
        if unit_diagonal {
            let d = action.direction();
            let target = world.magnet() + d * (cfg.step.0 / d.norm());
            world.move_magnet_to(target, &mut rng);
        } else {
            world.step(action, &mut rng);
        }
        let report = world.report().clone();
        let next = state_of(&world);
        let mut step_reward: f64 = 0.0;
        let mut earned = 0usize;
        transitions.clear();
        let auditing = step >= audit_from;
        for i in 0..states.len() {
            let after = if reward_after {
                world.balls()[i]
            } else {
                report.end(i)
            };
            let r = reward.reward(&grid, report.start(i), after);
            if r > 0.0 {
                earned += 1;
            }
            step_reward = if sum_reward {
                step_reward + r
            } else {
                step_reward.max(r)
            };
            let replaced = report.was_replaced(i);
            transitions.push(BallTransition {
                state: states[i],
                reward: r,
                next: (bootstrap_replaced || !replaced).then_some(next[i]),
            });
            if auditing {
                if replaced {
                    let e = report.end(i);
                    let k = if e.x >= cfg.width.0 - cfg.ball_radius() {
                        0
                    } else if e.x <= cfg.ball_radius() {
                        1
                    } else {
                        2
                    };
                    t.exits[k] += 1;
                }
                if r > 0.0 {
                    let d = report.displacement(i);
                    let touching = (report.end(i) - world.tool()).norm() <= reach + 1e-6;
                    if touching {
                        t.earn_touching_tool += 1;
                    } else {
                        t.earn_ball_only += 1;
                    }
                    let dx_cells = d.x * cells_per_mm;
                    t.earn_dx[(dx_cells.max(0.0) as usize).min(3)] += 1;
                    if d.y.abs() > d.x {
                        t.earn_steep += 1;
                    }
                    if replaced {
                        t.earn_replaced += 1;
                    }
                }
            }
        }
        learner.step(&mut agent, action, &transitions, &mut rng);
        states = next;
        win_sum += step_reward;
        win_n += 1;
        if win_n == window {
            curve.push(win_sum / window as f64);
            win_sum = 0.0;
            win_n = 0;
        }
        if auditing {
            t.steps += 1;
            if !explore {
                t.greedy_steps += 1;
            }
            if (world.tool() - tool_before).norm() == 0.0 {
                t.tool_still += 1;
            }
            let touching = world
                .balls()
                .iter()
                .any(|b| (b - world.tool()).norm() <= reach + 1e-6);
            if touching {
                t.contact += 1;
                if earned == 0 {
                    t.contact_unrewarded += 1;
                }
            }
            t.ball_rewards += earned as u64;
            if earned > 0 {
                t.rewarded += 1;
                if !explore {
                    t.rewarded_greedy += 1;
                }
                t.earners[(earned - 1).min(2)] += 1;
                t.by_action[action.index()] += 1;
            }
        }
    }
    let pct = |a: u64, b: u64| 100.0 * a as f64 / b.max(1) as f64;
    let earn = t.earn_touching_tool + t.earn_ball_only;
    let p = plateau(&curve);
    let span = (SMOOTHING_STEPS / window) as usize;
    let reach = |target: f64| {
        let mut sum: f64 = curve[..span].iter().sum();
        for end in span..=curve.len() {
            if end > span {
                sum += curve[end - 1] - curve[end - 1 - span];
            }
            if sum / span as f64 >= target {
                return format!("{:.2}", (end as u64 * window) as f64 / 1e6);
            }
        }
        "-".into()
    };
    let bin = |a: f64, b: f64| {
        let part =
            &curve[(a * 1e6) as usize / window as usize..(b * 1e6) as usize / window as usize];
        part.iter().sum::<f64>() / part.len() as f64
    };
    println!(
        "plateau (last 25 %) {p:.4}; take-off (half plateau) {} M, 90 % {} M; 0.4-0.6 {:.3}, 0.6-0.8 {:.3}, 0.8-1.0 {:.3}, 1.8-2.0 {:.3}; audit over the last {} steps:",
        reach(0.5 * p),
        reach(0.9 * p),
        bin(0.4, 0.6),
        bin(0.6, 0.8),
        bin(0.8, 1.0),
        bin(1.8, 2.0),
        t.steps
    );
    println!(
        "  step reward (max over balls) {:.4}, per-ball sum {:.4} ({:.2} balls per rewarded step)",
        t.rewarded as f64 / t.steps as f64,
        t.ball_rewards as f64 / t.steps as f64,
        t.ball_rewards as f64 / t.rewarded.max(1) as f64
    );
    println!(
        "  rewarded steps by earners: 1 {:.1} %, 2 {:.1} %, 3+ {:.1} %",
        pct(t.earners[0], t.rewarded),
        pct(t.earners[1], t.rewarded),
        pct(t.earners[2], t.rewarded)
    );
    println!(
        "  greedy steps {:.1} %, rewarded {:.4} of greedy, {:.4} of exploring steps",
        pct(t.greedy_steps, t.steps),
        t.rewarded_greedy as f64 / t.greedy_steps.max(1) as f64,
        (t.rewarded - t.rewarded_greedy) as f64 / (t.steps - t.greedy_steps).max(1) as f64
    );
    println!(
        "  earning balls: touching the tool {:.1} %, moved by balls only {:.1} %; dx < 1 cell {:.1} %, 1-2 {:.1} %, 2-3 {:.1} %, >= 3 {:.1} %; |dy| > dx {:.1} %; put back the same step {:.1} %",
        pct(t.earn_touching_tool, earn),
        pct(t.earn_ball_only, earn),
        pct(t.earn_dx[0], earn),
        pct(t.earn_dx[1], earn),
        pct(t.earn_dx[2], earn),
        pct(t.earn_dx[3], earn),
        pct(t.earn_steep, earn),
        pct(t.earn_replaced, earn)
    );
    println!(
        "  balls put back per 1000 steps: right {:.2}, left {:.2}, top/bottom {:.2}; tool still {:.1} % of steps",
        1000.0 * t.exits[0] as f64 / t.steps as f64,
        1000.0 * t.exits[1] as f64 / t.steps as f64,
        1000.0 * t.exits[2] as f64 / t.steps as f64,
        pct(t.tool_still, t.steps)
    );
    println!(
        "  steps ending with a ball at the tool {:.1} % (unrewarded {:.1} % of steps); rewarded steps per ball put back {:.1}, steps per ball put back {:.1}",
        pct(t.contact, t.steps),
        pct(t.contact_unrewarded, t.steps),
        t.rewarded as f64 / (t.exits.iter().sum::<u64>()).max(1) as f64,
        t.steps as f64 / (t.exits.iter().sum::<u64>()).max(1) as f64
    );
    println!(
        "  greedy steps with tied best actions {:.2} %",
        pct(t.greedy_ties, t.greedy_steps)
    );
    let names: Vec<String> = Action::ALL
        .iter()
        .map(|a| format!("{a} {:.1} %", pct(t.by_action[a.index()], t.rewarded)))
        .collect();
    println!("  rewarded steps by action: {}", names.join(", "));
    Ok(())
}
