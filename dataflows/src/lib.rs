//! jointplan's pipelines: observations to incrementally revised joint action plans.
//!
//! [`pipeline::build`] wires the operators of `jointplan-operators` onto a timely
//! stream; [`run::run`] drives it over any source of observations, on one or more
//! workers, and returns the plan, its revisions and the reconciled record counts.
//!
//! ```
//! use jointplan_dataflows::run::{run, RunOptions, SourceItem};
//! use jointplan_schemas::{Observation, Pose2};
//!
//! let source = (0..20).map(|k| {
//!     let mut o = Observation::new("r1", 1_000_000_000 + k * 500_000_000);
//!     o.pose = Some(Pose2::new(0.1 * k as f64, 0.0, 0.0));
//!     SourceItem::Observation(o)
//! });
//! let out = run(source, RunOptions::default()).unwrap();
//! assert_eq!(out.counts.read(), 20);
//! assert_eq!(out.plan.robots, vec!["r1".to_string()]);
//! ```
#![warn(missing_docs)]

pub mod catch_up;
pub mod cluster;
pub mod config;
pub mod ingest;
mod names;
pub mod pipeline;
pub mod run;

pub use config::{Config, Invalid, InvalidConfig};

/// Errors of running a pipeline.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// Timely's cluster flags are wrong (a hostfile that cannot be read, too few
    /// addresses in it, `-p` outside the cluster).
    #[error("{message}")]
    Cluster {
        /// What is wrong, naming the flag or file.
        message: String,
    },
    /// This process could not set up its connections (its address cannot be bound).
    #[error("{process} could not start: {message}")]
    Start {
        /// `process P of N (ADDRESS)`, or `timely` outside a cluster.
        process: String,
        /// What timely said.
        message: String,
    },
    /// A worker failed.
    #[error("worker {worker} failed: {message}")]
    Worker {
        /// The worker's index in the whole cluster.
        worker: usize,
        /// Its panic message.
        message: String,
    },
    /// A parameter is out of its allowed range.
    #[error(transparent)]
    Config(#[from] InvalidConfig),
}
