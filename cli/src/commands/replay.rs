//! `jointplan replay`: read a file, run the pipeline, write the plan.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args as ClapArgs;
use jointplan_dataflows::run::{run as run_pipeline, RunOptions, RunOutput};
use jointplan_io::ReadOptions;

use super::input_args::InputArgs;
use super::pipeline_args::PipelineArgs;
use crate::output::{output_elsewhere, summary, write_plan_files};
use crate::progress;
use jointplan_app::source::{FileSource, ReaderReport};

/// Replay an MCAP, Arrow IPC or Parquet file of observations.
#[derive(Debug, ClapArgs)]
#[command(disable_help_flag = true)]
pub struct Args {
    /// Input: a `.mcap`, `.arrow`/`.ipc`/`.feather` or `.parquet` file, or with
    /// `--format mrclam` a folder in the UTIAS MRCLAM layout.
    pub file: PathBuf,
    #[command(flatten)]
    pub read: InputArgs,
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
    pub viewers: super::viewer_args::ViewerArgs,
    #[command(flatten)]
    pub pipeline: PipelineArgs,
    #[command(flatten)]
    pub topics: super::topics::TopicArgs,
    /// Print help.
    #[arg(long, action = clap::ArgAction::Help)]
    pub help: Option<bool>,
}

/// How a replay is paced and who watches it.
#[derive(Clone, Debug, Default)]
pub struct Pace {
    /// Event seconds per wall second (`None`: as fast as possible).
    pub speed: Option<f64>,
    /// The viewers args asked for, started once the task map is known.
    pub viewers: Option<super::viewer_args::ViewerArgs>,
}

/// Runs the pipeline over `source` at the pace asked for, watched by the viewers asked
/// for (started here, once the task map is known); returns the output and the
/// viewers' summary line.
fn run_paced<I>(
    source: I,
    config: &jointplan_dataflows::Config,
    pipeline: &PipelineArgs,
    pace: &Pace,
    export: bool,
    quiet: bool,
) -> anyhow::Result<(RunOutput, Option<String>)>
where
    I: Iterator<Item = jointplan_dataflows::run::SourceItem> + Send + 'static,
{
    let viewers = match &pace.viewers {
        Some(v) => v.start(config.task.clone(), quiet)?,
        None => None,
    };
    let (source, watch) = jointplan_app::viewers::watched(source, viewers.clone());
    let out = run_pipeline(
        source,
        RunOptions {
            config: config.clone(),
            timely_args: pipeline.timely_args(),
            connect_timeout: pipeline.connect_timeout()?,
            export,
            speed: pace.speed,
            watch,
            ..RunOptions::default()
        },
    )
    .context("the pipeline failed")?;
    let summary = viewers.map(|v| {
        v.finish(&out.counts);
        v.summary()
    });
    Ok((out, summary))
}

/// Runs the pipeline over a file and returns what it produced, with the reader's report.
pub fn replay_file(
    file: &std::path::Path,
    read: &ReadOptions,
    patterns: &jointplan_io::ros2::TopicPatterns,
    pipeline: &PipelineArgs,
    pace: &Pace,
    export: bool,
    quiet: bool,
) -> anyhow::Result<(RunOutput, ReaderReport, jointplan_dataflows::Config)> {
    let mut config = pipeline.config()?;
    let bar = progress::records(&format!("replaying {}", file.display()), quiet);
    let (source, task, report) = FileSource::open(file, read, patterns, bar)?;
    if config.task.is_none() {
        config.task = task;
    }
    let (out, viewed) = run_paced(source, &config, pipeline, pace, export, quiet)?;
    if let (Some(line), false) = (viewed, quiet) {
        eprintln!("  {line}");
    }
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
    read: &InputArgs,
    pipeline: &PipelineArgs,
    pace: &Pace,
    export: bool,
    quiet: bool,
) -> anyhow::Result<(RunOutput, jointplan_dataflows::Config, Vec<String>)> {
    use jointplan_schemas::ObjectKind;
    let data = read.load_mrclam(dir)?;
    let mut lines = mrclam_file_lines(&data);
    if read.start_at_groundtruth() {
        lines.push("initial poses: first ground-truth pose of each robot (asked for with --initial-pose groundtruth)".into());
    }
    // The default action library on MRCLAM: robots wander among landmarks and meet each
    // other, so Approach may target a landmark or a robot; there is no box to push. A
    // `--config` that sets `hammer.approach_kinds` replaces it.
    let mut base = jointplan_dataflows::Config::default();
    base.hammer.approach_kinds = vec![ObjectKind::Robot, ObjectKind::Landmark];
    let mut config = pipeline.config_over(base)?;
    config
        .odometry
        .initial_poses
        .extend(data.initial_poses.clone());
    let source = data
        .observations
        .into_iter()
        .map(jointplan_dataflows::run::SourceItem::Observation);
    let (out, viewed) = run_paced(source, &config, pipeline, pace, export, quiet)?;
    lines.extend(viewed);
    Ok((out, config, lines))
}

/// What one replay of the input produced.
pub struct Replayed {
    /// The run's output.
    pub out: RunOutput,
    /// The file reader's report (`None` for an MRCLAM folder, which is loaded whole).
    pub reader: Option<ReaderReport>,
    /// The configuration the run used.
    pub config: jointplan_dataflows::Config,
    /// For an MRCLAM folder: its rows per file, read = accepted + rejected.
    pub notes: Vec<String>,
}

/// Replays `file` (a file, or with `--format mrclam` a folder), as `replay` and
/// `report` both do.
#[allow(clippy::too_many_arguments, reason = "the flags of one command line")]
pub fn replay_input(
    file: &std::path::Path,
    read: &InputArgs,
    range: &ReadOptions,
    topics: &super::topics::TopicArgs,
    pipeline: &PipelineArgs,
    pace: &Pace,
    export: bool,
    quiet: bool,
) -> anyhow::Result<Replayed> {
    if read.is_mrclam() {
        let (out, config, notes) = replay_mrclam(file, read, pipeline, pace, export, quiet)?;
        return Ok(Replayed {
            out,
            reader: None,
            config,
            notes,
        });
    }
    let patterns = topics.patterns(pipeline.config.as_deref())?;
    let (out, reader, config) = replay_file(file, range, &patterns, pipeline, pace, export, quiet)?;
    Ok(Replayed {
        out,
        reader: Some(reader),
        config,
        notes: Vec::new(),
    })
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
    let range = ReadOptions {
        start_ns: args.start,
        end_ns: args.end,
    };
    let Replayed {
        out,
        reader,
        config,
        notes,
    } = replay_input(
        &args.file,
        &args.read,
        &range,
        &args.topics,
        &args.pipeline,
        &Pace {
            speed: args.speed,
            viewers: Some(args.viewers.clone()),
        },
        args.export.is_some() || extras.needs_exports(),
        args.quiet,
    )?;
    if output_elsewhere(&out, &args.pipeline) {
        return Ok(());
    }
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
    if args.read.is_mrclam() {
        eprintln!("MRCLAM rows per file (read = accepted + rejected):");
        for l in &notes {
            eprintln!("  {l}");
        }
        let mut events: std::collections::BTreeMap<&str, usize> = Default::default();
        for e in out.exports.iter().flat_map(|e| e.events.iter()) {
            *events.entry(e.kind.as_str()).or_default() += 1;
        }
        for (kind, n) in &events {
            eprintln!("  events {kind}: {n}");
        }
    }
    eprint!(
        "{}",
        summary(&out, reader.as_ref(), &config, &args.pipeline.describe())
    );
    eprintln!("  wrote:       {}", args.out.join("plan.json").display());
    for line in extra_lines {
        eprintln!("  wrote:       {line}");
    }
    for line in exported.into_iter().flatten() {
        eprintln!("  exported:    {line}");
    }
    match reader.and_then(|r| r.error) {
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
