//! Arrow schemas for every record type, and conversion to and from `RecordBatch`.
//!
//! Time stamps are `Int64` nanoseconds since the Unix epoch. Every schema carries
//! [`SCHEMA_VERSION_KEY`] = [`SCHEMA_VERSION`] and `jointplan.record` = the record name
//! in its metadata. Observations are one row each; detections are a list of structs.

use std::collections::HashMap;
use std::sync::Arc;

use arrow::array::{
    Array, ArrayRef, BooleanArray, Float32Array, Float64Array, Int64Array, ListArray, RecordBatch,
    StringArray, StructArray, UInt32Array, UInt64Array,
};
use arrow::buffer::{NullBuffer, OffsetBuffer};
use arrow::datatypes::{DataType, Field, Fields, Schema, SchemaRef};

use crate::records::{
    Assignment, Coherence, Command, Confidence, Detection, Event, Hypothesis, JointEvidence,
    Joystick, Measurement, ObjectKind, Observation, Percept, PlanStep, Pose2, PoseRecord,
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
    /// A batch to rows. Checks the schema version.
    fn from_record_batch(batch: &RecordBatch) -> Result<Vec<Self>>;
}

fn schema_with(name: &str, fields: Vec<Field>) -> SchemaRef {
    let metadata = HashMap::from([
        (SCHEMA_VERSION_KEY.to_string(), SCHEMA_VERSION.to_string()),
        (RECORD_KEY.to_string(), name.to_string()),
    ]);
    Arc::new(Schema::new_with_metadata(fields, metadata))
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

fn column<'a, T: 'static>(batch: &'a RecordBatch, name: &'static str) -> Result<&'a T> {
    let col = batch
        .column_by_name(name)
        .ok_or(Error::MissingColumn { column: name })?;
    col.as_any()
        .downcast_ref::<T>()
        .ok_or_else(|| Error::WrongType {
            column: name,
            found: col.data_type().to_string(),
        })
}

fn non_null<A: Array>(a: &A, column: &'static str, row: usize) -> Result<()> {
    if a.is_null(row) {
        Err(Error::NullValue { column, row })
    } else {
        Ok(())
    }
}

fn opt_f64(a: &Float64Array, row: usize) -> Option<f64> {
    (!a.is_null(row)).then(|| a.value(row))
}

fn f64_col(v: impl IntoIterator<Item = f64>) -> ArrayRef {
    Arc::new(Float64Array::from_iter_values(v))
}
fn i64_col(v: impl IntoIterator<Item = i64>) -> ArrayRef {
    Arc::new(Int64Array::from_iter_values(v))
}
fn str_col<'a>(v: impl IntoIterator<Item = &'a str>) -> ArrayRef {
    Arc::new(StringArray::from_iter_values(v))
}

fn detection_fields() -> Fields {
    Fields::from(vec![
        Field::new("object_id", DataType::Utf8, false),
        Field::new("kind", DataType::Utf8, false),
        Field::new("rel_x", DataType::Float64, true),
        Field::new("rel_y", DataType::Float64, true),
        Field::new("rel_theta", DataType::Float64, true),
        Field::new("range_m", DataType::Float64, true),
        Field::new("bearing_rad", DataType::Float64, true),
    ])
}

fn f32_list_field() -> Arc<Field> {
    Arc::new(Field::new("item", DataType::Float32, false))
}

fn f32_list(
    rows: &[Observation],
    get: impl Fn(&Observation) -> Option<&Vec<f32>>,
) -> Result<ArrayRef> {
    let mut lens = Vec::with_capacity(rows.len());
    let mut valid = Vec::with_capacity(rows.len());
    let mut values = Vec::new();
    for r in rows {
        match get(r) {
            Some(v) => {
                lens.push(v.len());
                valid.push(true);
                values.extend_from_slice(v);
            }
            None => {
                lens.push(0);
                valid.push(false);
            }
        }
    }
    let list = ListArray::try_new(
        f32_list_field(),
        OffsetBuffer::from_lengths(lens),
        Arc::new(Float32Array::from(values)),
        Some(NullBuffer::from(valid)),
    )?;
    Ok(Arc::new(list))
}

fn read_f32_list(list: &ListArray, row: usize) -> Result<Option<Vec<f32>>> {
    if list.is_null(row) {
        return Ok(None);
    }
    let v = list.value(row);
    let v = v
        .as_any()
        .downcast_ref::<Float32Array>()
        .ok_or_else(|| Error::WrongType {
            column: "laser/sonar item",
            found: v.data_type().to_string(),
        })?;
    Ok(Some(v.values().to_vec()))
}

impl ArrowRecord for Observation {
    const NAME: &'static str = "observation";

    fn schema() -> SchemaRef {
        schema_with(
            Self::NAME,
            vec![
                Field::new("robot", DataType::Utf8, false),
                Field::new("t_ns", DataType::Int64, false),
                Field::new("pose_x", DataType::Float64, true),
                Field::new("pose_y", DataType::Float64, true),
                Field::new("pose_theta", DataType::Float64, true),
                Field::new("cmd_v", DataType::Float64, true),
                Field::new("cmd_omega", DataType::Float64, true),
                Field::new("joy_forward", DataType::Float64, true),
                Field::new("joy_turn", DataType::Float64, true),
                Field::new(
                    "detections",
                    DataType::List(Arc::new(Field::new(
                        "item",
                        DataType::Struct(detection_fields()),
                        false,
                    ))),
                    false,
                ),
                Field::new("laser", DataType::List(f32_list_field()), true),
                Field::new("sonar", DataType::List(f32_list_field()), true),
            ],
        )
    }

    fn to_record_batch(rows: &[Self]) -> Result<RecordBatch> {
        let opt = |f: &dyn Fn(&Observation) -> Option<f64>| -> ArrayRef {
            Arc::new(rows.iter().map(f).collect::<Float64Array>())
        };
        let dets: Vec<&Detection> = rows.iter().flat_map(|r| r.detections.iter()).collect();
        let rel = |f: &dyn Fn(f64, f64, f64) -> f64| -> ArrayRef {
            Arc::new(
                dets.iter()
                    .map(|d| match d.measurement {
                        Measurement::RelativePose { x, y, theta } => Some(f(x, y, theta)),
                        Measurement::RangeBearing { .. } => None,
                    })
                    .collect::<Float64Array>(),
            )
        };
        let rb = |f: &dyn Fn(f64, f64) -> f64| -> ArrayRef {
            Arc::new(
                dets.iter()
                    .map(|d| match d.measurement {
                        Measurement::RangeBearing {
                            range_m,
                            bearing_rad,
                        } => Some(f(range_m, bearing_rad)),
                        Measurement::RelativePose { .. } => None,
                    })
                    .collect::<Float64Array>(),
            )
        };
        let det_struct = StructArray::try_new(
            detection_fields(),
            vec![
                str_col(dets.iter().map(|d| d.object_id.as_str())),
                str_col(dets.iter().map(|d| d.kind.as_str())),
                rel(&|x, _, _| x),
                rel(&|_, y, _| y),
                rel(&|_, _, t| t),
                rb(&|r, _| r),
                rb(&|_, b| b),
            ],
            None,
        )?;
        let det_list = ListArray::try_new(
            Arc::new(Field::new(
                "item",
                DataType::Struct(detection_fields()),
                false,
            )),
            OffsetBuffer::from_lengths(rows.iter().map(|r| r.detections.len())),
            Arc::new(det_struct),
            None,
        )?;
        let columns: Vec<ArrayRef> = vec![
            str_col(rows.iter().map(|r| r.robot.as_str())),
            i64_col(rows.iter().map(|r| r.t_ns)),
            opt(&|r| r.pose.map(|p| p.x)),
            opt(&|r| r.pose.map(|p| p.y)),
            opt(&|r| r.pose.map(|p| p.theta)),
            opt(&|r| r.command.map(|c| c.v)),
            opt(&|r| r.command.map(|c| c.omega)),
            opt(&|r| r.joystick.map(|j| j.forward)),
            opt(&|r| r.joystick.map(|j| j.turn)),
            Arc::new(det_list),
            f32_list(rows, |r| r.laser.as_ref())?,
            f32_list(rows, |r| r.sonar.as_ref())?,
        ];
        Ok(RecordBatch::try_new(Self::schema(), columns)?)
    }

    fn from_record_batch(batch: &RecordBatch) -> Result<Vec<Self>> {
        check_version(batch)?;
        let robot = column::<StringArray>(batch, "robot")?;
        let t_ns = column::<Int64Array>(batch, "t_ns")?;
        let px = column::<Float64Array>(batch, "pose_x")?;
        let py = column::<Float64Array>(batch, "pose_y")?;
        let pt = column::<Float64Array>(batch, "pose_theta")?;
        let cv = column::<Float64Array>(batch, "cmd_v")?;
        let cw = column::<Float64Array>(batch, "cmd_omega")?;
        let jf = column::<Float64Array>(batch, "joy_forward")?;
        let jt = column::<Float64Array>(batch, "joy_turn")?;
        let dets = column::<ListArray>(batch, "detections")?;
        let laser = column::<ListArray>(batch, "laser")?;
        let sonar = column::<ListArray>(batch, "sonar")?;
        let det_values =
            dets.values()
                .as_any()
                .downcast_ref::<StructArray>()
                .ok_or(Error::WrongType {
                    column: "detections",
                    found: dets.values().data_type().to_string(),
                })?;
        let dcol = |name: &'static str| -> Result<&ArrayRef> {
            det_values
                .column_by_name(name)
                .ok_or(Error::MissingColumn { column: name })
        };
        let down_f = |a: &ArrayRef, name: &'static str| -> Result<Float64Array> {
            a.as_any()
                .downcast_ref::<Float64Array>()
                .cloned()
                .ok_or_else(|| Error::WrongType {
                    column: name,
                    found: a.data_type().to_string(),
                })
        };
        let down_s = |a: &ArrayRef, name: &'static str| -> Result<StringArray> {
            a.as_any()
                .downcast_ref::<StringArray>()
                .cloned()
                .ok_or_else(|| Error::WrongType {
                    column: name,
                    found: a.data_type().to_string(),
                })
        };
        let d_id = down_s(dcol("object_id")?, "object_id")?;
        let d_kind = down_s(dcol("kind")?, "kind")?;
        let d_rx = down_f(dcol("rel_x")?, "rel_x")?;
        let d_ry = down_f(dcol("rel_y")?, "rel_y")?;
        let d_rt = down_f(dcol("rel_theta")?, "rel_theta")?;
        let d_r = down_f(dcol("range_m")?, "range_m")?;
        let d_b = down_f(dcol("bearing_rad")?, "bearing_rad")?;
        let offsets = dets.value_offsets();

        let mut out = Vec::with_capacity(batch.num_rows());
        for row in 0..batch.num_rows() {
            non_null(robot, "robot", row)?;
            non_null(t_ns, "t_ns", row)?;
            let pose = match (opt_f64(px, row), opt_f64(py, row), opt_f64(pt, row)) {
                (Some(x), Some(y), Some(theta)) => Some(Pose2 { x, y, theta }),
                _ => None,
            };
            let command = match (opt_f64(cv, row), opt_f64(cw, row)) {
                (Some(v), Some(omega)) => Some(Command { v, omega }),
                _ => None,
            };
            let joystick = match (opt_f64(jf, row), opt_f64(jt, row)) {
                (Some(forward), Some(turn)) => Some(Joystick { forward, turn }),
                _ => None,
            };
            let (lo, hi) = (offsets[row] as usize, offsets[row + 1] as usize);
            let mut detections = Vec::with_capacity(hi - lo);
            for i in lo..hi {
                let measurement = match (opt_f64(&d_r, i), opt_f64(&d_b, i)) {
                    (Some(range_m), Some(bearing_rad)) => Measurement::RangeBearing {
                        range_m,
                        bearing_rad,
                    },
                    _ => Measurement::RelativePose {
                        x: opt_f64(&d_rx, i).ok_or(Error::NullValue {
                            column: "rel_x",
                            row: i,
                        })?,
                        y: opt_f64(&d_ry, i).ok_or(Error::NullValue {
                            column: "rel_y",
                            row: i,
                        })?,
                        theta: opt_f64(&d_rt, i).unwrap_or(0.0),
                    },
                };
                detections.push(Detection {
                    object_id: d_id.value(i).to_string(),
                    kind: d_kind.value(i).parse::<ObjectKind>()?,
                    measurement,
                });
            }
            out.push(Observation {
                robot: robot.value(row).to_string(),
                t_ns: t_ns.value(row),
                pose,
                command,
                joystick,
                detections,
                laser: read_f32_list(laser, row)?,
                sonar: read_f32_list(sonar, row)?,
            });
        }
        Ok(out)
    }
}

impl ArrowRecord for PoseRecord {
    const NAME: &'static str = "pose";
    fn schema() -> SchemaRef {
        schema_with(
            Self::NAME,
            vec![
                Field::new("robot", DataType::Utf8, false),
                Field::new("t_ns", DataType::Int64, false),
                Field::new("x", DataType::Float64, false),
                Field::new("y", DataType::Float64, false),
                Field::new("theta", DataType::Float64, false),
                Field::new("v", DataType::Float64, false),
                Field::new("omega", DataType::Float64, false),
            ],
        )
    }
    fn to_record_batch(rows: &[Self]) -> Result<RecordBatch> {
        Ok(RecordBatch::try_new(
            Self::schema(),
            vec![
                str_col(rows.iter().map(|r| r.robot.as_str())),
                i64_col(rows.iter().map(|r| r.t_ns)),
                f64_col(rows.iter().map(|r| r.x)),
                f64_col(rows.iter().map(|r| r.y)),
                f64_col(rows.iter().map(|r| r.theta)),
                f64_col(rows.iter().map(|r| r.v)),
                f64_col(rows.iter().map(|r| r.omega)),
            ],
        )?)
    }
    fn from_record_batch(batch: &RecordBatch) -> Result<Vec<Self>> {
        check_version(batch)?;
        let robot = column::<StringArray>(batch, "robot")?;
        let t = column::<Int64Array>(batch, "t_ns")?;
        let x = column::<Float64Array>(batch, "x")?;
        let y = column::<Float64Array>(batch, "y")?;
        let th = column::<Float64Array>(batch, "theta")?;
        let v = column::<Float64Array>(batch, "v")?;
        let w = column::<Float64Array>(batch, "omega")?;
        Ok((0..batch.num_rows())
            .map(|i| PoseRecord {
                robot: robot.value(i).to_string(),
                t_ns: t.value(i),
                x: x.value(i),
                y: y.value(i),
                theta: th.value(i),
                v: v.value(i),
                omega: w.value(i),
            })
            .collect())
    }
}

impl ArrowRecord for Percept {
    const NAME: &'static str = "percept";
    fn schema() -> SchemaRef {
        schema_with(
            Self::NAME,
            vec![
                Field::new("robot", DataType::Utf8, false),
                Field::new("t_ns", DataType::Int64, false),
                Field::new("object_id", DataType::Utf8, false),
                Field::new("kind", DataType::Utf8, false),
                Field::new("x", DataType::Float64, false),
                Field::new("y", DataType::Float64, false),
                Field::new("last_seen_ns", DataType::Int64, false),
                Field::new("in_view", DataType::Boolean, false),
            ],
        )
    }
    fn to_record_batch(rows: &[Self]) -> Result<RecordBatch> {
        Ok(RecordBatch::try_new(
            Self::schema(),
            vec![
                str_col(rows.iter().map(|r| r.robot.as_str())),
                i64_col(rows.iter().map(|r| r.t_ns)),
                str_col(rows.iter().map(|r| r.object_id.as_str())),
                str_col(rows.iter().map(|r| r.kind.as_str())),
                f64_col(rows.iter().map(|r| r.x)),
                f64_col(rows.iter().map(|r| r.y)),
                i64_col(rows.iter().map(|r| r.last_seen_ns)),
                Arc::new(BooleanArray::from_iter(
                    rows.iter().map(|r| Some(r.in_view)),
                )),
            ],
        )?)
    }
    fn from_record_batch(batch: &RecordBatch) -> Result<Vec<Self>> {
        check_version(batch)?;
        let robot = column::<StringArray>(batch, "robot")?;
        let t = column::<Int64Array>(batch, "t_ns")?;
        let id = column::<StringArray>(batch, "object_id")?;
        let kind = column::<StringArray>(batch, "kind")?;
        let x = column::<Float64Array>(batch, "x")?;
        let y = column::<Float64Array>(batch, "y")?;
        let seen = column::<Int64Array>(batch, "last_seen_ns")?;
        let in_view = column::<BooleanArray>(batch, "in_view")?;
        (0..batch.num_rows())
            .map(|i| {
                Ok(Percept {
                    robot: robot.value(i).to_string(),
                    t_ns: t.value(i),
                    object_id: id.value(i).to_string(),
                    kind: kind.value(i).parse()?,
                    x: x.value(i),
                    y: y.value(i),
                    last_seen_ns: seen.value(i),
                    in_view: in_view.value(i),
                })
            })
            .collect()
    }
}

impl ArrowRecord for Event {
    const NAME: &'static str = "event";
    fn schema() -> SchemaRef {
        schema_with(
            Self::NAME,
            vec![
                Field::new("t_ns", DataType::Int64, false),
                Field::new("kind", DataType::Utf8, false),
                Field::new("observer", DataType::Utf8, false),
                Field::new("subject", DataType::Utf8, false),
                Field::new("importance", DataType::Float64, false),
            ],
        )
    }
    fn to_record_batch(rows: &[Self]) -> Result<RecordBatch> {
        Ok(RecordBatch::try_new(
            Self::schema(),
            vec![
                i64_col(rows.iter().map(|r| r.t_ns)),
                str_col(rows.iter().map(|r| r.kind.as_str())),
                str_col(rows.iter().map(|r| r.observer.as_str())),
                str_col(rows.iter().map(|r| r.subject.as_str())),
                f64_col(rows.iter().map(|r| r.importance)),
            ],
        )?)
    }
    fn from_record_batch(batch: &RecordBatch) -> Result<Vec<Self>> {
        check_version(batch)?;
        let t = column::<Int64Array>(batch, "t_ns")?;
        let kind = column::<StringArray>(batch, "kind")?;
        let obs = column::<StringArray>(batch, "observer")?;
        let sub = column::<StringArray>(batch, "subject")?;
        let imp = column::<Float64Array>(batch, "importance")?;
        Ok((0..batch.num_rows())
            .map(|i| Event {
                t_ns: t.value(i),
                kind: kind.value(i).to_string(),
                observer: obs.value(i).to_string(),
                subject: sub.value(i).to_string(),
                importance: imp.value(i),
            })
            .collect())
    }
}

impl ArrowRecord for Coherence {
    const NAME: &'static str = "coherence";
    fn schema() -> SchemaRef {
        schema_with(
            Self::NAME,
            vec![
                Field::new("robot", DataType::Utf8, false),
                Field::new("t_ns", DataType::Int64, false),
                Field::new("hypothesis", DataType::Utf8, false),
                Field::new("coherent", DataType::Boolean, false),
            ],
        )
    }
    fn to_record_batch(rows: &[Self]) -> Result<RecordBatch> {
        Ok(RecordBatch::try_new(
            Self::schema(),
            vec![
                str_col(rows.iter().map(|r| r.robot.as_str())),
                i64_col(rows.iter().map(|r| r.t_ns)),
                str_col(rows.iter().map(|r| r.hypothesis.as_str())),
                Arc::new(BooleanArray::from_iter(
                    rows.iter().map(|r| Some(r.coherent)),
                )),
            ],
        )?)
    }
    fn from_record_batch(batch: &RecordBatch) -> Result<Vec<Self>> {
        check_version(batch)?;
        let robot = column::<StringArray>(batch, "robot")?;
        let t = column::<Int64Array>(batch, "t_ns")?;
        let h = column::<StringArray>(batch, "hypothesis")?;
        let c = column::<BooleanArray>(batch, "coherent")?;
        (0..batch.num_rows())
            .map(|i| {
                Ok(Coherence {
                    robot: robot.value(i).to_string(),
                    t_ns: t.value(i),
                    hypothesis: h.value(i).parse()?,
                    coherent: c.value(i),
                })
            })
            .collect()
    }
}

impl ArrowRecord for Assignment {
    const NAME: &'static str = "assignment";
    fn schema() -> SchemaRef {
        schema_with(
            Self::NAME,
            vec![
                Field::new("entity", DataType::Utf8, false),
                Field::new("t_ns", DataType::Int64, false),
                Field::new("cluster", DataType::UInt32, false),
            ],
        )
    }
    fn to_record_batch(rows: &[Self]) -> Result<RecordBatch> {
        Ok(RecordBatch::try_new(
            Self::schema(),
            vec![
                str_col(rows.iter().map(|r| r.entity.as_str())),
                i64_col(rows.iter().map(|r| r.t_ns)),
                Arc::new(UInt32Array::from_iter_values(
                    rows.iter().map(|r| r.cluster),
                )),
            ],
        )?)
    }
    fn from_record_batch(batch: &RecordBatch) -> Result<Vec<Self>> {
        check_version(batch)?;
        let e = column::<StringArray>(batch, "entity")?;
        let t = column::<Int64Array>(batch, "t_ns")?;
        let c = column::<UInt32Array>(batch, "cluster")?;
        Ok((0..batch.num_rows())
            .map(|i| Assignment {
                entity: e.value(i).to_string(),
                t_ns: t.value(i),
                cluster: c.value(i),
            })
            .collect())
    }
}

impl ArrowRecord for PlanStep {
    const NAME: &'static str = "plan_step";
    fn schema() -> SchemaRef {
        let mut fields = vec![
            Field::new("robot", DataType::Utf8, false),
            Field::new("start_ns", DataType::Int64, false),
            Field::new("end_ns", DataType::Int64, false),
            Field::new("action", DataType::Utf8, false),
            Field::new("cluster", DataType::UInt32, false),
            Field::new(
                "joint_with",
                DataType::List(Arc::new(Field::new("item", DataType::Utf8, false))),
                false,
            ),
        ];
        for h in Hypothesis::ALL {
            fields.push(Field::new(
                format!("confidence_{}", h.as_str()),
                DataType::UInt64,
                false,
            ));
        }
        // The joint evidence, one item per robot of `joint_with`, in its order.
        for (name, item, nullable) in JOINT_EVIDENCE_COLUMNS {
            fields.push(Field::new(
                name,
                DataType::List(Arc::new(Field::new("item", item, nullable))),
                false,
            ));
        }
        schema_with(Self::NAME, fields)
    }
    fn to_record_batch(rows: &[Self]) -> Result<RecordBatch> {
        let lengths = || rows.iter().map(|r| r.joint.len());
        let list = |item: DataType, nullable: bool, values: ArrayRef| {
            ListArray::try_new(
                Arc::new(Field::new("item", item, nullable)),
                OffsetBuffer::from_lengths(lengths()),
                values,
                None,
            )
        };
        let evidence = || rows.iter().flat_map(|r| r.joint.iter());
        let overlap = list(
            DataType::Int64,
            false,
            i64_col(evidence().map(|e| e.overlap_ns)),
        )?;
        let distance = list(
            DataType::UInt32,
            false,
            Arc::new(UInt32Array::from_iter_values(
                evidence().map(|e| e.mean_distance_mm),
            )),
        )?;
        let object = list(
            DataType::Utf8,
            true,
            Arc::new(StringArray::from_iter(
                evidence().map(|e| e.object.as_deref()),
            )),
        )?;
        if rows.iter().any(|r| r.joint.len() != r.joint_with.len()) {
            return Err(Error::Invalid {
                what: "plan step: joint evidence and joint_with differ in length",
            });
        }
        let joint = ListArray::try_new(
            Arc::new(Field::new("item", DataType::Utf8, false)),
            OffsetBuffer::from_lengths(rows.iter().map(|r| r.joint_with.len())),
            str_col(
                rows.iter()
                    .flat_map(|r| r.joint_with.iter().map(String::as_str)),
            ),
            None,
        )?;
        let mut columns: Vec<ArrayRef> = vec![
            str_col(rows.iter().map(|r| r.robot.as_str())),
            i64_col(rows.iter().map(|r| r.start_ns)),
            i64_col(rows.iter().map(|r| r.end_ns)),
            str_col(rows.iter().map(|r| r.action.as_str())),
            Arc::new(UInt32Array::from_iter_values(
                rows.iter().map(|r| r.cluster),
            )),
            Arc::new(joint),
        ];
        for h in Hypothesis::ALL {
            columns.push(Arc::new(UInt64Array::from_iter_values(
                rows.iter().map(|r| r.confidence.counts()[h.index()]),
            )));
        }
        columns.push(Arc::new(overlap));
        columns.push(Arc::new(distance));
        columns.push(Arc::new(object));
        Ok(RecordBatch::try_new(Self::schema(), columns)?)
    }
    fn from_record_batch(batch: &RecordBatch) -> Result<Vec<Self>> {
        check_version(batch)?;
        let robot = column::<StringArray>(batch, "robot")?;
        let s = column::<Int64Array>(batch, "start_ns")?;
        let e = column::<Int64Array>(batch, "end_ns")?;
        let a = column::<StringArray>(batch, "action")?;
        let c = column::<UInt32Array>(batch, "cluster")?;
        let j = column::<ListArray>(batch, "joint_with")?;
        let names = [
            "confidence_Idle",
            "confidence_Search",
            "confidence_Approach",
            "confidence_Push",
            "confidence_Dock",
        ];
        let mut conf = Vec::new();
        for n in names {
            conf.push(column::<UInt64Array>(batch, n)?);
        }
        // Files written before joint evidence existed have none of its columns.
        let evidence = match batch.column_by_name("joint_overlap_ns") {
            None => None,
            Some(_) => Some((
                column::<ListArray>(batch, "joint_overlap_ns")?,
                column::<ListArray>(batch, "joint_mean_distance_mm")?,
                column::<ListArray>(batch, "joint_object")?,
            )),
        };
        (0..batch.num_rows())
            .map(|i| {
                let jv = j.value(i);
                let jv = jv
                    .as_any()
                    .downcast_ref::<StringArray>()
                    .ok_or(Error::WrongType {
                        column: "joint_with",
                        found: jv.data_type().to_string(),
                    })?;
                let mut counts = [0u64; 5];
                for (k, col) in conf.iter().enumerate() {
                    counts[k] = col.value(i);
                }
                let joint_with: Vec<String> =
                    (0..jv.len()).map(|k| jv.value(k).to_string()).collect();
                let joint = match &evidence {
                    Some((o, d, n)) => joint_evidence(&joint_with, o, d, n, i)?,
                    None => Vec::new(),
                };
                Ok(PlanStep {
                    robot: robot.value(i).to_string(),
                    start_ns: s.value(i),
                    end_ns: e.value(i),
                    action: a.value(i).parse()?,
                    cluster: c.value(i),
                    joint_with,
                    confidence: Confidence::from_counts(counts),
                    joint,
                })
            })
            .collect()
    }
}

/// The plan-step columns of joint evidence: name, item type, nullable items.
const JOINT_EVIDENCE_COLUMNS: [(&str, DataType, bool); 3] = [
    ("joint_overlap_ns", DataType::Int64, false),
    ("joint_mean_distance_mm", DataType::UInt32, false),
    ("joint_object", DataType::Utf8, true),
];

/// The evidence of row `i`'s joint steps, from the three evidence list columns.
fn joint_evidence(
    joint_with: &[String],
    overlap: &ListArray,
    distance: &ListArray,
    object: &ListArray,
    i: usize,
) -> Result<Vec<JointEvidence>> {
    fn items<T: Array + Clone + 'static>(
        list: &ListArray,
        i: usize,
        column: &'static str,
    ) -> Result<T> {
        let v = list.value(i);
        v.as_any()
            .downcast_ref::<T>()
            .cloned()
            .ok_or_else(|| Error::WrongType {
                column,
                found: v.data_type().to_string(),
            })
    }
    let o = items::<Int64Array>(overlap, i, "joint_overlap_ns")?;
    let d = items::<UInt32Array>(distance, i, "joint_mean_distance_mm")?;
    let n = items::<StringArray>(object, i, "joint_object")?;
    if o.len() != joint_with.len() || d.len() != joint_with.len() || n.len() != joint_with.len() {
        return Err(Error::Invalid {
            what: "plan step: joint evidence and joint_with differ in length",
        });
    }
    Ok(joint_with
        .iter()
        .enumerate()
        .map(|(k, robot)| JointEvidence {
            robot: robot.clone(),
            overlap_ns: o.value(k),
            mean_distance_mm: d.value(k),
            object: (!n.is_null(k)).then(|| n.value(k).to_string()),
        })
        .collect())
}
