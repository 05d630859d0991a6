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
//! (`drift_margin_per_m`). See [`models`] for each model's preconditions, target and
//! coherence test.
//!
//! # Examples
//!
//! ```
//! use jointplan_operators::hammer::{Hammer, HammerParams};
//! use jointplan_operators::memory::Perceived;
//! use jointplan_schemas::{Hypothesis, PoseRecord};
//!
//! let mut hammer = Hammer::new(HammerParams::default(), None);
//! let pose = |t_ns| PoseRecord { robot: "r1".into(), t_ns, x: 0.0, y: 0.0, theta: 0.0, v: 0.0, omega: 0.0 };
//! let mut out = Vec::new();
//! hammer.observe(Perceived { pose: pose(0), percepts: vec![] }, &mut out);
//! hammer.observe(Perceived { pose: pose(500_000_000), percepts: vec![] }, &mut out);
//! // A robot that stays put is coherent with Idle.
//! assert!(out.iter().any(|c| c.hypothesis == Hypothesis::Idle && c.coherent));
//! ```

pub mod models;
pub mod spline;

use std::collections::hash_map::Entry;
use std::collections::{HashMap, VecDeque};

use jointplan_schemas::{Coherence, Command, Hypothesis, Pose2, PoseRecord, TaskMap};

pub use models::{ExploredGrid, HammerParams, Noise, State};

use crate::memory::Perceived;
use crate::odometry::wrap_angle;
use crate::ordered::Step;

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
}

/// The HAMMER operator state: per robot, the ticks waiting for their comparison pose,
/// what it explored, and its noise.
#[derive(Debug)]
pub struct Hammer {
    params: HammerParams,
    task: Option<TaskMap>,
    robots: HashMap<String, RobotHammer>,
}

fn commanded_still(p: &PoseRecord) -> bool {
    p.v == 0.0 && p.omega == 0.0
}

impl Hammer {
    /// A new operator state with the task's a priori map, if known.
    pub fn new(params: HammerParams, task: Option<TaskMap>) -> Self {
        Self {
            params,
            task,
            robots: HashMap::new(),
        }
    }

    /// Consumes the next tick of one robot, pushing the coherences of its earlier ticks
    /// that now have a pose at least `min_baseline_s` after them.
    pub fn observe(&mut self, now: Perceived, out: &mut Vec<Coherence>) {
        let params = &self.params;
        let task = self.task.as_ref();
        let pose = now.pose.pose();
        let t_ns = now.pose.t_ns;
        let still = commanded_still(&now.pose);
        let robot = match self.robots.entry(now.pose.robot.clone()) {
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
            }),
        };
        robot
            .explored
            .observe(pose, params.explore_fov_rad, params.explore_range_m);
        let margin_m = params.drift_margin_per_m * robot.travelled_m;
        robot.delivered |= params.sees_delivery(&now.percepts, task, margin_m);
        robot.searched |= task.is_some_and(|t| t.search.contains(pose.x, pose.y));

        // The pending ticks whose baseline this tick completes.
        let baseline_ns = (params.min_baseline_s * 1e9) as i64;
        let noise = robot.noise.noise();
        while let Some(p) = robot.pending.front() {
            if t_ns - p.t_ns < baseline_ns.max(1) {
                break;
            }
            let dt_s = (t_ns - p.t_ns) as f64 * 1e-9;
            for (h, cmd) in Hypothesis::ALL.into_iter().zip(p.commands) {
                out.push(Coherence {
                    robot: now.pose.robot.clone(),
                    t_ns: p.t_ns,
                    hypothesis: h,
                    coherent: cmd.is_some_and(|c| params.coherent(p.pose, c, pose, dt_s, noise)),
                });
            }
            robot.pending.pop_front();
        }

        let state = State {
            pose,
            percepts: &now.percepts,
            task,
            explored: &robot.explored,
            home: robot.home,
            delivered: robot.delivered,
            returned: robot.searched
                && task.is_some_and(|t| {
                    !t.search.contains(pose.x, pose.y) && !t.destination.contains(pose.x, pose.y)
                }),
            drift_margin_m: margin_m,
        };
        let commands = Hypothesis::ALL.map(|h| params.inverse(h, &state));
        robot.pending.push_back(Pending {
            t_ns,
            pose,
            commands,
        });
    }
}

impl Step for Hammer {
    type In = Perceived;
    type Out = Coherence;

    fn step(&mut self, _time: u64, record: Perceived, out: &mut Vec<Coherence>) {
        self.observe(record, out);
    }

    fn sort(records: &mut [Perceived]) {
        records.sort_by(|a, b| (a.pose.t_ns, &a.pose.robot).cmp(&(b.pose.t_ns, &b.pose.robot)));
    }
}
