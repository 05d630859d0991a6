//! Self-tuning local scales: each sample's distance to its `N_S`-th nearest
//! neighbour in space, found on a uniform grid of cells (a few dozen points read per
//! sample whatever their number), or by a sweep along one axis where the grid does
//! not apply. Both give the same squared distances, bit for bit, so the scales do not
//! depend on which ran.

use std::collections::BinaryHeap;

/// Squared distance between two points, as an ordered key: for non-negative
/// floats (including +inf) the bit pattern orders like the value.
pub(super) fn dist2(a: [f64; 2], b: [f64; 2]) -> f64 {
    let dx = a[0] - b[0];
    let dy = a[1] - b[1];
    let d = dx * dx + dy * dy;
    if d.is_nan() {
        f64::INFINITY
    } else {
        d
    }
}

/// Keeps the `k` smallest keys pushed into the max-heap `heap`.
fn push_bounded(heap: &mut BinaryHeap<u64>, k: usize, d: u64) {
    if heap.len() < k {
        heap.push(d);
    } else if heap.peek().is_some_and(|&worst| d < worst) {
        heap.pop();
        heap.push(d);
    }
}

/// [`kth_neighbour_dist2`] on a uniform grid: each point visits the rings of
/// cells around its own until the nearest unvisited ring is farther than its
/// `k`-th best, so it reads a few dozen points whatever `n`. The same squared
/// distances as the sweep, so the same values. `None` (use the sweep) when
/// there are at most `k` others or the points' extent is degenerate.
fn kth_neighbour_dist2_grid(xy: &[[f64; 2]], k: usize) -> Option<Vec<f64>> {
    let n = xy.len();
    if k == 0 || n <= k + 1 {
        return None;
    }
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in xy {
        for a in 0..2 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let (w, h) = (hi[0] - lo[0], hi[1] - lo[1]);
    if !(w.is_finite() && h.is_finite()) || w.max(h) <= 0.0 {
        return None;
    }
    // About four points per cell, as if they were spread evenly.
    let cells_wanted = (n / 4).max(1) as f64;
    let mut cell = if w > 0.0 && h > 0.0 {
        (w * h / cells_wanted).sqrt()
    } else {
        w.max(h) / cells_wanted
    };
    // Never more cells than 4n (a thin, long extent).
    cell = cell.max(w.max(h) / (4 * n) as f64);
    if !(cell.is_finite() && cell > 0.0) {
        return None;
    }
    let span = |e: f64| ((e / cell) as usize).saturating_add(1);
    let (nx, ny) = (span(w), span(h));
    if nx.saturating_mul(ny) > 16 * n {
        return None;
    }
    let cell_of = |p: &[f64; 2]| {
        let cx = (((p[0] - lo[0]) / cell) as usize).min(nx - 1);
        let cy = (((p[1] - lo[1]) / cell) as usize).min(ny - 1);
        (cx, cy)
    };
    // Counting sort of the points by cell.
    let mut start = vec![0usize; nx * ny + 1];
    let cells: Vec<(usize, usize)> = xy.iter().map(cell_of).collect();
    for &(cx, cy) in &cells {
        start[cy * nx + cx + 1] += 1;
    }
    for c in 0..nx * ny {
        start[c + 1] += start[c];
    }
    let mut fill = start.clone();
    let mut members = vec![0usize; n];
    for (i, &(cx, cy)) in cells.iter().enumerate() {
        let c = cy * nx + cx;
        members[fill[c]] = i;
        fill[c] += 1;
    }
    let mut heap: BinaryHeap<u64> = BinaryHeap::with_capacity(k + 1);
    let mut out = vec![0.0; n];
    let rings = nx.max(ny);
    for (i, &(cx, cy)) in cells.iter().enumerate() {
        heap.clear();
        for r in 0..=rings {
            if r >= 2 && heap.len() == k {
                // Every point of ring r or beyond is at least (r - 1) cells away
                // (less a hair, for rounding at the cell edges).
                let gap = (r - 1) as f64 * cell * (1.0 - 1e-9);
                if heap
                    .peek()
                    .is_some_and(|&worst| gap * gap >= f64::from_bits(worst))
                {
                    break;
                }
            }
            let (x0, x1) = (cx.saturating_sub(r), (cx + r).min(nx - 1));
            let (y0, y1) = (cy.saturating_sub(r), (cy + r).min(ny - 1));
            let mut visit = |c: usize| {
                for &j in &members[start[c]..start[c + 1]] {
                    if j == i {
                        continue;
                    }
                    push_bounded(&mut heap, k, dist2(xy[i], xy[j]).to_bits());
                }
            };
            for gy in y0..=y1 {
                if gy + r == cy || gy == cy + r {
                    // The ring's top or bottom row: all of it.
                    (x0..=x1).for_each(|gx| visit(gy * nx + gx));
                } else {
                    // A row in between: only the ring's two side cells.
                    if cx >= r {
                        visit(gy * nx + cx - r);
                    }
                    if cx + r < nx {
                        visit(gy * nx + cx + r);
                    }
                }
            }
        }
        out[i] = heap.peek().map_or(0.0, |&b| f64::from_bits(b));
    }
    Some(out)
}

/// Squared distance from every point to its `k`-th nearest other point (or
/// its farthest, when there are fewer than `k` others). Sweeps outward in
/// x (or y) order with a bounded max-heap, so spread-out trajectories cost
/// far less than `n²`.
fn kth_neighbour_dist2(xy: &[[f64; 2]], k: usize) -> Vec<f64> {
    let n = xy.len();
    // Sweep along the axis of larger extent, so the pruning bites.
    let extent = |axis: usize| {
        let (lo, hi) = xy
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p[axis]), hi.max(p[axis]))
            });
        hi - lo
    };
    let axis = usize::from(extent(1) > extent(0));
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_unstable_by(|&a, &b| xy[a][axis].total_cmp(&xy[b][axis]).then(a.cmp(&b)));
    let mut heap: BinaryHeap<u64> = BinaryHeap::with_capacity(k + 1);
    let mut out = vec![0.0; n];
    for (p, &i) in order.iter().enumerate() {
        heap.clear();
        let (mut left, mut right) = (p, p + 1);
        loop {
            let dl = (left > 0).then(|| (xy[i][axis] - xy[order[left - 1]][axis]).abs());
            let dr = (right < n).then(|| (xy[order[right]][axis] - xy[i][axis]).abs());
            let (dx, take_left) = match (dl, dr) {
                (None, None) => break,
                (Some(l), None) => (l, true),
                (None, Some(r)) => (r, false),
                (Some(l), Some(r)) => {
                    if l <= r {
                        (l, true)
                    } else {
                        (r, false)
                    }
                }
            };
            if heap.len() == k {
                if let Some(&worst) = heap.peek() {
                    // Every remaining point is at least dx away in x.
                    if dx * dx >= f64::from_bits(worst) {
                        break;
                    }
                }
            }
            let j = if take_left {
                left -= 1;
                order[left]
            } else {
                right += 1;
                order[right - 1]
            };
            push_bounded(&mut heap, k, dist2(xy[i], xy[j]).to_bits());
        }
        out[i] = heap.peek().map_or(0.0, |&b| f64::from_bits(b));
    }
    out
}

/// The scales `σ_i` of points `xy`: the distance to the `n_s`-th nearest other
/// point, floored at `min_sigma_s` (at the smallest positive number when that is not
/// finite and positive).
pub(super) fn scales_of(xy: &[[f64; 2]], n_s: usize, min_sigma_s: f64) -> Vec<f64> {
    let floor = if min_sigma_s.is_finite() && min_sigma_s > 0.0 {
        min_sigma_s
    } else {
        f64::MIN_POSITIVE
    };
    kth_neighbour_dist2_grid(xy, n_s)
        .unwrap_or_else(|| kth_neighbour_dist2(xy, n_s))
        .into_iter()
        .map(|d2| d2.sqrt().max(floor))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_neighbours_equal_the_sweep_bit_for_bit() {
        let mut rng = jointplan_schemas::rng::SplitMix64::new(11);
        let mut sets: Vec<Vec<[f64; 2]>> = Vec::new();
        // Uniform, clustered (trajectories crossing), a horizontal line,
        // a vertical line, duplicates, and a long thin strip.
        sets.push(
            (0..400)
                .map(|_| [rng.next_f64() * 7.0, rng.next_f64() * 3.0])
                .collect(),
        );
        sets.push(
            (0..300)
                .map(|i| {
                    let t = f64::from(i) * 0.05;
                    let c = if i % 3 == 0 { 5.0 } else { 0.0 };
                    [c + t.cos() * 2.0 + 0.01 * rng.next_f64(), t.sin() * 2.0]
                })
                .collect(),
        );
        sets.push((0..120).map(|i| [f64::from(i) * 0.1, 1.0]).collect());
        sets.push((0..120).map(|i| [2.0, f64::from(i % 40)]).collect());
        sets.push((0..90).map(|i| [f64::from(i % 3), 0.0]).collect());
        sets.push(
            (0..200)
                .map(|_| [rng.next_f64() * 1e4, rng.next_f64() * 1e-3])
                .collect(),
        );
        for (s, xy) in sets.iter().enumerate() {
            for k in [1, 2, 8, 30] {
                let grid = kth_neighbour_dist2_grid(xy, k).expect("grid applies");
                let sweep = kth_neighbour_dist2(xy, k);
                assert_eq!(grid.len(), sweep.len());
                for (i, (g, w)) in grid.iter().zip(&sweep).enumerate() {
                    assert_eq!(g.to_bits(), w.to_bits(), "set {s} k={k} i={i}");
                }
            }
        }
        // Degenerate extents and too few points go to the sweep.
        assert!(kth_neighbour_dist2_grid(&[[1.0, 1.0]; 20], 8).is_none());
        assert!(kth_neighbour_dist2_grid(&sets[0][..5], 8).is_none());
        assert!(
            kth_neighbour_dist2_grid(&[[0.0, 0.0], [f64::MAX, 0.0], [-f64::MAX, 1.0]], 1).is_none()
        );
    }
}
