//! Why a record was rejected, and counts of rejections by reason.

use std::collections::BTreeMap;
use std::fmt;

use serde::{Deserialize, Serialize};

/// The reason one input record was not accepted.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum RejectReason {
    /// The bytes did not decode as a record.
    Decode,
    /// A numeric field is NaN or infinite.
    NonFinite {
        /// Which field.
        field: String,
    },
    /// A robot's time stamp went backwards.
    TimeWentBackwards,
    /// A robot logged the same time stamp twice.
    DuplicateTimestamp,
    /// A detection names an object kind the pipeline does not know.
    UnknownObjectKind {
        /// The kind found.
        kind: String,
    },
    /// A barcode maps to no subject (MRCLAM).
    UnknownBarcode {
        /// The barcode.
        barcode: String,
    },
    /// The record came later than the allowed lateness.
    Late,
    /// A message on a channel the reader does not understand.
    UnknownChannel {
        /// Topic.
        topic: String,
    },
    /// A row of a text file could not be parsed.
    Malformed {
        /// What is wrong.
        what: String,
    },
    /// A CDR-encoded (ROS 2) message did not decode.
    Cdr {
        /// What is wrong, e.g. `message too short`.
        what: String,
    },
    /// A live message came on one robot's key but names another robot.
    RobotKeyMismatch,
    /// A live robot sent faster than it could be taken in: its bounded queue was full.
    QueueFull,
    /// A detection names an object whose [`EntityId`](crate::EntityId) another name
    /// already holds (a hash collision: the two would be one object).
    NameCollision {
        /// The name refused.
        name: String,
    },
    /// A detection brings a new name when the run already holds as many distinct names
    /// as it keeps (a bound on what a client sending ever new names can cost).
    TooManyNames {
        /// The bound.
        limit: usize,
    },
}

impl fmt::Display for RejectReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RejectReason::Decode => f.write_str("decode error"),
            RejectReason::NonFinite { field } => write!(f, "non-finite {field}"),
            RejectReason::TimeWentBackwards => f.write_str("time went backwards"),
            RejectReason::DuplicateTimestamp => f.write_str("duplicate time stamp"),
            RejectReason::UnknownObjectKind { kind } => write!(f, "unknown object kind `{kind}`"),
            RejectReason::UnknownBarcode { barcode } => write!(f, "unknown barcode {barcode}"),
            RejectReason::Late => f.write_str("later than allowed lateness"),
            RejectReason::UnknownChannel { topic } => write!(f, "unknown channel {topic}"),
            RejectReason::Malformed { what } => write!(f, "malformed: {what}"),
            RejectReason::Cdr { what } => write!(f, "CDR {what}"),
            RejectReason::RobotKeyMismatch => f.write_str("robot key does not match the payload"),
            RejectReason::QueueFull => f.write_str("input queue full (robot sent too fast)"),
            RejectReason::NameCollision { name } => {
                write!(f, "object name `{name}` has the id of another name")
            }
            RejectReason::TooManyNames { limit } => {
                write!(f, "a new name beyond the run's {limit} distinct names")
            }
        }
    }
}

/// Counts of records read, accepted and rejected by reason.
///
/// The invariant `read == accepted + rejected()` holds by construction: the only way
/// to change the counts is [`RejectCounts::accept`] and [`RejectCounts::reject`].
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RejectCounts {
    read: u64,
    accepted: u64,
    rejected: BTreeMap<String, u64>,
}

impl RejectCounts {
    /// Counts one accepted record.
    pub fn accept(&mut self) {
        self.read += 1;
        self.accepted += 1;
    }

    /// Counts one rejected record.
    pub fn reject(&mut self, reason: &RejectReason) {
        self.read += 1;
        *self.rejected.entry(reason.to_string()).or_default() += 1;
    }

    /// Adds another set of counts to this one.
    pub fn merge(&mut self, other: &RejectCounts) {
        self.read += other.read;
        self.accepted += other.accepted;
        for (k, v) in &other.rejected {
            *self.rejected.entry(k.clone()).or_default() += v;
        }
    }

    /// Records read.
    pub fn read(&self) -> u64 {
        self.read
    }

    /// Records accepted.
    pub fn accepted(&self) -> u64 {
        self.accepted
    }

    /// Records rejected, all reasons.
    pub fn rejected(&self) -> u64 {
        self.rejected.values().sum()
    }

    /// Rejections by reason.
    pub fn by_reason(&self) -> &BTreeMap<String, u64> {
        &self.rejected
    }
}

impl fmt::Display for RejectCounts {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "read {} = accepted {} + rejected {}",
            self.read,
            self.accepted,
            self.rejected()
        )?;
        for (reason, n) in &self.rejected {
            write!(f, "\n  rejected {n:>8}  {reason}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_reconcile() {
        let mut c = RejectCounts::default();
        c.accept();
        c.reject(&RejectReason::Decode);
        c.reject(&RejectReason::Decode);
        c.reject(&RejectReason::TimeWentBackwards);
        assert_eq!(c.read(), 4);
        assert_eq!(c.read(), c.accepted() + c.rejected());
        assert_eq!(c.by_reason()["decode error"], 2);
    }
}
