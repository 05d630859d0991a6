//! The input log: every message `serve` receives, accepted or rejected, and every
//! token change, appended to an MCAP file as it arrives, so that nothing is lost.
//!
//! A message `serve` accepted goes on `/robots/<robot>/observation`, byte for byte as
//! it came, at its own time stamp as log time (so `jointplan replay LOG` reads the log
//! like any observation file); one it rejected goes on `/jointplan/rejected/<robot>`
//! (or `/jointplan/unknown_key` when its key names no robot), which readers of
//! observations skip; token changes go on `/jointplan/presence` (`{"robot", "up"}`).
//! The file's order is the order of arrival, and [`read_log`] reads it in that order,
//! so that a resumed server judges every message as the first one did. Messages
//! dropped because a robot's queue was full never reach the log. Chunks are small and finished every 50 ms, so after a crash
//! the file holds every message up to about 50 ms before it.
//! `serve --resume LOG` reads the complete prefix ([`read_log`]), and with
//! `--log LOG` writes it again, atomically, before it goes on appending.

use std::collections::HashMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use jointplan_dataflows::run::SourceItem;
use jointplan_schemas::decode::{
    OBSERVATION_ENCODING, OBSERVATION_JSON_SCHEMA, OBSERVATION_SCHEMA_ENCODING,
    OBSERVATION_SCHEMA_NAME,
};
use jointplan_schemas::TaskMap;
use mcap::records::MessageHeader;
use mcap::{WriteOptions, Writer};
use serde::{Deserialize, Serialize};

use super::ingest::Ingest;
use super::keys::FleetKeys;

/// Topic of messages whose key names no robot.
const UNKNOWN_KEY_TOPIC: &str = "/jointplan/unknown_key";
/// Prefix of the topics of rejected messages, by robot.
const REJECTED_PREFIX: &str = "/jointplan/rejected/";
/// Topic of token changes.
const PRESENCE_TOPIC: &str = "/jointplan/presence";
/// Chunks are finished at this size or after [`FLUSH_EVERY`], whichever comes first.
const CHUNK_BYTES: u64 = 64 * 1024;
/// The longest a received message stays only in memory (a chunk is finished at the
/// first housekeeping pass after this; a small chunk costs tens of bytes).
const FLUSH_EVERY: Duration = Duration::from_millis(50);

/// One entry of the log.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum LogEntry {
    /// A message as received, with the robot its key names (if any).
    Message {
        /// Robot named by the key.
        robot: Option<String>,
        /// The payload's bytes.
        payload: Vec<u8>,
    },
    /// A robot's token appeared (`up`) or went away.
    Presence {
        /// Robot.
        robot: String,
        /// Appeared.
        up: bool,
    },
}

#[derive(Serialize, Deserialize)]
struct PresenceBody {
    robot: String,
    up: bool,
}

/// An MCAP input log being written.
pub struct InputLog {
    path: PathBuf,
    writer: Option<Writer<BufWriter<File>>>,
    schema: u16,
    channels: HashMap<String, u16>,
    sequence: u32,
    /// Log time of entries without a time stamp of their own: the latest accepted one.
    latest_ns: u64,
    partial: Option<PathBuf>,
    last_flush: Instant,
    failed: bool,
}

impl std::fmt::Debug for InputLog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("InputLog")
            .field("path", &self.path)
            .finish()
    }
}

impl InputLog {
    /// Starts the log beside `path` (`.mcap.partial`); [`InputLog::commit`] moves it to
    /// `path`, so that a log being resumed is replaced only once its entries have been
    /// written again.
    pub fn create(path: &Path, keys: &FleetKeys, task: Option<&TaskMap>) -> anyhow::Result<Self> {
        let partial = path.with_extension("mcap.partial");
        let file = File::create(&partial)
            .with_context(|| format!("cannot create the input log {}", partial.display()))?;
        let mut writer = WriteOptions::new()
            .profile("jointplan")
            .library(concat!("jointplan-app/", env!("CARGO_PKG_VERSION")))
            .compression(None)
            .chunk_size(Some(CHUNK_BYTES))
            .create(BufWriter::new(file))
            .with_context(|| format!("cannot write the input log {}", partial.display()))?;
        writer
            .write_metadata(&mcap::records::Metadata {
                name: "jointplan.input_log".into(),
                metadata: [("fleet".to_string(), keys.fleet().to_string())].into(),
            })
            .with_context(|| format!("cannot write the input log {}", partial.display()))?;
        // The task map, as in any observation file: `jointplan replay LOG` reads it.
        if let Some(task) = task {
            let metadata = jointplan_io::mcap::task_metadata(task)?;
            writer
                .write_metadata(&metadata)
                .with_context(|| format!("cannot write the input log {}", partial.display()))?;
        }
        let schema = writer
            .add_schema(
                OBSERVATION_SCHEMA_NAME,
                OBSERVATION_SCHEMA_ENCODING,
                OBSERVATION_JSON_SCHEMA.as_bytes(),
            )
            .with_context(|| format!("cannot write the input log {}", partial.display()))?;
        Ok(Self {
            path: path.to_path_buf(),
            writer: Some(writer),
            schema,
            channels: HashMap::new(),
            sequence: 0,
            latest_ns: 0,
            partial: Some(partial),
            last_flush: Instant::now(),
            failed: false,
        })
    }

    /// Flushes what is written and moves the file to its path.
    pub fn commit(&mut self) -> anyhow::Result<()> {
        let Some(partial) = self.partial.take() else {
            return Ok(());
        };
        if let Some(w) = &mut self.writer {
            w.flush()
                .with_context(|| format!("cannot write the input log {}", partial.display()))?;
        }
        std::fs::rename(&partial, &self.path).with_context(|| {
            format!(
                "cannot move the input log {} to {}",
                partial.display(),
                self.path.display()
            )
        })
    }

    fn channel(&mut self, topic: &str) -> Option<u16> {
        if let Some(&id) = self.channels.get(topic) {
            return Some(id);
        }
        let schema = topic.starts_with("/robots/").then_some(self.schema);
        let id = self
            .writer
            .as_mut()?
            .add_channel(
                schema.unwrap_or(0),
                topic,
                OBSERVATION_ENCODING,
                &Default::default(),
            )
            .ok()?;
        self.channels.insert(topic.to_string(), id);
        Some(id)
    }

    /// Appends `entry`; `accepted_t_ns` is the time stamp of a message `serve`
    /// accepted, `None` for one it rejected.
    pub fn append(&mut self, entry: &LogEntry, accepted_t_ns: Option<i64>) {
        let (topic, body) = match entry {
            LogEntry::Message {
                robot: Some(r),
                payload,
            } => match accepted_t_ns {
                Some(_) => (format!("/robots/{r}/observation"), payload.clone()),
                None => (format!("{REJECTED_PREFIX}{r}"), payload.clone()),
            },
            LogEntry::Message {
                robot: None,
                payload,
            } => (UNKNOWN_KEY_TOPIC.to_string(), payload.clone()),
            LogEntry::Presence { robot, up } => (
                PRESENCE_TOPIC.to_string(),
                serde_json::to_vec(&PresenceBody {
                    robot: robot.clone(),
                    up: *up,
                })
                .unwrap_or_default(),
            ),
        };
        let log_time = match accepted_t_ns.and_then(|t| u64::try_from(t).ok()) {
            Some(t) => {
                self.latest_ns = self.latest_ns.max(t);
                t
            }
            None => self.latest_ns,
        };
        let Some(channel_id) = self.channel(&topic) else {
            self.fail("cannot add a channel");
            return;
        };
        self.sequence = self.sequence.wrapping_add(1);
        let header = MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time,
            publish_time: log_time,
        };
        let written = self
            .writer
            .as_mut()
            .map(|w| w.write_to_known_channel(&header, &body));
        if let Some(Err(e)) = written {
            self.fail(&e.to_string());
        }
    }

    fn fail(&mut self, what: &str) {
        if !self.failed {
            eprintln!(
                "jointplan serve: the input log {} failed: {what}; logging stops",
                self.path.display()
            );
        }
        self.failed = true;
        self.writer = None;
    }

    /// Finishes the current chunk if the last was finished a second ago or more.
    pub fn flush_if_due(&mut self) {
        if self.last_flush.elapsed() < FLUSH_EVERY {
            return;
        }
        self.last_flush = Instant::now();
        if let Some(Err(e)) = self.writer.as_mut().map(|w| w.flush()) {
            self.fail(&e.to_string());
        }
    }

    /// Writes the summary and closes the file.
    pub fn close(mut self) {
        if let Err(e) = self.commit() {
            self.fail(&format!("{e:#}"));
        }
        if let Some(Err(e)) = self.writer.as_mut().map(|w| w.finish()) {
            self.fail(&e.to_string());
        }
    }
}

/// The entries of a log, up to the first record that is not complete (a log whose
/// writer was killed ends mid-chunk).
pub fn read_log(path: &Path) -> anyhow::Result<Vec<LogEntry>> {
    let bytes = std::fs::read(path)
        .with_context(|| format!("cannot read the input log {}", path.display()))?;
    let stream = mcap::MessageStream::new(&bytes)
        .with_context(|| format!("{} is not an MCAP file", path.display()))?;
    let mut entries = Vec::new();
    for message in stream {
        let Ok(m) = message else { break };
        let topic = m.channel.topic.as_str();
        if topic == PRESENCE_TOPIC {
            if let Ok(p) = serde_json::from_slice::<PresenceBody>(&m.data) {
                entries.push(LogEntry::Presence {
                    robot: p.robot,
                    up: p.up,
                });
            }
        } else if topic == UNKNOWN_KEY_TOPIC {
            entries.push(LogEntry::Message {
                robot: None,
                payload: m.data.into_owned(),
            });
        } else if let Some(robot) = topic
            .strip_prefix("/robots/")
            .and_then(|t| t.strip_suffix("/observation"))
            .or_else(|| topic.strip_prefix(REJECTED_PREFIX))
        {
            entries.push(LogEntry::Message {
                robot: Some(robot.to_string()),
                payload: m.data.into_owned(),
            });
        }
    }
    Ok(entries)
}

/// Runs one entry through `ingest`, as if it came at `now`, appending the items for
/// the dataflow to `out`; returns the time stamp of a message it accepted.
pub fn feed(
    entry: &LogEntry,
    ingest: &mut Ingest,
    now: Instant,
    out: &mut Vec<SourceItem>,
) -> Option<i64> {
    match entry {
        LogEntry::Message { robot, payload } => {
            let decoded = Ingest::decode(robot.as_deref(), payload);
            feed_decoded(robot.as_deref(), decoded, ingest, now, out)
        }
        LogEntry::Presence { robot, up: true } => {
            ingest.join(robot, now, out);
            None
        }
        LogEntry::Presence { robot, up: false } => {
            ingest.leave(robot, now, out);
            None
        }
    }
}

/// [`feed`] of a message already through [`Ingest::decode`] (on the thread that
/// received it).
pub fn feed_decoded(
    robot: Option<&str>,
    decoded: Result<jointplan_schemas::Observation, jointplan_schemas::RejectReason>,
    ingest: &mut Ingest,
    now: Instant,
    out: &mut Vec<SourceItem>,
) -> Option<i64> {
    let before = out.len();
    ingest.decoded(robot, decoded, now, out);
    match out.get(before) {
        Some(SourceItem::Observation(o)) => Some(o.t_ns),
        _ => None,
    }
}
