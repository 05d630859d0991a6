//! The fleet bench: simulated fleets replayed with each worker count (and as a cluster
//! of processes over loopback), every fleet and configuration taking turns.
//!
//! A ratio of two fleets' times (`time(1000)/time(100)`) is only as good as the two
//! figures are comparable, and this machine's speed moves by more than a third within
//! an hour. So every fleet is simulated first, and each round replays every fleet with
//! every configuration once; the `repeat` rounds give each figure its median. A machine
//! that slows down or speeds up during the bench then weighs on all figures alike.
//! Reports only: nothing here asserts a time.

use std::time::{Duration, Instant};

use anyhow::Context;
use jointplan_dataflows::run::{run as run_pipeline, RunOptions, RunOutput, SourceItem};
use jointplan_dataflows::Config;
use jointplan_datasets::sim::{simulate, SimConfig};
use jointplan_schemas::Observation;

use crate::live::bench::{cpu_seconds, status_mib};

/// What to measure.
#[derive(Debug, Clone)]
pub struct FleetBench {
    /// Fleet sizes, robots (boxes = robots / 2).
    pub sizes: Vec<usize>,
    /// Worker counts of one process.
    pub workers: Vec<usize>,
    /// Above 1: also this many processes of one worker over loopback TCP.
    pub processes: usize,
    /// Rounds; each figure is the median over them.
    pub repeat: usize,
    pub seed: u64,
    /// `segment.solve_threads` of every run.
    pub solve_threads: usize,
}

/// How one configuration replayed one fleet.
#[derive(Debug, Clone)]
pub struct FleetRow {
    pub robots: usize,
    /// Workers of one process; 0 for the processes of one worker.
    pub workers: usize,
    pub records: usize,
    /// Event time the fleet spans, s.
    pub span_s: f64,
    pub simulated: Duration,
    /// Wall times, one per round, in round order.
    pub walls: Vec<Duration>,
    /// CPU times of the process, one per round (empty off Linux).
    pub cpus: Vec<Duration>,
    /// The largest peak resident memory of the process during a run, MiB.
    pub peak_mib: Option<f64>,
    /// The resident memory just before that run, MiB: mostly the simulated fleets the
    /// bench holds.
    pub before_mib: Option<f64>,
    pub groups: usize,
    pub clusters: u32,
    pub coalitions: usize,
}

impl FleetRow {
    /// The median wall time.
    pub fn wall(&self) -> Duration {
        median(self.walls.clone())
    }

    /// CPU time over wall time, medians.
    pub fn cores_busy(&self) -> Option<f64> {
        (!self.cpus.is_empty())
            .then(|| median(self.cpus.clone()).as_secs_f64() / self.wall().as_secs_f64().max(1e-9))
    }
}

/// Runs the bench; `progress` hears of each run as it starts.
pub fn bench_fleets(
    bench: &FleetBench,
    mut progress: impl FnMut(&str),
) -> anyhow::Result<Vec<FleetRow>> {
    anyhow::ensure!(
        bench.solve_threads >= 1,
        "--solve-threads must be at least 1"
    );
    let mut fleets = Vec::with_capacity(bench.sizes.len());
    for &n in &bench.sizes {
        progress(&format!("simulating {n} robots"));
        let started = Instant::now();
        let sim = simulate(&SimConfig::team(n, (n / 2).max(1), bench.seed))
            .with_context(|| format!("simulating {n} robots"))?;
        let simulated = started.elapsed();
        let mut config = Config {
            task: Some(sim.task.clone()),
            ..Config::default()
        };
        config.segment.solve_threads = bench.solve_threads;
        fleets.push((n, sim.observations, config, simulated));
    }
    // The configurations: worker counts, then (as 0) the processes of one worker; one
    // row per fleet and configuration, in the order each round runs them.
    let mut configurations: Vec<usize> = bench.workers.clone();
    if bench.processes > 1 {
        configurations.push(0);
    }
    let runs: Vec<(usize, usize)> = (0..fleets.len())
        .flat_map(|f| configurations.iter().map(move |&w| (f, w)))
        .collect();
    let mut rows: Vec<FleetRow> = runs
        .iter()
        .map(|&(f, w)| {
            let (n, obs, _, simulated) = &fleets[f];
            let times = || obs.iter().map(|o| o.t_ns);
            let span_s = match (times().min(), times().max()) {
                (Some(a), Some(b)) => (b - a) as f64 * 1e-9,
                _ => 0.0,
            };
            FleetRow {
                robots: *n,
                workers: w,
                records: obs.len(),
                span_s,
                simulated: *simulated,
                walls: Vec::new(),
                cpus: Vec::new(),
                peak_mib: None,
                before_mib: None,
                groups: 0,
                clusters: 0,
                coalitions: 0,
            }
        })
        .collect();
    let rounds = bench.repeat.max(1);
    for round in 0..rounds {
        for (&(f, w), row) in runs.iter().zip(&mut rows) {
            let (n, obs, config, _) = &fleets[f];
            progress(&format!(
                "round {}/{rounds}: {n} robots, {}",
                round + 1,
                what(w, bench.processes)
            ));
            reset_peak_memory();
            let rss_before = status_mib("VmRSS:");
            let cpu_before = cpu_seconds();
            let started = Instant::now();
            let out = if w == 0 {
                run_processes(obs, config, bench.processes)?
            } else {
                run_pipeline(source(obs), options(config, w))?
            };
            row.walls.push(started.elapsed());
            if let (Some(a), Some(b)) = (cpu_before, cpu_seconds()) {
                row.cpus.push(Duration::from_secs_f64((b - a).max(0.0)));
            }
            if let Some(peak) = status_mib("VmHWM:") {
                if row.peak_mib.is_none_or(|p| peak > p) {
                    row.peak_mib = Some(peak);
                    row.before_mib = rss_before;
                }
            }
            row.groups = out.stats.last_groups;
            row.clusters = out.plan.clusters;
            row.coalitions = out.plan.coalitions.len();
        }
    }
    Ok(rows)
}

/// `workers_W`, or `processes_P` for the cluster of processes (`workers` 0).
pub fn what(workers: usize, processes: usize) -> String {
    if workers == 0 {
        format!("processes_{processes}")
    } else {
        format!("workers_{workers}")
    }
}

/// Resets the process's peak resident memory (`VmHWM`) to what it holds now (Linux:
/// writing 5 to `/proc/self/clear_refs`), so the next reading is one run's peak. Off
/// Linux, or where that is not allowed, the peak stays the process's.
fn reset_peak_memory() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// Replays `obs` as `processes` timely processes of one worker over loopback TCP, each
/// on a thread of its own; returns process 0's output (the plan's).
pub fn run_processes(
    obs: &[Observation],
    config: &Config,
    processes: usize,
) -> anyhow::Result<RunOutput> {
    let dir = tempfile::tempdir().context("a temporary folder for the hostfile")?;
    let hostfile = dir.path().join("hosts");
    let mut addresses = Vec::with_capacity(processes);
    for _ in 0..processes {
        // A port that was free a moment ago: the OS picks it for a listener dropped now.
        let listener = std::net::TcpListener::bind("127.0.0.1:0").context("a loopback port")?;
        addresses.push(listener.local_addr()?.to_string());
    }
    std::fs::write(&hostfile, addresses.join("\n") + "\n")
        .with_context(|| format!("cannot write {}", hostfile.display()))?;
    let threads: Vec<_> = (0..processes)
        .map(|p| {
            let options = RunOptions {
                config: config.clone(),
                timely_args: vec![
                    "-n".into(),
                    processes.to_string(),
                    "-p".into(),
                    p.to_string(),
                    "-h".into(),
                    hostfile.display().to_string(),
                ],
                ..RunOptions::default()
            };
            let source = source(obs);
            std::thread::spawn(move || run_pipeline(source, options))
        })
        .collect();
    let mut primary = None;
    for (p, t) in threads.into_iter().enumerate() {
        let out = t
            .join()
            .map_err(|_| anyhow::anyhow!("process {p} of the cluster panicked"))??;
        if out.primary {
            primary = Some(out);
        }
    }
    primary.context("no process of the cluster held the plan")
}

/// The pipeline's source of a copy of `obs`.
pub fn source(obs: &[Observation]) -> impl Iterator<Item = SourceItem> + Send + 'static {
    Vec::from(obs).into_iter().map(SourceItem::Observation)
}

/// `config` on `workers` threads of one process.
pub fn options(config: &Config, workers: usize) -> RunOptions {
    RunOptions {
        config: config.clone(),
        timely_args: if workers > 1 {
            vec!["-w".into(), workers.to_string()]
        } else {
            Vec::new()
        },
        ..RunOptions::default()
    }
}

/// The median (the upper one of an even count).
pub fn median(mut v: Vec<Duration>) -> Duration {
    v.sort();
    v.get(v.len() / 2).copied().unwrap_or_default()
}
