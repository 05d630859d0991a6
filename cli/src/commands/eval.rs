//! `jointplan eval`: score a written plan against simulator ground truth.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args as ClapArgs;
use jointplan_datasets::eval::score;
use jointplan_datasets::sim::read_truth_csv;
use jointplan_schemas::Plan;

/// Score a plan against ground truth.
#[derive(Debug, ClapArgs)]
pub struct Args {
    /// The plan: a `plan.json`, or the folder holding it.
    #[arg(long)]
    pub plan: PathBuf,
    /// Ground truth CSV written by `jointplan simulate` (`robot,t_ns,action,group`).
    #[arg(long)]
    pub truth: PathBuf,
    /// Write the JSON report here instead of standard output.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Runs `jointplan eval`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let plan_path = if args.plan.is_dir() {
        args.plan.join("plan.json")
    } else {
        args.plan.clone()
    };
    let plan: Plan = serde_json::from_str(
        &std::fs::read_to_string(&plan_path)
            .with_context(|| format!("cannot read {}", plan_path.display()))?,
    )
    .with_context(|| format!("{} is not a jointplan plan.json", plan_path.display()))?;
    let truth = read_truth_csv(std::io::BufReader::new(
        std::fs::File::open(&args.truth)
            .with_context(|| format!("cannot read {}", args.truth.display()))?,
    ))
    .with_context(|| format!("cannot parse {}", args.truth.display()))?;
    let report = serde_json::to_string_pretty(&score(&plan, &truth))?;
    match &args.out {
        Some(path) => std::fs::write(path, report + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?,
        None => println!("{report}"),
    }
    Ok(())
}
