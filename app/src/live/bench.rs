//! `jointplan bench --live`: serve and a publisher over loopback Zenoh, in one
//! process, a simulated fleet played at real time; the sparse latency and what the
//! detailed cadence costs. Reports; asserts nothing.
//!
//! - **Sparse latency** of a tick: from the moment its last observation is sent to
//!   the moment the server puts a progress marker past it on the network (its
//!   revisions were published before the marker): observation published → its
//!   revision published. Beside it, the same to the moment that marker arrives at a
//!   subscriber next to the publisher (what a supervisor on this machine sees), and
//!   the server's part: from the input frontier passing the tick to the marker
//!   being published.
//! - **Detailed staleness**: how old the clustering a supervisor sees is, on
//!   average: half the cadence (in event time, played at real time) plus the mean
//!   wall time of one re-clustering.
//! - Bytes per second on the observation and revision channels, and the process's
//!   CPU seconds per wall second over the run (server, publisher and subscriber).
//! - Whether the server keeps up: the median sparse latency over the first and the
//!   last third of the ticks (a growing backlog shows as a later median far above
//!   the earlier one).
//! - The process's resident memory as event time goes by, sampled every 250 ms of
//!   wall time (a long run played faster than real time, [`LiveLoad::speed`], shows
//!   whether the server's state stays bounded).

use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use jointplan_dataflows::Config;
use jointplan_datasets::sim::{simulate, SimConfig};
use jointplan_schemas::Observation;
use zenoh::Wait;

use super::keys::FleetKeys;
use super::messages::ProgressMessage;
use super::publish::{publish, PublishOptions};
use super::serve::{serve, ProgressTap, ServeOptions};
use super::session::Endpoints;
use crate::viewers::{ViewerOptions, Viewers};
use std::io::{Read, Write};
use std::net::TcpStream;

/// One measured configuration.
#[derive(Clone, Debug)]
pub struct LiveBenchRow {
    /// Robots in the fleet.
    pub robots: usize,
    /// Detailed cadence, s of event time.
    pub cadence_s: f64,
    /// Event seconds played.
    pub seconds: f64,
    /// Observations sent.
    pub observations: u64,
    /// Ticks whose latency was measured.
    pub ticks: usize,
    /// Sparse latency, ms: from a tick's last observation sent to the server
    /// publishing a progress marker past it; median and 99th percentile.
    pub sparse_p50_ms: f64,
    /// See `sparse_p50_ms`.
    pub sparse_p99_ms: f64,
    /// The same, to the marker's arrival at a subscriber beside the publisher, ms:
    /// median and 99th percentile.
    pub received_p50_ms: f64,
    /// See `received_p50_ms`.
    pub received_p99_ms: f64,
    /// The server's part of it, ms: from the input frontier passing a tick to the
    /// plan's progress past it being published (`RunOutput::catch_up`), median and
    /// 99th percentile. The rest is the network's: the observation's way in (for the
    /// tick's last observation, behind the others of its burst) and the marker's out.
    pub server_p50_ms: f64,
    /// See `server_p50_ms`.
    pub server_p99_ms: f64,
    /// Re-clusterings run, and their mean wall time, ms.
    pub reclusterings: u64,
    /// See `reclusterings`.
    pub recluster_mean_ms: f64,
    /// Mean age of the clustering a supervisor sees, ms.
    pub detailed_staleness_ms: f64,
    /// Observation channel, bytes per wall second.
    pub observation_bytes_per_s: f64,
    /// Revision channel, bytes per wall second.
    pub revision_bytes_per_s: f64,
    /// CPU seconds per wall second of the whole process.
    pub cpu: f64,
    /// With the viewers running (a plan page and a Foxglove server), this many
    /// connected that never read (half plan pages, half Foxglove clients); `None`: no
    /// viewers.
    pub stalled: Option<usize>,
    /// Of those, how many the server dropped.
    pub dropped: u64,
    /// Median sparse latency over the first and the last third of the ticks, ms.
    pub early_p50_ms: f64,
    /// See `early_p50_ms`.
    pub late_p50_ms: f64,
    /// Resident memory of the process, MiB, at event seconds into the run (from the
    /// progress markers), sampled every 250 ms of wall time.
    pub rss_mib: Vec<(f64, f64)>,
}

/// The load a live bench plays.
#[derive(Clone, Copy, Debug)]
pub struct LiveLoad {
    /// Event time per wall time: 1 is real time.
    pub speed: f64,
    /// Each robot's period between observations, ms of event time.
    pub tick_ms: u64,
    /// Between two observations, a command-only observation (the command in force)
    /// every this many ms of event time, as a teleoperated robot streams its motor
    /// commands faster than its telemetry; `None`: telemetry only.
    pub command_ms: Option<u64>,
    /// Worker threads of the server (timely `-w`).
    pub workers: usize,
    /// The publisher lets Zenoh batch each tick's messages (`publish --batched`).
    pub batched: bool,
}

impl Default for LiveLoad {
    /// Real time, an observation per robot every 500 ms (the simulator's rate).
    fn default() -> Self {
        Self {
            speed: 1.0,
            tick_ms: 500,
            command_ms: None,
            workers: 1,
            batched: false,
        }
    }
}

/// `observations` with, after each one that carries a command, a command-only
/// observation of the same robot every `every_ms` until the robot's next tick
/// (`tick_ns` later), in time order.
fn with_commands(observations: Vec<Observation>, tick_ns: i64, every_ms: u64) -> Vec<Observation> {
    let every_ns = i64::try_from(every_ms)
        .unwrap_or(i64::MAX)
        .saturating_mul(1_000_000);
    let mut out = Vec::with_capacity(observations.len() * 3);
    for o in observations {
        let Some(command) = o.command else {
            out.push(o);
            continue;
        };
        let mut t = o.t_ns.saturating_add(every_ns);
        let (robot, next) = (o.robot.clone(), o.t_ns.saturating_add(tick_ns));
        out.push(o);
        while t < next {
            let mut c = Observation::new(robot.clone(), t);
            c.command = Some(command);
            out.push(c);
            t = t.saturating_add(every_ns);
        }
    }
    // Stable: at one time the robots keep their order.
    out.sort_by_key(|o| o.t_ns);
    out
}

/// A field of `/proc/self/status` in kB (`VmRSS:`, `VmHWM:`), as MiB; `None` off
/// Linux.
pub fn status_mib(field: &str) -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with(field))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// The bound of each viewer's queue in a bench with stalled viewers.
pub const STALLED_QUEUE_BYTES: usize = 256 << 10;

/// Viewers that connect and then never read: plan pages that open `/events`, and
/// Foxglove clients that subscribe to every plan channel.
fn stall(viewers: &Viewers, n: usize) -> anyhow::Result<Vec<TcpStream>> {
    let mut held = Vec::new();
    for i in 0..n {
        if i % 2 == 0 {
            let addr = viewers.http_addr().context("no plan page")?;
            let mut s = TcpStream::connect(addr)?;
            s.write_all(b"GET /events HTTP/1.1\r\nHost: bench\r\n\r\n")?;
            held.push(s);
        } else {
            let addr = viewers.foxglove_addr().context("no Foxglove server")?;
            let mut s = TcpStream::connect(addr)?;
            s.write_all(
                b"GET / HTTP/1.1\r\nHost: bench\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
                  Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\
                  Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n",
            )?;
            // Read the answer's head, then nothing ever again.
            let mut head = Vec::new();
            let mut byte = [0u8; 1];
            while !head.ends_with(b"\r\n\r\n") && head.len() < 4096 {
                if s.read(&mut byte)? == 0 {
                    anyhow::bail!("the Foxglove server closed the handshake");
                }
                head.push(byte[0]);
            }
            let subscriptions: Vec<serde_json::Value> = viewers
                .foxglove_channel_ids()
                .into_iter()
                .enumerate()
                .map(|(k, id)| serde_json::json!({"id": k, "channelId": id}))
                .collect();
            let body =
                serde_json::json!({"op": "subscribe", "subscriptions": subscriptions}).to_string();
            s.write_all(&masked_text_frame(body.as_bytes()))?;
            held.push(s);
        }
    }
    Ok(held)
}

/// A client's WebSocket text frame (clients mask what they send).
fn masked_text_frame(payload: &[u8]) -> Vec<u8> {
    let mask = [0x5a, 0x17, 0xc3, 0x88];
    let mut f = vec![0x81u8];
    match payload.len() {
        n if n < 126 => f.push(0x80 | n as u8),
        n if n <= usize::from(u16::MAX) => {
            f.push(0x80 | 126);
            f.extend_from_slice(&(n as u16).to_be_bytes());
        }
        n => {
            f.push(0x80 | 127);
            f.extend_from_slice(&(n as u64).to_be_bytes());
        }
    }
    f.extend_from_slice(&mask);
    f.extend(payload.iter().enumerate().map(|(i, b)| b ^ mask[i % 4]));
    f
}

/// CPU seconds of this process so far, user and system (Linux: `/proc/self/stat`,
/// in the kernel's fixed 100 Hz user clock ticks).
pub fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = stat.rsplit_once(')')?.1;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    Some((utime + stime) / 100.0)
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Plays `seconds` of a simulated fleet of `robots` through `serve` with the
/// detailed cadence `cadence_s`, on `endpoint`, as `load` says; with
/// `stalled: Some(n)`, with viewers running and `n` of them stalled.
pub fn bench_live(
    robots: usize,
    cadence_s: f64,
    seconds: f64,
    seed: u64,
    endpoint: &str,
    stalled: Option<usize>,
    load: LiveLoad,
) -> anyhow::Result<LiveBenchRow> {
    anyhow::ensure!(
        load.speed.is_finite() && load.speed > 0.0 && load.tick_ms > 0,
        "a live bench needs a speed > 0 and a tick > 0 ms"
    );
    let mut sim_config = SimConfig::team(robots, (robots / 2).max(1), seed);
    sim_config.tick_ns = i64::try_from(load.tick_ms)?.saturating_mul(1_000_000);
    let mut sim = simulate(&sim_config).with_context(|| format!("simulating {robots} robots"))?;
    // A run to play longer than the simulated demonstration plays it again and again,
    // each lap a tick after the last one ended, as a team reset to its start would.
    let first_ns = sim.observations.first().map_or(0, |o| o.t_ns);
    let lap_ns = sim.observations.last().map_or(0, |o| o.t_ns) - first_ns + sim_config.tick_ns;
    if lap_ns > 0 && (lap_ns as f64) < seconds * 1e9 {
        let laps = (seconds * 1e9 / lap_ns as f64).ceil() as i64;
        let one = std::mem::take(&mut sim.observations);
        for k in 0..laps {
            sim.observations.extend(one.iter().map(|o| {
                let mut o = o.clone();
                o.t_ns += k * lap_ns;
                o
            }));
        }
    }
    let t0 = sim.observations.first().map_or(0, |o| o.t_ns);
    let until = t0 + (seconds * 1e9) as i64;
    let mut observations: Vec<_> = sim
        .observations
        .into_iter()
        .filter(|o| o.t_ns < until)
        .collect();
    if let Some(every_ms) = load.command_ms.filter(|&c| c > 0 && c < load.tick_ms) {
        observations = with_commands(observations, sim_config.tick_ns, every_ms);
    }
    let fleet = format!("bench{robots}x{}", (cadence_s * 1000.0) as u64);
    let keys = FleetKeys::new(&fleet)?;
    let mut config = Config {
        task: Some(sim.task),
        ..Config::default()
    };
    config.segment.recluster_every_ms = Some((cadence_s * 1000.0).round() as u64);
    let mut options = ServeOptions::new(&fleet, Endpoints::listen(endpoint), config);
    options.until_idle = Some(Duration::from_millis(800));
    if load.workers > 1 {
        options.timely_args = vec!["-w".into(), load.workers.to_string()];
    }
    let viewers = if stalled.is_some() {
        let loopback = std::net::SocketAddr::from(([127, 0, 0, 1], 0));
        let v = Arc::new(Viewers::start(
            &ViewerOptions {
                http: Some(loopback),
                foxglove: Some(loopback),
                token: None,
                queue_bytes: STALLED_QUEUE_BYTES,
            },
            options.config.task.clone(),
        )?);
        options.viewers = Some(Arc::clone(&v));
        Some(v)
    } else {
        None
    };
    let _stalled = match &viewers {
        Some(v) => stall(v, stalled.unwrap_or(0))?,
        None => Vec::new(),
    };
    // When the server puts each progress marker on the network.
    let published: Arc<Mutex<Vec<(Instant, i64)>>> = Arc::default();
    let tap = Arc::clone(&published);
    options.on_progress = Some(ProgressTap(Arc::new(move |frontier_ns| {
        let now = Instant::now();
        if let Ok(mut p) = tap.lock() {
            p.push((now, frontier_ns));
        }
    })));
    let server = std::thread::spawn(move || serve(options, Arc::new(AtomicBool::new(false))));

    // A subscriber beside the publisher: when each progress marker arrives, and the
    // bytes of the revisions.
    let session = Endpoints::connect(endpoint).open()?;
    let progress: Arc<Mutex<Vec<(Instant, i64)>>> = Arc::default();
    let revision_bytes: Arc<Mutex<u64>> = Arc::default();
    let p = Arc::clone(&progress);
    let _progress = session
        .declare_subscriber(keys.progress())
        .callback(move |sample| {
            let now = Instant::now();
            if let Ok(m) = serde_json::from_slice::<ProgressMessage>(&sample.payload().to_bytes()) {
                if let Ok(mut p) = p.lock() {
                    p.push((now, m.frontier_ns));
                }
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let b = Arc::clone(&revision_bytes);
    let _revisions = session
        .declare_subscriber(keys.revisions())
        .callback(move |sample| {
            if let Ok(mut b) = b.lock() {
                *b += sample.payload().len() as u64;
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;

    // Resident memory against the event time the server has made final.
    let sampling = Arc::new(AtomicBool::new(true));
    let sampler = {
        let progress = Arc::clone(&progress);
        let sampling = Arc::clone(&sampling);
        std::thread::spawn(move || {
            let mut samples = Vec::new();
            while sampling.load(std::sync::atomic::Ordering::Relaxed) {
                let frontier = progress.lock().ok().and_then(|p| p.last().map(|&(_, f)| f));
                if let (Some(f), Some(mib)) = (frontier, status_mib("VmRSS:")) {
                    if f >= t0 {
                        samples.push(((f - t0) as f64 * 1e-9, mib));
                    }
                }
                std::thread::sleep(Duration::from_millis(250));
            }
            samples
        })
    };
    let cpu0 = cpu_seconds();
    let wall0 = Instant::now();
    let report = publish(
        observations,
        &PublishOptions {
            fleet: fleet.clone(),
            endpoints: Endpoints::connect(endpoint),
            speed: load.speed,
            script: Vec::new(),
            wait_for_server: Duration::from_secs(30),
            hold: Duration::from_secs(5),
            batched: load.batched,
        },
        Arc::new(AtomicBool::new(false)),
    )?;
    let out = server
        .join()
        .map_err(|_| anyhow::anyhow!("the server thread panicked"))??;
    let wall = wall0.elapsed().as_secs_f64();
    let cpu = match (cpu0, cpu_seconds()) {
        (Some(a), Some(b)) => (b - a) / wall,
        _ => f64::NAN,
    };
    let _ = session.close().wait();
    sampling.store(false, std::sync::atomic::Ordering::Relaxed);
    let rss_mib = sampler
        .join()
        .map_err(|_| anyhow::anyhow!("the memory sampler panicked"))?;

    let progress = progress
        .lock()
        .map_err(|_| anyhow::anyhow!("progress poisoned"))?
        .clone();
    let published = published
        .lock()
        .map_err(|_| anyhow::anyhow!("progress poisoned"))?
        .clone();
    let mut latencies = latencies_of(&report.sent_at, &published);
    let mut received = latencies_of(&report.sent_at, &progress);
    let third = latencies.len() / 3;
    let median_of = |part: &[f64]| {
        let mut part = part.to_vec();
        part.sort_by(f64::total_cmp);
        percentile(&part, 0.5)
    };
    let early_p50_ms = median_of(&latencies[..third]);
    let late_p50_ms = median_of(&latencies[latencies.len() - third..]);
    latencies.sort_by(f64::total_cmp);
    received.sort_by(f64::total_cmp);
    let reclusterings = out.run.stats.reclusterings;
    let recluster_mean_ms = if reclusterings > 0 {
        out.run.stats.recluster_wall_ns as f64 * 1e-6 / reclusterings as f64
    } else {
        0.0
    };
    let revision_bytes = *revision_bytes
        .lock()
        .map_err(|_| anyhow::anyhow!("bytes poisoned"))?;
    Ok(LiveBenchRow {
        robots,
        cadence_s,
        seconds,
        observations: report.sent.values().sum(),
        ticks: latencies.len(),
        sparse_p50_ms: percentile(&latencies, 0.5),
        sparse_p99_ms: percentile(&latencies, 0.99),
        received_p50_ms: percentile(&received, 0.5),
        received_p99_ms: percentile(&received, 0.99),
        server_p50_ms: out.run.catch_up.quantile_ms(0.5).unwrap_or(f64::NAN),
        server_p99_ms: out.run.catch_up.quantile_ms(0.99).unwrap_or(f64::NAN),
        reclusterings,
        recluster_mean_ms,
        detailed_staleness_ms: cadence_s * 500.0 + recluster_mean_ms,
        observation_bytes_per_s: report.bytes as f64 / wall,
        revision_bytes_per_s: revision_bytes as f64 / wall,
        cpu,
        stalled,
        dropped: viewers.as_ref().map_or(0, |v| v.dropped()),
        early_p50_ms,
        late_p50_ms,
        rss_mib,
    })
}

/// Per tick, in time order: from its last observation sent to the first marker of
/// `markers` (in the order they were put or arrived) past it, ms. A tick no marker
/// passed is left out.
fn latencies_of(
    sent_at: &std::collections::BTreeMap<i64, Instant>,
    markers: &[(Instant, i64)],
) -> Vec<f64> {
    let mut latencies = Vec::new();
    let mut i = 0usize;
    for (&t_ns, &sent) in sent_at {
        while i < markers.len() && markers[i].1 <= t_ns {
            i += 1;
        }
        if let Some(&(at, _)) = markers.get(i) {
            latencies.push(at.saturating_duration_since(sent).as_secs_f64() * 1e3);
        }
    }
    latencies
}

#[cfg(test)]
mod tests {
    use super::*;
    use jointplan_schemas::Command;

    #[test]
    fn a_ticks_latency_ends_at_the_first_marker_past_it() {
        let t0 = Instant::now();
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        // Ticks at 100, 200 and 300 ns sent at 0, 10 and 20 ms; markers at frontiers
        // 100 (not past the first tick), 250 (past the first two) and none past 300.
        let sent: std::collections::BTreeMap<i64, Instant> =
            [(100, at(0)), (200, at(10)), (300, at(20))].into();
        let markers = [(at(3), 100), (at(15), 250)];
        assert_eq!(latencies_of(&sent, &markers), vec![15.0, 5.0]);
    }

    #[test]
    fn commands_fill_the_time_between_a_robots_observations() {
        let obs = |robot: &str, t_ms: i64, v: Option<f64>| {
            let mut o = Observation::new(robot, t_ms * 1_000_000);
            o.command = v.map(|v| Command { v, omega: 0.1 });
            o
        };
        let played = with_commands(
            vec![
                obs("a", 0, Some(0.3)),
                obs("b", 0, None),
                obs("a", 300, Some(0.2)),
                obs("b", 300, Some(0.0)),
            ],
            300_000_000,
            100,
        );
        let seen: Vec<(&str, i64, Option<f64>)> = played
            .iter()
            .map(|o| (o.robot.as_str(), o.t_ns / 1_000_000, o.command.map(|c| c.v)))
            .collect();
        assert_eq!(
            seen,
            vec![
                ("a", 0, Some(0.3)),
                ("b", 0, None),
                ("a", 100, Some(0.3)),
                ("a", 200, Some(0.3)),
                ("a", 300, Some(0.2)),
                ("b", 300, Some(0.0)),
                ("a", 400, Some(0.2)),
                ("b", 400, Some(0.0)),
                ("a", 500, Some(0.2)),
                ("b", 500, Some(0.0)),
            ]
        );
    }
}
