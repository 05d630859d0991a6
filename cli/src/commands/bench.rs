//! `jointplan bench`: throughput and latency figures, and incremental against
//! from-scratch. Reports; asserts nothing (machines are shared and noisy).
//!
//! Figures: records/s replaying a simulated trial and a simulated team; wall time per
//! sparse revision (an input tick that does not re-cluster) and per re-clustering
//! tick, in a run that brings the plan up to date after every tick as in live use;
//! and the total cost of keeping the plan current incrementally against recomputing
//! it from scratch (a batch run over everything so far) at the same cadence.

use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args as ClapArgs;
use jointplan_dataflows::run::{run as run_pipeline, RunOptions, SourceItem};
use jointplan_dataflows::Config;
use jointplan_datasets::sim::{simulate, SimConfig};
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
    /// Skip the from-scratch comparison (it runs one batch plan per cadence boundary).
    #[arg(long)]
    pub no_scratch: bool,
}

fn source(obs: &[Observation]) -> impl Iterator<Item = SourceItem> + Send + 'static {
    Vec::from(obs).into_iter().map(SourceItem::Observation)
}

fn options(config: &Config, workers: usize) -> RunOptions {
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

fn median(mut v: Vec<Duration>) -> Duration {
    v.sort();
    v.get(v.len() / 2).copied().unwrap_or_default()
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
        println!("\n-- from scratch: a batch plan over everything so far, at every re-clustering boundary");
        let every_ms = config.segment.recluster_every_ms.unwrap_or(5_000).max(1) as i64;
        let batch = Config {
            segment: jointplan_operators::segment::SegmentParams {
                recluster_every_ms: None,
                ..config.segment.clone()
            },
            ..config.clone()
        };
        let t0 = trial.observations.first().map_or(0, |o| o.t_ns);
        let t1 = trial.observations.last().map_or(0, |o| o.t_ns);
        let mut boundary_ms = (t0 / 1_000_000).div_euclid(every_ms) * every_ms + every_ms;
        let mut scratch = Duration::ZERO;
        let mut runs = 0;
        while boundary_ms * 1_000_000 <= t1 + every_ms * 1_000_000 {
            let upto: Vec<Observation> = trial
                .observations
                .iter()
                .filter(|o| o.t_ns / 1_000_000 <= boundary_ms)
                .cloned()
                .collect();
            let started = Instant::now();
            run_pipeline(source(&upto), options(&batch, 1))?;
            scratch += started.elapsed();
            runs += 1;
            boundary_ms += every_ms;
        }
        println!(
            "from scratch, whole trial                     {:>8.1} ms over {runs} plans",
            scratch.as_secs_f64() * 1e3
        );
        let ratio = scratch.as_secs_f64() / (incremental_total as f64 * 1e-9).max(1e-9);
        println!("ratio from-scratch / incremental              {ratio:>8.1}x");
    }
    if let Some(d) = one_worker {
        println!("\ntrial replay, 1 worker: {:.1} ms", d.as_secs_f64() * 1e3);
    }
    Ok(())
}
