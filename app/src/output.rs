//! Writing plans (`plan.txt`, `plan.json`), revisions (`revisions.ndjson`) and the
//! run summary.

use std::fmt::Write as _;
use std::fs;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use jointplan_dataflows::run::RunOutput;
use jointplan_dataflows::Config;
use jointplan_schemas::{JointEvidence, Plan, Revision};

use crate::source::ReaderReport;

/// The plan as a human-readable table.
pub fn plan_text(plan: &Plan) -> String {
    let mut s = String::new();
    let secs = |t: i64| (t - plan.start_ns) as f64 * 1e-9;
    let _ = writeln!(s, "jointplan plan");
    let _ = writeln!(s, "clusters:   {}", plan.clusters);
    let _ = writeln!(
        s,
        "robots:     {} ({})",
        plan.robots.len(),
        plan.robots.join(", ")
    );
    let _ = writeln!(s, "total time: {:.1} s", plan.total_time_s);
    for robot in &plan.robots {
        let _ = writeln!(s, "\n{robot}");
        for step in plan.steps_of(robot) {
            let joint = if step.joint.is_empty() {
                String::new()
            } else {
                let with: Vec<String> = step.joint.iter().map(evidence_text).collect();
                format!("  joint with {}", with.join(", "))
            };
            let c = step.confidence.counts();
            let _ = writeln!(
                s,
                "  {:>7.1} – {:>7.1} s  {:<8}  cluster {:<3}  confidence I{} S{} A{} P{} D{}{joint}",
                secs(step.start_ns),
                secs(step.end_ns),
                step.action.as_str(),
                step.cluster,
                c[0],
                c[1],
                c[2],
                c[3],
                c[4],
            );
        }
    }
    if !plan.coalitions.is_empty() {
        let _ = writeln!(s, "\ncoalitions");
        for c in &plan.coalitions {
            let at = c
                .object
                .as_deref()
                .map_or(String::new(), |o| format!(" at {o}"));
            let _ = writeln!(
                s,
                "  {:>7.1} – {:>7.1} s  {:<8}  {}{at}",
                secs(c.start_ns),
                secs(c.end_ns),
                c.action.as_str(),
                c.robots.join(" + "),
            );
        }
    }
    s
}

/// One partner of a joint step: `r2 (12.0 s, 0.71 m, box1)`.
fn evidence_text(e: &JointEvidence) -> String {
    let object = e
        .object
        .as_deref()
        .map_or(String::new(), |o| format!(", {o}"));
    format!(
        "{} ({:.1} s, {:.2} m{object})",
        e.robot,
        e.overlap_ns as f64 * 1e-9,
        f64::from(e.mean_distance_mm) * 1e-3
    )
}

/// Writes `plan.txt`, `plan.json` and, if asked, `revisions.ndjson` into `dir`.
pub fn write_plan_files(dir: &Path, out: &RunOutput, revisions: bool) -> anyhow::Result<()> {
    fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let txt = dir.join("plan.txt");
    fs::write(&txt, plan_text(&out.plan))
        .with_context(|| format!("cannot write {}", txt.display()))?;
    let json = dir.join("plan.json");
    let body = serde_json::to_string_pretty(&out.plan)?;
    fs::write(&json, body + "\n").with_context(|| format!("cannot write {}", json.display()))?;
    if revisions {
        let mut w = RevisionFile::create(&dir.join("revisions.ndjson"))?;
        for r in &out.revisions {
            w.append(r)?;
        }
        w.flush()?;
    }
    Ok(())
}

/// `revisions.ndjson`, one JSON revision per line, written as revisions come (the
/// live service appends each as it publishes it, so an hour's revisions are never
/// all in memory).
pub struct RevisionFile {
    path: PathBuf,
    w: std::io::BufWriter<fs::File>,
}

impl RevisionFile {
    /// Creates (or truncates) the file at `path`.
    pub fn create(path: &Path) -> anyhow::Result<Self> {
        let file =
            fs::File::create(path).with_context(|| format!("cannot write {}", path.display()))?;
        Ok(Self {
            path: path.to_path_buf(),
            w: std::io::BufWriter::new(file),
        })
    }

    /// Appends one revision as a line.
    pub fn append(&mut self, revision: &Revision) -> anyhow::Result<()> {
        serde_json::to_writer(&mut self.w, revision)
            .and_then(|()| self.w.write_all(b"\n").map_err(serde_json::Error::io))
            .with_context(|| format!("cannot write {}", self.path.display()))
    }

    /// Hands what is buffered to the file.
    pub fn flush(&mut self) -> anyhow::Result<()> {
        self.w
            .flush()
            .with_context(|| format!("cannot write {}", self.path.display()))
    }
}

/// The run summary: records, rejections by reason, skipped channels, parameters,
/// clusters and time taken.
pub fn summary(
    out: &RunOutput,
    report: Option<&ReaderReport>,
    config: &Config,
    workers: &str,
) -> String {
    let mut s = String::new();
    let c = &out.counts;
    let _ = writeln!(s, "run summary");
    let _ = writeln!(
        s,
        "  records:     read {} = accepted {} + rejected {}",
        c.read(),
        c.accepted(),
        c.rejected()
    );
    for (reason, n) in c.by_reason() {
        let _ = writeln!(s, "    rejected {n:>8}  {reason}");
    }
    if let Some(r) = report {
        for ch in &r.skipped {
            let _ = writeln!(
                s,
                "  skipped channel {} ({} messages): schema `{}` ({}), encoding `{}`: {}",
                ch.topic,
                ch.messages,
                ch.schema_name,
                ch.schema_encoding,
                ch.message_encoding,
                ch.reason
            );
        }
        if let Some(e) = &r.error {
            let _ = writeln!(s, "  read error:  {e}");
        }
    }
    let _ = writeln!(s, "  robots:      {}", out.plan.robots.len());
    let _ = writeln!(s, "  clusters:    {}", out.plan.clusters);
    let _ = writeln!(s, "  plan steps:  {}", out.plan.steps.len());
    let _ = writeln!(s, "  revisions:   {}", out.revision_count);
    let _ = writeln!(
        s,
        "  reclustered: {} times, {:.1} ms in all; last window: {} interaction group(s), {} samples",
        out.stats.reclusterings,
        out.stats.recluster_wall_ns as f64 * 1e-6,
        out.stats.last_groups,
        out.stats.last_samples
    );
    if out.stats.ticks_forgotten > 0 || out.stats.beyond_reach > 0 {
        let _ = writeln!(
            s,
            "  forgotten:   {} settled robot ticks no input could reach any more; {} input(s) beyond reach dropped",
            out.stats.ticks_forgotten, out.stats.beyond_reach
        );
    }
    let _ = writeln!(s, "  coalitions:  {}", out.plan.coalitions.len());
    let _ = writeln!(s, "  coupling:    {}", config.coupling.summary());
    let _ = writeln!(s, "  workers:     {workers}");
    let _ = writeln!(s, "  wall time:   {:.3} s", out.wall.as_secs_f64());
    let _ = writeln!(s, "  parameters:  {}", parameters_line(config));
    s
}

/// The parameters as one compact JSON line (the task map is left out for brevity).
pub fn parameters_line(config: &Config) -> String {
    let mut c = config.clone();
    let task = c.task.take().is_some();
    let mut v = serde_json::to_value(&c).unwrap_or_default();
    if let Some(o) = v.as_object_mut() {
        o.insert(
            "task".into(),
            serde_json::Value::String(if task { "given".into() } else { "none".into() }),
        );
    }
    v.to_string()
}
