//! How long 200 000 observations take to convert and to go through Parquet and Arrow IPC
//! files. Ignored by default and prints its figures; best run in release:
//!
//! `cargo test --release -p jointplan-io arrow_speed -- --ignored --nocapture`
#![allow(clippy::unwrap_used, reason = "tests may unwrap")]

use std::time::Instant;

use crate::arrow::{read_ipc, read_parquet, write_ipc, write_parquet, BATCH_ROWS};
use jointplan_schemas::{
    ArrowRecord, Command, Detection, Measurement, ObjectKind, Observation, Pose2,
};

const ROWS: usize = 200_000;

/// Ten robots logging pose, command, laser (181 beams) and sonar (16), with a detection
/// in every third observation.
fn observations() -> Vec<Observation> {
    (0..ROWS)
        .map(|i| {
            let mut o = Observation::new(format!("r{}", i % 10), i as i64 * 50_000_000);
            o.pose = Some(Pose2::new(i as f64 * 0.001, 1.0, 0.5));
            o.command = Some(Command {
                v: 0.3,
                omega: 0.05,
            });
            if i % 3 == 0 {
                o.detections.push(Detection {
                    object_id: "box1".into(),
                    kind: ObjectKind::Box,
                    measurement: Measurement::RangeBearing {
                        range_m: 1.5,
                        bearing_rad: 0.25,
                    },
                });
            }
            o.laser = Some((0..181).map(|b| ((b + i) % 50) as f32 * 0.125).collect());
            o.sonar = Some((0..16).map(|b| b as f32).collect());
            o
        })
        .collect()
}

/// Runs `f` `RUNS` times and prints the fastest and the median time: the machine may be
/// busy with other work, and the fastest run is the least disturbed.
fn timed<T>(what: &str, mut f: impl FnMut() -> T) -> T {
    const RUNS: usize = 5;
    let mut times = Vec::with_capacity(RUNS);
    let mut out = None;
    for _ in 0..RUNS {
        let start = Instant::now();
        out = Some(f());
        times.push(start.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    println!(
        "{what:<36} fastest {:>7.1} ms, median {:>7.1} ms",
        times[0],
        times[RUNS / 2]
    );
    out.unwrap()
}

#[test]
#[ignore = "a timing run, not a check"]
fn observations_through_arrow_and_parquet() {
    let rows = observations();
    let dir = tempfile::tempdir().unwrap();
    let batches = timed("to_record_batch (8192-row batches)", || {
        rows.chunks(BATCH_ROWS)
            .map(|c| Observation::to_record_batch(c).unwrap())
            .collect::<Vec<_>>()
    });
    let back = timed("from_record_batch", || {
        batches
            .iter()
            .flat_map(|b| Observation::from_record_batch(b).unwrap())
            .collect::<Vec<_>>()
    });
    assert!(back == rows);
    let pq = dir.path().join("o.parquet");
    timed("write_parquet", || write_parquet(&pq, &rows).unwrap());
    let read = timed("read_parquet", || read_parquet::<Observation>(&pq).unwrap());
    assert!(read == rows);
    let ipc = dir.path().join("o.arrow");
    timed("write_ipc", || write_ipc(&ipc, &rows).unwrap());
    let read = timed("read_ipc", || read_ipc::<Observation>(&ipc).unwrap());
    assert!(read == rows);
}
