//! Foxglove messages for the plan: the task map, robots posed and coloured by
//! cluster, plan steps as log lines and as `jointplan.PlanStep` JSON. Both the
//! Foxglove MCAP file (`replay --mcap-out`) and the live Foxglove server
//! (`serve --foxglove`) build their messages here.
//!
//! Entities are in the frame [`FRAME`] (the odometry frame), z = 0; the Foxglove
//! types are the `foxglove` crate's, encoded as protobuf with the official schemas.

use foxglove::messages::{
    log, Color, CubePrimitive, Duration, KeyValuePair, Log, Pose, Quaternion, SceneEntity,
    SceneUpdate, SpherePrimitive, TextPrimitive, Timestamp, Vector3,
};
use jointplan_schemas::{Area, Plan, PlanStep, TaskMap};
use serde_json::{json, Value};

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

/// Colours of clusters, by rank (the ten of matplotlib's `tab10`).
pub const PALETTE: [(u8, u8, u8); 10] = [
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
];

/// A time stamp in ns since the Unix epoch as a Foxglove time (times before the epoch
/// are the epoch; times past 2106 are the largest time).
pub fn time(t_ns: i64) -> Timestamp {
    let t = u64::try_from(t_ns).unwrap_or(0);
    let sec = u32::try_from(t / 1_000_000_000).unwrap_or(u32::MAX);
    // The remainder is below 10^9, which fits.
    Timestamp::new(sec, (t % 1_000_000_000) as u32)
}

pub fn rgba(r: f64, g: f64, b: f64, a: f64) -> Option<Color> {
    Some(Color { r, g, b, a })
}

/// A cluster's colour (`None`: grey).
pub fn colour(rgb: Option<(u8, u8, u8)>, alpha: f64) -> Option<Color> {
    match rgb {
        Some((r, g, b)) => rgba(
            f64::from(r) / 255.0,
            f64::from(g) / 255.0,
            f64::from(b) / 255.0,
            alpha,
        ),
        None => rgba(0.6, 0.6, 0.6, alpha),
    }
}

pub fn vector(x: f64, y: f64, z: f64) -> Option<Vector3> {
    Some(Vector3 { x, y, z })
}

pub fn pose(x: f64, y: f64, z: f64, theta: f64) -> Option<Pose> {
    let half = 0.5 * theta;
    Some(Pose {
        position: vector(x, y, z),
        orientation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: half.sin(),
            w: half.cos(),
        }),
    })
}

pub fn metadata<const N: usize>(pairs: [(&str, &str); N]) -> Vec<KeyValuePair> {
    pairs
        .into_iter()
        .map(|(key, value)| KeyValuePair {
            key: key.to_string(),
            value: value.to_string(),
        })
        .collect()
}

/// An entity of the frame [`FRAME`] that lives until replaced.
pub fn entity(t_ns: i64, id: String, metadata: Vec<KeyValuePair>) -> SceneEntity {
    SceneEntity {
        timestamp: Some(time(t_ns)),
        frame_id: FRAME.to_string(),
        id,
        lifetime: Some(Duration::new(0, 0)),
        frame_locked: false,
        metadata,
        ..SceneEntity::default()
    }
}

/// JSON Schema of `jointplan.PlanStep`: one step as in `plan.json`.
pub fn plan_step_schema() -> Value {
    let count = json!({"type": "integer", "minimum": 0});
    let object = |props: Value| json!({"type": "object", "properties": props});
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

pub fn area_cube(area: &Area, (r, g, b): (f64, f64, f64)) -> CubePrimitive {
    let (cx, cy) = area.centre();
    CubePrimitive {
        pose: pose(cx, cy, -0.01, 0.0),
        size: vector(
            (area.x_max - area.x_min).abs(),
            (area.y_max - area.y_min).abs(),
            0.02,
        ),
        color: rgba(r, g, b, 0.35),
    }
}

pub fn label(x: f64, y: f64, text: String) -> TextPrimitive {
    TextPrimitive {
        pose: pose(x, y, 0.45, 0.0),
        billboard: true,
        font_size: 14.0,
        scale_invariant: true,
        color: rgba(1.0, 1.0, 1.0, 1.0),
        text,
    }
}

/// The task map as one scene update at `t_ns`.
pub fn task_scene(task: &TaskMap, t_ns: i64) -> SceneUpdate {
    let areas = [
        ("base", &task.base, (0.45, 0.8, 0.45)),
        ("search", &task.search, (0.55, 0.65, 0.9)),
        ("destination", &task.destination, (0.98, 0.72, 0.4)),
    ];
    let entities = areas
        .iter()
        .map(|(name, a, rgb)| {
            let (cx, cy) = a.centre();
            SceneEntity {
                cubes: vec![area_cube(a, *rgb)],
                texts: vec![label(cx, cy, name.to_string())],
                ..entity(t_ns, format!("area/{name}"), metadata([("area", name)]))
            }
        })
        .collect();
    SceneUpdate {
        deletions: Vec::new(),
        entities,
    }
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

/// A step as a `foxglove.Log` line at its start, at level info.
pub fn step_log(plan: &Plan, step: &PlanStep) -> Log {
    Log {
        timestamp: Some(time(step.start_ns)),
        level: log::Level::Info as i32,
        message: step_message(plan, step),
        name: format!("jointplan/{}", step.robot),
        file: String::new(),
        line: 0,
    }
}

/// A robot at a pose: a sphere coloured `rgb` and a label "r1 Push c2".
pub fn robot_entity(
    robot: &str,
    t_ns: i64,
    (x, y, theta): (f64, f64, f64),
    rgb: Option<(u8, u8, u8)>,
    cluster: Option<u32>,
    action: &str,
) -> SceneEntity {
    let cluster_text = cluster.map_or("none".to_string(), |c| c.to_string());
    let pairs = [
        ("robot", robot),
        ("cluster", cluster_text.as_str()),
        ("action", action),
    ];
    SceneEntity {
        spheres: vec![SpherePrimitive {
            pose: pose(x, y, 0.15, theta),
            size: vector(0.3, 0.3, 0.3),
            color: colour(rgb, 1.0),
        }],
        texts: vec![label(x, y, format!("{robot} {action} c{cluster_text}"))],
        ..entity(t_ns, format!("robot/{robot}"), metadata(pairs))
    }
}

/// Scene updates holding `entities`.
pub fn scene(entities: Vec<SceneEntity>) -> SceneUpdate {
    SceneUpdate {
        deletions: Vec::new(),
        entities,
    }
}
