//! Writes a learned plan next to its input data as an MCAP file that Foxglove opens:
//! the input's own channels copied unchanged, plus
//!
//! | topic | schema (JSON) | one message per |
//! |---|---|---|
//! | `/jointplan/scene` | `foxglove.SceneUpdate` | pose time stamp: a sphere and a name per robot, coloured by cluster; sighted boxes as cubes |
//! | `/jointplan/task` | `foxglove.SceneUpdate` | file (once, at the start): base, search and destination areas as flat cubes |
//! | `/jointplan/plan` | `foxglove.Log` | plan step, at its start: "r1 Push 60.0–100.0 s, cluster 2, joint with r2" |
//! | `/jointplan/plan_step` | `jointplan.PlanStep` | plan step, at its start: the step as in `plan.json` |
//!
//! The input's metadata records (the `jointplan.task` map) are copied too, so the
//! result can itself be replayed.
//!
//! The Foxglove schemas are given as JSON Schema holding the fields written here (Foxglove
//! recognises them by name); `jointplan.PlanStep` is documented by its own schema.
//! Entities are in the frame `world` (the odometry frame), z = 0.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use anyhow::Context;
use jointplan_schemas::{Area, ObjectKind, Plan, PlanStep, TaskMap};
use mcap::records::MessageHeader;
use mcap::{WriteOptions, Writer};
use serde_json::{json, Value};

use crate::figures::{FigureInput, Palette};

/// The scene topic (robot poses coloured by cluster, boxes).
pub const SCENE_TOPIC: &str = "/jointplan/scene";
/// The task-map topic.
pub const TASK_TOPIC: &str = "/jointplan/task";
/// The plan steps as log lines.
pub const LOG_TOPIC: &str = "/jointplan/plan";
/// The plan steps as `jointplan.PlanStep` JSON.
pub const STEP_TOPIC: &str = "/jointplan/plan_step";
/// Frame id of every entity.
pub const FRAME: &str = "world";

fn time(t_ns: i64) -> Value {
    let t = t_ns.max(0);
    json!({"sec": t / 1_000_000_000, "nsec": t % 1_000_000_000})
}

fn colour(palette: &Palette, cluster: Option<u32>, alpha: f64) -> Value {
    match cluster {
        Some(c) => {
            let plotters::style::RGBColor(r, g, b) = palette.colour(c);
            json!({"r": f64::from(r) / 255.0, "g": f64::from(g) / 255.0, "b": f64::from(b) / 255.0, "a": alpha})
        }
        None => json!({"r": 0.6, "g": 0.6, "b": 0.6, "a": alpha}),
    }
}

fn pose(x: f64, y: f64, z: f64, theta: f64) -> Value {
    let half = 0.5 * theta;
    json!({
        "position": {"x": x, "y": y, "z": z},
        "orientation": {"x": 0.0, "y": 0.0, "z": half.sin(), "w": half.cos()}
    })
}

/// The primitive arrays of a `foxglove.SceneEntity`; those not drawn are written empty.
const PRIMITIVES: [&str; 8] = [
    "arrows",
    "cubes",
    "spheres",
    "cylinders",
    "lines",
    "triangles",
    "texts",
    "models",
];

/// Adds the primitive arrays an entity lacks, empty.
fn complete(mut entity: Value) -> Value {
    if let Some(o) = entity.as_object_mut() {
        for k in PRIMITIVES {
            o.entry(k).or_insert_with(|| json!([]));
        }
    }
    entity
}

fn number() -> Value {
    json!({"type": "number"})
}

fn object(props: Value) -> Value {
    json!({"type": "object", "properties": props})
}

fn schema_time() -> Value {
    object(
        json!({"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}),
    )
}

fn schema_vec3() -> Value {
    object(json!({"x": number(), "y": number(), "z": number()}))
}

fn schema_pose() -> Value {
    object(json!({
        "position": schema_vec3(),
        "orientation": object(json!({"x": number(), "y": number(), "z": number(), "w": number()}))
    }))
}

fn schema_colour() -> Value {
    object(json!({"r": number(), "g": number(), "b": number(), "a": number()}))
}

/// JSON Schema of `foxglove.SceneUpdate`, with the fields this writer uses.
pub fn scene_update_schema() -> Value {
    let shape =
        object(json!({"pose": schema_pose(), "size": schema_vec3(), "color": schema_colour()}));
    let text = object(json!({
        "pose": schema_pose(), "billboard": {"type": "boolean"}, "font_size": number(),
        "scale_invariant": {"type": "boolean"}, "color": schema_colour(), "text": {"type": "string"}
    }));
    let kv = object(json!({"key": {"type": "string"}, "value": {"type": "string"}}));
    let entity = object(json!({
        "timestamp": schema_time(),
        "frame_id": {"type": "string"},
        "id": {"type": "string"},
        "lifetime": schema_time(),
        "frame_locked": {"type": "boolean"},
        "metadata": {"type": "array", "items": kv},
        "cubes": {"type": "array", "items": shape.clone()},
        "spheres": {"type": "array", "items": shape},
        "texts": {"type": "array", "items": text},
        "arrows": {"type": "array"},
        "cylinders": {"type": "array"},
        "lines": {"type": "array"},
        "triangles": {"type": "array"},
        "models": {"type": "array"}
    }));
    let deletion = object(
        json!({"timestamp": schema_time(), "type": {"type": "integer"}, "id": {"type": "string"}}),
    );
    let mut s = object(json!({
        "deletions": {"type": "array", "items": deletion},
        "entities": {"type": "array", "items": entity}
    }));
    s["title"] = json!("foxglove.SceneUpdate");
    s["description"] = json!("An update to the entities displayed in a 3D scene");
    s
}

/// JSON Schema of `foxglove.Log`.
pub fn log_schema() -> Value {
    let mut s = object(json!({
        "timestamp": schema_time(),
        "level": {"type": "integer", "description": "0 unknown, 1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
        "message": {"type": "string"},
        "name": {"type": "string"},
        "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0}
    }));
    s["title"] = json!("foxglove.Log");
    s["description"] = json!("A log message");
    s
}

/// JSON Schema of `jointplan.PlanStep`: one step as in `plan.json`.
pub fn plan_step_schema() -> Value {
    let count = json!({"type": "integer", "minimum": 0});
    let mut s = object(json!({
        "robot": {"type": "string", "description": "robot id"},
        "start_ns": {"type": "integer", "description": "start, ns since the Unix epoch (inclusive)"},
        "end_ns": {"type": "integer", "description": "end, ns: the next step's start or the last observation"},
        "action": {"enum": ["Idle", "Search", "Approach", "Push", "Dock"]},
        "cluster": {"type": "integer", "minimum": 0, "description": "spatio-temporal cluster id"},
        "joint_with": {"type": "array", "items": {"type": "string"}, "description": "robots this step is a joint action with: same cluster, overlapping in time, physically coupled"},
        "confidence": object(json!({"Idle": count, "Search": count, "Approach": count, "Push": count, "Dock": count}))
    }));
    s["title"] = json!("jointplan.PlanStep");
    s["description"] = json!("One step of one robot's learned joint action plan");
    s["required"] = json!([
        "robot",
        "start_ns",
        "end_ns",
        "action",
        "cluster",
        "joint_with"
    ]);
    s
}

fn area_cube(area: &Area, rgb: (f64, f64, f64)) -> Value {
    let (cx, cy) = area.centre();
    json!({
        "pose": pose(cx, cy, -0.01, 0.0),
        "size": {"x": (area.x_max - area.x_min).abs(), "y": (area.y_max - area.y_min).abs(), "z": 0.02},
        "color": {"r": rgb.0, "g": rgb.1, "b": rgb.2, "a": 0.35}
    })
}

fn label(x: f64, y: f64, text: String) -> Value {
    json!({
        "pose": pose(x, y, 0.45, 0.0), "billboard": true, "font_size": 14.0,
        "scale_invariant": true, "color": {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0}, "text": text
    })
}

/// The task map as one scene update at `t_ns`.
pub fn task_scene(task: &TaskMap, t_ns: i64) -> Value {
    let areas = [
        ("base", &task.base, (0.45, 0.8, 0.45)),
        ("search", &task.search, (0.55, 0.65, 0.9)),
        ("destination", &task.destination, (0.98, 0.72, 0.4)),
    ];
    let entities: Vec<Value> = areas
        .iter()
        .map(|(name, a, rgb)| {
            let (cx, cy) = a.centre();
            complete(json!({
                "timestamp": time(t_ns), "frame_id": FRAME, "id": format!("area/{name}"),
                "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": false,
                "metadata": [{"key": "area", "value": name}],
                "cubes": [area_cube(a, *rgb)], "spheres": [],
                "texts": [label(cx, cy, name.to_string())]
            }))
        })
        .collect();
    json!({"deletions": [], "entities": entities})
}

/// One log line describing a step.
pub fn step_message(plan: &Plan, step: &PlanStep) -> String {
    let secs = |t: i64| (t - plan.start_ns) as f64 * 1e-9;
    let joint = if step.joint_with.is_empty() {
        String::new()
    } else {
        format!(", joint with {}", step.joint_with.join(", "))
    };
    format!(
        "{} {} {:.1}–{:.1} s, cluster {}{joint}",
        step.robot,
        step.action.as_str(),
        secs(step.start_ns),
        secs(step.end_ns),
        step.cluster
    )
}

/// Scene updates, one per pose time stamp: every robot posed then, and boxes sighted
/// then. Returned in time order as `(t_ns, message)`.
pub fn pose_scenes(input: &FigureInput<'_>) -> Vec<(i64, Value)> {
    let palette = Palette::of_plan(input.plan);
    let clusters: std::collections::HashMap<(&str, i64), u32> = input
        .assignments
        .iter()
        .map(|a| ((a.entity.as_str(), a.t_ns), a.cluster))
        .collect();
    let mut by_time: BTreeMap<i64, Vec<Value>> = BTreeMap::new();
    for p in input.poses {
        let cluster = clusters
            .get(&(p.robot.as_str(), p.t_ns))
            .copied()
            .or_else(|| input.plan.action_at(&p.robot, p.t_ns).map(|s| s.cluster));
        let action = input
            .plan
            .action_at(&p.robot, p.t_ns)
            .map_or("-", |s| s.action.as_str());
        let cluster_text = cluster.map_or("none".to_string(), |c| c.to_string());
        by_time.entry(p.t_ns).or_default().push(complete(json!({
            "timestamp": time(p.t_ns), "frame_id": FRAME, "id": format!("robot/{}", p.robot),
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": false,
            "metadata": [
                {"key": "robot", "value": p.robot},
                {"key": "cluster", "value": cluster_text},
                {"key": "action", "value": action}
            ],
            "cubes": [],
            "spheres": [{"pose": pose(p.x, p.y, 0.15, p.theta), "size": {"x": 0.3, "y": 0.3, "z": 0.3}, "color": colour(&palette, cluster, 1.0)}],
            "texts": [label(p.x, p.y, format!("{} {} c{}", p.robot, action, cluster_text))]
        })));
    }
    for b in input
        .percepts
        .iter()
        .filter(|p| p.kind == ObjectKind::Box && p.in_view)
    {
        let cluster = clusters.get(&(b.object_id.as_str(), b.t_ns)).copied();
        by_time.entry(b.t_ns).or_default().push(complete(json!({
            "timestamp": time(b.t_ns), "frame_id": FRAME, "id": format!("box/{}", b.object_id),
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": false,
            "metadata": [{"key": "box", "value": b.object_id}, {"key": "seen_by", "value": b.robot}],
            "cubes": [{"pose": pose(b.x, b.y, 0.1, 0.0), "size": {"x": 0.25, "y": 0.25, "z": 0.2}, "color": colour(&palette, cluster, 0.9)}],
        })));
    }
    by_time
        .into_iter()
        .map(|(t, entities)| (t, json!({"deletions": [], "entities": entities})))
        .collect()
}

/// What [`write_mcap`] wrote: messages per topic (input topics included).
pub type WrittenCounts = BTreeMap<String, u64>;

/// Writes `out`: the MCAP `input` (if given) copied message by message, then the plan
/// channels. Returns the message count per topic.
pub fn write_mcap(
    out: &Path,
    input_mcap: Option<&Path>,
    figure: &FigureInput<'_>,
) -> anyhow::Result<WrittenCounts> {
    let file = File::create(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut writer: Writer<BufWriter<File>> = WriteOptions::new()
        .profile("")
        .library(concat!("jointplan/", env!("CARGO_PKG_VERSION")))
        .compression(Some(mcap::Compression::Zstd))
        .compression_threads(0)
        .create(BufWriter::new(file))
        .with_context(|| format!("cannot write {}", out.display()))?;
    let mut counts = WrittenCounts::new();
    if let Some(input) = input_mcap {
        let bytes =
            std::fs::read(input).with_context(|| format!("cannot read {}", input.display()))?;
        let stream = mcap::MessageStream::new(&bytes)
            .with_context(|| format!("cannot read {}", input.display()))?;
        for message in stream {
            // Copy what reads; a damaged tail was already reported by the replay.
            let Ok(message) = message else { break };
            writer
                .write(&message)
                .with_context(|| format!("cannot write {}", out.display()))?;
            *counts.entry(message.channel.topic.clone()).or_default() += 1;
        }
        // Metadata records (the task map among them) keep the file a jointplan input.
        if let Ok(records) = mcap::read::LinearReader::new(&bytes) {
            for record in records {
                let Ok(record) = record else { break };
                if let mcap::records::Record::Metadata(m) = record {
                    writer
                        .write_metadata(&m)
                        .with_context(|| format!("cannot write {}", out.display()))?;
                }
            }
        }
    }
    let err = || format!("cannot write {}", out.display());
    let json_schema = |w: &mut Writer<BufWriter<File>>, name: &str, schema: Value| {
        w.add_schema(name, "jsonschema", schema.to_string().as_bytes())
    };
    let scene_schema = json_schema(&mut writer, "foxglove.SceneUpdate", scene_update_schema())
        .with_context(err)?;
    let log_schema_id = json_schema(&mut writer, "foxglove.Log", log_schema()).with_context(err)?;
    let step_schema =
        json_schema(&mut writer, "jointplan.PlanStep", plan_step_schema()).with_context(err)?;
    let meta = BTreeMap::new();
    let mut put = |w: &mut Writer<BufWriter<File>>,
                   channel: u16,
                   topic: &str,
                   t_ns: i64,
                   body: &[u8]|
     -> anyhow::Result<()> {
        let n = counts.entry(topic.to_string()).or_default();
        let t = u64::try_from(t_ns).unwrap_or(0);
        w.write_to_known_channel(
            &MessageHeader {
                channel_id: channel,
                sequence: u32::try_from(*n).unwrap_or(u32::MAX),
                log_time: t,
                publish_time: t,
            },
            body,
        )
        .with_context(err)?;
        *n += 1;
        Ok(())
    };
    let plan = figure.plan;
    let start_ns = figure
        .poses
        .iter()
        .map(|p| p.t_ns)
        .min()
        .unwrap_or(plan.start_ns);
    if let Some(task) = figure.task {
        let ch = writer
            .add_channel(scene_schema, TASK_TOPIC, "json", &meta)
            .with_context(err)?;
        let body = task_scene(task, start_ns).to_string();
        put(&mut writer, ch, TASK_TOPIC, start_ns, body.as_bytes())?;
    }
    let scenes = pose_scenes(figure);
    if !scenes.is_empty() {
        let ch = writer
            .add_channel(scene_schema, SCENE_TOPIC, "json", &meta)
            .with_context(err)?;
        for (t, scene) in scenes {
            put(
                &mut writer,
                ch,
                SCENE_TOPIC,
                t,
                scene.to_string().as_bytes(),
            )?;
        }
    }
    if !plan.steps.is_empty() {
        let log = writer
            .add_channel(log_schema_id, LOG_TOPIC, "json", &meta)
            .with_context(err)?;
        let steps = writer
            .add_channel(step_schema, STEP_TOPIC, "json", &meta)
            .with_context(err)?;
        let mut ordered: Vec<&PlanStep> = plan.steps.iter().collect();
        ordered.sort_by_key(|s| (s.start_ns, s.robot.clone()));
        for s in ordered {
            let line = json!({
                "timestamp": time(s.start_ns), "level": 2, "message": step_message(plan, s),
                "name": format!("jointplan/{}", s.robot), "file": "", "line": 0
            });
            put(
                &mut writer,
                log,
                LOG_TOPIC,
                s.start_ns,
                line.to_string().as_bytes(),
            )?;
            let body = serde_json::to_vec(s)?;
            put(&mut writer, steps, STEP_TOPIC, s.start_ns, &body)?;
        }
    }
    writer.finish().with_context(err)?;
    writer
        .into_inner()
        .into_inner()
        .map_err(|e| e.into_error())
        .with_context(err)?;
    Ok(counts)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests may unwrap")]
mod tests {
    use super::*;
    use jointplan_schemas::{Confidence, Hypothesis, PoseRecord};

    const T0: i64 = 1_262_304_000_000_000_000;

    #[test]
    fn writes_scene_log_and_steps_that_read_back() {
        let mut plan = Plan::empty();
        plan.steps = vec![PlanStep {
            robot: "r1".into(),
            start_ns: T0,
            end_ns: T0 + 3_000_000_000,
            action: Hypothesis::Search,
            cluster: 1,
            joint_with: vec![],
            confidence: Confidence::default(),
            joint: vec![],
        }];
        plan.refresh_summary();
        let poses: Vec<PoseRecord> = (0..4)
            .map(|k| PoseRecord {
                robot: "r1".into(),
                t_ns: T0 + k * 1_000_000_000,
                x: k as f64,
                y: 0.0,
                theta: 0.0,
                v: 0.0,
                omega: 0.0,
            })
            .collect();
        let task = TaskMap {
            base: Area {
                name: "base".into(),
                x_min: 0.0,
                y_min: 0.0,
                x_max: 1.0,
                y_max: 1.0,
            },
            search: Area {
                name: "search".into(),
                x_min: 2.0,
                y_min: 0.0,
                x_max: 4.0,
                y_max: 2.0,
            },
            destination: Area {
                name: "destination".into(),
                x_min: 5.0,
                y_min: 0.0,
                x_max: 6.0,
                y_max: 1.0,
            },
            bounds: Area {
                name: "bounds".into(),
                x_min: 0.0,
                y_min: 0.0,
                x_max: 6.0,
                y_max: 2.0,
            },
        };
        let input = FigureInput {
            poses: &poses,
            task: Some(&task),
            ..FigureInput::of_plan(&plan)
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.mcap");
        let counts = write_mcap(&path, None, &input).unwrap();
        assert_eq!(counts[SCENE_TOPIC], 4);
        assert_eq!(counts[TASK_TOPIC], 1);
        assert_eq!(counts[LOG_TOPIC], 1);
        assert_eq!(counts[STEP_TOPIC], 1);
        let bytes = std::fs::read(&path).unwrap();
        let mut seen: BTreeMap<String, (String, u64)> = BTreeMap::new();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            let v: Value = serde_json::from_slice(&m.data).unwrap();
            let schema = m.channel.schema.as_ref().unwrap().name.clone();
            if schema == "foxglove.SceneUpdate" && m.channel.topic == SCENE_TOPIC {
                let e = &v["entities"][0];
                assert_eq!(e["id"], "robot/r1");
                for k in PRIMITIVES {
                    assert!(e[k].is_array(), "{k}");
                }
                assert_eq!(
                    e["spheres"][0]["color"],
                    colour(&Palette::of_plan(&plan), Some(1), 1.0)
                );
            }
            if schema == "jointplan.PlanStep" {
                let s: PlanStep = serde_json::from_value(v.clone()).unwrap();
                assert_eq!(s, plan.steps[0]);
            }
            if schema == "foxglove.Log" {
                assert_eq!(v["message"], "r1 Search 0.0–3.0 s, cluster 1");
            }
            seen.entry(m.channel.topic.clone()).or_insert((schema, 0)).1 += 1;
        }
        assert_eq!(seen[SCENE_TOPIC], ("foxglove.SceneUpdate".into(), 4));
        assert_eq!(seen[TASK_TOPIC], ("foxglove.SceneUpdate".into(), 1));
        assert_eq!(seen[LOG_TOPIC], ("foxglove.Log".into(), 1));
    }

    #[test]
    fn copies_input_messages_and_task_metadata() {
        use jointplan_io::mcap::McapObservationWriter;
        use jointplan_schemas::Observation;
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("in.mcap");
        let area = |name: &str| Area {
            name: name.into(),
            x_min: 0.0,
            y_min: 0.0,
            x_max: 1.0,
            y_max: 1.0,
        };
        let task = TaskMap {
            base: area("base"),
            search: area("search"),
            destination: area("destination"),
            bounds: area("bounds"),
        };
        let mut w = McapObservationWriter::create(&input, Some(&task)).unwrap();
        for k in 0..3 {
            w.write(&Observation::new("r1", T0 + k)).unwrap();
        }
        w.finish().unwrap();
        let plan = Plan::empty();
        let figure = FigureInput::of_plan(&plan);
        let out = dir.path().join("out.mcap");
        let counts = write_mcap(&out, Some(&input), &figure).unwrap();
        assert_eq!(counts["/robots/r1/observation"], 3);
        let source =
            jointplan_io::open_observations(&out, &jointplan_io::ReadOptions::all()).unwrap();
        assert_eq!(source.task(), Some(&task));
    }
}
