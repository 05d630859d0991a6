//! `jointplan simulate`: the search-and-rescue demonstration, as MCAP plus ground truth.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use clap::Args as ClapArgs;
use jointplan_datasets::sim::{
    simulate, write_truth_csv, MapTransform, SearchPattern, SimConfig, Simulation, Variation,
};

/// How a fleet is laid out, for `--help`.
const FLEET_HELP: &str = "\
Fleets: each box has its own team, two robots who push it together plus up to two \
searchers who never push, in its own 12 m band of one long arena (base, corridor, \
search room, destination, west to east; bands stacked north). Bands are grouped \
into sites of 3, 1, 2, 1 and 2 bands, repeating, with 12 m of empty arena between \
sites: teams of one site meet and part at their shared edges, teams of different \
sites never come within 10 m of each other. Teams push at different times, as \
their searches take different lengths. One to three boxes give the original \
layout; `--robots 1000 --boxes 500` is a fleet of 500 pairs in 278 sites.";

/// The simulator's flags, shared by `simulate` and `publish --simulate`.
#[derive(Debug, Clone, ClapArgs)]
pub struct SimArgs {
    /// One of the four original trials (1–4: 502, 534, 729, 425 observations per robot).
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=4))]
    pub trial: Option<u8>,
    /// Exactly this many observations per robot (50–100000), the run tuned to that
    /// length as a trial is (overrides the trial's count).
    #[arg(long, value_name = "N")]
    pub observations: Option<usize>,
    /// Seed for routes, timing, noise and box placement.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Number of robots, 2 to 4 per box: the first two of each team push, the rest search.
    #[arg(long, default_value_t = 2)]
    pub robots: usize,
    /// Number of boxes (1–1000), one team and one band of the arena each.
    #[arg(long, default_value_t = 1)]
    pub boxes: usize,
    /// White noise on every logged position, standard deviation in metres.
    #[arg(long, default_value_t = 0.0, value_name = "M")]
    pub pose_jitter: f64,
    /// White noise on every logged heading, standard deviation in radians.
    #[arg(long, default_value_t = 0.0, value_name = "RAD")]
    pub heading_jitter: f64,
    /// Odometry drift: a scale error of this relative size (0.01 = 1 %) with heading
    /// drift of a tenth of it in rad per metre driven. Without it, each robot draws a
    /// scale error up to 1 % as in the trials.
    #[arg(long, value_name = "FRACTION")]
    pub drift: Option<f64>,
    /// How the teleoperators search: coverage (the trials' habit), lawnmower, spiral
    /// or random-walk.
    #[arg(long, default_value = "coverage", value_parser = parse_pattern)]
    pub search: SearchPattern,
    /// Mirror the arena east-west (the destination west of the base).
    #[arg(long)]
    pub mirror: bool,
    /// Turn the arena counter-clockwise about the origin by this many quarter turns.
    #[arg(long, default_value_t = 0, value_name = "N")]
    pub quarter_turns: u8,
    /// Scale every length (arena, robots, box, sensor ranges) by this factor.
    #[arg(long, default_value_t = 1.0, value_name = "X")]
    pub scale: f64,
    /// Boxes each team delivers one after another (1–3): after each delivery both
    /// pushers search again. Band m's boxes are numbered m·K+1 .. m·K+K.
    #[arg(long, default_value_t = 1, value_name = "K",
          value_parser = clap::value_parser!(u8).range(1..=3))]
    pub boxes_per_team: u8,
    /// The pusher that does not find the box waits in the base until its mate has
    /// found it, then drives straight there.
    #[arg(long)]
    pub waiting_mate: bool,
}

fn parse_pattern(s: &str) -> Result<SearchPattern, String> {
    SearchPattern::from_name(s).ok_or_else(|| {
        let names: Vec<&str> = SearchPattern::ALL.iter().map(|p| p.name()).collect();
        format!("unknown search pattern {s:?} (one of {})", names.join(", "))
    })
}

impl SimArgs {
    /// The simulator's configuration, logging every `tick_s` seconds.
    pub fn config(&self, tick_s: f64) -> SimConfig {
        SimConfig {
            trial: self.trial,
            seed: self.seed,
            robots: self.robots,
            boxes: self.boxes,
            tick_ns: (tick_s * 1e9).round() as i64,
            variation: Variation {
                pose_jitter_m: self.pose_jitter,
                heading_jitter_rad: self.heading_jitter,
                drift: self.drift,
                pattern: self.search,
                map: MapTransform {
                    mirror: self.mirror,
                    quarter_turns: self.quarter_turns,
                    scale: self.scale,
                },
                later_boxes: usize::from(self.boxes_per_team.saturating_sub(1)),
                waiting_mate: self.waiting_mate,
            },
            observations: self.observations,
            ..SimConfig::default()
        }
    }
}

/// Simulate a demonstration.
#[derive(Debug, ClapArgs)]
#[command(after_help = FLEET_HELP)]
pub struct Args {
    #[command(flatten)]
    pub sim: SimArgs,
    /// Logging period in seconds (0.05–10; the trials log at 0.5 s, 2 Hz).
    #[arg(long, default_value_t = 0.5, value_name = "S")]
    pub tick: f64,
    /// Output file: `.mcap`, `.arrow` or `.parquet`; the ground truth goes beside it
    /// as `<stem>.truth.csv`.
    #[arg(long, default_value = "trial.mcap")]
    pub out: PathBuf,
}

/// Robot counts are listed one by one up to this many robots, summarised beyond.
const LIST_ROBOTS_MAX: usize = 10;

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
    write_simulation(&sim, out)?;
    Ok(sim)
}

/// Writes observations (with the task map) to `out` and the truth beside it.
fn write_simulation(sim: &Simulation, out: &Path) -> anyhow::Result<()> {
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
    w.flush()
        .with_context(|| format!("cannot write {}", truth.display()))?;
    Ok(())
}

/// Runs `jointplan simulate`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let config = args.sim.config(args.tick);
    let started = Instant::now();
    let sim = simulate(&config).context("simulation failed")?;
    let simulated = started.elapsed();
    write_simulation(&sim, &args.out)?;
    let written = started.elapsed().saturating_sub(simulated);
    let mut per_robot: BTreeMap<&str, usize> = BTreeMap::new();
    for o in &sim.observations {
        *per_robot.entry(o.robot.as_str()).or_default() += 1;
    }
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "wrote {} ({} observations)",
        args.out.display(),
        sim.observations.len()
    )?;
    if per_robot.len() <= LIST_ROBOTS_MAX {
        for (robot, n) in &per_robot {
            writeln!(out, "  {robot}: {n} observations")?;
        }
    } else {
        let least = per_robot.values().min().copied().unwrap_or(0);
        let most = per_robot.values().max().copied().unwrap_or(0);
        let each = if least == most {
            format!("{least}")
        } else {
            format!("{least} to {most}")
        };
        writeln!(
            out,
            "  {} robots, {each} observations each",
            per_robot.len()
        )?;
    }
    writeln!(
        out,
        "wrote {} (ground truth, for evaluation only)",
        truth_path(&args.out).display()
    )?;
    writeln!(
        out,
        "simulated in {:.2} s, wrote the files in {:.2} s",
        simulated.as_secs_f64(),
        written.as_secs_f64()
    )?;
    Ok(())
}
