//! The learning curve: the mean step reward over fixed windows of steps, as the paper's
//! "average reward" (sum of rewards / number of steps) plotted along training.

/// Fraction of a run, at its end, whose mean step reward is the plateau.
pub const PLATEAU_TAIL: f64 = 0.25;

/// Mean of the last [`PLATEAU_TAIL`] of a curve of equal windows (at least one window).
pub fn plateau(curve: &[f64]) -> f64 {
    let n = ((curve.len() as f64 * PLATEAU_TAIL).ceil() as usize).clamp(1, curve.len().max(1));
    let tail = &curve[curve.len() - n.min(curve.len())..];
    tail.iter().sum::<f64>() / tail.len().max(1) as f64
}

/// One point of `curve.csv`: the mean step reward of the window that ends at `step`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CurvePoint {
    pub step: u64,
    pub avg_reward: f64,
}

/// Accumulates step rewards and closes a window every `window` steps.
#[derive(Clone, Debug)]
pub struct RewardWindow {
    window: u64,
    steps: u64,
    in_window: u64,
    sum: f64,
    last: Option<CurvePoint>,
}

impl RewardWindow {
    pub fn new(window: u64) -> RewardWindow {
        assert!(window > 0, "a window holds at least one step");
        RewardWindow {
            window,
            steps: 0,
            in_window: 0,
            sum: 0.0,
            last: None,
        }
    }

    /// Adds one step's reward; returns the point when it closes a window.
    #[inline]
    pub fn push(&mut self, reward: f64) -> Option<CurvePoint> {
        self.steps += 1;
        self.in_window += 1;
        self.sum += reward;
        if self.in_window < self.window {
            return None;
        }
        let point = CurvePoint {
            step: self.steps,
            avg_reward: self.sum / self.window as f64,
        };
        self.in_window = 0;
        self.sum = 0.0;
        self.last = Some(point);
        Some(point)
    }

    /// The last closed window, if any.
    pub fn last(&self) -> Option<CurvePoint> {
        self.last
    }

    pub fn window(&self) -> u64 {
        self.window
    }
}
