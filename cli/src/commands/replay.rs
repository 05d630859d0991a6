//! `jointplan replay`: read a file, run the pipeline, write the plan. The flags become a
//! [`jointplan_app::replay::Input`] and [`Replay`]; the run is `jointplan_app::replay`'s.

use std::path::PathBuf;

use clap::Args as ClapArgs;
use jointplan_app::replay::{replay, write_exports, Input, Replay, Replayed};
use jointplan_io::ReadOptions;

use super::input_args::InputArgs;
use super::pipeline_args::PipelineArgs;
use crate::output::{output_elsewhere, summary, write_plan_files};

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

/// The input a command line names: `file` as a file, or with `--format mrclam` as a
/// folder in the MRCLAM layout.
pub fn input_of(
    file: &std::path::Path,
    read: &InputArgs,
    range: &ReadOptions,
    topics: &super::topics::TopicArgs,
    pipeline: &PipelineArgs,
) -> anyhow::Result<Input> {
    Ok(if read.is_mrclam() {
        Input::Mrclam {
            dir: file.to_path_buf(),
            options: read.mrclam_options()?,
        }
    } else {
        Input::File {
            path: file.to_path_buf(),
            range: *range,
            patterns: topics.patterns(pipeline.config.as_deref())?,
        }
    })
}

/// How the pipeline flags say to run, with `speed`, `viewers`, `export` and `quiet`
/// as the command gives them.
pub fn settings(
    pipeline: &PipelineArgs,
    speed: Option<f64>,
    viewers: Option<&super::viewer_args::ViewerArgs>,
    export: bool,
    quiet: bool,
) -> anyhow::Result<Replay> {
    Ok(Replay {
        timely_args: pipeline.timely_args(),
        connect_timeout: pipeline.connect_timeout()?,
        speed,
        viewers: viewers.map(|v| v.options()).transpose()?,
        export,
        quiet,
    })
}

/// Replays `input` with the configuration the pipeline flags give over the input
/// format's defaults.
pub fn replay_with(
    input: &Input,
    pipeline: &PipelineArgs,
    settings: &Replay,
) -> anyhow::Result<Replayed> {
    let config = pipeline.config_over(input.base_config())?;
    replay(input, config, settings)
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
    let input = input_of(&args.file, &args.read, &range, &args.topics, &args.pipeline)?;
    let export = args.export.is_some() || extras.needs_exports();
    let settings = settings(
        &args.pipeline,
        args.speed,
        Some(&args.viewers),
        export,
        args.quiet,
    )?;
    let Replayed {
        out,
        reader,
        config,
        notes,
    } = replay_with(&input, &args.pipeline, &settings)?;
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
    }
    for l in &notes {
        eprintln!("  {l}");
    }
    if args.read.is_mrclam() {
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
