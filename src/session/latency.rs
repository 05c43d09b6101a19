//! Estimate-to-setpoint latency of a session, as a bounded histogram and its summary.

use std::time::Duration;

use serde::Serialize;

/// Latency from an estimate's arrival to its setpoint leaving, as a bounded histogram
/// (1 us buckets to 1 ms, 100 us buckets to 100 ms): memory does not grow with the run.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    fine: Vec<u64>,
    coarse: Vec<u64>,
    overflow: u64,
    count: u64,
    max_us: u64,
    sum_us: u64,
}

/// A latency summary, microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LatencySummary {
    /// Samples.
    pub count: u64,
    /// Median.
    pub p50_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// Largest.
    pub max_us: f64,
    /// Mean.
    pub mean_us: f64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self {
            fine: vec![0; 1000],
            coarse: vec![0; 990],
            overflow: 0,
            count: 0,
            max_us: 0,
            sum_us: 0,
        }
    }
}

impl LatencyHistogram {
    /// Adds one sample.
    pub fn record(&mut self, d: Duration) {
        let us = d.as_micros().min(u128::from(u64::MAX)) as u64;
        if us < 1000 {
            self.fine[us as usize] += 1;
        } else if us < 100_000 {
            self.coarse[((us - 1000) / 100) as usize] += 1;
        } else {
            self.overflow += 1;
        }
        self.count += 1;
        self.max_us = self.max_us.max(us);
        self.sum_us = self.sum_us.saturating_add(us);
    }

    fn quantile(&self, q: f64) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        let rank = ((q * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (i, &n) in self.fine.iter().enumerate() {
            seen += n;
            if seen >= rank {
                return i as f64 + 0.5;
            }
        }
        for (i, &n) in self.coarse.iter().enumerate() {
            seen += n;
            if seen >= rank {
                return 1000.0 + 100.0 * i as f64 + 50.0;
            }
        }
        self.max_us as f64
    }

    /// The summary.
    pub fn summary(&self) -> LatencySummary {
        LatencySummary {
            count: self.count,
            p50_us: self.quantile(0.5),
            p99_us: self.quantile(0.99),
            max_us: self.max_us as f64,
            mean_us: if self.count > 0 {
                self.sum_us as f64 / self.count as f64
            } else {
                0.0
            },
        }
    }
}
