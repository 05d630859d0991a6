//! HAMMER action recognition: five inverse–forward model pairs per robot, giving a
//! binary coherence per robot, tick and hypothesis.
//!
//! Inputs are `(Perceived, time)` exchanged by robot (the pact is `Pipeline` after the
//! exchange at validation). For each robot, the state at tick `k` (pose, short memory,
//! task map, explored cells) is handed to every inverse model; the forward model
//! predicts the pose at tick `k+1`, which is compared with the observed pose at `k+1`.
//! So the coherences of tick `k` come out at the timely time of tick `k+1`, carrying
//! `t_ns` of tick `k`; the last tick of a robot has no coherence. See [`models`] for
//! each model's preconditions, target and coherence test.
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

use std::collections::HashMap;

use jointplan_schemas::{Coherence, Hypothesis, Pose2, TaskMap};

pub use models::{ExploredGrid, HammerParams, State};

use crate::memory::Perceived;
use crate::ordered::Step;

#[derive(Debug)]
struct RobotHammer {
    previous: Perceived,
    explored: ExploredGrid,
    home: Pose2,
    delivered: bool,
}

/// The HAMMER operator state: per robot, the previous tick and what it explored.
#[derive(Debug)]
pub struct Hammer {
    params: HammerParams,
    task: Option<TaskMap>,
    robots: HashMap<String, RobotHammer>,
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

    /// Consumes the next tick of one robot, pushing the coherences of its previous tick.
    pub fn observe(&mut self, now: Perceived, out: &mut Vec<Coherence>) {
        let pose = now.pose.pose();
        let Some(robot) = self.robots.get_mut(&now.pose.robot) else {
            let mut explored = ExploredGrid::new(self.params.grid_cell_m);
            explored.observe(
                pose,
                self.params.explore_fov_rad,
                self.params.explore_range_m,
            );
            self.robots.insert(
                now.pose.robot.clone(),
                RobotHammer {
                    delivered: self.params.sees_delivery(&now.percepts, self.task.as_ref()),
                    previous: now,
                    explored,
                    home: pose,
                },
            );
            return;
        };
        let prev = &robot.previous;
        let dt_s = (now.pose.t_ns - prev.pose.t_ns) as f64 * 1e-9;
        let state = State {
            pose: prev.pose.pose(),
            percepts: &prev.percepts,
            task: self.task.as_ref(),
            explored: &robot.explored,
            home: robot.home,
            delivered: robot.delivered,
        };
        for h in Hypothesis::ALL {
            let coherent = self
                .params
                .inverse(h, &state)
                .is_some_and(|cmd| self.params.coherent(state.pose, cmd, pose, dt_s));
            out.push(Coherence {
                robot: prev.pose.robot.clone(),
                t_ns: prev.pose.t_ns,
                hypothesis: h,
                coherent,
            });
        }
        robot.explored.observe(
            pose,
            self.params.explore_fov_rad,
            self.params.explore_range_m,
        );
        robot.delivered |= self.params.sees_delivery(&now.percepts, self.task.as_ref());
        robot.previous = now;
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
