//! The teleoperated team stepped through time: behaviour state machines, the
//! waypoint controller, joint pushing, and the box's motion.
//!
//! Time advances in substeps of about 50 ms; teleoperators decide about every
//! 100 ms and at every tick; a [`Frame`] is logged at the start of every tick,
//! after that tick's decisions, so the logged command is the one in force for
//! the following interval and the logged phase is the ground-truth action.
//!
//! Each robot's [`Phase`] is the ground truth of what its teleoperator does:
//! Search (drive the search route), Approach (drive to a push slot behind the box,
//! on the side away from the destination), Idle (wait at the slot for the mate),
//! Push (both pushers together), Dock (drive back to the base) and Docked (the
//! slow final creep inside the base, still the Dock action). The box moves only
//! in substeps where both of its pushers are in Push and at least two robots touch
//! its rear face; every such substep is recorded in [`Engine::box_moves`].

use super::robot::Body;
use super::scenario::{polyline_prefix, stream_id, RobotPlan, Role, Scenario, STREAM_BODY};
use super::world::{add_scaled, dist, dot, sub, unit, wrap_angle, World, P2};
use super::world::{BASE_WALL_X, SEARCH_WALL_X};
use crate::rng::Rng;
use jointplan_schemas::{Command, Hypothesis, Pose2};
use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};

/// Distance from the box centre back to a push slot, along the push direction, m.
pub(crate) const SLOT_BEHIND_M: f64 = 0.55;
/// Lateral offset of each push slot from the push axis, m.
pub(crate) const SLOT_LATERAL_M: f64 = 0.25;
/// Half the box's side, m.
pub(crate) const BOX_HALF_M: f64 = 0.3;
/// Camera (fiducial) range, m.
pub(crate) const CAMERA_RANGE_M: f64 = 2.0;
/// Camera half field of view, rad.
pub(crate) const CAMERA_HALF_FOV: f64 = FRAC_PI_4;
/// The first robot at the box waits at least this long before pushing starts, s.
const IDLE_MIN_S: f64 = 1.5;
/// Heading gain of the waypoint controller, 1/s.
const K_HEADING: f64 = 1.8;
/// Teleoperators steer clear of robots closer than this in front of them, m.
const AVOID_RANGE_M: f64 = 1.8;
/// ... within this bearing of the heading, rad.
const AVOID_BEARING: f64 = 1.4;
/// Teleoperators keep at least this between robot centres when passing, m.
const AVOID_CLEARANCE_M: f64 = 0.75;
/// A robot waits while a moving robot of higher priority is closer than this in front, m.
const YIELD_RANGE_M: f64 = 1.2;
/// How long a teleoperator remembers where a box it saw is, s.
const TELEOP_MEMORY_S: f64 = 60.0;
/// Stream kind of teleoperator hand jitter.
const STREAM_JITTER: u64 = 7;

/// The knobs that the exact-length fit turns.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Knobs {
    /// How far each finder walks its search route before heading for the box, m
    /// (plus its band's offset).
    pub search_len_m: f64,
    /// Docking cruise speed, m/s (times each robot's factor).
    pub v_dock: f64,
}

/// A robot's behaviour state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Phase {
    /// Driving the search route.
    Search,
    /// Driving to the push slot.
    Approach,
    /// Waiting at the push slot.
    Idle,
    /// Pushing the box with the mate.
    Push,
    /// Driving back to the base.
    Dock,
    /// Creeping to the final spot inside the base, then still.
    Docked,
}

impl Phase {
    /// The ground-truth action of this state.
    pub(crate) fn action(self) -> Hypothesis {
        match self {
            Phase::Search => Hypothesis::Search,
            Phase::Approach => Hypothesis::Approach,
            Phase::Idle => Hypothesis::Idle,
            Phase::Push => Hypothesis::Push,
            Phase::Dock | Phase::Docked => Hypothesis::Dock,
        }
    }
}

/// One robot at one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct RobotFrame {
    /// True pose.
    pub pose: Pose2,
    /// Odometry pose.
    pub odom: Pose2,
    /// Command in force.
    pub cmd: Command,
    /// Behaviour state after this tick's decisions.
    pub phase: Phase,
    /// The box (its index, band by band in delivery order) this robot is pushing,
    /// while in Push.
    pub joint: Option<usize>,
}

/// The world at one tick.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Frame {
    /// One per robot, by robot index.
    pub robots: Vec<RobotFrame>,
    /// One pose per box, by band.
    pub boxes: Vec<Pose2>,
}

/// One substep in which a box moved.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct BoxMove {
    /// Global substep index.
    pub substep: u64,
    /// The box's band.
    pub band: usize,
    /// Robots touching the box's rear face.
    pub contacts: usize,
    /// The box's pushers that were in Push.
    pub pushing: usize,
}

/// Controller output.
struct Steer {
    v: f64,
    omega: f64,
    arrived: bool,
}

#[derive(Clone, Debug)]
struct Agent {
    body: Body,
    phase: Phase,
    route: Vec<P2>,
    wp: usize,
    /// Waypoints before this index are passed closely (corridor, doorways).
    tight: usize,
    goal_heading: Option<f64>,
    at_position: bool,
    /// Waiting in the base for the mate to find the box.
    waiting: bool,
    jitter: Rng,
}

impl Agent {
    fn set_route(&mut self, route: Vec<P2>, tight: usize, goal_heading: Option<f64>) {
        self.route = route;
        self.wp = 0;
        self.tight = tight;
        self.goal_heading = goal_heading;
        self.at_position = false;
    }

    /// Hand jitter of a teleoperator holding the joystick still.
    fn still(&mut self, v_sd: f64, omega_sd: f64) -> Steer {
        Steer {
            v: self.jitter.gaussian(0.0, v_sd),
            omega: self.jitter.gaussian(0.0, omega_sd),
            arrived: true,
        }
    }

    /// Follows the route: cruise through waypoints, arrive at the last one.
    ///
    /// `ahead` is the distance and bearing of the nearest robot in front. If the
    /// wanted heading would pass it closer than [`AVOID_CLEARANCE_M`], the
    /// teleoperator steers along the nearer tangent of that clearance circle instead
    /// (to the right when head-on) and slows down; near the route's end, where
    /// robots meet on purpose (adjacent push slots), nobody swerves.
    fn follow(&mut self, v_nom: f64, omega_max: f64, tol: f64, ahead: Option<(f64, f64)>) -> Steer {
        let pos = self.body.xy();
        while self.wp + 1 < self.route.len() {
            let r = if self.wp < self.tight { 0.35 } else { 0.5 };
            if dist(pos, self.route[self.wp]) < r {
                self.wp += 1;
            } else {
                break;
            }
        }
        let Some(&target) = self.route.get(self.wp) else {
            return Steer {
                v: 0.0,
                omega: 0.0,
                arrived: true,
            };
        };
        let theta = self.body.pose.theta;
        let to = sub(target, pos);
        let e = wrap_angle(to.1.atan2(to.0) - theta);
        let last = self.wp + 1 >= self.route.len();
        let d_target = to.0.hypot(to.1);
        let (e, slow) = match ahead {
            Some((d, bearing)) if !last || d_target > 0.8 => {
                let half = (AVOID_CLEARANCE_M / d.max(1e-6)).min(1.0).asin();
                let off = wrap_angle(e - bearing);
                let urgency = ((AVOID_RANGE_M - d) / (AVOID_RANGE_M - 0.5)).clamp(0.0, 1.0);
                if off.abs() < half {
                    let side = if off > 0.0 { 1.0 } else { -1.0 };
                    (wrap_angle(bearing + side * half), 1.0 - 0.4 * urgency)
                } else {
                    (e, 1.0)
                }
            }
            _ => (e, 1.0),
        };
        if !last {
            let v = if e.abs() < FRAC_PI_2 {
                v_nom * e.cos().sqrt() * slow
            } else {
                0.0
            };
            return Steer {
                v,
                omega: (K_HEADING * e).clamp(-omega_max, omega_max),
                arrived: false,
            };
        }
        let d = d_target;
        if !self.at_position && d < tol {
            self.at_position = true;
        }
        if !self.at_position {
            let v = if e.abs() > 0.7 {
                0.0
            } else {
                v_nom.min(0.6 * d + 0.03) * e.cos() * slow
            };
            return Steer {
                v,
                omega: (K_HEADING * e).clamp(-omega_max, omega_max),
                arrived: false,
            };
        }
        match self.goal_heading {
            None => Steer {
                v: 0.0,
                omega: 0.0,
                arrived: true,
            },
            Some(h) => {
                let eh = wrap_angle(h - theta);
                if eh.abs() < 0.06 {
                    Steer {
                        v: 0.0,
                        omega: 0.0,
                        arrived: true,
                    }
                } else {
                    let w = (1.5 * eh).clamp(-0.5, 0.5);
                    Steer {
                        v: 0.0,
                        omega: if w.abs() < 0.08 { 0.08 * w.signum() } else { w },
                        arrived: false,
                    }
                }
            }
        }
    }
}

#[derive(Clone, Debug)]
struct BoxState {
    pose: Pose2,
    /// Heading of the push frame (the pushers' common heading), rad.
    push_heading: f64,
}

#[derive(Clone, Debug)]
struct PushState {
    t_start: f64,
    disturbance: f64,
    correction_until: f64,
    correction_flip: f64,
    correction_rate: f64,
    next_forced: f64,
}

#[derive(Clone, Debug)]
struct BandState {
    /// Which of the band's boxes is being dealt with: 0 for the first.
    stage: usize,
    /// The band's boxes (indices in `boxes`) in the order they are dealt with: the
    /// plan's order, except that a box seen early is taken next.
    order: Vec<usize>,
    /// When a box of the band not yet dealt with was last seen by one of its robots,
    /// and by whom, by position in `order` (unused with one box per band).
    seen: Vec<Option<(f64, usize)>>,
    found_at: Option<f64>,
    notified: bool,
    slots: [Pose2; 2],
    arrived: [Option<f64>; 2],
    push: Option<PushState>,
    done: bool,
    push_done_tick: Option<usize>,
    rng: Rng,
}

/// Whether a camera at `pose` sees the point `target` (range, field of view, walls).
pub(crate) fn camera_sees(world: &World, pose: &Pose2, target: P2) -> bool {
    let d = sub(target, (pose.x, pose.y));
    let r = d.0.hypot(d.1);
    if !(1e-9..=CAMERA_RANGE_M).contains(&r) {
        return false;
    }
    let bearing = wrap_angle(d.1.atan2(d.0) - pose.theta);
    bearing.abs() <= CAMERA_HALF_FOV && world.line_of_sight((pose.x, pose.y), target)
}

/// The push slots behind a box at `b` for pushing towards `goal`: `[left, right]`.
fn push_slots(b: P2, goal: P2) -> [Pose2; 2] {
    let to = sub(goal, b);
    let heading = to.1.atan2(to.0);
    let u = unit(heading);
    let n = (-u.1, u.0);
    let back = add_scaled(b, u, -SLOT_BEHIND_M);
    let l = add_scaled(back, n, SLOT_LATERAL_M);
    let r = add_scaled(back, n, -SLOT_LATERAL_M);
    [Pose2::new(l.0, l.1, heading), Pose2::new(r.0, r.1, heading)]
}

/// A route from `pos` to `slot` that goes round the box at `b`.
fn approach_route(pos: P2, b: P2, slot: &Pose2, plan: &RobotPlan) -> Vec<P2> {
    let u = unit(slot.theta);
    let n = (-u.1, u.0);
    let mut route = Vec::new();
    let mut from = pos;
    if pos.0 < SEARCH_WALL_X + 0.6 {
        from = (SEARCH_WALL_X + 0.8, plan.lane_y);
        route.push(from);
    }
    let rel = sub(from, b);
    let a = dot(rel, u);
    let s = if dot(rel, n) >= 0.0 { 1.0 } else { -1.0 };
    if a > 0.3 {
        route.push(add_scaled(add_scaled(b, u, 0.9), n, 1.2 * s));
    }
    if a > -1.0 {
        route.push(add_scaled(add_scaled(b, u, -1.0), n, 1.2 * s));
    }
    route.push(add_scaled((slot.x, slot.y), u, -1.0));
    route.push((slot.x, slot.y));
    route
}

/// A route from `pos` back through the corridor to the robot's dock point.
fn dock_route(pos: P2, plan: &RobotPlan) -> Vec<P2> {
    let mut route = Vec::new();
    if pos.0 > SEARCH_WALL_X + 0.5 {
        route.push((SEARCH_WALL_X + 1.0, plan.lane_y));
        route.push((SEARCH_WALL_X - 0.2, plan.lane_y));
    }
    if pos.0 > BASE_WALL_X - 0.2 {
        route.push((BASE_WALL_X - 0.2, plan.lane_y));
    }
    route.push(plan.dock_point);
    route
}

/// The whole simulated team.
#[derive(Clone, Debug)]
pub(crate) struct Engine<'s> {
    scen: &'s Scenario,
    knobs: Knobs,
    substep: u64,
    last_decision_s: Option<f64>,
    agents: Vec<Agent>,
    /// Every box, band by band in delivery order.
    boxes: Vec<BoxState>,
    /// Index in `boxes` of each band's first box.
    first_box: Vec<usize>,
    bands: Vec<BandState>,
    /// Robot indices of each band.
    band_members: Vec<Vec<usize>>,
    /// One frame per logged tick.
    pub frames: Vec<Frame>,
    /// Every substep in which a box moved.
    pub box_moves: Vec<BoxMove>,
    /// The tick at which each robot reached its dock point.
    pub docked_tick: Vec<Option<usize>>,
}

impl<'s> Engine<'s> {
    /// The team at t = 0: everyone in the base, in Search.
    pub(crate) fn new(scen: &'s Scenario, knobs: Knobs) -> Self {
        let agents = scen
            .robots
            .iter()
            .enumerate()
            .map(|(i, plan)| {
                let body = Body::new(
                    plan.start,
                    plan.odo,
                    Rng::stream(scen.seed, stream_id(STREAM_BODY, i)),
                );
                let mut route = plan.exit_route.clone();
                let band = &scen.bands[plan.band];
                let finder = matches!(plan.role, Role::Pusher(k) if k == band.finder);
                if plan.waits {
                    route.clear();
                } else if finder {
                    let len = knobs.search_len_m + band.search_offset_m;
                    route.extend(polyline_prefix(&plan.walk, len));
                    route.push((band.box_start.x, band.box_start.y));
                } else {
                    route.extend(plan.walk.iter().copied());
                }
                Agent {
                    body,
                    phase: if plan.waits {
                        Phase::Idle
                    } else {
                        Phase::Search
                    },
                    tight: plan.exit_route.len(),
                    route,
                    wp: 0,
                    goal_heading: None,
                    at_position: false,
                    waiting: plan.waits,
                    jitter: Rng::stream(scen.seed, stream_id(STREAM_JITTER, i)),
                }
            })
            .collect();
        let mut boxes = Vec::new();
        let mut first_box = Vec::with_capacity(scen.bands.len());
        for b in &scen.bands {
            first_box.push(boxes.len());
            for pose in std::iter::once(b.box_start).chain(b.later.iter().map(|l| l.start)) {
                boxes.push(BoxState {
                    pose,
                    push_heading: 0.0,
                });
            }
        }
        let bands = scen
            .bands
            .iter()
            .zip(&first_box)
            .map(|(b, &first)| BandState {
                stage: 0,
                order: (first..first + 1 + b.later.len()).collect(),
                seen: vec![None; 1 + b.later.len()],
                found_at: None,
                notified: false,
                slots: [Pose2::default(); 2],
                arrived: [None; 2],
                push: None,
                done: false,
                push_done_tick: None,
                rng: Rng::seed_from_u64(b.stream),
            })
            .collect();
        let mut band_members = vec![Vec::new(); scen.bands.len()];
        for (i, r) in scen.robots.iter().enumerate() {
            if let Some(b) = band_members.get_mut(r.band) {
                b.push(i);
            }
        }
        Self {
            scen,
            knobs,
            substep: 0,
            last_decision_s: None,
            agents,
            boxes,
            first_box,
            bands,
            band_members,
            frames: Vec::new(),
            box_moves: Vec::new(),
            docked_tick: vec![None; scen.robots.len()],
        }
    }

    /// Changes the knobs from now on.
    pub(crate) fn set_knobs(&mut self, knobs: Knobs) {
        self.knobs = knobs;
    }

    /// Ticks logged so far.
    pub(crate) fn ticks(&self) -> usize {
        self.frames.len()
    }

    /// The tick at which the last box reached the destination, once all have.
    pub(crate) fn push_done_tick(&self) -> Option<usize> {
        self.bands
            .iter()
            .map(|b| b.push_done_tick)
            .collect::<Option<Vec<_>>>()
            .and_then(|v| v.into_iter().max())
    }

    /// The tick at which the last robot reached its dock point, once all have.
    pub(crate) fn docked_all_tick(&self) -> Option<usize> {
        self.docked_tick
            .iter()
            .copied()
            .collect::<Option<Vec<_>>>()
            .and_then(|v| v.into_iter().max())
    }

    /// Runs whole ticks until `done` holds or `cap` ticks are logged; true if `done`.
    pub(crate) fn run_until(&mut self, cap: usize, done: impl Fn(&Self) -> bool) -> bool {
        loop {
            if done(self) {
                return true;
            }
            if self.frames.len() >= cap {
                return false;
            }
            self.step_tick();
        }
    }

    fn time_s(&self) -> f64 {
        self.substep as f64 * self.scen.timing.dt_s
    }

    /// Logs one tick and integrates through it.
    pub(crate) fn step_tick(&mut self) {
        let timing = self.scen.timing;
        for sub in 0..timing.substeps {
            let at_tick = sub == 0;
            if at_tick || self.substep.is_multiple_of(u64::from(timing.decide_every)) {
                self.decide(at_tick);
            }
            if at_tick {
                self.log_frame();
            }
            self.integrate(timing.dt_s);
            self.substep += 1;
        }
    }

    fn decide(&mut self, at_tick: bool) {
        let t = self.time_s();
        // Commands are rate-limited over the time since the last decision.
        let dt_cmd = match self.last_decision_s {
            Some(t0) => (t - t0).max(self.scen.timing.dt_s),
            None => f64::from(self.scen.timing.decide_every) * self.scen.timing.dt_s,
        };
        self.last_decision_s = Some(t);
        if at_tick {
            for i in 0..self.agents.len() {
                let m = self.scen.robots[i].band;
                self.look_for_later_boxes(m, i, t);
                if self.agents[i].phase != Phase::Search {
                    continue;
                }
                let b = self.boxes[self.target(m).0].pose;
                if camera_sees(&self.scen.world, &self.agents[i].body.pose, (b.x, b.y)) {
                    self.on_sighting(m, i, t);
                }
            }
        }
        for m in 0..self.bands.len() {
            self.update_band(m, t);
        }
        for i in 0..self.agents.len() {
            self.command_agent(i, t, dt_cmd);
        }
        for m in 0..self.bands.len() {
            self.maybe_start_push(m, t);
            if self.bands[m].push.is_some() {
                self.command_push(m, t, dt_cmd);
            }
        }
    }

    /// The robots of band `m` and of the bands either side, band by band: the only
    /// robots that can come near band `m`'s robots or its box (bands are 12 m tall).
    fn neighbourhood(&self, m: usize) -> impl Iterator<Item = usize> + '_ {
        let lo = m.saturating_sub(1);
        let hi = (m + 2).min(self.band_members.len());
        self.band_members
            .get(lo..hi)
            .unwrap_or_default()
            .iter()
            .flatten()
            .copied()
    }

    /// Whether robot `i` must wait: a moving robot of higher priority (lower index)
    /// is close in front of it. Priorities are a total order, so nobody waits in a cycle.
    fn must_yield(&self, i: usize) -> bool {
        let me = self.agents[i].body.pose;
        let m = self.scen.robots[i].band;
        self.neighbourhood(m).any(|j| {
            if j >= i {
                return false;
            }
            let other = &self.agents[j].body;
            let p = other.pose;
            let moving =
                other.cmd.v.abs() > 0.05 && other.cmd.v.abs() + other.cmd.omega.abs() > 0.1;
            moving
                && me.distance(&p) < YIELD_RANGE_M
                && wrap_angle((p.y - me.y).atan2(p.x - me.x) - me.theta).abs() < AVOID_BEARING
        })
    }

    /// Distance and bearing of the nearest robot in front of robot `i`, if close.
    fn nearest_ahead(&self, i: usize) -> Option<(f64, f64)> {
        let me = self.agents[i].body.pose;
        let m = self.scen.robots[i].band;
        let mut best: Option<(f64, f64)> = None;
        for j in self.neighbourhood(m) {
            if j == i {
                continue;
            }
            let p = self.agents[j].body.pose;
            let d = me.distance(&p);
            if d >= AVOID_RANGE_M || best.is_some_and(|(bd, _)| bd <= d) {
                continue;
            }
            let bearing = wrap_angle((p.y - me.y).atan2(p.x - me.x) - me.theta);
            if bearing.abs() < AVOID_BEARING {
                best = Some((d, bearing));
            }
        }
        best
    }

    /// The box band `m` works on now (its index in `boxes`) and where it goes.
    fn target(&self, m: usize) -> (usize, P2) {
        let plan = &self.scen.bands[m];
        let stage = self.bands[m].stage;
        let goal = match stage.checked_sub(1) {
            None => plan.goal,
            Some(k) => plan.later.get(k).map_or(plan.goal, |l| l.goal),
        };
        let k = self.bands[m].order.get(stage).copied();
        (k.unwrap_or(self.first_box[m] + stage), goal)
    }

    /// With several boxes per band: notes which of the band's boxes still to come robot
    /// `i` sees, and a searcher that sees one takes it as the box it searches for (a
    /// teleoperator goes for the box in view).
    fn look_for_later_boxes(&mut self, m: usize, i: usize, t: f64) {
        let band = &self.bands[m];
        if band.order.len() <= 1 || band.done {
            return;
        }
        let pose = self.agents[i].body.pose;
        let searching = self.agents[i].phase == Phase::Search;
        for j in band.stage + 1..band.order.len() {
            let b = self.boxes[self.bands[m].order[j]].pose;
            if !camera_sees(&self.scen.world, &pose, (b.x, b.y)) {
                continue;
            }
            let band = &mut self.bands[m];
            band.seen[j] = Some((t, i));
            if searching && band.found_at.is_none() {
                let stage = band.stage;
                band.order.swap(stage, j);
                band.seen.swap(stage, j);
                return;
            }
        }
    }

    fn on_sighting(&mut self, m: usize, i: usize, t: f64) {
        if self.bands[m].found_at.is_none() {
            let (k, goal) = self.target(m);
            let b = self.boxes[k].pose;
            self.bands[m].found_at = Some(t);
            self.bands[m].slots = push_slots((b.x, b.y), goal);
        }
        if let Role::Pusher(k) = self.scen.robots[i].role {
            self.start_approach(i, k);
        }
    }

    fn start_approach(&mut self, i: usize, k: usize) {
        let plan = &self.scen.robots[i];
        let slot = self.bands[plan.band].slots[k];
        let b = self.boxes[self.target(plan.band).0].pose;
        let agent = &mut self.agents[i];
        // A robot that waited in the base first drives out through the corridor.
        let (mut route, from) = match (agent.waiting, plan.exit_route.last()) {
            (true, Some(&last)) => (plan.exit_route.clone(), last),
            _ => (Vec::new(), agent.body.xy()),
        };
        let tight = route.len();
        route.extend(approach_route(from, (b.x, b.y), &slot, plan));
        agent.set_route(route, tight, Some(slot.theta));
        agent.phase = Phase::Approach;
        agent.waiting = false;
    }

    /// Sends pusher `i` out on the search for its band's next box, `stage` (1 for the
    /// second box), after peeling off to its side (`peel` as in [`Self::start_dock`]).
    /// Searchers may have come upon the boxes in another order than the scenario's:
    /// the search is for the box the band works on now, on the walk made for the boxes
    /// that remain.
    fn start_search(&mut self, i: usize, stage: usize, peel: f64) {
        let plan = &self.scen.robots[i];
        let m = plan.band;
        let first = self.first_box[m];
        let band = &self.bands[m];
        let remaining = band.order.get(stage..).unwrap_or_default();
        let mask = remaining
            .iter()
            .fold(0u8, |mask, &k| mask | 1 << (k - first));
        let (Some(&next), Some((_, walk))) = (
            remaining.first(),
            plan.later_walks.iter().find(|(set, _)| *set == mask),
        ) else {
            return self.start_dock(i, Some(peel));
        };
        let (finder, search_len_m) = self.scen.bands[m].searched_again(next - first);
        let b = self.boxes[next].pose;
        let agent = &mut self.agents[i];
        let mut route = vec![agent.body.pose.transform_point(-0.5, peel)];
        if matches!(plan.role, Role::Pusher(k) if k == finder) {
            route.extend(polyline_prefix(walk, search_len_m));
            route.push((b.x, b.y));
        } else {
            route.extend(walk.iter().copied());
        }
        agent.set_route(route, 0, None);
        agent.phase = Phase::Search;
    }

    /// Sends robot `i` home. A pusher first peels off to its own side (`peel`: +1
    /// left, -1 right, turning in place away from its mate), then heads for the corridor.
    fn start_dock(&mut self, i: usize, peel: Option<f64>) {
        let plan = &self.scen.robots[i];
        let agent = &mut self.agents[i];
        let pose = agent.body.pose;
        let mut route = Vec::new();
        if let Some(s) = peel {
            route.push(pose.transform_point(-0.5, s * 1.0));
        }
        route.extend(dock_route(agent.body.xy(), plan));
        let tight = route.len().saturating_sub(1);
        agent.set_route(route, tight, None);
        agent.phase = Phase::Dock;
    }

    fn update_band(&mut self, m: usize, t: f64) {
        let scen = self.scen;
        let plan = &scen.bands[m];
        if let Some(t0) = self.bands[m].found_at {
            if !self.bands[m].notified && t >= t0 + plan.talk_delay_s {
                self.bands[m].notified = true;
                for (k, &p) in plan.pushers.iter().enumerate() {
                    if self.agents[p].phase == Phase::Search || self.agents[p].waiting {
                        self.start_approach(p, k);
                    }
                }
                for &e in &plan.extras {
                    if self.agents[e].phase == Phase::Search {
                        self.start_dock(e, None);
                    }
                }
            }
        }
        if self.bands[m].push.is_some() {
            let b = self.boxes[self.target(m).0].pose;
            let dest = &self.scen.world.task.destination;
            if b.x >= dest.x_min + 0.8 && dest.contains(b.x, b.y) {
                self.end_push(m, t);
            }
        }
    }

    /// Starts the push once both pushers wait at their slots; checked after the
    /// robots' own decisions, so a robot arriving second goes straight to Push.
    fn maybe_start_push(&mut self, m: usize, t: f64) {
        let band = &self.bands[m];
        if band.push.is_some() || band.done {
            return;
        }
        if let [Some(a0), Some(a1)] = band.arrived {
            if t >= a0.max(a1).max(a0.min(a1) + IDLE_MIN_S) {
                self.start_push(m, t);
            }
        }
    }

    fn start_push(&mut self, m: usize, t: f64) {
        let plan = &self.scen.bands[m];
        for &p in &plan.pushers {
            self.agents[p].phase = Phase::Push;
        }
        let k = self.target(m).0;
        self.boxes[k].push_heading = self.bands[m].slots[0].theta;
        let first_check = self.bands[m].rng.uniform(5.0, 9.0);
        self.bands[m].push = Some(PushState {
            t_start: t,
            disturbance: 0.0,
            correction_until: 0.0,
            correction_flip: 0.0,
            correction_rate: 0.0,
            next_forced: t + first_check,
        });
    }

    /// The box is in: the pushers go home, or search for the band's next box; one a
    /// robot of the band saw within [`TELEOP_MEMORY_S`] is approached at once.
    fn end_push(&mut self, m: usize, t: f64) {
        let tick = self.frames.len();
        let later = self.scen.bands[m].later.len();
        let band = &mut self.bands[m];
        band.push = None;
        let [left, right] = self.scen.bands[m].pushers;
        if band.stage < later {
            band.stage += 1;
            band.found_at = None;
            band.notified = false;
            band.arrived = [None; 2];
            let stage = band.stage;
            let recent = (stage..band.order.len())
                .filter_map(|j| band.seen[j].map(|(at, by)| (at, by, j)))
                .filter(|&(at, _, _)| t - at <= TELEOP_MEMORY_S)
                .max_by(|a, b| a.0.total_cmp(&b.0));
            if let Some((_, _, j)) = recent {
                band.order.swap(stage, j);
                band.seen.swap(stage, j);
            }
            self.start_search(left, stage, 1.0);
            self.start_search(right, stage, -1.0);
            if let Some((_, by, _)) = recent {
                self.on_sighting(m, by, t);
            }
            return;
        }
        band.done = true;
        band.push_done_tick = Some(tick);
        self.start_dock(left, Some(1.0));
        self.start_dock(right, Some(-1.0));
    }

    fn command_agent(&mut self, i: usize, t: f64, dt_cmd: f64) {
        let plan = &self.scen.robots[i];
        let tick = self.frames.len();
        let v_dock = self.knobs.v_dock * plan.dock_factor;
        let ahead = self.nearest_ahead(i);
        let wait = matches!(
            self.agents[i].phase,
            Phase::Search | Phase::Approach | Phase::Dock
        ) && self.must_yield(i);
        let agent = &mut self.agents[i];
        if wait {
            agent.body.set_command(Command::default(), dt_cmd);
            return;
        }
        let steer = match agent.phase {
            Phase::Search => agent.follow(plan.v_search, plan.omega_max, 0.3, ahead),
            Phase::Approach => {
                let s = agent.follow(plan.v_approach, plan.omega_max, 0.08, ahead);
                if s.arrived {
                    agent.phase = Phase::Idle;
                    if let Role::Pusher(k) = plan.role {
                        self.bands[plan.band].arrived[k] = Some(t);
                    }
                    agent.still(0.003, 0.008)
                } else {
                    s
                }
            }
            Phase::Idle => agent.still(0.003, 0.008),
            Phase::Push => return,
            Phase::Dock => {
                let s = agent.follow(v_dock, plan.omega_max, 0.25, ahead);
                if s.arrived {
                    agent.phase = Phase::Docked;
                    agent.set_route(vec![plan.creep_goal], 0, None);
                    self.docked_tick[i] = Some(tick);
                }
                s
            }
            Phase::Docked => {
                let s = agent.follow(plan.v_creep, 0.4, 0.05, None);
                if s.arrived {
                    agent.still(0.002, 0.005)
                } else {
                    s
                }
            }
        };
        agent.body.set_command(
            Command {
                v: steer.v,
                omega: steer.omega,
            },
            dt_cmd,
        );
    }

    /// The joint push: one team command, shared out so the pair moves rigidly.
    fn command_push(&mut self, m: usize, t: f64, dt_cmd: f64) {
        let plan = &self.scen.bands[m];
        let (k, goal) = self.target(m);
        let bx = self.boxes[k].clone();
        let band = &mut self.bands[m];
        let Some(st) = band.push.as_mut() else {
            return;
        };
        let to = sub(goal, (bx.pose.x, bx.pose.y));
        let err = wrap_angle(to.1.atan2(to.0) - bx.push_heading);
        let (v_team, w_team) = if t < st.correction_until {
            let w = if t < st.correction_flip {
                st.correction_rate
            } else if st.correction_flip > 0.0 {
                -st.correction_rate
            } else {
                st.correction_rate
            };
            (0.1, w)
        } else if err.abs() > 0.25 || t >= st.next_forced {
            let dur = band.rng.uniform(1.0, 2.0);
            if err.abs() > 0.25 {
                // Realign towards the destination.
                st.correction_rate = (err / dur).clamp(-0.35, 0.35);
                st.correction_flip = 0.0;
            } else {
                // A brief check turn, out and back.
                st.correction_rate = band.rng.sign() * band.rng.uniform(0.1, 0.18);
                st.correction_flip = t + 0.5 * dur;
            }
            st.correction_until = t + dur;
            st.next_forced = t + dur + band.rng.uniform(10.0, 16.0);
            (0.1, st.correction_rate)
        } else {
            let v = plan.push_speed.min(0.08 + 0.12 * (t - st.t_start));
            (v, 0.35 * err + st.disturbance)
        };
        st.disturbance = (0.96 * st.disturbance + band.rng.gaussian(0.0, 0.006)).clamp(-0.05, 0.05);
        let u = unit(bx.push_heading);
        let n = (-u.1, u.0);
        // Slot errors relative to their mean: the box follows the pair, so only how
        // the two robots sit relative to each other can be corrected.
        let errors = plan.pushers.map(|p| {
            let k = if p == plan.pushers[0] { 1.0 } else { -1.0 };
            let slot = add_scaled(
                add_scaled((bx.pose.x, bx.pose.y), u, -SLOT_BEHIND_M),
                n,
                k * SLOT_LATERAL_M,
            );
            sub(slot, self.agents[p].body.xy())
        });
        let mean = add_scaled(errors[0], sub(errors[1], errors[0]), 0.5);
        for (k, &p) in plan.pushers.iter().enumerate() {
            let s = if k == 0 { 1.0 } else { -1.0 };
            let body = &mut self.agents[p].body;
            let e = sub(errors[k], mean);
            let v = v_team - s * SLOT_LATERAL_M * w_team + (0.8 * dot(e, u)).clamp(-0.05, 0.05);
            let w = w_team
                + 1.5 * wrap_angle(bx.push_heading - body.pose.theta)
                + (2.0 * dot(e, n)).clamp(-0.2, 0.2);
            body.set_command(Command { v, omega: w }, dt_cmd);
        }
    }

    /// Whether a robot's front bumper touches the rear face of a box.
    fn touches(body: &Body, bx: &BoxState) -> bool {
        let rel = sub(body.front(), (bx.pose.x, bx.pose.y));
        let u = unit(bx.push_heading);
        let a = dot(rel, u);
        let b = dot(rel, (-u.1, u.0));
        (-(BOX_HALF_M + 0.15)..=-(BOX_HALF_M - 0.12)).contains(&a)
            && b.abs() <= BOX_HALF_M + 0.1
            && wrap_angle(body.pose.theta - bx.push_heading).abs() < 0.5
    }

    fn integrate(&mut self, dt: f64) {
        let mut pushed = Vec::new();
        for (m, band) in self.bands.iter().enumerate() {
            if band.push.is_none() {
                continue;
            }
            let bx = &self.boxes[self.target(m).0];
            let contacts = self
                .neighbourhood(m)
                .filter(|&j| Self::touches(&self.agents[j].body, bx))
                .count();
            let [p0, p1] = self.scen.bands[m].pushers;
            let pushing = [p0, p1]
                .iter()
                .filter(|&&p| self.agents[p].phase == Phase::Push)
                .count();
            let (b0, b1) = (&self.agents[p0].body, &self.agents[p1].body);
            let mid = add_scaled(b0.front(), sub(b1.front(), b0.front()), 0.5);
            pushed.push((m, contacts, pushing, mid, [b0.pose.theta, b1.pose.theta]));
        }
        for a in &mut self.agents {
            a.body.integrate(dt);
        }
        for (m, contacts, pushing, mid0, th0) in pushed {
            if contacts < 2 || pushing < 2 {
                continue;
            }
            let [p0, p1] = self.scen.bands[m].pushers;
            let (b0, b1) = (&self.agents[p0].body, &self.agents[p1].body);
            let mid1 = add_scaled(b0.front(), sub(b1.front(), b0.front()), 0.5);
            let d = sub(mid1, mid0);
            let k = self.target(m).0;
            let bx = &mut self.boxes[k];
            if dot(d, unit(bx.push_heading)) <= 0.0 {
                continue;
            }
            let dpsi =
                0.5 * (wrap_angle(b0.pose.theta - th0[0]) + wrap_angle(b1.pose.theta - th0[1]));
            bx.pose = Pose2::new(
                bx.pose.x + d.0,
                bx.pose.y + d.1,
                wrap_angle(bx.pose.theta + dpsi),
            );
            bx.push_heading = wrap_angle(bx.push_heading + dpsi);
            self.box_moves.push(BoxMove {
                substep: self.substep,
                band: m,
                contacts,
                pushing,
            });
        }
    }

    fn log_frame(&mut self) {
        let robots = self
            .agents
            .iter()
            .enumerate()
            .map(|(i, a)| RobotFrame {
                pose: a.body.pose,
                odom: a.body.odom,
                cmd: a.body.cmd,
                phase: a.phase,
                joint: (a.phase == Phase::Push).then(|| self.target(self.scen.robots[i].band).0),
            })
            .collect();
        let boxes = self.boxes.iter().map(|b| b.pose).collect();
        self.frames.push(Frame { robots, boxes });
    }
}

/// Distance from a robot's front bumper to a point, for tests and checks.
#[cfg(test)]
pub(crate) fn front_distance(pose: &Pose2, p: P2) -> f64 {
    dist(pose.transform_point(super::robot::FRONT_M, 0.0), p)
}
