//! `jointplan replay`: read a file, run the pipeline, write the plan.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args as ClapArgs;
use jointplan_dataflows::run::{run as run_pipeline, RunOptions, RunOutput};
use jointplan_io::ReadOptions;

use super::pipeline_args::PipelineArgs;
use crate::output::{summary, write_plan_files};
use crate::progress;
use crate::source::{FileSource, ReaderReport};

/// Replay an MCAP, Arrow IPC or Parquet file of observations.
#[derive(Debug, ClapArgs)]
#[command(disable_help_flag = true)]
pub struct Args {
    /// Input file: `.mcap`, `.arrow`/`.ipc`/`.feather` or `.parquet`.
    pub file: PathBuf,
    /// Output folder for plan.txt, plan.json and revisions.ndjson.
    #[arg(long, default_value = "out")]
    pub out: PathBuf,
    /// Also write every revision to DIR/revisions.ndjson.
    #[arg(long)]
    pub revisions: bool,
    /// Read from this time on, ns since the Unix epoch (seeks through the index).
    #[arg(long, value_name = "NS")]
    pub start: Option<i64>,
    /// Stop before this time, ns since the Unix epoch.
    #[arg(long, value_name = "NS")]
    pub end: Option<i64>,
    /// Pace the replay at this many event seconds per wall second (default: as fast as possible).
    #[arg(long, value_name = "X")]
    pub speed: Option<f64>,
    /// No progress bar and no plan on standard output.
    #[arg(short, long)]
    pub quiet: bool,
    #[command(flatten)]
    pub pipeline: PipelineArgs,
    /// Print help.
    #[arg(long, action = clap::ArgAction::Help)]
    pub help: Option<bool>,
}

/// Runs the pipeline over a file and returns what it produced, with the reader's report.
pub fn replay_file(
    file: &std::path::Path,
    read: &ReadOptions,
    pipeline: &PipelineArgs,
    speed: Option<f64>,
    export: bool,
    quiet: bool,
) -> anyhow::Result<(RunOutput, ReaderReport, jointplan_dataflows::Config)> {
    let mut config = pipeline.config()?;
    let bar = progress::records(&format!("replaying {}", file.display()), quiet);
    let (source, task, report) = FileSource::open(file, read, bar)?;
    if config.task.is_none() {
        config.task = task;
    }
    let out = run_pipeline(
        source,
        RunOptions {
            config: config.clone(),
            timely_args: pipeline.timely_args(),
            export,
            speed,
            ..RunOptions::default()
        },
    )
    .context("the pipeline failed")?;
    let report = std::mem::take(
        &mut *report
            .lock()
            .map_err(|_| anyhow::anyhow!("reader report poisoned"))?,
    );
    Ok((out, report, config))
}

/// Runs `jointplan replay`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let read = ReadOptions {
        start_ns: args.start,
        end_ns: args.end,
    };
    let (out, mut report, config) = replay_file(
        &args.file,
        &read,
        &args.pipeline,
        args.speed,
        false,
        args.quiet,
    )?;
    write_plan_files(&args.out, &out, args.revisions)?;
    if !args.quiet {
        print!("{}", crate::output::plan_text(&out.plan));
        println!();
    }
    eprint!(
        "{}",
        summary(&out, Some(&report), &config, &args.pipeline.describe())
    );
    eprintln!("  wrote:       {}", args.out.join("plan.json").display());
    match report.error.take() {
        Some(e) => Err(anyhow::Error::new(e).context(format!(
            "reading {} stopped early; the plan covers what was read before the fault",
            args.file.display()
        ))),
        None => Ok(()),
    }
}
