//! The arena: walls, corridors, task areas and fiducial markers, and the planar
//! geometry (ray casting, line of sight) that sensors and teleoperators use.
//!
//! One *band* is the 20 m × 12 m arena of the two-robot demonstration (world frame,
//! metres, x east, y north):
//!
//! ```text
//! y=12 +-------------+---------+--------------------------------------------+
//!      | base room   |#########| search room        o lm5 post (11.2, 11.6) |
//!      | +--------+  |#########| +--------------------+                     |
//!      | | area 1 |  |#########| | area 2: search     |   +--------------+  |
//!      | |  base  |  |#########| | x 7.5..14.5        |   | area 3:      |  |
//! 7.25 | |        |  +---------+ | y 0.5..11.5        |   | destination  |  |
//!  6.0 | | o base |   corridor   |  (the box is       |   | x 16.5..19.5 |  |
//! 4.75 | |  post  |  +---------+ |   placed here)     |   | y 3.5..8.5   |  |
//!      | |(1.4, 6)|  |#########| |                    |   +--------------+  |
//!      | +--------+  |#########| |                    |                     |
//!      | x 0.5..3.5  |#########| +--------------------+                     |
//!      | y 3..9      |#########|                    o lm6 post (11.2, 0.4)  |
//!  y=0 +-------------+---------+--------------------------------------------+
//!     x=0            4         7                                           20
//! ```
//!
//! Walls: the outer rectangle, a wall at x = 4 and one at x = 7, each open only at
//! the corridor (y 4.75..7.25), and the corridor's two side walls. The blocks
//! between x = 4 and x = 7 outside the corridor are solid.
//!
//! Larger teams use `M` bands stacked in y in one tall arena: the base room, the
//! search room and the task areas span every band, and each band has its own
//! corridor, box and markers. Bands are grouped into *sites* of consecutive bands
//! ([`SITE_PATTERN`]: three, one, two, one and two bands, repeating); the bands of
//! a site touch (12 m apart, as in the two-robot arena stacked), and between two
//! sites lies an empty stretch as tall as a band, where the walls at x = 4 and
//! x = 7 are closed. Band `m` starts at `y = 12·(m + s)` where `s` is its site's
//! index, so one to three bands are laid out as they always were.
//!
//! Walls and markers are filed in [`YBuckets`] strips, so line-of-sight and
//! neighbour queries read the few walls near a point, not all of a fleet's.

use super::buckets::YBuckets;
use jointplan_schemas::{Area, ObjectKind, TaskMap};
use std::f64::consts::{PI, TAU};

/// A point or vector in the world frame, metres.
pub(crate) type P2 = (f64, f64);

/// Arena width, m.
pub(crate) const ARENA_WIDTH_M: f64 = 20.0;
/// Height of one band, m.
pub(crate) const BAND_HEIGHT_M: f64 = 12.0;
/// x of the wall between the base room and the corridor.
pub(crate) const BASE_WALL_X: f64 = 4.0;
/// x of the wall between the corridor and the search room.
pub(crate) const SEARCH_WALL_X: f64 = 7.0;
/// Half the corridor's width, m.
pub(crate) const CORRIDOR_HALF_WIDTH_M: f64 = 1.25;
/// Lateral offset of the two driving lanes from the corridor's centre line, m.
pub(crate) const LANE_OFFSET_M: f64 = 0.55;
/// x of the base post carrying the base marker.
pub(crate) const BASE_POST_X: f64 = 1.4;
/// Radius of the posts that carry markers, m.
pub(crate) const POST_RADIUS_M: f64 = 0.08;
/// Bands per site, cycled: site 0 holds bands 0..3, site 1 band 3, site 2 bands 4..6, ...
pub(crate) const SITE_PATTERN: [usize; 5] = [3, 1, 2, 1, 2];
/// Index queries reach this much beyond the exact range, m, so that rounding in an
/// exact test can never accept an item the index left out.
pub(crate) const QUERY_MARGIN_M: f64 = 0.01;

/// The point `a - b`.
pub(crate) fn sub(a: P2, b: P2) -> P2 {
    (a.0 - b.0, a.1 - b.1)
}

/// The point `a + k·d`.
pub(crate) fn add_scaled(a: P2, d: P2, k: f64) -> P2 {
    (a.0 + k * d.0, a.1 + k * d.1)
}

/// Dot product.
pub(crate) fn dot(a: P2, b: P2) -> f64 {
    a.0 * b.0 + a.1 * b.1
}

/// The z component of the cross product.
pub(crate) fn cross(a: P2, b: P2) -> f64 {
    a.0 * b.1 - a.1 * b.0
}

/// Euclidean distance between two points.
pub(crate) fn dist(a: P2, b: P2) -> f64 {
    (a.0 - b.0).hypot(a.1 - b.1)
}

/// The unit vector at heading `theta`.
pub(crate) fn unit(theta: f64) -> P2 {
    let (s, c) = theta.sin_cos();
    (c, s)
}

/// The angle wrapped into `[-π, π)`.
pub(crate) fn wrap_angle(a: f64) -> f64 {
    let r = (a + PI).rem_euclid(TAU) - PI;
    if r.is_finite() {
        r
    } else {
        0.0
    }
}

/// Distance from point `p` to the segment `a`–`b`.
pub(crate) fn point_segment_distance(p: P2, a: P2, b: P2) -> f64 {
    let ab = sub(b, a);
    let len2 = dot(ab, ab);
    let t = if len2 > 0.0 {
        (dot(sub(p, a), ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    dist(p, add_scaled(a, ab, t))
}

/// A wall or obstacle edge.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Seg {
    /// One end.
    pub a: P2,
    /// The other end.
    pub b: P2,
}

impl Seg {
    /// A segment from its ends.
    pub(crate) const fn new(a: P2, b: P2) -> Self {
        Self { a, b }
    }

    /// Distance along the ray `o + t·d` (d of unit length) to this segment, if hit.
    pub(crate) fn ray(&self, o: P2, d: P2) -> Option<f64> {
        let e = sub(self.b, self.a);
        let denom = cross(d, e);
        if denom.abs() < 1e-12 {
            return None;
        }
        let w = sub(self.a, o);
        let t = cross(w, e) / denom;
        let s = cross(w, d) / denom;
        (t >= 0.0 && (0.0..=1.0).contains(&s)).then_some(t)
    }

    /// Whether the segment `p`–`q` crosses this one.
    pub(crate) fn crosses(&self, p: P2, q: P2) -> bool {
        let d = sub(q, p);
        let e = sub(self.b, self.a);
        let denom = cross(d, e);
        if denom.abs() < 1e-12 {
            return false;
        }
        let w = sub(self.a, p);
        let t = cross(w, e) / denom;
        let s = cross(w, d) / denom;
        (0.0..=1.0).contains(&t) && (0.0..=1.0).contains(&s)
    }

    /// Distance from a point to this segment.
    pub(crate) fn distance(&self, p: P2) -> f64 {
        point_segment_distance(p, self.a, self.b)
    }
}

/// Distance along the ray `o + t·d` (d of unit length) to a circle, if hit.
pub(crate) fn ray_circle(o: P2, d: P2, centre: P2, radius: f64) -> Option<f64> {
    let f = sub(o, centre);
    let b = dot(f, d);
    let c = dot(f, f) - radius * radius;
    if c <= 0.0 {
        return Some(0.0);
    }
    let disc = b * b - c;
    if disc < 0.0 {
        return None;
    }
    let t = -b - disc.sqrt();
    (t >= 0.0).then_some(t)
}

/// Whether the segment `p`–`q` passes within `radius` of `centre`.
pub(crate) fn segment_hits_circle(p: P2, q: P2, centre: P2, radius: f64) -> bool {
    point_segment_distance(centre, p, q) < radius
}

/// A fiducial marker fixed in the world.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Marker {
    /// Unique object id.
    pub id: String,
    /// `Base` or `Landmark`.
    pub kind: ObjectKind,
    /// Where the marker is.
    pub pos: P2,
    /// Whether the marker stands on a free post (an obstacle for laser and sonar).
    pub on_post: bool,
}

/// The static world: walls, markers and the a-priori task map.
#[derive(Clone, Debug)]
pub(crate) struct World {
    /// Every wall segment.
    pub walls: Vec<Seg>,
    /// Base and landmark markers.
    pub markers: Vec<Marker>,
    /// The task areas.
    pub task: TaskMap,
    /// `walls` filed by their y-extent.
    wall_index: YBuckets,
    /// `markers` filed by their y.
    marker_index: YBuckets,
}

/// The site of band `m` (see [`SITE_PATTERN`]).
pub(crate) fn site_of(m: usize) -> usize {
    let per_cycle: usize = SITE_PATTERN.iter().sum();
    let mut rest = m % per_cycle;
    let mut site = SITE_PATTERN.len() * (m / per_cycle);
    for &n in &SITE_PATTERN {
        if rest < n {
            break;
        }
        rest -= n;
        site += 1;
    }
    site
}

/// The y of the corridor centre line of band `m`: bands are 12 m tall, and each
/// site before band `m`'s is followed by 12 m of empty arena.
pub(crate) fn band_centre_y(m: usize) -> f64 {
    BAND_HEIGHT_M * (m + site_of(m)) as f64 + 0.5 * BAND_HEIGHT_M
}

/// The height of an arena with `bands` bands (at least one), m.
pub(crate) fn arena_height(bands: usize) -> f64 {
    let last = bands.max(1) - 1;
    band_centre_y(last) + 0.5 * BAND_HEIGHT_M
}

/// The task map of an arena with `bands` bands (see the module docs).
pub(crate) fn task_map(bands: usize) -> TaskMap {
    let h = arena_height(bands);
    let area = |name: &str, x_min, y_min, x_max, y_max| Area {
        name: name.to_string(),
        x_min,
        y_min,
        x_max,
        y_max,
    };
    TaskMap {
        base: area("base", 0.5, 3.0, 3.5, h - 3.0),
        search: area("search", 7.5, 0.5, 14.5, h - 0.5),
        destination: area("destination", 16.5, 3.5, 19.5, h - 3.5),
        bounds: area("bounds", 0.0, 0.0, ARENA_WIDTH_M, h),
    }
}

impl World {
    /// The arena with `bands` bands (at least one).
    pub(crate) fn new(bands: usize) -> Self {
        let bands = bands.max(1);
        let h = arena_height(bands);
        let w = ARENA_WIDTH_M;
        let mut walls = vec![
            Seg::new((0.0, 0.0), (w, 0.0)),
            Seg::new((w, 0.0), (w, h)),
            Seg::new((w, h), (0.0, h)),
            Seg::new((0.0, h), (0.0, 0.0)),
        ];
        for x in [BASE_WALL_X, SEARCH_WALL_X] {
            let mut y_from = 0.0;
            for m in 0..bands {
                let yc = band_centre_y(m);
                walls.push(Seg::new((x, y_from), (x, yc - CORRIDOR_HALF_WIDTH_M)));
                y_from = yc + CORRIDOR_HALF_WIDTH_M;
            }
            walls.push(Seg::new((x, y_from), (x, h)));
        }
        let mut markers = Vec::new();
        for m in 0..bands {
            let yc = band_centre_y(m);
            for dy in [CORRIDOR_HALF_WIDTH_M, -CORRIDOR_HALF_WIDTH_M] {
                walls.push(Seg::new((BASE_WALL_X, yc + dy), (SEARCH_WALL_X, yc + dy)));
            }
            let base_id = if m == 0 {
                "base".to_string()
            } else {
                format!("base{}", m + 1)
            };
            markers.push(Marker {
                id: base_id,
                kind: ObjectKind::Base,
                pos: (BASE_POST_X, yc),
                on_post: true,
            });
            // Six landmarks per band: two on the corridor walls, two on the east face
            // of the x = 7 wall, two on posts near the band's top and bottom edges.
            let spots = [
                ((5.5, yc + CORRIDOR_HALF_WIDTH_M - 0.1), false),
                ((5.5, yc - CORRIDOR_HALF_WIDTH_M + 0.1), false),
                ((SEARCH_WALL_X + 0.1, yc + 3.5), false),
                ((SEARCH_WALL_X + 0.1, yc - 3.5), false),
                ((11.2, yc + 5.6), true),
                ((11.2, yc - 5.6), true),
            ];
            for (j, (pos, on_post)) in spots.into_iter().enumerate() {
                markers.push(Marker {
                    id: format!("lm{}", 6 * m + j + 1),
                    kind: ObjectKind::Landmark,
                    pos,
                    on_post,
                });
            }
        }
        let spans: Vec<(f64, f64)> = walls
            .iter()
            .map(|w| (w.a.1.min(w.b.1), w.a.1.max(w.b.1)))
            .collect();
        let wall_index = YBuckets::new(0.0, h, &spans);
        let marker_index = YBuckets::points(0.0, h, markers.iter().map(|m| m.pos.1));
        Self {
            walls,
            markers,
            task: task_map(bands),
            wall_index,
            marker_index,
        }
    }

    /// Whether no wall crosses the straight line from `p` to `q`.
    pub(crate) fn line_of_sight(&self, p: P2, q: P2) -> bool {
        let lo = p.1.min(q.1) - QUERY_MARGIN_M;
        let hi = p.1.max(q.1) + QUERY_MARGIN_M;
        !self
            .wall_index
            .candidates(lo, hi)
            .any(|i| self.walls.get(i).is_some_and(|w| w.crosses(p, q)))
    }

    /// Indices of the walls within `radius` of `p`, ascending.
    pub(crate) fn walls_near(&self, p: P2, radius: f64, out: &mut Vec<usize>) {
        let reach = radius + QUERY_MARGIN_M;
        self.wall_index.sorted(p.1 - reach, p.1 + reach, out);
        out.retain(|&i| self.walls.get(i).is_some_and(|w| w.distance(p) <= radius));
    }

    /// Indices of markers, ascending, among them every marker within `radius` of
    /// `p` (the caller applies its own exact test).
    pub(crate) fn marker_candidates(&self, p: P2, radius: f64, out: &mut Vec<usize>) {
        let reach = radius + QUERY_MARGIN_M;
        self.marker_index.sorted(p.1 - reach, p.1 + reach, out);
    }

    /// Distance from `p` to the nearest wall.
    #[cfg(test)]
    pub(crate) fn wall_clearance(&self, p: P2) -> f64 {
        self.walls
            .iter()
            .map(|w| w.distance(p))
            .fold(f64::INFINITY, f64::min)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests may unwrap")]
mod tests {
    use super::*;

    #[test]
    fn ray_hits_wall_and_circle() {
        let s = Seg::new((2.0, -1.0), (2.0, 1.0));
        let t = s.ray((0.0, 0.0), (1.0, 0.0));
        assert!((t.unwrap_or(-1.0) - 2.0).abs() < 1e-12);
        assert!(s.ray((0.0, 0.0), (-1.0, 0.0)).is_none());
        assert!(s.ray((0.0, 0.0), (0.0, 1.0)).is_none());
        let c = ray_circle((0.0, 0.0), (1.0, 0.0), (3.0, 0.0), 0.5);
        assert!((c.unwrap_or(-1.0) - 2.5).abs() < 1e-12);
        assert!(ray_circle((0.0, 0.0), (1.0, 0.0), (3.0, 2.0), 0.5).is_none());
        assert!(ray_circle((0.0, 0.0), (1.0, 0.0), (-3.0, 0.0), 0.5).is_none());
    }

    #[test]
    fn corridor_is_the_only_way_through() {
        let w = World::new(1);
        let yc = band_centre_y(0);
        assert!(w.line_of_sight((2.0, yc), (9.0, yc)));
        assert!(!w.line_of_sight((2.0, 2.0), (9.0, 2.0)));
        assert!(!w.line_of_sight((2.0, 10.0), (9.0, 10.0)));
        assert!(w.wall_clearance((5.5, yc + LANE_OFFSET_M)) > 0.6);
    }

    #[test]
    fn task_map_layout() {
        let t = task_map(1);
        assert_eq!(t.bounds.x_max, 20.0);
        assert_eq!(t.bounds.y_max, 12.0);
        assert!(t.base.contains(2.2, 7.0) && t.base.contains(2.2, 5.0));
        assert!(t.search.contains(11.0, 9.0));
        assert!(t.destination.contains(18.0, 6.0));
        // Ten bands in six sites (3, 1, 2, 1, 2, 1) with five 12 m gaps between them.
        let big = task_map(10);
        assert_eq!(big.bounds.y_max, 120.0 + 5.0 * 12.0);
        assert_eq!(big.base.y_max, big.bounds.y_max - 3.0);
    }

    #[test]
    fn wrap_angle_range() {
        for k in -20..20 {
            let a = wrap_angle(k as f64 * 0.9);
            assert!((-PI..PI).contains(&a));
        }
        assert_eq!(wrap_angle(f64::NAN), 0.0);
    }
}
