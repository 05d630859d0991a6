//! The bodies of jointplan's fuzz targets: one per decoder, each taking the bytes a
//! user or a robot could hand jointplan down the path jointplan's own commands take.
//!
//! A body must never panic, hang or run out of memory, whatever the bytes; where a
//! decoder promises more (a ledger that balances, a frontier that never moves back,
//! an accepted record that survives a round trip), the body asserts it. The binaries
//! in `fuzz_targets/` are one line each around these functions, built only by
//! `cargo fuzz` (feature `libfuzzer`); the normal test suite runs every seed and every
//! input a fuzzer found through the same functions (`tests/integration/fuzz.rs`).
//!
//! | target | what it decodes | path |
//! |---|---|---|
//! | `mcap` | an MCAP file: jointplan's JSON channels, ROS 2 CDR channels, the task map | `open_observations_with`, then `inspect` |
//! | `observation_json` | one JSON observation, as on the MCAP channels and the live network | `decode::observation_from_json`, `check` |
//! | `cdr` | one ROS 2 message: Twist, Odometry, PoseStamped (first byte picks the type) | `ros2::observation` |
//! | `arrow_ipc` | an Arrow IPC observation table | `open_observations` |
//! | `parquet` | a Parquet observation table | `open_observations` |
//! | `mrclam` | an MRCLAM folder: the files split at `\n%%%%\n` | `mrclam::load`, `load_groundtruth`, `load_landmarks` |
//! | `task_map` | the task map metadata (JSON), then a short run with it | `Config::validate`, `dataflows::run` |
//! | `config` | a `--config` file (first byte: TOML or JSON), then a short run with it | `Config::from_text`, `dataflows::run` |
//! | `live_ingest` | what `serve` receives: messages under any key, tokens and silences in any order | `FleetKeys::robot_of`, `ingest::Ingest` |
#![warn(missing_docs)]

use std::io::Write;
use std::path::Path;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use jointplan_dataflows::config::{ConfigFormat, ConfigTextError};
use jointplan_dataflows::ingest::Ingest;
use jointplan_dataflows::run::{run, RunOptions, SourceItem};
use jointplan_dataflows::Config;
use jointplan_datasets::mrclam;
use jointplan_datasets::sim::{simulate, SimConfig};
use jointplan_io::ros2::{self, MessageType, TopicPatterns};
use jointplan_io::{Item, ReadOptions};
use jointplan_schemas::decode::{check, observation_from_json, observation_to_json};
use jointplan_schemas::live::keys::FleetKeys;
use jointplan_schemas::{Observation, TaskMap};

/// The body of a target.
pub type Target = fn(&[u8]);

/// Every target, by name: what `cargo fuzz run <name>` runs.
pub const TARGETS: &[(&str, Target)] = &[
    ("mcap", mcap),
    ("observation_json", observation_json),
    ("cdr", cdr),
    ("arrow_ipc", arrow_ipc),
    ("parquet", parquet),
    ("mrclam", mrclam),
    ("task_map", task_map),
    ("config", config),
    ("live_ingest", live_ingest),
];

/// The separator of the files of one `mrclam` input.
pub const MRCLAM_SEPARATOR: &[u8] = b"\n%%%%\n";

/// The files of an MRCLAM folder an `mrclam` input holds, in order.
pub const MRCLAM_FILES: [&str; 5] = [
    mrclam::BARCODES_FILE,
    "Robot1_Odometry.dat",
    "Robot1_Measurement.dat",
    "Robot1_Groundtruth.dat",
    mrclam::LANDMARKS_FILE,
];

/// `data` as a file named `*.{ext}`, for readers that take a path as replay does.
fn with_file(data: &[u8], ext: &str, f: impl FnOnce(&Path)) {
    let Ok(mut file) = tempfile::Builder::new()
        .prefix("jointplan-fuzz-")
        .suffix(&format!(".{ext}"))
        .tempfile()
    else {
        return;
    };
    if file.write_all(data).and_then(|()| file.flush()).is_err() {
        return;
    }
    f(file.path());
}

/// Reads an observation file to its end (or its first error) as `replay` does, and
/// checks what every reader promises of the records it hands on.
fn read_all(path: &Path, patterns: &TopicPatterns) {
    let Ok(source) = jointplan_io::open_observations_with(path, &ReadOptions::all(), patterns)
    else {
        return;
    };
    for item in source {
        match item {
            Ok(Item::Observation(obs)) => assert_eq!(check(&obs), Ok(()), "{obs:?}"),
            Ok(Item::Rejected { .. }) => {}
            Err(_) => break,
        }
    }
}

/// An MCAP file, read as `replay` reads it (ROS 2 topics under the default patterns
/// included), then described as `inspect` describes it.
pub fn mcap(data: &[u8]) {
    with_file(data, "mcap", |path| {
        read_all(path, &TopicPatterns::default());
        let _ = jointplan_io::inspect(path).map(|report| report.to_string());
    });
}

/// One JSON observation. An accepted one passes the record checks and comes back
/// unchanged from its own JSON.
pub fn observation_json(data: &[u8]) {
    let Ok(obs) = observation_from_json(data) else {
        return;
    };
    if check(&obs).is_err() {
        return;
    }
    let again = observation_from_json(&observation_to_json(&obs));
    assert_eq!(again.as_ref(), Ok(&obs), "round trip of {obs:?}");
}

/// One ROS 2 CDR message: the first byte picks Twist, PoseStamped or Odometry, the
/// next eight are the log time.
pub fn cdr(data: &[u8]) {
    let Some((&which, rest)) = data.split_first() else {
        return;
    };
    let ty = match which % 3 {
        0 => MessageType::Twist,
        1 => MessageType::PoseStamped,
        _ => MessageType::Odometry,
    };
    let (log_time, message) = match rest.split_first_chunk::<8>() {
        Some((t, message)) => (u64::from_le_bytes(*t), message),
        None => (0, rest),
    };
    if let Ok(obs) = ros2::observation("r1", ty, log_time, message) {
        assert_eq!(check(&obs), Ok(()), "{obs:?}");
    }
}

/// An Arrow IPC file of observations.
pub fn arrow_ipc(data: &[u8]) {
    with_file(data, "arrow", |path| {
        read_all(path, &TopicPatterns::default())
    });
}

/// A Parquet file of observations.
pub fn parquet(data: &[u8]) {
    with_file(data, "parquet", |path| {
        read_all(path, &TopicPatterns::default())
    });
}

/// An MRCLAM folder of one robot, its files ([`MRCLAM_FILES`]) split at
/// [`MRCLAM_SEPARATOR`] (missing ones are absent). Every row read is accepted or
/// counted as rejected.
pub fn mrclam(data: &[u8]) {
    let Ok(dir) = tempfile::Builder::new().prefix("jointplan-fuzz-").tempdir() else {
        return;
    };
    let mut rest = data;
    for name in MRCLAM_FILES {
        if rest.is_empty() {
            break;
        }
        let (file, next) = match find(rest, MRCLAM_SEPARATOR) {
            Some(at) => (&rest[..at], &rest[at + MRCLAM_SEPARATOR.len()..]),
            None => (rest, &[][..]),
        };
        if std::fs::write(dir.path().join(name), file).is_err() {
            return;
        }
        rest = next;
    }
    for from_groundtruth in [false, true] {
        let options = mrclam::MrclamOptions {
            initial_pose_from_groundtruth: from_groundtruth,
            ..Default::default()
        };
        if let Ok(set) = mrclam::load(dir.path(), &options) {
            let counts = set.total_counts();
            assert_eq!(counts.read(), counts.accepted() + counts.rejected());
            for obs in &set.observations {
                assert_eq!(check(obs), Ok(()), "{obs:?}");
            }
        }
    }
    let _ = mrclam::load_groundtruth(dir.path());
    let _ = mrclam::load_landmarks(dir.path());
}

fn find(haystack: &[u8], needle: &[u8]) -> Option<usize> {
    haystack.windows(needle.len()).position(|w| w == needle)
}

/// The first seconds of a simulated trial: the input of the runs of `task_map` and
/// `config`.
fn short_trial() -> &'static [Observation] {
    static TRIAL: OnceLock<Vec<Observation>> = OnceLock::new();
    TRIAL.get_or_init(|| {
        let mut sim =
            simulate(&SimConfig::trial(1, 0)).map_or_else(|_| Vec::new(), |s| s.observations);
        sim.truncate(40);
        sim
    })
}

/// A run of the pipeline over [`short_trial`] that accepts and plans every record.
fn run_short(config: Config) {
    let trial = short_trial();
    let source = trial.iter().cloned().map(SourceItem::Observation);
    let options = RunOptions {
        config,
        ..Default::default()
    };
    if let Ok(out) = run(source, options) {
        assert_eq!(out.counts.read(), trial.len() as u64);
        assert_eq!(
            out.counts.read(),
            out.counts.accepted() + out.counts.rejected()
        );
    }
}

/// The task map as it is stored in MCAP metadata and Arrow schema metadata. One that
/// decodes and passes the configuration's checks runs the pipeline.
pub fn task_map(data: &[u8]) {
    let Ok(task) = serde_json::from_slice::<TaskMap>(data) else {
        return;
    };
    let config = Config {
        task: Some(task),
        ..Default::default()
    };
    if config.validate().is_ok() {
        run_short(config);
    }
}

/// A `--config` file: the first byte picks TOML (even) or JSON (odd), the rest is
/// the text. A configuration that passes its checks runs the pipeline.
pub fn config(data: &[u8]) {
    let Some((&which, rest)) = data.split_first() else {
        return;
    };
    let Ok(text) = std::str::from_utf8(rest) else {
        return;
    };
    let format = if which % 2 == 0 {
        ConfigFormat::Toml
    } else {
        ConfigFormat::Json
    };
    match Config::from_text(text, format, Config::default()) {
        Ok(config) => {
            if config.validate().is_ok() {
                run_short(config);
            }
        }
        Err(ConfigTextError::Invalid(invalid)) => assert!(!invalid.0.is_empty()),
        Err(_) => {}
    }
}

/// One thing that happens to the live server.
#[derive(Debug, arbitrary::Arbitrary)]
enum Event {
    /// A message under a key: a robot's observation key, or any string.
    Message { key: Key, payload: Payload },
    /// A robot's token appears.
    Join(u8),
    /// A robot's token goes away.
    Leave(u8),
    /// Messages of a robot dropped for a full queue.
    Dropped(u8, u8),
    /// Wall time passes, ms, and the server looks for robots gone silent.
    Wait(u16),
}

/// The key of a message.
#[derive(Debug, arbitrary::Arbitrary)]
enum Key {
    /// `jointplan/<fleet>/robots/<robot>/observation`.
    Robot(u8),
    /// Anything, as a misbehaving client could send.
    Raw(String),
}

/// The payload of a message: an observation the fuzzer shapes, or raw bytes.
#[derive(Debug, arbitrary::Arbitrary)]
enum Payload {
    Shaped {
        robot: u8,
        t_ms: i32,
        x: f64,
        v: Option<f64>,
    },
    Raw(Vec<u8>),
}

fn robot_name(r: u8) -> String {
    format!("r{}", r % 4)
}

/// The live server's ingestion: any order of messages (good, bad, under keys of other
/// robots or of no robot), tokens coming and going, dropped messages and silences. Every
/// message is accepted or rejected with a reason, the frontier never moves back,
/// nothing reaches the dataflow in a millisecond a frontier closed, and what reaches it
/// is what was accepted.
pub fn live_ingest(data: &[u8]) {
    let mut u = arbitrary::Unstructured::new(data);
    let Ok(events) = u.arbitrary::<Vec<Event>>() else {
        return;
    };
    let Ok(keys) = FleetKeys::new("fuzz") else {
        return;
    };
    let mut now = Instant::now();
    let mut ingest = Ingest::new(Duration::from_millis(500));
    let mut out = Vec::new();
    let mut sent = 0u64;
    let mut frontier = None;
    for event in events {
        match event {
            Event::Message { key, payload } => {
                let bytes = match payload {
                    Payload::Shaped { robot, t_ms, x, v } => {
                        let mut obs =
                            Observation::new(robot_name(robot), i64::from(t_ms) * 1_000_000);
                        obs.pose = Some(jointplan_schemas::Pose2::new(x, 0.0, 0.0));
                        obs.command = v.map(|v| jointplan_schemas::Command { v, omega: 0.0 });
                        observation_to_json(&obs)
                    }
                    Payload::Raw(bytes) => bytes,
                };
                let key = match key {
                    Key::Robot(r) => keys.observation(&robot_name(r)),
                    Key::Raw(key) => key,
                };
                // As the server does: the key names the robot, or none.
                ingest.message(keys.robot_of(&key), &bytes, now, &mut out);
                sent += 1;
            }
            Event::Join(r) => ingest.join(&robot_name(r), now, &mut out),
            Event::Leave(r) => ingest.leave(&robot_name(r), now, &mut out),
            Event::Dropped(r, n) => {
                ingest.dropped(&robot_name(r), u64::from(n), &mut out);
                sent += u64::from(n);
            }
            Event::Wait(ms) => {
                now += Duration::from_millis(u64::from(ms));
                ingest.tick(now, &mut out);
            }
        }
        let f = ingest.frontier_ns();
        assert!(f >= frontier, "frontier moved back: {frontier:?} to {f:?}");
        frontier = f;
    }
    let mut counted = ingest.unknown_key().read();
    let mut accepted = 0;
    for counts in ingest.counts().values() {
        assert_eq!(counts.read(), counts.accepted() + counts.rejected());
        counted += counts.read();
        accepted += counts.accepted();
    }
    assert_eq!(counted, sent, "every message is counted once");
    // Nothing reaches the dataflow in or below a millisecond a frontier closed.
    let mut closed: Option<i64> = None;
    let mut forwarded = 0;
    for item in &out {
        match item {
            SourceItem::Observation(obs) => {
                forwarded += 1;
                let ms = obs.t_ns / 1_000_000;
                assert!(
                    closed.is_none_or(|f| ms > f),
                    "{obs:?} after frontier {closed:?}"
                );
            }
            SourceItem::Frontier(f) => closed = Some(f / 1_000_000),
            SourceItem::Rejected(_) | SourceItem::Idle => {}
        }
    }
    assert_eq!(
        forwarded, accepted,
        "what reaches the dataflow is what was accepted"
    );
}
