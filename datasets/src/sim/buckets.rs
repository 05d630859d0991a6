//! Spatial buckets along y, for neighbour queries in a tall arena.
//!
//! A fleet's arena is 20 m wide and up to kilometres tall (bands stacked in y, see
//! `world.rs`), so slicing it into horizontal strips is all a neighbour query
//! needs. An item is filed in every strip its y-extent touches; a query returns the
//! items filed in the strips that a y-range touches, which is a superset of the
//! items inside the range. Callers apply their own exact test to the candidates,
//! so the index changes how fast a test runs, never its result: the four trials
//! come out bit for bit as they did with all-pairs checks.
//!
//! The strips are stored flat (compressed rows: one offset per strip into one
//! item array), so an index of a thousand robots is two allocations.

/// Strip height, m: about two camera ranges, so a camera query reads two or three.
pub(crate) const STRIP_M: f64 = 4.0;

/// Items filed by the strips of y they touch.
#[derive(Clone, Debug, Default)]
pub(crate) struct YBuckets {
    /// y of the bottom of strip 0.
    y0: f64,
    /// Number of strips (at least one).
    strips: usize,
    /// `items[starts[k]..starts[k + 1]]` are the items filed in strip `k`, ascending.
    starts: Vec<u32>,
    /// Item indices, strip by strip.
    items: Vec<u32>,
}

impl YBuckets {
    /// Files item `i` with y-extent `spans[i] = (lo, hi)` in strips of
    /// [`STRIP_M`] from `y_min` to `y_max`. Extents beyond the range go to the end
    /// strips, and queries are clamped the same way, so nothing is lost.
    pub(crate) fn new(y_min: f64, y_max: f64, spans: &[(f64, f64)]) -> Self {
        let height = if (y_max - y_min).is_finite() {
            (y_max - y_min).max(0.0)
        } else {
            0.0
        };
        let strips = ((height / STRIP_M).ceil() as usize).max(1);
        let mut me = Self {
            y0: if y_min.is_finite() { y_min } else { 0.0 },
            strips,
            starts: vec![0; strips + 1],
            items: Vec::new(),
        };
        for &(lo, hi) in spans {
            let (a, b) = me.strip_range(lo, hi);
            for k in a..=b {
                me.starts[k + 1] += 1;
            }
        }
        for k in 0..strips {
            me.starts[k + 1] += me.starts[k];
        }
        let mut fill: Vec<u32> = me.starts[..strips].to_vec();
        me.items = vec![0; me.starts[strips] as usize];
        for (i, &(lo, hi)) in spans.iter().enumerate() {
            let (a, b) = me.strip_range(lo, hi);
            for slot in &mut fill[a..=b] {
                me.items[*slot as usize] = i as u32;
                *slot += 1;
            }
        }
        me
    }

    /// Files points: item `i` at y `ys[i]`.
    pub(crate) fn points(y_min: f64, y_max: f64, ys: impl Iterator<Item = f64>) -> Self {
        let spans: Vec<(f64, f64)> = ys.map(|y| (y, y)).collect();
        Self::new(y_min, y_max, &spans)
    }

    /// The strip holding `y`, clamped to the index (NaN goes to strip 0).
    fn strip(&self, y: f64) -> usize {
        let k = ((y - self.y0) / STRIP_M).floor();
        if k.is_nan() || k < 0.0 {
            0
        } else {
            (k as usize).min(self.strips - 1)
        }
    }

    /// The first and last strip that `lo..=hi` touches.
    fn strip_range(&self, lo: f64, hi: f64) -> (usize, usize) {
        let (a, b) = (self.strip(lo), self.strip(hi));
        (a.min(b), a.max(b))
    }

    /// Every item filed in a strip that `lo..=hi` touches; an item filed in several
    /// of them comes once per strip.
    pub(crate) fn candidates(&self, lo: f64, hi: f64) -> impl Iterator<Item = usize> + '_ {
        let (a, b) = self.strip_range(lo, hi);
        let from = self.starts[a] as usize;
        let to = self.starts[b + 1] as usize;
        self.items[from..to].iter().map(|&i| i as usize)
    }

    /// [`Self::candidates`] into `out`, ascending and without repeats.
    pub(crate) fn sorted(&self, lo: f64, hi: f64, out: &mut Vec<usize>) {
        out.clear();
        out.extend(self.candidates(lo, hi));
        let (a, b) = self.strip_range(lo, hi);
        if a != b {
            out.sort_unstable();
            out.dedup();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn candidates_cover_every_item_in_range() {
        let mut rng = Rng::seed_from_u64(4);
        let spans: Vec<(f64, f64)> = (0..300)
            .map(|_| {
                let a = rng.uniform(-5.0, 105.0);
                (a, a + rng.uniform(0.0, 9.0))
            })
            .collect();
        let idx = YBuckets::new(0.0, 100.0, &spans);
        let mut out = Vec::new();
        for _ in 0..500 {
            let lo = rng.uniform(-10.0, 110.0);
            let hi = lo + rng.uniform(0.0, 12.0);
            idx.sorted(lo, hi, &mut out);
            assert!(out.windows(2).all(|w| w[0] < w[1]));
            for (i, &(a, b)) in spans.iter().enumerate() {
                if a <= hi && b >= lo {
                    assert!(out.binary_search(&i).is_ok(), "item {i} missing");
                }
            }
            // Strips are 4 m: nothing far outside the range comes back (items and
            // queries beyond the index's ends are clamped to its end strips).
            for &i in &out {
                let (a, b) = spans[i];
                if a >= 0.0 && b <= 100.0 && lo >= 0.0 && hi <= 100.0 {
                    assert!(
                        a <= hi + STRIP_M && b >= lo - STRIP_M,
                        "{:?}",
                        (a, b, lo, hi)
                    );
                }
            }
        }
    }

    #[test]
    fn degenerate_inputs_do_not_panic() {
        let idx = YBuckets::points(0.0, 0.0, [f64::NAN, 1.0, -1.0].into_iter());
        let mut out = Vec::new();
        idx.sorted(f64::NAN, f64::INFINITY, &mut out);
        assert_eq!(out, vec![0, 1, 2]);
        let empty = YBuckets::new(f64::NAN, f64::INFINITY, &[]);
        assert_eq!(empty.candidates(0.0, 1.0).count(), 0);
        let mut far = Vec::new();
        YBuckets::points(0.0, 40.0, [2.0, 38.0].into_iter()).sorted(30.0, 31.0, &mut far);
        assert!(far.is_empty());
    }
}
