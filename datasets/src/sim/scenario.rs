//! One run's plan, drawn from the seed before anything moves: where each box lies,
//! which robot turns left out of the corridor, every robot's search route, speeds and
//! odometry errors.
//!
//! Search routes are walks over a grid of waypoints covering the band's search
//! area. Each step goes to the neighbouring waypoint least visited so far (the
//! "unexplored" one), with a preference for the robot's own half of the area and
//! for going straight. Waypoints and legs that would bring a box within camera
//! range are left out, so a robot on its walk never sees the box; the *finder*
//! leaves its walk after a chosen distance and heads for the box, which is how the
//! search's length, and so the trial's length, is controlled (see `fit`).

use super::robot::OdoParams;
use super::variation::SearchPattern;
use super::world::{
    add_scaled, band_centre_y, dist, dot, point_segment_distance, sub, World, LANE_OFFSET_M, P2,
};
use super::SimError;
use crate::rng::Rng;
use jointplan_schemas::Pose2;

mod sequence;
use sequence::{place_later_box, sequence_goals};

/// Pitch of the search waypoint grid, m.
const CELL_PITCH_M: f64 = 1.6;
/// x of the grid's first column.
const CELL_X0: f64 = 8.0;
/// Columns of the grid.
const CELL_COLS: usize = 5;
/// Rows of the grid on each side of the corridor's centre line.
const CELL_HALF_ROWS: i32 = 3;
/// Rows of the grid.
const CELL_ROWS: usize = 2 * CELL_HALF_ROWS as usize + 1;
/// How far walk waypoints and legs keep from any box, m (camera range plus margin).
pub(crate) const BOX_CLEARANCE_M: f64 = 2.9;
/// Length of every generated walk, m.
const WALK_LEN_M: f64 = 420.0;
/// x of the robots' start spots (pushers) and of the extra robots' spots.
const PUSHER_SPOT_X: f64 = 2.2;
const EXTRA_SPOT_X: f64 = 1.0;
/// How far the dock point lies east of a robot's start spot, m.
const DOCK_AHEAD_M: f64 = 0.7;

/// Stream kinds: each part of the run draws from `Rng::stream(seed, kind << 32 | index)`.
pub(crate) const STREAM_LAYOUT: u64 = 1;
pub(crate) const STREAM_WALK: u64 = 2;
pub(crate) const STREAM_BODY: u64 = 3;
pub(crate) const STREAM_TELEOP: u64 = 4;
pub(crate) const STREAM_SENSE: u64 = 6;
/// Later boxes draw from their own kind, so runs with one box per team are unchanged.
const STREAM_LATER: u64 = 9;

/// The stream number of part `index` of kind `kind`.
pub(crate) fn stream_id(kind: u64, index: usize) -> u64 {
    (kind << 32) | index as u64
}

/// Time stepping: ticks are logged, substeps are integrated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Timing {
    /// Logging period, ns.
    pub tick_ns: i64,
    /// Integration substeps per tick.
    pub substeps: u32,
    /// Substep length, s.
    pub dt_s: f64,
    /// Teleoperators decide every this many substeps (and at every tick).
    pub decide_every: u32,
}

impl Timing {
    /// Substeps of about 50 ms, decisions about every 100 ms.
    pub(crate) fn new(tick_ns: i64) -> Self {
        let tick_s = tick_ns as f64 * 1e-9;
        let substeps = ((tick_s / 0.05).round() as u32).max(1);
        let dt_s = tick_s / f64::from(substeps);
        let decide_every = ((0.1 / dt_s).round() as u32).max(1);
        Self {
            tick_ns,
            substeps,
            dt_s,
            decide_every,
        }
    }

    /// Tick length, s.
    pub(crate) fn tick_s(&self) -> f64 {
        self.tick_ns as f64 * 1e-9
    }
}

/// What a robot is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Role {
    /// One of the two robots that push its band's box; 0 takes the left slot.
    Pusher(usize),
    /// A further searcher of the band that docks once the box is found.
    Extra,
}

/// The plan of one band: one box and the robots that deal with it.
#[derive(Clone, Debug)]
pub(crate) struct BandPlan {
    /// The box's start pose (yaw is the marker frame's heading).
    pub box_start: Pose2,
    /// Where the box is pushed to: the centre of the band's part of the destination.
    pub goal: P2,
    /// Robot indices of the pushers: `[left/north, right/south]`.
    pub pushers: [usize; 2],
    /// Robot indices of the extra searchers.
    pub extras: Vec<usize>,
    /// Which pusher (0 or 1) finds the box.
    pub finder: usize,
    /// Extra search distance of this band's finder on top of the run's knob, m.
    pub search_offset_m: f64,
    /// Delay from the first sighting until the mates are told, s.
    pub talk_delay_s: f64,
    /// The team's pushing speed, m/s.
    pub push_speed: f64,
    /// Seed of the band's own stream (pushing disturbances).
    pub stream: u64,
    /// The boxes the team delivers after its first, in order (none unless the run
    /// asks for more boxes per team).
    pub later: Vec<LaterBox>,
    /// Who finds the first box, and after how long a walk, when a later box is
    /// delivered before it (a searcher came upon that one first).
    pub first_again: (usize, f64),
}

impl BandPlan {
    /// Who finds box `j` of the band (0 the first, then `later`) when it is searched
    /// for after a delivery: the pusher, and how far it walks before heading for it, m.
    pub fn searched_again(&self, j: usize) -> (usize, f64) {
        match j.checked_sub(1).and_then(|k| self.later.get(k)) {
            Some(l) => (l.finder, l.search_len_m),
            None => self.first_again,
        }
    }
}

/// A box that a team searches for after delivering the one before it.
#[derive(Clone, Copy, Debug)]
pub(crate) struct LaterBox {
    /// The box's start pose.
    pub start: Pose2,
    /// Where it is pushed to.
    pub goal: P2,
    /// Which pusher (0 or 1) finds it.
    pub finder: usize,
    /// How far the finder walks its next search route before heading for it, m.
    pub search_len_m: f64,
}

/// The plan of one robot.
#[derive(Clone, Debug)]
pub(crate) struct RobotPlan {
    /// Robot id, `r1`, `r2`, ...
    pub id: String,
    /// Band index.
    pub band: usize,
    /// Pusher or extra.
    pub role: Role,
    /// Known start pose in the base.
    pub start: Pose2,
    /// y of this robot's corridor lane.
    pub lane_y: f64,
    /// Where docking ends (then the slow final creep starts).
    pub dock_point: P2,
    /// Where the final creep goes.
    pub creep_goal: P2,
    /// Waypoints out of the base, through the corridor and the turn.
    pub exit_route: Vec<P2>,
    /// The search walk, from its first grid waypoint on.
    pub walk: Vec<P2>,
    /// The walks of the searches after a delivery, starting at the grid's column
    /// nearest the destination: one per set of the band's boxes that can remain
    /// (bit `j` for box `j`, 0 the first, then the later ones in order).
    pub later_walks: Vec<(u8, Vec<P2>)>,
    /// Whether this robot waits in the base until its mate has found the box
    /// (then drives straight to it) instead of searching.
    pub waits: bool,
    /// Cruise speed while searching, m/s.
    pub v_search: f64,
    /// Cruise speed while approaching, m/s.
    pub v_approach: f64,
    /// Turn-rate limit the teleoperator uses, rad/s.
    pub omega_max: f64,
    /// This robot's docking speed relative to the run's docking speed.
    pub dock_factor: f64,
    /// Speed of the final creep in the base, m/s.
    pub v_creep: f64,
    /// Odometry error model.
    pub odo: OdoParams,
}

/// Everything drawn from the seed.
#[derive(Clone, Debug)]
pub(crate) struct Scenario {
    /// The seed this scenario was drawn from.
    pub seed: u64,
    /// The arena.
    pub world: World,
    /// Time stepping.
    pub timing: Timing,
    /// One plan per box.
    pub bands: Vec<BandPlan>,
    /// One plan per robot, index `i` is robot `r{i+1}`.
    pub robots: Vec<RobotPlan>,
    /// Docking speed when not tuned, m/s.
    pub v_dock_nominal: f64,
}

/// The search waypoint grid of band `m`.
fn band_cells(m: usize) -> Vec<P2> {
    let yc = band_centre_y(m);
    let mut cells = Vec::with_capacity(CELL_COLS * CELL_ROWS);
    for i in 0..CELL_COLS {
        for j in -CELL_HALF_ROWS..=CELL_HALF_ROWS {
            cells.push((
                CELL_X0 + CELL_PITCH_M * i as f64,
                yc + CELL_PITCH_M * f64::from(j),
            ));
        }
    }
    cells
}

/// The grid index of column `i`, row `j` (`j` counted from the centre line).
fn cell_index(i: usize, j: i32) -> usize {
    i * CELL_ROWS + (j + CELL_HALF_ROWS) as usize
}

/// The 8-neighbours of cell `c`.
fn neighbours(c: usize) -> impl Iterator<Item = usize> {
    let i = (c / CELL_ROWS) as i64;
    let j = (c % CELL_ROWS) as i64;
    (-1i64..=1)
        .flat_map(move |di| (-1i64..=1).map(move |dj| (di, dj)))
        .filter(|&(di, dj)| di != 0 || dj != 0)
        .filter_map(move |(di, dj)| {
            let (ni, nj) = (i + di, j + dj);
            let inside = (0..CELL_COLS as i64).contains(&ni) && (0..CELL_ROWS as i64).contains(&nj);
            inside.then(|| (ni as usize) * CELL_ROWS + nj as usize)
        })
}

fn clear_of_boxes(p: P2, boxes: &[P2]) -> bool {
    boxes.iter().all(|&b| dist(p, b) >= BOX_CLEARANCE_M)
}

fn leg_clear_of_boxes(a: P2, b: P2, boxes: &[P2]) -> bool {
    boxes
        .iter()
        .all(|&c| point_segment_distance(c, a, b) >= BOX_CLEARANCE_M)
}

/// Number of free cells reachable from `start` over clear legs.
fn reachable(cells: &[P2], free: &[bool], start: usize, boxes: &[P2]) -> usize {
    if !free.get(start).copied().unwrap_or(false) {
        return 0;
    }
    let mut seen = vec![false; cells.len()];
    let mut stack = vec![start];
    seen[start] = true;
    let mut count = 0;
    while let Some(c) = stack.pop() {
        count += 1;
        for nb in neighbours(c) {
            if !seen[nb] && free[nb] && leg_clear_of_boxes(cells[c], cells[nb], boxes) {
                seen[nb] = true;
                stack.push(nb);
            }
        }
    }
    count
}

/// A walk over the grid preferring unexplored waypoints (see the module docs);
/// `stray_cost` is the penalty for a waypoint in the other half.
#[allow(clippy::too_many_arguments, reason = "one call site, all plain inputs")]
fn random_walk(
    cells: &[P2],
    free: &[bool],
    start: usize,
    side: f64,
    stray_cost: f64,
    centre_y: f64,
    boxes: &[P2],
    rng: &mut Rng,
) -> Vec<P2> {
    let mut visits = vec![0u32; cells.len()];
    let mut path = vec![cells[start]];
    visits[start] = 1;
    let mut cur = start;
    let mut heading = (0.0, side);
    let mut len = 0.0;
    while len < WALK_LEN_M && path.len() < 10_000 {
        let mut best: Option<(f64, usize)> = None;
        for nb in neighbours(cur) {
            if !free[nb] || !leg_clear_of_boxes(cells[cur], cells[nb], boxes) {
                continue;
            }
            let d = sub(cells[nb], cells[cur]);
            let l = d.0.hypot(d.1);
            let dir = (d.0 / l, d.1 / l);
            let turn = 0.5 * (1.0 - dot(dir, heading));
            let dy = cells[nb].1 - centre_y;
            let other_half = if dy.abs() < 1e-6 {
                0.3 * stray_cost
            } else if dy.signum() != side {
                stray_cost
            } else {
                0.0
            };
            let score = f64::from(visits[nb]) + other_half + 1.2 * turn + rng.uniform(0.0, 0.6);
            if best.is_none_or(|(s, _)| score < s) {
                best = Some((score, nb));
            }
        }
        let Some((_, nb)) = best else { break };
        let d = sub(cells[nb], cells[cur]);
        let l = d.0.hypot(d.1);
        heading = (d.0 / l, d.1 / l);
        len += l;
        visits[nb] += 1;
        path.push(cells[nb]);
        cur = nb;
    }
    path
}

/// The waypoints of `pattern` over the robot's half (`side`), visited in order, repeated
/// (reversed every other pass) up to the walk's length; consecutive targets are joined
/// by the shortest chain of clear legs, and unreachable ones are skipped.
fn patterned_walk(
    pattern: SearchPattern,
    cells: &[P2],
    free: &[bool],
    start: usize,
    side: f64,
    boxes: &[P2],
    rng: &mut Rng,
) -> Vec<P2> {
    // Rows of the robot's half, outermost first, as grid offsets from the centre line.
    let rows: Vec<i32> = (0..=CELL_HALF_ROWS)
        .rev()
        .map(|k| if side > 0.0 { k } else { -k })
        .collect();
    let order: Vec<usize> = match pattern {
        SearchPattern::Lawnmower => (0..CELL_COLS)
            .flat_map(|i| {
                let mut col: Vec<usize> = rows.iter().map(|&j| cell_index(i, j)).collect();
                if i % 2 == 1 {
                    col.reverse();
                }
                col
            })
            .collect(),
        SearchPattern::Spiral => {
            // Rectangle spiral over (column, row rank), from the outer corner inwards.
            let (w, h) = (CELL_COLS as i32, rows.len() as i32);
            let (mut x0, mut y0, mut x1, mut y1) = (0, 0, w - 1, h - 1);
            let mut out = Vec::new();
            while x0 <= x1 && y0 <= y1 {
                out.extend((x0..=x1).map(|x| (x, y0)));
                out.extend((y0 + 1..=y1).map(|y| (x1, y)));
                if y0 < y1 {
                    out.extend((x0..x1).rev().map(|x| (x, y1)));
                }
                if x0 < x1 {
                    out.extend((y0 + 1..y1).rev().map(|y| (x0, y)));
                }
                (x0, y0, x1, y1) = (x0 + 1, y0 + 1, x1 - 1, y1 - 1);
            }
            out.into_iter()
                .map(|(x, y)| cell_index(x as usize, rows[y as usize]))
                .collect()
        }
        SearchPattern::RandomWalk | SearchPattern::Coverage => Vec::new(),
    };
    let clear = |a: usize, b: usize| free[b] && leg_clear_of_boxes(cells[a], cells[b], boxes);
    let mut path = vec![cells[start]];
    let mut cur = start;
    let mut len = 0.0;
    let go = |path: &mut Vec<P2>, cur: &mut usize, to: usize, len: &mut f64| {
        *len += dist(cells[*cur], cells[to]);
        path.push(cells[to]);
        *cur = to;
    };
    if order.is_empty() {
        // Random walk: any clear neighbour, not straight back unless there is no other.
        let mut prev = usize::MAX;
        while len < WALK_LEN_M && path.len() < 10_000 {
            let options: Vec<usize> = neighbours(cur).filter(|&nb| clear(cur, nb)).collect();
            let fresh: Vec<usize> = options.iter().copied().filter(|&nb| nb != prev).collect();
            let pick = if fresh.is_empty() { &options } else { &fresh };
            if pick.is_empty() {
                break;
            }
            let nb = pick[rng.below(pick.len() as u64) as usize];
            prev = cur;
            go(&mut path, &mut cur, nb, &mut len);
        }
        return path;
    }
    let mut pass = 0usize;
    while len < WALK_LEN_M && path.len() < 10_000 {
        let before = len;
        let targets: Vec<usize> = if pass.is_multiple_of(2) {
            order.clone()
        } else {
            order.iter().rev().copied().collect()
        };
        for t in targets {
            if t == cur || !free[t] {
                continue;
            }
            if let Some(chain) = shortest_chain(cells, cur, t, &clear) {
                for c in chain {
                    go(&mut path, &mut cur, c, &mut len);
                }
            }
        }
        pass += 1;
        if len <= before {
            break;
        }
    }
    path
}

/// The cells after `from` on a shortest chain of clear legs to `to` (breadth first).
fn shortest_chain(
    cells: &[P2],
    from: usize,
    to: usize,
    clear: &impl Fn(usize, usize) -> bool,
) -> Option<Vec<usize>> {
    let mut parent = vec![usize::MAX; cells.len()];
    parent[from] = from;
    let mut queue = std::collections::VecDeque::from([from]);
    while let Some(c) = queue.pop_front() {
        if c == to {
            let mut chain = vec![to];
            let mut k = to;
            while parent[k] != from {
                k = parent[k];
                chain.push(k);
            }
            chain.reverse();
            return Some(chain);
        }
        for nb in neighbours(c) {
            if parent[nb] == usize::MAX && clear(c, nb) {
                parent[nb] = c;
                queue.push_back(nb);
            }
        }
    }
    None
}

/// The first `len_m` metres of a polyline, ending with the interpolated point.
pub(crate) fn polyline_prefix(path: &[P2], len_m: f64) -> Vec<P2> {
    let mut out = Vec::new();
    let Some(&first) = path.first() else {
        return out;
    };
    out.push(first);
    let mut left = len_m.max(0.0);
    for w in path.windows(2) {
        let l = dist(w[0], w[1]);
        if l >= left {
            if left > 1e-9 {
                out.push(add_scaled(w[0], sub(w[1], w[0]), left / l));
            }
            return out;
        }
        left -= l;
        out.push(w[1]);
    }
    out
}

/// The run's shape, independent of the seed.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Shape {
    /// Number of robots.
    pub robots: usize,
    /// Number of boxes (bands).
    pub boxes: usize,
    /// Logging period, ns.
    pub tick_ns: i64,
    /// Teleoperators' base cruise speed, m/s.
    pub base_speed: f64,
    /// Whether the run is tuned to an exact length (then band 0 gets no search offset).
    pub tuned: bool,
    /// How teleoperators search.
    pub pattern: SearchPattern,
    /// Odometry scale error of this size, if set (else the trials' random one).
    pub drift: Option<f64>,
    /// Boxes each team delivers after its first.
    pub later_boxes: usize,
    /// Whether the pusher that does not find the first box waits in the base.
    pub waiting_mate: bool,
}

impl Scenario {
    /// Draws a scenario from `seed`.
    pub(crate) fn generate(shape: Shape, seed: u64) -> Result<Self, SimError> {
        let bands_n = shape.boxes.max(1);
        let world = World::new(bands_n);
        let mut layout = Rng::stream(seed, stream_id(STREAM_LAYOUT, 0));

        // Boxes first: every band's walk keeps clear of every box.
        let mut box_poses = Vec::with_capacity(bands_n);
        for m in 0..bands_n {
            box_poses.push(place_box(m, &mut layout).ok_or(SimError::Placement { seed, band: m })?);
        }
        // Each band's goals, and the boxes it delivers after its first.
        let mut goals = Vec::with_capacity(bands_n);
        let mut later: Vec<Vec<LaterBox>> = vec![Vec::new(); bands_n];
        let mut first_again = vec![(0, 0.0); bands_n];
        for (m, first) in box_poses.iter().enumerate() {
            let g = sequence_goals(band_centre_y(m), first.y, shape.later_boxes + 1);
            if shape.later_boxes > 0 {
                let mut lrng = Rng::stream(seed, stream_id(STREAM_LATER, m));
                let mut placed = vec![(*first, g[0])];
                for &goal in g.iter().skip(1) {
                    let b = place_later_box(m, &placed, goal, &mut lrng)
                        .ok_or(SimError::Placement { seed, band: m })?;
                    placed.push((b, goal));
                    later[m].push(LaterBox {
                        start: b,
                        goal,
                        finder: if b.y > band_centre_y(m) { 0 } else { 1 },
                        search_len_m: lrng.uniform(6.0, 30.0),
                    });
                }
                let finder = if first.y > band_centre_y(m) { 0 } else { 1 };
                first_again[m] = (finder, lrng.uniform(6.0, 30.0));
            }
            goals.push(g[0]);
        }
        let box_xy: Vec<Vec<P2>> = box_poses
            .iter()
            .zip(&later)
            .map(|(b, l)| {
                std::iter::once((b.x, b.y))
                    .chain(l.iter().map(|l| (l.start.x, l.start.y)))
                    .collect()
            })
            .collect();
        // The boxes a band's walks must keep clear of: its own and its neighbours'
        // (the boxes of farther bands are more than `BOX_CLEARANCE_M` from its grid).
        let near_boxes = |m: usize| -> Vec<P2> {
            let lo = m.saturating_sub(1);
            box_xy
                .get(lo..(m + 2).min(box_xy.len()))
                .unwrap_or_default()
                .concat()
        };

        let mut members: Vec<Vec<usize>> = vec![Vec::new(); bands_n];
        for i in 0..shape.robots {
            let m = if i < 2 * bands_n {
                i / 2
            } else {
                (i - 2 * bands_n) % bands_n
            };
            members[m].push(i);
        }

        let mut bands = Vec::with_capacity(bands_n);
        let mut robots: Vec<Option<RobotPlan>> = vec![None; shape.robots];
        for (m, mem) in members.iter().enumerate() {
            let yc = band_centre_y(m);
            let bp = box_poses[m];
            let (&a, &b) = match (mem.first(), mem.get(1)) {
                (Some(a), Some(b)) => (a, b),
                _ => {
                    return Err(SimError::TeamSize {
                        robots: shape.robots,
                        boxes: shape.boxes,
                    })
                }
            };
            let pushers = if layout.chance(0.5) { [a, b] } else { [b, a] };
            let finder = if bp.y > yc { 0 } else { 1 };
            let band_stream = layout.next_u64();
            let mut brng = Rng::seed_from_u64(band_stream);
            let search_offset_m = if shape.tuned && m == 0 {
                0.0
            } else if shape.tuned {
                brng.uniform(0.0, 6.0)
            } else {
                brng.uniform(4.0, 20.0)
            };
            bands.push(BandPlan {
                box_start: bp,
                goal: goals[m],
                pushers,
                extras: mem.iter().skip(2).copied().collect(),
                finder,
                search_offset_m,
                talk_delay_s: brng.uniform(1.5, 4.0),
                push_speed: brng.uniform(0.22, 0.28),
                stream: brng.next_u64(),
                later: later[m].clone(),
                first_again: first_again[m],
            });

            let cells = band_cells(m);
            let box_xy = near_boxes(m);
            let free: Vec<bool> = cells.iter().map(|&c| clear_of_boxes(c, &box_xy)).collect();
            for (k, &i) in mem.iter().enumerate() {
                let (role, side, spot_x) = match k {
                    0 | 1 => {
                        let slot = if pushers[0] == i { 0 } else { 1 };
                        (
                            Role::Pusher(slot),
                            if slot == 0 { 1.0 } else { -1.0 },
                            PUSHER_SPOT_X,
                        )
                    }
                    _ => (
                        Role::Extra,
                        if k % 2 == 0 { 1.0 } else { -1.0 },
                        EXTRA_SPOT_X,
                    ),
                };
                let spot = (spot_x, yc + side);
                let lane_y = yc + side * LANE_OFFSET_M;
                let mut exit_route = Vec::new();
                if spot_x < PUSHER_SPOT_X {
                    exit_route.push((PUSHER_SPOT_X, spot.1));
                }
                exit_route.extend([(3.4, lane_y), (7.6, lane_y), (8.5, yc + side * 1.3)]);
                let start_cell = cell_index(0, if side > 0.0 { 2 } else { -2 });
                let mut wrng = Rng::stream(seed, stream_id(STREAM_WALK, i));
                // The finder may need the other half (the box blocks much of its own);
                // everyone else keeps to its own half, which keeps the robots apart.
                let stray_cost = if role == Role::Pusher(finder) {
                    0.6
                } else {
                    2.0
                };
                let mut walk_from = |free: &[bool], boxes: &[P2], start: usize| match shape.pattern
                {
                    SearchPattern::Coverage => {
                        random_walk(&cells, free, start, side, stray_cost, yc, boxes, &mut wrng)
                    }
                    pattern => patterned_walk(pattern, &cells, free, start, side, boxes, &mut wrng),
                };
                let walk = walk_from(&free, &box_xy, start_cell);
                // A later search keeps clear of the boxes still to find, not of those
                // delivered, and starts from the cell of the robot's half nearest the
                // destination from which most of the grid is reachable. Searchers may
                // come upon the boxes in any order, so there is a walk for every set
                // of boxes that can remain after a delivery.
                let band_boxes: Vec<P2> = std::iter::once((bp.x, bp.y))
                    .chain(later[m].iter().map(|l| (l.start.x, l.start.y)))
                    .collect();
                let n = band_boxes.len();
                let mut later_walks = Vec::new();
                for remaining in 1u8..(1 << n) - 1 {
                    let delivered: Vec<P2> = (0..n)
                        .filter(|j| remaining & (1 << j) == 0)
                        .map(|j| band_boxes[j])
                        .collect();
                    let boxes: Vec<P2> = box_xy
                        .iter()
                        .copied()
                        .filter(|b| !delivered.contains(b))
                        .collect();
                    let free: Vec<bool> =
                        cells.iter().map(|&c| clear_of_boxes(c, &boxes)).collect();
                    let start = (0..CELL_COLS)
                        .rev()
                        .flat_map(|i| [2, 1, 3, 0].map(|j| cell_index(i, j * side as i32)))
                        .map(|c| (reachable(&cells, &free, c, &boxes), c))
                        .find(|&(n, _)| n >= 10)
                        .map(|(_, c)| c)
                        .ok_or(SimError::Placement { seed, band: m })?;
                    later_walks.push((remaining, walk_from(&free, &boxes, start)));
                }
                let mut trng = Rng::stream(seed, stream_id(STREAM_TELEOP, i));
                let v_search = shape.base_speed * trng.uniform(0.92, 1.08);
                robots[i] = Some(RobotPlan {
                    id: format!("r{}", i + 1),
                    band: m,
                    role,
                    start: Pose2::new(spot.0, spot.1, 0.0),
                    lane_y,
                    dock_point: (spot.0 + DOCK_AHEAD_M, spot.1),
                    creep_goal: spot,
                    exit_route,
                    walk,
                    later_walks,
                    waits: shape.waiting_mate && role == Role::Pusher(1 - finder),
                    v_search,
                    v_approach: v_search * trng.uniform(0.85, 0.95),
                    omega_max: trng.uniform(0.7, 0.9),
                    dock_factor: trng.uniform(0.96, 1.04),
                    v_creep: trng.uniform(0.03, 0.05),
                    odo: match shape.drift {
                        None => OdoParams::random(&mut trng),
                        Some(d) => OdoParams::drifting(d, &mut trng),
                    },
                });
            }
        }
        let robots: Vec<RobotPlan> = robots.into_iter().flatten().collect();
        if robots.len() != shape.robots {
            return Err(SimError::TeamSize {
                robots: shape.robots,
                boxes: shape.boxes,
            });
        }
        Ok(Self {
            seed,
            world,
            timing: Timing::new(shape.tick_ns),
            bands,
            robots,
            v_dock_nominal: layout.uniform(0.30, 0.40),
        })
    }
}

/// A box pose in band `m` that no robot can see before its search says so.
fn place_box(m: usize, rng: &mut Rng) -> Option<Pose2> {
    let yc = band_centre_y(m);
    let cells = band_cells(m);
    for _ in 0..500 {
        let x = rng.uniform(9.6, 13.2);
        let y = yc + rng.sign() * rng.uniform(1.2, 4.0);
        let yaw = rng.uniform(-0.4, 0.4);
        let b = [(x, y)];
        let mut ok = true;
        for side in [1.0, -1.0] {
            let lane = yc + side * LANE_OFFSET_M;
            let route = [
                (3.4, lane),
                (7.6, lane),
                (8.5, yc + side * 1.3),
                (CELL_X0, yc + side * 2.0 * CELL_PITCH_M),
            ];
            ok &= route.windows(2).all(|w| leg_clear_of_boxes(w[0], w[1], &b));
        }
        if !ok {
            continue;
        }
        let free: Vec<bool> = cells.iter().map(|&c| clear_of_boxes(c, &b)).collect();
        let enough = [2, -2]
            .into_iter()
            .all(|j| reachable(&cells, &free, cell_index(0, j), &b) >= 10);
        if enough {
            return Some(Pose2::new(x, y, yaw));
        }
    }
    None
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests may unwrap")]
mod tests {
    use super::*;

    fn shape() -> Shape {
        Shape {
            robots: 2,
            boxes: 1,
            tick_ns: 500_000_000,
            base_speed: 0.36,
            tuned: false,
            pattern: SearchPattern::Coverage,
            drift: None,
            later_boxes: 0,
            waiting_mate: false,
        }
    }

    #[test]
    fn walks_keep_clear_of_the_box() {
        for seed in 0..20 {
            let s = Scenario::generate(shape(), seed).unwrap();
            let b = s.bands[0].box_start;
            for r in &s.robots {
                assert!(r.walk.len() > 50);
                for w in r.walk.windows(2) {
                    assert!(point_segment_distance((b.x, b.y), w[0], w[1]) >= BOX_CLEARANCE_M);
                }
            }
        }
    }

    #[test]
    fn one_turns_left_one_right() {
        let s = Scenario::generate(shape(), 3).unwrap();
        let sides: Vec<f64> = s.robots.iter().map(|r| r.start.y - 6.0).collect();
        assert_eq!(sides.len(), 2);
        assert_eq!(sides[0], -sides[1]);
        let b = &s.bands[0];
        assert_eq!(s.robots[b.pushers[0]].start.y, 7.0);
    }

    #[test]
    fn prefix_lengths() {
        let p = [(0.0, 0.0), (1.0, 0.0), (1.0, 2.0)];
        assert_eq!(polyline_prefix(&p, 0.0), vec![(0.0, 0.0)]);
        assert_eq!(polyline_prefix(&p, 0.5), vec![(0.0, 0.0), (0.5, 0.0)]);
        assert_eq!(
            polyline_prefix(&p, 2.0),
            vec![(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)]
        );
        assert_eq!(polyline_prefix(&p, 10.0), p.to_vec());
    }

    #[test]
    fn larger_team_layout() {
        let s = Scenario::generate(
            Shape {
                robots: 20,
                boxes: 10,
                ..shape()
            },
            1,
        )
        .unwrap();
        assert_eq!(s.bands.len(), 10);
        assert_eq!(s.robots.len(), 20);
        for (m, b) in s.bands.iter().enumerate() {
            for &p in &b.pushers {
                assert_eq!(s.robots[p].band, m);
            }
        }
    }
}
