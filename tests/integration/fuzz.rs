//! The fuzz targets' inputs in the normal suite: every seed under `fuzz/seeds/<target>/`
//! and every input a fuzzer ever found under `fuzz/regressions/<target>/` runs through
//! the target's body (`jointplan_fuzz::TARGETS`, the code `cargo fuzz` runs), so a crash
//! once fixed stays fixed. The seeds are files jointplan writes itself; the ignored
//! test below writes them again.

use std::path::{Path, PathBuf};

use jointplan_dataflows::Config;
use jointplan_datasets::sim::{simulate, SimConfig};
use jointplan_fuzz::{MRCLAM_FILES, MRCLAM_SEPARATOR, TARGETS};
use jointplan_io::mcap::{McapCompression, McapWriteOptions};
use jointplan_io::ros2::{encode, MessageType, Ros2BagWriter, Stamp};
use jointplan_io::McapObservationWriter;
use jointplan_schemas::decode::observation_to_json;
use jointplan_schemas::rng::SplitMix64;
use jointplan_schemas::Observation;

fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz")
}

fn inputs(kind: &str, target: &str) -> Vec<PathBuf> {
    let dir = fuzz_dir().join(kind).join(target);
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return Vec::new();
    };
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    files
}

#[test]
fn every_seed_and_every_found_input_runs_through_its_target() {
    let mut ran = 0;
    for (target, body) in TARGETS {
        let seeds = inputs("seeds", target);
        assert!(!seeds.is_empty(), "no seeds for fuzz target {target}");
        for path in seeds.iter().chain(&inputs("regressions", target)) {
            let data = std::fs::read(path).expect("reads");
            body(&data);
            ran += 1;
        }
    }
    assert!(ran >= 2 * TARGETS.len(), "{ran} inputs");
}

/// The first seconds of a simulated trial, small enough for a seed.
fn short_trial() -> (Vec<Observation>, jointplan_schemas::TaskMap) {
    let sim = simulate(&SimConfig::trial(1, 7)).expect("simulates");
    let mut observations = sim.observations;
    // Keep the first observations with a detection among them.
    let first_detection = observations
        .iter()
        .position(|o| !o.detections.is_empty())
        .unwrap_or(0);
    let end = (first_detection + 6).max(24).min(observations.len());
    observations.truncate(end);
    for o in &mut observations {
        // Laser scans make a seed large without reaching more code.
        if let Some(l) = &mut o.laser {
            l.truncate(8);
        }
    }
    (observations, sim.task)
}

/// Writes the seed corpus again: `cargo test -p jointplan-tests --test integration
/// write_fuzz_seeds -- --ignored`.
#[test]
#[ignore = "writes fuzz/seeds; run by hand after a format changes"]
fn write_fuzz_seeds() {
    let seeds = fuzz_dir().join("seeds");
    let put = |target: &str, name: &str, data: &[u8]| {
        let dir = seeds.join(target);
        std::fs::create_dir_all(&dir).expect("creates");
        std::fs::write(dir.join(name), data).expect("writes");
    };
    let (trial, task) = short_trial();
    let tmp = tempfile::tempdir().expect("tempdir");

    // Files as `simulate` and `convert` write them.
    for (target, ext) in [
        ("mcap", "mcap"),
        ("arrow_ipc", "arrow"),
        ("parquet", "parquet"),
    ] {
        let path = tmp.path().join(format!("trial.{ext}"));
        jointplan_io::write_observations(&path, &trial, Some(&task)).expect("writes");
        put(
            target,
            &format!("trial.{ext}"),
            &std::fs::read(&path).expect("reads"),
        );
        let path = tmp.path().join(format!("notask.{ext}"));
        jointplan_io::write_observations(&path, &trial[..4], None).expect("writes");
        put(
            target,
            &format!("notask.{ext}"),
            &std::fs::read(&path).expect("reads"),
        );
    }

    // Uncompressed chunks, small ones, and no summary: the layouts a reader must scan,
    // where a fuzzer's changes reach the records rather than a compressed stream.
    for (name, summary) in [("plain.mcap", true), ("plain-unindexed.mcap", false)] {
        let path = tmp.path().join(name);
        let options = McapWriteOptions {
            chunk_size_bytes: 2048,
            compression: McapCompression::None,
            summary,
        };
        let mut w = McapObservationWriter::create_with_options(&path, Some(&task), &options)
            .expect("creates");
        for o in &trial[..12] {
            w.write(o).expect("writes");
        }
        w.finish().expect("finishes");
        put("mcap", name, &std::fs::read(&path).expect("reads"));
    }

    // A ROS 2 bag of one robot under the default topic pattern.
    let path = tmp.path().join("bag.mcap");
    let mut bag = Ros2BagWriter::create(&path).expect("creates");
    let cmd = bag
        .add_topic("/r1/cmd_vel", MessageType::Twist)
        .expect("channel");
    let odom = bag
        .add_topic("/r1/odom", MessageType::Odometry)
        .expect("channel");
    let pose = bag
        .add_topic("/r2/pose", MessageType::PoseStamped)
        .expect("channel");
    for o in trial.iter().filter(|o| o.robot == "r1").take(6) {
        let t = u64::try_from(o.t_ns).expect("positive time");
        let p = o.pose.unwrap_or_default();
        let c = o.command.unwrap_or_default();
        let twist = encode::twist(true, [c.v, 0.0, 0.0], [0.0, 0.0, c.omega]);
        bag.write(cmd, t, &twist).expect("writes");
        let stamp = Stamp::from_ns(o.t_ns);
        let msg = encode::odometry(false, stamp, "odom", "base_link", &p, (c.v, c.omega));
        bag.write(odom, t + 1000, &msg).expect("writes");
        let msg = encode::pose_stamped(true, stamp, "map", &p);
        bag.write(pose, t + 2000, &msg).expect("writes");
    }
    bag.finish().expect("finishes");
    put(
        "mcap",
        "ros2-bag.mcap",
        &std::fs::read(&path).expect("reads"),
    );

    // One message of each CDR type: type byte, log time, message.
    let p = trial[0].pose.unwrap_or_default();
    let stamp = Stamp::from_ns(trial[0].t_ns);
    let log = 1_000_000_000u64.to_le_bytes();
    let messages = [
        (0u8, encode::twist(true, [0.3, 0.0, 0.0], [0.0, 0.0, 0.1])),
        (1, encode::pose_stamped(false, stamp, "map", &p)),
        (
            2,
            encode::odometry(true, stamp, "odom", "base_link", &p, (0.2, 0.0)),
        ),
    ];
    for (ty, msg) in messages {
        let mut data = vec![ty];
        data.extend_from_slice(&log);
        data.extend_from_slice(&msg);
        put("cdr", &format!("type{ty}.cdr"), &data);
    }

    // Observations as the MCAP channels and the live network carry them.
    let with_detection = trial.iter().find(|o| !o.detections.is_empty());
    for (i, o) in [Some(&trial[0]), with_detection]
        .into_iter()
        .flatten()
        .enumerate()
    {
        put(
            "observation_json",
            &format!("obs{i}.json"),
            &observation_to_json(o),
        );
    }

    // The task map, and configurations in both syntaxes.
    put(
        "task_map",
        "task.json",
        &serde_json::to_vec(&task).expect("serialises"),
    );
    let mut json = vec![1u8];
    json.extend(serde_json::to_vec(&Config::default()).expect("serialises"));
    put("config", "defaults.json", &json);
    let mut small = vec![0u8];
    small.extend_from_slice(
        b"allowed_lateness_ms = 200\n[segment]\nn_t = 40\nwindow_ms = 20000\n\
          [segment.spectral]\nn_s = 4\nsigma_t = 0.2\n[memory]\nmemory_ns = 1000000000\n",
    );
    put("config", "small.toml", &small);

    // An MRCLAM folder of one robot, its files joined by the separator.
    const HEADER: &str = "# Time [s]    ...\n";
    let files = [
        "# Subject #    Barcode #\n  1 \t 5 \n  6 \t 63 \n  7 \t 81 \n".to_string(),
        format!("{HEADER}100.100 \t 0.2 \t 0.1\n100.333 \t 0.5 \t -0.3\n100.900 \t 0.1 \t 0.7\n"),
        format!("{HEADER}100.200 \t 63 \t 1.5 \t 0.1\n100.600 \t 81 \t 3.0 \t 0.0\n"),
        format!("{HEADER}100.000 \t 1.0 \t 2.0 \t 0.5\n100.500 \t 1.1 \t 2.0 \t 0.5\n"),
        "# Subject #    x [m]    y [m]    x std-dev [m]    y std-dev [m]\n\
         6 \t 1.0 \t 2.0 \t 0.0 \t 0.0\n7 \t 3.0 \t 1.0 \t 0.0 \t 0.0\n"
            .to_string(),
    ];
    assert_eq!(files.len(), MRCLAM_FILES.len());
    put(
        "mrclam",
        "one-robot",
        files
            .join(std::str::from_utf8(MRCLAM_SEPARATOR).expect("text"))
            .as_bytes(),
    );

    // Live ingestion: the events are drawn from bytes; a few random strings start it.
    let mut rng = SplitMix64::new(11);
    for i in 0..3 {
        let data: Vec<u8> = (0..256).map(|_| (rng.next_u64() & 0xff) as u8).collect();
        put("live_ingest", &format!("random{i}"), &data);
    }
}
