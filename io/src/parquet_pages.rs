//! The page headers of a Parquet file, checked before parquet's reader trusts them.
//!
//! The reader allocates what a page header declares before it decodes the page: a
//! buffer of `uncompressed_page_size` bytes to decompress into (zero-filled first for
//! Snappy), and for a dictionary page a slot per declared value. A few damaged bytes
//! can so ask for gigabytes, however small the file. [`check_pages`] walks the page
//! headers of every column chunk (the Thrift compact protocol: the fields it needs are
//! read, the rest skipped) and refuses a file whose pages declare more than their bytes
//! hold:
//! - a page's header and compressed bytes lie within its column chunk;
//! - a page declares at most [`MAX_RATIO`] times its compressed bytes, plus
//!   [`SLACK_BYTES`], decompressed (an uncompressed page declares its own size);
//! - a dictionary page declares at most 8 values per decompressed byte (a value takes
//!   at least one bit).
//!
//! What it does not read (an unknown page type, a header it cannot decode) it leaves to
//! the reader, which reports it.

use std::fs::File;
use std::io::{Read, Seek, SeekFrom};

use parquet::errors::ParquetError;
use parquet::file::metadata::ParquetMetaData;

/// The most a page may declare decompressed per compressed byte. Encoded Parquet
/// pages (dictionary indices, RLE levels) compress by a few times to a few hundred; a
/// thousandfold and more is what a damaged size looks like.
pub const MAX_RATIO: u64 = 4096;

/// What any page may declare decompressed beyond [`MAX_RATIO`] times its bytes.
pub const SLACK_BYTES: u64 = 1 << 20;

/// Page headers nest no deeper than this (statistics, encodings, geospatial ones);
/// deeper is damage, and would take the decoder's stack.
const MAX_DEPTH: usize = 16;

/// Checks every column chunk's page headers in `file` (whose footer is `metadata`,
/// its chunks already checked to lie within the file); returns how many pages it read.
pub(crate) fn check_pages(
    file: &mut File,
    metadata: &ParquetMetaData,
) -> Result<usize, ParquetError> {
    let mut pages = 0;
    for (g, group) in metadata.row_groups().iter().enumerate() {
        for (c, column) in group.columns().iter().enumerate() {
            let start = column
                .dictionary_page_offset()
                .unwrap_or(column.data_page_offset());
            let (Ok(start), Ok(size)) = (
                u64::try_from(start),
                u64::try_from(column.compressed_size()),
            ) else {
                continue;
            };
            pages += check_chunk(file, start, start.saturating_add(size)).map_err(|e| {
                ParquetError::General(format!(
                    "row group {g}, column {c} ({}): {e}",
                    column.column_path()
                ))
            })?;
        }
    }
    Ok(pages)
}

/// The fields of a page header that say what the reader will allocate.
#[derive(Debug, Default, PartialEq, Eq)]
struct PageSizes {
    /// Thrift field 1: 0 data, 1 index, 2 dictionary, 3 data v2.
    page_type: i32,
    uncompressed: i64,
    compressed: i64,
    /// A dictionary page's declared values (its header's field 1).
    dictionary_values: Option<i64>,
}

/// Walks the pages of the chunk at `start..end` of `file`; returns how many it read.
fn check_chunk(file: &mut File, start: u64, end: u64) -> Result<usize, String> {
    let mut at = start;
    let mut pages = 0;
    while at < end {
        // A header is tens of bytes; statistics can make it longer: read more as needed.
        let mut want = 4096u64.min(end - at);
        let (sizes, header_len) = loop {
            file.seek(SeekFrom::Start(at))
                .map_err(|e| format!("cannot seek to offset {at}: {e}"))?;
            let mut buf = Vec::with_capacity(want as usize);
            file.by_ref()
                .take(want)
                .read_to_end(&mut buf)
                .map_err(|e| format!("cannot read offset {at}: {e}"))?;
            match page_sizes(&buf) {
                Ok(found) => break found,
                Err(Undecoded::Short) if want < end - at && buf.len() as u64 == want => {
                    want = want.saturating_mul(4).min(end - at);
                }
                // Not a header this decoder reads: the reader will say what it is.
                Err(_) => return Ok(pages),
            }
        };
        check_page(&sizes).map_err(|e| format!("the page at offset {at} {e}"))?;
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
fn check_page(p: &PageSizes) -> Result<(), String> {
    if p.compressed < 0 || p.uncompressed < 0 {
        return Err(format!(
            "declares a negative size ({} compressed, {} decompressed)",
            p.compressed, p.uncompressed
        ));
    }
    let room = (p.compressed as u64)
        .saturating_mul(MAX_RATIO)
        .saturating_add(SLACK_BYTES);
    if p.uncompressed as u64 > room {
        return Err(format!(
            "declares {} bytes decompressed from {} (at most {MAX_RATIO} times as many, \
             plus {SLACK_BYTES}, are read)",
            p.uncompressed, p.compressed
        ));
    }
    if let Some(values) = p.dictionary_values {
        if values < 0 || values as u64 > (p.uncompressed as u64).saturating_mul(8) {
            return Err(format!(
                "is a dictionary page that declares {values} values in {} bytes",
                p.uncompressed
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
    /// It is not a page header this decoder reads.
    Damaged,
}

/// The sizes a page header at the start of `buf` declares, and the header's length.
fn page_sizes(buf: &[u8]) -> Result<(PageSizes, usize), Undecoded> {
    let mut d = Compact { buf, at: 0 };
    let mut sizes = PageSizes::default();
    let mut seen = [false; 3];
    let read = d.fields(0, |d, id, ty| {
        match (id, ty) {
            (1..=3, I32) => {
                let v = d.zigzag()?;
                seen[id as usize - 1] = true;
                match id {
                    1 => sizes.page_type = v as i32,
                    2 => sizes.uncompressed = v,
                    _ => sizes.compressed = v,
                }
            }
            // The dictionary page header: its field 1 is the number of values.
            (7, STRUCT) => d.fields(1, |d, id, ty| {
                if (id, ty) == (1, I32) {
                    sizes.dictionary_values = Some(d.zigzag()?);
                    Ok(())
                } else {
                    d.skip(ty, 2)
                }
            })?,
            _ => d.skip(ty, 1)?,
        }
        Ok(())
    });
    read?;
    if seen.iter().all(|&s| s) && (0..=3).contains(&sizes.page_type) {
        Ok((sizes, d.at))
    } else {
        Err(Undecoded::Damaged)
    }
}

// Thrift compact protocol field types.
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

/// A Thrift compact protocol decoder over bytes, reading just enough to skip.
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
        for shift in (0..64).step_by(7) {
            let b = self.byte()?;
            v |= u64::from(b & 0x7f) << shift;
            if b & 0x80 == 0 {
                return Ok(v);
            }
        }
        Err(Undecoded::Damaged)
    }

    fn zigzag(&mut self) -> Result<i64, Undecoded> {
        let v = self.varint()?;
        Ok((v >> 1) as i64 ^ -((v & 1) as i64))
    }

    fn advance(&mut self, n: u64) -> Result<(), Undecoded> {
        let end = usize::try_from(n)
            .ok()
            .and_then(|n| self.at.checked_add(n))
            .ok_or(Undecoded::Damaged)?;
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
            if b == 0 {
                return Ok(());
            }
            let (delta, ty) = (b >> 4, b & 0x0f);
            let id = if delta == 0 {
                i16::try_from(self.zigzag()?).map_err(|_| Undecoded::Damaged)?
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
                let n = match b >> 4 {
                    15 => self.varint()?,
                    n => u64::from(n),
                };
                self.elements(n, b & 0x0f, depth)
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
            _ => Err(Undecoded::Damaged),
        }
    }

    /// Skips `n` elements of type `ty` of a list or set.
    fn elements(&mut self, n: u64, ty: u8, depth: usize) -> Result<(), Undecoded> {
        for _ in 0..n {
            self.element(ty, depth)?;
        }
        Ok(())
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

    /// Each column chunk's pages as this decoder reads their headers, walked to the
    /// chunk's end, and as parquet's own page reader gives them.
    fn both_ways(path: &Path) -> (Vec<PageSizes>, Vec<PageSizes>) {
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
                    let (sizes, len) = page_sizes(&buf).unwrap();
                    LONGEST.with(|l| l.set(l.get().max(len)));
                    at += len as u64 + sizes.compressed as u64;
                    ours.push(sizes);
                }
                assert_eq!(at, end as u64, "the headers walk to the chunk's end");
                let mut pages = group.get_column_page_reader(c).unwrap();
                while let Some(page) = pages.get_next_page().unwrap() {
                    let (page_type, dictionary_values) = match &page {
                        Page::DataPage { .. } => (0, None),
                        Page::DictionaryPage { num_values, .. } => {
                            (2, Some(i64::from(*num_values)))
                        }
                        Page::DataPageV2 { .. } => (3, None),
                    };
                    theirs.push((page_type, page.buffer().len() as i64, dictionary_values));
                }
            }
        }
        let theirs = theirs
            .into_iter()
            .zip(&ours)
            .map(|((page_type, len, dictionary_values), o)| PageSizes {
                page_type,
                // A v2 page's buffer holds its levels and its decompressed values.
                uncompressed: len,
                compressed: o.compressed,
                dictionary_values,
            })
            .collect();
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
            kinds.extend(ours.iter().map(|p| p.page_type));
            let metadata = SerializedFileReader::new(File::open(&path).unwrap())
                .unwrap()
                .metadata()
                .clone();
            let checked = check_pages(&mut File::open(&path).unwrap(), &metadata).unwrap();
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
        fn zigzag(out: &mut Vec<u8>, v: i64) {
            let mut z = ((v << 1) ^ (v >> 63)) as u64;
            while z >= 0x80 {
                out.push((z as u8) | 0x80);
                z >>= 7;
            }
            out.push(z as u8);
        }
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

    #[test]
    fn pages_declaring_more_than_their_bytes_hold_are_refused() {
        let read = |h: Vec<u8>| check_page(&page_sizes(&h).unwrap().0);
        assert!(read(header(0, 5000, 100, None)).is_ok());
        let err = read(header(0, 2_000_000_000, 100, None)).unwrap_err();
        assert!(
            err.contains("2000000000 bytes decompressed from 100"),
            "{err}"
        );
        assert!(read(header(0, 40, -1, None)).is_err());
        assert!(read(header(2, 100, 100, Some(800))).is_ok());
        let err = read(header(2, 32, 32, Some(1_207_959_551))).unwrap_err();
        assert!(err.contains("1207959551 values in 32 bytes"), "{err}");
        assert!(read(header(2, 100, 100, Some(-4))).is_err());
    }

    #[test]
    fn damaged_headers_decode_to_an_answer_not_a_panic() {
        let whole = header(2, 100, 100, Some(8));
        for cut in 0..whole.len() {
            assert_eq!(page_sizes(&whole[..cut]).unwrap_err(), Undecoded::Short);
        }
        // Structs in structs, deeper than any page header.
        let mut deep = vec![0x15, 0x00, 0x15, 0x02, 0x15, 0x02];
        deep.extend(std::iter::repeat_n(0x1c, 10_000));
        assert_eq!(page_sizes(&deep).unwrap_err(), Undecoded::Damaged);
        let mut rng = SplitMix64::new(11);
        for _ in 0..20_000 {
            let n = (rng.next_f64() * 64.0) as usize;
            let bytes: Vec<u8> = (0..n).map(|_| (rng.next_f64() * 256.0) as u8).collect();
            if let Ok((sizes, len)) = page_sizes(&bytes) {
                assert!(len <= bytes.len());
                let _ = check_page(&sizes);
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
}
