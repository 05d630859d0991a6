//! Writes a learned plan next to its input data as an MCAP file that Foxglove opens:
//! the input's own channels copied unchanged, plus
//!
//! | topic | schema | one message per |
//! |---|---|---|
//! | `/jointplan/scene` | `foxglove.SceneUpdate` (protobuf) | pose time stamp: a sphere and a name per robot, coloured by cluster; sighted boxes as cubes |
//! | `/jointplan/task` | `foxglove.SceneUpdate` (protobuf) | file (once, at the start): base, search and destination areas as flat cubes |
//! | `/jointplan/plan` | `foxglove.Log` (protobuf) | plan step, at its start: "r1 Push 60.0–100.0 s, cluster 2, joint with r2" |
//! | `/jointplan/plan_step` | `jointplan.PlanStep` (JSON) | plan step, at its start: the step as in `plan.json` |
//!
//! The input's metadata records (the `jointplan.task` map) are copied too, so the
//! result can itself be replayed.
//!
//! The Foxglove channels carry the `foxglove` crate's own message types, encoded as
//! protobuf with the official schemas (the encoding Foxglove reads natively);
//! `jointplan.PlanStep` is JSON with its own JSON Schema. Entities are in the frame
//! `world` (the odometry frame), z = 0.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use anyhow::Context;
use foxglove::messages::{CubePrimitive, Log, SceneEntity, SceneUpdate};
use foxglove::Encode;
use jointplan_app::viewers::scene::{
    colour, entity, metadata, plan_step_schema, pose, robot_entity, scene, step_log, task_scene,
    vector, LOG_TOPIC, SCENE_TOPIC, STEP_TOPIC, TASK_TOPIC,
};
use jointplan_schemas::{ObjectKind, PlanStep};
use mcap::records::MessageHeader;
use mcap::{WriteOptions, Writer};

use crate::figures::{FigureInput, Palette};

/// Scene updates, one per pose time stamp: every robot posed then, and boxes sighted
/// then. Returned in time order as `(t_ns, message)`.
pub fn pose_scenes(input: &FigureInput<'_>) -> Vec<(i64, SceneUpdate)> {
    let palette = Palette::of_plan(input.plan);
    let clusters: std::collections::HashMap<(&str, i64), u32> = input
        .assignments
        .iter()
        .map(|a| ((a.entity.as_str(), a.t_ns), a.cluster))
        .collect();
    let mut by_time: BTreeMap<i64, Vec<SceneEntity>> = BTreeMap::new();
    for p in input.poses {
        let cluster = clusters
            .get(&(p.robot.as_str(), p.t_ns))
            .copied()
            .or_else(|| input.plan.action_at(&p.robot, p.t_ns).map(|s| s.cluster));
        let action = input
            .plan
            .action_at(&p.robot, p.t_ns)
            .map_or("-", |s| s.action.as_str());
        by_time.entry(p.t_ns).or_default().push(robot_entity(
            &p.robot,
            p.t_ns,
            (p.x, p.y, p.theta),
            cluster.map(|c| palette.rgb(c)),
            cluster,
            action,
        ));
    }
    for b in input
        .percepts
        .iter()
        .filter(|p| p.kind == ObjectKind::Box && p.in_view)
    {
        let cluster = clusters.get(&(b.object_id.as_str(), b.t_ns)).copied();
        let pairs = [("box", b.object_id.as_str()), ("seen_by", b.robot.as_str())];
        by_time.entry(b.t_ns).or_default().push(SceneEntity {
            cubes: vec![CubePrimitive {
                pose: pose(b.x, b.y, 0.1, 0.0),
                size: vector(0.25, 0.25, 0.2),
                color: colour(cluster.map(|c| palette.rgb(c)), 0.9),
            }],
            ..entity(b.t_ns, format!("box/{}", b.object_id), metadata(pairs))
        });
    }
    by_time
        .into_iter()
        .map(|(t, entities)| (t, scene(entities)))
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
    let scene_schema = add_schema::<SceneUpdate>(&mut writer).with_context(err)?;
    let log_schema = add_schema::<Log>(&mut writer).with_context(err)?;
    let step_schema = writer
        .add_schema(
            "jointplan.PlanStep",
            "jsonschema",
            plan_step_schema().to_string().as_bytes(),
        )
        .with_context(err)?;
    let meta = BTreeMap::new();
    let protobuf = SceneUpdate::get_message_encoding();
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
            .add_channel(scene_schema, TASK_TOPIC, &protobuf, &meta)
            .with_context(err)?;
        let body = encode(&task_scene(task, start_ns))?;
        put(&mut writer, ch, TASK_TOPIC, start_ns, &body)?;
    }
    let scenes = pose_scenes(figure);
    if !scenes.is_empty() {
        let ch = writer
            .add_channel(scene_schema, SCENE_TOPIC, &protobuf, &meta)
            .with_context(err)?;
        for (t, scene) in scenes {
            put(&mut writer, ch, SCENE_TOPIC, t, &encode(&scene)?)?;
        }
    }
    if !plan.steps.is_empty() {
        let log = writer
            .add_channel(log_schema, LOG_TOPIC, &protobuf, &meta)
            .with_context(err)?;
        let steps = writer
            .add_channel(step_schema, STEP_TOPIC, "json", &meta)
            .with_context(err)?;
        let mut ordered: Vec<&PlanStep> = plan.steps.iter().collect();
        ordered.sort_by_key(|s| (s.start_ns, s.robot.clone()));
        for s in ordered {
            let line = encode(&step_log(plan, s))?;
            put(&mut writer, log, LOG_TOPIC, s.start_ns, &line)?;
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

/// Adds the official schema of a Foxglove message type, as the `foxglove` crate gives
/// it (a protobuf file descriptor set).
fn add_schema<M: Encode>(writer: &mut Writer<BufWriter<File>>) -> anyhow::Result<u16> {
    let schema = M::get_schema().context("the foxglove crate gives no schema")?;
    Ok(writer.add_schema(&schema.name, &schema.encoding, &schema.data)?)
}

/// A Foxglove message's bytes in its own encoding.
fn encode<M: Encode>(message: &M) -> anyhow::Result<Vec<u8>> {
    let mut body = Vec::with_capacity(message.encoded_len().unwrap_or(256));
    message
        .encode(&mut body)
        .map_err(|e| anyhow::anyhow!("cannot encode a Foxglove message: {e}"))?;
    Ok(body)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests may unwrap")]
mod tests {
    use super::*;
    use foxglove::messages::log;
    use foxglove::Decode;
    use jointplan_app::viewers::scene::{time, FRAME};
    use jointplan_schemas::{Area, Plan, TaskMap};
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
            let schema = m.channel.schema.as_ref().unwrap();
            let name = schema.name.clone();
            match name.as_str() {
                "foxglove.SceneUpdate" | "foxglove.Log" => {
                    assert_eq!(schema.encoding, "protobuf");
                    assert_eq!(m.channel.message_encoding, "protobuf");
                }
                _ => assert_eq!(m.channel.message_encoding, "json"),
            }
            if name == "foxglove.SceneUpdate" && m.channel.topic == SCENE_TOPIC {
                let scene = SceneUpdate::decode(&m.data[..]).unwrap();
                let e = &scene.entities[0];
                assert_eq!(e.id, "robot/r1");
                assert_eq!(e.frame_id, FRAME);
                assert_eq!(
                    e.spheres[0].color,
                    colour(Some(Palette::of_plan(&plan).rgb(1)), 1.0)
                );
            }
            if name == "jointplan.PlanStep" {
                let s: PlanStep = serde_json::from_slice(&m.data).unwrap();
                assert_eq!(s, plan.steps[0]);
            }
            if name == "foxglove.Log" {
                let line = Log::decode(&m.data[..]).unwrap();
                assert_eq!(line.message, "r1 Search 0.0–3.0 s, cluster 1");
                assert_eq!(line.level, log::Level::Info as i32);
                assert_eq!(line.timestamp, Some(time(T0)));
            }
            seen.entry(m.channel.topic.clone()).or_insert((name, 0)).1 += 1;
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
