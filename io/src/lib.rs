//! Readers and writers of jointplan records: MCAP, Arrow IPC and Parquet files.
//!
//! Observations are stored as MCAP (one JSON channel per robot, log time = `t_ns`, the task
//! map as metadata; see [`mcap`]), or as Arrow IPC and Parquet tables of the
//! [`ArrowRecord`](jointplan_schemas::ArrowRecord) schemas (see [`arrow`]), which also hold
//! every derived record type. [`open_observations`] and [`write_observations`] pick the
//! format from the file extension. Reading never holds a whole file: MCAP files are read
//! chunk by chunk in log-time order, tables batch by batch. Records that fail the checks
//! come out as [`Item::Rejected`] with a reason, never silently dropped; a truncated or
//! damaged file ends the stream with an error that names the file and byte offset, after
//! everything readable before the damage. [`inspect()`] describes any MCAP file, ROS 2 bags
//! included. ROS 2 bags (`ros2` profile, CDR `geometry_msgs/msg/Twist`,
//! `nav_msgs/msg/Odometry`, `geometry_msgs/msg/PoseStamped`) are read as observations too,
//! the robot of each topic named by [`ros2::TopicPatterns`] (see [`ros2`] and
//! [`open_observations_with`]).
//!
//! ```no_run
//! use jointplan_io::{open_observations, write_observations, Item, ReadOptions};
//! use jointplan_schemas::Observation;
//!
//! let observations = vec![Observation::new("r1", 0), Observation::new("r2", 500_000_000)];
//! write_observations("trial.mcap", &observations, None)?;
//!
//! let mut source = open_observations("trial.mcap", &ReadOptions::all())?;
//! for item in &mut source {
//!     match item? {
//!         Item::Observation(obs) => println!("{} at {} ns", obs.robot, obs.t_ns),
//!         Item::Rejected { reason, topic, .. } => eprintln!("rejected on {topic}: {reason}"),
//!     }
//! }
//! println!("{}", jointplan_io::inspect("trial.mcap")?);
//! # Ok::<(), jointplan_io::Error>(())
//! ```
#![warn(missing_docs)]

pub mod arrow;
#[cfg(test)]
mod arrow_speed;
pub mod error;
#[cfg(test)]
mod fixture_tests;
mod guard;
pub mod inspect;
pub mod mcap;
mod parquet_pages;
pub mod ros2;
#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests may unwrap")]
mod test_support;

use std::collections::HashMap;
use std::path::Path;

use jointplan_schemas::{Observation, TaskMap};

pub use crate::error::{Error, Result};
pub use crate::inspect::{inspect, ChannelSummary, InspectReport};
pub use crate::mcap::{
    Item, McapObservationReader, McapObservationWriter, ReadOptions, SkippedChannel,
};

/// A file format, chosen by extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Format {
    /// `.mcap`.
    Mcap,
    /// Arrow IPC file: `.arrow`, `.ipc` or `.feather`.
    ArrowIpc,
    /// `.parquet`.
    Parquet,
}

impl Format {
    /// The format of a path, by its extension (case-insensitive).
    pub fn from_path(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        match ext.as_deref() {
            Some("mcap") => Ok(Format::Mcap),
            Some("arrow" | "ipc" | "feather") => Ok(Format::ArrowIpc),
            Some("parquet") => Ok(Format::Parquet),
            _ => Err(Error::UnknownFormat {
                path: path.to_path_buf(),
            }),
        }
    }
}

/// Observations read from a file of any format: an iterator of `Result<Item>`.
///
/// MCAP files come out in log-time order; Arrow IPC and Parquet rows in file order (files
/// written by [`write_observations`] keep the caller's order). Every Arrow or Parquet row is
/// checked like a decoded message (`jointplan_schemas::decode::check`); failures become
/// [`Item::Rejected`], and so does a row that does not convert to an observation (a null
/// where a value is required, an unknown object kind), while the rows around it are read.
/// A file whose columns do not fit (a missing column, a column of another type, another
/// schema version) is an error. After an error the iterator ends.
pub struct ObservationSource {
    format: Format,
    task: Option<TaskMap>,
    inner: SourceInner,
}

enum SourceInner {
    Mcap(Box<McapObservationReader>),
    Rows(Box<dyn Iterator<Item = Result<Item>> + Send>),
}

impl ObservationSource {
    /// The file's format.
    pub fn format(&self) -> Format {
        self.format
    }

    /// The task map stored in the file, if any.
    pub fn task(&self) -> Option<&TaskMap> {
        self.task.as_ref()
    }

    /// MCAP channels that carry no observations, with the messages skipped on them so far
    /// (final once the iterator is exhausted). Empty for other formats.
    pub fn skipped_channels(&self) -> Vec<SkippedChannel> {
        match &self.inner {
            SourceInner::Mcap(r) => r.skipped_channels(),
            SourceInner::Rows(_) => Vec::new(),
        }
    }

    /// The items as a boxed iterator, dropping the accessors.
    pub fn into_boxed(self) -> Box<dyn Iterator<Item = Result<Item>> + Send> {
        match self.inner {
            SourceInner::Mcap(r) => r,
            SourceInner::Rows(rows) => rows,
        }
    }
}

impl Iterator for ObservationSource {
    type Item = Result<Item>;

    fn next(&mut self) -> Option<Self::Item> {
        match &mut self.inner {
            SourceInner::Mcap(r) => r.next(),
            SourceInner::Rows(rows) => rows.next(),
        }
    }
}

/// Opens a file of observations, choosing the reader by extension (see [`Format`]).
pub fn open_observations(
    path: impl AsRef<Path>,
    options: &ReadOptions,
) -> Result<ObservationSource> {
    open_observations_with(path, options, &ros2::TopicPatterns::default())
}

/// Like [`open_observations`], with the patterns that name the robot of each ROS 2 topic
/// of an MCAP file (ignored by the other formats).
pub fn open_observations_with(
    path: impl AsRef<Path>,
    options: &ReadOptions,
    patterns: &ros2::TopicPatterns,
) -> Result<ObservationSource> {
    let path = path.as_ref();
    let format = Format::from_path(path)?;
    match format {
        Format::Mcap => {
            let reader = McapObservationReader::open_with(path, options, patterns)?;
            Ok(ObservationSource {
                format,
                task: reader.task(),
                inner: SourceInner::Mcap(Box::new(reader)),
            })
        }
        Format::ArrowIpc | Format::Parquet => {
            options.bounds()?;
            let batches = if format == Format::ArrowIpc {
                arrow::ipc_batches::<Observation>(path)?
            } else {
                arrow::parquet_batches::<Observation>(path)?
            };
            let task = match batches.metadata().get(arrow::TASK_METADATA_KEY) {
                None => None,
                Some(json) => Some(serde_json::from_str(json).map_err(|source| Error::Task {
                    path: path.to_path_buf(),
                    name: arrow::TASK_METADATA_KEY.to_string(),
                    source,
                })?),
            };
            let options = *options;
            let rows = batches.rows().filter_map(move |row| match row {
                Ok(Ok(obs)) if !options.contains_ns(obs.t_ns) => None,
                Ok(Ok(obs)) => Some(Ok(check_row(obs))),
                Ok(Err(bad)) => rejected_row(&bad, &options).map(Ok),
                Err(e) => Some(Err(e)),
            });
            Ok(ObservationSource {
                format,
                task,
                inner: SourceInner::Rows(Box::new(rows)),
            })
        }
    }
}

/// A row that does not convert, as a rejection: on its robot's topic and at its time when
/// its `robot` and `t_ns` can be read (the topic is empty otherwise, the time 0), or
/// nothing when its time is outside the window read.
fn rejected_row(bad: &arrow::BadRow, options: &ReadOptions) -> Option<Item> {
    use ::arrow::array::{Array, Int64Array, StringArray};
    let value = |name: &str| bad.batch.column_by_name(name).filter(|c| c.is_valid(0));
    let robot = value("robot").and_then(|c| {
        let c = c.as_any().downcast_ref::<StringArray>()?;
        Some(c.value(0).to_string())
    });
    let t_ns = value("t_ns").and_then(|c| Some(c.as_any().downcast_ref::<Int64Array>()?.value(0)));
    if t_ns.is_some_and(|t| !options.contains_ns(t)) {
        return None;
    }
    Some(Item::Rejected {
        reason: bad.error.reject_reason(),
        topic: robot
            .map(|r| crate::mcap::observation_topic(&r))
            .unwrap_or_default(),
        log_time_ns: t_ns.map_or(0, |t| u64::try_from(t).unwrap_or(0)),
    })
}

fn check_row(obs: Observation) -> Item {
    match jointplan_schemas::decode::check(&obs) {
        Ok(()) => Item::Observation(obs),
        Err(reason) => Item::Rejected {
            reason,
            topic: crate::mcap::observation_topic(&obs.robot),
            log_time_ns: u64::try_from(obs.t_ns).unwrap_or(0),
        },
    }
}

/// Writes observations to a file, choosing the writer by extension (see [`Format`]). The
/// task map, if given, goes to the MCAP metadata record `jointplan.task`, or to the schema
/// metadata key [`arrow::TASK_METADATA_KEY`] of Arrow IPC and Parquet files.
pub fn write_observations(
    path: impl AsRef<Path>,
    observations: &[Observation],
    task: Option<&TaskMap>,
) -> Result<()> {
    let path = path.as_ref();
    match Format::from_path(path)? {
        Format::Mcap => {
            let mut writer = McapObservationWriter::create(path, task)?;
            for obs in observations {
                writer.write(obs)?;
            }
            writer.finish()
        }
        format => {
            let mut extra = HashMap::new();
            if let Some(task) = task {
                let json = serde_json::to_string(task).map_err(|source| Error::Task {
                    path: path.to_path_buf(),
                    name: arrow::TASK_METADATA_KEY.to_string(),
                    source,
                })?;
                extra.insert(arrow::TASK_METADATA_KEY.to_string(), json);
            }
            if format == Format::ArrowIpc {
                arrow::write_ipc_with_metadata(path, observations, &extra)
            } else {
                arrow::write_parquet_with_metadata(path, observations, &extra)
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests may unwrap")]
mod tests {
    use super::*;
    use crate::test_support::{demo, task};
    use ::arrow::array::{Int64Array, RecordBatch, StringArray};
    use jointplan_schemas::{ArrowRecord, Pose2, RejectReason};
    use std::sync::Arc;

    fn drain(mut source: ObservationSource) -> (Vec<Item>, Option<TaskMap>) {
        let items = source.by_ref().collect::<Result<Vec<_>>>().unwrap();
        (items, source.task().cloned())
    }

    #[test]
    fn every_format_round_trips_by_extension() {
        let dir = tempfile::tempdir().unwrap();
        let rows = demo(2, 30);
        let window = ReadOptions::between(rows[10].t_ns, rows[20].t_ns);
        for name in [
            "t.mcap",
            "t.arrow",
            "t.ipc",
            "t.feather",
            "t.parquet",
            "T.MCAP",
        ] {
            let path = dir.path().join(name);
            write_observations(&path, &rows, Some(&task())).unwrap();
            let (items, got_task) = drain(open_observations(&path, &ReadOptions::all()).unwrap());
            let expect: Vec<Item> = rows.iter().cloned().map(Item::Observation).collect();
            assert_eq!(items, expect, "{name}");
            assert_eq!(got_task, Some(task()), "{name}");
            let (items, _) = drain(open_observations(&path, &window).unwrap());
            assert_eq!(items, expect[10..20], "{name}");
        }
        let err = write_observations(dir.path().join("t.csv"), &rows, None).unwrap_err();
        assert!(matches!(err, Error::UnknownFormat { .. }), "{err}");
    }

    #[test]
    fn bad_rows_in_tables_become_rejections() {
        let dir = tempfile::tempdir().unwrap();
        let mut bad = Observation::new("r1", 5);
        bad.pose = Some(Pose2::new(f64::NAN, 0.0, 0.0));
        let rows = vec![Observation::new("r1", 1), bad, Observation::new("r2", 9)];
        for name in ["bad.arrow", "bad.parquet"] {
            let path = dir.path().join(name);
            write_observations(&path, &rows, None).unwrap();
            let source = open_observations(&path, &ReadOptions::all()).unwrap();
            assert!(source.skipped_channels().is_empty());
            let (items, task) = drain(source);
            assert_eq!(task, None);
            assert_eq!(items.len(), 3);
            assert_eq!(
                items[1],
                Item::Rejected {
                    reason: RejectReason::NonFinite {
                        field: "pose".into()
                    },
                    topic: "/robots/r1/observation".into(),
                    log_time_ns: 5,
                }
            );
        }
        // MCAP refuses to write it at all.
        let err = write_observations(dir.path().join("bad.mcap"), &rows, None).unwrap_err();
        assert!(matches!(err, Error::InvalidObservation { .. }), "{err}");
    }

    /// `batch` with the value of `column` (`robot` or `t_ns`) at `row` null, the column's
    /// field nullable as another writer may declare it.
    fn with_null(batch: &RecordBatch, column: &str, row: usize) -> RecordBatch {
        use ::arrow::array::{ArrayRef, AsArray};
        use ::arrow::datatypes::{Field, Int64Type, Schema};
        let schema = batch.schema();
        let (i, field) = schema.column_with_name(column).unwrap();
        let field = field.clone().with_nullable(true);
        let keep = |k: usize| k != row;
        let nulled: ArrayRef = match column {
            "robot" => Arc::new(
                batch
                    .column(i)
                    .as_string::<i32>()
                    .iter()
                    .enumerate()
                    .map(|(k, v)| v.filter(|_| keep(k)))
                    .collect::<StringArray>(),
            ),
            _ => Arc::new(
                batch
                    .column(i)
                    .as_primitive::<Int64Type>()
                    .iter()
                    .enumerate()
                    .map(|(k, v)| v.filter(|_| keep(k)))
                    .collect::<Int64Array>(),
            ),
        };
        let mut fields: Vec<Field> = schema.fields().iter().map(|f| f.as_ref().clone()).collect();
        fields[i] = field;
        let mut columns = batch.columns().to_vec();
        columns[i] = nulled;
        let schema = Schema::new_with_metadata(fields, schema.metadata().clone());
        RecordBatch::try_new(Arc::new(schema), columns).unwrap()
    }

    /// Writes batches as one Arrow IPC or Parquet file, by extension.
    fn write_batches(path: &Path, batches: &[RecordBatch]) {
        let schema = batches[0].schema();
        let file = std::fs::File::create(path).unwrap();
        if path.extension().is_some_and(|e| e == "parquet") {
            let mut w = parquet::arrow::ArrowWriter::try_new(file, schema, None).unwrap();
            for b in batches {
                w.write(b).unwrap();
            }
            w.close().unwrap();
        } else {
            let mut w = ::arrow::ipc::writer::FileWriter::try_new(file, &schema).unwrap();
            for b in batches {
                w.write(b).unwrap();
            }
            w.finish().unwrap();
        }
    }

    #[test]
    fn a_row_that_does_not_convert_is_one_counted_rejection() {
        use jointplan_schemas::RejectCounts;
        let dir = tempfile::tempdir().unwrap();
        let rows = demo(2, 5);
        let batch = Observation::to_record_batch(&rows).unwrap();
        let null = RejectReason::Malformed {
            what: "column `t_ns` is null".into(),
        };
        // No time stamp in row 3: the robot's topic, time 0. No robot in row 6: no topic.
        let cases = [
            ("t_ns", 3, "/robots/r2/observation", 0),
            ("robot", 6, "", u64::try_from(rows[6].t_ns).unwrap()),
        ];
        for (column, bad, topic, log_time_ns) in cases {
            let reason = if column == "t_ns" {
                null.clone()
            } else {
                RejectReason::Malformed {
                    what: "column `robot` is null".into(),
                }
            };
            for ext in ["arrow", "parquet"] {
                let path = dir.path().join(format!("bad-{column}.{ext}"));
                write_batches(&path, &[with_null(&batch, column, bad)]);
                let (items, _) = drain(open_observations(&path, &ReadOptions::all()).unwrap());
                let mut counts = RejectCounts::default();
                for item in &items {
                    match item {
                        Item::Observation(_) => counts.accept(),
                        Item::Rejected { reason, .. } => counts.reject(reason),
                    }
                }
                assert_eq!(counts.read(), rows.len() as u64, "{ext}");
                assert_eq!(counts.rejected(), 1, "{ext}");
                let mut expect: Vec<Item> = rows.iter().cloned().map(Item::Observation).collect();
                expect[bad] = Item::Rejected {
                    reason: reason.clone(),
                    topic: topic.into(),
                    log_time_ns,
                };
                assert_eq!(items, expect, "{column} {ext}");
                // Reading whole batches, the bad row fails the file and is named.
                let err = if ext == "arrow" {
                    arrow::read_ipc::<Observation>(&path).unwrap_err()
                } else {
                    arrow::read_parquet::<Observation>(&path).unwrap_err()
                };
                let text = err.to_string();
                assert!(
                    text.contains(&format!("bad-{column}.{ext}: row {bad}: ")),
                    "{text}"
                );
            }
        }
    }

    #[test]
    fn rows_are_counted_in_the_file_across_batches() {
        let rows: Vec<Observation> = (0..arrow::BATCH_ROWS + 10)
            .map(|i| Observation::new("r1", i as i64))
            .collect();
        let bad = arrow::BATCH_ROWS + 4;
        let first = Observation::to_record_batch(&rows[..arrow::BATCH_ROWS]).unwrap();
        let second = Observation::to_record_batch(&rows[arrow::BATCH_ROWS..]).unwrap();
        let second = with_null(&second, "t_ns", bad - arrow::BATCH_ROWS);
        // No null in the first batch, only the same (nullable) field as the second's.
        let first = with_null(&first, "t_ns", usize::MAX);
        let dir = tempfile::tempdir().unwrap();
        for name in ["two.arrow", "two.parquet"] {
            let path = dir.path().join(name);
            write_batches(&path, &[first.clone(), second.clone()]);
            let reader = if name.ends_with("arrow") {
                arrow::ipc_batches::<Observation>(&path).unwrap()
            } else {
                arrow::parquet_batches::<Observation>(&path).unwrap()
            };
            let read: Vec<_> = reader.rows().map(|r| r.unwrap()).collect();
            assert_eq!(read.len(), rows.len(), "{name}");
            let bad_rows: Vec<usize> = read
                .iter()
                .filter_map(|r| r.as_ref().err().map(|b| b.row))
                .collect();
            assert_eq!(bad_rows, [bad], "{name}");
            let err = if name.ends_with("arrow") {
                arrow::read_ipc::<Observation>(&path).unwrap_err()
            } else {
                arrow::read_parquet::<Observation>(&path).unwrap_err()
            };
            assert!(err.to_string().contains(&format!("row {bad}: ")), "{err}");
        }
    }

    #[test]
    fn columns_that_do_not_fit_are_errors_that_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let mut batch = Observation::to_record_batch(&demo(1, 3)).unwrap();
        batch.remove_column(1);
        for name in ["no-time.arrow", "no-time.parquet"] {
            let path = dir.path().join(name);
            write_batches(&path, &[batch.clone()]);
            let mut source = open_observations(&path, &ReadOptions::all()).unwrap();
            let err = source.next().unwrap().unwrap_err();
            assert!(matches!(err, Error::Schema { .. }), "{err}");
            assert_eq!(err.path(), Some(path.as_path()));
            assert!(
                err.to_string().contains("column `t_ns` is missing"),
                "{err}"
            );
            assert!(source.next().is_none());
        }
    }

    #[test]
    fn writer_refuses_what_readers_would_reject() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = McapObservationWriter::create(dir.path().join("w.mcap"), None).unwrap();
        let err = w.write(&Observation::new("r1", -1)).unwrap_err();
        assert!(matches!(err, Error::NegativeTime { t_ns: -1, .. }), "{err}");
        for robot in ["", "a/b"] {
            let err = w.write(&Observation::new(robot, 1)).unwrap_err();
            assert!(matches!(err, Error::InvalidRobotId { .. }), "{err}");
        }
        w.write(&Observation::new("r1", 1)).unwrap();
        assert_eq!(w.messages(), 1);
        w.finish().unwrap();
    }

    #[test]
    fn sources_are_send() {
        fn send<T: Send>() {}
        send::<ObservationSource>();
    }
}
