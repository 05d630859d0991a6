//! MCAP files of observations: one channel per robot, JSON messages, log time = `t_ns`.
//!
//! [`McapObservationWriter`] writes them; [`McapObservationReader`] reads them back in
//! log-time order with bounded memory, from indexed files through the summary and from
//! files without one (or damaged ones) through a streaming scan. See the reader's docs for
//! how ordering, time limits and damage are handled.
//!
//! Layout of a file written here:
//!
//! | what | value |
//! |---|---|
//! | profile | [`PROFILE`] |
//! | schema | [`OBSERVATION_SCHEMA_NAME`], encoding [`OBSERVATION_SCHEMA_ENCODING`], the JSON Schema |
//! | channel per robot | topic `/robots/<id>/observation` ([`observation_topic`]), message encoding [`OBSERVATION_ENCODING`] |
//! | message | JSON of one [`Observation`]; log time = publish time = `t_ns` |
//! | metadata | [`TASK_METADATA_NAME`] with key [`TASK_METADATA_KEY`] = JSON of the [`TaskMap`](jointplan_schemas::TaskMap) |
//! | chunks | zstd, about 1 MiB each, with message indexes, chunk indexes and statistics |

mod file;
mod reader;
mod writer;

pub use reader::McapObservationReader;
pub use writer::{task_metadata, McapCompression, McapObservationWriter, McapWriteOptions};

pub(crate) use file::{McapFile, Scan};

use jointplan_schemas::decode::{
    OBSERVATION_ENCODING, OBSERVATION_SCHEMA_ENCODING, OBSERVATION_SCHEMA_NAME,
};
use jointplan_schemas::{Observation, RejectReason};

use crate::ros2::{MessageType, TopicPatterns, CDR_ENCODING};
use crate::{Error, Result};

/// Profile written to the MCAP header of observation files.
pub const PROFILE: &str = "jointplan";
/// Name of the metadata record that holds the task map.
pub const TASK_METADATA_NAME: &str = "jointplan.task";
/// Key, inside [`TASK_METADATA_NAME`], whose value is the task map's JSON.
pub const TASK_METADATA_KEY: &str = "json";
/// Key, inside [`TASK_METADATA_NAME`], holding the CRC-32 (IEEE) of the JSON as 8 hex
/// digits. Metadata records have no CRC of their own; readers check this one when present.
pub const TASK_METADATA_CRC_KEY: &str = "crc32";

/// CRC-32 (IEEE 802.3, as zlib and MCAP use) of `bytes`.
pub(crate) fn crc32(bytes: &[u8]) -> u32 {
    !bytes.iter().fold(!0u32, |crc, &b| {
        CRC_TABLE[usize::from((crc as u8) ^ b)] ^ (crc >> 8)
    })
}

const CRC_TABLE: [u32; 256] = {
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut crc = i as u32;
        let mut bit = 0;
        while bit < 8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
            bit += 1;
        }
        table[i] = crc;
        i += 1;
    }
    table
};

const TOPIC_PREFIX: &str = "/robots/";
const TOPIC_SUFFIX: &str = "/observation";

/// The topic of a robot's observation channel: `/robots/<id>/observation`.
pub fn observation_topic(robot: &str) -> String {
    format!("{TOPIC_PREFIX}{robot}{TOPIC_SUFFIX}")
}

/// The robot id of an observation topic, if `topic` is one (`/robots/<id>/observation`, with
/// a non-empty id that holds no `/`).
pub fn robot_from_topic(topic: &str) -> Option<&str> {
    let id = topic
        .strip_prefix(TOPIC_PREFIX)?
        .strip_suffix(TOPIC_SUFFIX)?;
    (!id.is_empty() && !id.contains('/')).then_some(id)
}

/// Which part of a file to read.
///
/// The range is half-open: a record is read when `start_ns <= t_ns < end_ns`; a missing bound
/// is open. MCAP log times cannot be negative, so a negative start reads from the beginning.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ReadOptions {
    /// First time to read, ns (inclusive).
    pub start_ns: Option<i64>,
    /// Time to stop before, ns (exclusive).
    pub end_ns: Option<i64>,
}

impl ReadOptions {
    /// Everything in the file.
    pub fn all() -> Self {
        Self::default()
    }

    /// Records with `start_ns <= t_ns < end_ns`.
    pub fn between(start_ns: i64, end_ns: i64) -> Self {
        Self {
            start_ns: Some(start_ns),
            end_ns: Some(end_ns),
        }
    }

    /// Checks the range and turns it into unsigned log-time bounds.
    pub(crate) fn bounds(&self) -> Result<TimeBounds> {
        if let (Some(start_ns), Some(end_ns)) = (self.start_ns, self.end_ns) {
            if end_ns < start_ns {
                return Err(Error::InvalidRange { start_ns, end_ns });
            }
        }
        Ok(TimeBounds {
            start: self.start_ns.map_or(0, clamp_to_u64),
            end: self.end_ns.map(clamp_to_u64),
        })
    }

    /// Whether a signed time stamp lies in the range.
    pub(crate) fn contains_ns(&self, t_ns: i64) -> bool {
        self.start_ns.is_none_or(|s| t_ns >= s) && self.end_ns.is_none_or(|e| t_ns < e)
    }
}

fn clamp_to_u64(t: i64) -> u64 {
    u64::try_from(t).unwrap_or(0)
}

/// A half-open range of MCAP log times `[start, end)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct TimeBounds {
    pub start: u64,
    pub end: Option<u64>,
}

impl TimeBounds {
    /// Whether a log time is in the range.
    pub fn contains(&self, t: u64) -> bool {
        t >= self.start && self.end.is_none_or(|e| t < e)
    }

    /// Whether any time in the closed interval `[first, last]` is in the range.
    pub fn overlaps(&self, first: u64, last: u64) -> bool {
        last >= self.start && self.end.is_none_or(|e| first < e)
    }
}

/// One record read from a source: an observation, or a rejection with its reason.
#[derive(Clone, Debug, PartialEq)]
pub enum Item {
    /// A decoded and checked observation.
    Observation(Observation),
    /// A record on an observation channel (or a row) that was not accepted.
    Rejected {
        /// Why it was rejected.
        reason: RejectReason,
        /// The channel's topic (for Arrow and Parquet rows: the robot's observation topic,
        /// empty if the row's robot cannot be read).
        topic: String,
        /// The record's log time, ns (for rows: `t_ns`, or 0 if negative or unreadable).
        log_time_ns: u64,
    },
}

/// A channel a reader does not understand, and how many of its messages it skipped.
///
/// Skipped messages are not observation records: they are neither accepted nor rejected.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SkippedChannel {
    /// The channel's topic.
    pub topic: String,
    /// The channel's schema name (empty without a schema).
    pub schema_name: String,
    /// The channel's schema encoding (empty without a schema).
    pub schema_encoding: String,
    /// The channel's message encoding.
    pub message_encoding: String,
    /// Messages skipped on it so far (all of them once the reader is exhausted), within the
    /// time range read.
    pub messages: u64,
    /// Why it is skipped.
    pub reason: String,
}

/// A channel as a file declares it, with its schema resolved.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct ChannelDef {
    pub id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub schema_name: Option<String>,
    pub schema_encoding: Option<String>,
}

/// What a channel carries, for a reader.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) enum ChannelKind {
    /// jointplan's JSON observations of one robot.
    Observations { robot: String },
    /// ROS 2 CDR messages of one robot, of a type jointplan reads.
    Ros2 { robot: String, ty: MessageType },
}

impl ChannelKind {
    pub fn robot(&self) -> &str {
        match self {
            ChannelKind::Observations { robot } | ChannelKind::Ros2 { robot, .. } => robot,
        }
    }
}

impl ChannelDef {
    /// What this channel carries (the robot of a ROS 2 topic by `patterns`), or why it
    /// carries nothing a reader takes.
    pub fn classify(&self, patterns: &TopicPatterns) -> std::result::Result<ChannelKind, String> {
        if let Some(ty) = self
            .schema_name
            .as_deref()
            .and_then(MessageType::from_schema_name)
        {
            if self.message_encoding != CDR_ENCODING {
                return Err(format!(
                    "message encoding `{}` is not `{CDR_ENCODING}`, the only one read for {ty}",
                    self.message_encoding
                ));
            }
            return match patterns.robot(&self.topic) {
                Some(robot) => Ok(ChannelKind::Ros2 {
                    robot: robot.to_string(),
                    ty,
                }),
                None => Err(format!(
                    "{ty} topic matches no topic pattern ({patterns}) naming its robot"
                )),
            };
        }
        let Some(robot) = robot_from_topic(&self.topic) else {
            let ros = self.message_encoding == CDR_ENCODING
                || self
                    .schema_encoding
                    .as_deref()
                    .is_some_and(|e| e.starts_with("ros"));
            return Err(match (&self.schema_name, ros) {
                (Some(name), true) => {
                    let read: Vec<&str> =
                        MessageType::ALL.iter().map(|t| t.schema_name()).collect();
                    format!(
                        "ROS 2 type `{name}` (message encoding `{}`) is not one jointplan \
                         reads ({})",
                        self.message_encoding,
                        read.join(", ")
                    )
                }
                _ => format!("topic is not of the form {TOPIC_PREFIX}<id>{TOPIC_SUFFIX}"),
            });
        };
        if self.message_encoding != OBSERVATION_ENCODING {
            return Err(format!(
                "message encoding `{}` is not `{OBSERVATION_ENCODING}`",
                self.message_encoding
            ));
        }
        match (&self.schema_name, &self.schema_encoding) {
            (Some(name), Some(encoding))
                if name == OBSERVATION_SCHEMA_NAME && encoding == OBSERVATION_SCHEMA_ENCODING =>
            {
                Ok(ChannelKind::Observations {
                    robot: robot.to_string(),
                })
            }
            (Some(name), Some(encoding)) => Err(format!(
                "schema `{name}` ({encoding}) is not `{OBSERVATION_SCHEMA_NAME}` \
                 ({OBSERVATION_SCHEMA_ENCODING})"
            )),
            _ => Err("channel has no schema".to_string()),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests may unwrap")]
mod tests {
    use super::*;

    #[test]
    fn crc32_matches_the_standard_check_value() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }

    #[test]
    fn topics_round_trip_and_reject_odd_ids() {
        assert_eq!(observation_topic("r1"), "/robots/r1/observation");
        assert_eq!(robot_from_topic("/robots/r1/observation"), Some("r1"));
        assert_eq!(robot_from_topic("/robots//observation"), None);
        assert_eq!(robot_from_topic("/robots/a/b/observation"), None);
        assert_eq!(robot_from_topic("/rosout"), None);
    }

    #[test]
    fn bounds_are_half_open_and_checked() {
        let b = ReadOptions::between(10, 20).bounds().unwrap();
        assert!(b.contains(10) && b.contains(19) && !b.contains(20) && !b.contains(9));
        assert!(b.overlaps(0, 10) && b.overlaps(19, 30) && !b.overlaps(20, 30));
        assert!(ReadOptions::between(5, 4).bounds().is_err());
        let neg = ReadOptions::between(-5, 3).bounds().unwrap();
        assert!(neg.contains(0));
        assert!(ReadOptions::all().bounds().unwrap().contains(u64::MAX));
    }
}
