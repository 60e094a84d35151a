//! One stage's latency distribution: an HDR histogram in nanoseconds (3 significant
//! digits, so any percentile is within 0.1 % of the exact value) plus the exact
//! extremes, and the figures the table and the JSON show.

use std::time::Duration;

use hdrhistogram::Histogram;

/// Longest span recorded as itself; longer ones count as this (an hour is no latency).
const HIGHEST: Duration = Duration::from_secs(3600);
const SIGNIFICANT_DIGITS: u8 = 3;

/// Spans of one stage.
#[derive(Clone, Debug)]
pub struct StageHistogram {
    hist: Histogram<u64>,
    min_ns: u64,
    max_ns: u64,
    sum_ns: u128,
}

impl Default for StageHistogram {
    fn default() -> Self {
        StageHistogram::new()
    }
}

/// What a histogram says, in microseconds (`None` without any sample).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Percentiles {
    pub count: u64,
    pub min_us: Option<f64>,
    pub p50_us: Option<f64>,
    pub p90_us: Option<f64>,
    pub p99_us: Option<f64>,
    pub max_us: Option<f64>,
    pub mean_us: Option<f64>,
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1e3
}

impl StageHistogram {
    pub fn new() -> StageHistogram {
        StageHistogram {
            // Bounds are constants that hdrhistogram accepts (low 1 <= high / 2, 3 digits).
            hist: Histogram::new_with_bounds(1, HIGHEST.as_nanos() as u64, SIGNIFICANT_DIGITS)
                .expect("valid histogram bounds"),
            min_ns: u64::MAX,
            max_ns: 0,
            sum_ns: 0,
        }
    }

    pub fn record(&mut self, span: Duration) {
        let ns = u64::try_from(span.as_nanos()).unwrap_or(u64::MAX);
        self.hist.saturating_record(ns);
        self.min_ns = self.min_ns.min(ns);
        self.max_ns = self.max_ns.max(ns);
        self.sum_ns += u128::from(ns);
    }

    pub fn count(&self) -> u64 {
        self.hist.len()
    }

    /// The value at quantile `q` (0..=1): the smallest recorded span with at least
    /// `q` of the samples at or below it (nearest rank), rounded up to the histogram's
    /// resolution; `None` when empty.
    pub fn quantile(&self, q: f64) -> Option<Duration> {
        (self.count() > 0)
            .then(|| Duration::from_nanos(self.hist.value_at_quantile(q).min(self.max_ns)))
    }

    pub fn max(&self) -> Option<Duration> {
        (self.count() > 0).then(|| Duration::from_nanos(self.max_ns))
    }

    pub fn percentiles(&self) -> Percentiles {
        let n = self.count();
        let q = |q: f64| self.quantile(q).map(|d| us(d.as_nanos() as u64));
        Percentiles {
            count: n,
            min_us: (n > 0).then(|| us(self.min_ns)),
            p50_us: q(0.50),
            p90_us: q(0.90),
            p99_us: q(0.99),
            max_us: (n > 0).then(|| us(self.max_ns)),
            mean_us: (n > 0).then(|| self.sum_ns as f64 / n as f64 / 1e3),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_nearest_rank_within_the_resolution() {
        let mut h = StageHistogram::new();
        assert_eq!(h.percentiles().p50_us, None);
        // 1..=1000 µs, shuffled order does not matter.
        for i in (1..=1000u64).rev() {
            h.record(Duration::from_micros(i));
        }
        let p = h.percentiles();
        assert_eq!(p.count, 1000);
        let close = |got: Option<f64>, want: f64| {
            let got = got.unwrap();
            assert!(
                got >= want && got <= want * 1.001,
                "got {got} µs, want {want} µs"
            );
        };
        close(p.p50_us, 500.0);
        close(p.p90_us, 900.0);
        close(p.p99_us, 990.0);
        assert_eq!(p.max_us, Some(1000.0));
        assert_eq!(p.min_us, Some(1.0));
        assert_eq!(p.mean_us, Some(500.5));
    }

    #[test]
    fn a_single_sample_and_zero_spans() {
        let mut h = StageHistogram::new();
        h.record(Duration::ZERO);
        let p = h.percentiles();
        assert_eq!((p.count, p.p50_us, p.max_us), (1, Some(0.0), Some(0.0)));
        h.record(Duration::from_nanos(1234));
        // Never above the exact maximum, even where the bucket's top would be.
        assert_eq!(h.quantile(1.0), Some(Duration::from_nanos(1234)));
        assert_eq!(h.quantile(0.5), Some(Duration::ZERO));
    }

    #[test]
    fn absurd_spans_saturate_instead_of_failing() {
        let mut h = StageHistogram::new();
        h.record(Duration::from_secs(10 * 3600));
        assert_eq!(h.count(), 1);
        assert_eq!(h.max(), Some(Duration::from_secs(36_000)));
    }
}
