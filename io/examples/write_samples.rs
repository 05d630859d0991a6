//! Writes one file of each kind jointplan-io produces, plus `expected.json`, for
//! `.ci/check_outputs.py` to check with independent readers.
//!
//! `cargo run -p jointplan-io --example write_samples -- DIR`

use std::collections::BTreeMap;
use std::path::PathBuf;

use jointplan_io::arrow::{write_ipc, write_parquet};
use jointplan_io::mcap::{McapObservationWriter, McapWriteOptions};
use jointplan_io::write_observations;
use jointplan_schemas::{
    Area, Command, Confidence, Detection, Hypothesis, JointEvidence, Measurement, ObjectKind,
    Observation, PlanStep, Pose2, PoseRecord, TaskMap,
};

fn area(name: &str, x_min: f64, y_min: f64, x_max: f64, y_max: f64) -> Area {
    Area {
        name: name.into(),
        x_min,
        y_min,
        x_max,
        y_max,
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = PathBuf::from(std::env::args().nth(1).ok_or("usage: write_samples DIR")?);
    std::fs::create_dir_all(&dir)?;
    let task = TaskMap {
        base: area("base", 0.0, 0.0, 2.0, 2.0),
        search: area("search", 2.0, 0.0, 8.0, 6.0),
        destination: area("destination", 8.0, 0.0, 10.0, 2.0),
        bounds: area("bounds", 0.0, 0.0, 10.0, 6.0),
    };
    // Two robots, 502 observations each, every 0.5 s (the first trial's size).
    let mut observations = Vec::new();
    for i in 0..502i64 {
        for (k, robot) in ["r1", "r2"].into_iter().enumerate() {
            let mut o = Observation::new(
                robot,
                1_700_000_000_000_000_000 + i * 500_000_000 + k as i64,
            );
            o.pose = Some(Pose2::new(0.01 * i as f64, k as f64, 0.0));
            o.command = Some(Command { v: 0.2, omega: 0.0 });
            if i % 4 == 0 {
                o.detections.push(Detection {
                    object_id: "box1".into(),
                    kind: ObjectKind::Box,
                    measurement: Measurement::RangeBearing {
                        range_m: 1.25,
                        bearing_rad: -0.5,
                    },
                });
            }
            o.laser = Some(
                (0..181)
                    .map(|b| if b == 90 { f32::INFINITY } else { 2.5 })
                    .collect(),
            );
            o.sonar = Some(vec![1.0; 16]);
            observations.push(o);
        }
    }
    let mut expected = BTreeMap::new();
    let robots = serde_json::json!({"robots": {"r1": 502, "r2": 502}, "rows": 1004});
    for name in ["demo.mcap", "demo.arrow", "demo.parquet"] {
        write_observations(dir.join(name), &observations, Some(&task))?;
        expected.insert(name.to_string(), robots.clone());
    }
    // The same data without a summary section, in small uncompressed chunks.
    let options = McapWriteOptions {
        chunk_size_bytes: 32 * 1024,
        compression: jointplan_io::mcap::McapCompression::None,
        summary: false,
    };
    let mut writer = McapObservationWriter::create_with_options(
        dir.join("demo-scan.mcap"),
        Some(&task),
        &options,
    )?;
    for o in &observations {
        writer.write(o)?;
    }
    writer.finish()?;
    expected.insert("demo-scan.mcap".to_string(), robots);

    let poses: Vec<PoseRecord> = observations
        .iter()
        .map(|o| PoseRecord {
            robot: o.robot.clone(),
            t_ns: o.t_ns,
            x: o.pose.map_or(0.0, |p| p.x),
            y: o.pose.map_or(0.0, |p| p.y),
            theta: 0.0,
            v: 0.2,
            omega: 0.0,
        })
        .collect();
    write_parquet(dir.join("poses.parquet"), &poses)?;
    expected.insert(
        "poses.parquet".to_string(),
        serde_json::json!({"rows": poses.len()}),
    );
    let steps = vec![PlanStep {
        robot: "r1".into(),
        start_ns: observations[0].t_ns,
        end_ns: observations[observations.len() - 1].t_ns,
        action: Hypothesis::Search,
        cluster: 0,
        joint_with: vec!["r2".into()],
        confidence: Confidence::from_counts([0, 3, 1, 0, 0]),
        joint: vec![JointEvidence {
            robot: "r2".into(),
            overlap_ns: observations[observations.len() - 1].t_ns - observations[0].t_ns,
            mean_distance_mm: 700,
            object: Some("box1".into()),
        }],
    }];
    write_ipc(dir.join("plan.arrow"), &steps)?;
    expected.insert("plan.arrow".to_string(), serde_json::json!({"rows": 1}));
    std::fs::write(
        dir.join("expected.json"),
        serde_json::to_string_pretty(&expected)?,
    )?;
    println!("wrote {} files to {}", expected.len(), dir.display());
    Ok(())
}
