//! The exploration grid: cells a robot has had in view, which Search steers away from.

use std::collections::HashSet;
use std::hash::{BuildHasherDefault, Hasher};

use jointplan_schemas::Pose2;

use crate::odometry::wrap_angle;

/// A multiply-rotate hasher for grid cells (two small integers): the default
/// SipHash costs more than everything else the Search model does per cell.
#[derive(Clone, Copy, Debug, Default)]
struct CellHasher(u64);

impl Hasher for CellHasher {
    fn finish(&self) -> u64 {
        self.0
    }

    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(u64::from(b));
        }
    }

    fn write_i32(&mut self, v: i32) {
        // Sign-extend: keeps negative cells apart from positive ones.
        self.write_u64(i64::from(v) as u64);
    }

    fn write_u64(&mut self, v: u64) {
        self.0 = (self.0.rotate_left(5) ^ v).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }
}

/// Below this distance from the cone's edge (in cosine), [`within_cone`] decides by the
/// angle itself.
pub(super) const CONE_MARGIN: f64 = 1e-9;

/// Whether the direction `(dx, dy)`, at distance `d > 0`, lies within `cone` of
/// the heading `theta` (`heading = (cos θ, sin θ)`): exactly
/// `|wrap(atan2(dy, dx) - θ)| ≤ cone`. The cosine of the angle decides the clear
/// cases without `atan2`; only directions within a hair of the cone's edge take
/// the exact test, so the answer is always the exact test's.
pub(super) fn within_cone(
    dx: f64,
    dy: f64,
    d: f64,
    theta: f64,
    heading: (f64, f64),
    cone: f64,
) -> bool {
    if (0.0..=std::f64::consts::PI).contains(&cone) && d > 0.0 {
        let cos_angle = (dx * heading.0 + dy * heading.1) / d;
        let cos_cone = cone.cos();
        if cos_angle > cos_cone + CONE_MARGIN {
            return true;
        }
        if cos_angle < cos_cone - CONE_MARGIN {
            return false;
        }
    }
    wrap_angle(dy.atan2(dx) - theta).abs() <= cone
}

/// The bounding box `(x0, y0, x1, y1)` of the points within `r` of `(x, y)` whose
/// direction lies within `cone` of the heading `theta`: the square of side `2 r` when
/// the cone is a half turn or wider, else the box of the apex, the sector's two
/// corners and the points of its arc that lie furthest along an axis.
pub(super) fn sector_bounds(
    (x, y): (f64, f64),
    theta: f64,
    cone: f64,
    r: f64,
) -> (f64, f64, f64, f64) {
    if !(0.0..std::f64::consts::PI).contains(&cone) {
        return (x - r, y - r, x + r, y + r);
    }
    let mut b = (x, y, x, y);
    let mut take = |phi: f64| {
        let (s, c) = phi.sin_cos();
        let (px, py) = (x + r * c, y + r * s);
        b = (b.0.min(px), b.1.min(py), b.2.max(px), b.3.max(py));
    };
    take(theta - cone);
    take(theta + cone);
    for k in 0..4 {
        let axis = f64::from(k) * std::f64::consts::FRAC_PI_2;
        // A hair wider than the cone: taking an axis point too many only widens the
        // box.
        if wrap_angle(axis - theta).abs() <= cone + 1e-9 {
            take(axis);
        }
    }
    b
}

/// How close (relative) a distance may come to a bound before [`distance`] works it
/// out with `hypot`.
const DISTANCE_MARGIN: f64 = 1e-9;

/// The length of `(dx, dy)`, given its square `d2`, as exact as every comparison with
/// `bounds` needs: `sqrt(d2)` (within an ulp or two of `hypot`, and far cheaper) unless
/// it lies within a hair of one of the bounds, where `hypot` decides. So every test
/// `d <= bound` or `d < bound` gives `hypot`'s answer, and [`within_cone`], whose own
/// margin is wider than the two differ, gives the same answer with either.
pub(super) fn distance(dx: f64, dy: f64, d2: f64, bounds: &[f64]) -> f64 {
    let d = d2.sqrt();
    if bounds
        .iter()
        .any(|&b| (d - b).abs() <= DISTANCE_MARGIN * b.abs())
    {
        dx.hypot(dy)
    } else {
        d
    }
}

/// Cells a robot has had in view.
#[derive(Clone, Debug, Default)]
pub struct ExploredGrid {
    pub(super) cell_m: f64,
    cells: HashSet<(i32, i32), BuildHasherDefault<CellHasher>>,
}

impl ExploredGrid {
    /// An empty grid of the given cell size.
    pub fn new(cell_m: f64) -> Self {
        Self {
            cell_m: cell_m.max(0.05),
            cells: HashSet::default(),
        }
    }

    pub(super) fn cell_of(&self, x: f64, y: f64) -> (i32, i32) {
        (
            (x / self.cell_m).floor() as i32,
            (y / self.cell_m).floor() as i32,
        )
    }

    pub(super) fn centre(&self, c: (i32, i32)) -> (f64, f64) {
        (
            (f64::from(c.0) + 0.5) * self.cell_m,
            (f64::from(c.1) + 0.5) * self.cell_m,
        )
    }

    /// Whether cell `c` was explored.
    pub(super) fn contains_cell(&self, c: (i32, i32)) -> bool {
        self.cells.contains(&c)
    }

    /// Whether the cell containing a point was explored.
    pub fn is_explored(&self, x: f64, y: f64) -> bool {
        self.cells.contains(&self.cell_of(x, y))
    }

    /// Marks the cells in view from a pose as explored: the robot's own cell, the
    /// cells within a cell of it, and those within `range_m` and `fov_rad` of its
    /// heading.
    ///
    /// Looks only at the cells of the view cone's bounding box, one cell wider on each
    /// side, not the range's whole square. The box holds the pose, so the widened box
    /// holds the cells next to the robot's, the only ones within a cell of it.
    pub fn observe(&mut self, pose: Pose2, fov_rad: f64, range_m: f64) {
        let r = (range_m / self.cell_m).ceil() as i32 + 1;
        let here = self.cell_of(pose.x, pose.y);
        let (bx0, by0, bx1, by1) = sector_bounds((pose.x, pose.y), pose.theta, fov_rad, range_m);
        let (h0, h1) = (self.cell_of(bx0, by0), self.cell_of(bx1, by1));
        let c0 = ((here.0 - r).max(h0.0 - 1), (here.1 - r).max(h0.1 - 1));
        let c1 = ((here.0 + r).min(h1.0 + 1), (here.1 + r).min(h1.1 + 1));
        self.mark(pose, fov_rad, range_m, c0, c1);
    }

    /// Marks the cells of `c0..=c1` (inclusive) that [`Self::observe`] marks.
    fn mark(&mut self, pose: Pose2, fov_rad: f64, range_m: f64, c0: (i32, i32), c1: (i32, i32)) {
        self.cells.insert(self.cell_of(pose.x, pose.y));
        let heading = (pose.theta.cos(), pose.theta.sin());
        // Cells beyond this (squared, a little wider than the range) are beyond the
        // range by `hypot` too.
        let far2 = (range_m * (1.0 + DISTANCE_MARGIN)).powi(2);
        for i in c0.0..=c1.0 {
            for j in c0.1..=c1.1 {
                let c = (i, j);
                let (cx, cy) = self.centre(c);
                let (ex, ey) = (cx - pose.x, cy - pose.y);
                let d2 = ex * ex + ey * ey;
                if d2 > far2 {
                    continue;
                }
                let d = distance(ex, ey, d2, &[range_m, self.cell_m]);
                if d > range_m {
                    continue;
                }
                if d < self.cell_m || within_cone(ex, ey, d, pose.theta, heading, fov_rad) {
                    self.cells.insert(c);
                }
            }
        }
    }

    /// The centre of the unexplored cell of `c0..=c1` closest to `at`, the first in
    /// row order (`i`, then `j`) among equally close ones, as a scan of every cell
    /// would find it; `None` when every cell is explored.
    ///
    /// Looks in square rings of cells round `at`'s cell, outwards, and stops at the
    /// first ring that cannot hold a closer cell: the cost grows with the distance to
    /// that cell, not with the area.
    pub(super) fn closest_unexplored(
        &self,
        at: (f64, f64),
        c0: (i32, i32),
        c1: (i32, i32),
    ) -> Option<(f64, f64)> {
        if c0.0 > c1.0 || c0.1 > c1.1 {
            return None;
        }
        let cell = self.cell_m;
        let (ri, rj) = self.cell_of(at.0, at.1);
        let (ri64, rj64) = (i64::from(ri), i64::from(rj));
        // Past this ring no cell of the area is left.
        let last = [
            ri64 - i64::from(c0.0),
            i64::from(c1.0) - ri64,
            rj64 - i64::from(c0.1),
            i64::from(c1.1) - rj64,
        ]
        .into_iter()
        .max()
        .unwrap_or(0);
        let mut best: Option<(f64, (i32, i32))> = None;
        let consider = |i: i64, j: i64, best: &mut Option<(f64, (i32, i32))>| {
            let (Ok(i), Ok(j)) = (i32::try_from(i), i32::try_from(j)) else {
                return;
            };
            if i < c0.0 || i > c1.0 || j < c0.1 || j > c1.1 || self.contains_cell((i, j)) {
                return;
            }
            let (cx, cy) = self.centre((i, j));
            let d = (cx - at.0).hypot(cy - at.1);
            if best.is_none_or(|(bd, bc)| d < bd || (d == bd && (i, j) < bc)) {
                *best = Some((d, (i, j)));
            }
        };
        let (i_lo, i_hi) = (i64::from(c0.0), i64::from(c1.0));
        let (j_lo, j_hi) = (i64::from(c0.1), i64::from(c1.1));
        for r in 0..=last.max(0) {
            // A cell of ring `r` is `r` cells from `at`'s cell along one axis at least,
            // and `at` is within half a cell of its cell's centre: no closer than
            // `r - 1/2` cells (less a little for rounding).
            if let Some((bd, _)) = best {
                if (r as f64 - 0.5 - 1e-6) * cell > bd {
                    break;
                }
            }
            if r == 0 {
                consider(ri64, rj64, &mut best);
                continue;
            }
            for i in (ri64 - r).max(i_lo)..=(ri64 + r).min(i_hi) {
                if i == ri64 - r || i == ri64 + r {
                    for j in (rj64 - r).max(j_lo)..=(rj64 + r).min(j_hi) {
                        consider(i, j, &mut best);
                    }
                } else {
                    consider(i, rj64 - r, &mut best);
                    consider(i, rj64 + r, &mut best);
                }
            }
        }
        best.map(|(_, c)| self.centre(c))
    }

    /// Number of explored cells.
    pub fn len(&self) -> usize {
        self.cells.len()
    }

    /// Whether nothing was explored.
    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The closest unexplored cell by a scan of every cell of the area, in row order.
    fn closest_by_scan(
        g: &ExploredGrid,
        at: (f64, f64),
        c0: (i32, i32),
        c1: (i32, i32),
    ) -> Option<(f64, f64)> {
        let mut best: Option<((f64, f64), f64)> = None;
        for i in c0.0..=c1.0 {
            for j in c0.1..=c1.1 {
                if g.contains_cell((i, j)) {
                    continue;
                }
                let (cx, cy) = g.centre((i, j));
                let d = (cx - at.0).hypot(cy - at.1);
                if best.is_none_or(|(_, b)| d < b) {
                    best = Some(((cx, cy), d));
                }
            }
        }
        best.map(|(p, _)| p)
    }

    #[test]
    fn the_ring_search_finds_the_cell_a_scan_of_the_whole_area_finds() {
        let mut rng = jointplan_schemas::rng::SplitMix64::new(7);
        let (c0, c1) = ((-4, -2), (30, 25));
        for trial in 0..40 {
            let mut g = ExploredGrid::new(0.5);
            // More of the area explored trial by trial, up to all of it.
            for _ in 0..trial * 3 {
                let pose = Pose2::new(
                    rng.next_f64() * 18.0 - 2.0,
                    rng.next_f64() * 14.0 - 1.0,
                    rng.next_f64() * 6.3,
                );
                g.observe(pose, 1.5, 4.0);
            }
            if trial == 39 {
                for i in c0.0..=c1.0 {
                    for j in c0.1..=c1.1 {
                        let c = g.centre((i, j));
                        g.observe(Pose2::new(c.0, c.1, 0.0), 0.1, 0.1);
                    }
                }
            }
            for q in 0..60 {
                // Inside and outside the area, and on cell corners, where four
                // cells are equally close.
                let at = if q % 4 == 0 {
                    (f64::from(q % 23) * 0.5 - 3.0, f64::from(q % 17) * 0.5 - 1.5)
                } else {
                    (rng.next_f64() * 26.0 - 5.0, rng.next_f64() * 20.0 - 4.0)
                };
                assert_eq!(
                    g.closest_unexplored(at, c0, c1),
                    closest_by_scan(&g, at, c0, c1),
                    "trial {trial}, at {at:?}"
                );
            }
        }
    }

    #[test]
    fn cone_test_agrees_with_atan2_everywhere() {
        let mut rng = jointplan_schemas::rng::SplitMix64::new(9);
        for checked in 0..200_000 {
            let theta = (rng.next_f64() - 0.5) * 20.0;
            let cone = match checked % 4 {
                0 => rng.next_f64() * 4.0 - 0.5,
                1 => 0.0,
                2 => std::f64::consts::PI,
                _ => 1.05,
            };
            // Directions near the cone's edges as well as anywhere.
            let phi = if checked % 2 == 0 {
                theta + cone + (rng.next_f64() - 0.5) * 1e-6
            } else {
                rng.next_f64() * 7.0
            };
            let r = 0.1 + rng.next_f64() * 10.0;
            let (dx, dy) = (r * phi.cos(), r * phi.sin());
            let d = dx.hypot(dy);
            let exact = wrap_angle(dy.atan2(dx) - theta).abs() <= cone;
            let heading = (theta.cos(), theta.sin());
            assert_eq!(
                within_cone(dx, dy, d, theta, heading, cone),
                exact,
                "{dx} {dy} {theta} {cone}"
            );
        }
    }

    #[test]
    fn distance_compares_with_its_bounds_as_hypot_does() {
        let mut rng = jointplan_schemas::rng::SplitMix64::new(3);
        let (mut near_edge, mut cheap) = (0, 0);
        for checked in 0..200_000 {
            let bounds = [0.5 + rng.next_f64() * 10.0, 0.05 + rng.next_f64()];
            // Lengths on a bound (within a few ulps) as well as anywhere.
            let r = if checked % 2 == 0 {
                bounds[checked % 4 / 2] * (1.0 + (rng.next_f64() - 0.5) * 1e-14)
            } else {
                rng.next_f64() * 12.0
            };
            let phi = rng.next_f64() * std::f64::consts::TAU;
            let (dx, dy) = (r * phi.cos(), r * phi.sin());
            let exact = dx.hypot(dy);
            let d = distance(dx, dy, dx * dx + dy * dy, &bounds);
            if d == exact {
                near_edge += usize::from((exact - bounds[0]).abs() < 1e-9);
            } else {
                cheap += 1;
            }
            for b in bounds {
                assert_eq!(d <= b, exact <= b, "{dx} {dy} against {b}");
                assert_eq!(d < b, exact < b, "{dx} {dy} against {b}");
            }
            let heading = (0.3f64.cos(), 0.3f64.sin());
            assert!((d - exact).abs() <= 1e-12 * exact.max(1e-300));
            assert_eq!(
                within_cone(dx, dy, d, 0.3, heading, 1.05),
                within_cone(dx, dy, exact, 0.3, heading, 1.05)
            );
        }
        // Both ways are taken: `hypot` at the bounds, the square root elsewhere
        // (where it may differ from `hypot` in the last bits).
        assert!(near_edge > 1_000 && cheap > 1_000, "{near_edge} {cheap}");
    }

    #[test]
    fn observing_the_cone_box_marks_what_the_whole_square_marks() {
        let mut rng = jointplan_schemas::rng::SplitMix64::new(13);
        for trial in 0..3_000 {
            let cell = [0.5, 0.37, 1.0][trial % 3];
            let range = [0.0, 0.3, 2.0, 8.0][trial % 4] + rng.next_f64() * 3.0;
            let fov = match trial % 6 {
                0 => 0.0,
                1 => std::f64::consts::FRAC_PI_2,
                2 => std::f64::consts::PI,
                3 => 4.0,
                _ => rng.next_f64() * 2.0,
            };
            let theta = match trial % 5 {
                0 => 0.0,
                1 => std::f64::consts::FRAC_PI_2 * f64::from(rng.next_f64() < 0.5),
                _ => (rng.next_f64() - 0.5) * 14.0,
            };
            let pose = Pose2::new(
                (rng.next_f64() - 0.5) * 40.0,
                (rng.next_f64() - 0.5) * 40.0,
                theta,
            );
            let (mut boxed, mut whole) = (ExploredGrid::new(cell), ExploredGrid::new(cell));
            boxed.observe(pose, fov, range);
            let r = (range / whole.cell_m).ceil() as i32 + 1;
            let here = whole.cell_of(pose.x, pose.y);
            let (c0, c1) = ((here.0 - r, here.1 - r), (here.0 + r, here.1 + r));
            whole.mark(pose, fov, range, c0, c1);
            assert_eq!(boxed.cells, whole.cells, "{pose:?} fov {fov} range {range}");
        }
    }

    #[test]
    fn explored_grid_marks_the_view_cone() {
        let mut g = ExploredGrid::new(0.5);
        g.observe(Pose2::new(0.0, 0.0, 0.0), 0.8, 2.0);
        assert!(g.is_explored(1.5, 0.1));
        assert!(!g.is_explored(-1.5, 0.1));
    }
}
