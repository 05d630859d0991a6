//! Figures of a learned plan: the plan as bars along time (`plan.svg`, `plan.png`) and
//! the robots' positions over time coloured by cluster (`spacetime.svg`,
//! `spacetime.png`).
//!
//! The bar chart has one row per robot, one bar segment per plan step with the
//! action's letter inside (A Approach, P Push, S Search, D Dock, I Idle) and the
//! step's cluster as its colour; joint steps carry a dark strip and a line to the
//! partner's row. With ground truth, each robot's true actions are drawn beneath its
//! learned ones (ground truth is only displayed here, never used to make the plan).
//!
//! The space–time figure has two panels sharing the time axis, x(t) above y(t): every
//! pose is a point coloured by the cluster its tick was assigned to, so robots acting
//! jointly show as trajectories that meet and share a colour. The base and destination
//! areas of the task map are shaded bands and box sightings are black crosses; both
//! are left out when the input has none (MRCLAM).
//!
//! Both figures are drawn once, generically over plotters' backends, so the SVG and
//! the PNG show the same thing. Text uses the bundled DejaVu Sans, so PNGs render
//! without system fonts.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Once;

use anyhow::Context;
// Cluster colours (Tableau 10, shared with the Foxglove scene), repeated past ten.
use jointplan_app::viewers::scene::PALETTE;
use jointplan_dataflows::run::RunOutput;
use jointplan_datasets::sim::TruthRow;
use jointplan_schemas::{Assignment, Hypothesis, ObjectKind, Percept, Plan, PoseRecord, TaskMap};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

/// DejaVu Sans (Bitstream Vera licence, `cli/assets/fonts/LICENSE-DejaVu.txt`).
static FONT: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");
/// The family name figures ask for; the bundled font is registered under it.
const FAMILY: &str = "sans-serif";

/// Width of both figures, pixels.
pub const WIDTH: u32 = 1400;
/// Height of the space–time figure, pixels.
pub const SPACETIME_HEIGHT: u32 = 900;

/// Outline of a learned step; used for nothing else, so a figure's steps can be counted.
pub const STEP_EDGE: RGBColor = RGBColor(40, 40, 40);
/// Outline of a ground-truth segment.
const TRUTH_EDGE: RGBColor = RGBColor(110, 110, 110);
/// Fill of ground-truth segments (truth has no clusters).
const TRUTH_FILL: RGBColor = RGBColor(225, 225, 225);
/// The joint-action strip and connector.
const JOINT: RGBColor = RGBColor(20, 20, 20);
/// Points whose tick has no cluster.
const UNASSIGNED: RGBColor = RGBColor(170, 170, 170);

/// Cluster colours: the plan's clusters in id order take the palette's colours in turn
/// (ids are sparse, so colouring by id would make neighbours alike).
#[derive(Clone, Debug, Default)]
pub struct Palette {
    rank: BTreeMap<u32, usize>,
}

impl Palette {
    /// The palette of a plan's clusters.
    pub fn of_plan(plan: &Plan) -> Self {
        let mut rank = BTreeMap::new();
        for s in &plan.steps {
            rank.insert(s.cluster, 0);
        }
        for (i, v) in rank.values_mut().enumerate() {
            *v = i;
        }
        Self { rank }
    }

    /// The colour of a cluster as `(r, g, b)` (one not in the plan is coloured by
    /// its id).
    pub fn rgb(&self, cluster: u32) -> (u8, u8, u8) {
        let i = self.rank.get(&cluster).copied().unwrap_or(cluster as usize);
        PALETTE[i % PALETTE.len()]
    }

    /// The colour of a cluster.
    pub fn colour(&self, cluster: u32) -> RGBColor {
        let (r, g, b) = self.rgb(cluster);
        RGBColor(r, g, b)
    }

    /// The colour of a cluster as CSS hex (`#1f77b4`).
    pub fn hex(&self, cluster: u32) -> String {
        let (r, g, b) = self.rgb(cluster);
        format!("#{r:02x}{g:02x}{b:02x}")
    }
}

pub(crate) fn register_font() -> anyhow::Result<()> {
    static ONCE: Once = Once::new();
    let mut ok = true;
    ONCE.call_once(|| {
        ok = plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok();
    });
    anyhow::ensure!(ok, "the bundled font could not be loaded");
    Ok(())
}

/// Everything the figures show. Ground truth is optional and only displayed.
#[derive(Clone, Copy)]
pub struct FigureInput<'a> {
    /// The learned plan.
    pub plan: &'a Plan,
    /// Robot poses in the world frame.
    pub poses: &'a [PoseRecord],
    /// The final assignment of ticks to clusters.
    pub assignments: &'a [Assignment],
    /// Remembered objects; box sightings (`in_view`) are drawn.
    pub percepts: &'a [Percept],
    /// The task map, if the input has one.
    pub task: Option<&'a TaskMap>,
    /// Ground truth, shown beneath the learned actions.
    pub truth: Option<&'a [TruthRow]>,
}

impl<'a> FigureInput<'a> {
    /// Only `plan`: no poses, clusters, objects, task or truth.
    #[cfg(test)]
    pub fn of_plan(plan: &'a Plan) -> Self {
        Self {
            plan,
            poses: &[],
            assignments: &[],
            percepts: &[],
            task: None,
            truth: None,
        }
    }

    /// The figure input of a run made with `export: true` (without exports only the
    /// plan can be drawn; the space–time figure is then empty).
    pub fn from_run(
        out: &'a RunOutput,
        task: Option<&'a TaskMap>,
        truth: Option<&'a [TruthRow]>,
    ) -> Self {
        let (poses, assignments, percepts): (&[PoseRecord], &[Assignment], &[Percept]) =
            match &out.exports {
                Some(e) => (&e.poses, &e.assignments, &e.percepts),
                None => (&[], &[], &[]),
            };
        Self {
            plan: &out.plan,
            poses,
            assignments,
            percepts,
            task,
            truth,
        }
    }

    fn secs(&self, t_ns: i64) -> f64 {
        (t_ns - self.plan.start_ns) as f64 * 1e-9
    }

    /// The robots shown: the plan's, then any only in the poses or the truth.
    fn robots(&self) -> Vec<String> {
        let mut robots = self.plan.robots.clone();
        let extra = self
            .poses
            .iter()
            .map(|p| &p.robot)
            .chain(self.truth.into_iter().flatten().map(|r| &r.robot));
        for r in extra {
            if !robots.contains(r) {
                robots.push(r.clone());
            }
        }
        robots
    }

    /// Length of the time axis, s: the plan's, or as far as poses or truth reach.
    fn time_span_s(&self) -> f64 {
        let mut end = self.plan.total_time_s;
        for t in self
            .poses
            .iter()
            .map(|p| p.t_ns)
            .chain(self.truth.into_iter().flatten().map(|r| r.t_ns))
        {
            end = end.max(self.secs(t));
        }
        if end.is_finite() && end > 0.0 {
            end
        } else {
            1.0
        }
    }
}

/// One contiguous segment of one robot's ground truth.
#[derive(Clone, Debug, PartialEq)]
pub struct TruthSegment {
    /// Robot id.
    pub robot: String,
    /// First tick, ns.
    pub start_ns: i64,
    /// Start of the next segment, or the last tick, ns.
    pub end_ns: i64,
    /// The true action.
    pub action: Hypothesis,
    /// Whether it is a joint segment (a shared `push-…` group).
    pub joint: bool,
}

/// Collapses truth rows into segments of one action and group per robot.
pub fn truth_segments(truth: &[TruthRow]) -> Vec<TruthSegment> {
    let mut by_robot: BTreeMap<&str, Vec<&TruthRow>> = BTreeMap::new();
    for r in truth {
        by_robot.entry(r.robot.as_str()).or_default().push(r);
    }
    let mut out = Vec::new();
    for (robot, mut rows) in by_robot {
        rows.sort_by_key(|r| r.t_ns);
        let mut segs: Vec<(TruthSegment, &str)> = Vec::new();
        for r in rows {
            match segs.last_mut() {
                Some((s, g)) if s.action == r.action && *g == r.group => s.end_ns = r.t_ns,
                _ => {
                    if let Some((s, _)) = segs.last_mut() {
                        s.end_ns = r.t_ns;
                    }
                    segs.push((
                        TruthSegment {
                            robot: robot.to_string(),
                            start_ns: r.t_ns,
                            end_ns: r.t_ns,
                            action: r.action,
                            joint: r.group.starts_with("push-"),
                        },
                        r.group.as_str(),
                    ));
                }
            }
        }
        out.extend(segs.into_iter().map(|(s, _)| s));
    }
    out
}

type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

pub(crate) fn font(size: u32) -> TextStyle<'static> {
    (FAMILY, size).into_font().color(&BLACK)
}

fn centred(size: u32) -> TextStyle<'static> {
    font(size).pos(Pos::new(HPos::Center, VPos::Center))
}

fn left_middle(size: u32) -> TextStyle<'static> {
    font(size).pos(Pos::new(HPos::Left, VPos::Center))
}

fn right_middle(size: u32) -> TextStyle<'static> {
    font(size).pos(Pos::new(HPos::Right, VPos::Center))
}

/// Black text on light fills, white on dark ones.
fn text_on(fill: RGBColor) -> RGBColor {
    let RGBColor(r, g, b) = fill;
    let luminance = 0.299 * f64::from(r) + 0.587 * f64::from(g) + 0.114 * f64::from(b);
    if luminance > 140.0 {
        BLACK
    } else {
        WHITE
    }
}

/// Height of the plan figure for a number of robots, pixels.
pub fn plan_height(robots: usize, with_truth: bool) -> u32 {
    let rows = robots.max(1) * if with_truth { 2 } else { 1 };
    (150 + 56 * rows + 110) as u32
}

/// Rows of the bar chart: (label, robot, is truth).
fn plan_rows(input: &FigureInput<'_>) -> Vec<(String, String, bool)> {
    let mut rows = Vec::new();
    for r in input.robots() {
        rows.push((r.clone(), r.clone(), false));
        if input.truth.is_some() {
            rows.push((format!("{r} truth"), r, true));
        }
    }
    rows
}

/// One bar of the plan chart: `x` (s) by `y` (rows), filled and outlined, with a dark
/// strip of height `joint_strip` along its bottom for a joint action, and its action's
/// letter at height `text_y`.
struct Bar<'a> {
    x: (f64, f64),
    y: (f64, f64),
    fill: RGBColor,
    edge: RGBColor,
    joint_strip: Option<f64>,
    letter: char,
    text: TextStyle<'a>,
    text_y: f64,
}

fn draw_bar<DB: DrawingBackend>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    bar: &Bar<'_>,
) -> DrawResult<DB> {
    let ((x0, x1), (b0, b1)) = (bar.x, bar.y);
    chart.draw_series([
        Rectangle::new([(x0, b0), (x1, b1)], bar.fill.filled()),
        Rectangle::new([(x0, b0), (x1, b1)], bar.edge.stroke_width(1)),
    ])?;
    if let Some(h) = bar.joint_strip {
        chart.draw_series(std::iter::once(Rectangle::new(
            [(x0, b0), (x1, b0 + h)],
            JOINT.filled(),
        )))?;
    }
    chart.plotting_area().draw(&Text::new(
        bar.letter.to_string(),
        (0.5 * (x0 + x1), bar.text_y),
        bar.text.clone(),
    ))?;
    Ok(())
}

fn draw_plan<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    input: &FigureInput<'_>,
) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    let palette = Palette::of_plan(input.plan);
    let (w, h) = root.dim_in_pixel();
    let (chart_area, legend_area) = root.split_vertically(h.saturating_sub(110));
    let rows = plan_rows(input);
    let n_rows = rows.len().max(1) as f64;
    let span = input.time_span_s();
    let title = if input.truth.is_some() {
        "learned plan (upper bar) and ground truth (lower bar) per robot"
    } else {
        "learned plan per robot"
    };
    let mut chart = ChartBuilder::on(&chart_area)
        .caption(title, font(26))
        .margin(18)
        .x_label_area_size(60)
        .y_label_area_size(130)
        .build_cartesian_2d(0f64..span, 0f64..n_rows)?;
    chart
        .configure_mesh()
        .disable_y_mesh()
        .y_labels(0)
        .x_desc("time (s)")
        .axis_desc_style(font(20))
        .label_style(font(18))
        .light_line_style(RGBColor(235, 235, 235).stroke_width(1))
        .draw()?;
    // Row r (from the top) spans y in [n - r - 1, n - r).
    let row_of = |robot: &str, truth: bool| {
        rows.iter()
            .position(|(_, r, t)| r == robot && *t == truth)
            .map(|i| n_rows - i as f64 - 1.0)
    };
    for (i, (label, _, truth)) in rows.iter().enumerate() {
        let y = n_rows - i as f64 - 0.5;
        let (px, py) = chart.backend_coord(&(0.0, y));
        let style = right_middle(if *truth { 16 } else { 20 });
        root.draw(&Text::new(label.clone(), (px - 10, py), style))?;
    }
    let px_per_s = f64::from(w.saturating_sub(200).max(1)) / span;
    let letter_size = |dur_s: f64| ((dur_s * px_per_s) as u32).clamp(9, 20);
    // Learned steps.
    for step in &input.plan.steps {
        let Some(y0) = row_of(&step.robot, false) else {
            continue;
        };
        let (x0, x1) = (input.secs(step.start_ns), input.secs(step.end_ns));
        let fill = palette.colour(step.cluster);
        let ink = text_on(fill);
        draw_bar(
            &mut chart,
            &Bar {
                x: (x0, x1),
                y: (y0 + 0.14, y0 + 0.86),
                fill,
                edge: STEP_EDGE,
                joint_strip: (!step.joint_with.is_empty()).then_some(0.12),
                letter: step.action.letter(),
                text: centred(letter_size(x1 - x0)).color(&ink),
                text_y: y0 + 0.53,
            },
        )?;
    }
    // Connectors from each joint step to its partner in the nearest row below, where
    // the overlap is wide enough to see (the dark strip marks every joint step).
    for step in &input.plan.steps {
        let Some(ya) = row_of(&step.robot, false) else {
            continue;
        };
        let partner = input
            .plan
            .steps
            .iter()
            .filter(|o| step.joint_with.contains(&o.robot) && o.cluster == step.cluster)
            .filter(|o| o.start_ns <= step.end_ns && step.start_ns <= o.end_ns)
            .filter_map(|o| row_of(&o.robot, false).map(|y| (y, o)))
            .filter(|(y, _)| *y < ya)
            .max_by(|a, b| a.0.total_cmp(&b.0));
        let Some((yb, other)) = partner else {
            continue;
        };
        let (s, e) = (
            step.start_ns.max(other.start_ns),
            step.end_ns.min(other.end_ns),
        );
        if input.secs(e) - input.secs(s) < 14.0 / px_per_s {
            continue;
        }
        // Near the overlap's start, where it hides no letter.
        let x = input.secs(s + (e - s) / 10);
        chart.draw_series(LineSeries::new(
            [(x, yb + 0.86), (x, ya + 0.14)],
            JOINT.mix(0.7).stroke_width(2),
        ))?;
    }
    // Ground truth.
    if let Some(truth) = input.truth {
        for seg in truth_segments(truth) {
            let Some(y0) = row_of(&seg.robot, true) else {
                continue;
            };
            let (x0, x1) = (input.secs(seg.start_ns), input.secs(seg.end_ns));
            draw_bar(
                &mut chart,
                &Bar {
                    x: (x0, x1),
                    y: (y0 + 0.22, y0 + 0.78),
                    fill: TRUTH_FILL,
                    edge: TRUTH_EDGE,
                    joint_strip: seg.joint.then_some(0.1),
                    letter: seg.action.letter(),
                    text: centred(letter_size(x1 - x0).min(16)),
                    text_y: y0 + 0.52,
                },
            )?;
        }
    }
    if input.plan.steps.is_empty() {
        chart.plotting_area().draw(&Text::new(
            "no plan steps".to_string(),
            (0.5 * span, 0.5 * n_rows),
            centred(22),
        ))?;
    }
    draw_plan_legend(&legend_area, input.plan, &palette)
}

fn draw_plan_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    plan: &Plan,
    palette: &Palette,
) -> DrawResult<DB> {
    let letters: Vec<String> = [
        Hypothesis::Approach,
        Hypothesis::Push,
        Hypothesis::Search,
        Hypothesis::Dock,
        Hypothesis::Idle,
    ]
    .iter()
    .map(|h| format!("{} = {}", h.letter(), h.as_str()))
    .collect();
    area.draw(&Text::new(
        format!(
            "{}  ·  dark strip and line = joint action",
            letters.join("  ·  ")
        ),
        (150, 22),
        left_middle(18),
    ))?;
    let mut clusters: Vec<u32> = plan.steps.iter().map(|s| s.cluster).collect();
    clusters.sort_unstable();
    clusters.dedup();
    let mut x = 150;
    area.draw(&Text::new(
        "clusters:".to_string(),
        (x, 64),
        left_middle(18),
    ))?;
    x += 95;
    for c in clusters.iter().take(16) {
        area.draw(&Rectangle::new(
            [(x, 54), (x + 22, 74)],
            palette.colour(*c).filled(),
        ))?;
        area.draw(&Text::new(c.to_string(), (x + 28, 64), left_middle(18)))?;
        x += 70;
    }
    if clusters.len() > 16 {
        area.draw(&Text::new(
            format!("… {} in all", clusters.len()),
            (x, 64),
            left_middle(18),
        ))?;
    }
    Ok(())
}

/// Data range of a set of values, padded; `None` without finite values.
fn padded_range(values: impl Iterator<Item = f64>) -> std::ops::Range<f64> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return -1.0..1.0;
    }
    let pad = ((hi - lo) * 0.06).max(0.25);
    (lo - pad)..(hi + pad)
}

/// Picks the plotted coordinate from (x, y).
type Coordinate = fn(f64, f64) -> f64;

/// At most this many points per robot are drawn (evenly thinned beyond).
const MAX_POINTS_PER_ROBOT: usize = 1200;

fn draw_spacetime<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    input: &FigureInput<'_>,
) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    let palette = Palette::of_plan(input.plan);
    let (_, h) = root.dim_in_pixel();
    let (plots, legend_area) = root.split_vertically(h.saturating_sub(70));
    let (title_area, panels) = plots.split_vertically(50);
    title_area.draw(&Text::new(
        "robot positions over time, coloured by cluster (joint actions: trajectories meet)"
            .to_string(),
        (WIDTH as i32 / 2, 28),
        centred(24),
    ))?;
    let halves = panels.split_evenly((2, 1));
    let span = input.time_span_s();
    let clusters: HashMap<(&str, i64), u32> = input
        .assignments
        .iter()
        .map(|a| ((a.entity.as_str(), a.t_ns), a.cluster))
        .collect();
    let robots = input.robots();
    let boxes: Vec<&Percept> = input
        .percepts
        .iter()
        .filter(|p| p.kind == ObjectKind::Box && p.in_view)
        .collect();
    let areas: Vec<(&str, &jointplan_schemas::Area, RGBColor)> = input
        .task
        .map(|t| {
            vec![
                ("base", &t.base, RGBColor(120, 200, 120)),
                ("destination", &t.destination, RGBColor(250, 190, 110)),
            ]
        })
        .unwrap_or_default();
    let pickers: [(&str, Coordinate); 2] = [("x (m)", |x, _| x), ("y (m)", |_, y| y)];
    for (panel, (axis, pick)) in halves.iter().zip(pickers) {
        let is_x = axis.starts_with('x');
        let range = padded_range(
            input
                .poses
                .iter()
                .map(|p| pick(p.x, p.y))
                .chain(boxes.iter().map(|b| pick(b.x, b.y)))
                .chain(areas.iter().flat_map(|(_, a, _)| {
                    if is_x {
                        [a.x_min, a.x_max]
                    } else {
                        [a.y_min, a.y_max]
                    }
                })),
        );
        let mut chart = ChartBuilder::on(panel)
            .margin(14)
            .x_label_area_size(if is_x { 30 } else { 55 })
            .y_label_area_size(80)
            .build_cartesian_2d(0f64..span, range.clone())?;
        let mut mesh = chart.configure_mesh();
        mesh.y_desc(axis)
            .axis_desc_style(font(20))
            .label_style(font(17))
            .light_line_style(RGBColor(238, 238, 238).stroke_width(1));
        if !is_x {
            mesh.x_desc("time (s)");
        }
        mesh.draw()?;
        for (name, a, colour) in &areas {
            let (lo, hi) = if is_x {
                (a.x_min, a.x_max)
            } else {
                (a.y_min, a.y_max)
            };
            let (lo, hi) = (lo.max(range.start), hi.min(range.end));
            if lo >= hi {
                continue;
            }
            chart.draw_series(std::iter::once(Rectangle::new(
                [(0.0, lo), (span, hi)],
                colour.mix(0.28).filled(),
            )))?;
            chart.plotting_area().draw(&Text::new(
                name.to_string(),
                (span * 0.005, hi),
                font(16).pos(Pos::new(HPos::Left, VPos::Top)),
            ))?;
        }
        for (k, robot) in robots.iter().enumerate() {
            let track: Vec<&PoseRecord> =
                input.poses.iter().filter(|p| &p.robot == robot).collect();
            if track.is_empty() {
                continue;
            }
            let stride = track.len().div_ceil(MAX_POINTS_PER_ROBOT).max(1);
            chart.draw_series(LineSeries::new(
                track
                    .iter()
                    .step_by(stride)
                    .map(|p| (input.secs(p.t_ns), pick(p.x, p.y))),
                RGBColor(90, 90, 90).mix(0.5).stroke_width(1),
            ))?;
            let colour_of = |p: &PoseRecord| {
                clusters
                    .get(&(p.robot.as_str(), p.t_ns))
                    .copied()
                    .or_else(|| input.plan.action_at(&p.robot, p.t_ns).map(|s| s.cluster))
                    .map_or(UNASSIGNED, |c| palette.colour(c))
            };
            let points = track.iter().step_by(stride).map(|p| {
                let c = (input.secs(p.t_ns), pick(p.x, p.y));
                (c, colour_of(p))
            });
            if k % 2 == 0 {
                chart.draw_series(points.map(|(c, col)| Circle::new(c, 3, col.filled())))?;
            } else {
                chart
                    .draw_series(points.map(|(c, col)| TriangleMarker::new(c, 4, col.filled())))?;
            }
            if let Some(last) = track.last() {
                chart.plotting_area().draw(&Text::new(
                    robot.clone(),
                    (input.secs(last.t_ns), pick(last.x, last.y)),
                    font(16).pos(Pos::new(HPos::Right, VPos::Bottom)),
                ))?;
            }
        }
        chart.draw_series(boxes.iter().map(|b| {
            Cross::new(
                (input.secs(b.t_ns), pick(b.x, b.y)),
                4,
                BLACK.stroke_width(1),
            )
        }))?;
    }
    let mut legend = vec![
        "points: ticks, colour = cluster".to_string(),
        "circles, triangles: alternate robots, named at the end of each track".to_string(),
    ];
    if !boxes.is_empty() {
        legend.push("× box sighted".into());
    }
    if input.task.is_some() {
        legend.push("bands: base, destination".into());
    }
    legend_area.draw(&Text::new(legend.join("  ·  "), (100, 30), left_middle(17)))?;
    if input.poses.is_empty() {
        root.draw(&Text::new(
            "no poses (run without exports)".to_string(),
            (WIDTH as i32 / 2, h as i32 / 2),
            centred(22),
        ))?;
    }
    Ok(())
}

/// The plan bar chart as SVG text.
pub fn plan_svg(input: &FigureInput<'_>) -> anyhow::Result<String> {
    register_font()?;
    let mut s = String::new();
    {
        let size = (
            WIDTH,
            plan_height(input.robots().len(), input.truth.is_some()),
        );
        let root = SVGBackend::with_string(&mut s, size).into_drawing_area();
        draw_plan(&root, input).map_err(|e| anyhow::anyhow!("cannot draw the plan: {e}"))?;
        root.present()
            .map_err(|e| anyhow::anyhow!("cannot draw the plan: {e}"))?;
    }
    Ok(s)
}

/// The space–time figure as SVG text.
pub fn spacetime_svg(input: &FigureInput<'_>) -> anyhow::Result<String> {
    register_font()?;
    let mut s = String::new();
    {
        let root = SVGBackend::with_string(&mut s, (WIDTH, SPACETIME_HEIGHT)).into_drawing_area();
        draw_spacetime(&root, input)
            .map_err(|e| anyhow::anyhow!("cannot draw the space-time figure: {e}"))?;
        root.present()
            .map_err(|e| anyhow::anyhow!("cannot draw the space-time figure: {e}"))?;
    }
    Ok(s)
}

/// Writes the plan bar chart as a PNG file.
pub fn plan_png(input: &FigureInput<'_>, path: &Path) -> anyhow::Result<()> {
    register_font()?;
    let size = (
        WIDTH,
        plan_height(input.robots().len(), input.truth.is_some()),
    );
    let root = BitMapBackend::new(path, size).into_drawing_area();
    draw_plan(&root, input).map_err(|e| anyhow::anyhow!("cannot draw the plan: {e}"))?;
    root.present()
        .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))
}

/// Writes the space–time figure as a PNG file.
pub fn spacetime_png(input: &FigureInput<'_>, path: &Path) -> anyhow::Result<()> {
    register_font()?;
    let root = BitMapBackend::new(path, (WIDTH, SPACETIME_HEIGHT)).into_drawing_area();
    draw_spacetime(&root, input)
        .map_err(|e| anyhow::anyhow!("cannot draw the space-time figure: {e}"))?;
    root.present()
        .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))
}

/// Writes `plan.svg`, `plan.png`, `spacetime.svg` and `spacetime.png` into `dir`;
/// returns the paths written.
pub fn write_figures(dir: &Path, input: &FigureInput<'_>) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let mut written = Vec::new();
    let plan = dir.join("plan.svg");
    std::fs::write(&plan, plan_svg(input)?)
        .with_context(|| format!("cannot write {}", plan.display()))?;
    written.push(plan);
    let plan = dir.join("plan.png");
    plan_png(input, &plan)?;
    written.push(plan);
    let st = dir.join("spacetime.svg");
    std::fs::write(&st, spacetime_svg(input)?)
        .with_context(|| format!("cannot write {}", st.display()))?;
    written.push(st);
    let st = dir.join("spacetime.png");
    spacetime_png(input, &st)?;
    written.push(st);
    Ok(written)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests may unwrap")]
mod tests {
    use super::*;
    use jointplan_schemas::{Confidence, PlanStep};

    const T0: i64 = 1_262_304_000_000_000_000;
    const S: i64 = 1_000_000_000;

    fn step(robot: &str, start_s: i64, end_s: i64, action: Hypothesis, cluster: u32) -> PlanStep {
        PlanStep {
            robot: robot.into(),
            start_ns: T0 + start_s * S,
            end_ns: T0 + end_s * S,
            action,
            cluster,
            joint_with: Vec::new(),
            confidence: Confidence::default(),
            joint: Vec::new(),
        }
    }

    fn plan() -> Plan {
        let mut steps = vec![
            step("r1", 0, 40, Hypothesis::Search, 0),
            step("r1", 40, 60, Hypothesis::Approach, 1),
            step("r1", 60, 100, Hypothesis::Push, 2),
            step("r1", 100, 130, Hypothesis::Dock, 3),
            step("r2", 0, 50, Hypothesis::Search, 4),
            step("r2", 50, 62, Hypothesis::Idle, 5),
            step("r2", 62, 100, Hypothesis::Push, 2),
        ];
        steps[2].joint_with = vec!["r2".into()];
        steps[6].joint_with = vec!["r1".into()];
        let mut p = Plan::empty();
        p.steps = steps;
        p.refresh_summary();
        p
    }

    fn poses() -> Vec<PoseRecord> {
        (0..130)
            .flat_map(|k| {
                let t_ns = T0 + k * S;
                ["r1", "r2"]
                    .into_iter()
                    .enumerate()
                    .map(move |(i, r)| PoseRecord {
                        robot: r.into(),
                        t_ns,
                        x: k as f64 * 0.05,
                        y: i as f64 + (k as f64 * 0.1).sin(),
                        theta: 0.0,
                        v: 0.1,
                        omega: 0.0,
                    })
            })
            .collect()
    }

    /// The contents of every `<text>` element, trimmed.
    fn texts(svg: &str) -> Vec<String> {
        svg.split("</text>")
            .filter(|chunk| chunk.contains("<text"))
            .filter_map(|chunk| chunk.rsplit('>').next())
            .map(|t| t.trim().to_string())
            .collect()
    }

    /// Single-letter text elements naming an action.
    fn letters(svg: &str) -> Vec<char> {
        texts(svg)
            .iter()
            .filter_map(|t| {
                let mut c = t.chars();
                match (c.next(), c.next()) {
                    (Some(l), None) if "APSDI".contains(l) => Some(l),
                    _ => None,
                }
            })
            .collect()
    }

    fn edge_rects(svg: &str, edge: RGBColor) -> usize {
        let RGBColor(r, g, b) = edge;
        let stroke = format!("stroke=\"#{r:02X}{g:02X}{b:02X}\"");
        svg.split("<rect")
            .skip(1)
            .filter(|r| r.split("/>").next().is_some_and(|r| r.contains(&stroke)))
            .count()
    }

    #[test]
    fn plan_svg_has_one_labelled_segment_per_step() {
        let plan = plan();
        let poses = poses();
        let input = FigureInput {
            poses: &poses,
            ..FigureInput::of_plan(&plan)
        };
        let svg = plan_svg(&input).unwrap();
        let mut got = letters(&svg);
        let mut want: Vec<char> = plan.steps.iter().map(|s| s.action.letter()).collect();
        got.sort_unstable();
        want.sort_unstable();
        assert_eq!(got, want);
        assert_eq!(edge_rects(&svg, STEP_EDGE), plan.steps.len());
        let t = texts(&svg);
        for label in ["r1", "r2", "time (s)"] {
            assert!(t.iter().any(|x| x == label), "{label} missing in {t:?}");
        }
        // One connector for the one joint pair.
        assert_eq!(
            svg.matches("stroke=\"#141414\" stroke-width=\"2\"").count(),
            1
        );
    }

    #[test]
    fn truth_rows_are_drawn_beneath() {
        let plan = plan();
        let truth: Vec<TruthRow> = (0..130)
            .map(|k| TruthRow {
                robot: "r1".into(),
                t_ns: T0 + k * S,
                action: if k < 50 {
                    Hypothesis::Search
                } else {
                    Hypothesis::Push
                },
                group: if k < 50 {
                    "r1-0".into()
                } else {
                    "push-box1".into()
                },
            })
            .collect();
        let segs = truth_segments(&truth);
        assert_eq!(segs.len(), 2);
        assert_eq!(segs[0].end_ns, segs[1].start_ns);
        assert!(segs[1].joint && !segs[0].joint);
        let input = FigureInput {
            truth: Some(&truth),
            ..FigureInput::of_plan(&plan)
        };
        let svg = plan_svg(&input).unwrap();
        assert_eq!(letters(&svg).len(), plan.steps.len() + 2);
        assert_eq!(edge_rects(&svg, TRUTH_EDGE), 2);
        assert!(texts(&svg).iter().any(|x| x == "r1 truth"));
    }

    fn decode_png(path: &Path) -> (u32, u32, Vec<u8>) {
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).unwrap();
        buf.truncate(info.buffer_size());
        (info.width, info.height, buf)
    }

    #[test]
    fn pngs_have_the_expected_size_and_are_not_blank() {
        let plan = plan();
        let poses = poses();
        let dir = tempfile::tempdir().unwrap();
        let input = FigureInput {
            poses: &poses,
            ..FigureInput::of_plan(&plan)
        };
        let written = write_figures(dir.path(), &input).unwrap();
        assert_eq!(written.len(), 4);
        let (w, h, px) = decode_png(&dir.path().join("plan.png"));
        assert_eq!((w, h), (WIDTH, plan_height(2, false)));
        let distinct: std::collections::HashSet<&[u8]> = px.chunks(3).collect();
        assert!(distinct.len() > 10, "{} colours", distinct.len());
        // Each step's cluster colour appears in the bitmap.
        for s in &plan.steps {
            let RGBColor(r, g, b) = Palette::of_plan(&plan).colour(s.cluster);
            assert!(distinct.contains(&[r, g, b][..]), "cluster {}", s.cluster);
        }
        // Text is rendered: the label column (left of the bars) holds dark pixels.
        let dark_in_labels = (0..h as usize)
            .flat_map(|y| (0..140usize).map(move |x| (y * w as usize + x) * 3))
            .filter(|&i| px[i] < 80 && px[i + 1] < 80 && px[i + 2] < 80)
            .count();
        assert!(dark_in_labels > 20, "{dark_in_labels} dark label pixels");
        let (w, h, px) = decode_png(&dir.path().join("spacetime.png"));
        assert_eq!((w, h), (WIDTH, SPACETIME_HEIGHT));
        let distinct: std::collections::HashSet<&[u8]> = px.chunks(3).collect();
        assert!(distinct.len() > 10);
    }

    #[test]
    fn spacetime_colours_points_by_assigned_cluster_and_draws_the_task_map() {
        let plan = plan();
        let poses = poses();
        // Every r1 tick in cluster 2 (whatever its plan step says); r2 unassigned.
        let assignments: Vec<Assignment> = poses
            .iter()
            .filter(|p| p.robot == "r1")
            .map(|p| Assignment {
                entity: p.robot.clone(),
                t_ns: p.t_ns,
                cluster: 2,
            })
            .collect();
        let percepts: Vec<Percept> = (60..64)
            .map(|k| Percept {
                robot: "r1".into(),
                t_ns: T0 + k * S,
                object_id: "box1".into(),
                kind: ObjectKind::Box,
                x: 3.0,
                y: 1.0,
                last_seen_ns: T0 + k * S,
                in_view: true,
            })
            .collect();
        let area = |name: &str, x0: f64, x1: f64| jointplan_schemas::Area {
            name: name.into(),
            x_min: x0,
            y_min: 0.0,
            x_max: x1,
            y_max: 1.0,
        };
        let task = TaskMap {
            base: area("base", 0.0, 1.0),
            search: area("search", 2.0, 4.0),
            destination: area("destination", 5.0, 6.0),
            bounds: area("bounds", 0.0, 6.0),
        };
        let input = FigureInput {
            poses: &poses,
            assignments: &assignments,
            percepts: &percepts,
            task: Some(&task),
            ..FigureInput::of_plan(&plan)
        };
        let svg = spacetime_svg(&input).unwrap();
        let t = texts(&svg);
        assert_eq!(t.iter().filter(|x| *x == "base").count(), 2);
        assert_eq!(t.iter().filter(|x| *x == "destination").count(), 2);
        assert!(t.iter().any(|x| x.contains("box sighted")));
        let fill = format!("fill=\"{}\"", Palette::of_plan(&plan).hex(2).to_uppercase());
        let r1_points = svg
            .split("<circle")
            .skip(1)
            .filter(|c| c.split("/>").next().is_some_and(|c| c.contains(&fill)))
            .count();
        // r1 is drawn as circles, in both panels.
        assert_eq!(r1_points, 2 * assignments.len());
    }

    #[test]
    fn spacetime_draws_without_task_or_poses() {
        let plan = Plan::empty();
        let input = FigureInput::of_plan(&plan);
        let svg = spacetime_svg(&input).unwrap();
        assert!(svg.contains("no poses"));
        let svg = plan_svg(&input).unwrap();
        assert!(svg.contains("no plan steps"));
    }
}
