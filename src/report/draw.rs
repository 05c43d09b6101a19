//! Draws a [`Figure`] with plotters onto any backend (PNG bitmap and SVG share this code).

use std::ops::Range;
use std::path::Path;

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::element::DashedPathElement;
use plotters::prelude::*;

use crate::report::figures::{Figure, Line, Stroke};
use crate::report::font::FAMILY;
use crate::report::series::{extent, padded};

const GRID_BOLD: RGBColor = RGBColor(222, 222, 222);
const GRID_LIGHT: RGBColor = RGBColor(242, 242, 242);
const X_TICKS: usize = 10;
const Y_TICKS: usize = 6;

/// Renders `figure` to `path` as PNG.
pub(crate) fn png(
    figure: &Figure,
    path: &Path,
    size: (u32, u32),
    x: &Range<f64>,
) -> Result<(), String> {
    let root = BitMapBackend::new(path, size).into_drawing_area();
    draw(&root, figure, x, true).map_err(|e| e.to_string())?;
    root.present().map_err(|e| e.to_string())
}

/// Renders `figure` to `path` as SVG.
pub(crate) fn svg(
    figure: &Figure,
    path: &Path,
    size: (u32, u32),
    x: &Range<f64>,
) -> Result<(), String> {
    let root = SVGBackend::new(path, size).into_drawing_area();
    draw(&root, figure, x, false).map_err(|e| e.to_string())?;
    root.present().map_err(|e| e.to_string())
}

/// Tick labels with as many decimals as a tick step of about `span / ticks` needs.
fn tick_format(range: &Range<f64>, ticks: usize) -> impl Fn(&f64) -> String + use<> {
    let span = (range.end - range.start).abs();
    let step = span / ticks.max(1) as f64;
    let decimals = if step > 0.0 && step.is_finite() {
        (-step.log10().floor()).clamp(0.0, 8.0) as usize
    } else {
        2
    };
    let large = range.start.abs().max(range.end.abs()) >= 1e5 || (span > 0.0 && span < 1e-6);
    move |v: &f64| {
        let s = if large {
            format!("{v:.2e}")
        } else {
            format!("{v:.decimals$}")
        };
        // A tick at a tiny negative value would read "-0.00".
        match s.strip_prefix('-') {
            Some(rest) if rest.chars().all(|c| c == '0' || c == '.') => rest.to_owned(),
            _ => s,
        }
    }
}

/// The legend corner that hides the fewest points, preferring the upper right.
///
/// `box_frac` is the legend's size as a fraction of the plotting area.
fn legend_corner(
    lines: &[Line],
    x: &Range<f64>,
    y: &Range<f64>,
    box_frac: (f64, f64),
) -> SeriesLabelPosition {
    let (fw, fh) = box_frac;
    let corners = [
        (SeriesLabelPosition::UpperRight, true, true),
        (SeriesLabelPosition::UpperLeft, false, true),
        (SeriesLabelPosition::LowerRight, true, false),
        (SeriesLabelPosition::LowerLeft, false, false),
    ];
    let (sx, sy) = (x.end - x.start, y.end - y.start);
    let hidden = |right: bool, upper: bool| {
        lines
            .iter()
            .flat_map(|l| l.points.iter())
            .filter(|(px, py)| {
                let u = (px - x.start) / sx;
                let v = (py - y.start) / sy;
                let in_u = if right { u >= 1.0 - fw } else { u <= fw };
                let in_v = if upper { v >= 1.0 - fh } else { v <= fh };
                in_u && in_v
            })
            .count()
    };
    let mut best = (SeriesLabelPosition::UpperRight, usize::MAX);
    for (pos, right, upper) in corners {
        let n = hidden(right, upper);
        if n < best.1 {
            best = (pos, n);
        }
    }
    best.0
}

/// Draws the figure; `raster` selects the bitmap way of stroking lines ([`raster_pieces`]).
fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    figure: &Figure,
    x: &Range<f64>,
    raster: bool,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let body = root.titled(&figure.title, (FAMILY, 26))?;
    let n = figure.panels.len().max(1);
    let areas = body.split_evenly((n, 1));
    let x_fmt = tick_format(x, X_TICKS);
    let x_plot = figure.x_range(x);
    let mut shown_legends: Vec<Vec<&str>> = Vec::new();
    for (i, (area, panel)) in areas.iter().zip(&figure.panels).enumerate() {
        let last = i + 1 == n;
        let y = padded(
            extent(
                panel
                    .lines
                    .iter()
                    .flat_map(|l| l.points.iter().map(|p| p.1)),
            ),
            0.06,
        );
        let y_fmt = tick_format(&y, Y_TICKS);
        let mut chart = ChartBuilder::on(area)
            .margin_left(10)
            .margin_right(25)
            .margin_top(6)
            .margin_bottom(if last { 6 } else { 2 })
            .x_label_area_size(if last { 48 } else { 24 })
            .y_label_area_size(88)
            .build_cartesian_2d(x_plot.clone(), y.clone())?;
        let mut mesh = chart.configure_mesh();
        mesh.bold_line_style(GRID_BOLD)
            .light_line_style(GRID_LIGHT)
            .max_light_lines(4)
            .x_labels(X_TICKS)
            .y_labels(Y_TICKS)
            .x_label_formatter(&x_fmt)
            .y_label_formatter(&y_fmt)
            .label_style((FAMILY, 15))
            .axis_desc_style((FAMILY, 17))
            .y_desc(panel.y_label.as_str());
        if last {
            mesh.x_desc("time (s)");
        }
        mesh.draw()?;

        for line in &panel.lines {
            if line.points.is_empty() {
                continue;
            }
            draw_line(&mut chart, line, raster)?;
        }

        let labels: Vec<&str> = panel
            .lines
            .iter()
            .filter(|l| !l.points.is_empty())
            .filter_map(|l| l.label.as_deref())
            .collect();
        // Panels that share their series show the legend once.
        if !labels.is_empty() && !shown_legends.contains(&labels) {
            let (w, h) = chart.plotting_area().dim_in_pixel();
            let chars = labels.iter().map(|l| l.chars().count()).max().unwrap_or(0);
            let box_px = (44.0 + 8.0 * chars as f64, 12.0 + 19.0 * labels.len() as f64);
            let frac = (
                box_px.0 / f64::from(w.max(1)),
                box_px.1 / f64::from(h.max(1)),
            );
            let corner = legend_corner(&panel.lines, &x_plot, &y, frac);
            chart
                .configure_series_labels()
                .position(corner)
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK.mix(0.35))
                .label_font((FAMILY, 14))
                .margin(8)
                .draw()?;
            shown_legends.push(labels);
        }
    }
    Ok(())
}

type Chart<'a, 'b, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Dash length and gap, px.
const DASH: (f64, f64) = (7.0, 5.0);

fn draw_line<DB: DrawingBackend>(
    chart: &mut Chart<'_, '_, DB>,
    line: &Line,
    raster: bool,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let style = ShapeStyle {
        color: line.colour.to_rgba(),
        filled: false,
        stroke_width: line.width,
    };
    let dashed = line.stroke == Stroke::Dashed;
    let anno = if raster && line.width > 1 {
        let pieces = raster_pieces(
            &line.points,
            |p| chart.backend_coord(p),
            dashed.then_some(DASH),
        );
        chart.draw_series(
            pieces
                .into_iter()
                .map(|[a, b]| PathElement::new(vec![a, b], style)),
        )?
    } else if dashed {
        let (on, off) = (DASH.0 as i32, DASH.1 as i32);
        chart.draw_series(DashedLineSeries::new(
            line.points.iter().copied(),
            on,
            off,
            style,
        ))?
    } else {
        chart.draw_series(LineSeries::new(line.points.iter().copied(), style))?
    };
    if let Some(label) = &line.label {
        let anno = anno.label(label.as_str());
        if dashed {
            anno.legend(move |(x, y)| {
                DashedPathElement::new(vec![(x, y), (x + 24, y)], 7, 5, style)
            });
        } else {
            anno.legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
        }
    }
    Ok(())
}

/// Splits a polyline into two-point pieces for the bitmap backend, dashed when `dash` is
/// `(on, off)` in pixels.
///
/// plotters strokes a thick polyline as one polygon with mitred joins, which spike far out
/// of the plot at the sharp turns of noisy or decimated data; separate pieces have no
/// joins. Pieces that map to a single pixel are dropped (they draw nothing).
fn raster_pieces(
    points: &[(f64, f64)],
    px: impl Fn(&(f64, f64)) -> (i32, i32),
    dash: Option<(f64, f64)>,
) -> Vec<[(f64, f64); 2]> {
    let mut out = Vec::with_capacity(points.len());
    // Distance along the dash pattern, px.
    let mut phase = 0.0;
    let mut last: Option<((f64, f64), (i32, i32))> = None;
    for &p in points {
        let q = px(&p);
        let Some((a, qa)) = last else {
            last = Some((p, q));
            continue;
        };
        if q == qa {
            continue;
        }
        last = Some((p, q));
        let Some((on, off)) = dash else {
            out.push([a, p]);
            continue;
        };
        let len = f64::from(q.0 - qa.0).hypot(f64::from(q.1 - qa.1));
        let period = on + off;
        let lerp = |s: f64| (a.0 + (p.0 - a.0) * s, a.1 + (p.1 - a.1) * s);
        let mut done = 0.0;
        while done < len {
            let in_on = phase < on;
            let to_switch = if in_on { on - phase } else { period - phase };
            let step = to_switch.min(len - done);
            if in_on {
                out.push([lerp(done / len), lerp((done + step) / len)]);
            }
            done += step;
            phase = (phase + step) % period;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::figures::Stroke;

    fn line(points: Vec<(f64, f64)>) -> Line {
        Line {
            label: None,
            colour: BLACK,
            stroke: Stroke::Solid,
            width: 1,
            points,
        }
    }

    #[test]
    fn raster_pieces_drop_repeats_and_cut_dashes() {
        // One data unit is one pixel.
        let px = |p: &(f64, f64)| (p.0.round() as i32, p.1.round() as i32);
        let pts = [(0.0, 0.0), (0.2, 0.0), (10.0, 0.0), (10.0, 30.0)];
        let solid = raster_pieces(&pts, px, None);
        assert_eq!(
            solid,
            vec![[(0.0, 0.0), (10.0, 0.0)], [(10.0, 0.0), (10.0, 30.0)]]
        );
        let dashed = raster_pieces(&pts, px, Some((7.0, 5.0)));
        // Along the 40 px path: on 0-7, off 7-12, on 12-19, off, on 24-31, off, on 36-40.
        let lengths: Vec<f64> = dashed
            .iter()
            .map(|[a, b]| (b.0 - a.0).hypot(b.1 - a.1))
            .collect();
        let total: f64 = lengths.iter().sum();
        assert!((total - 25.0).abs() < 1e-9, "{lengths:?}");
        assert_eq!(dashed[0], [(0.0, 0.0), (7.0, 0.0)]);
        assert_eq!(dashed[1], [(10.0, 2.0), (10.0, 9.0)]);
        assert!(raster_pieces(&[(1.0, 1.0)], px, None).is_empty());
    }

    #[test]
    fn legend_goes_where_the_data_is_not() {
        let (x, y) = (0.0..10.0, 0.0..10.0);
        // Data crowding the top right, and a curve along the left edge.
        let busy = line((0..100).map(|i| (9.0 + i as f64 * 0.01, 9.5)).collect());
        let left = line((0..100).map(|i| (0.5, i as f64 * 0.1)).collect());
        let pos = legend_corner(&[busy.clone(), left], &x, &y, (0.3, 0.3));
        assert!(matches!(pos, SeriesLabelPosition::LowerRight), "{pos:?}");
        let pos = legend_corner(&[line(vec![])], &x, &y, (0.3, 0.3));
        assert!(matches!(pos, SeriesLabelPosition::UpperRight), "{pos:?}");
        let pos = legend_corner(&[busy], &x, &y, (0.3, 0.3));
        assert!(matches!(pos, SeriesLabelPosition::UpperLeft), "{pos:?}");
    }

    #[test]
    fn tick_labels_have_enough_decimals() {
        assert_eq!(tick_format(&(0.0..20.0), 10)(&4.0), "4");
        assert_eq!(tick_format(&(-1.5..1.2), 6)(&0.5), "0.5");
        assert_eq!(tick_format(&(0.0..0.02), 6)(&0.005), "0.005");
        assert_eq!(tick_format(&(0.0..2000.0), 6)(&500.0), "500");
        assert_eq!(tick_format(&(0.0..1e7), 6)(&5e6), "5.00e6");
        assert_eq!(tick_format(&(-0.5..0.01), 6)(&-1e-17), "0.00");
    }
}
