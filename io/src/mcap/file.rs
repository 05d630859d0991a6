//! Byte-level access to an MCAP file: summary, verification, and a streaming scan.
//!
//! Everything here reads through a [`File`] with seeks and bounded buffers; no function
//! holds more than one record (a chunk, at most [`MAX_RECORD_BYTES`]) at a time, apart from
//! the per-file bookkeeping (channels, one [`Segment`] per chunk).
//!
//! `mcap::parse_record` is only called on record types whose parser cannot panic on bad
//! lengths (header, schema, channel, message, chunk, metadata); attachments are counted,
//! never parsed.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use mcap::records::{self, op, Record};
use mcap::sans_io::{
    LinearReadEvent, LinearReader, LinearReaderOptions, SummaryReadEvent, SummaryReader,
    SummaryReaderOptions,
};
use mcap::{McapError, Summary, MAGIC};

use super::ChannelDef;
use crate::error::io_err;
use crate::{Error, Result};

/// Largest record (or decompressed chunk) the readers accept. A length field above this is
/// treated as corruption rather than an allocation request.
pub(crate) const MAX_RECORD_BYTES: usize = 1 << 30;

/// Consecutive top-level messages (outside chunks) are grouped into segments of about this
/// many bytes, so that a file without chunks is still read a bounded piece at a time.
const LOOSE_SEGMENT_BYTES: u64 = 1 << 20;

/// Footer record (opcode, length, two offsets, CRC) plus the end magic.
const FOOTER_AND_MAGIC: u64 = 1 + 8 + 8 + 8 + 4 + 8;
/// A data end record: opcode, length, CRC.
const DATA_END_LEN: u64 = 1 + 8 + 4;
/// Opcode and length prefix of every record.
pub(crate) const RECORD_PREFIX: u64 = 9;

/// An open MCAP file and its length.
pub(crate) struct McapFile {
    pub path: PathBuf,
    pub file: File,
    pub len: u64,
}

/// A byte range of whole top-level records holding messages: one chunk, or a run of
/// messages outside chunks.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct Segment {
    /// Offset of the first record.
    pub offset: u64,
    /// Length of the records, prefixes included.
    pub len: u64,
    /// Earliest log time of a message in it.
    pub start: u64,
    /// Latest log time of a message in it.
    pub end: u64,
}

/// What a streaming scan of a whole file found.
#[derive(Debug, Default)]
pub(crate) struct Scan {
    pub header: Option<records::Header>,
    pub channels: BTreeMap<u16, ChannelDef>,
    pub channel_messages: BTreeMap<u16, u64>,
    pub messages: u64,
    pub time_range: Option<(u64, u64)>,
    pub segments: Vec<Segment>,
    pub chunks: u64,
    pub compression: BTreeMap<String, u64>,
    pub metadata: Vec<records::Metadata>,
    pub attachments: u64,
    /// The first fault met; the scan stopped there.
    pub fault: Option<Error>,
}

impl McapFile {
    /// Opens a file for reading.
    pub fn open(path: &Path) -> Result<Self> {
        let file = File::open(path).map_err(io_err(path))?;
        let len = file.metadata().map_err(io_err(path))?.len();
        Ok(Self {
            path: path.to_path_buf(),
            file,
            len,
        })
    }

    /// An I/O error on this file.
    pub fn io(&self, source: std::io::Error) -> Error {
        Error::Io {
            path: self.path.clone(),
            source,
        }
    }

    /// A fault found in the record at `offset`, as [`Error::Truncated`] when the file ends too
    /// early and [`Error::Corrupt`] otherwise.
    pub fn fault(&self, offset: u64, source: McapError) -> Error {
        let past_end = match &source {
            McapError::UnexpectedEof => true,
            McapError::RecordTooLarge { len, .. } => {
                offset.saturating_add(RECORD_PREFIX).saturating_add(*len) > self.len
            }
            _ => false,
        };
        if past_end {
            Error::Truncated {
                path: self.path.clone(),
                offset,
                file_len: self.len,
            }
        } else {
            Error::Corrupt {
                path: self.path.clone(),
                offset,
                source,
            }
        }
    }

    /// Reads `len` bytes at `offset` into `buf`. A range outside the file is a corrupt index.
    pub fn read_at(&mut self, offset: u64, len: u64, buf: &mut Vec<u8>) -> Result<()> {
        let in_file = offset.checked_add(len).is_some_and(|end| end <= self.len);
        let Some(len) = usize::try_from(len)
            .ok()
            .filter(|&l| in_file && l <= MAX_RECORD_BYTES + 64)
        else {
            return Err(Error::Corrupt {
                path: self.path.clone(),
                offset,
                source: McapError::BadIndex,
            });
        };
        buf.clear();
        buf.resize(len, 0);
        self.file
            .seek(SeekFrom::Start(offset))
            .map_err(|e| self.io(e))?;
        self.file.read_exact(buf).map_err(|e| self.io(e))?;
        Ok(())
    }

    /// Reads one whole record at `offset` (as given by an index of `len` bytes) and checks
    /// its opcode and length prefix.
    pub fn read_record_at(
        &mut self,
        offset: u64,
        len: u64,
        opcode: u8,
        buf: &mut Vec<u8>,
    ) -> Result<()> {
        self.read_at(offset, len, buf)?;
        let prefix_ok = buf.len() as u64 >= RECORD_PREFIX
            && buf[0] == opcode
            && buf
                .get(1..9)
                .and_then(|b| <[u8; 8]>::try_from(b).ok())
                .map(u64::from_le_bytes)
                == Some(len - RECORD_PREFIX);
        if prefix_ok {
            Ok(())
        } else {
            Err(Error::Corrupt {
                path: self.path.clone(),
                offset,
                source: McapError::BadIndex,
            })
        }
    }

    /// Reads the summary section through the footer, if the file has one.
    fn read_summary(&mut self) -> std::result::Result<Option<Summary>, McapError> {
        let mut reader = SummaryReader::new_with_options(
            SummaryReaderOptions::default()
                .with_file_size(self.len)
                .with_record_length_limit(MAX_RECORD_BYTES),
        );
        while let Some(event) = reader.next_event() {
            match event? {
                SummaryReadEvent::SeekRequest(to) => {
                    let pos = self.file.seek(to)?;
                    reader.notify_seeked(pos);
                }
                SummaryReadEvent::ReadRequest(n) => {
                    let read = self.file.read(reader.insert(n))?;
                    reader.notify_read(read);
                }
            }
        }
        Ok(reader.finish())
    }

    /// The summary start offset from the footer record (0: no summary).
    fn footer(&mut self) -> std::result::Result<u64, McapError> {
        if self.len < MAGIC.len() as u64 + FOOTER_AND_MAGIC {
            return Err(McapError::UnexpectedEof);
        }
        let mut buf = Vec::new();
        self.read_at(self.len - FOOTER_AND_MAGIC, FOOTER_AND_MAGIC, &mut buf)
            .map_err(|_| McapError::BadFooter)?;
        let u64_at = |i: usize| {
            buf.get(i..i + 8)
                .and_then(|b| <[u8; 8]>::try_from(b).ok())
                .map(u64::from_le_bytes)
        };
        if buf.get(29..) != Some(MAGIC) {
            return Err(McapError::BadMagic);
        }
        if buf[0] != op::FOOTER || u64_at(1) != Some(20) {
            return Err(McapError::BadFooter);
        }
        u64_at(9).ok_or(McapError::BadFooter)
    }

    /// Checks the summary section before `mcap`'s summary reader parses it: its CRC (when
    /// the writer stored one, and the data end record sits right before it) by streaming the
    /// data end record, the summary, the footer and the end magic through a linear reader;
    /// and that it holds no record type that belongs in the data section (the summary reader
    /// would open a stray chunk or attachment with less care than this crate does).
    fn verify_summary(&mut self, summary_start: u64) -> std::result::Result<(), McapError> {
        let data_end = summary_start
            .checked_sub(DATA_END_LEN)
            .ok_or(McapError::BadFooter)?;
        let mut prefix = Vec::new();
        self.read_at(data_end, RECORD_PREFIX, &mut prefix)
            .map_err(|_| McapError::BadFooter)?;
        // A writer may extend the data end record; then the CRC cannot be located and only
        // the record types are checked.
        let data_end_found = prefix.first() == Some(&op::DATA_END)
            && prefix.get(1..9) == Some(&4u64.to_le_bytes()[..]);
        let from = if data_end_found {
            data_end
        } else {
            summary_start
        };
        self.file.seek(SeekFrom::Start(from))?;
        let mut src = BufReader::new(&self.file);
        let mut reader = LinearReader::new_with_options(
            LinearReaderOptions::default()
                .with_skip_start_magic(true)
                .with_emit_chunks(true)
                .with_validate_summary_section_crc(data_end_found)
                .with_check_finishes_after_end_magic(true)
                .with_record_length_limit(MAX_RECORD_BYTES),
        );
        while let Some(event) = reader.next_event() {
            match event? {
                LinearReadEvent::ReadRequest(n) => {
                    let read = src.read(reader.insert(n))?;
                    reader.notify_read(read);
                }
                LinearReadEvent::Record { opcode, .. } => {
                    if matches!(opcode, op::CHUNK | op::ATTACHMENT | op::MESSAGE) {
                        return Err(McapError::BadIndex);
                    }
                }
            }
        }
        Ok(())
    }

    /// The summary, if the file has a sound one: start magic, footer and end magic in place,
    /// summary CRC correct, and every chunk index inside the data section. `None` means the
    /// file must be scanned instead.
    pub fn trusted_summary(&mut self) -> Option<Summary> {
        let mut magic = Vec::new();
        self.read_at(0, MAGIC.len() as u64, &mut magic).ok()?;
        if magic != MAGIC {
            return None;
        }
        let summary_start = self.footer().ok()?;
        if summary_start == 0 {
            return None;
        }
        self.verify_summary(summary_start).ok()?;
        let summary = self.read_summary().ok()??;
        let chunks_in_range = summary.chunk_indexes.iter().all(|c| {
            c.chunk_start_offset >= MAGIC.len() as u64
                && c.chunk_start_offset
                    .checked_add(c.chunk_length)
                    .is_some_and(|end| end <= summary_start)
                && c.compressed_data_offset()
                    .is_ok_and(|o| o.saturating_add(c.compressed_size) <= summary_start)
        });
        chunks_in_range.then_some(summary)
    }

    /// Scans the whole file from the start with bounded memory, decompressing and checking
    /// every chunk (CRCs included), up to the first fault.
    pub fn scan(&mut self) -> Scan {
        let mut scanner = Scanner::default();
        if let Err(e) = self.file.seek(SeekFrom::Start(0)) {
            scanner.scan.fault = Some(self.io(e));
            return scanner.scan;
        }
        let limit = usize::try_from(self.len)
            .unwrap_or(usize::MAX)
            .min(MAX_RECORD_BYTES);
        let mut reader = LinearReader::new_with_options(
            LinearReaderOptions::default()
                .with_emit_chunks(true)
                .with_validate_data_section_crc(true)
                .with_validate_summary_section_crc(true)
                .with_check_finishes_after_end_magic(true)
                .with_record_length_limit(limit),
        );
        let mut src = BufReader::with_capacity(1 << 16, &self.file);
        // Offset of the record being read; the start magic comes first.
        let mut offset = MAGIC.len() as u64;
        let mut records_seen = false;
        let fault = loop {
            match reader.next_event() {
                None => break None,
                Some(Err(e)) => {
                    let in_magic =
                        self.len < MAGIC.len() as u64 || matches!(e, McapError::BadMagic);
                    let at = if !records_seen && in_magic { 0 } else { offset };
                    break Some(self.fault(at, e));
                }
                Some(Ok(LinearReadEvent::ReadRequest(n))) => match src.read(reader.insert(n)) {
                    Ok(read) => reader.notify_read(read),
                    Err(e) => {
                        break Some(Error::Io {
                            path: self.path.clone(),
                            source: e,
                        })
                    }
                },
                Some(Ok(LinearReadEvent::Record { opcode, data })) => {
                    records_seen = true;
                    if let Err(e) = scanner.top_level(opcode, data, offset) {
                        break Some(self.fault(offset, e));
                    }
                    offset += RECORD_PREFIX + data.len() as u64;
                }
            }
        };
        scanner.close_loose();
        let mut scan = scanner.finish();
        scan.fault = fault;
        scan
    }
}

/// Hands every record in `bytes`, a run of whole top-level records (one chunk record, or
/// messages outside chunks), to `f`, opening chunks and checking their CRCs.
///
/// Record framing is checked here, so that a length field that points past its chunk is an
/// error, not an arithmetic overflow inside the `mcap` crate. Compressed chunks are opened by
/// `mcap`'s `LinearReader`, limited to the chunk's own sizes.
pub(crate) fn for_each_record(
    bytes: &[u8],
    mut f: impl FnMut(u8, &[u8]) -> std::result::Result<(), McapError>,
) -> std::result::Result<(), McapError> {
    for_each_framed(bytes, McapError::UnexpectedEof, |opcode, body, record| {
        if opcode != op::CHUNK {
            return f(opcode, body);
        }
        let Record::Chunk { header, data } = mcap::parse_record(op::CHUNK, body)? else {
            return Err(McapError::BadIndex);
        };
        if header.compression.is_empty() {
            if header.uncompressed_crc != 0 {
                let calculated = super::crc32(&data);
                if calculated != header.uncompressed_crc {
                    return Err(McapError::BadChunkCrc {
                        saved: header.uncompressed_crc,
                        calculated,
                    });
                }
            }
            for_each_framed(&data, McapError::UnexpectedEoc, |opcode, body, _| {
                f(opcode, body)
            })
        } else {
            let limit = usize::try_from(header.uncompressed_size.max(header.compressed_size))
                .unwrap_or(usize::MAX)
                .saturating_add(1024)
                .min(MAX_RECORD_BYTES);
            for_each_in_compressed_chunk(record, limit, &mut f)
        }
    })
}

/// Splits `bytes` into records (opcode, body, whole record); `short` is the error for a
/// record that runs past the end.
fn for_each_framed(
    bytes: &[u8],
    short: McapError,
    mut f: impl FnMut(u8, &[u8], &[u8]) -> std::result::Result<(), McapError>,
) -> std::result::Result<(), McapError> {
    let mut rest = bytes;
    while !rest.is_empty() {
        let Some((&[opcode], tail)) = rest.split_first_chunk::<1>() else {
            return Err(short);
        };
        let Some((len, tail)) = tail.split_first_chunk::<8>() else {
            return Err(short);
        };
        let len = u64::from_le_bytes(*len);
        let Some(len) = usize::try_from(len).ok().filter(|&l| l <= tail.len()) else {
            return Err(short);
        };
        let record_len = RECORD_PREFIX as usize + len;
        f(opcode, &tail[..len], &rest[..record_len])?;
        rest = &rest[record_len..];
    }
    Ok(())
}

fn for_each_in_compressed_chunk(
    record: &[u8],
    limit: usize,
    f: &mut impl FnMut(u8, &[u8]) -> std::result::Result<(), McapError>,
) -> std::result::Result<(), McapError> {
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_validate_chunk_crcs(true)
            .with_record_length_limit(limit),
    );
    let mut rest = record;
    while let Some(event) = reader.next_event() {
        match event? {
            LinearReadEvent::ReadRequest(n) => {
                let n = n.min(rest.len());
                reader.insert(n).copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
            }
            LinearReadEvent::Record { opcode, data } => f(opcode, data)?,
        }
    }
    Ok(())
}

/// Parses a message record's header and payload.
pub(crate) fn parse_message(
    data: &[u8],
) -> std::result::Result<(records::MessageHeader, &[u8]), McapError> {
    match mcap::parse_record(op::MESSAGE, data)? {
        Record::Message {
            header,
            data: Cow::Borrowed(payload),
        } => Ok((header, payload)),
        _ => Err(McapError::BadIndex),
    }
}

/// Builds the channel definitions from raw channel records and the schemas seen.
pub(crate) fn resolve_channel(
    channel: &records::Channel,
    schemas: &HashMap<u16, (String, String)>,
) -> ChannelDef {
    let schema = schemas.get(&channel.schema_id);
    ChannelDef {
        id: channel.id,
        topic: channel.topic.clone(),
        message_encoding: channel.message_encoding.clone(),
        schema_name: schema.map(|s| s.0.clone()),
        schema_encoding: schema.map(|s| s.1.clone()),
    }
}

/// State of a streaming scan.
#[derive(Default)]
struct Scanner {
    scan: Scan,
    schemas: HashMap<u16, (String, String)>,
    channels: BTreeMap<u16, records::Channel>,
    loose: Option<Segment>,
    in_summary: bool,
    chunk_buf: Vec<u8>,
}

impl Scanner {
    fn top_level(
        &mut self,
        opcode: u8,
        data: &[u8],
        offset: u64,
    ) -> std::result::Result<(), McapError> {
        if self.in_summary {
            // The summary repeats what the data section holds, and may add channels that
            // never got a message; the data section's definitions win.
            return match opcode {
                op::SCHEMA => {
                    if let Record::Schema { header, .. } = mcap::parse_record(op::SCHEMA, data)? {
                        self.schemas
                            .entry(header.id)
                            .or_insert((header.name, header.encoding));
                    }
                    Ok(())
                }
                op::CHANNEL => {
                    if let Record::Channel(c) = mcap::parse_record(op::CHANNEL, data)? {
                        self.channels.entry(c.id).or_insert(c);
                    }
                    Ok(())
                }
                _ => Ok(()),
            };
        }
        match opcode {
            op::MESSAGE => {
                let (header, _) = parse_message(data)?;
                self.message(&header);
                let record_len = RECORD_PREFIX + data.len() as u64;
                match &mut self.loose {
                    Some(seg)
                        if seg.offset + seg.len == offset && seg.len < LOOSE_SEGMENT_BYTES =>
                    {
                        seg.len += record_len;
                        seg.start = seg.start.min(header.log_time);
                        seg.end = seg.end.max(header.log_time);
                    }
                    _ => {
                        self.close_loose();
                        self.loose = Some(Segment {
                            offset,
                            len: record_len,
                            start: header.log_time,
                            end: header.log_time,
                        });
                    }
                }
            }
            op::CHUNK => {
                self.close_loose();
                let Record::Chunk { header, .. } = mcap::parse_record(op::CHUNK, data)? else {
                    return Err(McapError::BadIndex);
                };
                self.scan.chunks += 1;
                *self
                    .scan
                    .compression
                    .entry(header.compression.clone())
                    .or_default() += 1;
                let mut buf = std::mem::take(&mut self.chunk_buf);
                buf.clear();
                buf.push(op::CHUNK);
                buf.extend_from_slice(&(data.len() as u64).to_le_bytes());
                buf.extend_from_slice(data);
                let mut range: Option<(u64, u64)> = None;
                let result = for_each_record(&buf, |opcode, data| {
                    if opcode == op::MESSAGE {
                        let (header, _) = parse_message(data)?;
                        self.message(&header);
                        let t = header.log_time;
                        range = Some(range.map_or((t, t), |(a, b)| (a.min(t), b.max(t))));
                        Ok(())
                    } else {
                        self.definition(opcode, data)
                    }
                });
                self.chunk_buf = buf;
                result?;
                if let Some((start, end)) = range {
                    self.scan.segments.push(Segment {
                        offset,
                        len: RECORD_PREFIX + data.len() as u64,
                        start,
                        end,
                    });
                }
            }
            op::METADATA => {
                self.close_loose();
                if let Record::Metadata(m) = mcap::parse_record(op::METADATA, data)? {
                    self.scan.metadata.push(m);
                }
            }
            op::ATTACHMENT => {
                self.close_loose();
                self.scan.attachments += 1;
            }
            op::DATA_END => {
                self.close_loose();
                self.in_summary = true;
            }
            _ => {
                self.close_loose();
                self.definition(opcode, data)?;
            }
        }
        Ok(())
    }

    /// Header, schema and channel records, wherever they appear; others are ignored.
    fn definition(&mut self, opcode: u8, data: &[u8]) -> std::result::Result<(), McapError> {
        match opcode {
            op::HEADER => {
                if let Record::Header(h) = mcap::parse_record(op::HEADER, data)? {
                    self.scan.header = Some(h);
                }
            }
            op::SCHEMA => {
                if let Record::Schema { header, .. } = mcap::parse_record(op::SCHEMA, data)? {
                    self.schemas
                        .insert(header.id, (header.name, header.encoding));
                }
            }
            op::CHANNEL => {
                if let Record::Channel(c) = mcap::parse_record(op::CHANNEL, data)? {
                    self.channels.insert(c.id, c);
                }
            }
            _ => {}
        }
        Ok(())
    }

    fn message(&mut self, header: &records::MessageHeader) {
        self.scan.messages += 1;
        *self
            .scan
            .channel_messages
            .entry(header.channel_id)
            .or_default() += 1;
        let t = header.log_time;
        self.scan.time_range = Some(
            self.scan
                .time_range
                .map_or((t, t), |(a, b)| (a.min(t), b.max(t))),
        );
    }

    fn close_loose(&mut self) {
        if let Some(seg) = self.loose.take() {
            self.scan.segments.push(seg);
        }
    }

    fn finish(mut self) -> Scan {
        self.scan.channels = self
            .channels
            .values()
            .map(|c| (c.id, resolve_channel(c, &self.schemas)))
            .collect();
        self.scan
    }
}
