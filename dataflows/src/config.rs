//! Every parameter of the plan pipeline, in one serialisable struct.
//!
//! The defaults are those of the design: `N_T = 100`, `N_S = 8`, `σ_T = 0.1`,
//! re-clustering every 5 s of event time, a 3 s object memory, `SEESBOX` and
//! `SEESROBOT` of importance 1. Reconstructed choices are named fields of the operator
//! parameter structs; the CLI loads overrides from a TOML or JSON file and flags, and
//! prints the whole struct in its run summary.

use jointplan_operators::events::EventTable;
use jointplan_operators::hammer::HammerParams;
use jointplan_operators::memory::MemoryParams;
use jointplan_operators::odometry::OdometryParams;
use jointplan_operators::plan::coupling::CouplingParams;
use jointplan_operators::segment::SegmentParams;
use jointplan_schemas::TaskMap;
use serde::{Deserialize, Serialize};

/// The pipeline's parameters.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Config {
    /// Odometry.
    pub odometry: OdometryParams,
    /// Short memory of objects.
    pub memory: MemoryParams,
    /// The event table.
    pub events: EventTable,
    /// HAMMER models.
    pub hammer: HammerParams,
    /// Resampling, affinity, clustering and step segmentation.
    pub segment: SegmentParams,
    /// When overlapping steps of one cluster are a joint action.
    pub coupling: CouplingParams,
    /// The task's a priori map (base, search area, destination), when known.
    pub task: Option<TaskMap>,
    /// Records later than this behind the latest time seen are rejected as late, ms.
    pub allowed_lateness_ms: u64,
}
