//! Writes each figure's CSV and PNG, and `report.md`: our numbers beside the paper's,
//! and the checks the reproduction is held to.

use crate::analysis::{CONVERGED_FRACTION, LEARNED_FLOOR, PLATEAU_TAIL, SMOOTHING_STEPS, Spread};
use crate::experiments::{Figure, Plan, Point, Results};
use crate::plot::{self, CurvePlot, PointPlot};
use crate::{ReproduceError, paper};
use std::fmt::Write as _;
use std::path::Path;

/// Steps per point of the Fig. 8 plot and CSV (10 curve windows).
const FIG8_BIN: u64 = 20_000;

fn write(path: &Path, text: &str) -> Result<(), ReproduceError> {
    std::fs::write(path, text).map_err(|source| ReproduceError::Io {
        path: path.into(),
        source,
    })
}

/// Fig. 8 over seeds, binned: (steps in M, mean, min, max, per-seed values).
fn fig8_bins(results: &Results) -> Vec<(f64, f64, f64, f64, Vec<f64>)> {
    let runs: Vec<_> = results.of(Figure::Fig8).collect();
    let Some(first) = runs.first() else {
        return Vec::new();
    };
    let per_bin = (FIG8_BIN / first.window).max(1) as usize;
    let bins = runs.iter().map(|r| r.curve.len()).min().unwrap_or(0) / per_bin;
    (0..bins)
        .map(|b| {
            let seeds: Vec<f64> = runs
                .iter()
                .map(|r| {
                    r.curve[b * per_bin..(b + 1) * per_bin].iter().sum::<f64>() / per_bin as f64
                })
                .collect();
            let s = Spread::of(&seeds);
            let end = ((b + 1) * per_bin) as f64 * first.window as f64 / 1e6;
            (end, s.mean, s.min, s.max, seeds)
        })
        .collect()
}

/// Mean step reward of Fig. 8's runs between two step counts (M), over seeds.
fn fig8_range(results: &Results, from: f64, to: f64) -> Spread {
    let values: Vec<f64> = results
        .of(Figure::Fig8)
        .map(|r| {
            let a = (from * 1e6 / r.window as f64) as usize;
            let b = ((to * 1e6 / r.window as f64) as usize).min(r.curve.len());
            r.curve[a.min(b)..b].iter().sum::<f64>() / (b - a.min(b)).max(1) as f64
        })
        .collect();
    Spread::of(&values)
}

fn seeds_csv(results: &Results, figure: Figure, x_name: &str) -> String {
    let mut out = format!("{x_name},seed,plateau,convergence_step,steps\n");
    let mut runs: Vec<_> = results.of(figure).collect();
    runs.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.seed.cmp(&b.seed)));
    for r in runs {
        let conv = r
            .convergence_step()
            .map_or(String::new(), |s| s.to_string());
        let steps = r.curve.len() as u64 * r.window;
        let _ = writeln!(
            out,
            "{},{},{:.6},{},{}",
            r.x,
            r.seed,
            r.plateau(),
            conv,
            steps
        );
    }
    out
}

fn plateau_series(points: &[Point]) -> Vec<(f64, f64, f64, f64)> {
    points
        .iter()
        .map(|p| (p.x, p.plateau.mean, p.plateau.min, p.plateau.max))
        .collect()
}

fn convergence_spread(p: &Point) -> Option<Spread> {
    (!p.convergence.is_empty())
        .then(|| Spread::of(&p.convergence.iter().map(|&s| s as f64).collect::<Vec<_>>()))
}

pub fn write_all(plan: &Plan, results: &Results, out: &Path) -> Result<(), ReproduceError> {
    if plan.runs(Figure::Fig8) {
        write_fig8(plan, results, out)?;
    }
    let p9 = results.points(Figure::Fig9);
    let p10 = results.points(Figure::Fig10);
    for (figure, points, x_name, title, x_label, log_x, reference) in [
        (
            Figure::Fig9,
            &p9,
            "alpha",
            "Fig. 9: plateau average reward vs α (N = 10, γ = 0.5)",
            "α (log scale)",
            true,
            &paper::FIG9[..],
        ),
        (
            Figure::Fig10,
            &p10,
            "gamma",
            "Fig. 10: plateau average reward vs γ (N = 10, α = 0.1)",
            "γ",
            false,
            &paper::FIG10[..],
        ),
    ] {
        if !plan.runs(figure) {
            continue;
        }
        let name = figure.name();
        write(
            &out.join(format!("{name}.csv")),
            &seeds_csv(results, figure, x_name),
        )?;
        plot::points(
            &out.join(format!("{name}.png")),
            &PointPlot {
                title,
                x_label,
                y_label: "plateau average reward",
                log_x,
                log_y: false,
                ours: &plateau_series(points),
                paper: reference,
            },
        )?;
    }
    let p11 = results.points(Figure::Fig11);
    if plan.runs(Figure::Fig11) {
        write_fig11(results, &p11, out)?;
    }
    if plan.runs(Figure::Methods) {
        write_methods(plan, results, out)?;
    }
    write(
        &out.join("report.md"),
        &report_text(plan, results, &p9, &p10, &p11),
    )
}

fn write_fig8(plan: &Plan, results: &Results, out: &Path) -> Result<(), ReproduceError> {
    let bins = fig8_bins(results);
    let mut csv = String::from("steps,mean_avg_reward,min,max");
    for s in &plan.seeds {
        let _ = write!(csv, ",seed_{s}");
    }
    csv.push('\n');
    for (x, mean, min, max, seeds) in &bins {
        let _ = write!(
            csv,
            "{},{mean:.6},{min:.6},{max:.6}",
            (x * 1e6).round() as u64
        );
        for v in seeds {
            let _ = write!(csv, ",{v:.6}");
        }
        csv.push('\n');
    }
    write(&out.join("fig8.csv"), &csv)?;
    let ours8: Vec<_> = bins.iter().map(|b| (b.0, b.1, b.2, b.3)).collect();
    plot::curve(
        &out.join("fig8.png"),
        &CurvePlot {
            title: "Fig. 8: average reward vs steps (N = 10, α = 0.1, γ = 0.5)",
            x_label: "steps (millions)",
            y_label: "average reward (per 20 k steps)",
            ours: &ours8,
            paper: &paper::FIG8,
        },
    )
}

fn write_fig11(results: &Results, p11: &[Point], out: &Path) -> Result<(), ReproduceError> {
    write(
        &out.join("fig11.csv"),
        &seeds_csv(results, Figure::Fig11, "objects"),
    )?;
    let ours11: Vec<_> = p11
        .iter()
        .filter_map(|p| {
            convergence_spread(p).map(|s| (p.x, s.mean / 1e6, s.min / 1e6, s.max / 1e6))
        })
        .collect();
    let paper11: Vec<(f64, f64)> = paper::FIG11
        .iter()
        .filter(|(n, _)| p11.iter().any(|p| p.x == *n as f64))
        .map(|&(n, m)| (n as f64, m))
        .collect();
    plot::points(
        &out.join("fig11.png"),
        &PointPlot {
            title: "Fig. 11: steps to converge vs number of objects (α = 0.1, γ = 0.5)",
            x_label: "objects N",
            y_label: "steps to converge (millions, log scale)",
            log_x: false,
            log_y: true,
            ours: &ours11,
            paper: &paper11,
        },
    )
}

/// The methods compared: `q` (Fig. 11's runs), then the plan's planning methods.
fn method_names(plan: &Plan) -> Vec<&'static str> {
    std::iter::once("q")
        .chain(plan.methods.iter().map(|m| m.name()))
        .collect()
}

/// The N at which the methods are compared in detail, as the issue asks.
const METHODS_DETAIL_N: f64 = 10.0;

/// Each method's curve at N = 10 over the methods' steps there, binned, over seeds.
fn methods_curves(plan: &Plan, results: &Results, method: &str) -> Vec<(f64, f64, f64, f64)> {
    let steps = plan.methods_steps(METHODS_DETAIL_N as usize);
    let runs: Vec<_> = results
        .of_method(method)
        .filter(|r| r.x == METHODS_DETAIL_N)
        .collect();
    let Some(first) = runs.first() else {
        return Vec::new();
    };
    let per_bin = (FIG8_BIN / first.window).max(1) as usize;
    let len = runs
        .iter()
        .map(|r| r.curve.len())
        .min()
        .unwrap_or(0)
        .min((steps / first.window) as usize);
    (0..len / per_bin)
        .map(|b| {
            let seeds: Vec<f64> = runs
                .iter()
                .map(|r| {
                    r.curve[b * per_bin..(b + 1) * per_bin].iter().sum::<f64>() / per_bin as f64
                })
                .collect();
            let s = Spread::of(&seeds);
            let end = ((b + 1) * per_bin) as f64 * first.window as f64 / 1e6;
            (end, s.mean, s.min, s.max)
        })
        .collect()
}

fn method_series<'a>(
    names: &'a [&'static str],
    data: &'a [Vec<(f64, f64, f64, f64)>],
) -> Vec<plot::Series<'a>> {
    names
        .iter()
        .zip(data)
        .zip(plot::METHOD_COLOURS)
        .filter(|((_, points), _)| !points.is_empty())
        .map(|((name, points), color)| plot::Series {
            label: name,
            color,
            points,
        })
        .collect()
}

fn write_methods(plan: &Plan, results: &Results, out: &Path) -> Result<(), ReproduceError> {
    let names = method_names(plan);
    let mut csv =
        String::from("method,objects,seed,plateau,convergence_step,steps,seconds,backups\n");
    for &name in &names {
        let mut runs: Vec<_> = results.of_method(name).collect();
        runs.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.seed.cmp(&b.seed)));
        for r in runs {
            let conv = r
                .convergence_step()
                .map_or(String::new(), |s| s.to_string());
            let _ = writeln!(
                csv,
                "{name},{},{},{:.6},{conv},{},{:.3},{}",
                r.x,
                r.seed,
                r.plateau(),
                r.steps,
                r.seconds,
                r.backups
            );
        }
    }
    write(&out.join("methods.csv"), &csv)?;

    let convergence: Vec<Vec<(f64, f64, f64, f64)>> = names
        .iter()
        .map(|&name| {
            results
                .method_points(name)
                .iter()
                .filter_map(|p| {
                    convergence_spread(p).map(|s| (p.x, s.mean / 1e6, s.min / 1e6, s.max / 1e6))
                })
                .collect()
        })
        .collect();
    let curves: Vec<_> = names
        .iter()
        .map(|&name| methods_curves(plan, results, name))
        .collect();
    let mut csv = String::from("steps");
    for name in &names {
        let _ = write!(csv, ",{name}");
    }
    csv.push('\n');
    for (i, point) in curves[0].iter().enumerate() {
        let _ = write!(csv, "{}", (point.0 * 1e6).round() as u64);
        for c in &curves {
            match c.get(i) {
                Some(p) => {
                    let _ = write!(csv, ",{:.6}", p.1);
                }
                None => csv.push(','),
            }
        }
        csv.push('\n');
    }
    write(&out.join("methods_curves.csv"), &csv)?;

    let convergence_series = method_series(&names, &convergence);
    let curve_series = method_series(&names, &curves);
    plot::lines(
        &out.join("methods.png"),
        &plot::LinesPlot {
            title: "Real steps to converge vs N: q, dyna and ps (K = 100, h = 10)",
            x_label: "objects N",
            y_label: "real steps to converge (millions, log scale)",
            log_y: true,
            bars: true,
            series: &convergence_series,
        },
    )?;
    plot::lines(
        &out.join("methods_curves.png"),
        &plot::LinesPlot {
            title: "Average reward vs real steps at N = 10: q, dyna and ps",
            x_label: "real steps (millions)",
            y_label: "average reward (per 20 k steps)",
            log_y: false,
            bars: false,
            series: &curve_series,
        },
    )
}

fn spread_text(s: Spread, scale: f64, digits: usize) -> String {
    format!(
        "{:.d$} ({:.d$}–{:.d$})",
        s.mean / scale,
        s.min / scale,
        s.max / scale,
        d = digits
    )
}

/// Fig. 8's plateau must lie within this fraction of the paper's 0.415.
const FIG8_TOLERANCE: f64 = 0.10;
/// Fig. 10 is flat: every γ in [0.2, 0.8] within this of the γ = 0.5 plateau.
const FIG10_FLAT: f64 = 0.03;
/// Fig. 9: α = 1 keeps at most this fraction of the best plateau (the paper: 52 %).
const FIG9_ALPHA1_MAX: f64 = 0.75;

/// The checks of the reproduction (those of issue 11), each `(what, ours, passed)`.
pub fn checks(results: &Results) -> Vec<(String, String, bool)> {
    let mut checks = Vec::new();
    fig8_checks(results, &mut checks);
    fig10_checks(results, &mut checks);
    fig9_checks(results, &mut checks);
    fig11_checks(results, &mut checks);
    methods_checks(results, &mut checks);
    checks
}

fn fig8_checks(results: &Results, checks: &mut Vec<(String, String, bool)>) {
    if results.of(Figure::Fig8).next().is_none() {
        return;
    }
    let paper8 = paper::FIG8[paper::FIG8.len() - 1].2;
    let plateaus: Vec<f64> = results.of(Figure::Fig8).map(|r| r.plateau()).collect();
    let p8 = Spread::of(&plateaus);
    let (lo, hi) = (
        paper8 * (1.0 - FIG8_TOLERANCE),
        paper8 * (1.0 + FIG8_TOLERANCE),
    );
    checks.push((
        format!(
            "Fig. 8: plateau (mean over seeds) within {:.0} % of {paper8} ({lo:.4}–{hi:.4})",
            FIG8_TOLERANCE * 100.0
        ),
        spread_text(p8, 1.0, 3),
        !plateaus.is_empty() && p8.mean >= lo && p8.mean <= hi,
    ));
    let start = fig8_range(results, 0.0, 0.2);
    checks.push((
        "Fig. 8: starts near zero (first 0.2 M steps < 0.1)".into(),
        format!("{:.3}", start.mean),
        start.max < 0.1,
    ));
}

fn fig10_checks(results: &Results, checks: &mut Vec<(String, String, bool)>) {
    if results.of(Figure::Fig10).next().is_none() {
        return;
    }
    let p10 = results.points(Figure::Fig10);
    let mid = p10.iter().find(|p| p.x == 0.5).map(|p| p.plateau.mean);
    let flat: Vec<&Point> = p10.iter().filter(|p| (0.2..=0.8).contains(&p.x)).collect();
    match mid {
        Some(mid) if flat.len() >= 3 => {
            let worst = flat
                .iter()
                .map(|p| p.plateau.mean - mid)
                .max_by(|a, b| a.abs().total_cmp(&b.abs()))
                .unwrap_or(0.0);
            checks.push((
                format!(
                    "Fig. 10: flat, every γ in [0.2, 0.8] within ±{FIG10_FLAT} of γ = 0.5 ({mid:.3})"
                ),
                format!(
                    "{}; largest gap {worst:+.3}",
                    flat.iter()
                        .map(|p| format!("γ {} → {:.3}", p.x, p.plateau.mean))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
                worst.abs() <= FIG10_FLAT,
            ));
        }
        _ => checks.push((
            "Fig. 10: flat for γ in [0.2, 0.8]".into(),
            "γ = 0.5 or three γ in [0.2, 0.8] not run".into(),
            false,
        )),
    }
}

fn fig9_checks(results: &Results, checks: &mut Vec<(String, String, bool)>) {
    if results.of(Figure::Fig9).next().is_none() {
        return;
    }
    let p9 = results.points(Figure::Fig9);
    if let Some((i, best)) = p9
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.plateau.mean.total_cmp(&b.1.plateau.mean))
    {
        checks.push((
            "Fig. 9: the best α is interior (not the smallest or largest tried)".into(),
            format!("best α = {} ({:.3})", best.x, best.plateau.mean),
            i > 0 && i + 1 < p9.len(),
        ));
        match p9.iter().find(|p| p.x == 1.0) {
            Some(one) => {
                let share = one.plateau.mean / best.plateau.mean;
                checks.push((
                    format!(
                        "Fig. 9: α = 1 keeps ≤ {:.0} % of the best plateau (paper: 52 %)",
                        FIG9_ALPHA1_MAX * 100.0
                    ),
                    format!("{:.3}, {:.0} %", one.plateau.mean, share * 100.0),
                    share <= FIG9_ALPHA1_MAX,
                ));
            }
            None => checks.push((
                "Fig. 9: α = 1 keeps ≤ 75 % of the best plateau".into(),
                "α = 1 not run".into(),
                false,
            )),
        }
    }
}

fn fig11_checks(results: &Results, checks: &mut Vec<(String, String, bool)>) {
    if results.of(Figure::Fig11).next().is_none() {
        return;
    }
    let p11 = results.points(Figure::Fig11);
    let conv = |n: f64| p11.iter().find(|p| p.x == n).and_then(convergence_spread);
    let all_converged = |n: f64| {
        p11.iter()
            .find(|p| p.x == n)
            .is_some_and(|p| p.convergence.len() == p.seeds)
    };
    if let (Some(c1), Some(c10)) = (conv(1.0), conv(10.0)) {
        checks.push((
            "Fig. 11: N = 10 converges within 2.4 M steps (every seed)".into(),
            spread_text(c10, 1e6, 2) + " M",
            all_converged(10.0) && c10.max <= 2.4e6,
        ));
        let ratio = c1.mean / c10.mean;
        checks.push((
            "Fig. 11: N = 10 converges ≥ 10× faster than N = 1".into(),
            format!(
                "{ratio:.1}×{}",
                if all_converged(1.0) {
                    ""
                } else {
                    " (not every N = 1 seed converged)"
                }
            ),
            ratio >= 10.0 && all_converged(1.0),
        ));
    } else {
        checks.push((
            "Fig. 11: N = 1 and N = 10 converge".into(),
            "not within the run".into(),
            false,
        ));
    }
}

/// Issue 12's aims at N = 10: the best planning method converges within this many real
/// steps in every seed (5× fewer than the paper's 1.2 M)…
const METHODS_MAX_CONVERGENCE: f64 = 240_000.0;
/// …with a plateau within this fraction of parallel Q-learning's.
const METHODS_PLATEAU_TOLERANCE: f64 = 0.03;

fn methods_checks(results: &Results, checks: &mut Vec<(String, String, bool)>) {
    let at_n = |method: &str| {
        results
            .method_points(method)
            .into_iter()
            .find(|p| p.x == METHODS_DETAIL_N)
    };
    let mut planners: Vec<&'static str> = results.of(Figure::Methods).map(|r| r.method).collect();
    planners.sort_unstable();
    planners.dedup();
    let best = planners
        .iter()
        .filter_map(|&m| at_n(m).map(|p| (m, p)))
        .filter(|(_, p)| p.convergence.len() == p.seeds)
        .min_by(|a, b| {
            let mean = |p: &Point| convergence_spread(p).map_or(f64::INFINITY, |s| s.mean);
            mean(&a.1).total_cmp(&mean(&b.1))
        });
    let Some((name, point)) = best else {
        if !planners.is_empty() {
            checks.push((
                "Methods: a planning method converges at N = 10 in every seed".into(),
                "none did".into(),
                false,
            ));
        }
        return;
    };
    let conv = convergence_spread(&point).expect("every seed converged");
    checks.push((
        format!(
            "Methods: the best ({name}) converges at N = 10 within {:.0} k real steps (every seed)",
            METHODS_MAX_CONVERGENCE / 1e3
        ),
        spread_text(conv, 1e3, 0) + " k",
        conv.max <= METHODS_MAX_CONVERGENCE,
    ));
    match at_n("q") {
        Some(q) => {
            let gap = point.plateau.mean / q.plateau.mean - 1.0;
            checks.push((
                format!(
                    "Methods: {name}'s plateau at N = 10 within {:.0} % of q's ({:.3})",
                    METHODS_PLATEAU_TOLERANCE * 100.0,
                    q.plateau.mean
                ),
                format!(
                    "{}, {:+.1} %",
                    spread_text(point.plateau, 1.0, 3),
                    gap * 100.0
                ),
                gap.abs() <= METHODS_PLATEAU_TOLERANCE,
            ));
        }
        None => checks.push((
            "Methods: plateau within 3 % of q's at N = 10".into(),
            "q (Fig. 11) not run at N = 10".into(),
            false,
        )),
    }
}

fn report_text(
    plan: &Plan,
    results: &Results,
    p9: &[Point],
    p10: &[Point],
    p11: &[Point],
) -> String {
    let mut r = String::new();
    let w = &plan.base.world;
    let figures: Vec<&str> = Figure::ALL
        .iter()
        .filter(|&&f| plan.runs(f))
        .map(|f| f.name())
        .collect();
    let _ = writeln!(
        r,
        "# pushq reproduction of Laurent & Piat: {}\n",
        figures.join(", ")
    );
    let _ = writeln!(
        r,
        "{} runs, {:.2}·10⁹ steps in {:.0} s on {} threads; seeds {:?}; step reward = 1 when at least one ball earned its reward ({:?}).",
        results.runs.len(),
        plan.total_steps() as f64 / 1e9,
        results.seconds,
        rayon::current_num_threads(),
        plan.seeds,
        plan.base.reward
    );
    let _ = writeln!(
        r,
        "World: {:.1} × {:.1} mm, tool {} mm, balls {} mm, step {:.3} mm, dead zone {:.3} mm, a ball is put back by the {:?} edge rule; grid {}×{} ({} states); ε = {}.\n",
        w.width.0,
        w.height.0,
        w.tool_diameter.0,
        w.ball_diameter.0,
        w.step.0,
        w.dead_zone.0,
        w.edge_rule,
        plan.base.grid.cells_x,
        plan.base.grid.cells_y,
        plan.base.grid.states(),
        plan.base.agent.epsilon
    );
    let _ = writeln!(
        r,
        "Plateau = mean step reward over the last {:.0} % of a run; a run whose plateau is below {LEARNED_FLOOR} did not learn. Convergence = the first step at which the {} k-step moving average reaches {:.0} % of the run's plateau (a run that did not learn, or gets there only inside its plateau tail, has not converged). Spreads are min–max over seeds.\n",
        PLATEAU_TAIL * 100.0,
        SMOOTHING_STEPS / 1000,
        CONVERGED_FRACTION * 100.0
    );
    let _ = writeln!(r, "## Checks\n\n| check | pushq | |\n|---|---|---|");
    for (what, ours, ok) in checks(results) {
        let _ = writeln!(
            r,
            "| {what} | {ours} | {} |",
            if ok { "PASS" } else { "**FAIL**" }
        );
    }

    if plan.runs(Figure::Fig8) {
        let _ = writeln!(
            r,
            "\n## Fig. 8: average reward vs steps (N = 10)\n\n![](fig8.png)\n\n| steps (M) | paper | pushq |\n|---|---|---|"
        );
        for (a, b, v) in paper::FIG8 {
            let s = fig8_range(results, a, b);
            let _ = writeln!(r, "| {a}–{b} | {v:.3} | {} |", spread_text(s, 1.0, 3));
        }
        let steps8 = plan.fig8_steps as f64 / 1e6;
        if steps8 > 2.0 {
            let s = fig8_range(results, steps8 * (1.0 - PLATEAU_TAIL), steps8);
            let _ = writeln!(
                r,
                "| {:.1}–{:.1} | – | {} |",
                steps8 * (1.0 - PLATEAU_TAIL),
                steps8,
                spread_text(s, 1.0, 3)
            );
        }
    }

    for (title, points, reference, name) in [
        (
            "Fig. 9: plateau vs α (γ = 0.5, N = 10)",
            p9,
            &paper::FIG9[..],
            "α",
        ),
        (
            "Fig. 10: plateau vs γ (α = 0.1, N = 10)",
            p10,
            &paper::FIG10[..],
            "γ",
        ),
    ] {
        if points.is_empty() {
            continue;
        }
        let png = if name == "α" {
            "fig9.png"
        } else {
            "fig10.png"
        };
        let _ = writeln!(
            r,
            "\n## {title}\n\n![]({png})\n\n| {name} | paper | pushq |\n|---|---|---|"
        );
        for p in points {
            let pv = paper::at(reference, p.x).map_or("–".into(), |v| format!("{v:.3}"));
            let _ = writeln!(r, "| {} | {pv} | {} |", p.x, spread_text(p.plateau, 1.0, 3));
        }
    }

    if plan.runs(Figure::Fig11) {
        let _ = writeln!(
            r,
            "\n## Fig. 11: steps to converge vs N\n\n![](fig11.png)\n\n| N | paper (M) | pushq (M) | converged seeds | did not learn | plateau |\n|---|---|---|---|---|---|"
        );
        for p in p11 {
            let pv = paper::FIG11
                .iter()
                .find(|(n, _)| *n as f64 == p.x)
                .map_or("–".into(), |(_, m)| format!("{m:.2}"));
            let ours = convergence_spread(p).map_or("–".into(), |s| spread_text(s, 1e6, 2));
            let _ = writeln!(
                r,
                "| {} | {pv} | {ours} | {}/{} | {} | {} |",
                p.x,
                p.convergence.len(),
                p.seeds,
                p.not_learned,
                spread_text(p.plateau, 1.0, 3)
            );
        }
    }
    if plan.runs(Figure::Methods) {
        methods_text(plan, results, &mut r);
    }
    r
}

fn methods_text(plan: &Plan, results: &Results, r: &mut String) {
    let names = method_names(plan);
    let _ = writeln!(
        r,
        "\n## Beyond the paper: q, dyna and ps (issue 12)\n\nReal steps to converge (M) and plateau by N: `q` is Fig. 11's runs ({} / N steps, at least {} M); `dyna` and `ps` ({}) run {} M / N steps, at least {} M, seeds {:?}.\n\n![](methods.png)\n",
        plan.fig11_budget / 1_000_000,
        plan.fig11_min_steps / 1_000_000,
        plan.methods
            .iter()
            .map(|m| m.label())
            .collect::<Vec<_>>()
            .join("; "),
        plan.methods_budget as f64 / 1e6,
        plan.methods_min_steps as f64 / 1e6,
        plan.methods_seeds
    );
    let points: Vec<Vec<Point>> = names.iter().map(|m| results.method_points(m)).collect();
    let _ = write!(r, "| N |");
    for name in &names {
        let _ = write!(r, " {name}: converged (M) | {name}: plateau |");
    }
    let _ = write!(r, "\n|---|");
    for _ in &names {
        let _ = write!(r, "---|---|");
    }
    r.push('\n');
    let mut xs: Vec<f64> = points.iter().flatten().map(|p| p.x).collect();
    xs.sort_by(f64::total_cmp);
    xs.dedup();
    for x in xs {
        let _ = write!(r, "| {x} |");
        for method in &points {
            match method.iter().find(|p| p.x == x) {
                Some(p) => {
                    let conv =
                        convergence_spread(p).map_or("–".into(), |s| spread_text(s, 1e6, 3));
                    let _ = write!(
                        r,
                        " {conv} ({}/{}) | {} |",
                        p.convergence.len(),
                        p.seeds,
                        spread_text(p.plateau, 1.0, 3)
                    );
                }
                None => r.push_str(" – | – |"),
            }
        }
        r.push('\n');
    }
    let _ = writeln!(
        r,
        "\n![](methods_curves.png)\n\nCompute at N = {METHODS_DETAIL_N} (each run on one thread, {} threads running side by side):\n\n| method | µs per real step | backups per real step | backups/s | real steps/s |\n|---|---|---|---|---|",
        rayon::current_num_threads()
    );
    for name in &names {
        let runs: Vec<_> = results
            .of_method(name)
            .filter(|r| r.x == METHODS_DETAIL_N)
            .collect();
        let steps: u64 = runs.iter().map(|r| r.steps).sum();
        let backups: u64 = runs.iter().map(|r| r.backups).sum();
        let seconds: f64 = runs.iter().map(|r| r.seconds).sum();
        if steps == 0 || seconds <= 0.0 {
            continue;
        }
        let _ = writeln!(
            r,
            "| {name} | {:.2} | {:.1} | {:.3} M | {:.0} |",
            seconds * 1e6 / steps as f64,
            backups as f64 / steps as f64,
            backups as f64 / seconds / 1e6,
            steps as f64 / seconds
        );
    }
}
