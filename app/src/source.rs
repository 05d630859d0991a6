//! Adapts file readers to the pipeline's source: counts, progress, and the reader's
//! fatal error and skipped channels kept for the run summary.

use std::path::Path;
use std::sync::{Arc, Mutex};

use anyhow::Context;
use indicatif::ProgressBar;
use jointplan_dataflows::run::SourceItem;
use jointplan_io::{open_observations_with, Item, ObservationSource, ReadOptions, SkippedChannel};
use jointplan_schemas::TaskMap;

/// What the reader left behind once the run consumed it.
#[derive(Debug, Default)]
pub struct ReaderReport {
    /// The error that ended reading early, if any.
    pub error: Option<jointplan_io::Error>,
    /// Channels skipped, with their message counts.
    pub skipped: Vec<SkippedChannel>,
}

/// A file opened as a pipeline source.
pub struct FileSource {
    inner: ObservationSource,
    report: Arc<Mutex<ReaderReport>>,
    progress: ProgressBar,
    done: bool,
}

impl FileSource {
    /// Opens `path` (format by extension).
    pub fn open(
        path: &Path,
        options: &ReadOptions,
        patterns: &jointplan_io::ros2::TopicPatterns,
        progress: ProgressBar,
    ) -> anyhow::Result<(Self, Option<TaskMap>, Arc<Mutex<ReaderReport>>)> {
        let inner = open_observations_with(path, options, patterns)
            .with_context(|| format!("cannot open {}", path.display()))?;
        let task = inner.task().cloned();
        let report = Arc::new(Mutex::new(ReaderReport::default()));
        Ok((
            Self {
                inner,
                report: Arc::clone(&report),
                progress,
                done: false,
            },
            task,
            report,
        ))
    }

    fn finish(&mut self, error: Option<jointplan_io::Error>) {
        self.done = true;
        self.progress.finish_and_clear();
        if let Ok(mut r) = self.report.lock() {
            r.error = error;
            r.skipped = self.inner.skipped_channels();
        }
    }
}

impl Iterator for FileSource {
    type Item = SourceItem;

    fn next(&mut self) -> Option<SourceItem> {
        if self.done {
            return None;
        }
        match self.inner.next() {
            Some(Ok(Item::Observation(o))) => {
                self.progress.inc(1);
                Some(SourceItem::Observation(o))
            }
            Some(Ok(Item::Rejected { reason, .. })) => {
                self.progress.inc(1);
                Some(SourceItem::Rejected(reason))
            }
            Some(Err(e)) => {
                self.finish(Some(e));
                None
            }
            None => {
                self.finish(None);
                None
            }
        }
    }
}

/// Every observation of a file (format by extension), with its task map and the
/// counts of what was read: for `publish`, which sends them, and `serve --task-from`.
pub fn load_observations(
    path: &Path,
    patterns: &jointplan_io::ros2::TopicPatterns,
) -> anyhow::Result<(
    Vec<jointplan_schemas::Observation>,
    Option<TaskMap>,
    jointplan_schemas::RejectCounts,
)> {
    let mut source = open_observations_with(path, &ReadOptions::all(), patterns)
        .with_context(|| format!("cannot open {}", path.display()))?;
    let task = source.task().cloned();
    let mut counts = jointplan_schemas::RejectCounts::default();
    let mut observations = Vec::new();
    for item in source.by_ref() {
        match item.with_context(|| format!("cannot read {}", path.display()))? {
            Item::Observation(o) => {
                counts.accept();
                observations.push(o);
            }
            Item::Rejected { reason, .. } => counts.reject(&reason),
        }
    }
    Ok((observations, task, counts))
}
