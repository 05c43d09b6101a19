//! Draws `docs/images/robustness.png`, the bar chart of the robustness matrix: the true RMS
//! position error of kf-adp, afxdo-adp and pid in the cells of `docs/robustness.md`, point
//! mass above, rigid body below, on a log scale.
//!
//! It reads the matrix from `docs/robustness.md` itself (the first figure of each entry), so
//! the chart shows what the page says. Run it after the page's table changes:
//!
//! ```sh
//! cargo run --release --example robustness_chart
//! ```
//!
//! The figure uses the report's embedded font (DejaVu Sans) and plotters, as `fxtrack report`
//! does, so it needs no system fonts.

use std::collections::BTreeMap;
use std::error::Error;
use std::path::Path;

use plotters::prelude::*;
use plotters::style::FontStyle;
use plotters::style::text_anchor::{HPos, Pos, VPos};

/// The cells drawn, in order (each one flown on both models).
const CELLS: [&str; 8] = [
    "clean",
    "white-mid",
    "gm-mid",
    "delay30",
    "link",
    "mass-w",
    "gust-w",
    "wind-w",
];

/// The schemes drawn: name, column of the matrix (0 = kf-adp ... 8 = pid), colour.
const SCHEMES: [(&str, usize, RGBColor); 3] = [
    ("kf-adp (flight default)", 0, RGBColor(31, 119, 180)),
    ("afxdo-adp (the paper)", 1, RGBColor(255, 127, 14)),
    ("pid (PX4 cascade)", 8, RGBColor(140, 140, 140)),
];

const Y_MIN: f64 = 0.009;
const Y_MAX: f64 = 20.0;

/// `(cell, model) -> RMS of each of the nine schemes`, from the page's markdown table.
fn matrix(page: &str) -> BTreeMap<(String, String), Vec<f64>> {
    let mut out = BTreeMap::new();
    for line in page.lines().filter(|l| l.starts_with("| ")) {
        let cols: Vec<&str> = line
            .trim()
            .trim_matches('|')
            .split('|')
            .map(str::trim)
            .collect();
        if cols.len() != 12 {
            continue;
        }
        let rms: Option<Vec<f64>> = cols[3..]
            .iter()
            .map(|entry| entry.split_whitespace().next()?.parse().ok())
            .collect();
        if let Some(rms) = rms {
            out.insert((cols[0].to_owned(), cols[1].to_owned()), rms);
        }
    }
    out
}

fn main() -> Result<(), Box<dyn Error>> {
    let root_dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let page = std::fs::read_to_string(root_dir.join("docs/robustness.md"))?;
    let m = matrix(&page);
    plotters::style::register_font(
        "sans-serif",
        FontStyle::Normal,
        include_bytes!("../src/report/fonts/DejaVuSans.ttf"),
    )
    .map_err(|_| "the embedded font was rejected")?;

    let out = root_dir.join("docs/images/robustness.png");
    let root = BitMapBackend::new(&out, (1000, 640)).into_drawing_area();
    root.fill(&WHITE)?;
    let panels = root.split_evenly((2, 1));
    for (area, (model, title)) in panels.iter().zip([
        ("pointmass", "SITL point mass"),
        ("rigidbody", "SITL rigid body"),
    ]) {
        let mut chart = ChartBuilder::on(area)
            .caption(
                format!("{title}: true RMS position error over 6-20 s (m, log scale)"),
                ("sans-serif", 17),
            )
            .margin(8)
            .x_label_area_size(26)
            .y_label_area_size(52)
            .build_cartesian_2d(0f64..CELLS.len() as f64, (Y_MIN..Y_MAX).log_scale())?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(0)
            .y_labels(6)
            .y_label_formatter(&|v| {
                format!("{v:.2}")
                    .trim_end_matches('0')
                    .trim_end_matches('.')
                    .to_owned()
            })
            .label_style(("sans-serif", 13))
            .draw()?;
        let width = 0.8 / SCHEMES.len() as f64;
        for (k, (name, column, colour)) in SCHEMES.iter().enumerate() {
            let bars = CELLS.iter().enumerate().filter_map(|(i, cell)| {
                let v = *m
                    .get(&((*cell).to_owned(), model.to_owned()))?
                    .get(*column)?;
                let x0 = i as f64 + 0.1 + k as f64 * width;
                Some(Rectangle::new(
                    [(x0, Y_MIN), (x0 + width * 0.92, v.clamp(Y_MIN, Y_MAX))],
                    colour.filled(),
                ))
            });
            chart.draw_series(bars)?.label(*name).legend(move |(x, y)| {
                Rectangle::new([(x, y - 5), (x + 12, y + 5)], colour.filled())
            });
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.3))
            .label_font(("sans-serif", 13))
            .draw()?;
        let style =
            TextStyle::from(("sans-serif", 14).into_font()).pos(Pos::new(HPos::Center, VPos::Top));
        for (i, cell) in CELLS.iter().enumerate() {
            let (px, py) = chart.backend_coord(&(i as f64 + 0.5, Y_MIN));
            root.draw(&Text::new(*cell, (px, py + 6), style.clone()))?;
        }
    }
    root.present()?;
    println!("{}", out.display());
    Ok(())
}
