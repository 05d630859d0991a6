//! The live Foxglove server: the `foxglove` crate's WebSocket server with the
//! channels `--mcap-out` writes, fed by the [`Hub`] as the plan changes.
//!
//! | topic | schema | a message per |
//! |---|---|---|
//! | `/jointplan/task` | `foxglove.SceneUpdate` | the task map (sent to each subscriber) |
//! | `/jointplan/scene` | `foxglove.SceneUpdate` | accepted pose: the robot, coloured by its step's cluster |
//! | `/jointplan/plan` | `foxglove.Log` | step added by a revision |
//! | `/jointplan/plan_step` | `jointplan.PlanStep` (JSON) | step added or retracted by a revision (`seq`, `retracted`) |
//! | `/robots/<robot>/observation` | `jointplan.Observation` (JSON) | accepted observation |
//!
//! The protocol keeps no history, so a client that subscribes late is sent the
//! current state on that channel first (the [`ServerListener::on_subscribe`] hook,
//! logging to that client's sink alone): the task map, each robot's latest scene
//! entity, the plan's steps, each robot's latest observation. Messages carry event
//! time as their log time, so Foxglove's timeline is the demonstration's.
//!
//! The server listens on an ephemeral loopback port behind the [`Gate`], which
//! checks the token and bounds each client's queue in bytes.

use std::collections::{BTreeMap, HashMap};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex, MutexGuard, Weak};

use anyhow::Context as _;
use foxglove::messages::{Log, SceneEntity, SceneUpdate};
use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{
    Channel, Context, PartialMetadata, RawChannel, Schema, SinkId, WebSocketServerHandle,
};
use jointplan_schemas::live::RevisionMessage;
use jointplan_schemas::{Observation, Plan, PlanStep};
use serde_json::json;

use super::access::Access;
use super::gate::{Gate, GateStats};
use super::hub::{Follower, Hub, View};
use super::scene::{
    plan_step_schema, robot_entity, scene, step_log, task_scene, LOG_TOPIC, PALETTE, SCENE_TOPIC,
    STEP_TOPIC, TASK_TOPIC,
};

/// The topic of one robot's observations.
pub fn observation_topic(robot: &str) -> String {
    format!("/robots/{robot}/observation")
}

fn meta(t_ns: i64) -> PartialMetadata {
    PartialMetadata {
        log_time: Some(u64::try_from(t_ns).unwrap_or(0)),
    }
}

/// A cluster's colour on the live server: by id, as clusters come and go.
fn cluster_rgb(cluster: u32) -> (u8, u8, u8) {
    PALETTE[cluster as usize % PALETTE.len()]
}

/// A step as `jointplan.PlanStep` JSON, with the revision that added or retracted it.
fn step_json(step: &PlanStep, seq: u64, retracted: bool) -> Vec<u8> {
    let mut v = serde_json::to_value(step).unwrap_or_else(|_| json!({}));
    v["seq"] = json!(seq);
    v["retracted"] = json!(retracted);
    serde_json::to_vec(&v).unwrap_or_default()
}

/// The channels, and the latest of each robot that a late subscriber is sent.
struct Channels {
    ctx: Arc<Context>,
    task: Channel<SceneUpdate>,
    scene: Channel<SceneUpdate>,
    log: Channel<Log>,
    step: Arc<RawChannel>,
    latest: Mutex<Latest>,
}

#[derive(Default)]
struct Latest {
    /// Each robot's latest pose, `(t_ns, (x, y, θ))`: its scene entity is built when
    /// somebody wants it.
    poses: BTreeMap<String, (i64, (f64, f64, f64))>,
    /// Each robot's latest observation and its channel.
    observations: HashMap<String, (Observation, Arc<RawChannel>)>,
}

/// The step of `robot` at `t_ns`: the last to start at or before it, even one that
/// has ended (the plan trails the input, so a robot's newest pose is drawn with its
/// newest step). Steps are sorted by robot, then start.
fn step_at<'a>(plan: &'a Plan, robot: &str, t_ns: i64) -> Option<&'a PlanStep> {
    let steps = &plan.steps;
    let from = steps.partition_point(|s| s.robot.as_str() < robot);
    let to =
        from + steps[from..].partition_point(|s| s.robot.as_str() == robot && s.start_ns <= t_ns);
    (to > from).then(|| &steps[to - 1])
}

/// A robot's scene entity, coloured and labelled by its step at `t_ns`.
fn entity_of(plan: &Plan, robot: &str, t_ns: i64, pose: (f64, f64, f64)) -> SceneEntity {
    let step = step_at(plan, robot, t_ns);
    let cluster = step.map(|s| s.cluster);
    robot_entity(
        robot,
        t_ns,
        pose,
        cluster.map(cluster_rgb),
        cluster,
        step.map_or("-", |s| s.action.as_str()),
    )
}

impl Channels {
    fn latest(&self) -> MutexGuard<'_, Latest> {
        self.latest.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn observation_channel(&self, latest: &mut Latest, robot: &str) -> Option<Arc<RawChannel>> {
        if let Some((_, ch)) = latest.observations.get(robot) {
            return Some(Arc::clone(ch));
        }
        let schema = json!({
            "title": "jointplan.Observation",
            "description": "One observation of one robot, as in jointplan's MCAP channels",
            "type": "object"
        });
        self.ctx
            .channel_builder(observation_topic(robot))
            .message_encoding("json")
            .schema(Schema::new(
                "jointplan.Observation",
                "jsonschema",
                schema.to_string().into_bytes(),
            ))
            .build_raw()
            .ok()
    }

    fn send_steps(&self, plan: &Plan, seq: u64, t_ns: i64, sink: Option<SinkId>) {
        for s in &plan.steps {
            self.step
                .log_with_meta_to_sink(&step_json(s, seq, false), meta(t_ns), sink);
        }
    }
}

impl Follower for Channels {
    fn revision(&self, view: &View, revision: &RevisionMessage) {
        let t = revision.t_ns;
        if self.step.has_sinks() {
            for s in &revision.retracted {
                self.step
                    .log_with_meta(&step_json(s, revision.seq, true), meta(t));
            }
            for s in &revision.added {
                self.step
                    .log_with_meta(&step_json(s, revision.seq, false), meta(t));
            }
        }
        if self.log.has_sinks() {
            for s in &revision.added {
                self.log.log_with_meta(&step_log(&view.plan, s), meta(t));
            }
        }
    }

    fn observation(&self, view: &View, obs: &Observation) {
        // Messages are built only for channels somebody subscribes to; what a late
        // subscriber needs is kept as it came.
        let mut latest = self.latest();
        if let Some(p) = &obs.pose {
            let pose = (p.x, p.y, p.theta);
            if self.scene.has_sinks() {
                let entity = entity_of(&view.plan, &obs.robot, obs.t_ns, pose);
                self.scene
                    .log_with_meta(&scene(vec![entity]), meta(obs.t_ns));
            }
            latest.poses.insert(obs.robot.clone(), (obs.t_ns, pose));
        }
        if let Some(ch) = self.observation_channel(&mut latest, &obs.robot) {
            if ch.has_sinks() {
                let body = serde_json::to_vec(obs).unwrap_or_default();
                ch.log_with_meta(&body, meta(obs.t_ns));
            }
            latest
                .observations
                .insert(obs.robot.clone(), (obs.clone(), ch));
        }
    }
}

/// Sends a late subscriber the current state of the channel it subscribed to.
struct CatchUp {
    hub: Weak<Hub>,
    channels: Arc<Channels>,
}

impl ServerListener for CatchUp {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        let Some(hub) = self.hub.upgrade() else {
            return;
        };
        let sink = client.sink_id();
        let ch = &self.channels;
        let topic = channel.topic().to_string();
        // With the hub locked: no revision is applied while the state is sent.
        hub.with_view(|view| {
            let t = view.frontier_ns.max(view.plan.start_ns);
            match topic.as_str() {
                TASK_TOPIC => {
                    if let Some(task) = &view.task {
                        ch.task
                            .log_with_meta_to_sink(&task_scene(task, t), meta(t), sink);
                    }
                }
                SCENE_TOPIC => {
                    let entities: Vec<SceneEntity> = ch
                        .latest()
                        .poses
                        .iter()
                        .map(|(robot, &(t_obs, pose))| entity_of(&view.plan, robot, t_obs, pose))
                        .collect();
                    if !entities.is_empty() {
                        ch.scene
                            .log_with_meta_to_sink(&scene(entities), meta(t), sink);
                    }
                }
                STEP_TOPIC => ch.send_steps(&view.plan, view.seq, t, sink),
                LOG_TOPIC => {
                    for s in &view.plan.steps {
                        ch.log
                            .log_with_meta_to_sink(&step_log(&view.plan, s), meta(t), sink);
                    }
                }
                other => {
                    let latest = ch.latest();
                    if let Some((obs, raw)) = latest
                        .observations
                        .values()
                        .find(|(_, raw)| raw.topic() == other)
                    {
                        let body = serde_json::to_vec(obs).unwrap_or_default();
                        raw.log_with_meta_to_sink(&body, meta(obs.t_ns), sink);
                    }
                }
            }
        });
    }
}

/// A running Foxglove server; stops when dropped.
pub struct FoxgloveViewer {
    handle: Option<WebSocketServerHandle>,
    gate: Gate,
    ids: Vec<u64>,
}

impl std::fmt::Debug for FoxgloveViewer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FoxgloveViewer")
            .field("addr", &self.gate.addr())
            .finish()
    }
}

impl FoxgloveViewer {
    /// Starts the server behind a gate on `addr`, following `hub`.
    pub fn start(
        addr: SocketAddr,
        hub: &Arc<Hub>,
        access: Access,
        bound: usize,
    ) -> anyhow::Result<Self> {
        let ctx = Context::new();
        let step_schema = Schema::new(
            "jointplan.PlanStep",
            "jsonschema",
            plan_step_schema_live().into_bytes(),
        );
        let channels = Arc::new(Channels {
            task: ctx.channel_builder(TASK_TOPIC).build::<SceneUpdate>(),
            scene: ctx.channel_builder(SCENE_TOPIC).build::<SceneUpdate>(),
            log: ctx.channel_builder(LOG_TOPIC).build::<Log>(),
            step: ctx
                .channel_builder(STEP_TOPIC)
                .message_encoding("json")
                .schema(step_schema)
                .build_raw()
                .context("cannot create the plan-step channel")?,
            latest: Mutex::new(Latest::default()),
            ctx: Arc::clone(&ctx),
        });
        let ids = vec![
            u64::from(channels.task.id()),
            u64::from(channels.scene.id()),
            u64::from(channels.log.id()),
            u64::from(channels.step.id()),
        ];
        let listener = Arc::new(CatchUp {
            hub: Arc::downgrade(hub),
            channels: Arc::clone(&channels),
        });
        let handle = ctx
            .websocket_server()
            .name("jointplan")
            .bind("127.0.0.1", 0)
            .listener(listener)
            // The gate reads what the server sends as it comes; this backlog only
            // covers the moment between the server and the gate.
            .message_backlog_size(4096)
            .start_blocking()
            .map_err(|e| anyhow::anyhow!("cannot start the Foxglove server: {e}"))?;
        let upstream = SocketAddr::from(([127, 0, 0, 1], handle.port()));
        let gate = Gate::start(addr, upstream, access, bound)?;
        hub.follow(channels);
        Ok(Self {
            handle: Some(handle),
            gate,
            ids,
        })
    }

    /// The address clients connect to.
    pub fn addr(&self) -> SocketAddr {
        self.gate.addr()
    }

    /// What the gate counted.
    pub fn stats(&self) -> &GateStats {
        &self.gate.stats
    }

    /// The ids of the plan's channels (task, scene, plan, plan_step), as the server
    /// advertises them.
    pub fn channel_ids(&self) -> Vec<u64> {
        self.ids.clone()
    }
}

impl Drop for FoxgloveViewer {
    fn drop(&mut self) {
        if let Some(h) = self.handle.take() {
            h.stop().wait_blocking();
        }
    }
}

/// `jointplan.PlanStep` as the live server sends it: the step, and the revision.
fn plan_step_schema_live() -> String {
    let mut s = plan_step_schema();
    s["properties"]["seq"] =
        json!({"type": "integer", "minimum": 0, "description": "the revision that sent this"});
    s["properties"]["retracted"] = json!({"type": "boolean", "description": "true: the revision took this step out of the plan"});
    s.to_string()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::viewers::hub::tests::step;
    use jointplan_schemas::{Hypothesis, Revision};

    #[test]
    fn a_robots_step_at_a_time_is_its_last_started() {
        let mut plan = Plan::empty();
        plan.apply(&Revision {
            t_ns: 0,
            wall_ns: 0,
            retracted: Vec::new(),
            added: vec![
                step("a", 0, Hypothesis::Search),
                step("a", 5, Hypothesis::Push),
                step("b", 2, Hypothesis::Idle),
                step("c", 1, Hypothesis::Dock),
            ],
        });
        for robot in ["a", "b", "c", "d"] {
            for t in -1..12 {
                let t_ns = t * 1_000_000_000;
                let started = plan.steps_of(robot).filter(|s| s.start_ns <= t_ns).last();
                assert_eq!(step_at(&plan, robot, t_ns), started, "{robot} at {t} s");
                // Within a step, as the plan itself finds it.
                if started.is_some_and(|s| t_ns <= s.end_ns) {
                    assert_eq!(started, plan.action_at(robot, t_ns));
                }
            }
        }
    }
}
