//! Record types of jointplan, with serde and Arrow schemas and sans-I/O decoding.
//!
//! One [`Observation`] is what a robot logs at one time: odometry pose, motor command,
//! joystick input, detections, laser and sonar. The pipeline derives [`PoseRecord`],
//! [`Percept`], [`Event`], [`Coherence`], [`Assignment`] and [`PlanStep`] from it. Every
//! type has serde (JSON) and an Arrow schema ([`ArrowRecord`]); time stamps are always
//! integer nanoseconds since the Unix epoch.
//!
//! This crate does no I/O: [`decode::observation_from_json`] takes bytes.
//!
//! ```
//! use jointplan_schemas::{ArrowRecord, Observation, Pose2};
//!
//! let mut obs = Observation::new("r1", 1_000_000_000);
//! obs.pose = Some(Pose2::new(1.0, 2.0, 0.5));
//! let batch = Observation::to_record_batch(&[obs.clone()]).unwrap();
//! assert_eq!(Observation::from_record_batch(&batch).unwrap(), vec![obs]);
//! ```
#![warn(missing_docs)]

pub mod arrow;
#[cfg(test)]
mod arrow_layout;
mod coalitions;
pub mod compact;
pub mod decode;
mod entity;
pub mod live;
pub mod plan;
pub mod records;
pub mod reject;
pub mod rng;
mod robot;

pub use crate::arrow::{ArrowRecord, RECORD_KEY, SCHEMA_VERSION, SCHEMA_VERSION_KEY};
pub use crate::entity::{EntityId, EntityNames};
pub use crate::plan::LivePlan;
pub use crate::records::{
    Area, Assignment, Coalition, Coherence, Command, Confidence, Detection, Event, Hypothesis,
    JointEvidence, Joystick, Measurement, ObjectKind, Observation, Percept, Plan, PlanStep, Pose2,
    PoseRecord, Revision, TaskMap,
};
pub use crate::reject::{RejectCounts, RejectReason};
pub use crate::robot::{RobotId, RobotNames};

/// Errors of schema conversion and decoding.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// Arrow failed to build or read a batch.
    #[error(transparent)]
    Arrow(#[from] ::arrow::error::ArrowError),
    /// JSON did not parse as the record type.
    #[error("JSON decode failed: {0}")]
    Json(#[from] serde_json::Error),
    /// A batch lacks a column (or a struct column a field, named `column.field`).
    #[error("column `{column}` is missing")]
    MissingColumn {
        /// The column's name.
        column: String,
    },
    /// A column has another Arrow type than the schema's.
    #[error("column `{column}` has type {found}, expected {expected}")]
    WrongType {
        /// The column's name (`column.field` for a field of a struct column).
        column: String,
        /// The type of the schema.
        expected: String,
        /// The type found.
        found: String,
    },
    /// A required value is null.
    #[error("column `{column}` is null")]
    NullValue {
        /// The column's name (`column.field` for a field of a struct column).
        column: String,
    },
    /// A string names no known variant.
    #[error("unknown {what} `{value}`")]
    UnknownVariant {
        /// What was being parsed.
        what: &'static str,
        /// The string found.
        value: String,
    },
    /// Values that do not fit together, e.g. list columns of different lengths.
    #[error("{what}")]
    Invalid {
        /// What is wrong.
        what: &'static str,
    },
    /// Values that do not convert between Arrow and the row type (what `serde_arrow`
    /// reports, e.g. a null list item, or a string that names no variant of an enum).
    #[error("{message}")]
    Convert {
        /// What failed, with the column path where known.
        message: String,
    },
    /// One row of a batch does not convert; the batch's other rows may.
    #[error("row {row}: {error}")]
    Row {
        /// The row's index in its batch (or file, where the reader says so).
        row: usize,
        /// Why the row does not convert.
        error: Box<Error>,
    },
    /// The data was written with another schema version.
    #[error("schema version {found} found, this build reads version {expected}")]
    VersionMismatch {
        /// Version found in the metadata.
        found: String,
        /// Version this build reads.
        expected: &'static str,
    },
}

impl Error {
    /// A `serde_arrow` error as this crate's.
    pub(crate) fn convert(e: serde_arrow::Error) -> Self {
        let message = e.to_string();
        let message = message.strip_prefix("Error: ").unwrap_or(&message);
        Error::Convert {
            message: message.to_string(),
        }
    }

    /// The reason to count a record rejected for when this error is about its row alone.
    /// It names no row, so that every row that fails the same way counts under one reason.
    pub fn reject_reason(&self) -> RejectReason {
        match self {
            Error::Row { error, .. } => error.reject_reason(),
            Error::UnknownVariant {
                what: "object kind",
                value,
            } => RejectReason::UnknownObjectKind {
                kind: value.clone(),
            },
            Error::NullValue { .. }
            | Error::UnknownVariant { .. }
            | Error::Invalid { .. }
            | Error::Convert { .. } => RejectReason::Malformed {
                what: self.to_string(),
            },
            _ => RejectReason::Decode,
        }
    }
}

/// Result with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
