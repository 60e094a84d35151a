//! What a learning curve says: its plateau, and when it first reached it. The thesis
//! defines convergence as the first step at which the smoothed average reward reaches
//! the limit value; both smoothing and "reaches" are made precise here.

pub use pushq_learning::{PLATEAU_TAIL, plateau};

/// A run whose plateau is below this did not learn: a random walk earns about 0.01,
/// and a run that learned and then collapsed "reaches 90 % of its plateau" at once.
pub const LEARNED_FLOOR: f64 = 0.1;
/// Steps of the moving average that smooths a curve before convergence is read off.
pub const SMOOTHING_STEPS: u64 = 100_000;
/// A run has converged when its smoothed curve first reaches this fraction of its plateau.
pub const CONVERGED_FRACTION: f64 = 0.9;

/// Whether a run learned at all: its plateau is at least [`LEARNED_FLOOR`].
pub fn learned(curve: &[f64]) -> bool {
    plateau(curve) >= LEARNED_FLOOR
}

/// The first step at which the [`SMOOTHING_STEPS`] moving average of the curve reaches
/// [`CONVERGED_FRACTION`] of its plateau, or `None` if it does so only inside the
/// plateau's own tail (then the run was too short to call it converged), or if the run
/// did not learn (its plateau is below [`LEARNED_FLOOR`]).
pub fn convergence_step(curve: &[f64], window: u64) -> Option<u64> {
    let span = ((SMOOTHING_STEPS / window) as usize).max(1);
    if curve.len() < span || !learned(curve) {
        return None;
    }
    let target = CONVERGED_FRACTION * plateau(curve);
    let tail_start = curve.len() - (curve.len() as f64 * PLATEAU_TAIL).ceil() as usize;
    let mut sum: f64 = curve[..span].iter().sum();
    for end in span..=curve.len() {
        if end > span {
            sum += curve[end - 1] - curve[end - 1 - span];
        }
        if sum / span as f64 >= target {
            return (end <= tail_start).then_some(end as u64 * window);
        }
    }
    None
}

/// Mean, minimum and maximum of some values.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Spread {
    pub mean: f64,
    pub min: f64,
    pub max: f64,
}

impl Spread {
    pub fn of(values: &[f64]) -> Spread {
        let mean = values.iter().sum::<f64>() / values.len().max(1) as f64;
        let min = values.iter().copied().fold(f64::INFINITY, f64::min);
        let max = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        Spread { mean, min, max }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_step_curve_converges_where_it_rises() {
        // 0 for 1 M steps, then 0.5, in windows of 2,000 steps over 4 M steps.
        let curve: Vec<f64> = (0..2_000)
            .map(|i| if i < 500 { 0.0 } else { 0.5 })
            .collect();
        assert!((plateau(&curve) - 0.5).abs() < 1e-12);
        // The 100 k moving average reaches 0.45 when 90 % of its 50 windows are past the rise.
        assert_eq!(convergence_step(&curve, 2_000), Some((500 + 45) * 2_000));
    }

    #[test]
    fn a_curve_still_rising_at_its_end_has_not_converged() {
        let curve: Vec<f64> = (0..1_000).map(|i| i as f64 / 1_000.0).collect();
        assert_eq!(convergence_step(&curve, 2_000), None);
        assert_eq!(convergence_step(&[0.0; 100], 2_000), None);
    }

    #[test]
    fn a_run_that_collapsed_did_not_learn_and_never_converged() {
        // Learns to 0.2, then collapses to 0.01 for the second half.
        let curve: Vec<f64> = (0..2_000)
            .map(|i| match i {
                0..500 => 0.0,
                500..1_000 => 0.2,
                _ => 0.01,
            })
            .collect();
        assert!(!learned(&curve));
        assert_eq!(convergence_step(&curve, 2_000), None);
    }
}
