//! Arrow schemas for every record type, and conversion to and from `RecordBatch`.
//!
//! Each table is described once, by a row type whose serde form is its layout: the record
//! itself where its serde form is one flat row (poses, percepts, events, coherences,
//! assignments), a row struct mirroring the file otherwise (observations, whose serde form
//! is the JSON message; plan steps, whose confidence and joint evidence are columns of
//! their own). [`serde_arrow`] traces the schema from the row type and converts rows to
//! and from batches, except an observation's laser and sonar scans, which are copied in
//! bulk (see `F32List`). The files keep these conventions, whatever the tracer's defaults:
//!
//! - strings are `Utf8` and sequences `List` (32-bit offsets), with items named `item`;
//! - enums without data (object kinds, hypotheses, actions) are `Utf8` of their names;
//! - a column is nullable exactly when its row field is an `Option`;
//! - time stamps are `Int64` nanoseconds since the Unix epoch.
//!
//! Every schema carries [`SCHEMA_VERSION_KEY`] = [`SCHEMA_VERSION`] and [`RECORD_KEY`] =
//! the record name in its metadata.
//!
//! Reading checks the schema version, then that every column is there with its type
//! (nested field names and nullability aside, so that files of other writers read); these
//! are errors about the whole batch. A row whose values do not convert (a null where a
//! value is required, an unknown object kind) is [`Error::Row`]: with
//! [`ArrowRecord::rows_from_record_batch`] it fails alone and the rest of its batch reads.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex, PoisonError};

use arrow::array::{Array, ArrayRef, Float32Array, ListArray, RecordBatch};
use arrow::buffer::{NullBuffer, OffsetBuffer};
use arrow::datatypes::{DataType, Field, FieldRef, Schema, SchemaRef};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use serde_arrow::schema::{SchemaLike, TracingOptions};

use crate::records::{
    Assignment, Coherence, Command, Confidence, Detection, Event, Hypothesis, JointEvidence,
    Joystick, Measurement, Observation, Percept, PlanStep, Pose2, PoseRecord,
};
use crate::{Error, Result};

/// Metadata key holding the schema version.
pub const SCHEMA_VERSION_KEY: &str = "jointplan.schema_version";
/// Current schema version.
pub const SCHEMA_VERSION: &str = "1";
/// Metadata key holding the record type name.
pub const RECORD_KEY: &str = "jointplan.record";

/// A record type with an Arrow schema.
pub trait ArrowRecord: Sized {
    /// Name stored under [`RECORD_KEY`].
    const NAME: &'static str;
    /// The Arrow schema, with version metadata.
    fn schema() -> SchemaRef;
    /// Rows to a batch.
    fn to_record_batch(rows: &[Self]) -> Result<RecordBatch>;
    /// A batch to rows. Checks the schema version. A row that does not convert fails the
    /// batch with [`Error::Row`], naming the first such row.
    fn from_record_batch(batch: &RecordBatch) -> Result<Vec<Self>>;

    /// A batch to rows, each on its own: an error about the whole batch (schema version,
    /// a missing column, a column of another type) is the outer error; a row that does not
    /// convert is the error in its place (without the [`Error::Row`] around it), and the
    /// other rows convert as usual.
    fn rows_from_record_batch(batch: &RecordBatch) -> Result<Vec<Result<Self>>> {
        match Self::from_record_batch(batch) {
            Ok(rows) => Ok(rows.into_iter().map(Ok).collect()),
            Err(Error::Row { .. }) => Ok((0..batch.num_rows())
                .map(|i| match Self::from_record_batch(&batch.slice(i, 1)) {
                    Ok(rows) => {
                        let mut rows = rows.into_iter();
                        match (rows.next(), rows.next()) {
                            (Some(row), None) => Ok(row),
                            _ => Err(Error::Invalid {
                                what: "a batch of one row converted to another number of rows",
                            }),
                        }
                    }
                    Err(Error::Row { error, .. }) => Err(*error),
                    Err(e) => Err(e),
                })
                .collect()),
            Err(e) => Err(e),
        }
    }
}

/// How a record type is laid out as a table: one row of `Row` per record.
trait Table: ArrowRecord + 'static {
    /// One row; when writing, it borrows from the record.
    type Row<'a>: Serialize + DeserializeOwned;
    /// Columns that files of an earlier layout lack, all of them; such a file reads
    /// with the row type's default for them.
    const ADDED_COLUMNS: &'static [&'static str] = &[];
    /// Columns of `f32` lists converted in bulk (see [`F32List`]).
    const F32_LISTS: &'static [F32List<Self>] = &[];
    /// The record as a row.
    fn to_row(&self) -> Self::Row<'_>;
    /// A row read back as the record.
    fn from_row(row: Self::Row<'static>) -> Result<Self>;
    /// Checks what the row type cannot express, before rows are written.
    fn check(_rows: &[Self]) -> Result<()> {
        Ok(())
    }
}

/// A column of `f32` lists that is converted in bulk, not value by value through serde.
///
/// The scans of an observation (181 laser ranges, 16 sonar ranges) are most of its values,
/// and a serde call per value would make them most of its conversion time. The row type still
/// holds the column, so that the schema is traced from it, but serde_arrow is given the
/// other columns only (it skips row fields it has no column for, and reads an `Option`
/// without a column as `None`); these functions convert this one.
struct F32List<T> {
    /// The column.
    column: &'static str,
    /// The record's list.
    get: fn(&T) -> Option<&[f32]>,
    /// Puts a list read back into the record.
    set: fn(&mut T, Option<Vec<f32>>),
}

impl<T: Table> F32List<T> {
    /// The column of `rows`, of the list type of `field`.
    fn write(&self, field: &Field, rows: &[T]) -> Result<ArrayRef> {
        let DataType::List(item) = field.data_type() else {
            return Err(Error::Invalid {
                what: "a column of f32 lists is not a list",
            });
        };
        let mut lengths = Vec::with_capacity(rows.len());
        let mut valid = Vec::with_capacity(rows.len());
        let mut values = Vec::new();
        for list in rows.iter().map(self.get) {
            lengths.push(list.map_or(0, <[f32]>::len));
            valid.push(list.is_some());
            values.extend_from_slice(list.unwrap_or_default());
        }
        let list = ListArray::try_new(
            item.clone(),
            OffsetBuffer::from_lengths(lengths),
            Arc::new(Float32Array::from(values)),
            Some(NullBuffer::from(valid)),
        )?;
        Ok(Arc::new(list))
    }

    /// The column's lists, one per row of `batch`, checked like serde_arrow would: a
    /// list may be null, an item may not.
    fn read(&self, batch: &RecordBatch) -> Result<Vec<Option<Vec<f32>>>> {
        let Some(column) = batch.column_by_name(self.column) else {
            return Ok(vec![None; batch.num_rows()]);
        };
        let wrong_type = || Error::WrongType {
            column: self.column.to_string(),
            expected: "List(Float32)".to_string(),
            found: column.data_type().to_string(),
        };
        let list = column
            .as_any()
            .downcast_ref::<ListArray>()
            .ok_or_else(wrong_type)?;
        let items = list
            .values()
            .as_any()
            .downcast_ref::<Float32Array>()
            .ok_or_else(wrong_type)?;
        let offset = |o: i32| usize::try_from(o).unwrap_or(usize::MAX);
        list.value_offsets()
            .windows(2)
            .enumerate()
            .map(|(row, w)| {
                if list.is_null(row) {
                    return Ok(None);
                }
                let range = offset(w[0])..offset(w[1]);
                let values = items.values().get(range.clone()).ok_or(Error::Invalid {
                    what: "a list's offsets point outside its items",
                })?;
                if items
                    .nulls()
                    .is_some_and(|n| range.into_iter().any(|i| n.is_null(i)))
                {
                    return Err(Error::NullValue {
                        column: format!("{}.item", self.column),
                    });
                }
                Ok(Some(values.to_vec()))
            })
            .collect()
    }
}

/// Whether serde_arrow converts a column of `T`'s table (or [`F32List`] does).
fn by_serde<T: Table>(column: &str) -> bool {
    T::F32_LISTS.iter().all(|l| l.column != column)
}

/// Tracing options that give the file conventions, as far as options can; [`in_file_form`]
/// does the rest.
fn tracing_options() -> TracingOptions {
    TracingOptions::default()
        .strings_as_large_utf8(false)
        .sequence_as_large_list(false)
        .enums_without_data_as_strings(true)
}

/// A traced field in the file conventions: list items named `item` (the tracer names them
/// `element`), enums without data as plain `Utf8` (the tracer makes them dictionaries).
fn in_file_form(field: &Field) -> Field {
    let data_type = match field.data_type() {
        DataType::List(item) => DataType::List(Arc::new(in_file_form(item).with_name("item"))),
        DataType::Struct(children) => {
            DataType::Struct(children.iter().map(|c| in_file_form(c)).collect())
        }
        DataType::Dictionary(_, value) if **value == DataType::Utf8 => DataType::Utf8,
        other => other.clone(),
    };
    field.clone().with_data_type(data_type)
}

/// The schema of `T`'s table, traced from its row type once and kept.
///
/// Tracing depends on the row type alone, never on data; the layout test traces every
/// table, so a row type that does not trace cannot pass the tests.
fn schema_of<T: Table>() -> SchemaRef {
    static SCHEMAS: Mutex<BTreeMap<&'static str, SchemaRef>> = Mutex::new(BTreeMap::new());
    let mut schemas = SCHEMAS.lock().unwrap_or_else(PoisonError::into_inner);
    schemas
        .entry(T::NAME)
        .or_insert_with(|| {
            let fields = Vec::<FieldRef>::from_type::<T::Row<'static>>(tracing_options())
                .unwrap_or_else(|e| panic!("the row type of table `{}` traces: {e}", T::NAME));
            let metadata = HashMap::from([
                (SCHEMA_VERSION_KEY.to_string(), SCHEMA_VERSION.to_string()),
                (RECORD_KEY.to_string(), T::NAME.to_string()),
            ]);
            let fields: Vec<Field> = fields.iter().map(|f| in_file_form(f)).collect();
            Arc::new(Schema::new_with_metadata(fields, metadata))
        })
        .clone()
}

/// Serializes a slice of records as the sequence of their rows.
struct AsRows<'a, T>(&'a [T]);

impl<T: Table> Serialize for AsRows<'_, T> {
    fn serialize<S: Serializer>(&self, serializer: S) -> std::result::Result<S::Ok, S::Error> {
        serializer.collect_seq(self.0.iter().map(T::to_row))
    }
}

fn write<T: Table>(rows: &[T]) -> Result<RecordBatch> {
    T::check(rows)?;
    let schema = T::schema();
    let fields: Vec<FieldRef> = schema
        .fields()
        .iter()
        .filter(|f| by_serde::<T>(f.name()))
        .cloned()
        .collect();
    let mut arrays = serde_arrow::to_arrow(&fields, AsRows(rows))
        .map_err(Error::convert)?
        .into_iter();
    let mut columns = Vec::with_capacity(schema.fields().len());
    for field in schema.fields() {
        let column = match T::F32_LISTS.iter().find(|l| l.column == field.name()) {
            Some(list) => list.write(field, rows)?,
            None => arrays.next().ok_or(Error::Invalid {
                what: "serde_arrow gave fewer columns than asked for",
            })?,
        };
        columns.push(column);
    }
    Ok(RecordBatch::try_new(schema, columns)?)
}

fn read<T: Table>(batch: &RecordBatch) -> Result<Vec<T>> {
    check_version(batch)?;
    let schema = T::schema();
    let batch = select_columns(batch, &schema, T::ADDED_COLUMNS)?;
    decode::<T>(&batch, &schema).map_err(|error| {
        // Name the first row that fails on its own.
        (0..batch.num_rows())
            .find_map(|row| {
                decode::<T>(&batch.slice(row, 1), &schema)
                    .err()
                    .map(|error| Error::Row {
                        row,
                        error: Box::new(error),
                    })
            })
            .unwrap_or(error)
    })
}

/// Converts the rows of a batch whose columns [`select_columns`] checked.
fn decode<T: Table>(batch: &RecordBatch, schema: &Schema) -> Result<Vec<T>> {
    for (field, column) in batch.schema().fields().iter().zip(batch.columns()) {
        let required = schema
            .field_with_name(field.name())
            .is_ok_and(|f| !f.is_nullable());
        if required && column.null_count() > 0 {
            return Err(Error::NullValue {
                column: field.name().clone(),
            });
        }
    }
    let serde_columns: Vec<usize> = (0..batch.num_columns())
        .filter(|&i| by_serde::<T>(batch.schema_ref().field(i).name()))
        .collect();
    let serde_batch = batch.project(&serde_columns)?;
    let rows: Vec<T::Row<'static>> =
        serde_arrow::from_record_batch(&serde_batch).map_err(Error::convert)?;
    let mut records = rows
        .into_iter()
        .map(T::from_row)
        .collect::<Result<Vec<T>>>()?;
    for list in T::F32_LISTS {
        for (record, values) in records.iter_mut().zip(list.read(batch)?) {
            (list.set)(record, values);
        }
    }
    Ok(records)
}

/// Checks the version metadata of a batch's schema, if present.
fn check_version(batch: &RecordBatch) -> Result<()> {
    match batch.schema().metadata().get(SCHEMA_VERSION_KEY) {
        Some(v) if v != SCHEMA_VERSION => Err(Error::VersionMismatch {
            found: v.clone(),
            expected: SCHEMA_VERSION,
        }),
        _ => Ok(()),
    }
}

/// The columns of `schema`, in its order, from a batch that may hold them in another order
/// or hold others too. Each must have the type of the schema, up to nested field names
/// and nullability; `added` columns may be absent, all together.
fn select_columns(batch: &RecordBatch, schema: &Schema, added: &[&str]) -> Result<RecordBatch> {
    let found = batch.schema();
    let lacks_added = added.iter().all(|c| found.column_with_name(c).is_none());
    let mut indices = Vec::with_capacity(schema.fields().len());
    for field in schema.fields() {
        match found.column_with_name(field.name()) {
            Some((i, f)) => {
                check_type(field.name(), field.data_type(), f.data_type())?;
                indices.push(i);
            }
            None if lacks_added && added.contains(&field.name().as_str()) => {}
            None => {
                return Err(Error::MissingColumn {
                    column: field.name().clone(),
                })
            }
        }
    }
    Ok(batch.project(&indices)?)
}

/// Checks that a column (or a nested field, named by its path) has the expected type: the
/// same list and struct nesting, struct fields found by name, the same primitive types.
fn check_type(column: &str, expected: &DataType, found: &DataType) -> Result<()> {
    match (expected, found) {
        (DataType::List(e), DataType::List(f)) => check_type(column, e.data_type(), f.data_type()),
        (DataType::Struct(e), DataType::Struct(f)) => {
            for child in e {
                let path = format!("{column}.{}", child.name());
                match f.find(child.name()) {
                    Some((_, found)) => check_type(&path, child.data_type(), found.data_type())?,
                    None => return Err(Error::MissingColumn { column: path }),
                }
            }
            Ok(())
        }
        (e, f) if e == f => Ok(()),
        (e, f) => Err(Error::WrongType {
            column: column.to_string(),
            expected: e.to_string(),
            found: f.to_string(),
        }),
    }
}

macro_rules! arrow_record {
    ($($record:ty => $name:literal),* $(,)?) => {$(
        impl ArrowRecord for $record {
            const NAME: &'static str = $name;
            fn schema() -> SchemaRef {
                schema_of::<Self>()
            }
            fn to_record_batch(rows: &[Self]) -> Result<RecordBatch> {
                write(rows)
            }
            fn from_record_batch(batch: &RecordBatch) -> Result<Vec<Self>> {
                read(batch)
            }
        }
    )*};
}

arrow_record! {
    Observation => "observation",
    PoseRecord => "pose",
    Percept => "percept",
    Event => "event",
    Coherence => "coherence",
    Assignment => "assignment",
    PlanStep => "plan_step",
}

/// Records whose own serde form is their row.
macro_rules! own_row {
    ($($record:ty),*) => {$(
        impl Table for $record {
            type Row<'a> = Cow<'a, $record>;
            fn to_row(&self) -> Cow<'_, $record> {
                Cow::Borrowed(self)
            }
            fn from_row(row: Cow<'static, $record>) -> Result<Self> {
                Ok(row.into_owned())
            }
        }
    )*};
}

own_row!(PoseRecord, Percept, Event, Assignment);

impl Table for Coherence {
    type Row<'a> = Cow<'a, Coherence>;
    /// Files written before judgements were revised have no `revised` column.
    const ADDED_COLUMNS: &'static [&'static str] = &["revised"];

    fn to_row(&self) -> Cow<'_, Coherence> {
        Cow::Borrowed(self)
    }
    fn from_row(row: Cow<'static, Coherence>) -> Result<Self> {
        Ok(row.into_owned())
    }
}

/// One observation as a row: pose, command and joystick as nullable columns of their
/// parts, detections as a list of structs, laser and sonar as nullable lists (converted
/// by [`F32List`]).
#[derive(Serialize, Deserialize)]
struct ObservationRow<'a> {
    robot: Cow<'a, str>,
    t_ns: i64,
    pose_x: Option<f64>,
    pose_y: Option<f64>,
    pose_theta: Option<f64>,
    cmd_v: Option<f64>,
    cmd_omega: Option<f64>,
    joy_forward: Option<f64>,
    joy_turn: Option<f64>,
    detections: Vec<DetectionRow<'a>>,
    laser: Option<Cow<'a, [f32]>>,
    sonar: Option<Cow<'a, [f32]>>,
}

/// One detection: the kind by name, and the parts of either measurement, the other's null.
#[derive(Serialize, Deserialize)]
struct DetectionRow<'a> {
    object_id: Cow<'a, str>,
    kind: Cow<'a, str>,
    rel_x: Option<f64>,
    rel_y: Option<f64>,
    rel_theta: Option<f64>,
    range_m: Option<f64>,
    bearing_rad: Option<f64>,
}

impl<'a> From<&'a Detection> for DetectionRow<'a> {
    fn from(d: &'a Detection) -> Self {
        let (mut rel, mut rb) = ([None; 3], [None; 2]);
        match d.measurement {
            Measurement::RelativePose { x, y, theta } => rel = [Some(x), Some(y), Some(theta)],
            Measurement::RangeBearing {
                range_m,
                bearing_rad,
            } => rb = [Some(range_m), Some(bearing_rad)],
        }
        DetectionRow {
            object_id: Cow::Borrowed(&d.object_id),
            kind: Cow::Borrowed(d.kind.as_str()),
            rel_x: rel[0],
            rel_y: rel[1],
            rel_theta: rel[2],
            range_m: rb[0],
            bearing_rad: rb[1],
        }
    }
}

impl DetectionRow<'_> {
    /// Range and bearing when both are there, a relative pose otherwise (whose heading
    /// may be absent: 0).
    fn into_detection(self) -> Result<Detection> {
        let required = |v: Option<f64>, column: &str| {
            v.ok_or_else(|| Error::NullValue {
                column: format!("detections.{column}"),
            })
        };
        let measurement = match (self.range_m, self.bearing_rad) {
            (Some(range_m), Some(bearing_rad)) => Measurement::RangeBearing {
                range_m,
                bearing_rad,
            },
            _ => Measurement::RelativePose {
                x: required(self.rel_x, "rel_x")?,
                y: required(self.rel_y, "rel_y")?,
                theta: self.rel_theta.unwrap_or(0.0),
            },
        };
        Ok(Detection {
            object_id: self.object_id.into_owned(),
            kind: self.kind.parse()?,
            measurement,
        })
    }
}

impl Table for Observation {
    type Row<'a> = ObservationRow<'a>;
    const F32_LISTS: &'static [F32List<Self>] = &[
        F32List {
            column: "laser",
            get: |o| o.laser.as_deref(),
            set: |o, v| o.laser = v,
        },
        F32List {
            column: "sonar",
            get: |o| o.sonar.as_deref(),
            set: |o, v| o.sonar = v,
        },
    ];

    fn to_row(&self) -> ObservationRow<'_> {
        ObservationRow {
            robot: Cow::Borrowed(&self.robot),
            t_ns: self.t_ns,
            pose_x: self.pose.map(|p| p.x),
            pose_y: self.pose.map(|p| p.y),
            pose_theta: self.pose.map(|p| p.theta),
            cmd_v: self.command.map(|c| c.v),
            cmd_omega: self.command.map(|c| c.omega),
            joy_forward: self.joystick.map(|j| j.forward),
            joy_turn: self.joystick.map(|j| j.turn),
            detections: self.detections.iter().map(DetectionRow::from).collect(),
            laser: self.laser.as_deref().map(Cow::Borrowed),
            sonar: self.sonar.as_deref().map(Cow::Borrowed),
        }
    }

    /// A pose, command or joystick is there when all its parts are.
    fn from_row(r: ObservationRow<'static>) -> Result<Self> {
        let pose = match (r.pose_x, r.pose_y, r.pose_theta) {
            (Some(x), Some(y), Some(theta)) => Some(Pose2 { x, y, theta }),
            _ => None,
        };
        let command = match (r.cmd_v, r.cmd_omega) {
            (Some(v), Some(omega)) => Some(Command { v, omega }),
            _ => None,
        };
        let joystick = match (r.joy_forward, r.joy_turn) {
            (Some(forward), Some(turn)) => Some(Joystick { forward, turn }),
            _ => None,
        };
        Ok(Observation {
            robot: r.robot.into_owned(),
            t_ns: r.t_ns,
            pose,
            command,
            joystick,
            detections: r
                .detections
                .into_iter()
                .map(DetectionRow::into_detection)
                .collect::<Result<_>>()?,
            laser: r.laser.map(Cow::into_owned),
            sonar: r.sonar.map(Cow::into_owned),
        })
    }
}

/// A column that files of an earlier layout lack: `None` when the file has no such column.
/// Its serde form is that of `T`, so it traces, writes and reads as `T`.
struct Added<T>(Option<T>);

impl<T> Default for Added<T> {
    fn default() -> Self {
        Added(None)
    }
}

impl<T: Serialize + Default> Serialize for Added<T> {
    fn serialize<S: Serializer>(&self, serializer: S) -> std::result::Result<S::Ok, S::Error> {
        match &self.0 {
            Some(v) => v.serialize(serializer),
            None => T::default().serialize(serializer),
        }
    }
}

impl<'de, T: Deserialize<'de>> Deserialize<'de> for Added<T> {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> std::result::Result<Self, D::Error> {
        T::deserialize(deserializer).map(|v| Added(Some(v)))
    }
}

/// One plan step as a row: a column per hypothesis's confidence, and the joint evidence
/// as three lists with one item per robot of `joint_with`, in its order.
#[derive(Serialize, Deserialize)]
struct PlanStepRow<'a> {
    robot: Cow<'a, str>,
    start_ns: i64,
    end_ns: i64,
    action: Hypothesis,
    cluster: u32,
    joint_with: Cow<'a, [String]>,
    #[serde(rename = "confidence_Idle")]
    confidence_idle: u64,
    #[serde(rename = "confidence_Search")]
    confidence_search: u64,
    #[serde(rename = "confidence_Approach")]
    confidence_approach: u64,
    #[serde(rename = "confidence_Push")]
    confidence_push: u64,
    #[serde(rename = "confidence_Dock")]
    confidence_dock: u64,
    #[serde(default)]
    joint_overlap_ns: Added<Vec<i64>>,
    #[serde(default)]
    joint_mean_distance_mm: Added<Vec<u32>>,
    #[serde(default)]
    joint_object: Added<Vec<Option<Cow<'a, str>>>>,
}

const UNEVEN_EVIDENCE: Error = Error::Invalid {
    what: "plan step: joint evidence and joint_with differ in length",
};

impl Table for PlanStep {
    type Row<'a> = PlanStepRow<'a>;
    /// Files written before joint evidence existed have none of its columns.
    const ADDED_COLUMNS: &'static [&'static str] =
        &["joint_overlap_ns", "joint_mean_distance_mm", "joint_object"];

    fn to_row(&self) -> PlanStepRow<'_> {
        let c = &self.confidence;
        PlanStepRow {
            robot: Cow::Borrowed(&self.robot),
            start_ns: self.start_ns,
            end_ns: self.end_ns,
            action: self.action,
            cluster: self.cluster,
            joint_with: Cow::Borrowed(&self.joint_with),
            confidence_idle: c.idle,
            confidence_search: c.search,
            confidence_approach: c.approach,
            confidence_push: c.push,
            confidence_dock: c.dock,
            joint_overlap_ns: Added(Some(self.joint.iter().map(|e| e.overlap_ns).collect())),
            joint_mean_distance_mm: Added(Some(
                self.joint.iter().map(|e| e.mean_distance_mm).collect(),
            )),
            joint_object: Added(Some(
                self.joint
                    .iter()
                    .map(|e| e.object.as_deref().map(Cow::Borrowed))
                    .collect(),
            )),
        }
    }

    fn from_row(r: PlanStepRow<'static>) -> Result<Self> {
        let joint_with = r.joint_with.into_owned();
        let joint = match (
            r.joint_overlap_ns.0,
            r.joint_mean_distance_mm.0,
            r.joint_object.0,
        ) {
            (Some(overlap), Some(distance), Some(object)) => {
                let n = joint_with.len();
                if overlap.len() != n || distance.len() != n || object.len() != n {
                    return Err(UNEVEN_EVIDENCE);
                }
                joint_with
                    .iter()
                    .zip(overlap)
                    .zip(distance)
                    .zip(object)
                    .map(
                        |(((robot, overlap_ns), mean_distance_mm), object)| JointEvidence {
                            robot: robot.clone(),
                            overlap_ns,
                            mean_distance_mm,
                            object: object.map(Cow::into_owned),
                        },
                    )
                    .collect()
            }
            _ => Vec::new(),
        };
        Ok(PlanStep {
            robot: r.robot.into_owned(),
            start_ns: r.start_ns,
            end_ns: r.end_ns,
            action: r.action,
            cluster: r.cluster,
            joint_with,
            confidence: Confidence {
                idle: r.confidence_idle,
                search: r.confidence_search,
                approach: r.confidence_approach,
                push: r.confidence_push,
                dock: r.confidence_dock,
            },
            joint,
        })
    }

    fn check(rows: &[Self]) -> Result<()> {
        if rows.iter().any(|r| r.joint.len() != r.joint_with.len()) {
            return Err(UNEVEN_EVIDENCE);
        }
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests may unwrap")]
mod tests {
    use super::*;
    use crate::records::ObjectKind;
    use crate::RejectReason;
    use arrow::array::{Int64Array, StringArray, StructArray};

    fn observations() -> Vec<Observation> {
        (0..4)
            .map(|i| {
                let mut o = Observation::new(format!("r{i}"), i * 10);
                o.pose = Some(Pose2::new(1.0, 2.0, 0.5));
                o.detections.push(Detection {
                    object_id: "box1".into(),
                    kind: ObjectKind::Box,
                    measurement: Measurement::RangeBearing {
                        range_m: 1.5,
                        bearing_rad: 0.25,
                    },
                });
                o.laser = Some(vec![1.0, f32::INFINITY]);
                o
            })
            .collect()
    }

    /// `batch` with column `name` replaced, its field made nullable.
    fn replace(batch: &RecordBatch, name: &str, column: ArrayRef) -> RecordBatch {
        let schema = batch.schema();
        let (i, _) = schema.column_with_name(name).unwrap();
        let mut fields: Vec<Field> = schema.fields().iter().map(|f| f.as_ref().clone()).collect();
        fields[i] = Field::new(name, column.data_type().clone(), true);
        let mut columns = batch.columns().to_vec();
        columns[i] = column;
        let schema = Schema::new_with_metadata(fields, schema.metadata().clone());
        RecordBatch::try_new(Arc::new(schema), columns).unwrap()
    }

    /// The observations' batch with field `child` of the detections (one per row)
    /// replaced.
    fn with_detections(batch: &RecordBatch, child: usize, values: StringArray) -> RecordBatch {
        let list = batch
            .column_by_name("detections")
            .unwrap()
            .as_any()
            .downcast_ref::<ListArray>()
            .unwrap();
        let detections = list
            .values()
            .as_any()
            .downcast_ref::<StructArray>()
            .unwrap();
        let (mut fields, mut columns, nulls) = detections.clone().into_parts();
        let mut children: Vec<Field> = fields.iter().map(|f| f.as_ref().clone()).collect();
        children[child] = children[child].clone().with_nullable(true);
        fields = children.into();
        columns[child] = Arc::new(values);
        let detections = StructArray::try_new(fields.clone(), columns, nulls).unwrap();
        let (_, offsets, _, nulls) = list.clone().into_parts();
        let item = Arc::new(Field::new("item", DataType::Struct(fields), false));
        let list = ListArray::try_new(item, offsets, Arc::new(detections), nulls).unwrap();
        replace(batch, "detections", Arc::new(list))
    }

    /// The observations' batch with the detection of row 2 of kind `blob`.
    fn with_unknown_kind(batch: &RecordBatch) -> RecordBatch {
        let kinds = ["box", "box", "blob", "box"];
        with_detections(batch, 1, StringArray::from_iter_values(kinds))
    }

    #[test]
    fn a_bad_row_fails_alone() {
        let rows = observations();
        let batch = Observation::to_record_batch(&rows).unwrap();
        let t_ns = Int64Array::from(vec![Some(0), None, Some(20), Some(30)]);
        for (bad, bad_row, reason) in [
            (
                replace(&batch, "t_ns", Arc::new(t_ns)),
                1,
                RejectReason::Malformed {
                    what: "column `t_ns` is null".into(),
                },
            ),
            (
                with_unknown_kind(&batch),
                2,
                RejectReason::UnknownObjectKind {
                    kind: "blob".into(),
                },
            ),
        ] {
            match Observation::from_record_batch(&bad).unwrap_err() {
                Error::Row { row, error } => {
                    assert_eq!(row, bad_row);
                    assert_eq!(error.reject_reason(), reason);
                }
                e => panic!("not about a row: {e}"),
            }
            let each = Observation::rows_from_record_batch(&bad).unwrap();
            assert_eq!(each.len(), rows.len());
            for (i, (got, want)) in each.iter().zip(&rows).enumerate() {
                match got {
                    Ok(obs) => assert_eq!(obs, want),
                    Err(e) => {
                        assert_eq!(i, bad_row);
                        assert!(!matches!(e, Error::Row { .. }), "{e}");
                        assert_eq!(e.reject_reason(), reason);
                    }
                }
            }
            assert_eq!(each.iter().filter(|r| r.is_err()).count(), 1);
        }
    }

    #[test]
    fn values_serde_arrow_refuses_are_errors_of_their_row() {
        // A detection of row 3 without an object id.
        let rows = observations();
        let batch = Observation::to_record_batch(&rows).unwrap();
        let ids = StringArray::from(vec![Some("box1"), Some("box1"), Some("box1"), None]);
        let bad = with_detections(&batch, 0, ids);
        let err = Observation::from_record_batch(&bad).unwrap_err();
        let Error::Row { row: 3, error } = &err else {
            panic!("{err}")
        };
        assert!(matches!(**error, Error::Convert { .. }), "{error}");
        assert!(
            error.to_string().contains("detections.item.object_id"),
            "{error}"
        );
        let reason = error.reject_reason();
        assert!(matches!(reason, RejectReason::Malformed { .. }), "{reason}");
        // The same reason for the same fault in another row.
        let ids = StringArray::from(vec![None, Some("box1"), Some("box1"), Some("box1")]);
        let each = Observation::rows_from_record_batch(&with_detections(&batch, 0, ids)).unwrap();
        assert_eq!(each[0].as_ref().unwrap_err().reject_reason(), reason);
    }

    #[test]
    fn scans_are_lists_without_null_items() {
        let rows = observations();
        let batch = Observation::to_record_batch(&rows).unwrap();
        let laser = ListArray::from_iter_primitive::<arrow::datatypes::Float32Type, _, _>(vec![
            None,
            Some(vec![]),
            Some(vec![Some(1.0), Some(f32::INFINITY)]),
            Some(vec![Some(1.0), None]),
        ]);
        let other = replace(&batch, "laser", Arc::new(laser));
        let each = Observation::rows_from_record_batch(&other).unwrap();
        let laser: Vec<_> = each[..3]
            .iter()
            .map(|r| r.as_ref().unwrap().laser.clone())
            .collect();
        assert_eq!(laser, [None, Some(vec![]), Some(vec![1.0, f32::INFINITY])]);
        let err = each[3].as_ref().unwrap_err();
        assert_eq!(err.to_string(), "column `laser.item` is null");
        // A sliced batch reads its own rows' lists.
        let sliced = Observation::from_record_batch(&batch.slice(2, 2)).unwrap();
        assert_eq!(sliced, rows[2..]);
    }

    #[test]
    fn columns_that_do_not_fit_are_errors_of_the_batch() {
        let batch = Observation::to_record_batch(&observations()).unwrap();
        let mut lacking = batch.clone();
        lacking.remove_column(1);
        for (bad, what) in [
            (lacking, "column `t_ns` is missing"),
            (
                replace(
                    &batch,
                    "t_ns",
                    Arc::new(StringArray::from_iter_values(["a", "b", "c", "d"])),
                ),
                "column `t_ns` has type Utf8, expected Int64",
            ),
        ] {
            let err = Observation::from_record_batch(&bad).unwrap_err();
            assert_eq!(err.to_string(), what);
            let err = Observation::rows_from_record_batch(&bad).unwrap_err();
            assert_eq!(err.to_string(), what);
        }
        let versioned = Schema::new_with_metadata(
            batch.schema().fields().clone(),
            HashMap::from([(SCHEMA_VERSION_KEY.to_string(), "2".to_string())]),
        );
        let other = RecordBatch::try_new(Arc::new(versioned), batch.columns().to_vec()).unwrap();
        let err = Observation::rows_from_record_batch(&other).unwrap_err();
        assert!(matches!(err, Error::VersionMismatch { .. }), "{err}");
    }

    #[test]
    fn other_writers_columns_read_in_any_order_with_extras() {
        let rows = observations();
        let batch = Observation::to_record_batch(&rows).unwrap();
        // Reversed columns, every field nullable, one column more.
        let schema = batch.schema();
        let mut fields: Vec<Field> = schema
            .fields()
            .iter()
            .rev()
            .map(|f| f.as_ref().clone().with_nullable(true))
            .collect();
        let mut columns: Vec<ArrayRef> = batch.columns().iter().rev().cloned().collect();
        fields.push(Field::new("note", DataType::Utf8, true));
        columns.push(Arc::new(StringArray::from(vec![None::<&str>; 4])));
        let other = RecordBatch::try_new(Arc::new(Schema::new(fields)), columns).unwrap();
        assert_eq!(Observation::from_record_batch(&other).unwrap(), rows);
    }

    fn plan_step(joint_with: &[&str], joint: usize) -> PlanStep {
        PlanStep {
            robot: "r1".into(),
            start_ns: 0,
            end_ns: 10,
            action: Hypothesis::Push,
            cluster: 2,
            joint_with: joint_with.iter().map(|r| r.to_string()).collect(),
            confidence: Confidence::from_counts([1, 2, 3, 4, 5]),
            joint: joint_with[..joint]
                .iter()
                .map(|r| JointEvidence {
                    robot: r.to_string(),
                    overlap_ns: 5,
                    mean_distance_mm: 300,
                    object: None,
                })
                .collect(),
        }
    }

    #[test]
    fn plan_steps_read_without_joint_evidence_columns_but_not_with_part_of_them() {
        let steps = vec![plan_step(&["r2", "r3"], 2), plan_step(&[], 0)];
        let batch = PlanStep::to_record_batch(&steps).unwrap();
        let mut old = batch.clone();
        for _ in 0..3 {
            old.remove_column(old.num_columns() - 1);
        }
        let read = PlanStep::from_record_batch(&old).unwrap();
        assert_eq!(read[0].joint_with, steps[0].joint_with);
        assert!(read.iter().all(|s| s.joint.is_empty()));
        let mut partial = batch.clone();
        partial.remove_column(partial.num_columns() - 1);
        let err = PlanStep::from_record_batch(&partial).unwrap_err();
        assert_eq!(err.to_string(), "column `joint_object` is missing");
    }

    #[test]
    fn joint_evidence_must_match_joint_with() {
        let err = PlanStep::to_record_batch(&[plan_step(&["r2", "r3"], 1)]).unwrap_err();
        assert!(matches!(err, Error::Invalid { .. }), "{err}");
        // Evidence lists of another length than joint_with, in a file.
        let batch = PlanStep::to_record_batch(&[plan_step(&["r2"], 1)]).unwrap();
        let joint_with = ListArray::from_iter_primitive::<arrow::datatypes::Int64Type, _, _>(vec![
            Some(vec![Some(1), Some(2)]),
        ]);
        let uneven = replace(&batch, "joint_overlap_ns", Arc::new(joint_with));
        let err = PlanStep::from_record_batch(&uneven).unwrap_err();
        assert_eq!(
            err.to_string(),
            "row 0: plan step: joint evidence and joint_with differ in length"
        );
    }

    #[test]
    fn enums_are_stored_by_name() {
        let rows = [Coherence {
            robot: "r1".into(),
            t_ns: 1,
            hypothesis: Hypothesis::Approach,
            coherent: true,
            revised: false,
        }];
        let batch = Coherence::to_record_batch(&rows).unwrap();
        let names = batch
            .column_by_name("hypothesis")
            .unwrap()
            .as_any()
            .downcast_ref::<StringArray>()
            .unwrap();
        assert_eq!(names.value(0), "Approach");
        let other = replace(
            &batch,
            "hypothesis",
            Arc::new(StringArray::from_iter_values(["Dance"])),
        );
        let err = Coherence::from_record_batch(&other).unwrap_err();
        assert!(err.to_string().contains("Dance"), "{err}");
    }
}
