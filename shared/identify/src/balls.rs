//! The ball slide (`ball_slide`, `ball_slide_jitter`): a ball the tool pushed ends a
//! motion touching the tool and then slides on along its motion `m`, so at rest it is
//! `tool + reach·n + s·m̂` for some contact direction `n`: `s` solves
//! `|ball − tool − s·m̂| = reach`. Their mean is the slide, their spread the jitter
//! (see [`slide`]).

use pushq_world::WorldConfig;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

use crate::Recording;

/// A push counts when the ball's motion is this aligned with the tool–ball line
/// (cosine): a ball that left the tool in a turn is not at contact plus slide. Measured on
/// a 5-minute sim recording (slide 1.0, jitter 0.5): at 0.7 the slides' median was 1.045
/// with a tail to 5.8 mm; at 0.98 the median 1.009, nothing beyond slide · (1 + j).
const HEAD_ON: f64 = 0.98;
/// A ball moved by less than this (mm) was not pushed (tracking noise is ~0.03 mm).
const MOVED_MM: f64 = 0.3;

/// The slide of every pushed ball, one per ball and motion.
/// `intervals` are the commands' starts and rest times (ns); `latency_ns` how late a
/// frame shows the world.
pub(crate) fn gaps(
    rec: &Recording,
    intervals: &[(u64, Option<u64>)],
    latency_ns: f64,
    cfg: &WorldConfig,
) -> Vec<f64> {
    let shown: Vec<(f64, u64)> = rec
        .frames
        .iter()
        .filter_map(|(seq, f)| Some((f.captured_ns? as f64 - latency_ns, *seq)))
        .collect();
    // The last frame showing the world at or before `t`.
    let before = |t: u64| {
        let i = shown.partition_point(|(s, _)| *s <= t as f64);
        i.checked_sub(1).map(|i| shown[i])
    };
    let reach = cfg.tool_radius() + cfg.ball_radius();
    let mut out = Vec::new();
    for w in intervals.windows(2) {
        let ((start, Some(rest)), (next, _)) = (w[0], w[1]) else {
            continue;
        };
        let (Some((_, a)), Some((shown_b, b))) = (before(start), before(next)) else {
            continue;
        };
        // The frame after must show the world at rest after this motion.
        if a == b || shown_b < rest as f64 {
            continue;
        }
        let (fa, fb) = (&rec.frames[&a], &rec.frames[&b]);
        let Some(tool) = fb.tool else {
            continue;
        };
        for &(id, end) in &fb.balls {
            let Some(&(_, begin)) = fa.balls.iter().find(|(i, _)| *i == id) else {
                continue;
            };
            let motion = end - begin;
            let moved = motion.norm();
            if moved < MOVED_MM || moved > 3.0 * cfg.step.0 + reach {
                continue;
            }
            let from_tool = end - tool;
            let aligned = motion.dot(&from_tool) / (moved * from_tool.norm());
            let along = from_tool.dot(&motion) / moved;
            let disc = along * along - from_tool.norm_squared() + reach * reach;
            if disc < 0.0 {
                continue;
            }
            let gap = along - disc.sqrt();
            if aligned >= HEAD_ON && gap > -0.2 && gap < 3.0 * cfg.step.0 {
                out.push(gap.max(0.0));
            }
        }
    }
    out
}

/// Slide and jitter of `gaps` with bootstrap standard deviations (`resamples`); `None`
/// for fewer than 10 gaps. The slides are uniform over `slide · [1 − j, 1 + j]`, within
/// the median ± the interquartile range (`slide · j`): of the gaps within twice that (a
/// ball that left the tool early is further), the mean is the slide and
/// `√3 · sd / mean` the jitter.
pub(crate) fn slide(gaps: &[f64], resamples: usize, seed: u64) -> Option<[(f64, f64); 2]> {
    if gaps.len() < 10 {
        return None;
    }
    let stats = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
        let (median, iqr) = (q(0.5), q(0.75) - q(0.25));
        let kept: Vec<f64> = v
            .iter()
            .copied()
            .filter(|g| (g - median).abs() <= 2.0 * iqr)
            .collect();
        let n = kept.len().max(2) as f64;
        let mean = kept.iter().sum::<f64>() / n;
        let sd = (kept.iter().map(|g| (g - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        let jitter = if mean > 0.0 {
            (3f64.sqrt() * sd / mean).min(1.0)
        } else {
            0.0
        };
        [mean, jitter]
    };
    let value = stats(&mut gaps.to_vec());
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut draws: Vec<[f64; 2]> = Vec::with_capacity(resamples);
    for _ in 0..resamples {
        let mut v: Vec<f64> = (0..gaps.len())
            .map(|_| gaps[rng.random_range(0..gaps.len())])
            .collect();
        draws.push(stats(&mut v));
    }
    let sd = |j: usize| {
        let n = draws.len() as f64;
        let mean = draws.iter().map(|d| d[j]).sum::<f64>() / n;
        (draws.iter().map(|d| (d[j] - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0)).sqrt()
    };
    Some([(value[0], sd(0)), (value[1], sd(1))])
}

#[cfg(test)]
mod tests {
    #[test]
    fn mean_and_spread_of_a_uniform_slide() {
        let (s, j) = (1.2, 0.4);
        let gaps: Vec<f64> = (0..2001)
            .map(|i| s * (1.0 + j * (2.0 * i as f64 / 2000.0 - 1.0)))
            .collect();
        let [(slide, sd), (jitter, _)] = super::slide(&gaps, 50, 1).unwrap();
        assert!(
            (slide - s).abs() < 1e-3 && (jitter - j).abs() < 1e-3,
            "{slide} {jitter}"
        );
        assert!(sd > 0.0 && sd < 0.05, "{sd}");
    }
}
