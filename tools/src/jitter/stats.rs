//! Durations in constant memory: an HdrHistogram per figure, whatever the length of the run.
//!
//! Every figure of rt-jitter is a distribution of durations in nanoseconds. A soak of 30 minutes at 10 kHz is 18
//! million ticks; keeping every sample of seven figures took about 1 GB. A [`Recorder`] keeps an HdrHistogram of
//! three significant digits instead (a value is known to 0.1 %, below a microsecond up to 1 ms): a fixed few
//! hundred kilobytes, and quantiles within the histogram's bucket of the exact ones.

use hdrhistogram::Histogram as Hdr;
use serde::{Deserialize, Serialize};

/// The longest duration a recorder tells apart: longer ones are recorded as this \[ns\] (100 s).
pub const HIGHEST_NS: u64 = 100_000_000_000;

/// A distribution of durations \[ns\].
#[derive(Debug, Clone)]
pub struct Recorder {
    h: Hdr<u64>,
}

impl Default for Recorder {
    fn default() -> Self {
        Self::new()
    }
}

impl Recorder {
    /// An empty recorder, 1 ns to [`HIGHEST_NS`], three significant digits.
    pub fn new() -> Recorder {
        Recorder {
            h: Hdr::new_with_bounds(1, HIGHEST_NS, 3)
                .expect("1 ns to 100 s at 3 digits is a valid histogram"),
        }
    }

    /// Records one duration (saturated at [`HIGHEST_NS`]).
    pub fn record(&mut self, ns: u64) {
        self.h.saturating_record(ns.min(HIGHEST_NS));
    }

    /// How many durations were recorded.
    pub fn len(&self) -> u64 {
        self.h.len()
    }

    pub fn is_empty(&self) -> bool {
        self.h.is_empty()
    }

    /// The largest recorded \[ns\] (to the histogram's resolution); 0 when empty.
    pub fn max_ns(&self) -> u64 {
        if self.is_empty() { 0 } else { self.h.max() }
    }

    /// How many recorded durations exceed `ns` (to the histogram's resolution).
    pub fn count_above(&self, ns: u64) -> u64 {
        self.len() - self.h.count_between(0, ns)
    }

    /// The recorded values' quantile `q` \[ns\]: the smallest value with at least q·n values at or below it, to the
    /// histogram's resolution.
    pub fn quantile_ns(&self, q: f64) -> u64 {
        self.h.value_at_quantile(q)
    }

    /// Forgets every value (for a figure taken per interval).
    pub fn reset(&mut self) {
        self.h.reset();
    }

    /// Summary statistics; `None` when empty.
    pub fn stats(&self) -> Option<Stats> {
        if self.is_empty() {
            return None;
        }
        let us = |ns: u64| ns as f64 / 1e3;
        Some(Stats {
            count: self.len(),
            min_us: us(self.h.min()),
            avg_us: self.h.mean() / 1e3,
            max_us: us(self.h.max()),
            p50_us: us(self.quantile_ns(0.5)),
            p90_us: us(self.quantile_ns(0.9)),
            p99_us: us(self.quantile_ns(0.99)),
            p99_9_us: us(self.quantile_ns(0.999)),
            p99_99_us: us(self.quantile_ns(0.9999)),
        })
    }

    /// Counts in 1-µs bins for the histogram figure: bin k holds the values in [k, k+1) µs, values from `bins` µs up
    /// go to `overflow`.
    pub fn histogram(&self, bins: usize) -> Histogram {
        let mut counts = vec![0u64; bins];
        let mut overflow = 0;
        for v in self.h.iter_recorded() {
            let n = v.count_at_value();
            match counts.get_mut((self.h.median_equivalent(v.value_iterated_to()) / 1000) as usize)
            {
                Some(c) => *c += n,
                None => overflow += n,
            }
        }
        Histogram {
            bin_us: 1.0,
            counts,
            overflow,
        }
    }
}

/// Summary statistics of durations, in µs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    pub count: u64,
    pub min_us: f64,
    pub avg_us: f64,
    pub max_us: f64,
    pub p50_us: f64,
    pub p90_us: f64,
    pub p99_us: f64,
    pub p99_9_us: f64,
    pub p99_99_us: f64,
}

impl Stats {
    /// A cyclictest-style line: `label  Min  Avg  Max | p50 p90 p99 p99.9 p99.99` (µs).
    pub fn line(&self, label: &str) -> String {
        format!(
            "{label:<34} Min {:>8.2} Avg {:>8.2} Max {:>9.2} µs | p50 {:>7.2} p90 {:>7.2} p99 {:>8.2} \
             p99.9 {:>8.2} p99.99 {:>8.2}  ({} samples)",
            self.min_us,
            self.avg_us,
            self.max_us,
            self.p50_us,
            self.p90_us,
            self.p99_us,
            self.p99_9_us,
            self.p99_99_us,
            self.count
        )
    }
}

/// Counts in 1-µs bins: bin k holds the values in [k, k+1) µs; values from `bins` µs up go to `overflow`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Histogram {
    pub bin_us: f64,
    pub counts: Vec<u64>,
    pub overflow: u64,
}

/// The q-quantile of sorted values by the nearest-rank rule: the smallest value with at least q·n values at or below
/// it. The exact rule the recorder's quantiles approximate (the tests hold them to it).
pub fn nearest_rank(sorted: &[u64], q: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    let rank = (q * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pseudo-random sample of wake-up-like durations: mostly a few µs, a tail to tens of ms.
    fn sample(n: usize) -> Vec<u64> {
        let mut seed = 0x2545_F491_4F6C_DD1Du64;
        (0..n)
            .map(|_| {
                seed ^= seed << 13;
                seed ^= seed >> 7;
                seed ^= seed << 17;
                let u = (seed >> 11) as f64 / (1u64 << 53) as f64;
                // 2 µs + an exponential tail with rare long stalls
                (2_000.0 + 3_000.0 * (-(1.0 - u).ln()).powi(3)) as u64
            })
            .collect()
    }

    #[test]
    fn quantiles_match_the_exact_ones_within_the_histogram_s_bucket() {
        let v = sample(200_000);
        let mut r = Recorder::new();
        for &x in &v {
            r.record(x);
        }
        let mut sorted = v.clone();
        sorted.sort_unstable();
        for q in [0.5, 0.9, 0.99, 0.999, 0.9999, 1.0] {
            let exact = nearest_rank(&sorted, q);
            let got = r.quantile_ns(q);
            // the recorder gives the bucket's highest equivalent value: within one bucket of the exact one
            let bucket = r.h.equivalent_range(exact).max(1);
            assert!(
                got.abs_diff(exact) <= bucket,
                "q {q}: {got} against {exact} (bucket {bucket})"
            );
            // and below 1 ms, within a 1-µs bin
            if exact < 1_000_000 {
                assert!(got.abs_diff(exact) < 1000, "q {q}: {got} against {exact}");
            }
        }
        let s = r.stats().unwrap();
        assert_eq!(s.count, 200_000);
        let mean = v.iter().sum::<u64>() as f64 / v.len() as f64;
        assert!(
            (s.avg_us * 1e3 - mean).abs() / mean < 1e-3,
            "{} against {mean}",
            s.avg_us
        );
        assert_eq!(
            r.count_above(1_000_000),
            v.iter().filter(|&&x| x > 1_000_000).count() as u64
        );
    }

    #[test]
    fn the_recorder_stays_the_same_size_however_many_values_it_takes() {
        let mut r = Recorder::new();
        let size = r.h.distinct_values();
        for k in 0..2_000_000u64 {
            r.record(1_000 + k % 50_000);
        }
        assert_eq!(r.h.distinct_values(), size);
        assert_eq!(r.len(), 2_000_000);
    }

    #[test]
    fn the_histogram_bins_by_microsecond() {
        let mut r = Recorder::new();
        for ns in [100, 999, 1_000, 1_500, 2_999, 10_000_000] {
            r.record(ns);
        }
        let h = r.histogram(5);
        assert_eq!(h.counts, vec![2, 2, 1, 0, 0]);
        assert_eq!(h.overflow, 1);
        assert!(Recorder::new().stats().is_none());
    }
}
