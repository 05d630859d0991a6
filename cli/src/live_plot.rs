//! The figure of `bench --live --plot FILE.png`: what the detailed cadence costs.
//! Left, the sparse latency (p50 solid, p99 dashed) against the cadence, one colour
//! per fleet size; right, the detailed staleness against the cadence. Rows measured
//! with viewers running are left out (they answer another question).

use std::collections::BTreeMap;
use std::path::Path;

use jointplan_app::live::bench::LiveBenchRow;
use jointplan_app::viewers::scene::PALETTE;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use crate::figures::{font, register_font};

type Panel<'a> = ChartContext<'a, BitMapBackend<'a>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// One panel against the cadence, its mesh drawn.
fn panel<'a>(
    area: &DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>,
    caption: &str,
    unit: &str,
    max_x: f64,
    max_y: f64,
) -> Result<Panel<'a>, Box<dyn std::error::Error>> {
    let mut chart = ChartBuilder::on(area)
        .caption(caption, font(22))
        .margin(16)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(0f64..max_x, 0f64..max_y)?;
    chart
        .configure_mesh()
        .x_desc("detailed cadence (s of event time)")
        .y_desc(unit)
        .axis_desc_style(font(18))
        .label_style(font(16))
        .light_line_style(RGBColor(238, 238, 238).stroke_width(1))
        .draw()?;
    Ok(chart)
}

/// Writes the figure as a PNG file.
pub fn live_plot_png(rows: &[LiveBenchRow], path: &Path) -> anyhow::Result<()> {
    register_font()?;
    let rows: Vec<&LiveBenchRow> = rows.iter().filter(|r| r.stalled.is_none()).collect();
    anyhow::ensure!(!rows.is_empty(), "no rows to plot");
    let mut by_fleet: BTreeMap<usize, Vec<&LiveBenchRow>> = BTreeMap::new();
    for r in &rows {
        by_fleet.entry(r.robots).or_default().push(r);
    }
    for v in by_fleet.values_mut() {
        v.sort_by(|a, b| a.cadence_s.total_cmp(&b.cadence_s));
    }
    let finite = |x: f64| if x.is_finite() { x } else { 0.0 };
    let max_cadence = rows.iter().map(|r| r.cadence_s).fold(1.0, f64::max) * 1.05;
    let max_latency = rows
        .iter()
        .map(|r| finite(r.sparse_p99_ms).max(finite(r.sparse_p50_ms)))
        .fold(1.0, f64::max)
        * 1.1;
    let max_stale = rows
        .iter()
        .map(|r| finite(r.detailed_staleness_ms) / 1000.0)
        .fold(1.0, f64::max)
        * 1.1;
    let root = BitMapBackend::new(path, (1400, 560)).into_drawing_area();
    let draw = || -> Result<(), Box<dyn std::error::Error>> {
        root.fill(&WHITE)?;
        let (left, right) = root.split_horizontally(760);
        let mut latency = panel(
            &left,
            "sparse latency (p50 solid, p99 dashed)",
            "ms",
            max_cadence,
            max_latency,
        )?;
        let mut stale = panel(&right, "detailed staleness", "s", max_cadence, max_stale)?;
        for (k, (robots, rs)) in by_fleet.iter().enumerate() {
            let (r, g, b) = PALETTE[k % PALETTE.len()];
            let c = RGBColor(r, g, b);
            let p50: Vec<(f64, f64)> = rs
                .iter()
                .map(|r| (r.cadence_s, finite(r.sparse_p50_ms)))
                .collect();
            let p99: Vec<(f64, f64)> = rs
                .iter()
                .map(|r| (r.cadence_s, finite(r.sparse_p99_ms)))
                .collect();
            latency
                .draw_series(LineSeries::new(p50.clone(), c.stroke_width(3)))?
                .label(format!("{robots} robots"))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 24, y)], c.stroke_width(3))
                });
            latency.draw_series(p50.iter().map(|&p| Circle::new(p, 4, c.filled())))?;
            latency.draw_series(DashedLineSeries::new(p99, 8, 5, c.stroke_width(2)))?;
            let st: Vec<(f64, f64)> = rs
                .iter()
                .map(|r| (r.cadence_s, finite(r.detailed_staleness_ms) / 1000.0))
                .collect();
            stale.draw_series(LineSeries::new(st.clone(), c.stroke_width(3)))?;
            stale.draw_series(st.iter().map(|&p| Circle::new(p, 4, c.filled())))?;
        }
        latency
            .configure_series_labels()
            .background_style(WHITE.mix(0.9))
            .border_style(RGBColor(200, 200, 200))
            .label_font(font(16))
            .position(SeriesLabelPosition::UpperRight)
            .draw()?;
        root.present()?;
        Ok(())
    };
    draw().map_err(|e| anyhow::anyhow!("cannot draw {}: {e}", path.display()))
}
