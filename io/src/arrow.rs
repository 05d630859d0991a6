//! Arrow IPC files and Parquet files of any jointplan record type.
//!
//! Rows are converted with [`ArrowRecord`] in batches of [`BATCH_ROWS`], so a big export
//! never builds one giant batch, and readers hand back one batch at a time
//! ([`ipc_batches`], [`parquet_batches`]). The schema metadata (`jointplan.schema_version`,
//! `jointplan.record`, and any extra keys such as [`TASK_METADATA_KEY`]) is kept in both
//! formats: Arrow IPC stores the schema itself, and Parquet stores the Arrow schema in its
//! key-value metadata, where pyarrow finds it too. Reading checks the schema version and that
//! the file holds the record type asked for.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufReader, BufWriter};
use std::marker::PhantomData;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::RecordBatch;
use arrow::datatypes::{Metadata, Schema, SchemaRef};
use arrow::error::ArrowError;
use arrow::ipc::reader::FileReader;
use arrow::ipc::writer::FileWriter;
use jointplan_schemas::{ArrowRecord, RECORD_KEY};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::WriterProperties;

use crate::error::io_err;
use crate::{Error, Result};

/// Rows per record batch when writing, and per batch when reading Parquet.
pub const BATCH_ROWS: usize = 8192;
/// Rows per Parquet row group; bounds the writer's and reader's buffers.
pub const PARQUET_ROW_GROUP_ROWS: usize = 64 * 1024;
/// Schema metadata key holding a [`TaskMap`](jointplan_schemas::TaskMap)'s JSON in
/// observation files.
pub const TASK_METADATA_KEY: &str = "jointplan.task";

fn arrow_err(path: &Path) -> impl FnOnce(ArrowError) -> Error + '_ {
    move |source| Error::Arrow {
        path: path.to_path_buf(),
        source,
    }
}

fn parquet_err(path: &Path) -> impl FnOnce(parquet::errors::ParquetError) -> Error + '_ {
    move |source| Error::Parquet {
        path: path.to_path_buf(),
        source,
    }
}

fn schema_err(path: &Path) -> impl FnOnce(jointplan_schemas::Error) -> Error + '_ {
    move |source| Error::Schema {
        path: path.to_path_buf(),
        source,
    }
}

/// `T`'s schema with `extra` added to its metadata.
fn schema_with_metadata<T: ArrowRecord>(extra: &HashMap<String, String>) -> SchemaRef {
    let schema = T::schema();
    if extra.is_empty() {
        return schema;
    }
    let mut metadata = schema.metadata().clone();
    for (k, v) in extra {
        metadata.insert(k.clone(), v.clone());
    }
    Arc::new(Schema::new_with_metadata(schema.fields().clone(), metadata))
}

/// Converts rows to batches of at most [`BATCH_ROWS`], lazily, each with `schema`.
fn batches<'a, T: ArrowRecord>(
    path: &'a Path,
    rows: &'a [T],
    schema: &'a SchemaRef,
) -> impl Iterator<Item = Result<RecordBatch>> + 'a {
    rows.chunks(BATCH_ROWS).map(move |chunk| {
        T::to_record_batch(chunk)
            .map_err(schema_err(path))?
            .with_schema(schema.clone())
            .map_err(arrow_err(path))
    })
}

/// Writes rows to an Arrow IPC file.
pub fn write_ipc<T: ArrowRecord>(path: impl AsRef<Path>, rows: &[T]) -> Result<()> {
    write_ipc_with_metadata(path, rows, &HashMap::new())
}

/// Writes rows to an Arrow IPC file, adding `extra` to the schema metadata.
pub fn write_ipc_with_metadata<T: ArrowRecord>(
    path: impl AsRef<Path>,
    rows: &[T],
    extra: &HashMap<String, String>,
) -> Result<()> {
    let path = path.as_ref();
    let schema = schema_with_metadata::<T>(extra);
    let file = File::create(path).map_err(io_err(path))?;
    let mut writer = FileWriter::try_new(BufWriter::new(file), &schema).map_err(arrow_err(path))?;
    for batch in batches(path, rows, &schema) {
        writer.write(&batch?).map_err(arrow_err(path))?;
    }
    writer.finish().map_err(arrow_err(path))?;
    writer
        .into_inner()
        .map_err(arrow_err(path))?
        .into_inner()
        .map_err(|e| Error::Io {
            path: path.to_path_buf(),
            source: e.into_error(),
        })?;
    Ok(())
}

/// Writes rows to a Parquet file (zstd, row groups of [`PARQUET_ROW_GROUP_ROWS`]).
pub fn write_parquet<T: ArrowRecord>(path: impl AsRef<Path>, rows: &[T]) -> Result<()> {
    write_parquet_with_metadata(path, rows, &HashMap::new())
}

/// Writes rows to a Parquet file, adding `extra` to the schema metadata.
pub fn write_parquet_with_metadata<T: ArrowRecord>(
    path: impl AsRef<Path>,
    rows: &[T],
    extra: &HashMap<String, String>,
) -> Result<()> {
    let path = path.as_ref();
    let schema = schema_with_metadata::<T>(extra);
    let file = File::create(path).map_err(io_err(path))?;
    let props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::default()))
        .set_max_row_group_row_count(Some(PARQUET_ROW_GROUP_ROWS))
        .build();
    let mut writer = ArrowWriter::try_new(BufWriter::new(file), schema.clone(), Some(props))
        .map_err(parquet_err(path))?;
    for batch in batches(path, rows, &schema) {
        writer.write(&batch?).map_err(parquet_err(path))?;
    }
    writer.close().map_err(parquet_err(path))?;
    Ok(())
}

/// Reads every row of an Arrow IPC file.
pub fn read_ipc<T: ArrowRecord>(path: impl AsRef<Path>) -> Result<Vec<T>> {
    collect(ipc_batches(path)?)
}

/// Reads every row of a Parquet file.
pub fn read_parquet<T: ArrowRecord>(path: impl AsRef<Path>) -> Result<Vec<T>> {
    collect(parquet_batches(path)?)
}

fn collect<T: ArrowRecord>(batches: BatchReader<T>) -> Result<Vec<T>> {
    let mut out = Vec::new();
    for batch in batches {
        out.extend(batch?);
    }
    Ok(out)
}

type BatchIter = Box<dyn Iterator<Item = std::result::Result<RecordBatch, ArrowError>> + Send>;

/// Reads a file one batch at a time, converting each to rows of `T`.
///
/// As an iterator, each item is one batch's rows, and a row that does not convert fails
/// its batch (and ends the iteration) with an error naming the row. [`BatchReader::rows`]
/// reads row by row instead, and a row that does not convert is a [`BadRow`] of its own.
pub struct BatchReader<T> {
    path: PathBuf,
    schema: SchemaRef,
    inner: BatchIter,
    failed: bool,
    /// Rows in the batches read so far.
    rows_read: usize,
    rows: PhantomData<fn() -> T>,
}

impl<T: ArrowRecord> BatchReader<T> {
    fn new(path: &Path, schema: SchemaRef, inner: BatchIter) -> Result<Self> {
        if let Some(found) = schema.metadata().get(RECORD_KEY) {
            if found != T::NAME {
                return Err(Error::WrongRecord {
                    path: path.to_path_buf(),
                    expected: T::NAME,
                    found: found.clone(),
                });
            }
        }
        Ok(Self {
            path: path.to_path_buf(),
            schema,
            inner,
            failed: false,
            rows_read: 0,
            rows: PhantomData,
        })
    }

    /// The file's Arrow schema, with its metadata.
    pub fn schema(&self) -> &SchemaRef {
        &self.schema
    }

    /// The file's schema metadata.
    pub fn metadata(&self) -> &Metadata {
        self.schema.metadata()
    }

    /// The rows one at a time. A row that does not convert is a [`BadRow`], and the rows
    /// after it still come; an error about the file or a whole batch (a missing column, a
    /// column of another type, another schema version) ends the iteration.
    pub fn rows(self) -> Rows<T> {
        Rows {
            // A placeholder until the first batch: an empty batch of the file's schema
            // would make arrays of every column, and arrow panics on the column types
            // of a damaged schema (a map without its struct, say) when it does.
            batch: RecordBatch::new_empty(Arc::new(Schema::empty())),
            batches: self,
            first_row: 0,
            pending: Vec::new().into_iter().enumerate(),
        }
    }

    /// The next batch, with the file's metadata, and the index of its first row.
    fn next_batch(&mut self) -> Option<Result<(RecordBatch, usize)>> {
        if self.failed {
            return None;
        }
        let arrow_error = |reader: &mut Self, source| {
            reader.failed = true;
            Err(Error::Arrow {
                path: reader.path.clone(),
                source,
            })
        };
        let batch = match crate::guard::decode(|| self.inner.next()) {
            Ok(next) => match next? {
                Ok(b) => b,
                Err(source) => return Some(arrow_error(self, source)),
            },
            Err(message) => return Some(arrow_error(self, ArrowError::ParseError(message))),
        };
        // Batches read back may lack the file-level metadata, where the version lives.
        let batch = if batch.schema().metadata().is_empty() {
            match batch.with_schema(self.schema.clone()) {
                Ok(b) => b,
                Err(source) => return Some(arrow_error(self, source)),
            }
        } else {
            batch
        };
        let first_row = self.rows_read;
        self.rows_read += batch.num_rows();
        Some(Ok((batch, first_row)))
    }

    /// A conversion error as this crate's, with a row index counted in the file.
    fn schema_error(&mut self, source: jointplan_schemas::Error, first_row: usize) -> Error {
        self.failed = true;
        let source = match source {
            jointplan_schemas::Error::Row { row, error } => jointplan_schemas::Error::Row {
                row: first_row + row,
                error,
            },
            other => other,
        };
        Error::Schema {
            path: self.path.clone(),
            source,
        }
    }
}

impl<T: ArrowRecord> Iterator for BatchReader<T> {
    type Item = Result<Vec<T>>;

    fn next(&mut self) -> Option<Self::Item> {
        let (batch, first_row) = match self.next_batch()? {
            Ok(b) => b,
            Err(e) => return Some(Err(e)),
        };
        Some(T::from_record_batch(&batch).map_err(|e| self.schema_error(e, first_row)))
    }
}

/// A row of a file that does not convert to its record type.
#[derive(Debug)]
pub struct BadRow {
    /// The row's index in the file.
    pub row: usize,
    /// The row, as a batch of one row, for whatever of it can be read.
    pub batch: RecordBatch,
    /// Why it does not convert.
    pub error: jointplan_schemas::Error,
}

/// The rows of a file one at a time ([`BatchReader::rows`]): each the record, or the
/// [`BadRow`] that did not convert.
pub struct Rows<T> {
    batches: BatchReader<T>,
    /// The batch the pending rows come from.
    batch: RecordBatch,
    first_row: usize,
    pending: std::iter::Enumerate<std::vec::IntoIter<jointplan_schemas::Result<T>>>,
}

impl<T: ArrowRecord> Iterator for Rows<T> {
    type Item = Result<std::result::Result<T, BadRow>>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some((i, row)) = self.pending.next() {
                return Some(Ok(row.map_err(|error| BadRow {
                    row: self.first_row + i,
                    batch: self.batch.slice(i, 1),
                    error,
                })));
            }
            let (batch, first_row) = match self.batches.next_batch()? {
                Ok(b) => b,
                Err(e) => return Some(Err(e)),
            };
            match T::rows_from_record_batch(&batch) {
                Ok(rows) => {
                    self.pending = rows.into_iter().enumerate();
                    self.batch = batch;
                    self.first_row = first_row;
                }
                Err(e) => return Some(Err(self.batches.schema_error(e, first_row))),
            }
        }
    }
}

/// Opens an Arrow IPC file for reading batch by batch.
pub fn ipc_batches<T: ArrowRecord>(path: impl AsRef<Path>) -> Result<BatchReader<T>> {
    let path = path.as_ref();
    let mut file = File::open(path).map_err(io_err(path))?;
    check_ipc_blocks(&mut file).map_err(arrow_err(path))?;
    let reader = crate::guard::decode(|| FileReader::try_new(BufReader::new(file), None))
        .map_err(ArrowError::ParseError)
        .and_then(|r| r)
        .map_err(arrow_err(path))?;
    let schema = reader.schema();
    BatchReader::new(path, schema, Box::new(reader))
}

/// Opens a Parquet file for reading batch by batch ([`BATCH_ROWS`] rows each).
pub fn parquet_batches<T: ArrowRecord>(path: impl AsRef<Path>) -> Result<BatchReader<T>> {
    let path = path.as_ref();
    let file = File::open(path).map_err(io_err(path))?;
    let len = file.metadata().map_err(io_err(path))?.len();
    let general = parquet::errors::ParquetError::General;
    let builder = crate::guard::decode(|| ParquetRecordBatchReaderBuilder::try_new(file))
        .map_err(general)
        .and_then(|b| b)
        .map_err(parquet_err(path))?;
    let mut pages = File::open(path).map_err(io_err(path))?;
    crate::guard::decode(|| crate::parquet_pages::check_pages(&mut pages, len, builder.metadata()))
        .map_err(general)
        .and_then(|r| r)
        .map_err(parquet_err(path))?;
    let schema = builder.schema().clone();
    let reader = crate::guard::decode(|| builder.with_batch_size(BATCH_ROWS).build())
        .map_err(general)
        .and_then(|r| r)
        .map_err(parquet_err(path))?;
    BatchReader::new(path, schema, Box::new(reader))
}

/// Checks that every record batch and dictionary an IPC file's footer lists lies
/// within the file. Arrow's reader trusts the footer: it allocates what a block
/// declares before reading it (a few damaged bytes can ask for gigabytes), and panics on
/// a negative length or a message too short for its own prefix.
fn check_ipc_blocks(file: &mut File) -> std::result::Result<(), ArrowError> {
    use std::io::{Read, Seek, SeekFrom};
    let len = file.seek(SeekFrom::End(0))?;
    let mut tail = [0u8; 10];
    if len < tail.len() as u64 {
        return Err(ArrowError::ParseError(format!(
            "{len} bytes are too few for an Arrow IPC file"
        )));
    }
    file.seek(SeekFrom::End(-(tail.len() as i64)))?;
    file.read_exact(&mut tail)?;
    let footer_len = arrow::ipc::reader::read_footer_length(tail)? as u64;
    if footer_len > len - tail.len() as u64 {
        return Err(ArrowError::ParseError(format!(
            "the footer declares {footer_len} bytes, more than the file's {len}"
        )));
    }
    let footer_start = len - tail.len() as u64 - footer_len;
    file.seek(SeekFrom::Start(footer_start))?;
    let mut footer = vec![0u8; footer_len as usize];
    file.read_exact(&mut footer)?;
    let footer = arrow::ipc::root_as_footer(&footer)
        .map_err(|e| ArrowError::ParseError(format!("the footer does not decode: {e}")))?;
    let blocks = [
        ("record batch", footer.recordBatches()),
        ("dictionary", footer.dictionaries()),
    ];
    for (what, list) in blocks {
        for (i, block) in list.iter().flat_map(|l| l.iter()).enumerate() {
            let (offset, meta, body) = (block.offset(), block.metaDataLength(), block.bodyLength());
            let end = u64::try_from(offset).ok().and_then(|o| {
                let meta = u64::try_from(meta).ok()?;
                o.checked_add(meta)?.checked_add(u64::try_from(body).ok()?)
            });
            // A message starts with a continuation marker and its length: 8 bytes.
            if meta < 8 || end.is_none_or(|end| end > footer_start) {
                return Err(ArrowError::IpcError(format!(
                    "{what} {i} at offset {offset} declares {meta} + {body} bytes, \
                     beyond the data of the file ({footer_start} bytes)"
                )));
            }
        }
    }
    file.seek(SeekFrom::Start(0))?;
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests may unwrap")]
mod tests {
    use super::*;
    use crate::test_support::{
        assignment, coherence, event, observation_in, percept, plan_step, pose_record,
    };
    use jointplan_schemas::decode::{observation_from_json, observation_to_json};
    use jointplan_schemas::{Observation, PoseRecord, SCHEMA_VERSION, SCHEMA_VERSION_KEY};
    use proptest::collection::vec;
    use proptest::prelude::*;
    use std::fmt::Debug;

    fn through_files<T: ArrowRecord + PartialEq + Debug>(rows: &[T]) {
        let dir = tempfile::tempdir().unwrap();
        let ipc = dir.path().join("rows.arrow");
        write_ipc(&ipc, rows).unwrap();
        assert_eq!(read_ipc::<T>(&ipc).unwrap(), rows);
        let pq = dir.path().join("rows.parquet");
        write_parquet(&pq, rows).unwrap();
        assert_eq!(read_parquet::<T>(&pq).unwrap(), rows);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        #[test]
        fn observations_round_trip_json_batch_ipc_parquet(
            rows in vec(observation_in(any::<i64>()), 0..12)
        ) {
            for obs in &rows {
                prop_assert_eq!(&observation_from_json(&observation_to_json(obs)).unwrap(), obs);
            }
            let batch = Observation::to_record_batch(&rows).unwrap();
            prop_assert_eq!(&Observation::from_record_batch(&batch).unwrap(), &rows);
            through_files(&rows);
        }

        #[test]
        fn derived_records_round_trip_parquet(
            poses in vec(pose_record(), 0..8),
            percepts in vec(percept(), 0..8),
            events in vec(event(), 0..8),
            coherences in vec(coherence(), 0..8),
            assignments in vec(assignment(), 0..8),
            steps in vec(plan_step(), 0..8),
        ) {
            through_files(&poses);
            through_files(&percepts);
            through_files(&events);
            through_files(&coherences);
            through_files(&assignments);
            through_files(&steps);
        }
    }

    #[test]
    fn big_exports_are_batched_and_keep_metadata() {
        let rows: Vec<PoseRecord> = (0..(2 * BATCH_ROWS + 17))
            .map(|i| PoseRecord {
                robot: format!("r{}", i % 3),
                t_ns: i as i64,
                x: i as f64,
                y: 0.0,
                theta: 0.0,
                v: 0.0,
                omega: 0.0,
            })
            .collect();
        let dir = tempfile::tempdir().unwrap();
        let extra = HashMap::from([("k".to_string(), "v".to_string())]);
        for (name, parquet) in [("p.arrow", false), ("p.parquet", true)] {
            let path = dir.path().join(name);
            let batches = if parquet {
                write_parquet_with_metadata(&path, &rows, &extra).unwrap();
                parquet_batches::<PoseRecord>(&path).unwrap()
            } else {
                write_ipc_with_metadata(&path, &rows, &extra).unwrap();
                ipc_batches::<PoseRecord>(&path).unwrap()
            };
            assert_eq!(
                batches
                    .metadata()
                    .get(SCHEMA_VERSION_KEY)
                    .map(String::as_str),
                Some(SCHEMA_VERSION)
            );
            assert_eq!(batches.metadata().get("k").map(String::as_str), Some("v"));
            let sizes: Vec<usize> = batches.map(|b| b.unwrap().len()).collect();
            assert_eq!(sizes, vec![BATCH_ROWS, BATCH_ROWS, 17], "{name}");
        }
    }

    #[test]
    fn reading_another_record_type_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("poses.parquet");
        write_parquet::<PoseRecord>(&path, &[]).unwrap();
        let err = read_parquet::<Observation>(&path).unwrap_err();
        assert!(matches!(err, Error::WrongRecord { .. }), "{err}");
        let garbage = dir.path().join("garbage.arrow");
        std::fs::write(&garbage, b"not an arrow file").unwrap();
        let err = read_ipc::<Observation>(&garbage).unwrap_err();
        assert!(err.to_string().contains("garbage.arrow"), "{err}");
    }
}
