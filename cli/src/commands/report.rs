//! `jointplan report`: replay a file and write one self-contained HTML page with the
//! plan table, both figures inline, the run summary, the parameters, and the scores
//! when ground truth is given.
//!
//! Also home of what `replay --figures/--truth/--mcap-out` writes after a replay
//! ([`write_replay_extras`]). Ground truth is read only to be shown and scored; it
//! never reaches the pipeline.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args as ClapArgs;
use jointplan_dataflows::run::RunOutput;
use jointplan_dataflows::Config;
use jointplan_datasets::eval::{score, Scores};
use jointplan_datasets::sim::{read_truth_csv, TruthRow};
use jointplan_io::ReadOptions;

use super::pipeline_args::PipelineArgs;
use super::replay::{input_of, replay_with, settings};
use crate::figures::{plan_svg, spacetime_svg, write_figures, FigureInput, Palette};
use jointplan_app::replay::Replayed;
use jointplan_app::source::ReaderReport;

/// Replay a file and write an HTML report of the plan.
#[derive(Debug, ClapArgs)]
#[command(disable_help_flag = true)]
pub struct Args {
    /// Input: a `.mcap`, `.arrow`/`.ipc`/`.feather` or `.parquet` file, or with
    /// `--format mrclam` a folder in the UTIAS MRCLAM layout.
    pub file: PathBuf,
    #[command(flatten)]
    pub read: super::input_args::InputArgs,
    /// The HTML file to write.
    #[arg(long, default_value = "report.html")]
    pub out: PathBuf,
    /// Ground truth CSV (`robot,t_ns,action,group`, from `jointplan simulate`): shown
    /// beneath the learned actions and scored; never fed to the pipeline.
    #[arg(long, value_name = "FILE")]
    pub truth: Option<PathBuf>,
    /// Also write plan.svg, plan.png, spacetime.svg and spacetime.png into DIR.
    #[arg(long, value_name = "DIR")]
    pub figures: Option<PathBuf>,
    /// No progress bar.
    #[arg(short, long)]
    pub quiet: bool,
    #[command(flatten)]
    pub topics: super::topics::TopicArgs,
    #[command(flatten)]
    pub pipeline: PipelineArgs,
    /// Print help.
    #[arg(long, action = clap::ArgAction::Help)]
    pub help: Option<bool>,
}

/// Reads a ground-truth CSV file.
pub fn read_truth(path: &Path) -> anyhow::Result<Vec<TruthRow>> {
    let file =
        std::fs::File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    read_truth_csv(std::io::BufReader::new(file))
        .with_context(|| format!("{} is not a truth CSV file", path.display()))
}

/// What `replay` writes beyond the plan files, when asked.
#[derive(Debug, Default, Clone, Copy)]
pub struct Extras<'a> {
    /// `--figures DIR`.
    pub figures: Option<&'a Path>,
    /// `--truth FILE`.
    pub truth: Option<&'a Path>,
    /// `--mcap-out FILE`.
    pub mcap_out: Option<&'a Path>,
    /// The replayed file, when it is an MCAP file whose messages are copied.
    pub input_mcap: Option<&'a Path>,
}

impl Extras<'_> {
    /// Whether the run must keep its intermediate streams (poses, clusters).
    pub fn needs_exports(&self) -> bool {
        self.figures.is_some() || self.mcap_out.is_some()
    }
}

/// Writes the figures and the Foxglove MCAP file asked for; returns one line per file.
pub fn write_replay_extras(
    extras: &Extras<'_>,
    out: &RunOutput,
    config: &Config,
) -> anyhow::Result<Vec<String>> {
    let truth = extras.truth.map(read_truth).transpose()?;
    let input = FigureInput::from_run(out, config.task.as_ref(), truth.as_deref());
    let mut lines = Vec::new();
    if let Some(dir) = extras.figures {
        for p in write_figures(dir, &input)? {
            lines.push(p.display().to_string());
        }
    }
    if let Some(path) = extras.mcap_out {
        let counts = crate::foxglove::write_mcap(path, extras.input_mcap, &input)?;
        let total: u64 = counts.values().sum();
        lines.push(format!(
            "{} ({total} messages on {} topics)",
            path.display(),
            counts.len()
        ));
    }
    if let (Some(t), None) = (&truth, extras.figures) {
        eprintln!(
            "note: --truth ({} rows) is only drawn in figures; add --figures DIR",
            t.len()
        );
    }
    Ok(lines)
}

/// Escapes text for HTML.
pub fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            _ => o.push(c),
        }
    }
    o
}

/// Everything a report shows.
pub struct ReportInput<'a> {
    /// Title (the input's name).
    pub title: String,
    /// The run.
    pub out: &'a RunOutput,
    /// The reader's report (skipped channels, read error), for file inputs.
    pub reader: Option<&'a ReaderReport>,
    /// The configuration used.
    pub config: &'a Config,
    /// Workers line.
    pub workers: String,
    /// Extra summary lines (MRCLAM per-file counts).
    pub notes: Vec<String>,
    /// Ground truth, when given.
    pub truth: Option<&'a [TruthRow]>,
}

const CSS: &str = "
body{font-family:'DejaVu Sans',system-ui,sans-serif;margin:0 auto;padding:1rem 1.5rem;max-width:1280px;color:#222;line-height:1.4}
h1{font-size:1.5rem;margin:.5rem 0}h2{font-size:1.2rem;margin-top:1.8rem;border-bottom:1px solid #ddd}
table{border-collapse:collapse;font-size:.9rem}td,th{padding:.2rem .6rem;border-bottom:1px solid #eee;text-align:left}
th{background:#f4f4f4;position:sticky;top:0}td.n{text-align:right;font-variant-numeric:tabular-nums}
.fig svg{width:100%;height:auto;border:1px solid #eee}.sw{display:inline-block;width:.9em;height:.9em;vertical-align:middle;margin-right:.3em;border:1px solid #444}
.scroll{max-height:32rem;overflow:auto;border:1px solid #eee}pre{white-space:pre-wrap;word-break:break-all;background:#f8f8f8;padding:.6rem;font-size:.8rem}
dl{display:grid;grid-template-columns:max-content auto;gap:.2rem 1rem}dt{font-weight:bold}dd{margin:0}
";

fn scores_html(s: &Scores) -> String {
    let mut h = String::from("<dl id=\"scores\">");
    let mut row = |k: &str, v: String| {
        let _ = write!(h, "<dt>{}</dt><dd>{}</dd>", esc(k), esc(&v));
    };
    row("rows scored", s.rows.to_string());
    row("frame accuracy", format!("{:.3}", s.frame_accuracy));
    row("segmental edit score", format!("{:.1}", s.edit_score));
    row(
        "adjusted Rand index (clusters vs true groups)",
        format!("{:.3}", s.adjusted_rand_index),
    );
    row("joint push found", s.joint_push_found.to_string());
    row(
        "joint pairs: precision, recall",
        format!("{:.3}, {:.3}", s.joint_precision, s.joint_recall),
    );
    row("begins with Search", s.begins_with_search.to_string());
    row("ends with Dock", s.ends_with_dock.to_string());
    for (action, acc) in &s.per_action_accuracy {
        row(&format!("accuracy on true {action}"), format!("{acc:.3}"));
    }
    h.push_str("</dl>");
    h
}

/// The report as one HTML page: no scripts, no remote resources (a content security
/// policy forbids them), figures as inline SVG.
pub fn report_html(r: &ReportInput<'_>) -> anyhow::Result<String> {
    let plan = &r.out.plan;
    let figure = FigureInput::from_run(r.out, r.config.task.as_ref(), r.truth);
    let plan_fig = plan_svg(&figure)?;
    let st_fig = spacetime_svg(&figure)?;
    let c = &r.out.counts;
    let mut h = String::new();
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\
         <meta http-equiv=\"Content-Security-Policy\" content=\"default-src 'none'; style-src 'unsafe-inline'; img-src data:\">\
         <title>jointplan report: {t}</title><style>{CSS}</style></head><body>\
         <h1>jointplan report: {t}</h1>",
        t = esc(&r.title)
    );
    let _ = write!(
        h,
        "<p>{} robots ({}), {} clusters, {} plan steps over {:.1} s; {} revisions.</p>",
        plan.robots.len(),
        esc(&plan.robots.join(", ")),
        plan.clusters,
        plan.steps.len(),
        plan.total_time_s,
        r.out.revision_count
    );
    h.push_str("<h2>Run summary</h2><dl id=\"summary\">");
    let _ = write!(
        h,
        "<dt>records</dt><dd>read {} = accepted {} + rejected {}</dd>",
        c.read(),
        c.accepted(),
        c.rejected()
    );
    for (reason, n) in c.by_reason() {
        let _ = write!(h, "<dt>rejected</dt><dd>{n} {}</dd>", esc(reason));
    }
    if let Some(rep) = r.reader {
        for ch in &rep.skipped {
            let _ = write!(
                h,
                "<dt>skipped channel</dt><dd>{} ({} messages): schema <code>{}</code>: {}</dd>",
                esc(&ch.topic),
                ch.messages,
                esc(&ch.schema_name),
                esc(&ch.reason)
            );
        }
        if let Some(e) = &rep.error {
            let _ = write!(
                h,
                "<dt>read error</dt><dd>{} (the plan covers what was read before it)</dd>",
                esc(&e.to_string())
            );
        }
    }
    for note in &r.notes {
        let _ = write!(h, "<dt>input</dt><dd><code>{}</code></dd>", esc(note));
    }
    let _ = write!(
        h,
        "<dt>reclustered</dt><dd>{} times, {:.1} ms in all</dd><dt>workers</dt><dd>{}</dd>\
         <dt>wall time</dt><dd>{:.3} s</dd></dl>",
        r.out.stats.reclusterings,
        r.out.stats.recluster_wall_ns as f64 * 1e-6,
        esc(&r.workers),
        r.out.wall.as_secs_f64()
    );
    if let Some(truth) = r.truth {
        let s = score(plan, truth);
        h.push_str("<h2>Scores against ground truth</h2>");
        h.push_str(&scores_html(&s));
    }
    let _ = write!(
        h,
        "<h2>Plan</h2><div class=\"fig\" id=\"plan-figure\">{plan_fig}</div>\
         <h2>Positions over time</h2><div class=\"fig\" id=\"spacetime-figure\">{st_fig}</div>"
    );
    h.push_str(
        "<h2>Plan table</h2><div class=\"scroll\"><table id=\"plan-table\"><thead><tr>\
         <th>robot</th><th>start (s)</th><th>end (s)</th><th>duration (s)</th><th>action</th>\
         <th>cluster</th><th>joint with</th><th>confidence I/S/A/P/D</th></tr></thead><tbody>",
    );
    let secs = |t: i64| (t - plan.start_ns) as f64 * 1e-9;
    let palette = Palette::of_plan(plan);
    for s in &plan.steps {
        let k = s.confidence.counts();
        let _ = write!(
            h,
            "<tr><td>{}</td><td class=\"n\">{:.1}</td><td class=\"n\">{:.1}</td><td class=\"n\">{:.1}</td>\
             <td>{} {}</td><td><span class=\"sw\" style=\"background:{}\"></span>{}</td><td>{}</td>\
             <td class=\"n\">{}/{}/{}/{}/{}</td></tr>",
            esc(&s.robot),
            secs(s.start_ns),
            secs(s.end_ns),
            (s.end_ns - s.start_ns) as f64 * 1e-9,
            s.action.letter(),
            s.action.as_str(),
            palette.hex(s.cluster),
            s.cluster,
            esc(&s.joint_with.join(", ")),
            k[0],
            k[1],
            k[2],
            k[3],
            k[4]
        );
    }
    h.push_str("</tbody></table></div>");
    let params = serde_json::to_string_pretty(r.config)?;
    let _ = write!(
        h,
        "<h2>Parameters</h2><pre id=\"parameters\">{}</pre>",
        esc(&params)
    );
    h.push_str(
        "<p><small>Written by jointplan. Ground truth, when shown, was read only for \
         display and scoring.</small></p></body></html>\n",
    );
    Ok(h)
}

/// Runs `jointplan report`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let truth = args.truth.as_deref().map(read_truth).transpose()?;
    let Replayed {
        out,
        reader,
        config,
        notes,
    } = replay_with(
        &input_of(
            &args.file,
            &args.read,
            &ReadOptions::all(),
            &args.topics,
            &args.pipeline,
        )?,
        &args.pipeline,
        &settings(&args.pipeline, None, None, true, args.quiet)?,
    )?;
    if crate::output::output_elsewhere(&out, &args.pipeline) {
        return Ok(());
    }
    let title = args.file.file_name().map_or_else(
        || args.file.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    let html = report_html(&ReportInput {
        title,
        out: &out,
        reader: reader.as_ref(),
        config: &config,
        workers: args.pipeline.describe(),
        notes,
        truth: truth.as_deref(),
    })?;
    if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
    }
    std::fs::write(&args.out, html)
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    if let Some(dir) = &args.figures {
        let input = FigureInput::from_run(&out, config.task.as_ref(), truth.as_deref());
        for p in write_figures(dir, &input)? {
            eprintln!("  figure:      {}", p.display());
        }
    }
    eprintln!(
        "report: {} ({} plan steps, {} robots)",
        args.out.display(),
        out.plan.steps.len(),
        out.plan.robots.len()
    );
    if let Some(e) = reader.and_then(|r| r.error) {
        return Err(anyhow::Error::new(e).context(format!(
            "reading {} stopped early; the report covers what was read before the fault",
            args.file.display()
        )));
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests may unwrap")]
mod tests {
    use super::*;
    use jointplan_dataflows::run::{run as run_pipeline, RunOptions, SourceItem};
    use jointplan_datasets::sim::{simulate, SimConfig};

    #[test]
    fn report_of_a_simulated_trial_holds_table_figures_and_scores() {
        let sim = simulate(&SimConfig::trial(1, 3)).unwrap();
        let config = Config {
            task: Some(sim.task.clone()),
            ..Config::default()
        };
        let out = run_pipeline(
            sim.observations
                .clone()
                .into_iter()
                .map(SourceItem::Observation),
            RunOptions {
                config: config.clone(),
                export: true,
                ..RunOptions::default()
            },
        )
        .unwrap();
        let html = report_html(&ReportInput {
            title: "trial <1>".into(),
            out: &out,
            reader: None,
            config: &config,
            workers: "1 worker".into(),
            notes: vec![],
            truth: Some(&sim.truth),
        })
        .unwrap();
        assert!(html.contains("trial &lt;1&gt;"));
        let table = html.split("id=\"plan-table\"").nth(1).unwrap();
        let table = table.split("</table>").next().unwrap();
        assert_eq!(table.matches("<tr>").count(), out.plan.steps.len() + 1);
        assert_eq!(html.matches("<svg").count(), 2);
        assert!(html.contains("id=\"scores\"") && html.contains("frame accuracy"));
        assert!(html.contains(&format!("read {} = accepted", out.counts.read())));
        assert!(!html.contains("<script"));
        assert!(!html.contains("src=\"http") && !html.contains("href=\"http"));
    }
}
