//! The statistics of `hz`, as `ros2 topic hz` computes them: over a moving window of the last
//! `window` periods between arrivals, the rate is 1 / mean period, with min, max and the
//! (population) standard deviation of the period; `window` reports periods + 1 messages.

use std::collections::VecDeque;
use std::time::Instant;

/// Arrival periods in a moving window.
#[derive(Debug, Clone)]
pub struct PeriodStats {
    window: usize,
    last: Option<Instant>,
    periods: VecDeque<f64>,
    samples: u64,
}

/// One `hz` report.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Summary {
    pub rate_hz: f64,
    pub min_s: f64,
    pub max_s: f64,
    pub std_dev_s: f64,
    /// Messages in the window (periods + 1).
    pub window: usize,
    /// Messages received since the start.
    pub samples: u64,
}

impl PeriodStats {
    pub fn new(window: usize) -> Self {
        PeriodStats {
            window: window.max(1),
            last: None,
            periods: VecDeque::new(),
            samples: 0,
        }
    }

    /// A message arrived at `at`.
    pub fn record(&mut self, at: Instant) {
        if let Some(last) = self.last {
            self.push_period(at.saturating_duration_since(last).as_secs_f64());
        }
        self.last = Some(at);
        self.samples += 1;
    }

    fn push_period(&mut self, period: f64) {
        if self.periods.len() == self.window {
            self.periods.pop_front();
        }
        self.periods.push_back(period);
    }

    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// The report, `None` before two messages arrived.
    pub fn summary(&self) -> Option<Summary> {
        if self.periods.is_empty() {
            return None;
        }
        let n = self.periods.len() as f64;
        let mean = self.periods.iter().sum::<f64>() / n;
        let var = self.periods.iter().map(|p| (p - mean).powi(2)).sum::<f64>() / n;
        Some(Summary {
            rate_hz: if mean > 0.0 {
                1.0 / mean
            } else {
                f64::INFINITY
            },
            min_s: self.periods.iter().copied().fold(f64::INFINITY, f64::min),
            max_s: self.periods.iter().copied().fold(0.0, f64::max),
            std_dev_s: var.sqrt(),
            window: self.periods.len() + 1,
            samples: self.samples,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statistics_of_known_periods() {
        // Periods 0.1, 0.3, 0.2: mean 0.2 -> 5 Hz; population std dev
        // sqrt(((0.1)^2 + (0.1)^2 + 0) / 3) = 0.0816497.
        let mut s = PeriodStats::new(10);
        assert!(s.summary().is_none());
        for p in [0.1, 0.3, 0.2] {
            s.push_period(p);
        }
        let sum = s.summary().expect("three periods");
        assert!((sum.rate_hz - 5.0).abs() < 1e-9);
        assert!((sum.min_s - 0.1).abs() < 1e-12);
        assert!((sum.max_s - 0.3).abs() < 1e-12);
        assert!((sum.std_dev_s - 0.081_649_658).abs() < 1e-8);
        assert_eq!(sum.window, 4);
    }

    #[test]
    fn window_drops_old_periods() {
        let mut s = PeriodStats::new(2);
        for p in [10.0, 1.0, 1.0] {
            s.push_period(p);
        }
        let sum = s.summary().expect("periods");
        assert_eq!(sum.max_s, 1.0);
        assert_eq!(sum.window, 3);
    }

    #[test]
    fn records_arrivals() {
        let t0 = Instant::now();
        let mut s = PeriodStats::new(5);
        s.record(t0);
        assert!(s.summary().is_none());
        s.record(t0 + std::time::Duration::from_millis(20));
        let sum = s.summary().expect("one period");
        assert!((sum.rate_hz - 50.0).abs() < 1e-6);
        assert_eq!(sum.samples, 2);
    }
}
