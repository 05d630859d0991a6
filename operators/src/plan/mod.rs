//! Builds the joint action plan from segments and confidences, and emits each change
//! as a revision.
//!
//! Inputs are two differential collections, both exchanged to worker 0 (the plan is
//! small and needs the view of every robot): assignments `((robot, t_ns), segment)` and
//! confidences `((segment, hypothesis), count)`. Updates are stashed by time; once the
//! frontier of both inputs has passed a time `t`, its updates are applied, the plan is
//! rebuilt and compared with the previous one, and a [`Revision`](jointplan_schemas::Revision) with the steps
//! retracted and added is emitted at `t` (none when nothing changed). So the revision
//! at `t` is the plan of every observation up to `t`.
//!
//! Plan rules: per robot, steps are its segments in time order; a step ends where the
//! next begins (the last ends at the robot's last observation), so steps never overlap
//! and cover the robot's observed span, except where the robot was silent for longer
//! than the plan's maximum gap (it left and came back): there the step before ends at
//! its last observation, and no step spans the silence. Each step's action is the hypothesis with the
//! highest confidence; consecutive steps of one robot with the same action and
//! cluster are one step. Steps of different robots in one cluster that overlap in
//! time are joint actions (`joint_with`, with their [`JointEvidence`](jointplan_schemas::JointEvidence)) when the robots
//! are physically coupled over the overlap ([`coupling`]): for that the plan also
//! takes each robot tick's [`Motion`](coupling::Motion) (pose, speed, the remembered object it is at).
//!
//! # Examples
//!
//! ```
//! use jointplan_operators::plan::PlanState;
//! use jointplan_schemas::{Hypothesis, RobotId};
//!
//! let mut state = PlanState::default();
//! let r1 = RobotId(0);
//! state.name(r1, "r1");
//! let seg = (r1, 0i64, 3u32);
//! state.assign((r1, 0), seg, 1);
//! state.assign((r1, 500), seg, 1);
//! state.count((seg, Hypothesis::Search), 2, 1);
//! let plan = state.plan();
//! assert_eq!(plan.steps[0].robot, "r1");
//! assert_eq!(plan.steps[0].action, Hypothesis::Search);
//! assert_eq!((plan.steps[0].start_ns, plan.steps[0].end_ns), (0, 500));
//! ```

pub mod coupling;
mod evidence;
mod operator;
mod state;
mod steps;

pub use operator::{build_plan, PlanInput};
pub use state::{PlanState, DEFAULT_MAX_GAP_MS};

use jointplan_schemas::Hypothesis;

use crate::segment::SegKey;

/// A confidence update as a differential `(data, time, diff)` triple.
pub type CountTriple = (((SegKey, Hypothesis), isize), u64, isize);
