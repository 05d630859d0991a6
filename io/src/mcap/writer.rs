//! Writes observations to an MCAP file, one JSON channel per robot.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use jointplan_schemas::decode::{
    self, observation_to_json, OBSERVATION_ENCODING, OBSERVATION_JSON_SCHEMA,
    OBSERVATION_SCHEMA_ENCODING, OBSERVATION_SCHEMA_NAME,
};
use jointplan_schemas::{Observation, TaskMap};
use mcap::records::{MessageHeader, Metadata};
use mcap::{McapError, WriteOptions, Writer};

use super::{
    crc32, observation_topic, PROFILE, TASK_METADATA_CRC_KEY, TASK_METADATA_KEY, TASK_METADATA_NAME,
};
use crate::error::io_err;
use crate::{Error, Result};

/// Chunk compression of written MCAP files.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum McapCompression {
    /// Zstandard (the default).
    #[default]
    Zstd,
    /// LZ4 frames.
    Lz4,
    /// Uncompressed chunks.
    None,
}

/// How [`McapObservationWriter`] lays out a file. The default suits every use; the other
/// settings exist for tests and for tools that must produce unindexed files.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct McapWriteOptions {
    /// Target uncompressed chunk size in bytes.
    pub chunk_size_bytes: u64,
    /// Chunk compression.
    pub compression: McapCompression,
    /// Whether to write the summary section (statistics, chunk, metadata indexes, repeated
    /// schemas and channels) and message indexes. Without it, readers must scan the file.
    pub summary: bool,
}

impl Default for McapWriteOptions {
    fn default() -> Self {
        Self {
            chunk_size_bytes: WriteOptions::DEFAULT_CHUNK_SIZE,
            compression: McapCompression::Zstd,
            summary: true,
        }
    }
}

/// The metadata record that carries a task map in jointplan's MCAP files (JSON and
/// its CRC-32), as [`McapObservationWriter`] writes it and the reader checks it.
pub fn task_metadata(task: &TaskMap) -> serde_json::Result<Metadata> {
    let json = serde_json::to_string(task)?;
    Ok(Metadata {
        name: TASK_METADATA_NAME.to_string(),
        metadata: BTreeMap::from([
            (
                TASK_METADATA_CRC_KEY.to_string(),
                format!("{:08x}", crc32(json.as_bytes())),
            ),
            (TASK_METADATA_KEY.to_string(), json),
        ]),
    })
}

/// Writes [`Observation`]s to an MCAP file.
///
/// Each robot gets a channel `/robots/<id>/observation` (message encoding `json`, schema
/// `jointplan.Observation` in `jsonschema`), created on its first observation. Each message
/// is the observation's JSON, with log time = publish time = `t_ns`. Messages may come in any
/// time order; readers return them in log-time order.
///
/// ```no_run
/// use jointplan_io::mcap::McapObservationWriter;
/// use jointplan_schemas::Observation;
///
/// let mut writer = McapObservationWriter::create("demo.mcap", None)?;
/// writer.write(&Observation::new("r1", 1_000_000_000))?;
/// writer.finish()?;
/// # Ok::<(), jointplan_io::Error>(())
/// ```
pub struct McapObservationWriter {
    path: PathBuf,
    writer: Writer<BufWriter<File>>,
    /// Added with the first channel, so that the first chunk holds messages.
    schema_id: Option<u16>,
    channels: HashMap<String, (u16, u32)>,
    messages: u64,
}

impl McapObservationWriter {
    /// Creates (or truncates) `path` and writes the header, schema and task metadata.
    pub fn create(path: impl AsRef<Path>, task: Option<&TaskMap>) -> Result<Self> {
        Self::create_with_options(path, task, &McapWriteOptions::default())
    }

    /// Like [`create`](Self::create), with a chosen layout.
    pub fn create_with_options(
        path: impl AsRef<Path>,
        task: Option<&TaskMap>,
        options: &McapWriteOptions,
    ) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        let file = File::create(&path).map_err(io_err(&path))?;
        let mcap_err = |source| Error::McapWrite {
            path: path.clone(),
            source,
        };
        let compression = match options.compression {
            McapCompression::Zstd => Some(mcap::Compression::Zstd),
            McapCompression::Lz4 => Some(mcap::Compression::Lz4),
            McapCompression::None => None,
        };
        let mut write_options = WriteOptions::new()
            .profile(PROFILE)
            .library(concat!(
                "jointplan-io/",
                env!("CARGO_PKG_VERSION"),
                "; ",
                "mcap-rust"
            ))
            .compression(compression)
            .compression_threads(0)
            .chunk_size(Some(options.chunk_size_bytes.max(1)));
        if !options.summary {
            write_options = write_options
                .emit_summary_records(false)
                .emit_summary_offsets(false)
                .emit_message_indexes(false);
        }
        let mut writer = write_options
            .create(BufWriter::new(file))
            .map_err(mcap_err)?;
        if let Some(task) = task {
            let metadata = task_metadata(task).map_err(|source| Error::Task {
                path: path.clone(),
                name: TASK_METADATA_NAME.to_string(),
                source,
            })?;
            writer.write_metadata(&metadata).map_err(mcap_err)?;
        }
        Ok(Self {
            path,
            writer,
            schema_id: None,
            channels: HashMap::new(),
            messages: 0,
        })
    }

    fn mcap_err(&self, source: McapError) -> Error {
        Error::McapWrite {
            path: self.path.clone(),
            source,
        }
    }

    /// Writes one observation.
    ///
    /// Refuses (and writes nothing for) an observation with a negative time stamp, a robot
    /// id that is empty or holds `/`, or a NaN or infinite pose, command, joystick or
    /// detection: readers would reject it.
    pub fn write(&mut self, obs: &Observation) -> Result<()> {
        let log_time = u64::try_from(obs.t_ns).map_err(|_| Error::NegativeTime {
            robot: obs.robot.clone(),
            t_ns: obs.t_ns,
        })?;
        if obs.robot.is_empty() || obs.robot.contains('/') {
            return Err(Error::InvalidRobotId {
                robot: obs.robot.clone(),
            });
        }
        decode::check(obs).map_err(|reason| Error::InvalidObservation {
            robot: obs.robot.clone(),
            t_ns: obs.t_ns,
            reason,
        })?;
        let (channel_id, sequence) = match self.channels.get_mut(&obs.robot) {
            Some((id, seq)) => {
                *seq = seq.wrapping_add(1);
                (*id, *seq)
            }
            None => {
                let schema_id = match self.schema_id {
                    Some(id) => id,
                    None => {
                        let id = self
                            .writer
                            .add_schema(
                                OBSERVATION_SCHEMA_NAME,
                                OBSERVATION_SCHEMA_ENCODING,
                                OBSERVATION_JSON_SCHEMA.as_bytes(),
                            )
                            .map_err(|e| self.mcap_err(e))?;
                        self.schema_id = Some(id);
                        id
                    }
                };
                let metadata = BTreeMap::from([("robot".to_string(), obs.robot.clone())]);
                let id = self
                    .writer
                    .add_channel(
                        schema_id,
                        &observation_topic(&obs.robot),
                        OBSERVATION_ENCODING,
                        &metadata,
                    )
                    .map_err(|e| self.mcap_err(e))?;
                self.channels.insert(obs.robot.clone(), (id, 0));
                (id, 0)
            }
        };
        let header = MessageHeader {
            channel_id,
            sequence,
            log_time,
            publish_time: log_time,
        };
        self.writer
            .write_to_known_channel(&header, &observation_to_json(obs))
            .map_err(|e| self.mcap_err(e))?;
        self.messages += 1;
        Ok(())
    }

    /// Observations written so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// Writes the summary, footer and end magic, and flushes the file. Without this call the
    /// file is finished when the writer is dropped, but errors are lost.
    pub fn finish(mut self) -> Result<()> {
        self.writer.finish().map_err(|e| self.mcap_err(e))?;
        let Self { path, writer, .. } = self;
        writer.into_inner().into_inner().map_err(|e| Error::Io {
            path,
            source: e.into_error(),
        })?;
        Ok(())
    }
}
