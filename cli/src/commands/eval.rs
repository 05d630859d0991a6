//! `jointplan eval`: score a written plan against simulator ground truth, or report
//! dead reckoning against an MRCLAM dataset's Vicon ground truth.
//!
//! Ground truth is read here for evaluation only; it never feeds the recognizer.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args as ClapArgs;
use jointplan_datasets::eval::score;
use jointplan_datasets::sim::read_truth_csv;
use jointplan_schemas::{Plan, RobotNames};

/// Score a plan against ground truth, or (with `--mrclam`) dead reckoning against an
/// MRCLAM dataset's Vicon ground truth.
#[derive(Debug, ClapArgs)]
pub struct Args {
    /// The plan: a `plan.json`, or the folder holding it (simulator evaluation).
    #[arg(long, required_unless_present_any = ["mrclam", "families"])]
    pub plan: Option<PathBuf>,
    /// Ground truth CSV written by `jointplan simulate` (`robot,t_ns,action,group`).
    #[arg(long, required_unless_present_any = ["mrclam", "families"])]
    pub truth: Option<PathBuf>,
    /// An MRCLAM dataset folder: dead-reckoning error against Vicon (mean, p95, final,
    /// per robot) and event counts against measurement counts.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["plan", "truth"])]
    pub mrclam: Option<PathBuf>,
    /// Simulate, plan and score families of demonstrations that differ from the
    /// recorded trials (tick rate, jitter, drift, teams, maps, search patterns): all
    /// of them, or the ones named. Prints one row per family.
    #[arg(long, value_name = "NAME", num_args = 0.., conflicts_with_all = ["plan", "truth", "mrclam"])]
    pub families: Option<Vec<String>>,
    /// Seeds per family (`--families`).
    #[arg(long, default_value_t = 3, requires = "families")]
    pub seeds: u64,
    /// First seed (`--families`).
    #[arg(long, default_value_t = 0, requires = "families")]
    pub first_seed: u64,
    /// Pipeline configuration file (`--families`), as for `replay --config`.
    #[arg(long, value_name = "FILE", requires = "families")]
    pub config: Option<PathBuf>,
    /// Write the JSON report here instead of standard output.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// `eval --families`: the table, and a JSON report with `--out`.
fn families_report(args: &Args, names: &[String]) -> anyhow::Result<()> {
    use jointplan_app::families::{evaluate, table};
    use jointplan_datasets::families::{families, family_named};
    let chosen = if names.is_empty() {
        families()
    } else {
        names
            .iter()
            .map(|n| {
                family_named(n).with_context(|| {
                    let known: Vec<&str> = families().iter().map(|f| f.name).collect();
                    format!("unknown family {n:?}; families are {}", known.join(", "))
                })
            })
            .collect::<anyhow::Result<Vec<_>>>()?
    };
    let config = match &args.config {
        Some(path) => {
            use jointplan_dataflows::config::ConfigFormat;
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read {}", path.display()))?;
            jointplan_dataflows::Config::from_text(
                &text,
                ConfigFormat::of_path(path),
                jointplan_dataflows::Config::default(),
            )
            .map_err(|e| anyhow::anyhow!("{e} (in {})", path.display()))?
        }
        None => jointplan_dataflows::Config::default(),
    };
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut results = Vec::new();
    for f in &chosen {
        match f.open {
            None => eprintln!("{}: {}", f.name, f.about),
            Some(why) => eprintln!("{}: {} (open, below the targets: {why})", f.name, f.about),
        }
        results.push(evaluate(f, args.first_seed, args.seeds, &config, threads)?);
    }
    print!("{}", table(&results));
    if let Some(path) = &args.out {
        let json: Vec<serde_json::Value> = results
            .iter()
            .map(|r| {
                serde_json::json!({
                    "family": r.name,
                    "frame_accuracy": r.frame_accuracy(),
                    "edit_score": r.edit_score(),
                    "steps_per_segment": r.steps_per_segment(),
                    "recall": r.recall().iter().map(|(h, v)| (h.as_str(), *v)).collect::<BTreeMap<_, _>>(),
                    "runs": r.runs.iter().map(|(c, s)| serde_json::json!({"seed": c.seed, "trial": c.trial, "scores": s})).collect::<Vec<_>>(),
                })
            })
            .collect();
        std::fs::write(path, serde_json::to_string_pretty(&json)? + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}

/// Dead reckoning on an MRCLAM dataset: the commands integrated from the first Vicon
/// pose, compared with the Vicon pose nearest each tick.
fn mrclam_report(dir: &std::path::Path) -> anyhow::Result<serde_json::Value> {
    use jointplan_datasets::mrclam::{load, load_groundtruth, MrclamOptions};
    use jointplan_operators::events::EventTable;
    use jointplan_operators::memory::{Memory, MemoryParams};
    use jointplan_operators::odometry::{Odometry, OdometryParams, Posed};
    let options = MrclamOptions {
        initial_pose_from_groundtruth: true,
        ..MrclamOptions::default()
    };
    let data = load(dir, &options).with_context(|| format!("cannot load {}", dir.display()))?;
    let truth = load_groundtruth(dir)
        .with_context(|| format!("cannot load the ground truth of {}", dir.display()))?;
    let mut by_robot: BTreeMap<&str, Vec<(i64, f64, f64)>> = BTreeMap::new();
    for g in &truth {
        by_robot
            .entry(g.robot.as_str())
            .or_default()
            .push((g.t_ns, g.x, g.y));
    }
    let mut odometry = Odometry::new(OdometryParams {
        initial_poses: data.initial_poses.clone(),
    });
    let mut memory = Memory::new(MemoryParams::default());
    let table = EventTable::default();
    let mut errors: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut events: BTreeMap<String, u64> = BTreeMap::new();
    let mut detections = 0u64;
    let mut tagged = Vec::new();
    let mut names = RobotNames::default();
    for obs in &data.observations {
        let id = names.intern(&obs.robot);
        let pose = odometry.pose_of(id, obs);
        detections += obs.detections.len() as u64;
        let perceived = memory.perceive(Posed {
            id,
            pose: pose.clone(),
            detections: obs.detections.clone(),
        });
        tagged.clear();
        table.tag(&perceived, &mut tagged);
        for e in tagged.drain(..) {
            let kind = &table.rules[usize::from(e.rule)].kind;
            *events.entry(kind.clone()).or_default() += 1;
        }
        if let Some(track) = by_robot.get(obs.robot.as_str()) {
            let i = track
                .partition_point(|g| g.0 < obs.t_ns)
                .min(track.len().saturating_sub(1));
            if let Some(&(_, gx, gy)) = track.get(i) {
                errors
                    .entry(obs.robot.clone())
                    .or_default()
                    .push((pose.x - gx).hypot(pose.y - gy));
            }
        }
    }
    let mut robots = serde_json::Map::new();
    for (robot, e) in errors {
        let final_m = e.last().copied().unwrap_or(0.0);
        let mut v = e;
        v.sort_by(f64::total_cmp);
        let mean_m = v.iter().sum::<f64>() / v.len().max(1) as f64;
        let p95_m = v
            .get(((v.len().max(1) - 1) as f64 * 0.95).round() as usize)
            .copied()
            .unwrap_or(0.0);
        robots.insert(
            robot,
            serde_json::json!({"ticks": v.len(), "mean_m": mean_m, "p95_m": p95_m, "final_m": final_m}),
        );
    }
    let measurement_files = data.files.iter().filter(|f| f.file.contains("Measurement"));
    let (read, accepted) = measurement_files.fold((0, 0), |(r, a), f| {
        (r + f.counts.read(), a + f.counts.accepted())
    });
    Ok(serde_json::json!({
        "dataset": dir.display().to_string(),
        "dead_reckoning_error": robots,
        "measurement_rows": read,
        "measurement_rows_accepted": accepted,
        "detections": detections,
        "events": events,
        "unknown_barcodes": data.unknown_barcodes,
        "note": "events are distinct (tick, object) sightings in view: several sightings of one object in one tick make one event",
    }))
}

/// Runs `jointplan eval`.
pub fn run(args: Args) -> anyhow::Result<()> {
    if let Some(names) = &args.families {
        return families_report(&args, names);
    }
    let report = match (&args.mrclam, &args.plan, &args.truth) {
        (Some(dir), _, _) => serde_json::to_string_pretty(&mrclam_report(dir)?)?,
        (None, Some(plan_arg), Some(truth_arg)) => {
            let plan_path = if plan_arg.is_dir() {
                plan_arg.join("plan.json")
            } else {
                plan_arg.clone()
            };
            let text = std::fs::read_to_string(&plan_path)
                .with_context(|| format!("cannot read {}", plan_path.display()))?;
            let plan: Plan = serde_json::from_str(&text)
                .with_context(|| format!("{} is not a jointplan plan.json", plan_path.display()))?;
            let file = std::fs::File::open(truth_arg)
                .with_context(|| format!("cannot read {}", truth_arg.display()))?;
            let truth = read_truth_csv(std::io::BufReader::new(file))
                .with_context(|| format!("cannot parse {}", truth_arg.display()))?;
            serde_json::to_string_pretty(&score(&plan, &truth))?
        }
        _ => anyhow::bail!("give --plan and --truth, or --mrclam"),
    };
    match &args.out {
        Some(path) => std::fs::write(path, report + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?,
        None => println!("{report}"),
    }
    Ok(())
}
