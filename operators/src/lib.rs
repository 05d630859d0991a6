//! jointplan's dataflow operators, and the spectral clustering kernels they wrap.
//!
//! An observation meets the operators in this order: [`validate`] (checks, counted
//! rejections), [`odometry`] (pose from the log or from integrated commands),
//! [`memory`] (world-frame objects remembered for a while), [`events`] (what is seen
//! becomes `SEESBOX`, `SEESROBOT`, ...), [`hammer`] (five inverse–forward model pairs
//! and their binary coherence), [`segment`] (resampling, affinity and [`spectral`]
//! clustering into plan steps), [`confidence`] (incremental counts per step and
//! hypothesis) and [`plan`] (the plan and its revisions).
//!
//! Per-robot operators are [`ordered::Step`] state machines run in timestamp order:
//!
//! ```
//! use jointplan_operators::odometry::{Odometry, OdometryParams};
//! use jointplan_schemas::{Command, Observation, RobotId};
//!
//! let mut odometry = Odometry::new(OdometryParams::default());
//! let mut obs = Observation::new("r1", 0);
//! obs.command = Some(Command { v: 0.5, omega: 0.0 });
//! let pose = odometry.pose_of(RobotId(0), &obs);
//! assert_eq!((pose.x, pose.v), (0.0, 0.5));
//! ```
#![warn(missing_docs)]

pub mod confidence;
pub mod events;
pub mod hammer;
pub mod memory;
pub mod odometry;
pub mod ordered;
pub mod plan;
pub mod resample;
pub mod segment;
pub mod shared;
pub mod spectral;
pub mod stash;
pub mod validate;
