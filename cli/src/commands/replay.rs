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
    /// Input: a `.mcap`, `.arrow`/`.ipc`/`.feather` or `.parquet` file, or with
    /// `--format mrclam` a folder in the UTIAS MRCLAM layout.
    pub file: PathBuf,
    #[command(flatten)]
    pub read: super::input_args::InputArgs,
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
    /// Write every intermediate stream as Parquet into DIR: poses, percepts, events,
    /// coherences, assignments and plan steps (int64 ns time stamps, schema version).
    #[arg(long, value_name = "DIR")]
    pub export: Option<PathBuf>,
    /// Pace the replay at this many event seconds per wall second (default: as fast as possible).
    #[arg(long, value_name = "X")]
    pub speed: Option<f64>,
    /// No progress bar and no plan on standard output.
    #[arg(short, long)]
    pub quiet: bool,
    /// Write the figures plan.svg, plan.png, spacetime.svg and spacetime.png into DIR.
    #[arg(long, value_name = "DIR")]
    pub figures: Option<PathBuf>,
    /// Ground truth CSV (`robot,t_ns,action,group`) to draw beneath the learned actions
    /// in the figures; display only, never fed to the pipeline.
    #[arg(long, value_name = "FILE")]
    pub truth: Option<PathBuf>,
    /// Write the plan next to the input data as MCAP with Foxglove schemas
    /// (`foxglove.SceneUpdate`, `foxglove.Log`, `jointplan.PlanStep`).
    #[arg(long, value_name = "FILE")]
    pub mcap_out: Option<PathBuf>,
    #[command(flatten)]
    pub pipeline: PipelineArgs,
    #[command(flatten)]
    pub topics: super::topics::TopicArgs,
    /// Print help.
    #[arg(long, action = clap::ArgAction::Help)]
    pub help: Option<bool>,
}

/// Runs the pipeline over a file and returns what it produced, with the reader's report.
pub fn replay_file(
    file: &std::path::Path,
    read: &ReadOptions,
    patterns: &jointplan_io::ros2::TopicPatterns,
    pipeline: &PipelineArgs,
    speed: Option<f64>,
    export: bool,
    quiet: bool,
) -> anyhow::Result<(RunOutput, ReaderReport, jointplan_dataflows::Config)> {
    let mut config = pipeline.config()?;
    let bar = progress::records(&format!("replaying {}", file.display()), quiet);
    let (source, task, report) = FileSource::open(file, read, patterns, bar)?;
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

/// One line per MRCLAM file (read = accepted + rejected, by reason), then the unknown
/// barcodes, if any.
pub fn mrclam_file_lines(data: &jointplan_datasets::mrclam::MrclamDataset) -> Vec<String> {
    let mut lines = Vec::new();
    for f in &data.files {
        lines.push(format!(
            "{:<24} {}",
            f.file,
            f.counts
                .to_string()
                .replace('\n', "\n                           ")
        ));
    }
    if !data.unknown_barcodes.is_empty() {
        let list: Vec<String> = data
            .unknown_barcodes
            .iter()
            .map(|(b, n)| format!("{b} ×{n}"))
            .collect();
        lines.push(format!("unknown barcodes: {}", list.join(", ")));
    }
    lines
}

/// Loads an MRCLAM folder and runs the pipeline over it; returns the output, the
/// configuration, and the per-file summary lines.
pub fn replay_mrclam(
    dir: &std::path::Path,
    pipeline: &PipelineArgs,
    initial_pose_from_groundtruth: bool,
    tick_s: f64,
    export: bool,
) -> anyhow::Result<(RunOutput, jointplan_dataflows::Config, Vec<String>)> {
    use jointplan_datasets::mrclam::{load, MrclamOptions};
    use jointplan_schemas::ObjectKind;
    anyhow::ensure!(tick_s.is_finite() && tick_s > 0.0, "--tick must be > 0");
    let options = MrclamOptions {
        tick_ns: (tick_s * 1e9).round() as i64,
        initial_pose_from_groundtruth,
        ..MrclamOptions::default()
    };
    let data = load(dir, &options)
        .with_context(|| format!("cannot load MRCLAM folder {}", dir.display()))?;
    let mut lines = mrclam_file_lines(&data);
    if initial_pose_from_groundtruth {
        lines.push("initial poses: first ground-truth pose of each robot (asked for with --initial-pose groundtruth)".into());
    }
    let mut config = pipeline.config()?;
    config
        .odometry
        .initial_poses
        .extend(data.initial_poses.clone());
    // The default action library on MRCLAM: robots wander among landmarks and meet each
    // other, so Approach may target a landmark or a robot; there is no box to push.
    if pipeline.config.is_none() {
        config.hammer.approach_kinds = vec![ObjectKind::Robot, ObjectKind::Landmark];
    }
    let source = data
        .observations
        .into_iter()
        .map(jointplan_dataflows::run::SourceItem::Observation);
    let out = run_pipeline(
        source,
        RunOptions {
            config: config.clone(),
            timely_args: pipeline.timely_args(),
            export,
            ..RunOptions::default()
        },
    )
    .context("the pipeline failed")?;
    Ok((out, config, lines))
}

/// Runs `jointplan replay`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let is_mcap = !args.read.is_mrclam() && args.file.extension().is_some_and(|e| e == "mcap");
    let extras = super::report::Extras {
        figures: args.figures.as_deref(),
        truth: args.truth.as_deref(),
        mcap_out: args.mcap_out.as_deref(),
        input_mcap: is_mcap.then_some(args.file.as_path()),
    };
    if args.read.is_mrclam() {
        let (out, config, lines) = replay_mrclam(
            &args.file,
            &args.pipeline,
            args.read.start_at_groundtruth(),
            args.read.tick,
            args.export.is_some() || extras.needs_exports(),
        )?;
        write_plan_files(&args.out, &out, args.revisions)?;
        for line in super::report::write_replay_extras(&extras, &out, &config)? {
            eprintln!("  wrote:       {line}");
        }
        if !args.quiet {
            print!("{}", crate::output::plan_text(&out.plan));
            println!();
        }
        eprintln!("MRCLAM rows per file (read = accepted + rejected):");
        for l in lines {
            eprintln!("  {l}");
        }
        let events: std::collections::BTreeMap<String, usize> = out
            .exports
            .iter()
            .flat_map(|e| e.events.iter())
            .fold(Default::default(), |mut m, e| {
                *m.entry(e.kind.clone()).or_default() += 1;
                m
            });
        for (kind, n) in &events {
            eprintln!("  events {kind}: {n}");
        }
        eprint!(
            "{}",
            summary(&out, None, &config, &args.pipeline.describe())
        );
        if let Some(dir) = &args.export {
            for line in write_exports(dir, &out)? {
                eprintln!("  exported:    {line}");
            }
        }
        return Ok(());
    }
    let read = ReadOptions {
        start_ns: args.start,
        end_ns: args.end,
    };
    let patterns = args.topics.patterns(args.pipeline.config.as_deref())?;
    let (out, mut report, config) = replay_file(
        &args.file,
        &read,
        &patterns,
        &args.pipeline,
        args.speed,
        args.export.is_some() || extras.needs_exports(),
        args.quiet,
    )?;
    write_plan_files(&args.out, &out, args.revisions)?;
    let extra_lines = super::report::write_replay_extras(&extras, &out, &config)?;
    let exported = match &args.export {
        Some(dir) => Some(write_exports(dir, &out)?),
        None => None,
    };
    if !args.quiet {
        print!("{}", crate::output::plan_text(&out.plan));
        println!();
    }
    eprint!(
        "{}",
        summary(&out, Some(&report), &config, &args.pipeline.describe())
    );
    eprintln!("  wrote:       {}", args.out.join("plan.json").display());
    for line in extra_lines {
        eprintln!("  wrote:       {line}");
    }
    if let Some(lines) = exported {
        for line in lines {
            eprintln!("  exported:    {line}");
        }
    }
    match report.error.take() {
        Some(e) => Err(anyhow::Error::new(e).context(format!(
            "reading {} stopped early; the plan covers what was read before the fault",
            args.file.display()
        ))),
        None => Ok(()),
    }
}

/// Writes the intermediate streams of a run as Parquet files; returns one line per file.
pub fn write_exports(dir: &std::path::Path, out: &RunOutput) -> anyhow::Result<Vec<String>> {
    fn put<T: jointplan_schemas::ArrowRecord>(
        dir: &std::path::Path,
        name: &str,
        rows: &[T],
        lines: &mut Vec<String>,
    ) -> anyhow::Result<()> {
        let path = dir.join(name);
        jointplan_io::arrow::write_parquet(&path, rows)
            .with_context(|| format!("cannot write {}", path.display()))?;
        lines.push(format!("{} ({} rows)", path.display(), rows.len()));
        Ok(())
    }
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let empty = jointplan_dataflows::run::Exports::default();
    let ex = out.exports.as_ref().unwrap_or(&empty);
    let mut lines = Vec::new();
    put(dir, "poses.parquet", &ex.poses, &mut lines)?;
    put(dir, "percepts.parquet", &ex.percepts, &mut lines)?;
    put(dir, "events.parquet", &ex.events, &mut lines)?;
    put(dir, "coherences.parquet", &ex.coherences, &mut lines)?;
    put(dir, "assignments.parquet", &ex.assignments, &mut lines)?;
    put(dir, "plan_steps.parquet", &out.plan.steps, &mut lines)?;
    Ok(lines)
}
