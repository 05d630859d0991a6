//! Temporal resampling of trajectories to a fixed number of samples.
//!
//! Each trajectory is resampled to `N_T` samples evenly spaced in time over its own
//! span (default 100, far fewer than the observations), by linear interpolation of
//! position. This counters uneven sampling rates between entities and over time.
//!
//! ```
//! use jointplan_operators::resample::resample;
//!
//! let track = [(0, 0.0, 0.0), (10, 10.0, 0.0)];
//! let s = resample(&track, 3);
//! assert_eq!(s, vec![(0, 0.0, 0.0), (5, 5.0, 0.0), (10, 10.0, 0.0)]);
//! ```

/// Resamples a time-sorted track of `(t_ns, x, y)` to `n` samples evenly spaced over
/// its span. A track of one point (or a zero span) gives that point once.
pub fn resample(track: &[(i64, f64, f64)], n: usize) -> Vec<(i64, f64, f64)> {
    let (Some(first), Some(last)) = (track.first(), track.last()) else {
        return Vec::new();
    };
    if n == 0 {
        return Vec::new();
    }
    if track.len() == 1 || last.0 <= first.0 || n == 1 {
        return vec![*first];
    }
    let span = (last.0 - first.0) as f64;
    let mut out = Vec::with_capacity(n);
    let mut j = 0;
    for i in 0..n {
        let t = first.0 + (span * i as f64 / (n - 1) as f64).round() as i64;
        while j + 1 < track.len() && track[j + 1].0 < t {
            j += 1;
        }
        let a = track[j];
        let b = track[(j + 1).min(track.len() - 1)];
        let (x, y) = if b.0 > a.0 {
            let u = ((t - a.0) as f64 / (b.0 - a.0) as f64).clamp(0.0, 1.0);
            (a.1 + u * (b.1 - a.1), a.2 + u * (b.2 - a.2))
        } else {
            (a.1, a.2)
        };
        out.push((t, x, y));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uneven_input_gives_even_output() {
        let track = [
            (0, 0.0, 0.0),
            (1, 1.0, 0.0),
            (2, 2.0, 0.0),
            (100, 100.0, 0.0),
        ];
        let s = resample(&track, 5);
        assert_eq!(s.len(), 5);
        for (i, (t, x, _)) in s.iter().enumerate() {
            assert_eq!(*t, 25 * i as i64);
            assert!((x - *t as f64).abs() < 1e-9);
        }
    }

    #[test]
    fn degenerate_tracks() {
        assert!(resample(&[], 10).is_empty());
        assert_eq!(resample(&[(5, 1.0, 2.0)], 10), vec![(5, 1.0, 2.0)]);
    }
}
