//! How long a live run's output takes to pass a moved input frontier: from the moment
//! the source says nothing more will come below a time to the moment the plan's
//! progress past it goes to the sink. This is the server's part of the sparse
//! latency; the rest is the network's (the observation's way in, the progress
//! marker's way out).
//!
//! The durations go into a histogram of fixed size (log-linear buckets, as in
//! HdrHistogram: 16 sub-buckets per power of two of microseconds, so a quantile is
//! within 1/16 of its value), so a run of hours keeps a few hundred counters, not a
//! value per frontier move.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// Sub-buckets per power of two.
const SUB: u64 = 16;
/// Powers of two of microseconds covered: up to about 1.2 hours.
const OCTAVES: usize = 32;

/// A histogram of durations; see the module docs.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Histogram {
    counts: Vec<u64>,
    total: u64,
    max_us: u64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self {
            counts: vec![0; OCTAVES * SUB as usize],
            total: 0,
            max_us: 0,
        }
    }
}

/// The bucket of `us` microseconds, and the least value it holds.
fn bucket(us: u64) -> usize {
    if us < SUB {
        return us as usize;
    }
    let octave = 63 - us.leading_zeros() as u64; // ≥ 4
    let shift = octave - 4;
    let sub = (us >> shift) - SUB; // 0..16
    let i = (shift + 1) * SUB + sub;
    (i as usize).min(OCTAVES * SUB as usize - 1)
}

/// The least value of bucket `i`, µs.
fn floor_of(i: usize) -> u64 {
    let i = i as u64;
    if i < SUB {
        return i;
    }
    let shift = i / SUB - 1;
    (SUB + i % SUB) << shift
}

impl Histogram {
    /// Counts one duration.
    pub fn record(&mut self, d: Duration) {
        let us = u64::try_from(d.as_micros()).unwrap_or(u64::MAX);
        self.counts[bucket(us)] += 1;
        self.total += 1;
        self.max_us = self.max_us.max(us);
    }

    /// How many durations were counted.
    pub fn len(&self) -> u64 {
        self.total
    }

    /// Whether none was.
    pub fn is_empty(&self) -> bool {
        self.total == 0
    }

    /// The `q` quantile (0 to 1), ms: the middle of the bucket that holds it (the
    /// largest value for `q = 1`); `None` when empty.
    pub fn quantile_ms(&self, q: f64) -> Option<f64> {
        if self.total == 0 {
            return None;
        }
        if q >= 1.0 {
            return Some(self.max_us as f64 / 1e3);
        }
        let rank = ((q.max(0.0) * self.total as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                let lo = floor_of(i);
                let hi = floor_of(i + 1).min(self.max_us.max(lo));
                return Some((lo + hi) as f64 / 2.0 / 1e3);
            }
        }
        Some(self.max_us as f64 / 1e3)
    }

    /// Adds another histogram's counts.
    pub fn merge(&mut self, other: &Histogram) {
        for (a, b) in self.counts.iter_mut().zip(&other.counts) {
            *a += b;
        }
        self.total += other.total;
        self.max_us = self.max_us.max(other.max_us);
    }
}

/// Input frontiers waiting for the output to pass them, and the histogram of how
/// long that took.
#[derive(Debug, Default)]
pub(crate) struct CatchUp {
    waiting: VecDeque<(u64, Instant)>,
    pub(crate) done: Histogram,
}

impl CatchUp {
    /// The input will hold nothing at or below `upto_ms` from `at` on.
    pub(crate) fn moved(&mut self, upto_ms: u64, at: Instant) {
        match self.waiting.back_mut() {
            // A frontier at or below one still waiting is passed with it.
            Some((t, _)) if *t >= upto_ms => {}
            _ => self.waiting.push_back((upto_ms, at)),
        }
    }

    /// The output's frontier is `output_ms` (`None`: the run is complete) at `now`.
    pub(crate) fn reached(&mut self, output_ms: Option<u64>, now: Instant) {
        while let Some(&(t, at)) = self.waiting.front() {
            if output_ms.is_some_and(|o| o <= t) {
                break;
            }
            self.done.record(now.saturating_duration_since(at));
            self.waiting.pop_front();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_are_ordered_and_hold_their_values() {
        let mut last = 0;
        for us in (0..5000).chain([65_535, 65_536, 1 << 30, 3 << 31]) {
            let b = bucket(us);
            assert!(
                b >= last,
                "bucket of {us} before the one of a smaller value"
            );
            last = b;
            assert!(
                floor_of(b) <= us,
                "{us} below its bucket's floor {}",
                floor_of(b)
            );
            if b + 1 < OCTAVES * SUB as usize {
                assert!(us < floor_of(b + 1), "{us} past its bucket");
                // Within a sixteenth of the value.
                assert!((floor_of(b + 1) - floor_of(b)) * 16 <= us.max(16), "{us}");
            }
        }
    }

    #[test]
    fn quantiles_match_the_sorted_values_within_a_bucket() {
        let values: Vec<u64> = (0..1000u64).map(|i| (i * 7919) % 20_000 + 50).collect();
        let mut h = Histogram::default();
        for &v in &values {
            h.record(Duration::from_micros(v));
        }
        let mut sorted = values.clone();
        sorted.sort_unstable();
        for q in [0.01, 0.5, 0.9, 0.99] {
            let exact = sorted[((q * 1000.0) as usize).saturating_sub(1)] as f64 / 1e3;
            let got = h.quantile_ms(q).unwrap();
            assert!(
                (got - exact).abs() <= exact / 16.0 + 0.001,
                "q {q}: {got} vs {exact}"
            );
        }
        let max = *sorted.last().unwrap() as f64 / 1e3;
        assert_eq!(h.quantile_ms(1.0), Some(max));
        assert_eq!(h.len(), 1000);
        assert_eq!(Histogram::default().quantile_ms(0.5), None);
    }

    #[test]
    fn a_frontier_is_counted_once_the_output_passes_it() {
        let t0 = Instant::now();
        let mut c = CatchUp::default();
        c.moved(10, t0);
        c.moved(20, t0 + Duration::from_millis(1));
        c.moved(15, t0 + Duration::from_millis(2)); // behind one waiting: no entry
        c.reached(Some(10), t0 + Duration::from_millis(3));
        assert!(c.done.is_empty(), "an output at 10 has not passed 10");
        c.reached(Some(11), t0 + Duration::from_millis(4));
        assert_eq!(c.done.len(), 1);
        assert_eq!(c.done.quantile_ms(1.0), Some(4.0));
        c.reached(None, t0 + Duration::from_millis(9));
        assert_eq!(c.done.len(), 2);
        assert_eq!(c.done.quantile_ms(1.0), Some(8.0));
    }
}
