//! HAMMER action recognition: five inverse–forward model pairs per robot, giving a
//! binary coherence per robot, tick and hypothesis.
//!
//! Inputs are `(Perceived, time)` exchanged by robot (the pact is `Pipeline` after the
//! exchange at validation). For each robot, the state at tick `k` (pose, short memory,
//! task map, explored cells) is handed to every inverse model; the forward model
//! predicts the pose at the first later tick `k+m` at least `min_baseline_s` after `k`,
//! which is compared with the observed pose at `k+m`. At the trials' 2 Hz `m` is 1; at
//! 10 Hz it is 5, so that the displacement compared is as long as the models were made
//! for and pose jitter does not swamp it. So the coherences of tick `k` come out at the
//! timely time of tick `k+m`, carrying `t_ns` of tick `k`; the last ticks of a robot
//! (less than the baseline before its end) have no coherence.
//!
//! Each robot's pose noise is measured from its own data: the displacement between
//! consecutive ticks commanded to stand still is pure noise. Coherence tests do not
//! tell displacements apart below `noise_sigmas` times that noise (see
//! [`HammerParams::coherent`]). A robot's path length scales the margin its estimates
//! of the destination and the base are allowed for odometry drift
//! (`drift_margin_per_m`). When the object in push position is in view at both ends of
//! the baseline, Push is coherent only if it moved with the robot (`push_follow`) and
//! Approach only if it did not: driving up to a box is not pushing it. A robot knows where a box it saw is for `approach_memory_s`
//! (longer than short memory), so that Approach holds while it drives round the box
//! out of view. Dock is coherent only when the baseline brings the robot home
//! (`dock_progress`), Approach only when it does not lead away from Approach's target.
//! A box seen in the destination is delivered: no longer a target; after a delivery
//! the robot is going home until it goes farther from the base (`search_again_m`) or
//! wanders (`home_window_s`), and then it is searching again, with its exploration
//! begun afresh. See [`models`] for each model's preconditions, target and coherence
//! test.
//!
//! # Examples
//!
//! ```
//! use jointplan_operators::hammer::{Hammer, HammerParams};
//! use jointplan_operators::memory::Perceived;
//! use jointplan_schemas::{EntityId, Hypothesis, PoseRecord, RobotId};
//!
//! let mut hammer = Hammer::new(HammerParams::default(), None);
//! let pose = |t_ns| PoseRecord { robot: "r1".into(), t_ns, x: 0.0, y: 0.0, theta: 0.0, v: 0.0, omega: 0.0 };
//! let mut out = Vec::new();
//! let (id, entity) = (RobotId(0), EntityId::of("r1"));
//! let tick = |t_ns| Perceived { id, entity, pose: pose(t_ns), objects: vec![], named: vec![] };
//! hammer.observe(&tick(0), &mut out);
//! hammer.observe(&tick(500_000_000), &mut out);
//! // A robot that stays put is coherent with Idle.
//! assert!(out.iter().any(|c| c.hypothesis == Hypothesis::Idle && c.coherent));
//! ```

mod grid;
mod judgement;
pub mod models;
pub mod spline;
mod team;

pub use judgement::Judgement;

use foldhash::{HashMap, HashMapExt};
use std::collections::hash_map::Entry;
use std::collections::VecDeque;

use jointplan_schemas::{Command, EntityId, Hypothesis, Pose2, PoseRecord, RobotId, TaskMap};

pub use models::{ExploredGrid, HammerParams, Noise, State};

use serde::{Deserialize, Serialize};

use crate::memory::{Perceived, Seen};
use crate::odometry::wrap_angle;
use crate::ordered::Step;
use crate::shared::Shared;

use team::Team;

/// What the HAMMER operator consumes: each robot's ticks, exchanged by robot, and the
/// sightings of objects of approach kinds by every robot, broadcast to every worker.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum HammerInput {
    /// One tick of one robot (shared with the other operators that read it).
    Tick(Shared<Perceived>),
    /// An object of an approach kind in some robot's view: the observer's id and
    /// entity (the id of its name), and what it saw (`last_seen_ns` is the tick's time).
    Sighting(RobotId, EntityId, Seen),
    /// A robot's first pose: robots that set out together are a team.
    Start(RobotId, Pose2),
}

/// Samples of still motion kept per robot for its noise estimate.
const NOISE_SAMPLES: usize = 64;

/// Still samples needed before the noise estimate counts.
const NOISE_MIN_SAMPLES: usize = 5;

/// Distance between the anchor poses whose gaps add up to the path length, m: long
/// enough that pose jitter does not add length.
const PATH_STEP_M: f64 = 0.25;

/// What the pose noise of one robot looks like, measured from the displacements between
/// consecutive ticks that are both commanded to stand still (speed and turn rate
/// exactly zero). A median keeps a robot that coasts to a stop from counting as noise.
#[derive(Debug, Default)]
struct NoiseEstimate {
    moves: Vec<f64>,
    turns: Vec<f64>,
    next: usize,
}

impl NoiseEstimate {
    fn add(&mut self, moved_m: f64, turned_rad: f64) {
        if self.moves.len() < NOISE_SAMPLES {
            self.moves.push(moved_m);
            self.turns.push(turned_rad);
        } else {
            self.moves[self.next] = moved_m;
            self.turns[self.next] = turned_rad;
            self.next = (self.next + 1) % NOISE_SAMPLES;
        }
    }

    fn median(v: &[f64]) -> f64 {
        let mut v = v.to_vec();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    }

    /// The noise of a displacement between two ticks: per-axis standard deviation of
    /// position (the median of a 2-D Gaussian's length is 1.1774 σ) and the standard
    /// deviation of heading (the median of |N(0, σ)| is 0.6745 σ).
    fn noise(&self) -> Noise {
        if self.moves.len() < NOISE_MIN_SAMPLES {
            return Noise::default();
        }
        Noise {
            position_m: Self::median(&self.moves) / 1.1774,
            heading_rad: Self::median(&self.turns) / 0.6745,
        }
    }
}

/// One tick waiting for the pose at least `min_baseline_s` later: its pose and the
/// command of each hypothesis's inverse model (`None` when its preconditions fail).
#[derive(Debug)]
struct Pending {
    t_ns: i64,
    pose: Pose2,
    commands: [Option<Command>; 5],
    /// The object Push would push, when it is in view: its id and position.
    pushed: Option<(EntityId, f64, f64)>,
    /// Distance to the base, m.
    base_m: f64,
    /// Approach's target, if it has one.
    approach_to: Option<(f64, f64)>,
    /// Whether the robot was going home from a delivery, away from the base: a drive
    /// that is Dock if it ends there, the next search if the robot sets out again.
    going_home: bool,
    /// Search's command had the robot been searching again (with `going_home`).
    search_again: Option<Command>,
}

#[derive(Debug)]
struct RobotHammer {
    pending: VecDeque<Pending>,
    /// The latest tick: time, pose, and whether it was commanded to stand still.
    last: (i64, Pose2, bool),
    noise: NoiseEstimate,
    explored: ExploredGrid,
    home: Pose2,
    delivered: bool,
    /// Whether the robot has been inside the task's search area.
    searched: bool,
    /// Path length so far (between anchor poses `PATH_STEP_M` apart), and the anchor.
    travelled_m: f64,
    anchor: Pose2,
    /// The last sighting of each object of an approach kind.
    sightings: Vec<Seen>,
    /// Those seen within `approach_memory_s`, not delivered.
    known: Vec<Seen>,
    /// The least distance to the base since the robot last saw a delivered object
    /// (`None` before it has seen one), m.
    closest_since_delivery_m: Option<f64>,
    /// Whether it has since gone `search_again_m` farther from the base than that, or
    /// driven a window's path without coming home.
    searching_again: bool,
    /// When it last saw a delivered object before setting out again.
    delivered_at_ns: i64,
    /// The objects it has seen delivered.
    delivered_ids: Vec<EntityId>,
    /// The last `home_window_s` of ticks: time, distance to the base and path length.
    home_track: VecDeque<(i64, f64, f64)>,
    /// The judged ticks of the drive home since the delivery, while it is open: time,
    /// and whether Dock, and Search had the robot been searching again, were coherent.
    homeward: Vec<(i64, bool, bool)>,
}

/// The HAMMER operator state: per robot, the ticks waiting for their comparison pose,
/// what it explored, and its noise; for the team, the latest sighting of each object of
/// an approach kind outside the destination.
#[derive(Debug)]
pub struct Hammer {
    params: HammerParams,
    task: Option<TaskMap>,
    robots: HashMap<RobotId, RobotHammer>,
    /// Every robot's first pose, and the team's sightings of task objects.
    team: Team,
    /// This tick's team sightings within `approach_memory_s` (a scratch list).
    told: Vec<Seen>,
}

fn commanded_still(p: &PoseRecord) -> bool {
    p.v == 0.0 && p.omega == 0.0
}

impl Hammer {
    /// A new operator state with the task's a priori map, if known.
    pub fn new(params: HammerParams, task: Option<TaskMap>) -> Self {
        let team = Team::new(params.team_radius_m);
        Self {
            params,
            task,
            robots: HashMap::new(),
            team,
            told: Vec::new(),
        }
    }

    /// Records a robot's first pose.
    pub fn start(&mut self, robot: RobotId, pose: Pose2) {
        self.team.start(robot, pose);
    }

    /// Records a sighting by any robot of the team: what a teammate saw, a robot may be
    /// told. A box seen inside the destination is delivered and no longer a target.
    pub fn sighting(&mut self, observer: RobotId, p: Seen) {
        if !self.params.is_task_object(p.kind) {
            return;
        }
        let delivered = self
            .task
            .as_ref()
            .is_some_and(|t| t.destination.contains(p.x, p.y));
        self.team.sighting(observer, p, delivered);
    }

    /// Consumes the next tick of one robot, pushing the coherences of its earlier ticks
    /// that now have a pose at least `min_baseline_s` after them.
    pub fn observe(&mut self, now: &Perceived, out: &mut Vec<Judgement>) {
        let me = now.id;
        if self.team.first_pose(me).is_none() {
            self.team.start(me, now.pose.pose());
        }
        let params = &self.params;
        let task = self.task.as_ref();
        let pose = now.pose.pose();
        let t_ns = now.pose.t_ns;
        let still = commanded_still(&now.pose);
        let robot = match self.robots.entry(me) {
            Entry::Occupied(e) => {
                let r = e.into_mut();
                let (t0, p0, still0) = r.last;
                if still0 && still && t_ns > t0 {
                    r.noise.add(
                        (pose.x - p0.x).hypot(pose.y - p0.y),
                        wrap_angle(pose.theta - p0.theta).abs(),
                    );
                }
                let step = (pose.x - r.anchor.x).hypot(pose.y - r.anchor.y);
                if step >= PATH_STEP_M {
                    r.travelled_m += step;
                    r.anchor = pose;
                }
                r.last = (t_ns, pose, still);
                r
            }
            Entry::Vacant(e) => e.insert(RobotHammer {
                pending: VecDeque::new(),
                last: (t_ns, pose, still),
                noise: NoiseEstimate::default(),
                explored: ExploredGrid::new(params.grid_cell_m),
                home: pose,
                delivered: false,
                searched: false,
                travelled_m: 0.0,
                anchor: pose,
                sightings: Vec::new(),
                known: Vec::new(),
                closest_since_delivery_m: None,
                searching_again: false,
                delivered_at_ns: t_ns,
                delivered_ids: Vec::new(),
                home_track: VecDeque::new(),
                homeward: Vec::new(),
            }),
        };
        robot
            .explored
            .observe(pose, params.explore_fov_rad, params.explore_range_m);
        let margin_m = params.drift_margin_per_m * robot.travelled_m;
        let base_m = HammerParams::base_distance(task, robot.home, pose);
        // The last `home_window_s` of path: whether the robot drove
        // `home_window_path_m` at least, and whether that brought it home.
        let window_ns = (params.home_window_s * 1e9) as i64;
        let track = &mut robot.home_track;
        track.push_back((t_ns, base_m, robot.travelled_m));
        while track.get(1).is_some_and(|&(t, _, _)| t_ns - t >= window_ns) {
            track.pop_front();
        }
        let window = track
            .front()
            .filter(|&&(t0, _, _)| t_ns - t0 >= window_ns)
            .map(|&(t0, d0, path0)| {
                let path = robot.travelled_m - path0;
                let home = params.made_progress_home(d0, base_m, path);
                (t0, path >= params.home_window_path_m, home)
            });
        // After a delivery: going home, or searching again? Searching again once,
        // since the delivery, the robot is `search_again_m` farther from the base than
        // the closest it came, or has wandered for a window. An object seen delivered
        // for the first time, or a delivered one seen again before the robot set out
        // searching, restarts this, and with it the exploration: a new search is for
        // a new object.
        let mut restart = false;
        for p in now.objects.iter() {
            if !params.sees_delivery(std::slice::from_ref(p), task, margin_m) {
                continue;
            }
            if !robot.delivered_ids.contains(&p.object) {
                robot.delivered_ids.push(p.object);
                restart = true;
            } else if !robot.searching_again {
                restart = true;
            }
        }
        let was_searching_again = robot.searching_again;
        if restart {
            robot.delivered = true;
            robot.closest_since_delivery_m = Some(base_m);
            robot.delivered_at_ns = t_ns;
            robot.searching_again = false;
            robot.explored = ExploredGrid::new(params.grid_cell_m);
        } else if let Some(least) = robot.closest_since_delivery_m.as_mut() {
            *least = least.min(base_m);
            let wandered = window
                .is_some_and(|(t0, drove, home)| t0 >= robot.delivered_at_ns && drove && !home);
            robot.searching_again |= wandered || base_m - *least >= params.search_again_m;
        }
        // A drive home that turns away before the base was the next search: the
        // judgements of its ticks so far are revised (Dock was not what the robot did;
        // Search, had it been searching, may have been).
        let reach_ns = params.reach_ns();
        if robot.searching_again && !was_searching_again {
            let reached = |h: &(i64, bool, bool)| t_ns - h.0 <= reach_ns;
            for (t, dock, search) in robot.homeward.drain(..).filter(reached) {
                let mut revise = |hypothesis, coherent| {
                    out.push(Judgement {
                        robot: me,
                        t_ns: t,
                        hypothesis,
                        coherent,
                        revised: true,
                    })
                };
                if dock {
                    revise(Hypothesis::Dock, false);
                }
                if search {
                    revise(Hypothesis::Search, true);
                }
            }
        }
        robot.searched |= task.is_some_and(|t| t.search.contains(pose.x, pose.y));
        for p in now.objects.iter().filter(|p| p.in_view) {
            if !params.is_task_object(p.kind) {
                continue;
            }
            // A delivered object is no longer one to find.
            if params.sees_delivery(std::slice::from_ref(p), task, margin_m) {
                robot.sightings.retain(|s| s.object != p.object);
                continue;
            }
            match robot.sightings.iter_mut().find(|s| s.object == p.object) {
                Some(s) => *s = *p,
                None => robot.sightings.push(*p),
            }
        }
        let memory_ns = (params.approach_memory_s * 1e9) as i64;
        let recent = |s: &&Seen| t_ns - s.last_seen_ns <= memory_ns;
        robot.known.clear();
        robot
            .known
            .extend(robot.sightings.iter().filter(recent).copied());
        let tell_ns = (params.tell_delay_s * 1e9) as i64;
        let has_been_told = self.team.told(me, t_ns, memory_ns, tell_ns, &mut self.told);

        // The pending ticks whose baseline this tick completes.
        let baseline_ns = (params.min_baseline_s * 1e9) as i64;
        let noise = robot.noise.noise();
        while let Some(p) = robot.pending.front() {
            if t_ns - p.t_ns < baseline_ns.max(1) {
                break;
            }
            // Beyond reach: not judged (no hypothesis coherent), as though the robot
            // had not logged it.
            if t_ns - p.t_ns > reach_ns {
                robot.pending.pop_front();
                continue;
            }
            let dt_s = (t_ns - p.t_ns) as f64 * 1e-9;
            let followed = params.box_followed(p.pose, p.pushed.as_ref(), pose, &now.objects);
            let moved_m = pose.distance(&p.pose);
            let barely = moved_m < params.still_m(dt_s, noise);
            let homeward = barely || params.made_progress_home(p.base_m, base_m, moved_m);
            // Approaching never takes the robot farther from its target.
            let towards = barely
                || p.approach_to.is_some_and(|(x, y)| {
                    let d = |q: Pose2| (q.x - x).hypot(q.y - y);
                    d(pose) <= d(p.pose)
                });
            let coherent_with = |cmd: Option<Command>| {
                cmd.is_some_and(|c| params.coherent(p.pose, c, pose, dt_s, noise))
            };
            // The drive home of a robot that has since set out again is judged as
            // the search it was.
            let set_out = p.going_home && robot.searching_again;
            let search_again = p.going_home && coherent_with(p.search_again);
            let mut coherences = [false; 5];
            for (h, cmd) in Hypothesis::ALL.into_iter().zip(p.commands) {
                let consistent = match h {
                    Hypothesis::Push => followed != Some(false),
                    Hypothesis::Approach => followed != Some(true) && towards,
                    Hypothesis::Dock => homeward && !set_out,
                    _ => true,
                };
                let coherent = match h {
                    Hypothesis::Search if set_out => search_again,
                    _ => consistent && coherent_with(cmd),
                };
                coherences[h.index()] = coherent;
                out.push(Judgement {
                    robot: me,
                    t_ns: p.t_ns,
                    hypothesis: h,
                    coherent,
                    revised: false,
                });
            }
            if p.going_home && !set_out {
                let search = search_again && !coherences[Hypothesis::Search.index()];
                robot
                    .homeward
                    .push((p.t_ns, coherences[Hypothesis::Dock.index()], search));
                // A revision covers the drive's last `reach_s` only.
                let old = robot.homeward.partition_point(|h| p.t_ns - h.0 > reach_ns);
                robot.homeward.drain(..old);
            }
            robot.pending.pop_front();
        }

        let state = State {
            pose,
            percepts: &now.objects,
            known: &robot.known,
            told: &self.told,
            task,
            explored: &robot.explored,
            home: robot.home,
            delivered: robot.delivered,
            returned: robot.searched
                && task.is_some_and(|t| {
                    !t.search.contains(pose.x, pose.y) && !t.destination.contains(pose.x, pose.y)
                }),
            searching_again: robot.searching_again,
            has_been_told,
            drift_margin_m: margin_m,
        };
        let commands = Hypothesis::ALL.map(|h| params.inverse(h, &state));
        // Home, the drive there is Dock for good; away from it after a delivery, it is
        // Dock only if it ends there.
        let docked = params.docked(&state);
        if docked {
            robot.homeward.clear();
        }
        let going_home = robot.delivered && !robot.searching_again && !docked;
        let search_again = going_home
            .then(|| {
                let searching = State {
                    searching_again: true,
                    ..state
                };
                params.inverse(Hypothesis::Search, &searching)
            })
            .flatten();
        let pushed = params
            .object_to_push(&state)
            .filter(|p| p.in_view)
            .map(|p| (p.object, p.x, p.y));
        robot.pending.push_back(Pending {
            t_ns,
            pose,
            commands,
            pushed,
            base_m,
            approach_to: params.approach_target(&state).map(|(t, _)| t),
            going_home,
            search_again,
        });
    }
}

impl Step for Hammer {
    type In = HammerInput;
    type Out = Judgement;

    fn step(&mut self, _time: u64, record: HammerInput, out: &mut Vec<Judgement>) {
        match record {
            HammerInput::Tick(p) => self.observe(&p, out),
            HammerInput::Sighting(observer, _, p) => self.sighting(observer, p),
            HammerInput::Start(robot, pose) => self.start(robot, pose),
        }
    }

    /// Starts, then sightings, so a robot's tick knows who set out with it and what they
    /// saw up to its time; then by time and robot. Sightings of one time go in the
    /// order of the observers' entities (the ids of their names: the latest of an
    /// object wins, and robot ids follow arrival), then of the objects';
    /// starts and ticks do not depend on each other's order.
    fn sort(records: &mut [HammerInput]) {
        fn key(r: &HammerInput) -> (u8, i64, RobotId, EntityId, EntityId) {
            let none = EntityId(0);
            match r {
                HammerInput::Start(robot, _) => (0, 0, *robot, none, none),
                HammerInput::Sighting(_, observer, p) => {
                    (1, p.last_seen_ns, RobotId(0), *observer, p.object)
                }
                HammerInput::Tick(p) => (2, p.pose.t_ns, p.id, none, none),
            }
        }
        records.sort_by_key(key);
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::models::tests::area;
    use super::*;
    use jointplan_schemas::rng::SplitMix64;
    use jointplan_schemas::ObjectKind;

    /// Base west, search area in the middle, destination east.
    fn task() -> TaskMap {
        TaskMap {
            base: area("base", 0.0, 0.0, 3.0, 10.0),
            search: area("search", 7.0, 0.0, 14.0, 10.0),
            destination: area("destination", 16.0, 0.0, 20.0, 10.0),
            bounds: area("bounds", 0.0, 0.0, 20.0, 10.0),
        }
    }

    fn tick(t_ns: i64, pose: Pose2, v: f64, percepts: Vec<Seen>) -> Perceived {
        Perceived {
            id: RobotId(0),
            entity: EntityId::of("r1"),
            pose: PoseRecord {
                robot: "r1".into(),
                t_ns,
                x: pose.x,
                y: pose.y,
                theta: pose.theta,
                v,
                omega: 0.0,
            },
            objects: percepts,
            named: Vec::new(),
        }
    }

    fn seen(t_ns: i64, x: f64, y: f64, in_view: bool) -> Seen {
        Seen {
            object: EntityId::of("box1"),
            kind: ObjectKind::Box,
            x,
            y,
            last_seen_ns: t_ns,
            in_view,
        }
    }

    /// The fraction of coherences of `h` that are coherent.
    fn share(out: &[Judgement], h: Hypothesis) -> f64 {
        let of: Vec<&Judgement> = out.iter().filter(|c| c.hypothesis == h).collect();
        of.iter().filter(|c| c.coherent).count() as f64 / of.len().max(1) as f64
    }

    /// Failure mode: 1 cm of pose jitter at 10 Hz made a robot that waits, commanded
    /// to stand still, look like it pushes. Over a baseline of 0.5 s and with the
    /// noise floor measured from its still ticks, it is Idle.
    #[test]
    fn a_still_robot_with_pose_jitter_at_10_hz_is_idle() {
        let mut rng = SplitMix64::new(3);
        let mut gauss = || {
            // Box–Muller from two uniforms.
            let (u, v) = (rng.next_f64().max(1e-12), rng.next_f64());
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        };
        let mut hammer = Hammer::new(HammerParams::default(), Some(task()));
        let mut out = Vec::new();
        for k in 0..400 {
            let pose = Pose2::new(10.0 + 0.01 * gauss(), 5.0 + 0.01 * gauss(), 0.01 * gauss());
            // A box in push position, seen every tick, that does not move.
            let b = seen(k * 100_000_000, 10.6 + 0.01 * gauss(), 5.0, true);
            hammer.observe(&tick(k * 100_000_000, pose, 0.0, vec![b]), &mut out);
        }
        // Skip the ticks before the noise estimate has its samples.
        let late: Vec<Judgement> = out.into_iter().skip(5 * 50).collect();
        assert!(
            share(&late, Hypothesis::Idle) > 0.95,
            "{}",
            share(&late, Hypothesis::Idle)
        );
        assert!(share(&late, Hypothesis::Push) < 0.02);
        // The same robot without the noise floor: the jitter is read as motion.
        let params = HammerParams {
            noise_sigmas: 0.0,
            ..HammerParams::default()
        };
        let p = Pose2::new(10.0, 5.0, 0.0);
        let jittered = Pose2::new(10.02, 5.01, 0.0);
        let noise = Noise {
            position_m: 0.014,
            heading_rad: 0.014,
        };
        let still = Command::default();
        assert!(!params.coherent(p, still, jittered, 0.1, noise));
        assert!(HammerParams::default().coherent(p, still, jittered, 0.5, noise));
    }

    /// Failure mode: a robot that searched and never pushed never docked. Once it has
    /// left the search area it searched, its drive home is Dock.
    #[test]
    fn a_searcher_that_never_pushed_docks_on_its_way_home() {
        let mut hammer = Hammer::new(HammerParams::default(), Some(task()));
        let mut out = Vec::new();
        let mut t = 0;
        let west = std::f64::consts::PI;
        // Into the search area, eastwards, then back west through the corridor.
        for k in 0..40 {
            let x = 4.0 + 0.2 * f64::from(k);
            hammer.observe(&tick(t, Pose2::new(x, 5.0, 0.0), 0.4, vec![]), &mut out);
            t += 500_000_000;
        }
        out.clear();
        // Until it reaches the base, where Dock expects it to stop.
        for k in 0..14 {
            let x = 6.9 - 0.2 * f64::from(k);
            hammer.observe(&tick(t, Pose2::new(x, 5.0, west), 0.4, vec![]), &mut out);
            t += 500_000_000;
        }
        assert!(
            share(&out, Hypothesis::Dock) > 0.9,
            "{}",
            share(&out, Hypothesis::Dock)
        );
    }

    /// A robot that sees the box it delivered at the destination's edge, then drives
    /// `ticks` ticks of 0.2 m westwards from x = 15.8 (towards the base), at 2 Hz.
    fn delivered_then_west(ticks: u32) -> (Hammer, Vec<Judgement>, i64) {
        let west = std::f64::consts::PI;
        let mut hammer = Hammer::new(HammerParams::default(), Some(task()));
        let mut out = Vec::new();
        let mut t = 0;
        let b = seen(t, 16.5, 5.0, true);
        hammer.observe(&tick(t, Pose2::new(15.8, 5.0, 0.0), 0.0, vec![b]), &mut out);
        for k in 1..=ticks {
            t += 500_000_000;
            let x = 15.8 - 0.2 * f64::from(k);
            hammer.observe(&tick(t, Pose2::new(x, 5.0, west), 0.4, vec![]), &mut out);
        }
        (hammer, out, t)
    }

    /// Failure mode: with boxes delivered one after another, the search for the next
    /// read as Dock. After a delivery, a robot heading home is docking; once it has gone
    /// `search_again_m` farther from the base than the closest it came, it is searching.
    #[test]
    fn after_a_delivery_a_robot_either_docks_or_searches_again() {
        let west = std::f64::consts::PI;
        let run = |turn_back: bool| {
            // Westwards, to the middle of the search area.
            let (mut hammer, mut out, mut t) = delivered_then_west(19);
            out.clear();
            // Then on home, or back across the search area.
            for k in 1..25 {
                t += 500_000_000;
                let pose = if turn_back {
                    // North-east, into space it has not seen.
                    let (dy, dx) = 1.0f64.sin_cos();
                    Pose2::new(
                        12.0 + 0.2 * dx * f64::from(k),
                        5.0 + 0.2 * dy * f64::from(k),
                        1.0,
                    )
                } else {
                    Pose2::new(12.0 - 0.2 * f64::from(k), 5.0, west)
                };
                hammer.observe(&tick(t, pose, 0.4, vec![]), &mut out);
            }
            (
                share(&out, Hypothesis::Dock),
                share(&out, Hypothesis::Search),
            )
        };
        let (dock, search) = run(false);
        assert!(
            dock > 0.9 && search == 0.0,
            "home: Dock {dock}, Search {search}"
        );
        let (dock, search) = run(true);
        assert!(
            dock == 0.0 && search > 0.6,
            "again: Dock {dock}, Search {search}"
        );
    }

    /// Each tick's latest judgement of `h` (a revision replaces what it revises), in
    /// time order.
    fn latest(out: &[Judgement], h: Hypothesis) -> Vec<(i64, bool)> {
        let mut by_tick = BTreeMap::new();
        for c in out.iter().filter(|c| c.hypothesis == h) {
            by_tick.insert(c.t_ns, c.coherent);
        }
        by_tick.into_iter().collect()
    }

    /// Failure mode: the next search, leaving the destination westwards, read as Dock
    /// for as long as it led towards the base. Once the robot sets out searching, the
    /// judgements of its drive since the delivery are revised: Dock was not coherent,
    /// Search (as it searches) was. A drive that ends in the base keeps its Dock.
    #[test]
    fn a_drive_home_that_turns_away_is_revised_to_the_search_it_was() {
        let west = std::f64::consts::PI;
        let run = |turn_back: bool| {
            // Westwards, 8 m towards the base: Dock, as far as anyone can tell.
            let (mut hammer, mut out, mut t) = delivered_then_west(40);
            let homeward_end = t;
            let before: Vec<(i64, bool)> = latest(&out, Hypothesis::Dock);
            // Then on into the base, or back north-east across the search area.
            for k in 1..=30 {
                t += 500_000_000;
                let pose = if turn_back {
                    let (dy, dx) = 1.0f64.sin_cos();
                    Pose2::new(
                        7.8 + 0.2 * dx * f64::from(k),
                        5.0 + 0.2 * dy * f64::from(k),
                        1.0,
                    )
                } else {
                    Pose2::new((7.8 - 0.2 * f64::from(k)).max(2.5), 5.0, west)
                };
                hammer.observe(&tick(t, pose, 0.4, vec![]), &mut out);
            }
            let drive = |h| -> Vec<bool> {
                latest(&out, h)
                    .into_iter()
                    .filter(|&(t, _)| t > 2_000_000_000 && t < homeward_end)
                    .map(|(_, c)| c)
                    .collect()
            };
            let share = |v: &[bool]| v.iter().filter(|&&c| c).count() as f64 / v.len() as f64;
            let dock_before = before
                .iter()
                .filter(|&&(t, _)| t > 2_000_000_000)
                .filter(|&&(_, c)| c)
                .count();
            let revised = out.iter().filter(|c| c.revised).count();
            (
                dock_before,
                share(&drive(Hypothesis::Dock)),
                share(&drive(Hypothesis::Search)),
                revised,
            )
        };
        // While heading west the drive is Dock in both runs.
        let (dock_before, dock, search, revised) = run(false);
        assert!(dock_before > 25, "home: {dock_before} Dock ticks first");
        assert!(
            dock > 0.9 && search == 0.0 && revised == 0,
            "home: Dock {dock}, Search {search}, {revised} revised"
        );
        let (dock_before, dock, search, revised) = run(true);
        assert!(dock_before > 25, "again: {dock_before} Dock ticks first");
        assert!(
            dock == 0.0 && search > 0.6 && revised > 25,
            "again: Dock {dock}, Search {search}, {revised} revised"
        );
    }

    /// Failure mode: driving round a box out of view read as Search, and the last
    /// metre up to it as Push. The robot knows where the box is for
    /// `approach_memory_s`, and a box that does not move is approached, not pushed.
    #[test]
    fn approach_holds_out_of_view_and_up_to_the_box() {
        let mut hammer = Hammer::new(HammerParams::default(), Some(task()));
        let mut out = Vec::new();
        // The box at (10, 5) is seen once, from the south-west; the push position is
        // west of it (the destination lies east).
        let dt = 500_000_000;
        hammer.observe(
            &tick(
                0,
                Pose2::new(8.0, 3.0, 0.0),
                0.3,
                vec![seen(0, 10.0, 5.0, true)],
            ),
            &mut out,
        );
        // Ten seconds later, out of view and past short memory, it drives north-west of
        // it towards the push position.
        let mut t = 10_000_000_000;
        for k in 0..8 {
            let y = 3.2 + 0.15 * f64::from(k);
            let pose = Pose2::new(8.6, y, std::f64::consts::FRAC_PI_2 - 0.3);
            hammer.observe(&tick(t, pose, 0.3, vec![]), &mut out);
            t += dt;
        }
        let blind: Vec<Judgement> = out.drain(..).filter(|c| c.t_ns >= 10_000_000_000).collect();
        assert_eq!(share(&blind, Hypothesis::Search), 0.0, "the box is known");
        assert!(share(&blind, Hypothesis::Approach) > 0.5);
        // The last metre: east up to the box, which is in view and stays put.
        for k in 0..6 {
            let x = 9.0 + 0.08 * f64::from(k);
            let pose = Pose2::new(x, 5.0, 0.0);
            hammer.observe(
                &tick(t, pose, 0.16, vec![seen(t, 10.0, 5.0, true)]),
                &mut out,
            );
            t += dt;
        }
        assert_eq!(share(&out, Hypothesis::Push), 0.0, "the box did not move");
        assert!(share(&out, Hypothesis::Approach) > 0.5);
        out.clear();
        // Pushing: the box moves with the robot.
        for k in 0..10 {
            let x = 9.5 + 0.12 * f64::from(k);
            let pose = Pose2::new(x, 5.0, 0.0);
            let b = seen(t, x + 0.6, 5.0, true);
            hammer.observe(&tick(t, pose, 0.24, vec![b]), &mut out);
            t += dt;
        }
        assert!(share(&out, Hypothesis::Push) > 0.8);
        assert_eq!(share(&out, Hypothesis::Approach), 0.0);
    }

    /// Failure mode: a mate told where the box is drove to it before seeing it, which
    /// read as Search. What a teammate (a robot that set out with it) saw, it may
    /// approach; what a robot of another team saw, it does not.
    #[test]
    fn a_mate_approaches_a_box_its_teammate_saw() {
        let run = |observer_start: Pose2| {
            let mut hammer = Hammer::new(HammerParams::default(), Some(task()));
            let mut out = Vec::new();
            hammer.start(RobotId(0), Pose2::new(1.0, 5.0, 0.0));
            hammer.start(RobotId(1), observer_start);
            let finder = seen(0, 10.0, 8.0, true);
            let r2 = EntityId::of("r2");
            hammer.step(0, HammerInput::Sighting(RobotId(1), r2, finder), &mut out);
            // r1 drives from (8, 3) straight for the push position west of the box.
            let heading = (8.0f64 - 3.0).atan2(9.3 - 8.0);
            for k in 0..10 {
                let d = 0.15 * f64::from(k);
                let pose = Pose2::new(8.0 + d * heading.cos(), 3.0 + d * heading.sin(), heading);
                let t = 1_000_000_000 + i64::from(k) * 500_000_000;
                hammer.step(
                    0,
                    HammerInput::Tick(tick(t, pose, 0.3, vec![]).into()),
                    &mut out,
                );
            }
            share(&out, Hypothesis::Approach)
        };
        assert!(run(Pose2::new(1.0, 7.0, 0.0)) > 0.8, "a teammate saw it");
        assert_eq!(run(Pose2::new(1.0, 19.0, 0.0)), 0.0, "another team saw it");
    }

    /// What a tick is told is found through the index of first poses, whatever cells
    /// the starts fall in: sightings by robots that set out up to `team_radius_m`
    /// away (across cell edges too), in the objects' ids' order; none from farther, none of a
    /// box since seen delivered.
    #[test]
    fn a_tick_is_told_what_robots_that_set_out_within_the_team_radius_saw() {
        let told = |mate_start: Pose2, delivered: bool| {
            let mut hammer = Hammer::new(HammerParams::default(), Some(task()));
            hammer.start(RobotId(0), Pose2::new(-0.5, 5.0, 0.0));
            hammer.start(RobotId(1), mate_start);
            for (id, y) in [("box2", 8.0), ("box1", 2.0)] {
                let mut b = seen(0, 10.0, y, true);
                b.object = EntityId::of(id);
                hammer.sighting(RobotId(1), b);
            }
            if delivered {
                let mut b = seen(500_000_000, 18.0, 8.0, true);
                b.object = EntityId::of("box2");
                hammer.sighting(RobotId(1), b);
            }
            let mut out = Vec::new();
            let now = tick(1_000_000_000, Pose2::new(8.0, 3.0, 0.0), 0.3, vec![]);
            hammer.observe(&now, &mut out);
            let ids: Vec<EntityId> = hammer.told.iter().map(|p| p.object).collect();
            ids
        };
        let mut both = vec![EntityId::of("box1"), EntityId::of("box2")];
        both.sort();
        // 3 m east and 3 m north: the radius exactly, in the next cell.
        assert_eq!(told(Pose2::new(2.5, 5.0, 0.0), false), both);
        assert_eq!(told(Pose2::new(-0.5, 8.0, 0.0), false), both);
        assert_eq!(told(Pose2::new(2.52, 5.0, 0.0), false), vec![]);
        assert_eq!(told(Pose2::new(40.0, 5.0, 0.0), false), vec![]);
        assert_eq!(
            told(Pose2::new(2.5, 5.0, 0.0), true),
            vec![EntityId::of("box1")]
        );
    }

    /// Failure mode: a third robot going home past the box its teammates push read as
    /// Approach, and as Search, all the way. Driving away from a box is not approaching
    /// it, and a robot told of the box (`tell_delay_s` after the team first saw it) no
    /// longer searches.
    #[test]
    fn a_robot_driving_away_from_a_told_box_neither_approaches_nor_searches() {
        let run = |towards: bool| {
            let mut hammer = Hammer::new(HammerParams::default(), Some(task()));
            let mut out = Vec::new();
            hammer.start(RobotId(0), Pose2::new(1.0, 5.0, 0.0));
            hammer.start(RobotId(1), Pose2::new(1.0, 7.0, 0.0));
            let west = std::f64::consts::PI;
            for k in 0..30 {
                let t = i64::from(k) * 500_000_000;
                // r2 keeps the box at (12, 8) in view.
                let finder = seen(t, 12.0, 8.0, true);
                let r2 = EntityId::of("r2");
                hammer.step(0, HammerInput::Sighting(RobotId(1), r2, finder), &mut out);
                // r1 drives west from (10, 5), away from the box, or east towards it.
                let d = 0.15 * f64::from(k);
                let pose = if towards {
                    Pose2::new(7.0 + d, 5.0 + 0.3 * d, 0.3)
                } else {
                    Pose2::new(10.0 - d, 5.0, west)
                };
                hammer.step(
                    0,
                    HammerInput::Tick(tick(t, pose, 0.3, vec![]).into()),
                    &mut out,
                );
            }
            // The ticks after `tell_delay_s`.
            let late: Vec<Judgement> = out
                .into_iter()
                .filter(|c| c.t_ns >= 5_500_000_000)
                .collect();
            (
                share(&late, Hypothesis::Approach),
                share(&late, Hypothesis::Search),
            )
        };
        let (approach, search) = run(false);
        assert_eq!((approach, search), (0.0, 0.0), "driving away");
        let (approach, search) = run(true);
        assert!(
            approach > 0.8 && search == 0.0,
            "towards: {approach}, {search}"
        );
    }
}
