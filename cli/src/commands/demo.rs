//! `jointplan demo`: simulate a trial into a temporary folder, replay it, print the
//! plan and score it against the simulator's ground truth.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args as ClapArgs;
use jointplan_datasets::eval::score;
use jointplan_datasets::sim::{read_truth_csv, SimConfig};
use jointplan_io::ReadOptions;

use super::pipeline_args::PipelineArgs;
use super::replay::{replay_with, settings};
use super::simulate::{simulate_to, truth_path};
use crate::output::{plan_text, summary, write_plan_files};
use jointplan_app::replay::{Input, Replayed};

/// Simulate a trial, replay it, print the plan and its scores.
#[derive(Debug, ClapArgs)]
#[command(disable_help_flag = true)]
pub struct Args {
    /// Which of the four trials to simulate.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..=4))]
    pub trial: u8,
    /// Simulation seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Keep the simulated files and the plan in this folder instead of a temporary one.
    #[arg(long, value_name = "DIR")]
    pub keep: Option<PathBuf>,
    #[command(flatten)]
    pub pipeline: PipelineArgs,
    /// Print help.
    #[arg(long, action = clap::ArgAction::Help)]
    pub help: Option<bool>,
}

/// Runs `jointplan demo`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let tmp = tempfile::tempdir().context("cannot create a temporary folder")?;
    let dir = args
        .keep
        .clone()
        .unwrap_or_else(|| tmp.path().to_path_buf());
    let mcap = dir.join(format!("trial{}-seed{}.mcap", args.trial, args.seed));
    eprintln!(
        "simulating trial {} (seed {}) into {}",
        args.trial,
        args.seed,
        mcap.display()
    );
    simulate_to(&SimConfig::trial(args.trial, args.seed), &mcap)?;
    let input = Input::File {
        path: mcap.clone(),
        range: ReadOptions::all(),
        patterns: jointplan_io::ros2::TopicPatterns::default(),
    };
    let Replayed {
        out,
        reader,
        config,
        ..
    } = replay_with(
        &input,
        &args.pipeline,
        &settings(&args.pipeline, None, None, false, false)?,
    )?;
    if crate::output::output_elsewhere(&out, &args.pipeline) {
        return Ok(());
    }
    write_plan_files(&dir.join("plan"), &out, true)?;
    print!("{}", plan_text(&out.plan));
    // Ground truth is read only now, to score the finished plan.
    let truth_file = truth_path(&mcap);
    let truth = read_truth_csv(std::io::BufReader::new(
        std::fs::File::open(&truth_file)
            .with_context(|| format!("cannot read {}", truth_file.display()))?,
    ))?;
    let s = score(&out.plan, &truth);
    println!("\nscores against ground truth ({} observations)", s.rows);
    println!("  frame accuracy:        {:.3}", s.frame_accuracy);
    println!("  segmental edit score:  {:.1}", s.edit_score);
    println!("  adjusted Rand index:   {:.3}", s.adjusted_rand_index);
    println!("  joint push found:      {}", s.joint_push_found);
    println!(
        "  joint pairs:           precision {:.3}, recall {:.3} ({} called joint, {} truly)",
        s.joint_precision, s.joint_recall, s.joint_pairs.0, s.joint_pairs.1
    );
    println!(
        "  begins Search/ends Dock: {}/{}",
        s.begins_with_search, s.ends_with_dock
    );
    eprint!(
        "\n{}",
        summary(&out, reader.as_ref(), &config, &args.pipeline.describe())
    );
    if let Some(keep) = &args.keep {
        eprintln!("  kept:        {}", keep.display());
    }
    Ok(())
}
