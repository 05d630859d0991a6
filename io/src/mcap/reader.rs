//! Reads observations from an MCAP file in log-time order, with bounded memory.

use std::cmp::{Ordering, Reverse};
use std::collections::{BinaryHeap, HashMap, VecDeque};
use std::path::Path;

use jointplan_schemas::decode::observation_from_json;
use jointplan_schemas::{RejectReason, TaskMap};
use mcap::records::{op, ChunkIndex, Metadata, Record};
use mcap::sans_io::{IndexedReadEvent, IndexedReader, IndexedReaderOptions};
use mcap::{McapError, Summary};

use super::file::{for_each_record, parse_message, Segment, RECORD_PREFIX};
use super::{
    crc32, ChannelDef, ChannelKind, Item, McapFile, ReadOptions, SkippedChannel, TimeBounds,
    TASK_METADATA_CRC_KEY, TASK_METADATA_KEY, TASK_METADATA_NAME,
};
use crate::ros2::{self, MessageType, TopicPatterns};
use crate::{Error, Result};

/// Reads observations from an MCAP file: an iterator of `Result<Item>` in log-time order
/// (ties in file order), with bounded memory.
///
/// Two engines, chosen when the file is opened:
///
/// - **Indexed**, when the file has a sound summary with chunk indexes (start magic, footer,
///   end magic and summary CRC checked; every chunk index inside the data section). The
///   `mcap` crate's sans-I/O `IndexedReader` picks the chunks that overlap the time range, in
///   log-time order, and asks for them one at a time; each is read from the file with a seek,
///   its CRC is checked, and its messages are handed back in log-time order. Chunks that
///   overlap in time are held together only while they overlap, so memory is bounded by the
///   chunks that overlap, not by the file. Chunks outside `--start/--end` are never read.
/// - **Scan**, otherwise (no summary, no chunk indexes, or a file that is truncated or
///   damaged). A first pass streams the file through the sans-I/O `LinearReader` from
///   buffered `File` reads, checking every chunk's CRC, and records channels, metadata, and
///   one segment per chunk (or per run of top-level messages) with its log-time range; it
///   stops at the first fault. A second pass merges the segments in log-time order the same
///   way the indexed reader does: a segment is loaded (one seek and read) only when the
///   earliest pending message is not earlier than the segment's first log time. Segments
///   outside the time range are skipped.
///
/// Channels of jointplan observations (`/robots/<id>/observation`, JSON) and ROS 2
/// channels of the types [`ros2`](crate::ros2) decodes (CDR Twist, Odometry, PoseStamped;
/// the robot from the topic by [`TopicPatterns`]) are read; every other channel is skipped
/// and reported with the reason by [`skipped_channels`](Self::skipped_channels). ROS 2
/// observations are held until a later time stamp arrives, so that a pose and a command
/// of one robot at one time stamp (an Odometry stamped t and a Twist logged at t) come out
/// as one observation; other repeats come out as they are, and the pipeline counts them
/// as duplicate time stamps.
///
/// Either way the iterator yields every record it could read, then the fault (if any) as
/// [`Error::Truncated`] or [`Error::Corrupt`] with the path and byte offset, then `None`. A
/// file without its footer and end magic always ends with [`Error::Truncated`].
///
/// ```no_run
/// use jointplan_io::mcap::{Item, McapObservationReader, ReadOptions};
///
/// let mut reader = McapObservationReader::open("demo.mcap", &ReadOptions::between(0, 5_000_000_000))?;
/// for item in &mut reader {
///     match item? {
///         Item::Observation(obs) => println!("{} at {}", obs.robot, obs.t_ns),
///         Item::Rejected { reason, topic, log_time_ns } => eprintln!("{topic} {log_time_ns}: {reason}"),
///     }
/// }
/// for skipped in reader.skipped_channels() {
///     eprintln!("skipped {} messages on {}: {}", skipped.messages, skipped.topic, skipped.reason);
/// }
/// # Ok::<(), jointplan_io::Error>(())
/// ```
pub struct McapObservationReader {
    file: McapFile,
    engine: Engine,
    channels: HashMap<u16, ChannelState>,
    task: Option<TaskMap>,
    /// The fault the scan stopped at, delivered once the records before it are.
    pending: Option<Error>,
    /// ROS 2 observations at the newest time stamp seen, waiting for a message of the
    /// same robot and time to merge with (at most [`MAX_HELD`]).
    held: Vec<jointplan_schemas::Observation>,
    /// Items ready to hand out, in order.
    ready: VecDeque<Result<Item>>,
    done: bool,
}

enum Engine {
    Indexed(Box<IndexedEngine>),
    Merge(MergeEngine),
}

struct ChannelState {
    def: ChannelDef,
    kind: std::result::Result<ChannelKind, String>,
    skipped_messages: u64,
}

/// One message as the engines hand it over.
struct RawMessage {
    channel_id: u16,
    log_time: u64,
    /// Offset of the chunk or segment it came from, for error messages.
    origin: u64,
    data: Vec<u8>,
}

impl McapObservationReader {
    /// Opens a file and prepares to read the records in `options`' time range.
    ///
    /// Fails here when the file cannot be opened, the range is crossed, the task metadata
    /// does not decode, or nothing at all is readable (not an MCAP file, or damaged before
    /// its first message). Faults after readable records come from the iterator instead.
    pub fn open(path: impl AsRef<Path>, options: &ReadOptions) -> Result<Self> {
        Self::open_with(path, options, &TopicPatterns::default())
    }

    /// Like [`open`](Self::open), with the patterns that name the robot of each ROS 2
    /// topic.
    pub fn open_with(
        path: impl AsRef<Path>,
        options: &ReadOptions,
        patterns: &TopicPatterns,
    ) -> Result<Self> {
        let bounds = options.bounds()?;
        let mut file = McapFile::open(path.as_ref())?;
        // Without chunk indexes (a file written without chunks) the summary cannot locate the
        // messages.
        let summary = file
            .trusted_summary()
            .filter(|s| !s.chunk_indexes.is_empty());
        if let Some(summary) = summary {
            if let Ok(engine) = IndexedEngine::new(&summary, bounds) {
                let channels = summary
                    .channels
                    .values()
                    .map(|c| ChannelDef {
                        id: c.id,
                        topic: c.topic.clone(),
                        message_encoding: c.message_encoding.clone(),
                        schema_name: c.schema.as_ref().map(|s| s.name.clone()),
                        schema_encoding: c.schema.as_ref().map(|s| s.encoding.clone()),
                    })
                    .collect::<Vec<_>>();
                let metadata = read_task_metadata(&mut file, &summary)?;
                let task = decode_task(&file, metadata.as_ref())?;
                return Ok(Self::new(
                    file,
                    Engine::Indexed(Box::new(engine)),
                    channels,
                    task,
                    None,
                    patterns,
                ));
            }
        }
        let scan = file.scan();
        if scan.segments.is_empty() {
            if let Some(fault) = scan.fault {
                return Err(fault);
            }
        }
        let metadata = scan.metadata.iter().find(|m| m.name == TASK_METADATA_NAME);
        let task = decode_task(&file, metadata)?;
        let engine = MergeEngine::new(scan.segments, bounds);
        let channels = scan.channels.into_values().collect();
        Ok(Self::new(
            file,
            Engine::Merge(engine),
            channels,
            task,
            scan.fault,
            patterns,
        ))
    }

    fn new(
        file: McapFile,
        engine: Engine,
        channels: Vec<ChannelDef>,
        task: Option<TaskMap>,
        pending: Option<Error>,
        patterns: &TopicPatterns,
    ) -> Self {
        let channels = channels
            .into_iter()
            .map(|def| {
                let kind = def.classify(patterns);
                (
                    def.id,
                    ChannelState {
                        def,
                        kind,
                        skipped_messages: 0,
                    },
                )
            })
            .collect();
        Self {
            file,
            engine,
            channels,
            task,
            pending,
            held: Vec::new(),
            ready: VecDeque::new(),
            done: false,
        }
    }

    /// The file being read.
    pub fn path(&self) -> &Path {
        &self.file.path
    }

    /// Whether the file is read through its summary and chunk indexes (`true`) or by a scan.
    pub fn is_indexed(&self) -> bool {
        matches!(self.engine, Engine::Indexed(_))
    }

    /// Chunks (or, for scanned files, segments) read from the data section so far. With a
    /// time range, only the chunks that overlap it are read.
    pub fn chunks_read(&self) -> u64 {
        match &self.engine {
            Engine::Indexed(e) => e.loaded,
            Engine::Merge(e) => e.loaded,
        }
    }

    /// The task map stored in the file's `jointplan.task` metadata, if any.
    pub fn task(&self) -> Option<TaskMap> {
        self.task.clone()
    }

    /// Robots with an observation channel in the file, sorted.
    pub fn robots(&self) -> Vec<String> {
        let mut robots: Vec<String> = self
            .channels
            .values()
            .filter_map(|c| c.kind.as_ref().ok().map(|k| k.robot().to_string()))
            .collect();
        robots.sort();
        robots.dedup();
        robots
    }

    /// Channels that carry no observations, with the messages skipped on them so far (final
    /// once the iterator is exhausted), sorted by topic.
    pub fn skipped_channels(&self) -> Vec<SkippedChannel> {
        let mut out: Vec<(u16, SkippedChannel)> = self
            .channels
            .values()
            .filter_map(|c| {
                let reason = c.kind.as_ref().err()?;
                Some((
                    c.def.id,
                    SkippedChannel {
                        topic: c.def.topic.clone(),
                        schema_name: c.def.schema_name.clone().unwrap_or_default(),
                        schema_encoding: c.def.schema_encoding.clone().unwrap_or_default(),
                        message_encoding: c.def.message_encoding.clone(),
                        messages: c.skipped_messages,
                        reason: reason.clone(),
                    },
                ))
            })
            .collect();
        out.sort_by(|a, b| (&a.1.topic, a.0).cmp(&(&b.1.topic, b.0)));
        out.into_iter().map(|(_, s)| s).collect()
    }

    fn decode(robot: &str, topic: &str, msg: &RawMessage) -> Item {
        let reject = |reason| Item::Rejected {
            reason,
            topic: topic.to_string(),
            log_time_ns: msg.log_time,
        };
        match observation_from_json(&msg.data) {
            Err(reason) => reject(reason),
            Ok(obs) if obs.robot != robot => reject(RejectReason::Malformed {
                what: format!("robot `{}` on the channel of robot `{robot}`", obs.robot),
            }),
            Ok(obs) if u64::try_from(obs.t_ns).ok() != Some(msg.log_time) => {
                reject(RejectReason::Malformed {
                    what: format!("t_ns {} differs from log time {}", obs.t_ns, msg.log_time),
                })
            }
            Ok(obs) => Item::Observation(obs),
        }
    }

    fn decode_ros2(robot: &str, ty: MessageType, topic: &str, msg: &RawMessage) -> Item {
        match ros2::observation(robot, ty, msg.log_time, &msg.data) {
            Ok(obs) => Item::Observation(obs),
            Err(reason) => Item::Rejected {
                reason,
                topic: topic.to_string(),
                log_time_ns: msg.log_time,
            },
        }
    }

    /// The next item, and whether it came from a ROS 2 channel.
    fn next_item(&mut self) -> Option<Result<(Item, bool)>> {
        if self.done {
            return None;
        }
        loop {
            let next = match &mut self.engine {
                Engine::Indexed(e) => e.next(&mut self.file),
                Engine::Merge(e) => e.next(&mut self.file),
            };
            let msg = match next {
                None => {
                    self.done = true;
                    return self.pending.take().map(Err);
                }
                Some(Err(e)) => {
                    self.done = true;
                    return Some(Err(e));
                }
                Some(Ok(msg)) => msg,
            };
            let Some(channel) = self.channels.get_mut(&msg.channel_id) else {
                self.done = true;
                return Some(Err(Error::Corrupt {
                    path: self.file.path.clone(),
                    offset: msg.origin,
                    source: McapError::UnknownChannel(0, msg.channel_id),
                }));
            };
            let topic = &channel.def.topic;
            match &channel.kind {
                Ok(ChannelKind::Observations { robot }) => {
                    return Some(Ok((Self::decode(robot, topic, &msg), false)))
                }
                Ok(ChannelKind::Ros2 { robot, ty }) => {
                    return Some(Ok((Self::decode_ros2(robot, *ty, topic, &msg), true)))
                }
                Err(_) => channel.skipped_messages += 1,
            }
        }
    }
}

/// The most ROS 2 observations held back for merging (stamps that go backwards could
/// otherwise hold them all).
const MAX_HELD: usize = 256;

impl McapObservationReader {
    /// Takes a ROS 2 observation: merges it into a held one of the same robot and time
    /// that it complements, or holds it, releasing those held with earlier time stamps.
    fn hold(&mut self, obs: jointplan_schemas::Observation) {
        for h in &mut self.held {
            if let Some(merged) = ros2::merge(h, &obs) {
                *h = merged;
                return;
            }
        }
        let (earlier, later): (Vec<_>, Vec<_>) = std::mem::take(&mut self.held)
            .into_iter()
            .partition(|h| h.t_ns < obs.t_ns);
        self.ready
            .extend(earlier.into_iter().map(|o| Ok(Item::Observation(o))));
        self.held = later;
        if self.held.len() >= MAX_HELD {
            let o = self.held.remove(0);
            self.ready.push_back(Ok(Item::Observation(o)));
        }
        self.held.push(obs);
    }

    fn release_held(&mut self) {
        self.ready.extend(
            std::mem::take(&mut self.held)
                .into_iter()
                .map(|o| Ok(Item::Observation(o))),
        );
    }
}

impl Iterator for McapObservationReader {
    type Item = Result<Item>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(item) = self.ready.pop_front() {
                return Some(item);
            }
            match self.next_item() {
                None if self.held.is_empty() => return None,
                None => self.release_held(),
                Some(Ok((Item::Observation(o), true))) => self.hold(o),
                // ROS 2 rejections need not wait for the observations held.
                Some(Ok((item @ Item::Rejected { .. }, true))) => return Some(Ok(item)),
                Some(other) => {
                    self.release_held();
                    self.ready.push_back(other.map(|(item, _)| item));
                }
            }
        }
    }
}

/// Reads the `jointplan.task` metadata record through the summary's metadata index.
fn read_task_metadata(file: &mut McapFile, summary: &Summary) -> Result<Option<Metadata>> {
    let Some(index) = summary
        .metadata_indexes
        .iter()
        .find(|m| m.name == TASK_METADATA_NAME)
    else {
        return Ok(None);
    };
    let mut buf = Vec::new();
    file.read_record_at(index.offset, index.length, op::METADATA, &mut buf)?;
    let body = buf.get(RECORD_PREFIX as usize..).unwrap_or_default();
    match mcap::parse_record(op::METADATA, body) {
        Ok(Record::Metadata(m)) if m.name == index.name => Ok(Some(m)),
        Ok(_) => Err(Error::Corrupt {
            path: file.path.clone(),
            offset: index.offset,
            source: McapError::BadIndex,
        }),
        Err(source) => Err(Error::Corrupt {
            path: file.path.clone(),
            offset: index.offset,
            source,
        }),
    }
}

fn decode_task(file: &McapFile, metadata: Option<&Metadata>) -> Result<Option<TaskMap>> {
    let Some(metadata) = metadata else {
        return Ok(None);
    };
    let Some(json) = metadata.metadata.get(TASK_METADATA_KEY) else {
        return Err(Error::TaskMissingKey {
            path: file.path.clone(),
            name: TASK_METADATA_NAME.to_string(),
            key: TASK_METADATA_KEY,
        });
    };
    let saved = metadata.metadata.get(TASK_METADATA_CRC_KEY);
    if let Some(saved) = saved {
        let calculated = crc32(json.as_bytes());
        if u32::from_str_radix(saved, 16).ok() != Some(calculated) {
            return Err(Error::TaskCrc {
                path: file.path.clone(),
                name: TASK_METADATA_NAME.to_string(),
                saved: saved.clone(),
                calculated,
            });
        }
    }
    serde_json::from_str(json)
        .map(Some)
        .map_err(|source| Error::Task {
            path: file.path.clone(),
            name: TASK_METADATA_NAME.to_string(),
            source,
        })
}

/// Chunk by chunk through the summary's chunk indexes, with `mcap`'s `IndexedReader`.
struct IndexedEngine {
    reader: IndexedReader,
    /// Chunk index by the offset of the chunk's compressed data.
    chunks: HashMap<u64, ChunkIndex>,
    buf: Vec<u8>,
    /// Start of the chunk most recently loaded, for error messages.
    current: u64,
    loaded: u64,
}

enum Step {
    Load { offset: u64, length: usize },
    Fail(McapError),
}

impl IndexedEngine {
    fn new(summary: &Summary, bounds: TimeBounds) -> std::result::Result<Self, McapError> {
        let mut options = IndexedReaderOptions::new()
            .starting_at(bounds.start)
            .with_record_length_limit(super::file::MAX_RECORD_BYTES);
        if let Some(end) = bounds.end {
            options = options.ending_before(end);
        }
        let reader = IndexedReader::new_with_options(summary, options)?;
        let mut chunks = HashMap::new();
        for c in &summary.chunk_indexes {
            chunks.insert(c.compressed_data_offset()?, c.clone());
        }
        Ok(Self {
            reader,
            chunks,
            buf: Vec::new(),
            current: 0,
            loaded: 0,
        })
    }

    fn next(&mut self, file: &mut McapFile) -> Option<Result<RawMessage>> {
        loop {
            let step = match self.reader.next_event()? {
                Ok(IndexedReadEvent::Message { header, data }) => {
                    return Some(Ok(RawMessage {
                        channel_id: header.channel_id,
                        log_time: header.log_time,
                        origin: self.current,
                        data: data.to_vec(),
                    }))
                }
                Ok(IndexedReadEvent::ReadChunkRequest { offset, length }) => {
                    Step::Load { offset, length }
                }
                Err(e) => Step::Fail(e),
            };
            match step {
                Step::Fail(e) => return Some(Err(file.fault(self.current, e))),
                Step::Load { offset, length } => {
                    if let Err(e) = self.load(file, offset, length) {
                        return Some(Err(e));
                    }
                }
            }
        }
    }

    /// Reads one chunk record, checks its CRC, and gives its compressed data to the reader.
    fn load(&mut self, file: &mut McapFile, data_offset: u64, length: usize) -> Result<()> {
        let Some(index) = self.chunks.get(&data_offset) else {
            return Err(file.fault(data_offset, McapError::BadIndex));
        };
        let start = index.chunk_start_offset;
        self.current = start;
        self.loaded += 1;
        file.read_record_at(start, index.chunk_length, op::CHUNK, &mut self.buf)?;
        let body = self.buf.get(RECORD_PREFIX as usize..).unwrap_or_default();
        let header = match mcap::parse_record(op::CHUNK, body) {
            Ok(Record::Chunk { header, .. }) => header,
            Ok(_) => return Err(file.fault(start, McapError::BadIndex)),
            Err(e) => return Err(file.fault(start, e)),
        };
        // The indexed reader trusts the index; the chunk must agree with it.
        if header.compression != index.compression
            || header.compressed_size != index.compressed_size
            || header.uncompressed_size != index.uncompressed_size
        {
            return Err(file.fault(start, McapError::BadIndex));
        }
        if header.uncompressed_crc != 0 {
            // The indexed reader never sees the chunk header, so it cannot check the CRC.
            for_each_record(&self.buf, |_, _| Ok(())).map_err(|e| file.fault(start, e))?;
        }
        let from = data_offset
            .checked_sub(start)
            .and_then(|d| usize::try_from(d).ok())
            .unwrap_or(usize::MAX);
        let Some(data) = self.buf.get(from..).and_then(|b| b.get(..length)) else {
            return Err(file.fault(start, McapError::BadIndex));
        };
        self.reader
            .insert_chunk_record_data(data_offset, data)
            .map_err(|e| file.fault(start, e))
    }
}

/// Log-time merge of the segments a scan found; the same loading rule as `IndexedReader`.
struct MergeEngine {
    /// Segments overlapping the time range, by (first log time, offset).
    segments: Vec<Segment>,
    next_segment: usize,
    pending: BinaryHeap<Reverse<Pending>>,
    bounds: TimeBounds,
    buf: Vec<u8>,
    loaded: u64,
}

/// A message waiting in the merge, ordered by (log time, file offset, place in segment).
struct Pending {
    log_time: u64,
    origin: u64,
    index: usize,
    channel_id: u16,
    data: Vec<u8>,
}

impl Pending {
    fn key(&self) -> (u64, u64, usize) {
        (self.log_time, self.origin, self.index)
    }
}

impl PartialEq for Pending {
    fn eq(&self, other: &Self) -> bool {
        self.key() == other.key()
    }
}
impl Eq for Pending {}
impl PartialOrd for Pending {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Pending {
    fn cmp(&self, other: &Self) -> Ordering {
        self.key().cmp(&other.key())
    }
}

impl MergeEngine {
    fn new(segments: Vec<Segment>, bounds: TimeBounds) -> Self {
        let mut segments: Vec<Segment> = segments
            .into_iter()
            .filter(|s| bounds.overlaps(s.start, s.end))
            .collect();
        segments.sort_by_key(|s| (s.start, s.offset));
        Self {
            segments,
            next_segment: 0,
            pending: BinaryHeap::new(),
            bounds,
            buf: Vec::new(),
            loaded: 0,
        }
    }

    fn next(&mut self, file: &mut McapFile) -> Option<Result<RawMessage>> {
        loop {
            if let Some(segment) = self.segments.get(self.next_segment) {
                let load = self
                    .pending
                    .peek()
                    .is_none_or(|Reverse(p)| segment.start <= p.log_time);
                if load {
                    let segment = segment.clone();
                    self.next_segment += 1;
                    if let Err(e) = self.load(file, &segment) {
                        return Some(Err(e));
                    }
                    continue;
                }
            }
            return self.pending.pop().map(|Reverse(p)| {
                Ok(RawMessage {
                    channel_id: p.channel_id,
                    log_time: p.log_time,
                    origin: p.origin,
                    data: p.data,
                })
            });
        }
    }

    fn load(&mut self, file: &mut McapFile, segment: &Segment) -> Result<()> {
        self.loaded += 1;
        file.read_at(segment.offset, segment.len, &mut self.buf)?;
        let bounds = self.bounds;
        let pending = &mut self.pending;
        let mut index = 0;
        for_each_record(&self.buf, |opcode, data| {
            if opcode == op::MESSAGE {
                let (header, payload) = parse_message(data)?;
                if bounds.contains(header.log_time) {
                    pending.push(Reverse(Pending {
                        log_time: header.log_time,
                        origin: segment.offset,
                        index,
                        channel_id: header.channel_id,
                        data: payload.to_vec(),
                    }));
                }
                index += 1;
            }
            Ok(())
        })
        .map_err(|e| file.fault(segment.offset, e))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests may unwrap")]
mod tests {
    use std::collections::BTreeMap;
    use std::path::{Path, PathBuf};

    use jointplan_schemas::decode::{
        observation_to_json, OBSERVATION_JSON_SCHEMA, OBSERVATION_SCHEMA_ENCODING,
        OBSERVATION_SCHEMA_NAME,
    };
    use jointplan_schemas::Observation;
    use mcap::records::MessageHeader;
    use proptest::collection::vec;
    use proptest::prelude::*;

    use super::*;
    use crate::mcap::{
        observation_topic, McapCompression, McapObservationWriter, McapWriteOptions,
    };
    use crate::test_support::{demo, observation, task};

    /// Everything a reader yields: the items, and how it ended (`Ok` = cleanly).
    struct Outcome {
        items: Vec<Item>,
        end: Result<()>,
        skipped: Vec<SkippedChannel>,
        indexed: bool,
        chunks_read: u64,
        task: Option<TaskMap>,
    }

    fn read(path: &Path, options: &ReadOptions) -> Outcome {
        let mut reader = match McapObservationReader::open(path, options) {
            Ok(r) => r,
            Err(e) => {
                return Outcome {
                    items: vec![],
                    end: Err(e),
                    skipped: vec![],
                    indexed: false,
                    chunks_read: 0,
                    task: None,
                }
            }
        };
        let mut items = Vec::new();
        let mut end = Ok(());
        for item in &mut reader {
            match item {
                Ok(i) => {
                    assert!(end.is_ok(), "an item came after an error");
                    items.push(i);
                }
                Err(e) => {
                    assert!(end.is_ok(), "two errors");
                    end = Err(e);
                }
            }
        }
        assert!(reader.next().is_none(), "the iterator is fused");
        Outcome {
            items,
            end,
            skipped: reader.skipped_channels(),
            indexed: reader.is_indexed(),
            chunks_read: reader.chunks_read(),
            task: reader.task(),
        }
    }

    fn observations(items: &[Item]) -> Vec<Observation> {
        items
            .iter()
            .map(|i| match i {
                Item::Observation(o) => o.clone(),
                other => panic!("unexpected {other:?}"),
            })
            .collect()
    }

    fn write(path: &Path, rows: &[Observation], options: &McapWriteOptions) {
        let mut w =
            McapObservationWriter::create_with_options(path, Some(&task()), options).unwrap();
        for o in rows {
            w.write(o).unwrap();
        }
        w.finish().unwrap();
    }

    fn scanned() -> McapWriteOptions {
        McapWriteOptions {
            summary: false,
            ..McapWriteOptions::default()
        }
    }

    /// Rows in log-time order, ties in write order, restricted to `options`.
    fn expected(rows: &[Observation], options: &ReadOptions) -> Vec<Observation> {
        let mut out: Vec<Observation> = rows
            .iter()
            .filter(|o| options.contains_ns(o.t_ns))
            .cloned()
            .collect();
        out.sort_by_key(|o| o.t_ns);
        out
    }

    fn compression() -> impl Strategy<Value = McapCompression> {
        prop_oneof![
            Just(McapCompression::Zstd),
            Just(McapCompression::Lz4),
            Just(McapCompression::None)
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(40))]

        #[test]
        fn write_then_read_gives_log_time_order_in_both_engines(
            rows in vec(observation(), 0..40),
            chunk_size_bytes in prop_oneof![Just(64u64), Just(2048), Just(1 << 20)],
            compression in compression(),
            summary in any::<bool>(),
            window in proptest::option::of((0..i64::MAX / 2, 0..i64::MAX / 4)),
        ) {
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("obs.mcap");
            let options = McapWriteOptions { chunk_size_bytes, compression, summary };
            write(&path, &rows, &options);
            let read_options = match window {
                None => ReadOptions::all(),
                Some((start, len)) => ReadOptions::between(start, start + len),
            };
            let out = read(&path, &read_options);
            prop_assert!(out.end.is_ok(), "{:?}", out.end);
            if !rows.is_empty() {
                prop_assert_eq!(out.indexed, summary);
            }
            prop_assert_eq!(observations(&out.items), expected(&rows, &read_options));
            prop_assert_eq!(out.task, Some(task()));
            prop_assert!(out.skipped.is_empty());
        }
    }

    /// Two passes over the same robots, the second filling the gaps of the first: with
    /// small chunks, every chunk of the second pass overlaps chunks of the first.
    fn interleaved() -> Vec<Observation> {
        let rows = demo(2, 200);
        let (even, odd): (Vec<_>, Vec<_>) =
            rows.into_iter().enumerate().partition(|(i, _)| i % 4 < 2);
        even.into_iter().chain(odd).map(|(_, o)| o).collect()
    }

    #[test]
    fn overlapping_chunks_come_out_sorted() {
        let dir = tempfile::tempdir().unwrap();
        let rows = interleaved();
        for summary in [true, false] {
            let path = dir.path().join(format!("overlap-{summary}.mcap"));
            let options = McapWriteOptions {
                chunk_size_bytes: 8 * 1024,
                summary,
                ..McapWriteOptions::default()
            };
            write(&path, &rows, &options);
            let out = read(&path, &ReadOptions::all());
            out.end.unwrap();
            assert_eq!(out.indexed, summary);
            let got = observations(&out.items);
            assert_eq!(got, expected(&rows, &ReadOptions::all()));
            assert!(out.chunks_read > 20, "{} chunks", out.chunks_read);
        }
    }

    #[test]
    fn time_limits_read_only_the_chunks_they_need() {
        let dir = tempfile::tempdir().unwrap();
        let rows = demo(2, 400);
        let t0 = rows[0].t_ns;
        let window = ReadOptions::between(t0 + 100_000_000_000, t0 + 102_000_000_000);
        for summary in [true, false] {
            let path = dir.path().join(format!("window-{summary}.mcap"));
            let options = McapWriteOptions {
                chunk_size_bytes: 4 * 1024,
                summary,
                ..McapWriteOptions::default()
            };
            write(&path, &rows, &options);
            let all = read(&path, &ReadOptions::all());
            let out = read(&path, &window);
            out.end.unwrap();
            let got = observations(&out.items);
            assert_eq!(got.len(), 8);
            assert_eq!(got, expected(&rows, &window));
            assert!(
                out.chunks_read <= 4 && all.chunks_read > 100,
                "{} of {} chunks read",
                out.chunks_read,
                all.chunks_read
            );
        }
        let path = dir.path().join("window-true.mcap");
        assert!(matches!(
            McapObservationReader::open(&path, &ReadOptions::between(5, 4)),
            Err(Error::InvalidRange { .. })
        ));
    }

    fn assert_names_file_and_offset(err: &Error, path: &Path) {
        assert!(
            matches!(err, Error::Truncated { .. } | Error::Corrupt { .. }),
            "unexpected error kind: {err}"
        );
        assert_eq!(err.path(), Some(path));
        let msg = err.to_string();
        assert!(
            msg.contains(&path.display().to_string()) && msg.contains("byte"),
            "{msg}"
        );
        let len = std::fs::metadata(path).unwrap().len();
        assert!(
            err.offset().is_some_and(|o| o <= len),
            "offset past the end ({len}): {err}"
        );
    }

    #[test]
    fn truncated_files_yield_a_prefix_then_an_error_at_every_cut() {
        let dir = tempfile::tempdir().unwrap();
        let rows = demo(2, 150);
        // (name, layout, step between cuts): the uncompressed file is 6x larger, so it is cut
        // less densely to keep the test fast.
        let layouts = [
            (
                "indexed",
                McapWriteOptions {
                    chunk_size_bytes: 16 * 1024,
                    ..McapWriteOptions::default()
                },
                97,
            ),
            (
                "scanned",
                McapWriteOptions {
                    chunk_size_bytes: 16 * 1024,
                    ..scanned()
                },
                97,
            ),
            (
                "raw",
                McapWriteOptions {
                    chunk_size_bytes: 16 * 1024,
                    compression: McapCompression::None,
                    summary: true,
                },
                997,
            ),
        ];
        for (name, options, step) in layouts {
            let full = dir.path().join(format!("{name}.mcap"));
            write(&full, &rows, &options);
            let bytes = std::fs::read(&full).unwrap();
            let len = bytes.len();
            let mut cuts: Vec<usize> = (0..len).step_by(step).collect();
            cuts.extend(len.saturating_sub(64)..len);
            let cut_path: PathBuf = dir.path().join(format!("{name}-cut.mcap"));
            let mut best = 0;
            for cut in cuts {
                std::fs::write(&cut_path, &bytes[..cut]).unwrap();
                let out = read(&cut_path, &ReadOptions::all());
                let err = out.end.as_ref().err().unwrap_or_else(|| {
                    panic!(
                        "{name}: cut at {cut} of {len} read as complete ({} items)",
                        out.items.len()
                    )
                });
                assert_names_file_and_offset(err, &cut_path);
                let got = observations(&out.items);
                assert_eq!(
                    got[..],
                    rows[..got.len()],
                    "{name}: cut at {cut} is not a prefix"
                );
                best = best.max(got.len());
            }
            // Cut just before the end magic, everything is still delivered.
            assert_eq!(best, rows.len(), "{name}");
            std::fs::write(&cut_path, &bytes).unwrap();
            assert_eq!(
                observations(&read(&cut_path, &ReadOptions::all()).items),
                rows
            );
        }
    }

    #[test]
    fn flipped_bytes_are_caught_or_counted_never_panic() {
        let dir = tempfile::tempdir().unwrap();
        let rows = demo(2, 60);
        for (name, options, step) in [
            (
                "indexed",
                McapWriteOptions {
                    chunk_size_bytes: 8 * 1024,
                    ..McapWriteOptions::default()
                },
                61,
            ),
            (
                "scanned",
                McapWriteOptions {
                    chunk_size_bytes: 8 * 1024,
                    ..scanned()
                },
                61,
            ),
            (
                "raw",
                McapWriteOptions {
                    chunk_size_bytes: 8 * 1024,
                    compression: McapCompression::None,
                    summary: false,
                },
                211,
            ),
        ] {
            let full = dir.path().join(format!("{name}.mcap"));
            write(&full, &rows, &options);
            let bytes = std::fs::read(&full).unwrap();
            let bad = dir.path().join(format!("{name}-bad.mcap"));
            for pos in (0..bytes.len()).step_by(step) {
                let mut copy = bytes.clone();
                copy[pos] ^= 0x5A;
                std::fs::write(&bad, &copy).unwrap();
                let out = read(&bad, &ReadOptions::all());
                let rejected = out
                    .items
                    .iter()
                    .filter(|i| matches!(i, Item::Rejected { .. }))
                    .count();
                match &out.end {
                    Err(
                        Error::Task { .. } | Error::TaskCrc { .. } | Error::TaskMissingKey { .. },
                    ) => {}
                    Err(e) => assert_names_file_and_offset(e, &bad),
                    Ok(()) if rejected > 0 || !out.skipped.is_empty() => {}
                    Ok(()) => {
                        // The flip hit bytes no reader needs (an index, a chunk's time range,
                        // the header strings): the data must then be intact.
                        assert_eq!(observations(&out.items), rows, "{name}: flip at {pos}");
                        assert_eq!(out.task, Some(task()), "{name}: flip at {pos}");
                    }
                }
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(150))]

        /// Random damage anywhere (bytes set to opcodes and lengths that could fool a
        /// parser, then maybe a cut): reading and inspecting end in an item stream or an
        /// error, never a panic.
        #[test]
        fn random_damage_never_panics(
            raw in any::<bool>(),
            damage in vec((0.0..1.0f64, prop_oneof![
                Just(0x05u8), Just(0x06), Just(0x09), Just(0x0F), Just(0x00), Just(0xFF), any::<u8>()
            ]), 1..6),
            cut in proptest::option::of(0.0..1.0f64),
        ) {
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("damaged.mcap");
            let options = McapWriteOptions {
                chunk_size_bytes: 4096,
                compression: if raw { McapCompression::None } else { McapCompression::Zstd },
                summary: true,
            };
            write(&path, &demo(2, 12), &options);
            let mut bytes = std::fs::read(&path).unwrap();
            let len = bytes.len();
            for (at, value) in damage {
                // Half the damage lands in the last quarter: summary, footer, magic.
                let pos = if at < 0.5 { (at * 2.0 * len as f64) as usize } else {
                    len - 1 - ((at - 0.5) * 0.5 * len as f64) as usize
                };
                bytes[pos.min(len - 1)] = value;
            }
            if let Some(cut) = cut {
                bytes.truncate((cut * len as f64) as usize);
            }
            std::fs::write(&path, &bytes).unwrap();
            let out = read(&path, &ReadOptions::all());
            if let Err(e) = &out.end {
                prop_assert!(e.path() == Some(path.as_path()), "{}", e);
            }
            let _ = crate::inspect(&path);
        }
    }

    /// A file with the observation channel of r1 and three channels this reader skips.
    fn mixed_file(path: &Path, summary: bool, chunks: bool) -> Vec<Observation> {
        let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
        let mut options = mcap::WriteOptions::new().profile("ros2").use_chunks(chunks);
        if !summary {
            options = options
                .emit_summary_records(false)
                .emit_message_indexes(false);
        }
        let mut w = options.create(file).unwrap();
        let obs_schema = w
            .add_schema(
                OBSERVATION_SCHEMA_NAME,
                OBSERVATION_SCHEMA_ENCODING,
                OBSERVATION_JSON_SCHEMA.as_bytes(),
            )
            .unwrap();
        let ros_schema = w
            .add_schema("rcl_interfaces/msg/Log", "ros2msg", b"uint8 level")
            .unwrap();
        let none = BTreeMap::new();
        let r1 = w
            .add_channel(obs_schema, &observation_topic("r1"), "json", &none)
            .unwrap();
        let rosout = w.add_channel(ros_schema, "/rosout", "cdr", &none).unwrap();
        let cbor = w
            .add_channel(obs_schema, &observation_topic("r2"), "cbor", &none)
            .unwrap();
        let bare = w
            .add_channel(0, &observation_topic("r3"), "json", &none)
            .unwrap();
        let rows = demo(1, 5);
        let mut seq = 0;
        let mut put = |w: &mut mcap::Writer<_>, channel_id, log_time, data: &[u8]| {
            seq += 1;
            let header = MessageHeader {
                channel_id,
                sequence: seq,
                log_time,
                publish_time: log_time,
            };
            w.write_to_known_channel(&header, data).unwrap();
        };
        for o in &rows {
            let t = o.t_ns as u64;
            put(&mut w, r1, t, &observation_to_json(o));
            put(&mut w, rosout, t + 1, &[0, 1, 0, 0, 7]);
            put(&mut w, cbor, t + 2, b"\xa0");
        }
        put(&mut w, bare, 1, b"{}");
        // Bad messages on a good channel: garbage, and a time stamp that disagrees.
        put(&mut w, r1, 2, b"{not json");
        put(
            &mut w,
            r1,
            3,
            &observation_to_json(&Observation::new("r1", 4)),
        );
        put(
            &mut w,
            r1,
            4,
            &observation_to_json(&Observation::new("r2", 4)),
        );
        w.finish().unwrap();
        rows
    }

    #[test]
    fn unknown_channels_are_skipped_and_reported_bad_messages_rejected() {
        let dir = tempfile::tempdir().unwrap();
        for (summary, chunks) in [(true, true), (false, true), (true, false), (false, false)] {
            let path = dir.path().join(format!("mixed-{summary}-{chunks}.mcap"));
            let rows = mixed_file(&path, summary, chunks);
            let out = read(&path, &ReadOptions::all());
            out.end.unwrap();
            assert_eq!(out.indexed, summary && chunks);
            let (good, bad): (Vec<_>, Vec<_>) = out
                .items
                .iter()
                .partition(|i| matches!(i, Item::Observation(_)));
            assert_eq!(good.len(), rows.len());
            let reasons: Vec<(RejectReason, u64)> = bad
                .iter()
                .map(|i| match i {
                    Item::Rejected {
                        reason,
                        topic,
                        log_time_ns,
                    } => {
                        assert_eq!(topic, "/robots/r1/observation");
                        (reason.clone(), *log_time_ns)
                    }
                    Item::Observation(_) => unreachable!(),
                })
                .collect();
            assert_eq!(reasons.len(), 3);
            assert_eq!(reasons[0], (RejectReason::Decode, 2));
            assert!(
                matches!(&reasons[1].0, RejectReason::Malformed { what } if what.contains("log time"))
            );
            assert!(
                matches!(&reasons[2].0, RejectReason::Malformed { what } if what.contains("robot"))
            );
            let skipped: Vec<(&str, u64, &str)> = out
                .skipped
                .iter()
                .map(|s| (s.topic.as_str(), s.messages, s.message_encoding.as_str()))
                .collect();
            assert_eq!(
                skipped,
                vec![
                    ("/robots/r2/observation", 5, "cbor"),
                    ("/robots/r3/observation", 1, "json"),
                    ("/rosout", 5, "cdr"),
                ]
            );
            assert!(out.skipped[0].reason.contains("cbor"));
            assert!(out.skipped[1].reason.contains("no schema"));
            assert_eq!(out.skipped[2].schema_encoding, "ros2msg");
            assert_eq!(out.task, None);
        }
    }

    #[test]
    fn not_an_mcap_file_fails_on_open() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.mcap");
        std::fs::write(&path, b"hello, this is not an MCAP file at all").unwrap();
        let err = McapObservationReader::open(&path, &ReadOptions::all())
            .err()
            .unwrap();
        assert_names_file_and_offset(&err, &path);
        assert_eq!(err.offset(), Some(0));
        let missing = dir.path().join("missing.mcap");
        let err = McapObservationReader::open(&missing, &ReadOptions::all())
            .err()
            .unwrap();
        assert!(matches!(err, Error::Io { .. }) && err.to_string().contains("missing.mcap"));
    }

    #[test]
    fn reader_is_send() {
        fn send<T: Send>() {}
        send::<McapObservationReader>();
    }
}
