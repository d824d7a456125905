//! The operating curve's picture: median and p95 stop -> alert delay against false alarms per
//! diver-hour, one curve per rule and path, with the goal box.

use super::{GOAL_FA_PER_HOUR, GOAL_MEDIAN_S, GOAL_P95_S, Knob, PLOT_SIZE, Point, SweepReport};
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::Path;

/// The two panels (median, p95 against false alarms per diver-hour, log scale).
pub(super) fn draw(path: &Path, r: &SweepReport) -> std::result::Result<(), Box<dyn std::error::Error>> {
    let root = BitMapBackend::new(path, PLOT_SIZE).into_drawing_area();
    root.fill(&WHITE)?;
    let hours = r.paths.iter().map(|p| format!("{} {:.2} h", p.path, p.swimming_diver_hours)).collect::<Vec<_>>().join(", ");
    let root = root.titled(
        &format!(
            "Operating curve, SYNTHETIC dives: {} simulated dives (seeds {}-{}), {} divers, {:.0} s; swimming: {hours}",
            r.dives, r.seeds.0, r.seeds.1, r.divers_per_dive, r.dive_s
        ),
        ("sans-serif", 22),
    )?;
    // The title took its rows off the top: the strip is cut from what is left.
    let (body, foot) = root.split_vertically(root.dim_in_pixel().1 as i32 - FOOT_PX);
    draw_legend(&foot, r)?;
    let panels = body.split_evenly((2, 2));
    let xs: Vec<f64> = r.curves.iter().flat_map(|c| c.points.iter().map(|p| p.false_alarms_per_diver_hour)).filter(|x| x.is_finite()).collect();
    let min_pos = xs.iter().copied().filter(|&x| x > 0.0).fold(f64::INFINITY, f64::min);
    let x_lo = 10f64.powf((min_pos.min(GOAL_FA_PER_HOUR * 0.2) * 0.5).log10().floor());
    let x_hi = 10f64.powf((xs.iter().copied().fold(1.0, f64::max) * 2.0).log10().ceil());
    type Pick = fn(&Point) -> Option<f64>;
    type Missed = fn(&Point) -> usize;
    // Top: every stop; bottom: the stops in view all 30 s after (what a camera can judge).
    let figures: [(&str, f64, Pick, Missed); 4] = [
        ("median stop -> alert delay (s), every stop", GOAL_MEDIAN_S, |p| p.alert_delay_median_s, |p| p.missed),
        ("p95 stop -> alert delay (s), every stop", GOAL_P95_S, |p| p.alert_delay_p95_s, |p| p.missed),
        ("median stop -> alert delay (s), stops in view", GOAL_MEDIAN_S, |p| p.stops_in_view.median_s, |p| p.stops_in_view.missed),
        ("p95 stop -> alert delay (s), stops in view", GOAL_P95_S, |p| p.stops_in_view.p95_s, |p| p.stops_in_view.missed),
    ];
    for (i, (name, goal, pick, missed)) in figures.into_iter().enumerate() {
        let y_max = r.curves.iter().flat_map(|c| c.points.iter().filter_map(pick)).fold(goal * 1.5, f64::max) * 1.08;
        let mut chart = ChartBuilder::on(&panels[i])
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .caption(name, ("sans-serif", 20))
            .build_cartesian_2d((x_lo..x_hi).log_scale(), 0.0..y_max)?;
        chart
            .configure_mesh()
            .x_desc("false alarms per diver-hour of swimming (log)")
            .y_desc(name)
            .x_label_formatter(&|x| {
                if *x >= 1.0 { format!("{x:.0}") } else { format!("{x:e}") }
            })
            .draw()?;
        chart.draw_series([Rectangle::new([(x_lo, 0.0), (GOAL_FA_PER_HOUR, goal)], RGBColor(0, 170, 0).mix(0.18).filled())])?;
        chart.draw_series([Text::new("goal", (x_lo * 1.3, goal * 0.5), ("sans-serif", 16).into_font().color(&RGBColor(0, 110, 0)))])?;
        for c in &r.curves {
            let Some(knob) = c.kind else { continue };
            let color = knob.color();
            let camera = c.path == "camera";
            let pts: Vec<(f64, f64, &Point)> = c.points.iter().filter_map(|p| pick(p).map(|y| (p.false_alarms_per_diver_hour.max(x_lo), y, p))).collect();
            let line: Vec<(f64, f64)> = pts.iter().map(|&(x, y, _)| (x, y)).collect();
            if camera {
                chart.draw_series(DashedLineSeries::new(line, 8, 5, color.stroke_width(2)))?;
            } else {
                chart.draw_series(LineSeries::new(line, color.stroke_width(2)))?;
            }
            for &(x, y, p) in &pts {
                let style = if missed(p) == 0 { color.filled() } else { color.stroke_width(2) };
                if camera {
                    chart.draw_series([TriangleMarker::new((x, y), 6, style)])?;
                } else {
                    chart.draw_series([Circle::new((x, y), 5, style)])?;
                }
                if p.paper_default && c.kind == Some(Knob::Delta) {
                    chart.draw_series([Circle::new((x, y), 11, BLACK.stroke_width(2))])?;
                    // Above and to the left of the ring: the strict end of the x axis has no room.
                    let style = TextStyle::from(("sans-serif", 14).into_font()).pos(Pos::new(HPos::Right, VPos::Bottom));
                    chart.draw_series([Text::new(format!("paper, G = 15, delta = 7 ({})", c.path), (x / 1.2, y + y_max * 0.025), style)])?;
                }
            }
            // The ends of each curve say what its threshold is.
            let ends = [pts.first(), pts.last()];
            for &(x, y, p) in ends.into_iter().flatten() {
                chart.draw_series([Text::new(p.label.clone(), (x * 1.1, y - y_max * 0.03), ("sans-serif", 13).into_font().color(&color))])?;
            }
        }
    }
    root.present()?;
    Ok(())
}

/// Height of the strip under the panels: the legend and how to read the plot, pixels.
const FOOT_PX: i32 = 124;

/// The legend (one entry per curve, observation path left, camera path right) and the key to
/// the markers, drawn under the panels so that no curve is hidden behind it.
fn draw_legend(foot: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>, r: &SweepReport) -> std::result::Result<(), Box<dyn std::error::Error>> {
    let font = ("sans-serif", 15);
    for (col, path) in ["observation", "camera"].into_iter().enumerate() {
        let x0 = 40 + col as i32 * 560;
        let mut row = 0;
        for c in r.curves.iter().filter(|c| c.path == path) {
            let Some(knob) = c.kind else { continue };
            let (color, y) = (knob.color(), 10 + row * 22);
            let line = vec![(x0, y), (x0 + 40, y)];
            if path == "camera" {
                foot.draw(&DashedPathElement::new(line, 8, 5, color.stroke_width(2)))?;
                foot.draw(&TriangleMarker::new((x0 + 20, y), 6, color.filled()))?;
            } else {
                foot.draw(&PathElement::new(line, color.stroke_width(2)))?;
                foot.draw(&Circle::new((x0 + 20, y), 5, color.filled()))?;
            }
            foot.draw(&Text::new(format!("{}, {path} path", knob.legend()), (x0 + 50, y - 8), font))?;
            row += 1;
        }
    }
    let key = [
        "Observation path: the simulator's 3D observations; camera path: 2D detections -> lifter. Filled marker: no stop (of the panel's) missed; hollow: one missed. Black ring: the paper's rule.",
        "Shaded: the goal (< 0.1 false alarms per diver-hour and the delay goal). A setting with 0 false alarms is drawn at the left edge.",
    ];
    for (i, line) in key.iter().enumerate() {
        foot.draw(&Text::new(*line, (40, 74 + i as i32 * 22), ("sans-serif", 14)))?;
    }
    Ok(())
}
