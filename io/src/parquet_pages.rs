//! The page headers of a Parquet file, checked before parquet's reader trusts them.
//!
//! The reader allocates what a page header declares before it decodes the page: a
//! buffer of `uncompressed_page_size` bytes to decompress into (zero-filled first for
//! Snappy), and for a dictionary page a slot per declared value. A few damaged bytes
//! can so ask for gigabytes, however small the file. [`check_pages`] walks the page
//! headers of every column chunk and refuses a file whose pages declare more than their
//! bytes can hold:
//! - every column chunk lies within the file, and a page's header and compressed bytes
//!   within its column chunk;
//! - a compressed page declares at most what its codec can make of its bytes: Snappy
//!   at most [`SNAPPY_RATIO`] times them (the format's own limit is about 21), any
//!   other codec [`MAX_RATIO`] times, plus [`SLACK_BYTES`] (a page of one value repeated
//!   compresses by thousands under zstd, and pages are about 1 MiB);
//! - a dictionary page declares no more values than its bytes hold at the smallest
//!   size a value of its column's type takes (1 bit for booleans, 4 bytes for 32-bit
//!   numbers and for strings' length prefixes, 8, 12, or a fixed length).
//!
//! The headers are Thrift compact structs. The decoder reads them as parquet does,
//! which reads a known field by its id whatever type the header gives it, and skips
//! the others by their type; a header that does not decode is refused, as a page
//! parquet would read otherwise than this check is no page to trust.

use std::fs::File;
use std::io::{Read, Seek, SeekFrom};

use parquet::basic::{Compression, Type as PhysicalType};
use parquet::errors::ParquetError;
use parquet::file::metadata::{ColumnChunkMetaData, ParquetMetaData};

/// The most a Snappy page may declare decompressed per compressed byte.
pub const SNAPPY_RATIO: u64 = 32;

/// The most a page of another codec may declare decompressed per compressed byte.
pub const MAX_RATIO: u64 = 4096;

/// What any compressed page may declare decompressed beyond its codec's ratio.
pub const SLACK_BYTES: u64 = 16 << 20;

/// The longest page header read: page statistics can make a header long, but not this.
pub const MAX_HEADER_BYTES: usize = 16 << 20;

/// How deep structs and collections nest before a skip gives up (parquet's own limit).
const MAX_DEPTH: usize = 64;

/// Checks that every column chunk of `file` (`len` bytes, whose footer is `metadata`)
/// lies within the file, as the reader panics on a negative offset or size, and walks
/// its page headers; returns how many pages it read.
pub(crate) fn check_pages(
    file: &mut File,
    len: u64,
    metadata: &ParquetMetaData,
) -> Result<usize, ParquetError> {
    let mut pages = 0;
    for (g, group) in metadata.row_groups().iter().enumerate() {
        for (c, column) in group.columns().iter().enumerate() {
            let place = || format!("row group {g}, column {c} ({})", column.column_path());
            let start = column
                .dictionary_page_offset()
                .unwrap_or(column.data_page_offset());
            let size = column.compressed_size();
            let range = u64::try_from(start).ok().and_then(|s| {
                let end = s.checked_add(u64::try_from(size).ok()?)?;
                (end <= len).then_some((s, end))
            });
            let Some((start, end)) = range else {
                return Err(ParquetError::General(format!(
                    "{} declares {size} bytes at offset {start}, outside the file ({len} bytes)",
                    place()
                )));
            };
            pages += check_chunk(file, start, end, &Rules::of(column))
                .map_err(|e| ParquetError::General(format!("{}: {e}", place())))?;
        }
    }
    Ok(pages)
}

/// What a column chunk's pages may declare.
#[derive(Debug, Clone, Copy)]
struct Rules {
    /// The chunk is not compressed: nothing reads a page's declared decompressed size.
    uncompressed: bool,
    /// Decompressed bytes per compressed byte.
    ratio: u64,
    /// The fewest bits a dictionary value takes.
    value_bits: u64,
}

impl Rules {
    fn of(column: &ColumnChunkMetaData) -> Self {
        let ratio = match column.compression() {
            Compression::SNAPPY => SNAPPY_RATIO,
            _ => MAX_RATIO,
        };
        let value_bits = match column.column_type() {
            PhysicalType::BOOLEAN => 1,
            PhysicalType::INT32 | PhysicalType::FLOAT | PhysicalType::BYTE_ARRAY => 32,
            PhysicalType::INT64 | PhysicalType::DOUBLE => 64,
            PhysicalType::INT96 => 96,
            PhysicalType::FIXED_LEN_BYTE_ARRAY => {
                8 * u64::try_from(column.column_descr().type_length())
                    .unwrap_or(0)
                    .max(1)
            }
        };
        Self {
            uncompressed: column.compression() == Compression::UNCOMPRESSED,
            ratio,
            value_bits,
        }
    }
}

/// The fields of a page header that say what the reader will allocate.
#[derive(Debug, Default, PartialEq, Eq)]
struct PageSizes {
    /// Field 1: 0 data, 1 index, 2 dictionary, 3 data v2.
    page_type: i32,
    uncompressed: i32,
    compressed: i32,
    /// A dictionary page's declared values (its header's field 1).
    dictionary_values: Option<i32>,
    /// A v2 data page's `is_compressed` (its header's field 7; absent means true).
    v2_compressed: Option<bool>,
}

/// Reads a file forward in windows, so that many small page headers cost one read.
struct Window<'f> {
    file: &'f mut File,
    /// The file offset of `buf[0]`.
    at: u64,
    buf: Vec<u8>,
}

impl Window<'_> {
    /// The bytes from offset `from` on, at least `want` of them (fewer only at `end`),
    /// read if the window does not hold them.
    fn bytes(&mut self, from: u64, want: usize, end: u64) -> Result<&[u8], String> {
        let held_to = self.at + self.buf.len() as u64;
        let need_to = from.saturating_add(want as u64).min(end);
        if from < self.at || need_to > held_to {
            let take = (want.max(64 << 10) as u64).min(end.saturating_sub(from));
            self.file
                .seek(SeekFrom::Start(from))
                .map_err(|e| format!("cannot seek to offset {from}: {e}"))?;
            self.buf.clear();
            self.file
                .by_ref()
                .take(take)
                .read_to_end(&mut self.buf)
                .map_err(|e| format!("cannot read offset {from}: {e}"))?;
            self.at = from;
        }
        let skip = usize::try_from(from - self.at).unwrap_or(usize::MAX);
        Ok(self.buf.get(skip..).unwrap_or_default())
    }
}

/// Walks the pages of the chunk at `start..end` of `file`; returns how many it read.
fn check_chunk(file: &mut File, start: u64, end: u64, rules: &Rules) -> Result<usize, String> {
    let mut window = Window {
        file,
        at: 0,
        buf: Vec::new(),
    };
    let mut at = start;
    let mut pages = 0;
    while at < end {
        // A header is tens of bytes; statistics can make it longer: read more as needed.
        let mut want = 4096usize;
        let (sizes, header_len) = loop {
            let bytes = window.bytes(at, want, end)?;
            let held = bytes.len();
            match page_sizes(bytes) {
                Ok(found) => break found,
                Err(Undecoded::Short) if (held as u64) < end - at && want < MAX_HEADER_BYTES => {
                    want = want.saturating_mul(4).min(MAX_HEADER_BYTES);
                }
                Err(Undecoded::Short) => {
                    return Err(format!(
                        "the page header at offset {at} runs past {} bytes",
                        held.min(MAX_HEADER_BYTES)
                    ))
                }
                Err(Undecoded::Damaged) => {
                    return Err(format!("the page header at offset {at} does not decode"))
                }
            }
        };
        check_page(&sizes, rules).map_err(|e| format!("the page at offset {at} {e}"))?;
        pages += 1;
        let next = at
            .checked_add(header_len as u64)
            .and_then(|a| a.checked_add(u64::try_from(sizes.compressed).ok()?));
        match next {
            Some(next) if next <= end => at = next,
            _ => {
                return Err(format!(
                    "the page at offset {at} declares {} bytes, past its column chunk's end \
                     at {end}",
                    sizes.compressed
                ))
            }
        }
    }
    Ok(pages)
}

/// What one page's header declares, against what its bytes can hold.
fn check_page(p: &PageSizes, rules: &Rules) -> Result<(), String> {
    if p.compressed < 0 || p.uncompressed < 0 {
        return Err(format!(
            "declares a negative size ({} compressed, {} decompressed)",
            p.compressed, p.uncompressed
        ));
    }
    let (compressed, uncompressed) = (p.compressed as u64, p.uncompressed as u64);
    // The codec reads the declared size only when it decompresses.
    let decompressed = !rules.uncompressed && p.v2_compressed != Some(false);
    if decompressed {
        let room = compressed
            .saturating_mul(rules.ratio)
            .saturating_add(SLACK_BYTES);
        if uncompressed > room {
            return Err(format!(
                "declares {uncompressed} bytes decompressed from {compressed} (this codec is \
                 read to {} times its bytes, plus {SLACK_BYTES})",
                rules.ratio
            ));
        }
    }
    if let Some(values) = p.dictionary_values {
        // Parquet checks that a decompressed page has its declared size before it reads
        // the dictionary; an uncompressed one has its own bytes.
        let bytes = if decompressed {
            uncompressed
        } else {
            compressed
        };
        let room = bytes.saturating_mul(8) / rules.value_bits.max(1);
        if values < 0 || values as u64 > room {
            return Err(format!(
                "is a dictionary page that declares {values} values in {bytes} bytes"
            ));
        }
    }
    Ok(())
}

/// Why a header did not decode.
#[derive(Debug, PartialEq, Eq)]
enum Undecoded {
    /// It runs past the bytes read.
    Short,
    /// It is not a page header parquet reads.
    Damaged,
}

/// The sizes a page header at the start of `buf` declares, and the header's length.
fn page_sizes(buf: &[u8]) -> Result<(PageSizes, usize), Undecoded> {
    let mut d = Compact { buf, at: 0 };
    let mut sizes = PageSizes::default();
    let mut seen = [false; 3];
    // The fields parquet reads by id (`PageHeader::read_thrift_without_stats`).
    d.fields(0, |d, id, ty| {
        match id {
            1..=4 => {
                let v = d.i32()?;
                match id {
                    1 => sizes.page_type = v,
                    2 => sizes.uncompressed = v,
                    3 => sizes.compressed = v,
                    _ => {}
                }
                if id <= 3 {
                    seen[id as usize - 1] = true;
                }
            }
            // The data page header: fields 1–4 are an i32 and three encodings.
            5 => d.fields(1, |d, id, ty| match id {
                1..=4 => d.i32().map(drop),
                _ => d.skip(ty, 2),
            })?,
            6 => d.fields(1, |d, _, ty| d.skip(ty, 2))?,
            // The dictionary page header: values, encoding, sorted.
            7 => d.fields(1, |d, id, ty| match id {
                1 => {
                    sizes.dictionary_values = Some(d.i32()?);
                    Ok(())
                }
                2 => d.i32().map(drop),
                3 => Ok(()),
                _ => d.skip(ty, 2),
            })?,
            // The v2 data page header: six i32s (one an encoding), is_compressed.
            8 => d.fields(1, |d, id, ty| match id {
                1..=6 => d.i32().map(drop),
                7 => {
                    sizes.v2_compressed = Some(ty == TRUE);
                    Ok(())
                }
                _ => d.skip(ty, 2),
            })?,
            _ => d.skip(ty, 1)?,
        }
        Ok(())
    })?;
    if seen.iter().all(|&s| s) && (0..=3).contains(&sizes.page_type) {
        Ok((sizes, d.at))
    } else {
        Err(Undecoded::Damaged)
    }
}

// Thrift compact protocol types.
const TRUE: u8 = 1;
const FALSE: u8 = 2;
const BYTE: u8 = 3;
const I16: u8 = 4;
const I32: u8 = 5;
const I64: u8 = 6;
const DOUBLE: u8 = 7;
const BINARY: u8 = 8;
const LIST: u8 = 9;
const SET: u8 = 10;
const MAP: u8 = 11;
const STRUCT: u8 = 12;
const UUID: u8 = 13;

/// A Thrift compact protocol decoder over bytes, reading as parquet's does
/// (`parquet_thrift.rs`): varints of any length, an i32 truncated from the zigzag i64,
/// a field byte with a zero type as the stop.
struct Compact<'a> {
    buf: &'a [u8],
    at: usize,
}

impl Compact<'_> {
    fn byte(&mut self) -> Result<u8, Undecoded> {
        let b = *self.buf.get(self.at).ok_or(Undecoded::Short)?;
        self.at += 1;
        Ok(b)
    }

    fn varint(&mut self) -> Result<u64, Undecoded> {
        let mut v = 0u64;
        let mut shift = 0u32;
        loop {
            let b = self.byte()?;
            v |= u64::from(b & 0x7f).wrapping_shl(shift);
            if b & 0x80 == 0 {
                return Ok(v);
            }
            shift = shift.wrapping_add(7);
        }
    }

    fn zigzag(&mut self) -> Result<i64, Undecoded> {
        let v = self.varint()?;
        Ok((v >> 1) as i64 ^ -((v & 1) as i64))
    }

    fn i32(&mut self) -> Result<i32, Undecoded> {
        Ok(self.zigzag()? as i32)
    }

    fn advance(&mut self, n: u64) -> Result<(), Undecoded> {
        let end = usize::try_from(n)
            .ok()
            .and_then(|n| self.at.checked_add(n))
            .ok_or(Undecoded::Short)?;
        if end > self.buf.len() {
            return Err(Undecoded::Short);
        }
        self.at = end;
        Ok(())
    }

    /// The fields of a struct up to its stop, each handed to `field` with its id and
    /// type; `depth` is the struct's nesting.
    fn fields(
        &mut self,
        depth: usize,
        mut field: impl FnMut(&mut Self, i16, u8) -> Result<(), Undecoded>,
    ) -> Result<(), Undecoded> {
        if depth > MAX_DEPTH {
            return Err(Undecoded::Damaged);
        }
        let mut last: i16 = 0;
        loop {
            let b = self.byte()?;
            let ty = b & 0x0f;
            if ty == 0 {
                return Ok(());
            }
            let delta = b >> 4;
            let id = if delta == 0 {
                self.zigzag()? as i16
            } else {
                last.checked_add(i16::from(delta))
                    .ok_or(Undecoded::Damaged)?
            };
            last = id;
            field(self, id, ty)?;
        }
    }

    /// Skips one value of type `ty` (a field's: booleans carry their value in the
    /// type) at nesting `depth`.
    fn skip(&mut self, ty: u8, depth: usize) -> Result<(), Undecoded> {
        if depth > MAX_DEPTH {
            return Err(Undecoded::Damaged);
        }
        match ty {
            TRUE | FALSE => Ok(()),
            BYTE => self.advance(1),
            I16 | I32 | I64 => self.varint().map(drop),
            DOUBLE => self.advance(8),
            BINARY => {
                let n = self.varint()?;
                self.advance(n)
            }
            LIST | SET => {
                let b = self.byte()?;
                if b == 0 {
                    return Ok(());
                }
                let n = match b >> 4 {
                    15 => self.varint()?,
                    n => u64::from(n),
                };
                for _ in 0..n {
                    self.element(b & 0x0f, depth)?;
                }
                Ok(())
            }
            MAP => {
                let n = self.varint()?;
                if n == 0 {
                    return Ok(());
                }
                let kinds = self.byte()?;
                for _ in 0..n {
                    self.element(kinds >> 4, depth)?;
                    self.element(kinds & 0x0f, depth)?;
                }
                Ok(())
            }
            STRUCT => self.fields(depth + 1, |d, _, ty| d.skip(ty, depth + 1)),
            UUID => self.advance(16),
            _ => Err(Undecoded::Damaged),
        }
    }

    /// Skips one element of a collection: there a boolean takes a byte.
    fn element(&mut self, ty: u8, depth: usize) -> Result<(), Undecoded> {
        if self.at >= self.buf.len() {
            return Err(Undecoded::Short);
        }
        match ty {
            TRUE | FALSE => self.advance(1),
            _ => self.skip(ty, depth + 1),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests may unwrap")]
mod tests {
    use super::*;
    use crate::arrow::write_parquet;
    use crate::test_support::demo;
    use jointplan_schemas::rng::SplitMix64;
    use jointplan_schemas::ArrowRecord;
    use jointplan_schemas::Observation;
    use parquet::arrow::ArrowWriter;
    use parquet::basic::{Compression, ZstdLevel};
    use parquet::column::page::Page;
    use parquet::file::properties::{WriterProperties, WriterVersion};
    use parquet::file::reader::{FileReader, SerializedFileReader};
    use std::path::Path;

    thread_local! {
        /// The longest header `both_ways` met.
        static LONGEST: std::cell::Cell<usize> = const { std::cell::Cell::new(0) };
    }

    /// A page as both readers see it: type, decompressed size, dictionary values, and
    /// for a v2 page whether its values are compressed.
    type Seen = (i32, i64, Option<i64>, Option<bool>);

    /// Each column chunk's pages as this decoder reads their headers, walked to the
    /// chunk's end, and as parquet's own page reader gives them.
    fn both_ways(path: &Path) -> (Vec<Seen>, Vec<Seen>) {
        let mut file = File::open(path).unwrap();
        let reader = SerializedFileReader::new(File::open(path).unwrap()).unwrap();
        let (mut ours, mut theirs) = (Vec::new(), Vec::new());
        for g in 0..reader.num_row_groups() {
            let group = reader.get_row_group(g).unwrap();
            for c in 0..group.num_columns() {
                let meta = group.metadata().column(c);
                let start = meta
                    .dictionary_page_offset()
                    .unwrap_or(meta.data_page_offset());
                let end = start + meta.compressed_size();
                let mut at = start as u64;
                while at < end as u64 {
                    file.seek(SeekFrom::Start(at)).unwrap();
                    let mut buf = Vec::new();
                    file.by_ref().take(1 << 16).read_to_end(&mut buf).unwrap();
                    let (p, len) = page_sizes(&buf).unwrap();
                    LONGEST.with(|l| l.set(l.get().max(len)));
                    at += len as u64 + p.compressed as u64;
                    let v2 = (p.page_type == 3).then(|| p.v2_compressed.unwrap_or(true));
                    ours.push((
                        p.page_type,
                        i64::from(p.uncompressed),
                        p.dictionary_values.map(i64::from),
                        v2,
                    ));
                }
                assert_eq!(at, end as u64, "the headers walk to the chunk's end");
                let mut pages = group.get_column_page_reader(c).unwrap();
                while let Some(page) = pages.get_next_page().unwrap() {
                    // A page's buffer holds what it decompressed to (a v2 page's levels
                    // and values).
                    let len = page.buffer().len() as i64;
                    theirs.push(match &page {
                        Page::DataPage { .. } => (0, len, None, None),
                        Page::DictionaryPage { num_values, .. } => {
                            (2, len, Some(i64::from(*num_values)), None)
                        }
                        Page::DataPageV2 { is_compressed, .. } => {
                            (3, len, None, Some(*is_compressed))
                        }
                    });
                }
            }
        }
        (ours, theirs)
    }

    #[test]
    fn headers_read_as_parquet_reads_the_pages() {
        let dir = tempfile::tempdir().unwrap();
        let rows = demo(3, 400);
        let v1 = dir.path().join("v1.parquet");
        write_parquet(&v1, &rows).unwrap();
        let v2 = dir.path().join("v2.parquet");
        for (path, compression) in [
            (&v2, Compression::SNAPPY),
            (&dir.path().join("plain.parquet"), Compression::UNCOMPRESSED),
            (
                &dir.path().join("zstd2.parquet"),
                Compression::ZSTD(ZstdLevel::default()),
            ),
        ] {
            let batch = Observation::to_record_batch(&rows).unwrap();
            let props = WriterProperties::builder()
                .set_writer_version(WriterVersion::PARQUET_2_0)
                .set_compression(compression)
                .set_data_page_row_count_limit(100)
                .build();
            let mut w =
                ArrowWriter::try_new(File::create(path).unwrap(), batch.schema(), Some(props))
                    .unwrap();
            w.write(&batch).unwrap();
            w.close().unwrap();
        }
        // Page statistics of long names: headers longer than the first read.
        let mut long = rows.clone();
        for (i, o) in long.iter_mut().enumerate() {
            o.robot = format!("{}-{}", "r".repeat(9000), i % 3);
        }
        let batch = Observation::to_record_batch(&long).unwrap();
        let props = WriterProperties::builder()
            .set_statistics_enabled(parquet::file::properties::EnabledStatistics::Page)
            .set_write_page_header_statistics(true)
            .set_statistics_truncate_length(None)
            .set_data_page_row_count_limit(100)
            .set_dictionary_enabled(false)
            .build();
        let stats = dir.path().join("stats.parquet");
        let mut w =
            ArrowWriter::try_new(File::create(&stats).unwrap(), batch.schema(), Some(props))
                .unwrap();
        w.write(&batch).unwrap();
        w.close().unwrap();
        let mut kinds = std::collections::BTreeSet::new();
        for name in ["v1", "v2", "plain", "zstd2", "stats"] {
            let path = dir.path().join(format!("{name}.parquet"));
            let (ours, theirs) = both_ways(&path);
            assert!(ours.len() > 10, "{name}: {} pages", ours.len());
            assert_eq!(ours, theirs, "{name}");
            kinds.extend(ours.iter().map(|p| p.0));
            let metadata = SerializedFileReader::new(File::open(&path).unwrap())
                .unwrap()
                .metadata()
                .clone();
            let checked = check_pages(
                &mut File::open(&path).unwrap(),
                std::fs::metadata(&path).unwrap().len(),
                &metadata,
            )
            .unwrap();
            assert_eq!(checked, ours.len(), "{name}: every page checked");
        }
        assert_eq!(
            kinds,
            [0, 2, 3].into(),
            "data, dictionary and v2 data pages met"
        );
        let longest = LONGEST.with(std::cell::Cell::get);
        assert!(longest > 4096, "the longest header has {longest} bytes");
    }

    /// A page header in the compact protocol: type, sizes, and for a dictionary page
    /// its header with `values`.
    fn header(page_type: i64, uncompressed: i64, compressed: i64, values: Option<i64>) -> Vec<u8> {
        let mut out = Vec::new();
        for v in [page_type, uncompressed, compressed] {
            out.push(0x15); // the next field id, an i32
            zigzag(&mut out, v);
        }
        if let Some(values) = values {
            out.push(0x4c); // field 7 (3 + 4), a struct
            out.push(0x15);
            zigzag(&mut out, values);
            out.push(0x15); // its encoding
            zigzag(&mut out, 0);
            out.push(0);
        }
        out.push(0);
        out
    }

    fn zigzag(out: &mut Vec<u8>, v: i64) {
        let mut z = ((v << 1) ^ (v >> 63)) as u64;
        while z >= 0x80 {
            out.push((z as u8) | 0x80);
            z >>= 7;
        }
        out.push(z as u8);
    }

    const ZSTD: Rules = Rules {
        uncompressed: false,
        ratio: MAX_RATIO,
        value_bits: 1,
    };

    fn read(h: &[u8], rules: Rules) -> Result<(), String> {
        check_page(&page_sizes(h).unwrap().0, &rules)
    }

    #[test]
    fn pages_declaring_more_than_their_bytes_hold_are_refused() {
        assert!(read(&header(0, 5000, 100, None), ZSTD).is_ok());
        let err = read(&header(0, 2_000_000_000, 100, None), ZSTD).unwrap_err();
        assert!(
            err.contains("2000000000 bytes decompressed from 100"),
            "{err}"
        );
        assert!(read(&header(0, 40, -1, None), ZSTD).is_err());
        assert!(read(&header(2, 100, 100, Some(800)), ZSTD).is_ok());
        let err = read(&header(2, 32, 32, Some(1_207_959_551)), ZSTD).unwrap_err();
        assert!(err.contains("1207959551 values in 32 bytes"), "{err}");
        assert!(read(&header(2, 100, 100, Some(-4)), ZSTD).is_err());
        // Sizes are i32s, as parquet reads them: 2^32 + 32 is 32.
        let p = page_sizes(&header(0, (1 << 32) + 32, 100, None)).unwrap().0;
        assert_eq!(p.uncompressed, 32);
    }

    #[test]
    fn each_codec_and_type_has_its_bound() {
        let snappy = Rules {
            ratio: SNAPPY_RATIO,
            ..ZSTD
        };
        let big = (100 * SNAPPY_RATIO + SLACK_BYTES + 1) as i64;
        assert!(read(&header(0, big, 100, None), ZSTD).is_ok());
        assert!(read(&header(0, big, 100, None), snappy).is_err());
        // An uncompressed chunk's declared size is never read; its dictionary holds
        // what its own bytes hold.
        let plain = Rules {
            uncompressed: true,
            value_bits: 64,
            ..ZSTD
        };
        assert!(read(&header(0, i32::MAX.into(), 10, None), plain).is_ok());
        assert!(read(&header(2, 1 << 30, 32, Some(4)), plain).is_ok());
        let err = read(&header(2, 1 << 30, 32, Some(5)), plain).unwrap_err();
        assert!(err.contains("5 values in 32 bytes"), "{err}");
        // A v2 page whose values are not compressed: the same.
        let mut v2 = header(3, i32::MAX.into(), 10, None);
        v2.pop();
        v2.extend([0x58, 0x15, 0x00, 0x62, 0x00, 0x00]); // field 8: its field 1, field 7 false
        assert!(read(&v2, ZSTD).is_ok());
        assert_eq!(page_sizes(&v2).unwrap().0.v2_compressed, Some(false));
    }

    #[test]
    fn a_known_field_is_read_by_its_id_whatever_its_type() {
        // Field 2 said to be binary: parquet reads an i32 there all the same.
        let mut h = vec![0x15];
        zigzag(&mut h, 0);
        h.push(0x18);
        zigzag(&mut h, 2_000_000_000);
        h.push(0x15);
        zigzag(&mut h, 100);
        h.push(0x4b); // field 7 said to be a map: read as the dictionary header
        h.push(0x16); // its field 1 said to be an i64
        zigzag(&mut h, 1 << 30);
        h.extend([0x00, 0x00]);
        let (p, len) = page_sizes(&h).unwrap();
        assert_eq!(len, h.len());
        assert_eq!(
            (p.uncompressed, p.dictionary_values),
            (2_000_000_000, Some(1 << 30))
        );
        assert!(check_page(&p, &ZSTD).is_err());
    }

    #[test]
    fn damaged_headers_decode_to_an_answer_not_a_panic() {
        let whole = header(2, 100, 100, Some(8));
        for cut in 0..whole.len() {
            assert_eq!(page_sizes(&whole[..cut]).unwrap_err(), Undecoded::Short);
        }
        // An unknown field of structs in structs, deeper than parquet skips.
        let mut deep = whole.clone();
        deep.pop(); // the header's stop
        deep.push(0x2c); // field 9 (7 + 2), a struct: skipped by its type
        deep.extend(std::iter::repeat_n(0x1c, 10_000));
        assert_eq!(page_sizes(&deep).unwrap_err(), Undecoded::Damaged);
        let mut rng = SplitMix64::new(11);
        for _ in 0..20_000 {
            let n = (rng.next_f64() * 64.0) as usize;
            let bytes: Vec<u8> = (0..n).map(|_| (rng.next_f64() * 256.0) as u8).collect();
            if let Ok((sizes, len)) = page_sizes(&bytes) {
                assert!(len <= bytes.len());
                let _ = check_page(&sizes, &ZSTD);
            }
        }
    }

    #[test]
    fn the_fuzzed_dictionary_page_is_refused_at_open() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../fuzz/regressions/parquet/oom-36151ae1cc495762f223277f9a6381de90781223");
        let err = crate::arrow::parquet_batches::<Observation>(&path)
            .err()
            .unwrap();
        let text = err.to_string();
        assert!(text.contains("dictionary page that declares"), "{text}");
    }

    #[test]
    fn a_header_that_does_not_decode_refuses_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rows.parquet");
        write_parquet(&path, &demo(2, 50)).unwrap();
        let metadata = SerializedFileReader::new(File::open(&path).unwrap())
            .unwrap()
            .metadata()
            .clone();
        let column = metadata.row_group(0).column(1);
        let at = column
            .dictionary_page_offset()
            .unwrap_or(column.data_page_offset()) as usize;
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[at] = 0; // a stop where the header's first field was
        std::fs::write(&path, &bytes).unwrap();
        let err = crate::arrow::parquet_batches::<Observation>(&path)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("row group 0, column 1"), "{err}");
        assert!(
            err.contains(&format!("page header at offset {at} does not decode")),
            "{err}"
        );
    }
}
