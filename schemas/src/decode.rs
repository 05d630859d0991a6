//! Sans-I/O decoding of observation messages, and their JSON Schema.
//!
//! [`observation_from_json`] turns one message's bytes into a checked [`Observation`]
//! or a [`RejectReason`]: bytes that are not JSON of the right shape, a detection of an
//! unknown object kind, or a non-finite number. It never panics on input.

use serde::Deserialize;

use crate::records::{Command, Detection, Joystick, Measurement, ObjectKind, Observation, Pose2};
use crate::reject::RejectReason;

/// Message encoding used for observation channels.
pub const OBSERVATION_ENCODING: &str = "json";
/// Schema name of observation channels.
pub const OBSERVATION_SCHEMA_NAME: &str = "jointplan.Observation";
/// Schema encoding of observation channels.
pub const OBSERVATION_SCHEMA_ENCODING: &str = "jsonschema";

/// JSON Schema of an [`Observation`] message, as stored in MCAP files so that
/// viewers such as Foxglove can show the fields.
pub const OBSERVATION_JSON_SCHEMA: &str = r##"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "jointplan.Observation",
  "description": "One timestamped observation of one robot. Times are integer nanoseconds since the Unix epoch.",
  "type": "object",
  "required": ["robot", "t_ns", "detections"],
  "properties": {
    "robot": {"type": "string"},
    "t_ns": {"type": "integer"},
    "pose": {"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "theta": {"type": "number"}}},
    "command": {"type": "object", "properties": {"v": {"type": "number"}, "omega": {"type": "number"}}},
    "joystick": {"type": "object", "properties": {"forward": {"type": "number"}, "turn": {"type": "number"}}},
    "detections": {"type": "array", "items": {"type": "object",
      "required": ["object_id", "kind", "measurement"],
      "properties": {
        "object_id": {"type": "string"},
        "kind": {"enum": ["box", "robot", "landmark", "base", "other"]},
        "measurement": {"oneOf": [
          {"type": "object", "properties": {"type": {"const": "relative_pose"}, "x": {"type": "number"}, "y": {"type": "number"}, "theta": {"type": "number"}}},
          {"type": "object", "properties": {"type": {"const": "range_bearing"}, "range_m": {"type": "number"}, "bearing_rad": {"type": "number"}}}
        ]}
      }}},
    "laser": {"type": "array", "items": {"type": "number"}},
    "sonar": {"type": "array", "items": {"type": "number"}}
  }
}"##;

#[derive(Deserialize)]
struct WireDetection {
    object_id: String,
    kind: String,
    measurement: Measurement,
}

#[derive(Deserialize)]
struct WireObservation {
    robot: String,
    t_ns: i64,
    #[serde(default)]
    pose: Option<Pose2>,
    #[serde(default)]
    command: Option<Command>,
    #[serde(default)]
    joystick: Option<Joystick>,
    #[serde(default)]
    detections: Vec<WireDetection>,
    #[serde(default)]
    laser: Option<Vec<Option<f32>>>,
    #[serde(default)]
    sonar: Option<Vec<Option<f32>>>,
}

/// Decodes one JSON observation message and checks it.
///
/// JSON has no infinity: a laser or sonar `null` is read as "no return" (+inf).
pub fn observation_from_json(bytes: &[u8]) -> Result<Observation, RejectReason> {
    let wire: WireObservation = serde_json::from_slice(bytes).map_err(|_| RejectReason::Decode)?;
    let mut detections = Vec::with_capacity(wire.detections.len());
    for d in wire.detections {
        let kind = d
            .kind
            .parse::<ObjectKind>()
            .map_err(|_| RejectReason::UnknownObjectKind {
                kind: d.kind.clone(),
            })?;
        detections.push(Detection {
            object_id: d.object_id,
            kind,
            measurement: d.measurement,
        });
    }
    let ranges = |v: Option<Vec<Option<f32>>>| {
        v.map(|v| v.into_iter().map(|r| r.unwrap_or(f32::INFINITY)).collect())
    };
    let obs = Observation {
        robot: wire.robot,
        t_ns: wire.t_ns,
        pose: wire.pose,
        command: wire.command,
        joystick: wire.joystick,
        detections,
        laser: ranges(wire.laser),
        sonar: ranges(wire.sonar),
    };
    check(&obs)?;
    Ok(obs)
}

/// Checks an already-typed observation: every number finite.
pub fn check(obs: &Observation) -> Result<(), RejectReason> {
    match obs.first_non_finite() {
        Some(field) => Err(RejectReason::NonFinite {
            field: field.to_string(),
        }),
        None => Ok(()),
    }
}

/// Encodes an observation as a JSON message (infinite ranges become `null`).
pub fn observation_to_json(obs: &Observation) -> Vec<u8> {
    // serde_json writes non-finite floats as null, which `observation_from_json` reads
    // back as +inf for ranges; poses and commands are checked finite before writing.
    serde_json::to_vec(obs).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_garbage_and_unknown_kinds() {
        assert_eq!(
            observation_from_json(b"{not json"),
            Err(RejectReason::Decode)
        );
        let msg = br#"{"robot":"r1","t_ns":5,"detections":[{"object_id":"b","kind":"ufo","measurement":{"type":"range_bearing","range_m":1.0,"bearing_rad":0.0}}]}"#;
        assert_eq!(
            observation_from_json(msg),
            Err(RejectReason::UnknownObjectKind { kind: "ufo".into() })
        );
    }

    #[test]
    fn infinite_ranges_round_trip_as_null() {
        let mut o = Observation::new("r1", 7);
        o.laser = Some(vec![1.0, f32::INFINITY]);
        let bytes = observation_to_json(&o);
        assert!(String::from_utf8_lossy(&bytes).contains("null"));
        assert_eq!(observation_from_json(&bytes).unwrap(), o);
    }

    #[test]
    fn observation_json_is_pinned() {
        // The JSON of MCAP observation channels: absent options left out, each
        // measurement tagged with its `type`. Files written before must still read.
        let mut o = Observation::new("r1", 7);
        o.pose = Some(Pose2::new(1.0, 2.0, 0.5));
        o.detections = vec![
            Detection {
                object_id: "box1".into(),
                kind: ObjectKind::Box,
                measurement: Measurement::RangeBearing {
                    range_m: 1.5,
                    bearing_rad: -0.25,
                },
            },
            Detection {
                object_id: "r2".into(),
                kind: ObjectKind::Robot,
                measurement: Measurement::RelativePose {
                    x: 1.0,
                    y: 0.0,
                    theta: 3.0,
                },
            },
        ];
        o.laser = Some(vec![1.0, f32::INFINITY]);
        let json = r#"{"robot":"r1","t_ns":7,"pose":{"x":1.0,"y":2.0,"theta":0.5},"detections":[{"object_id":"box1","kind":"box","measurement":{"type":"range_bearing","range_m":1.5,"bearing_rad":-0.25}},{"object_id":"r2","kind":"robot","measurement":{"type":"relative_pose","x":1.0,"y":0.0,"theta":3.0}}],"laser":[1.0,null]}"#;
        assert_eq!(String::from_utf8_lossy(&observation_to_json(&o)), json);
        assert_eq!(observation_from_json(json.as_bytes()).unwrap(), o);
        let mut all = o.clone();
        all.command = Some(Command {
            v: 0.5,
            omega: -0.125,
        });
        all.joystick = Some(Joystick {
            forward: 1.0,
            turn: 0.0,
        });
        all.sonar = Some(vec![2.0]);
        let json = r#"{"robot":"r1","t_ns":7,"pose":{"x":1.0,"y":2.0,"theta":0.5},"command":{"v":0.5,"omega":-0.125},"joystick":{"forward":1.0,"turn":0.0},"detections":[{"object_id":"box1","kind":"box","measurement":{"type":"range_bearing","range_m":1.5,"bearing_rad":-0.25}},{"object_id":"r2","kind":"robot","measurement":{"type":"relative_pose","x":1.0,"y":0.0,"theta":3.0}}],"laser":[1.0,null],"sonar":[2.0]}"#;
        assert_eq!(String::from_utf8_lossy(&observation_to_json(&all)), json);
        assert_eq!(observation_from_json(json.as_bytes()).unwrap(), all);
    }

    #[test]
    fn schema_is_valid_json() {
        let v: serde_json::Value = serde_json::from_str(OBSERVATION_JSON_SCHEMA).unwrap();
        assert_eq!(v["title"], "jointplan.Observation");
    }
}
