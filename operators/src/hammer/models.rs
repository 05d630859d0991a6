//! The five HAMMER inverse–forward model pairs, their preconditions and coherence.
//!
//! Every hypothesis is an inverse model (state and target to motor command) paired
//! with the same forward model (differential-drive kinematics over one tick). The
//! models are independent: none inhibits another, each has only its own
//! preconditions. Coherence is binary: the forward model's prediction of the next pose
//! is compared with the observed next pose.
//!
//! | hypothesis | precondition | target | command |
//! |---|---|---|---|
//! | Idle | none | none | stop |
//! | Search | no object to approach or push is remembered, none to approach known (delivered ones aside), the robot has not been told of one (a teammate's sighting `tell_delay_s` old), and the task is not done unless the robot is searching again | unexplored space ahead: centroid of unexplored cells of the search area in a forward cone (nearest unexplored cell when the cone holds none) | follow a clamped cubic spline at search speed |
//! | Approach | an object of an approach kind, not delivered, is remembered or known (seen within `approach_memory_s`; failing that, seen by a teammate then), farther than `approach_stop_m`; the baseline does not take the robot farther from its target | for boxes the push position behind the box (opposite the destination), else the object | spline at approach speed, arriving facing the object |
//! | Push | a pushable object is remembered within `push_max_distance_m`, in front within `push_max_bearing_rad` | the destination area | spline at push speed |
//! | Dock | no pushable object within push distance, and the task is done or the robot's search is over (with `dock_after_delivery`); the baseline brings it closer to the base by `dock_progress` of its displacement | the base centre; within `dock_radius_m` of the base area (of its centre without a task map) the model stops: docked | spline at dock speed |
//!
//! "The task is done" is the robot's own long-term knowledge: it has had a pushable
//! object in view inside the destination area, or within `drift_margin_per_m` times its
//! path length of it (its estimate of the object drifts with its odometry). Such an
//! object is *delivered*: no longer a target of Approach, and no reason not to search.
//! "Its search is over" is the robot having been in the search area and now being
//! outside it and the destination: a searcher who never pushed, going home. Without a
//! task map neither holds, Search is always allowed, and Dock targets the robot's first
//! pose.
//!
//! A delivery does not tell whether another box is to be found: a team may deliver
//! several in turn. What tells a robot going home from one searching again is where
//! it goes. A robot going home comes ever closer to the base area. One that, since it
//! last saw a delivered object, has gone `search_again_m` farther from the base area
//! than the closest it came, or has driven `home_window_path_m` within
//! `home_window_s` without coming closer by `dock_progress` of that path, is
//! *searching again*, and only then is Search allowed after a delivery.
//!
//! The spline an inverse model follows leaves along the robot's heading, so far from
//! its target every model predicts "straight on" and is coherent with any steady
//! drive. What tells them apart there is where the drive leads: Dock is coherent only
//! when the baseline's displacement brings the robot closer to the base by at least
//! `dock_progress` of its length (a robot docking moves home; one crossing the search
//! area does not), and Approach only when the displacement does not take it farther
//! from its target (a robot driving past a box to go home is not approaching it).
//! Likewise a teammate's sighting first made `tell_delay_s` ago has reached the robot:
//! it is told, and no longer searches.
//!
//! Coherence (all thresholds are [`HammerParams`] fields; `dt` is the baseline, at least
//! `min_baseline_s`, and σ the robot's measured pose noise):
//! - a prediction that the robot stays put is coherent when the observed displacement
//!   is below `max(idle_max_speed · dt, noise_sigmas · σ)` and the heading change below
//!   `max(idle_max_turn · dt, noise_sigmas · σ_θ)`;
//! - a prediction of a turn on the spot is coherent when the robot barely moves and turns
//!   the same way by at least half the predicted angle;
//! - a prediction of travel is coherent when the robot moves at least
//!   `max(move_min_speed · dt, noise_sigmas · σ)`, the observed displacement points within `direction_tol_rad`
//!   of the predicted one, and the observed heading is within `heading_tol_rad` of the
//!   predicted heading. Speed magnitude is not compared: teleoperators drive at
//!   varying speeds, and the models are about where the robot goes.

use jointplan_schemas::{Command, EntityId, Hypothesis, ObjectKind, Pose2, TaskMap};

use crate::memory::Seen;
use serde::{Deserialize, Serialize};

pub use super::grid::ExploredGrid;
use super::grid::{distance, sector_bounds, within_cone, CONE_MARGIN};
use super::spline::{follow, Steering};
use crate::odometry::{integrate, wrap_angle};

/// Parameters of the HAMMER models. Defaults are reconstructed choices, documented
/// per field; each is settable from configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct HammerParams {
    /// Below this speed (m/s) a robot counts as still.
    pub idle_max_speed: f64,
    /// Below this turn rate (rad/s) a robot counts as not turning.
    pub idle_max_turn: f64,
    /// Above this speed (m/s) a robot counts as travelling.
    pub move_min_speed: f64,
    /// Largest angle between observed and predicted displacement, rad.
    pub direction_tol_rad: f64,
    /// Largest difference between observed and predicted heading, rad.
    pub heading_tol_rad: f64,
    /// Spline lookahead for steering, m.
    pub lookahead_m: f64,
    /// Rotational speed limit of the robots, rad/s.
    pub omega_max: f64,
    /// Cruise speeds of Search, Approach, Push and Dock, m/s.
    pub cruise_speed: [f64; 4],
    /// Object kinds Approach may target.
    pub approach_kinds: Vec<ObjectKind>,
    /// Object kinds Push may push.
    pub push_kinds: Vec<ObjectKind>,
    /// Approach stops (is not coherent) closer than this to its object, m.
    pub approach_stop_m: f64,
    /// Distance of the push position behind a box, m.
    pub approach_offset_m: f64,
    /// Push needs the object within this distance, m.
    pub push_max_distance_m: f64,
    /// Push needs the object within this bearing of the heading, rad.
    pub push_max_bearing_rad: f64,
    /// Dock stops within this distance of the base area (odometry drifts), m.
    pub dock_radius_m: f64,
    /// Cell size of the exploration grid, m.
    pub grid_cell_m: f64,
    /// Half field of view that explores cells, rad.
    pub explore_fov_rad: f64,
    /// Range within which cells count as explored, m.
    pub explore_range_m: f64,
    /// Half angle of the forward cone where Search looks for unexplored space, rad.
    pub search_cone_rad: f64,
    /// How far ahead Search looks for unexplored space, m.
    pub search_horizon_m: f64,
    /// Search only before the robot has seen a pushable object in the destination
    /// area, and Dock only after that or once it has left the search area it searched
    /// (needs a task map).
    pub dock_after_delivery: bool,
    /// Dock needs each baseline's displacement to bring the robot closer to the base by
    /// at least this fraction of its length.
    pub dock_progress: f64,
    /// After a delivery, a robot that has gone this much farther from the base than it
    /// has been since it last saw a delivered object is searching again, m.
    pub search_again_m: f64,
    /// ... or that has driven at least `home_window_path_m` within `home_window_s`
    /// without coming closer to the base by `dock_progress` of that path, s.
    pub home_window_s: f64,
    /// See `home_window_s`, m.
    pub home_window_path_m: f64,
    /// Coherence compares a tick's prediction with the first pose at least this long
    /// after it, s: one tick at the trials' 2 Hz, several at higher rates.
    pub min_baseline_s: f64,
    /// A judgement reaches at most this far back from the tick that makes it, s: a
    /// tick whose comparison pose comes later than this (its robot silent that long)
    /// is not judged, and the revision of a drive home covers its last this many
    /// seconds. Later stages forget what lies further back (see
    /// [`HammerParams::reach_ns`]); reconstructed: 300 s, longer than a drive home.
    pub reach_s: f64,
    /// Displacements and turns below this many standard deviations of the robot's
    /// measured pose noise count as standing still.
    pub noise_sigmas: f64,
    /// Odometry drift allowed per metre driven, m/m: a robot's estimates of where the
    /// destination and the base are may be off by this times its path length.
    pub drift_margin_per_m: f64,
    /// How long a robot keeps knowing where a task object (of a kind both approached
    /// and pushed) is after it last saw it, s: while it drives round a box to its push position, the box is out
    /// of view longer than short memory lasts. Until the task is done.
    pub approach_memory_s: f64,
    /// Push is coherent only if the pushed object, in view at both ends of the
    /// baseline, moved at least this fraction of the robot's displacement with it.
    pub push_follow: f64,
    /// Robots whose first poses lie within this distance set out together and are a
    /// team, m: what one sees of an approach kind, the others may be told and approach.
    pub team_radius_m: f64,
    /// A robot has been told where a box a teammate saw is once the teammate's first
    /// sighting is this old: then it no longer searches, s.
    pub tell_delay_s: f64,
}

impl Default for HammerParams {
    fn default() -> Self {
        Self {
            idle_max_speed: 0.06,
            idle_max_turn: 0.25,
            move_min_speed: 0.04,
            direction_tol_rad: 0.75,
            heading_tol_rad: 0.7,
            lookahead_m: 0.6,
            omega_max: 1.0,
            cruise_speed: [0.4, 0.35, 0.25, 0.4],
            approach_kinds: vec![ObjectKind::Box],
            push_kinds: vec![ObjectKind::Box],
            approach_stop_m: 0.45,
            approach_offset_m: 0.7,
            push_max_distance_m: 1.2,
            push_max_bearing_rad: 0.9,
            dock_radius_m: 1.0,
            grid_cell_m: 0.5,
            explore_fov_rad: 0.8,
            explore_range_m: 2.0,
            search_cone_rad: 1.05,
            search_horizon_m: 8.0,
            dock_after_delivery: true,
            dock_progress: 0.5,
            search_again_m: 1.0,
            home_window_s: 10.0,
            home_window_path_m: 2.0,
            min_baseline_s: 0.45,
            reach_s: 300.0,
            noise_sigmas: 3.0,
            drift_margin_per_m: 0.02,
            approach_memory_s: 30.0,
            push_follow: 0.5,
            team_radius_m: 3.0,
            tell_delay_s: 5.0,
        }
    }
}

/// What an inverse model sees: the robot's pose, what it remembers, the task map and
/// where it has been.
#[derive(Clone, Copy, Debug)]
pub struct State<'a> {
    /// Current pose.
    pub pose: Pose2,
    /// Remembered objects (short memory).
    pub percepts: &'a [Seen],
    /// Objects of approach kinds the robot saw within `approach_memory_s` (its own
    /// longer knowledge of where the box is); empty once the task is done.
    pub known: &'a [Seen],
    /// Objects of approach kinds its teammates (robots that set out within
    /// `team_radius_m` of it) saw within `approach_memory_s`, outside
    /// the destination: where a mate may be told to go. Approach may target them;
    /// Search's precondition does not look at them (a robot not yet told searches on).
    pub told: &'a [Seen],
    /// A priori task knowledge, if any.
    pub task: Option<&'a TaskMap>,
    /// Where the robot has been.
    pub explored: &'a ExploredGrid,
    /// The robot's first pose: the base when the task map gives none.
    pub home: Pose2,
    /// Whether the robot has seen a pushable object inside the destination area.
    pub delivered: bool,
    /// Whether the robot has been inside the search area and is now outside it and
    /// the destination: its search is over.
    pub returned: bool,
    /// Whether, since it last saw a delivered object, the robot has gone
    /// `search_again_m` farther from the base than it had come: searching again
    /// rather than going home.
    pub searching_again: bool,
    /// Whether a teammate first saw a task object in `told` at least `tell_delay_s`
    /// ago: the robot has been told where it is, and no longer searches.
    pub has_been_told: bool,
    /// How far off the robot's estimates of fixed places may be after the path it has
    /// driven (odometry drift), m.
    pub drift_margin_m: f64,
}

/// The measured noise of a displacement between two ticks of one robot.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Noise {
    /// Standard deviation of each coordinate of the displacement, m.
    pub position_m: f64,
    /// Standard deviation of the heading change, rad.
    pub heading_rad: f64,
}

fn nearest<'a>(state: &State<'a>, kinds: &[ObjectKind]) -> Option<&'a Seen> {
    closest(state, state.percepts, kinds)
}

/// Whether `p` lies in the destination, within the robot's drift margin: delivered.
fn delivered(state: &State<'_>, p: &Seen) -> bool {
    state
        .task
        .is_some_and(|t| t.destination.distance(p.x, p.y) <= state.drift_margin_m)
}

/// The nearest object of `kinds` not delivered, in short memory or in the robot's
/// longer knowledge.
fn nearest_known<'a>(state: &State<'a>, kinds: &[ObjectKind]) -> Option<&'a Seen> {
    let known = closest_undelivered(state, state.known, kinds);
    match (closest_undelivered(state, state.percepts, kinds), known) {
        (Some(a), Some(b)) => {
            let d = |p: &Seen| (p.x - state.pose.x).hypot(p.y - state.pose.y);
            Some(if d(b) < d(a) { b } else { a })
        }
        (a, b) => a.or(b),
    }
}

/// The closest object of `kinds` among `among` that is not delivered.
fn closest_undelivered<'a>(
    state: &State<'a>,
    among: &'a [Seen],
    kinds: &[ObjectKind],
) -> Option<&'a Seen> {
    let d = |p: &Seen| (p.x - state.pose.x).hypot(p.y - state.pose.y);
    among
        .iter()
        .filter(|p| kinds.contains(&p.kind) && !delivered(state, p))
        .min_by(|a, b| d(a).total_cmp(&d(b)))
}

fn closest<'a>(state: &State<'a>, among: &'a [Seen], kinds: &[ObjectKind]) -> Option<&'a Seen> {
    among
        .iter()
        .filter(|p| kinds.contains(&p.kind))
        .min_by(|a, b| {
            let da = (a.x - state.pose.x).hypot(a.y - state.pose.y);
            let db = (b.x - state.pose.x).hypot(b.y - state.pose.y);
            da.total_cmp(&db)
        })
}

fn heading_to(from: Pose2, to: (f64, f64)) -> f64 {
    (to.1 - from.y).atan2(to.0 - from.x)
}

impl HammerParams {
    /// [`HammerParams::reach_s`] in ns: every judgement of a tick at `t` is of a tick
    /// at or after `t - reach_ns()`.
    pub fn reach_ns(&self) -> i64 {
        (self.reach_s.max(0.0) * 1e9).min(i64::MAX as f64) as i64
    }

    fn steering(&self) -> Steering {
        Steering {
            lookahead_m: self.lookahead_m,
            omega_max: self.omega_max,
        }
    }

    fn drive_to(&self, state: &State<'_>, target: (f64, f64), arrive: f64, v: f64) -> Command {
        follow(state.pose, target, arrive, v, self.steering())
    }

    /// Whether objects of `kind` are the task's objects: approached and pushed (boxes).
    /// Only these are known beyond short memory and shared with teammates: they stay
    /// where they were seen until pushed, unlike robots, and a robot goes to find them,
    /// unlike landmarks.
    pub fn is_task_object(&self, kind: ObjectKind) -> bool {
        self.approach_kinds.contains(&kind) && self.push_kinds.contains(&kind)
    }

    /// The pushable object in push position, if any.
    pub fn object_to_push<'a>(&self, state: &State<'a>) -> Option<&'a Seen> {
        nearest(state, &self.push_kinds).filter(|p| {
            let d = (p.x - state.pose.x).hypot(p.y - state.pose.y);
            let bearing = wrap_angle(heading_to(state.pose, (p.x, p.y)) - state.pose.theta);
            d <= self.push_max_distance_m && bearing.abs() <= self.push_max_bearing_rad
        })
    }

    fn search_target(&self, state: &State<'_>) -> Option<(f64, f64)> {
        let g = state.explored;
        let pose = state.pose;
        let (x0, y0, x1, y1) = match state.task {
            Some(t) => (
                t.search.x_min,
                t.search.y_min,
                t.search.x_max,
                t.search.y_max,
            ),
            None => (
                pose.x - self.search_horizon_m,
                pose.y - self.search_horizon_m,
                pose.x + self.search_horizon_m,
                pose.y + self.search_horizon_m,
            ),
        };
        let (c0, c1) = (g.cell_of(x0, y0), g.cell_of(x1, y1));
        // Every cell the scan counts lies in the cone ahead within the horizon: scan
        // the search area's part of the cone's bounding box, so the cost does not grow
        // with the area. One cell wider on each side, so rounding at the box's edge
        // loses nothing.
        let (bx0, by0, bx1, by1) = sector_bounds(
            (pose.x, pose.y),
            pose.theta,
            self.search_cone_rad,
            self.search_horizon_m,
        );
        let (h0, h1) = (g.cell_of(bx0, by0), g.cell_of(bx1, by1));
        let (h0, h1) = ((h0.0 - 1, h0.1 - 1), (h1.0 + 1, h1.1 + 1));
        let near = (
            (c0.0.max(h0.0), c0.1.max(h0.1)),
            (c1.0.min(h1.0), c1.1.min(h1.1)),
        );
        let (sx, sy, n) = self.scan_cells(state, near.0, near.1);
        if n > 0 {
            Some((sx / f64::from(n), sy / f64::from(n)))
        } else if state.task.is_some() {
            // Only the task's search area falls back to the closest unexplored cell.
            g.closest_unexplored((pose.x, pose.y), c0, c1)
        } else {
            None
        }
    }

    /// The search cells from `c0` to `c1` (inclusive): the sum and number of the
    /// unexplored cell centres in the ring and cone ahead.
    fn scan_cells(&self, state: &State<'_>, c0: (i32, i32), c1: (i32, i32)) -> (f64, f64, u32) {
        let g = state.explored;
        let cell = g.cell_m;
        let pose = state.pose;
        let (mut sx, mut sy, mut n) = (0.0, 0.0, 0u32);
        let horizon = self.search_horizon_m;
        // Squared bounds a little wider than the exact ones: cells outside them
        // fail the exact test too, so they skip `hypot`.
        let (near2, far2) = (
            (cell * (1.0 - 1e-9)).powi(2),
            (horizon * (1.0 + 1e-9)).powi(2),
        );
        let heading = (pose.theta.cos(), pose.theta.sin());
        let cone = self.search_cone_rad;
        let narrow_cone =
            (0.0..=std::f64::consts::PI).contains(&cone) && cone.cos() - CONE_MARGIN > 0.0;
        for i in c0.0..=c1.0 {
            for j in c0.1..=c1.1 {
                let (cx, cy) = g.centre((i, j));
                let (ex, ey) = (cx - pose.x, cy - pose.y);
                let d2 = ex * ex + ey * ey;
                // A cell behind the robot is outside a cone narrower than a half
                // plane: `within_cone` finds its cosine below the cone's.
                let behind = narrow_cone && ex * heading.0 + ey * heading.1 <= 0.0;
                // The geometry first, the look-up of the explored set last: most
                // cells fail the geometry, which is cheaper.
                if d2 > far2 || d2 < near2 || behind {
                    continue;
                }
                let d = distance(ex, ey, d2, &[horizon, cell]);
                if d <= horizon
                    && d > cell
                    && within_cone(ex, ey, d, pose.theta, heading, self.search_cone_rad)
                    && !g.contains_cell((i, j))
                {
                    sx += cx;
                    sy += cy;
                    n += 1;
                }
            }
        }
        (sx, sy, n)
    }

    /// Approach's target and the heading to arrive with: for a box (with a task map)
    /// the push position behind it, opposite the destination, and the box itself once
    /// close to that; else the object. `None` when nothing not delivered is remembered,
    /// known or told, or the object is closer than `approach_stop_m`.
    pub fn approach_target(&self, state: &State<'_>) -> Option<((f64, f64), f64)> {
        let obj = nearest_known(state, &self.approach_kinds)
            .or_else(|| closest_undelivered(state, state.told, &self.approach_kinds))?;
        let d = (obj.x - state.pose.x).hypot(obj.y - state.pose.y);
        if d < self.approach_stop_m {
            return None;
        }
        Some(match (obj.kind, state.task) {
            (ObjectKind::Box, Some(task)) => {
                let dest = task.destination.centre();
                let push_dir = (dest.1 - obj.y).atan2(dest.0 - obj.x);
                let (s, c) = push_dir.sin_cos();
                let behind = (
                    obj.x - c * self.approach_offset_m,
                    obj.y - s * self.approach_offset_m,
                );
                // Close to the push position, head for the box itself.
                let to_behind = (behind.0 - state.pose.x).hypot(behind.1 - state.pose.y);
                if to_behind < 0.5 * self.approach_offset_m {
                    ((obj.x, obj.y), push_dir)
                } else {
                    (behind, push_dir)
                }
            }
            _ => ((obj.x, obj.y), heading_to(state.pose, (obj.x, obj.y))),
        })
    }

    /// The inverse model of a hypothesis: its command, or `None` when its preconditions
    /// do not hold (then it is not coherent).
    pub fn inverse(&self, h: Hypothesis, state: &State<'_>) -> Option<Command> {
        let [v_search, v_approach, v_push, v_dock] = self.cruise_speed;
        match h {
            Hypothesis::Idle => Some(Command::default()),
            Hypothesis::Search => {
                let done = state.delivered && !state.searching_again;
                if (self.dock_after_delivery && state.task.is_some() && done)
                    || state.has_been_told
                    || nearest_known(state, &self.approach_kinds).is_some()
                    || nearest(state, &self.push_kinds).is_some()
                {
                    return None;
                }
                let target = self.search_target(state)?;
                let arrive = heading_to(state.pose, target);
                Some(self.drive_to(state, target, arrive, v_search))
            }
            Hypothesis::Approach => {
                let (target, arrive) = self.approach_target(state)?;
                Some(self.drive_to(state, target, arrive, v_approach))
            }
            Hypothesis::Push => {
                let obj = self.object_to_push(state)?;
                let target = match state.task {
                    Some(t) => t.destination.centre(),
                    None => return None,
                };
                let arrive = heading_to(Pose2::new(obj.x, obj.y, 0.0), target);
                Some(self.drive_to(state, target, arrive, v_push))
            }
            Hypothesis::Dock => {
                let done = state.delivered || state.returned || !state.told.is_empty();
                if self.object_to_push(state).is_some()
                    || (self.dock_after_delivery && state.task.is_some() && !done)
                {
                    return None;
                }
                if self.docked(state) {
                    return Some(Command::default());
                }
                let base = match state.task {
                    Some(t) => t.base.centre(),
                    None => (state.home.x, state.home.y),
                };
                let arrive = heading_to(state.pose, base);
                Some(self.drive_to(state, base, arrive, v_dock))
            }
        }
    }

    /// Whether the robot is home: within `dock_radius_m` of the base area (plus its drift
    /// margin), or of its first pose without a task map. There Dock stops.
    pub fn docked(&self, state: &State<'_>) -> bool {
        match state.task {
            Some(t) => {
                t.base.distance(state.pose.x, state.pose.y)
                    <= self.dock_radius_m + state.drift_margin_m
            }
            None => state.pose.distance(&state.home) <= self.dock_radius_m,
        }
    }

    /// How far `pose` is from the base: from the base area with a task map, else from
    /// the robot's first pose `home`.
    pub fn base_distance(task: Option<&TaskMap>, home: Pose2, pose: Pose2) -> f64 {
        match task {
            Some(t) => t.base.distance(pose.x, pose.y),
            None => pose.distance(&home),
        }
    }

    /// Whether a displacement of `moved_m` that took the robot from `from_m` to `to_m`
    /// from the base brought it home by at least `dock_progress` of its length.
    pub fn made_progress_home(&self, from_m: f64, to_m: f64, moved_m: f64) -> bool {
        from_m - to_m >= self.dock_progress * moved_m
    }

    /// Whether a robot's percepts show a pushable object delivered to the destination,
    /// allowing the robot's estimate to be `margin_m` off (odometry drift).
    pub fn sees_delivery(&self, percepts: &[Seen], task: Option<&TaskMap>, margin_m: f64) -> bool {
        let Some(task) = task else { return false };
        percepts.iter().any(|p| {
            p.in_view
                && self.push_kinds.contains(&p.kind)
                && task.destination.distance(p.x, p.y) <= margin_m
        })
    }

    /// Whether the object Push would push at the start of a baseline (`pushed`: id and
    /// position, when in view) moved with the robot: at least `push_follow` times the
    /// robot's displacement. `None` when nothing tells: no such object, or it is out of
    /// view at the end. Push needs it to have moved, Approach (driving up to it) not.
    pub fn box_followed(
        &self,
        from: Pose2,
        pushed: Option<&(EntityId, f64, f64)>,
        to: Pose2,
        percepts: &[Seen],
    ) -> Option<bool> {
        let (id, x0, y0) = pushed?;
        let now = percepts.iter().find(|p| p.in_view && &p.object == id)?;
        let moved = (now.x - x0).hypot(now.y - y0);
        Some(moved >= self.push_follow * (to.x - from.x).hypot(to.y - from.y))
    }

    /// The largest displacement over `dt_s` that counts as standing still, m.
    pub fn still_m(&self, dt_s: f64, noise: Noise) -> f64 {
        (self.idle_max_speed * dt_s).max(self.noise_sigmas * noise.position_m)
    }

    /// Binary coherence of a command's forward prediction with the pose observed
    /// `dt_s` later. Displacements within `noise_sigmas` standard deviations of the
    /// measured `noise` are not told apart from standing still (a 2-D displacement of
    /// pure noise exceeds 3 σ one time in 90).
    pub fn coherent(&self, now: Pose2, cmd: Command, next: Pose2, dt_s: f64, noise: Noise) -> bool {
        if dt_s <= 0.0 {
            return false;
        }
        let predicted = integrate(now, cmd, dt_s);
        let obs_d = (next.x - now.x, next.y - now.y);
        let obs_dist = obs_d.0.hypot(obs_d.1);
        let obs_turn = wrap_angle(next.theta - now.theta);
        let pred_d = (predicted.x - now.x, predicted.y - now.y);
        let pred_dist = pred_d.0.hypot(pred_d.1);
        let still_m = self.still_m(dt_s, noise);
        let move_m = (self.move_min_speed * dt_s).max(self.noise_sigmas * noise.position_m);
        let turn_rad = (self.idle_max_turn * dt_s).max(self.noise_sigmas * noise.heading_rad);
        let still = obs_dist < still_m;
        if pred_dist < 1e-6 {
            let pred_turn = cmd.omega * dt_s;
            if pred_turn.abs() < turn_rad {
                return still && obs_turn.abs() < turn_rad;
            }
            return still && obs_turn * pred_turn > 0.0 && obs_turn.abs() >= 0.5 * pred_turn.abs();
        }
        if obs_dist < move_m {
            return false;
        }
        let angle = wrap_angle(obs_d.1.atan2(obs_d.0) - pred_d.1.atan2(pred_d.0));
        let heading = wrap_angle(next.theta - predicted.theta);
        angle.abs() <= self.direction_tol_rad && heading.abs() <= self.heading_tol_rad
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use jointplan_schemas::Area;

    pub(in crate::hammer) fn area(name: &str, x0: f64, y0: f64, x1: f64, y1: f64) -> Area {
        Area {
            name: name.into(),
            x_min: x0,
            y_min: y0,
            x_max: x1,
            y_max: y1,
        }
    }

    fn task() -> TaskMap {
        TaskMap {
            base: area("base", 0.0, 0.0, 2.0, 2.0),
            search: area("search", 10.0, 0.0, 20.0, 10.0),
            destination: area("destination", 10.0, 12.0, 14.0, 14.0),
            bounds: area("bounds", 0.0, 0.0, 20.0, 14.0),
        }
    }

    fn percept(kind: ObjectKind, x: f64, y: f64) -> Seen {
        Seen {
            object: EntityId::of("box1"),
            kind,
            x,
            y,
            last_seen_ns: 0,
            in_view: true,
        }
    }

    /// A robot at `pose` with nothing in memory, the task map `task` and the explored
    /// cells `grid`, before any delivery.
    fn searching<'a>(pose: Pose2, task: &'a TaskMap, grid: &'a ExploredGrid) -> State<'a> {
        State {
            pose,
            percepts: &[],
            known: &[],
            told: &[],
            task: Some(task),
            explored: grid,
            home: Pose2::new(1.0, 1.0, 0.0),
            delivered: false,
            returned: false,
            searching_again: false,
            has_been_told: false,
            drift_margin_m: 0.0,
        }
    }

    fn step(pose: Pose2, v: f64, omega: f64) -> Pose2 {
        integrate(pose, Command { v, omega }, 0.5)
    }

    #[test]
    fn idle_is_coherent_only_when_still() {
        let p = HammerParams::default();
        let now = Pose2::new(1.0, 1.0, 0.0);
        let cmd = Command::default();
        assert!(p.coherent(now, cmd, now, 0.5, Noise::default()));
        assert!(!p.coherent(now, cmd, step(now, 0.3, 0.0), 0.5, Noise::default()));
    }

    #[test]
    fn search_heads_into_unexplored_space_and_not_back() {
        let p = HammerParams::default();
        let t = task();
        let grid = ExploredGrid::new(p.grid_cell_m);
        let home = Pose2::new(1.0, 1.0, 0.0);
        // In the corridor, facing the search area.
        let now = Pose2::new(6.0, 5.0, 0.0);
        let s = State {
            home,
            ..searching(now, &t, &grid)
        };
        let cmd = p.inverse(Hypothesis::Search, &s).unwrap();
        assert!(p.coherent(now, cmd, step(now, 0.4, 0.0), 0.5, Noise::default()));
        // Driving back towards the base is not searching.
        let back = Pose2::new(6.0, 5.0, std::f64::consts::PI);
        let s = State { pose: back, ..s };
        let cmd = p.inverse(Hypothesis::Search, &s).unwrap();
        assert!(!p.coherent(back, cmd, step(back, 0.4, 0.0), 0.5, Noise::default()));
        // ... but it is docking, once the box was delivered.
        assert!(p.inverse(Hypothesis::Dock, &s).is_none());
        let s = State {
            delivered: true,
            ..s
        };
        assert!(p.inverse(Hypothesis::Search, &s).is_none());
        let cmd = p.inverse(Hypothesis::Dock, &s).unwrap();
        assert!(p.coherent(back, cmd, step(back, 0.4, -0.1), 0.5, Noise::default()));
    }

    #[test]
    fn the_search_scan_of_the_cone_box_counts_what_the_whole_square_counts() {
        let mut rng = jointplan_schemas::rng::SplitMix64::new(4);
        let t = task();
        for checked in 0..3_000 {
            let p = HammerParams {
                search_cone_rad: match checked % 4 {
                    0 => 1.05,
                    1 => rng.next_f64() * 3.5,
                    2 => std::f64::consts::FRAC_PI_2,
                    _ => rng.next_f64() * 0.3,
                },
                search_horizon_m: 1.0 + rng.next_f64() * 8.0,
                ..HammerParams::default()
            };
            let mut grid = ExploredGrid::new(p.grid_cell_m);
            let now = Pose2::new(
                rng.next_f64() * 24.0 - 2.0,
                rng.next_f64() * 14.0 - 2.0,
                // Headings on the axes (the box's corner cases) as well as anywhere.
                if checked % 3 == 0 {
                    f64::from((checked / 3 % 4) as u8) * std::f64::consts::FRAC_PI_2
                } else {
                    rng.next_f64() * 14.0 - 7.0
                },
            );
            for _ in 0..(checked % 5) {
                let seen = Pose2::new(
                    now.x + rng.next_f64() * 6.0 - 3.0,
                    now.y + rng.next_f64() * 6.0 - 3.0,
                    rng.next_f64() * 7.0,
                );
                grid.observe(seen, 1.0, 3.0);
            }
            let s = searching(now, &t, &grid);
            let h = p.search_horizon_m;
            let (c0, c1) = (
                grid.cell_of(now.x - h - 1.0, now.y - h - 1.0),
                grid.cell_of(now.x + h + 1.0, now.y + h + 1.0),
            );
            let whole = p.scan_cells(&s, c0, c1);
            let (x0, y0, x1, y1) = sector_bounds((now.x, now.y), now.theta, p.search_cone_rad, h);
            let (b0, b1) = (grid.cell_of(x0, y0), grid.cell_of(x1, y1));
            let boxed = p.scan_cells(&s, (b0.0 - 1, b0.1 - 1), (b1.0 + 1, b1.1 + 1));
            assert_eq!(boxed, whole, "{now:?}, cone {}", p.search_cone_rad);
        }
    }

    /// Failure mode: with boxes delivered one after another, the second search read as
    /// Dock. A delivery no longer ends searching for good: a robot that goes on
    /// searching (it is `searching_again`) may Search, and a delivered box is no target.
    #[test]
    fn a_delivery_does_not_end_the_search_for_the_next_box() {
        let p = HammerParams::default();
        let t = task();
        let grid = ExploredGrid::new(p.grid_cell_m);
        let now = Pose2::new(8.0, 5.0, 0.0);
        // The delivered box, still in short memory, inside the destination.
        let delivered = [percept(ObjectKind::Box, 12.0, 13.0)];
        let s = State {
            pose: now,
            percepts: &[],
            known: &delivered,
            told: &delivered,
            task: Some(&t),
            explored: &grid,
            home: Pose2::default(),
            delivered: true,
            returned: false,
            searching_again: false,
            has_been_told: false,
            drift_margin_m: 0.0,
        };
        assert!(p.inverse(Hypothesis::Search, &s).is_none(), "going home");
        assert!(p.inverse(Hypothesis::Approach, &s).is_none(), "no target");
        let s = State {
            searching_again: true,
            ..s
        };
        let cmd = p.inverse(Hypothesis::Search, &s).unwrap();
        assert!(p.coherent(now, cmd, step(now, 0.4, 0.0), 0.5, Noise::default()));
        // A box not delivered is approached, whatever was delivered before.
        let next = [percept(ObjectKind::Box, 12.0, 5.0)];
        let s = State { known: &next, ..s };
        assert!(p.inverse(Hypothesis::Approach, &s).is_some());
        assert!(p.inverse(Hypothesis::Search, &s).is_none());
    }

    /// Dock's progress test: a displacement must bring the robot home by
    /// `dock_progress` of its length; crossing the search area does not.
    #[test]
    fn docking_moves_home() {
        let p = HammerParams::default();
        let t = task();
        let at =
            |x, y| HammerParams::base_distance(Some(&t), Pose2::default(), Pose2::new(x, y, 0.0));
        // Level with the base (y 0..2): straight towards it, and at 45°, is home.
        assert!(p.made_progress_home(at(8.0, 1.0), at(7.6, 1.0), 0.4));
        assert!(p.made_progress_home(at(8.0, 1.0), at(7.7, 1.3), 0.3 * 2f64.sqrt()));
        // Across, or away: not.
        assert!(!p.made_progress_home(at(8.0, 1.0), at(8.0, 1.4), 0.4));
        assert!(!p.made_progress_home(at(8.0, 1.0), at(8.4, 1.0), 0.4));
    }

    #[test]
    fn search_needs_no_remembered_box() {
        let p = HammerParams::default();
        let t = task();
        let grid = ExploredGrid::new(p.grid_cell_m);
        let boxes = [percept(ObjectKind::Box, 15.0, 5.0)];
        let s = State {
            pose: Pose2::new(12.0, 5.0, 0.0),
            percepts: &boxes,
            known: &[],
            told: &[],
            task: Some(&t),
            explored: &grid,
            home: Pose2::default(),
            delivered: false,
            returned: false,
            searching_again: false,
            has_been_told: false,
            drift_margin_m: 0.0,
        };
        assert!(p.inverse(Hypothesis::Search, &s).is_none());
        // Approach heads for the box (behind it, opposite the destination).
        let cmd = p.inverse(Hypothesis::Approach, &s).unwrap();
        assert!(cmd.v > 0.0);
        // Push needs the box close.
        assert!(p.inverse(Hypothesis::Push, &s).is_none());
    }

    #[test]
    fn push_moves_towards_the_destination_with_the_box_in_front() {
        let p = HammerParams::default();
        let t = task();
        let grid = ExploredGrid::new(p.grid_cell_m);
        // Box 0.6 m north of the robot, destination further north.
        let now = Pose2::new(12.0, 8.0, std::f64::consts::FRAC_PI_2);
        let boxes = [percept(ObjectKind::Box, 12.0, 8.6)];
        let s = State {
            pose: now,
            percepts: &boxes,
            known: &[],
            told: &[],
            task: Some(&t),
            explored: &grid,
            home: now,
            delivered: false,
            returned: false,
            searching_again: false,
            has_been_told: false,
            drift_margin_m: 0.0,
        };
        let cmd = p.inverse(Hypothesis::Push, &s).unwrap();
        assert!(p.coherent(now, cmd, step(now, 0.25, 0.0), 0.5, Noise::default()));
        assert!(
            !p.coherent(now, cmd, now, 0.5, Noise::default()),
            "standing still is not pushing"
        );
        // Close to a box, Dock's precondition fails; Approach still drives up to it
        // (whether the box moves tells the two apart), and stops at contact.
        assert!(p.inverse(Hypothesis::Dock, &s).is_none());
        assert!(p.inverse(Hypothesis::Approach, &s).is_some());
        let touching = [percept(ObjectKind::Box, 12.0, 8.4)];
        let s = State {
            percepts: &touching,
            ..s
        };
        assert!(p.inverse(Hypothesis::Approach, &s).is_none());
    }

    /// Failure mode: with odometry drift a robot's estimate of the delivered box fell
    /// outside the destination, and its drive home never became Dock. The estimate may
    /// be off by `drift_margin_per_m` times the path driven.
    #[test]
    fn a_delivery_seen_through_drift_still_counts() {
        let p = HammerParams::default();
        let t = task();
        // Destination x 10..14, y 12..14: the box estimate lies 0.8 m south of it.
        let boxes = [percept(ObjectKind::Box, 12.0, 11.2)];
        assert!(!p.sees_delivery(&boxes, Some(&t), 0.0));
        // After 60 m of driving, 2 % drift allows 1.2 m.
        assert!(p.sees_delivery(&boxes, Some(&t), p.drift_margin_per_m * 60.0));
        // A box in the middle of the search area is not delivered, whatever the path.
        let elsewhere = [percept(ObjectKind::Box, 15.0, 5.0)];
        assert!(!p.sees_delivery(&elsewhere, Some(&t), p.drift_margin_per_m * 60.0));
    }

    /// A searcher whose search is over may dock without having delivered anything.
    #[test]
    fn dock_needs_delivery_or_a_finished_search() {
        let p = HammerParams::default();
        let t = task();
        let grid = ExploredGrid::new(p.grid_cell_m);
        let s = State {
            pose: Pose2::new(6.0, 5.0, std::f64::consts::PI),
            percepts: &[],
            known: &[],
            told: &[],
            task: Some(&t),
            explored: &grid,
            home: Pose2::default(),
            delivered: false,
            returned: false,
            searching_again: false,
            has_been_told: false,
            drift_margin_m: 0.0,
        };
        assert!(p.inverse(Hypothesis::Dock, &s).is_none());
        let s = State {
            returned: true,
            ..s
        };
        assert!(p.inverse(Hypothesis::Dock, &s).is_some());
    }
}
