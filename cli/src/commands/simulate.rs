//! `jointplan simulate`: the search-and-rescue demonstration, as MCAP plus ground truth.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args as ClapArgs;
use jointplan_datasets::sim::{simulate, write_truth_csv, SimConfig, Simulation};

/// Simulate a demonstration.
#[derive(Debug, ClapArgs)]
pub struct Args {
    /// One of the four original trials (1–4: 502, 534, 729, 425 observations per robot).
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=4))]
    pub trial: Option<u8>,
    /// Seed for routes, timing, noise and box placement.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Number of robots (pairs per box).
    #[arg(long, default_value_t = 2)]
    pub robots: usize,
    /// Number of boxes.
    #[arg(long, default_value_t = 1)]
    pub boxes: usize,
    /// Output file: `.mcap`, `.arrow` or `.parquet`; the ground truth goes beside it
    /// as `<stem>.truth.csv`.
    #[arg(long, default_value = "trial.mcap")]
    pub out: PathBuf,
}

/// The ground-truth path beside an output file: `x.mcap` → `x.truth.csv`.
pub fn truth_path(out: &Path) -> PathBuf {
    let stem = out
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    out.with_file_name(format!("{stem}.truth.csv"))
}

/// Simulates and writes observations and truth.
pub fn simulate_to(config: &SimConfig, out: &Path) -> anyhow::Result<Simulation> {
    let sim = simulate(config).context("simulation failed")?;
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    jointplan_io::write_observations(out, &sim.observations, Some(&sim.task))
        .with_context(|| format!("cannot write {}", out.display()))?;
    let truth = truth_path(out);
    let file = std::fs::File::create(&truth)
        .with_context(|| format!("cannot write {}", truth.display()))?;
    let mut w = std::io::BufWriter::new(file);
    write_truth_csv(&mut w, &sim.truth)?;
    std::io::Write::flush(&mut w)?;
    Ok(sim)
}

/// Runs `jointplan simulate`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let config = SimConfig {
        trial: args.trial,
        seed: args.seed,
        robots: args.robots,
        boxes: args.boxes,
        ..SimConfig::default()
    };
    let sim = simulate_to(&config, &args.out)?;
    let mut per_robot: std::collections::BTreeMap<&str, usize> = Default::default();
    for o in &sim.observations {
        *per_robot.entry(o.robot.as_str()).or_default() += 1;
    }
    println!(
        "wrote {} ({} observations)",
        args.out.display(),
        sim.observations.len()
    );
    for (robot, n) in per_robot {
        println!("  {robot}: {n} observations");
    }
    println!(
        "wrote {} (ground truth, for evaluation only)",
        truth_path(&args.out).display()
    );
    Ok(())
}
