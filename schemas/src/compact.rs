//! The serde forms of records whose file form needs a self-describing format.
//!
//! Files write observations as JSON; inside the pipeline the same records cross
//! workers and processes through timely, which serializes them with bincode, a format
//! without field names or type tags. Two features of the JSON form do not survive
//! bincode: [`Measurement`] is an internally tagged enum (`"type": "range_bearing"`),
//! which serde can only read with `deserialize_any`, and the absent `Option` fields of
//! [`Observation`] are left out by `skip_serializing_if`, while bincode still expects
//! every field on read. So these types choose their form by
//! [`Serializer::is_human_readable`] (true for JSON, false for bincode): the JSON form
//! is the derived one, byte for byte, and the compact form writes every field, and an
//! enum's variant by index.
//!
//! A type that gains such a feature needs the same treatment; the integration test
//! `wire` sends one value of every type that crosses workers through timely's own
//! serializer.

use serde::ser::SerializeStruct;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::records::{Measurement, Observation};

/// [`Measurement`] in files: tagged by a `type` field.
#[derive(Serialize, Deserialize)]
#[serde(remote = "Measurement", tag = "type", rename_all = "snake_case")]
enum TaggedMeasurement {
    RelativePose { x: f64, y: f64, theta: f64 },
    RangeBearing { range_m: f64, bearing_rad: f64 },
}

/// [`Measurement`] between workers: the variant by index, then its fields.
#[derive(Serialize, Deserialize)]
#[serde(remote = "Measurement")]
enum IndexedMeasurement {
    RelativePose { x: f64, y: f64, theta: f64 },
    RangeBearing { range_m: f64, bearing_rad: f64 },
}

impl Serialize for Measurement {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        if serializer.is_human_readable() {
            TaggedMeasurement::serialize(self, serializer)
        } else {
            IndexedMeasurement::serialize(self, serializer)
        }
    }
}

impl<'de> Deserialize<'de> for Measurement {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        if deserializer.is_human_readable() {
            TaggedMeasurement::deserialize(deserializer)
        } else {
            IndexedMeasurement::deserialize(deserializer)
        }
    }
}

/// Writes what `#[derive(Serialize)]` with `skip_serializing_if = "Option::is_none"`
/// on the options would, in a human-readable format; every field otherwise. The
/// derived `Deserialize` reads both: a field left out is `None` by `#[serde(default)]`.
impl Serialize for Observation {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let every_field = !serializer.is_human_readable();
        let options = [
            self.pose.is_some(),
            self.command.is_some(),
            self.joystick.is_some(),
            self.laser.is_some(),
            self.sonar.is_some(),
        ];
        let len = 3 + options.iter().filter(|&&o| every_field || o).count();
        let mut s = serializer.serialize_struct("Observation", len)?;
        s.serialize_field("robot", &self.robot)?;
        s.serialize_field("t_ns", &self.t_ns)?;
        option_field(&mut s, "pose", &self.pose, every_field)?;
        option_field(&mut s, "command", &self.command, every_field)?;
        option_field(&mut s, "joystick", &self.joystick, every_field)?;
        s.serialize_field("detections", &self.detections)?;
        option_field(&mut s, "laser", &self.laser, every_field)?;
        option_field(&mut s, "sonar", &self.sonar, every_field)?;
        s.end()
    }
}

/// Writes an optional field, or skips it when it is `None` and need not be written.
fn option_field<S: SerializeStruct, T: Serialize>(
    s: &mut S,
    name: &'static str,
    value: &Option<T>,
    every_field: bool,
) -> Result<(), S::Error> {
    if every_field || value.is_some() {
        s.serialize_field(name, value)
    } else {
        s.skip_field(name)
    }
}
