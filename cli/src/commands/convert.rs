//! `jointplan convert`: observations between MCAP, Arrow IPC and Parquet, and from ROS 2
//! bags or MRCLAM folders into any of them.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args as ClapArgs;
use jointplan_io::{open_observations_with, Item, ReadOptions};

use super::topics::TopicArgs;

/// Convert between formats, chosen by extension.
///
/// With `--format mrclam --initial-pose groundtruth`, the first Vicon pose is stored as
/// the pose of each robot's first observation, so that a replay of the output starts
/// there as `replay --format mrclam --initial-pose groundtruth` does.
#[derive(Debug, ClapArgs)]
pub struct Args {
    /// Input file (`.mcap`, ROS 2 bags included, `.arrow`, `.parquet`), or with
    /// `--format mrclam` a folder in the UTIAS MRCLAM layout.
    pub input: PathBuf,
    /// Output file (`.mcap`, `.arrow`, `.parquet`).
    pub output: PathBuf,
    #[command(flatten)]
    pub read: super::input_args::InputArgs,
    #[command(flatten)]
    pub topics: TopicArgs,
    /// Quiet: no progress bar.
    #[arg(short, long)]
    pub quiet: bool,
}

/// Runs `jointplan convert`.
pub fn run(args: Args) -> anyhow::Result<()> {
    if args.read.is_mrclam() {
        return convert_mrclam(&args);
    }
    let patterns = args.topics.patterns(None)?;
    let mut source = open_observations_with(&args.input, &ReadOptions::all(), &patterns)
        .with_context(|| format!("cannot open {}", args.input.display()))?;
    let task = source.task().cloned();
    let bar =
        jointplan_app::progress::records(&format!("reading {}", args.input.display()), args.quiet);
    let mut observations = Vec::new();
    let mut rejected = jointplan_schemas::RejectCounts::default();
    let mut fault = None;
    for item in source.by_ref() {
        bar.inc(1);
        match item {
            Ok(Item::Observation(o)) => {
                rejected.accept();
                observations.push(o);
            }
            Ok(Item::Rejected { reason, .. }) => rejected.reject(&reason),
            Err(e) => {
                fault = Some(e);
                break;
            }
        }
    }
    bar.finish_and_clear();
    for ch in source.skipped_channels() {
        eprintln!(
            "skipped channel {} ({} messages): {}",
            ch.topic, ch.messages, ch.reason
        );
    }
    if let Some(e) = fault {
        return Err(anyhow::Error::new(e).context(format!(
            "cannot convert {}: {} records were read before the fault",
            args.input.display(),
            rejected.read()
        )));
    }
    jointplan_io::write_observations(&args.output, &observations, task.as_ref())
        .with_context(|| format!("cannot write {}", args.output.display()))?;
    println!(
        "converted {} -> {}: {}",
        args.input.display(),
        args.output.display(),
        rejected
    );
    Ok(())
}

/// `--format mrclam`: loads the folder (ticks as `replay --format mrclam` makes them) and
/// writes its observations; prints the rows of each file, read = accepted + rejected.
fn convert_mrclam(args: &Args) -> anyhow::Result<()> {
    let mut data = args.read.load_mrclam(&args.input)?;
    with_initial_poses(&mut data.observations, &data.initial_poses);
    jointplan_io::write_observations(&args.output, &data.observations, None)
        .with_context(|| format!("cannot write {}", args.output.display()))?;
    println!(
        "converted {} -> {}: {} observations of {} robots",
        args.input.display(),
        args.output.display(),
        data.observations.len(),
        data.robots.len()
    );
    println!("MRCLAM rows per file (read = accepted + rejected):");
    for line in jointplan_app::replay::mrclam_file_lines(&data) {
        println!("  {line}");
    }
    if !data.initial_poses.is_empty() {
        println!("  initial poses (the first ground-truth pose, as each robot's first pose):");
        for (robot, p) in &data.initial_poses {
            println!(
                "    {robot}: x {:.3} y {:.3} theta {:.3}",
                p.x, p.y, p.theta
            );
        }
    }
    Ok(())
}

/// Gives the first observation of each robot in `initial` that pose, unless it has one:
/// the odometry operator starts such a robot there, as from a configured initial pose.
pub fn with_initial_poses(
    observations: &mut [jointplan_schemas::Observation],
    initial: &std::collections::BTreeMap<String, jointplan_schemas::Pose2>,
) {
    let mut seen = std::collections::BTreeSet::new();
    for o in observations.iter_mut() {
        if seen.insert(o.robot.clone()) {
            if let Some(p) = initial.get(&o.robot) {
                o.pose.get_or_insert(*p);
            }
        }
    }
}
