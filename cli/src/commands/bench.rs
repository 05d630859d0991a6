//! `jointplan bench`: throughput and latency figures, and incremental against
//! from-scratch. Reports; asserts nothing (machines are shared and noisy).
//!
//! Figures, on a simulated trial: records/s replaying it (and a simulated team); wall
//! time per sparse revision (an input tick that does not re-cluster) and per
//! re-clustering tick, in a run that brings the plan up to date after every tick as in
//! live use; and the total cost of keeping the plan current that way against
//! recomputing it from scratch (a batch run over everything so far) at every tick, and
//! at every re-clustering boundary. On MRCLAM Dataset 7 (when `../shared` is there):
//! load time, replay with re-clustering every 5 s of event time on 1 and 2 workers, one
//! batch plan, and a batch plan from scratch at every 5 s boundary. With `--fleets`,
//! only simulated fleets of the given sizes, replayed with each worker count.

use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args as ClapArgs;
use jointplan_app::fleets::{self, median, options, source, FleetBench, FleetRow};
use jointplan_app::live::bench::{LiveBenchRow, LiveLoad};
use jointplan_dataflows::run::{run as run_pipeline, RunOptions};
use jointplan_dataflows::Config;
use jointplan_datasets::sim::{simulate, SimConfig};
use jointplan_operators::segment::SegmentParams;
use jointplan_schemas::Observation;

/// Measure jointplan.
#[derive(Debug, ClapArgs)]
pub struct Args {
    /// The trial to replay.
    #[arg(long, default_value_t = 1)]
    pub trial: u8,
    /// Simulation seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Robots in the simulated team (boxes = robots / 2).
    #[arg(long, default_value_t = 20)]
    pub team: usize,
    /// Repetitions of each throughput run (the median is reported).
    #[arg(long, default_value_t = 5)]
    pub repeat: usize,
    /// Worker counts to measure the trial replay with.
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    pub workers: Vec<usize>,
    /// Skip the from-scratch comparisons (they run one batch plan per tick, and per
    /// cadence boundary).
    #[arg(long)]
    pub no_scratch: bool,
    /// An MRCLAM folder to measure (default: Dataset 7 under `../shared`, if present).
    #[arg(long, value_name = "DIR")]
    pub mrclam: Option<std::path::PathBuf>,
    /// Skip the MRCLAM figures.
    #[arg(long)]
    pub no_mrclam: bool,
    /// Skip the simulated team.
    #[arg(long)]
    pub no_team: bool,
    /// Fleet sizes to replay (robots; boxes = robots / 2), `--repeat` times per worker
    /// count: median wall time and range, event time per wall time, cores kept busy,
    /// and the process's peak memory so far.
    #[arg(long, value_delimiter = ',', value_name = "N,...")]
    pub fleets: Vec<usize>,
    /// Fleets: also replay each fleet as this many timely processes of one worker,
    /// connected over loopback TCP (threads of this process, each a process of a
    /// `-n N` cluster: the data crosses real sockets and timely's serializer). 1: none.
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub processes: usize,
    /// Fleets: the threads each worker solves a re-clustering's group problems on
    /// (`segment.solve_threads`, default 2). 1 leaves the parallelism to the workers,
    /// to see how the dataflow alone scales with `--workers`.
    #[arg(long, value_name = "N")]
    pub solve_threads: Option<usize>,
    /// Live: fleet sizes to play at real time through `serve` and a publisher over
    /// loopback Zenoh, each with every `--cadences` value: sparse latency p50/p99,
    /// detailed staleness, bytes per second per channel, CPU.
    #[arg(long, value_delimiter = ',', value_name = "N,...")]
    pub live: Vec<usize>,
    /// Live: detailed cadences to sweep, seconds of event time.
    #[arg(
        long,
        value_delimiter = ',',
        value_name = "S,...",
        default_value = "1,2,3,4,5,10"
    )]
    pub cadences: Vec<f64>,
    /// Live: event seconds played per configuration.
    #[arg(long, value_name = "S", default_value_t = 30.0)]
    pub live_seconds: f64,
    /// Live: event time per wall time the fleet is played at (60: an hour of a
    /// demonstration in a minute, to see the server's memory over long runs).
    #[arg(long, value_name = "X", default_value_t = 1.0)]
    pub live_speed: f64,
    /// Live: each robot's period between observations, ms of event time (300: about
    /// 3.3 Hz telemetry; 500: the simulator's own rate).
    #[arg(long, value_name = "MS", default_value_t = 300)]
    pub live_tick_ms: u64,
    /// Live: also stream each robot's motor command every this many ms between its
    /// observations (100: 10 Hz commands beside the telemetry, as a teleoperated robot
    /// sends them), as command-only observations. 0: telemetry only.
    #[arg(long, value_name = "MS", default_value_t = 100)]
    pub live_command_ms: u64,
    /// Live: the server's worker threads (timely `-w`).
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub live_workers: usize,
    /// Live: the publisher lets Zenoh batch each tick's messages
    /// (`publish --batched`).
    #[arg(long)]
    pub live_batched: bool,
    /// Live: run each configuration again with this many viewers that connect and
    /// never read (half plan pages, half Foxglove clients), to see that they do not
    /// slow ingestion and are dropped.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub stalled_viewers: usize,
    /// Live: also draw the sparse latency and the detailed staleness against the
    /// cadence, one line per fleet size, into this PNG file.
    #[arg(long, value_name = "FILE.png")]
    pub plot: Option<std::path::PathBuf>,
}

/// Plays each fleet size with each cadence through `serve` over loopback Zenoh and
/// prints one row per configuration.
fn bench_live(
    sizes: &[usize],
    cadences: &[f64],
    seconds: f64,
    seed: u64,
    stalled: usize,
    plot: Option<&std::path::Path>,
    load: LiveLoad,
) -> anyhow::Result<()> {
    anyhow::ensure!(
        seconds.is_finite() && seconds > 0.0,
        "--live-seconds must be > 0"
    );
    anyhow::ensure!(
        load.speed.is_finite() && load.speed > 0.0,
        "--live-speed must be > 0"
    );
    anyhow::ensure!(load.tick_ms > 0, "--live-tick-ms must be > 0");
    if let Some(c) = load.command_ms {
        anyhow::ensure!(
            c < load.tick_ms,
            "--live-command-ms ({c} ms) must be below --live-tick-ms ({} ms); \
             --live-command-ms 0 streams telemetry only",
            load.tick_ms
        );
    }
    let commands = load
        .command_ms
        .map_or(String::new(), |c| format!(" and a command every {c} ms"));
    println!(
        "\n-- live: serve + publisher over loopback Zenoh, simulated fleets at {}x real time, \
         an observation per robot every {} ms{commands}, {seconds} s of event time each, \
         {} server worker(s)",
        load.speed, load.tick_ms, load.workers
    );
    println!(
        "   p50/p99: a tick's last observation sent -> the server publishes progress past it; \
         sub: -> that marker reaches a subscriber beside the publisher; srv: the server's part"
    );
    println!(
        "{:>6} {:>8} {:>7} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>7} {:>10} {:>11} {:>10} {:>10} {:>5} {:>10} {:>8}",
        "robots",
        "cadence",
        "ticks",
        "p50 ms",
        "p99 ms",
        "sub p50",
        "sub p99",
        "srv p50",
        "srv p99",
        "reclus",
        "reclus ms",
        "stale ms",
        "obs B/s",
        "rev B/s",
        "cpu",
        "viewers",
        "dropped"
    );
    // With stalled viewers: without viewers, with viewers that all read, and with
    // `stalled` of them that never read.
    let mut rows = Vec::new();
    let runs: Vec<Option<usize>> = if stalled > 0 {
        vec![None, Some(0), Some(stalled)]
    } else {
        vec![None]
    };
    for &n in sizes {
        for &c in cadences {
            for &stall in &runs {
                anyhow::ensure!(c.is_finite() && c > 0.0, "--cadences must be > 0");
                let port = std::net::TcpListener::bind("127.0.0.1:0")
                    .and_then(|l| l.local_addr())
                    .context("no free loopback port")?
                    .port();
                let row = jointplan_app::live::bench::bench_live(
                    n,
                    c,
                    seconds,
                    seed,
                    &format!("tcp/127.0.0.1:{port}"),
                    stall,
                    load,
                )?;
                println!(
                "{:>6} {:>7}s {:>7} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>7} {:>10.1} {:>11.0} {:>10.0} {:>10.0} {:>5.2} {:>10} {:>8}",
                row.robots,
                row.cadence_s,
                row.ticks,
                row.sparse_p50_ms,
                row.sparse_p99_ms,
                row.received_p50_ms,
                row.received_p99_ms,
                row.server_p50_ms,
                row.server_p99_ms,
                row.reclusterings,
                row.recluster_mean_ms,
                row.detailed_staleness_ms,
                row.observation_bytes_per_s,
                row.revision_bytes_per_s,
                row.cpu,
                row.stalled.map_or("-".to_string(), |n| format!("{n} stalled")),
                row.dropped
            );
                println!("{}", keeping_up(&row));
                rows.push(row);
            }
        }
    }
    if let Some(path) = plot {
        crate::live_plot::live_plot_png(&rows, path)?;
        println!("plot: {}", path.display());
    }
    Ok(())
}

/// Whether a live row kept up: the sparse latency's median early and late in the
/// run, and resident memory at each quarter of its event time.
fn keeping_up(row: &LiveBenchRow) -> String {
    let end = row.rss_mib.last().map_or(0.0, |&(t, _)| t);
    let at = |q: f64| {
        row.rss_mib
            .iter()
            .find(|&&(t, _)| t >= q * end)
            .map_or("-".to_string(), |&(t, m)| format!("{m:.0} MiB at {t:.0} s"))
    };
    format!(
        "       p50 first third {:.2} ms, last third {:.2} ms; memory {}, {}, {}, {}",
        row.early_p50_ms,
        row.late_p50_ms,
        at(0.25),
        at(0.5),
        at(0.75),
        at(1.0)
    )
}

/// Replays simulated fleets of each size in `sizes` with each worker count (and as
/// `processes` processes), `repeat` rounds of every fleet and configuration taking
/// turns (see [`jointplan_app::fleets`]), and prints the median wall time with the
/// range, event time over wall time, the cores kept busy (CPU time over wall time) and
/// the peak memory of a run.
fn bench_fleets(
    sizes: &[usize],
    workers: &[usize],
    processes: usize,
    repeat: usize,
    seed: u64,
    solve_threads: Option<usize>,
) -> anyhow::Result<()> {
    let repeat = repeat.max(1);
    let solve = solve_threads.unwrap_or(SegmentParams::default().solve_threads);
    println!(
        "\n-- fleets (boxes = robots / 2; median of {repeat} rounds, every fleet and \
         configuration taking turns in each; at most {solve} solve thread(s) per worker, and \
         no more than its share of the cores)"
    );
    let bench = FleetBench {
        sizes: sizes.to_vec(),
        workers: workers.to_vec(),
        processes,
        repeat,
        seed,
        solve_threads: solve,
    };
    let rows = fleets::bench_fleets(&bench, |what| eprintln!("bench: {what}"))?;
    for row in &rows {
        let wall = row.wall().as_secs_f64();
        let range = if repeat > 1 {
            let lo = row.walls.iter().min().map_or(0.0, Duration::as_secs_f64);
            let hi = row.walls.iter().max().map_or(0.0, Duration::as_secs_f64);
            format!(" ({lo:.2}–{hi:.2})")
        } else {
            String::new()
        };
        let mib = |m: Option<f64>| m.map_or("?".into(), |m| format!("{m:.0} MiB"));
        println!(
            "fleet/{}_robots/{:<10} {:>8} records, {:>6.1} s of event time \
             (simulated in {:.1} s): replay {wall:>7.2} s{range} = {:>6.1}x real time, \
             {} cores busy, {} groups, {} clusters, {} coalitions, peak memory {} \
             ({} held before the run)",
            row.robots,
            fleets::what(row.workers, processes),
            row.records,
            row.span_s,
            row.simulated.as_secs_f64(),
            row.span_s / wall.max(1e-9),
            row.cores_busy().map_or("?".into(), |c| format!("{c:.2}")),
            row.groups,
            row.clusters,
            row.coalitions,
            mib(row.peak_mib),
            mib(row.before_mib),
        );
    }
    let at = |n: usize, w: usize| {
        rows.iter()
            .find(|r| r.robots == n && r.workers == w)
            .map(FleetRow::wall)
    };
    let ratio = |a: Duration, b: Duration| a.as_secs_f64() / b.as_secs_f64().max(1e-9);
    for &w in workers {
        if let (Some(small), Some(big)) = (at(100, w), at(1000, w)) {
            println!(
                "fleet: time(1000)/time(100) at {w} worker(s) = {:.1}",
                ratio(big, small)
            );
        }
    }
    for &n in sizes {
        if let (Some(one), Some(two)) = (at(n, 1), at(n, 2)) {
            println!(
                "fleet: {n} robots, 2 workers / 1 worker speed-up = {:.2}x",
                ratio(one, two)
            );
        }
        if let (Some(one), Some(many)) = (at(n, 1), at(n, 0)) {
            println!(
                "fleet: {n} robots, {processes} processes / 1 worker speed-up = {:.2}x",
                ratio(one, many)
            );
        }
    }
    Ok(())
}

/// Total wall time of batch plans from scratch over every prefix `obs[..=i]` that ends
/// at one of `cuts` (times in ns, ascending); returns the time and the number of plans.
fn from_scratch(
    obs: &[Observation],
    cuts: &[i64],
    config: &Config,
) -> anyhow::Result<(Duration, usize)> {
    let batch = Config {
        segment: jointplan_operators::segment::SegmentParams {
            recluster_every_ms: None,
            ..config.segment.clone()
        },
        ..config.clone()
    };
    let mut total = Duration::ZERO;
    for &cut in cuts {
        let upto = obs.partition_point(|o| o.t_ns <= cut);
        let started = Instant::now();
        run_pipeline(source(&obs[..upto]), options(&batch, 1))?;
        total += started.elapsed();
    }
    Ok((total, cuts.len()))
}

/// Re-clustering boundaries (ns) every `every_ms` of event time over `obs`, and its end.
fn boundaries(obs: &[Observation], every_ms: i64) -> Vec<i64> {
    let (Some(first), Some(last)) = (
        obs.iter().map(|o| o.t_ns).min(),
        obs.iter().map(|o| o.t_ns).max(),
    ) else {
        return Vec::new();
    };
    let every = every_ms.max(1) * 1_000_000;
    let mut out = Vec::new();
    let mut b = (first / 1_000_000).div_euclid(every_ms.max(1)) * every + every;
    while b < last {
        out.push(b);
        b += every;
    }
    out.push(last);
    out
}

fn percentile(sorted: &[u64], p: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn throughput(
    name: &str,
    obs: &[Observation],
    config: &Config,
    workers: usize,
    repeat: usize,
) -> anyhow::Result<Duration> {
    let mut walls = Vec::new();
    for _ in 0..repeat.max(1) {
        let started = Instant::now();
        run_pipeline(source(obs), options(config, workers))?;
        walls.push(started.elapsed());
    }
    let m = median(walls);
    println!(
        "{name:<44} {:>7} records  {:>9.1} ms  {:>10.0} records/s",
        obs.len(),
        m.as_secs_f64() * 1e3,
        obs.len() as f64 / m.as_secs_f64()
    );
    Ok(m)
}

/// Runs `jointplan bench`.
pub fn run(args: Args) -> anyhow::Result<()> {
    if !args.live.is_empty() {
        return bench_live(
            &args.live,
            &args.cadences,
            args.live_seconds,
            args.seed,
            args.stalled_viewers,
            args.plot.as_deref(),
            LiveLoad {
                speed: args.live_speed,
                tick_ms: args.live_tick_ms,
                command_ms: (args.live_command_ms > 0).then_some(args.live_command_ms),
                workers: args.live_workers.max(1),
                batched: args.live_batched,
            },
        );
    }
    let config = Config {
        task: None,
        ..Config::default()
    };
    let trial =
        simulate(&SimConfig::trial(args.trial, args.seed)).context("simulating the trial")?;
    let config = Config {
        task: Some(trial.task.clone()),
        ..config
    };
    println!(
        "jointplan bench: trial {} seed {}, {} cores",
        args.trial,
        args.seed,
        std::thread::available_parallelism().map_or(1, |n| n.get())
    );
    println!("\n-- replay throughput (median of {})", args.repeat);
    if !args.fleets.is_empty() {
        return bench_fleets(
            &args.fleets,
            &args.workers,
            args.processes,
            args.repeat,
            args.seed,
            args.solve_threads,
        );
    }
    let mut one_worker = None;
    for &w in &args.workers {
        let d = throughput(
            &format!("replay/trial{}/workers_{w}", args.trial),
            &trial.observations,
            &config,
            w,
            args.repeat,
        )?;
        if w == 1 {
            one_worker = Some(d);
        }
    }
    if !args.no_team {
        let team = simulate(&SimConfig::team(
            args.team,
            (args.team / 2).max(1),
            args.seed,
        ))
        .context("simulating the team")?;
        let team_config = Config {
            task: Some(team.task.clone()),
            ..Config::default()
        };
        for &w in &args.workers {
            throughput(
                &format!("replay/team{}/workers_{w}", args.team),
                &team.observations,
                &team_config,
                w,
                args.repeat.min(3),
            )?;
        }
    }

    println!("\n-- live: plan brought up to date after every tick");
    let live = run_pipeline(
        source(&trial.observations),
        RunOptions {
            sync_every_tick: true,
            ..options(&config, 1)
        },
    )?;
    let mut sparse: Vec<u64> = live
        .ticks
        .iter()
        .filter(|t| !t.reclustered)
        .map(|t| t.wall_ns)
        .collect();
    let mut dense: Vec<u64> = live
        .ticks
        .iter()
        .filter(|t| t.reclustered)
        .map(|t| t.wall_ns)
        .collect();
    sparse.sort_unstable();
    dense.sort_unstable();
    let incremental_total: u64 = live.ticks.iter().map(|t| t.wall_ns).sum();
    println!(
        "sparse revision (tick without re-clustering)  n={:<5} median {:>8.3} ms  p95 {:>8.3} ms",
        sparse.len(),
        percentile(&sparse, 0.5) as f64 * 1e-6,
        percentile(&sparse, 0.95) as f64 * 1e-6
    );
    println!(
        "re-clustering tick                            n={:<5} median {:>8.3} ms  p95 {:>8.3} ms",
        dense.len(),
        percentile(&dense, 0.5) as f64 * 1e-6,
        percentile(&dense, 0.95) as f64 * 1e-6
    );
    println!(
        "incremental, whole trial                      {:>8.1} ms over {} ticks",
        incremental_total as f64 * 1e-6,
        live.ticks.len()
    );

    if !args.no_scratch {
        let mut obs = trial.observations.clone();
        obs.sort_by_key(|o| o.t_ns);
        let mut ticks: Vec<i64> = obs.iter().map(|o| o.t_ns).collect();
        ticks.dedup();
        let every_ms = config.segment.recluster_every_ms.unwrap_or(5_000).max(1) as i64;
        let incremental_s = (incremental_total as f64 * 1e-9).max(1e-9);
        println!("\n-- from scratch: a batch plan over everything so far");
        let (per_tick, n) = from_scratch(&obs, &ticks, &config)?;
        println!(
            "from scratch at every tick                    {:>8.1} ms over {n} plans",
            per_tick.as_secs_f64() * 1e3
        );
        println!(
            "ratio from-scratch / incremental, every tick  {:>8.1}x",
            per_tick.as_secs_f64() / incremental_s
        );
        let (per_boundary, n) = from_scratch(&obs, &boundaries(&obs, every_ms), &config)?;
        println!(
            "from scratch at every {:>4.1} s boundary        {:>8.1} ms over {n} plans",
            every_ms as f64 * 1e-3,
            per_boundary.as_secs_f64() * 1e3
        );
        println!(
            "ratio from-scratch / incremental, boundaries  {:>8.1}x",
            per_boundary.as_secs_f64() / incremental_s
        );
    }
    if !args.no_mrclam {
        let default = std::path::Path::new("../shared/datasets/mrclam/MRCLAM_Dataset7");
        match &args.mrclam {
            Some(dir) => bench_mrclam(dir, &args)?,
            None if default.is_dir() => bench_mrclam(default, &args)?,
            // Said, not skipped silently: the default is relative to where bench runs.
            None => println!(
                "\n-- MRCLAM: skipped, {} is not a folder here (give --mrclam DIR, or \
                 --no-mrclam)",
                default.display()
            ),
        }
    }
    if let Some(d) = one_worker {
        println!("\ntrial replay, 1 worker: {:.1} ms", d.as_secs_f64() * 1e3);
    }
    Ok(())
}

/// The MRCLAM figures (see the module docs).
fn bench_mrclam(dir: &std::path::Path, args: &Args) -> anyhow::Result<()> {
    use jointplan_datasets::mrclam::{load, MrclamOptions};
    use jointplan_schemas::ObjectKind;
    println!("\n-- MRCLAM: {}", dir.display());
    let started = Instant::now();
    let data = load(dir, &MrclamOptions::default())
        .with_context(|| format!("cannot load {}", dir.display()))?;
    let load_wall = started.elapsed();
    let rows: u64 = data.files.iter().map(|f| f.counts.read()).sum();
    println!(
        "load (parse, aggregate into 0.5 s ticks)      {:>8.1} ms  {rows} rows, {} observations",
        load_wall.as_secs_f64() * 1e3,
        data.observations.len()
    );
    let mut config = Config::default();
    config.hammer.approach_kinds = vec![ObjectKind::Robot, ObjectKind::Landmark];
    let obs = data.observations;
    for &w in &args.workers {
        let mut walls = Vec::new();
        let mut last = None;
        for _ in 0..args.repeat.max(1) {
            let started = Instant::now();
            last = Some(run_pipeline(source(&obs), options(&config, w))?);
            walls.push(started.elapsed());
        }
        let fastest = walls.iter().min().copied().unwrap_or_default();
        let m = median(walls);
        let (k, reclusterings, recluster_ms) = last.map_or((0, 0, 0.0), |o| {
            (
                o.plan.clusters,
                o.stats.reclusterings,
                o.stats.recluster_wall_ns as f64 * 1e-6,
            )
        });
        println!(
            "replay, re-cluster every 5 s, workers_{w}       {:>8.1} ms  ({reclusterings} re-clusterings, {recluster_ms:.0} ms; {k} clusters)",
            m.as_secs_f64() * 1e3
        );
        println!(
            "  with loading                                {:>8.1} ms  (median of {}; fastest {:.1} ms)",
            (m + load_wall).as_secs_f64() * 1e3,
            args.repeat.max(1),
            (fastest + load_wall).as_secs_f64() * 1e3
        );
    }
    let batch = Config {
        segment: jointplan_operators::segment::SegmentParams {
            recluster_every_ms: None,
            ..config.segment.clone()
        },
        ..config.clone()
    };
    let started = Instant::now();
    run_pipeline(source(&obs), options(&batch, 1))?;
    println!(
        "one batch plan at the end                     {:>8.1} ms",
        started.elapsed().as_secs_f64() * 1e3
    );
    if !args.no_scratch {
        let mut sorted = obs.clone();
        sorted.sort_by_key(|o| o.t_ns);
        let (total, n) = from_scratch(&sorted, &boundaries(&sorted, 5_000), &config)?;
        println!(
            "from scratch at every 5 s boundary            {:>8.1} ms over {n} plans",
            total.as_secs_f64() * 1e3
        );
    }
    Ok(())
}
