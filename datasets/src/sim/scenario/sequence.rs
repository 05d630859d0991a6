//! The boxes a team delivers after its first: where they lie and where they go, so
//! that no push crosses a box still to come or one delivered.

use super::{band_cells, cell_index, clear_of_boxes, place_box, reachable};
use crate::rng::Rng;
use crate::sim::world::{dist, point_segment_distance, P2};
use jointplan_schemas::Pose2;

/// x at which a delivered box comes to rest (the push ends 0.8 m inside the destination).
const DELIVERED_X: f64 = 17.4;

/// The goals of a band's `n` boxes, in delivery order: the destination's centre for
/// one box; otherwise side by side across the destination, the first on the side of
/// the first box (at `first_y`), so no push crosses a delivered box.
pub(super) fn sequence_goals(yc: f64, first_y: f64, n: usize) -> Vec<P2> {
    let s = if first_y > yc { 1.0 } else { -1.0 };
    let offsets: &[f64] = match n {
        0 | 1 => &[0.0],
        2 => &[1.3, -1.3],
        _ => &[1.6, -1.6, 0.0],
    };
    offsets.iter().map(|&o| (18.0, yc + s * o)).collect()
}

/// A box pose in band `m` for the next box of a sequence: placed like the first
/// ([`place_box`]), away from the boxes `placed` before it (start and goal each), off
/// their push lines, with its own push line clear of where they come to rest, and
/// with the band's grid still open between all of them.
pub(super) fn place_later_box(
    m: usize,
    placed: &[(Pose2, P2)],
    goal: P2,
    rng: &mut Rng,
) -> Option<Pose2> {
    let cells = band_cells(m);
    for _ in 0..200 {
        let b = place_box(m, rng)?;
        let p = (b.x, b.y);
        let apart = placed.iter().all(|(q, g)| {
            let q = (q.x, q.y);
            dist(p, q) >= 2.5
                && point_segment_distance(p, q, *g) >= 1.3
                && point_segment_distance((DELIVERED_X, g.1), p, goal) >= 1.2
        });
        if !apart {
            continue;
        }
        let all: Vec<P2> = placed.iter().map(|(q, _)| (q.x, q.y)).chain([p]).collect();
        let free: Vec<bool> = cells.iter().map(|&c| clear_of_boxes(c, &all)).collect();
        let open = [2, -2]
            .into_iter()
            .all(|j| reachable(&cells, &free, cell_index(0, j), &all) >= 8);
        if open {
            return Some(b);
        }
    }
    None
}
