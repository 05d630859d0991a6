//! The live service's wire: its key space ([`keys`]) and the JSON messages of its plan
//! channels (`jointplan/<fleet>/plan/…`).

pub mod keys;

use crate::{Plan, PlanStep};
use serde::{Deserialize, Serialize};

/// One revision on `plan/revisions`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RevisionMessage {
    /// Number of this revision: 1, 2, 3, … without gaps.
    pub seq: u64,
    /// The event time this revision completes, ns: the plan of every observation up
    /// to it.
    pub frontier_ns: i64,
    /// Event time of the revision, ns.
    pub t_ns: i64,
    /// Steps no longer in the plan.
    pub retracted: Vec<PlanStep>,
    /// Steps new in the plan.
    pub added: Vec<PlanStep>,
}

/// A progress marker on `plan/progress`: no revision below `frontier_ns` will come.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProgressMessage {
    /// The last revision published so far.
    pub seq: u64,
    /// The output frontier, ns.
    pub frontier_ns: i64,
    /// The run is over: no revision will come at all.
    #[serde(default)]
    pub complete: bool,
}

/// The answer of the `plan/snapshot` queryable.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SnapshotMessage {
    /// The last revision this plan includes.
    pub seq: u64,
    /// The output frontier when it was taken, ns.
    pub frontier_ns: i64,
    /// The run was over when it was taken: no revision will follow.
    #[serde(default)]
    pub complete: bool,
    /// The plan, as in `plan.json`.
    pub plan: Plan,
    /// Robots joining and leaving so far.
    #[serde(default)]
    pub presence: Vec<PresenceEvent>,
}

/// A robot joining or leaving the fleet.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct PresenceEvent {
    /// Robot id.
    pub robot: String,
    /// `join` or `leave`.
    pub event: Presence,
    /// Event time, ns: a join at the robot's first observation after it (or the
    /// frontier when it joined, before it sent any), a leave at its last observation.
    pub t_ns: Option<i64>,
    /// Why a robot left: its token went away, or it was silent for the idle timeout.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cause: Option<String>,
}

/// Joining or leaving.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Presence {
    /// The robot came up.
    Join,
    /// The robot went away.
    Leave,
}
