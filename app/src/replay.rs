//! The replay path that `replay`, `report` and `demo` share, and the tests with them:
//! an input (a file, or a folder in the UTIAS MRCLAM layout) read into the pipeline,
//! run at the pace asked for and watched by the viewers asked for; then what the run
//! produced, and its intermediate streams as Parquet.
//!
//! The command line resolves its flags into a [`Replay`] and a [`Config`]; everything
//! after that happens here.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use jointplan_dataflows::run::{run, Exports, RunOptions, RunOutput, SourceItem};
use jointplan_dataflows::Config;
use jointplan_datasets::mrclam::{MrclamDataset, MrclamOptions};
use jointplan_io::ros2::TopicPatterns;
use jointplan_io::ReadOptions;
use jointplan_schemas::{ArrowRecord, ObjectKind, TaskMap};

use crate::source::{FileSource, ReaderReport};
use crate::viewers::{watched, ViewerOptions, Viewers};

/// What is replayed.
#[derive(Clone, Debug)]
pub enum Input {
    /// An MCAP, Arrow IPC or Parquet file (or a ROS 2 bag's MCAP).
    File {
        /// The file.
        path: PathBuf,
        /// The part of the file to read.
        range: ReadOptions,
        /// How ROS 2 topics map to robots.
        patterns: TopicPatterns,
    },
    /// A folder in the UTIAS MRCLAM layout, loaded whole.
    Mrclam {
        /// The folder.
        dir: PathBuf,
        /// Its tick and initial poses.
        options: MrclamOptions,
    },
}

impl Input {
    /// The configuration an input format starts from before a `--config` file and
    /// flags: the defaults, and on MRCLAM the action library of its recordings (robots
    /// wander among landmarks and meet each other, so Approach may target a landmark or
    /// a robot; there is no box to push).
    pub fn base_config(&self) -> Config {
        let mut base = Config::default();
        if let Input::Mrclam { .. } = self {
            base.hammer.approach_kinds = vec![ObjectKind::Robot, ObjectKind::Landmark];
        }
        base
    }
}

/// How a replay runs, from the command line.
#[derive(Clone, Debug)]
pub struct Replay {
    /// timely's own arguments (`-w`, `-n`, `-p`, `-h`).
    pub timely_args: Vec<String>,
    /// How long the processes of a cluster wait for each other.
    pub connect_timeout: Duration,
    /// Event seconds per wall second (`None`: as fast as possible).
    pub speed: Option<f64>,
    /// The viewers to start, once the task map is known.
    pub viewers: Option<ViewerOptions>,
    /// Keep the intermediate streams (for `--export`, figures, the Foxglove MCAP).
    pub export: bool,
    /// No progress bar and no banner.
    pub quiet: bool,
}

impl Default for Replay {
    /// One worker, as fast as possible, no viewers, no exports, with a progress bar.
    fn default() -> Self {
        Self {
            timely_args: Vec::new(),
            connect_timeout: RunOptions::default().connect_timeout,
            speed: None,
            viewers: None,
            export: false,
            quiet: false,
        }
    }
}

/// What one replay produced.
pub struct Replayed {
    /// The run's output.
    pub out: RunOutput,
    /// The file reader's report (`None` for an MRCLAM folder, which is loaded whole).
    pub reader: Option<ReaderReport>,
    /// The configuration the run used (with the file's task map, if it had one).
    pub config: Config,
    /// Lines for the summary: for an MRCLAM folder, its rows per file (read = accepted
    /// + rejected); the viewers' summary, if any watched.
    pub notes: Vec<String>,
}

/// Replays `input` with `config` as `replay` says.
pub fn replay(input: &Input, mut config: Config, replay: &Replay) -> anyhow::Result<Replayed> {
    match input {
        Input::File {
            path,
            range,
            patterns,
        } => {
            let bar =
                crate::progress::records(&format!("replaying {}", path.display()), replay.quiet);
            let (source, task, report) = FileSource::open(path, range, patterns, bar)?;
            if config.task.is_none() {
                config.task = task;
            }
            let (out, viewed) = run_paced(source, &config, replay)?;
            let reader = std::mem::take(
                &mut *report
                    .lock()
                    .map_err(|_| anyhow::anyhow!("reader report poisoned"))?,
            );
            Ok(Replayed {
                out,
                reader: Some(reader),
                config,
                notes: viewed.into_iter().collect(),
            })
        }
        Input::Mrclam { dir, options } => {
            let data = jointplan_datasets::mrclam::load(dir, options)
                .with_context(|| format!("cannot load MRCLAM folder {}", dir.display()))?;
            let mut notes = mrclam_file_lines(&data);
            if options.initial_pose_from_groundtruth {
                notes.push("initial poses: first ground-truth pose of each robot (asked for with --initial-pose groundtruth)".into());
            }
            config
                .odometry
                .initial_poses
                .extend(data.initial_poses.clone());
            let source = data.observations.into_iter().map(SourceItem::Observation);
            let (out, viewed) = run_paced(source, &config, replay)?;
            notes.extend(viewed);
            Ok(Replayed {
                out,
                reader: None,
                config,
                notes,
            })
        }
    }
}

/// Starts the viewers `options` ask for (none: `None`) and, unless `quiet`, prints
/// where they are.
pub fn start_viewers(
    options: &ViewerOptions,
    task: Option<TaskMap>,
    quiet: bool,
) -> anyhow::Result<Option<Arc<Viewers>>> {
    if !options.any() {
        return Ok(None);
    }
    let viewers = Viewers::start(options, task)?;
    if !quiet {
        for line in viewers.banner() {
            eprintln!("{line}");
        }
    }
    Ok(Some(Arc::new(viewers)))
}

/// Runs the pipeline over `source` at the pace asked for, watched by the viewers asked
/// for; returns the output and the viewers' summary line.
fn run_paced<I>(
    source: I,
    config: &Config,
    replay: &Replay,
) -> anyhow::Result<(RunOutput, Option<String>)>
where
    I: Iterator<Item = SourceItem> + Send + 'static,
{
    let viewers = match &replay.viewers {
        Some(options) => start_viewers(options, config.task.clone(), replay.quiet)?,
        None => None,
    };
    let (source, watch) = watched(source, viewers.clone());
    let out = run(
        source,
        RunOptions {
            config: config.clone(),
            timely_args: replay.timely_args.clone(),
            connect_timeout: replay.connect_timeout,
            export: replay.export,
            speed: replay.speed,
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

/// One line per MRCLAM file (read = accepted + rejected, by reason), then the unknown
/// barcodes, if any.
pub fn mrclam_file_lines(data: &MrclamDataset) -> Vec<String> {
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

/// Writes the intermediate streams of a run as Parquet files into `dir`; returns one
/// line per file.
pub fn write_exports(dir: &Path, out: &RunOutput) -> anyhow::Result<Vec<String>> {
    fn put<T: ArrowRecord>(
        dir: &Path,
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
    let empty = Exports::default();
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
