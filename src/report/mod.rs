//! Reports of one or more logs: PNG and SVG figures like the paper's (Sec. 5, Figures
//! 2-16), a markdown summary and a self-contained HTML page with the run metrics.
//!
//! - [`render_report`] is the entry point (`fxtrack report`, `sim --compare`, `demo`).
//! - The figures are described backend-independently (`figures`), then drawn with
//!   plotters onto a bitmap and an SVG backend (`draw`). Text uses an embedded DejaVu Sans
//!   through plotters' `ab_glyph` renderer, so no system font or fontconfig is needed.
//! - Long logs are decimated for plotting (min and max per bucket, so spikes stay
//!   visible); metrics always use every record, through [`crate::sim::metrics::compute`],
//!   the one definition of the metrics.
//! - [`progress`] is a small progress line for long runs.

mod draw;
mod figures;
mod font;
pub mod progress;
mod series;
mod summary;

use std::fs;
use std::ops::Range;
use std::path::{Path, PathBuf};

pub use figures::LabelledLog;
pub use progress::Progress;
pub use summary::PhaseTime;

use crate::flightlog::LogRecord;
use crate::sim::metrics::{self, MetricOptions, Metrics};
use figures::{Ctx, FIGURES};
use series::extent;

/// How a report is rendered.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportOptions {
    /// How the metrics are computed (`Q`, `R`, bands, windows).
    pub metrics: MetricOptions,
    /// Figure size in pixels (PNG) and user units (SVG), `(width, height)`.
    pub size: (u32, u32),
    /// Largest number of points drawn per series; longer series are decimated.
    pub max_points: usize,
    /// Title of the summary pages.
    pub title: String,
}

impl Default for ReportOptions {
    fn default() -> Self {
        Self {
            metrics: MetricOptions::default(),
            size: (1000, 700),
            max_points: 4000,
            title: "fxtrack report".to_owned(),
        }
    }
}

/// Metrics and phases of one log.
#[derive(Debug, Clone, PartialEq)]
pub struct LogSummary {
    /// The log's label.
    pub label: String,
    /// Its metrics, from every record.
    pub metrics: Metrics,
    /// Phases in order of first appearance and the time in each.
    pub phases: Vec<PhaseTime>,
    /// Whether any record has the true disturbance (else the disturbance settle times
    /// are unknown rather than "never").
    pub delta_known: bool,
}

/// A rendered figure.
#[derive(Debug, Clone, PartialEq)]
pub struct FigureFiles {
    /// File stem, e.g. `position_error`.
    pub name: &'static str,
    /// One-sentence caption.
    pub caption: String,
    /// The PNG file.
    pub png: PathBuf,
    /// The SVG file.
    pub svg: PathBuf,
}

/// A figure that was not drawn because its data is absent.
#[derive(Debug, Clone, PartialEq)]
pub struct SkippedFigure {
    /// File stem the figure would have had.
    pub name: &'static str,
    /// Why it was skipped.
    pub reason: String,
}

/// What [`render_report`] produced.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportSummary {
    /// Per log, in the order given.
    pub logs: Vec<LogSummary>,
    /// The figures drawn, in report order.
    pub figures: Vec<FigureFiles>,
    /// The figures skipped and why.
    pub skipped: Vec<SkippedFigure>,
    /// Every file written: figures, `summary.md`, `index.html`.
    pub files: Vec<PathBuf>,
}

/// A report error.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// No log was given.
    #[error("no logs to report on")]
    NoLogs,
    /// The embedded font was rejected by the text renderer.
    #[error("the embedded font could not be registered with the plotting library")]
    Font,
    /// The output directory (or one of its parents) exists as a file.
    #[error("{} exists and is not a directory", path.display())]
    NotADirectory {
        /// The file in the way.
        path: PathBuf,
    },
    /// A file or directory could not be written or read.
    #[error("{}", path.display())]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Drawing a figure failed.
    #[error("{}: drawing figure `{figure}` failed: {message}", path.display())]
    Plot {
        /// The figure.
        figure: &'static str,
        /// The file being written.
        path: PathBuf,
        /// What the plotting library reported.
        message: String,
    },
}

/// Renders figures (PNG and SVG), `summary.md` and `index.html` for `logs` into `out_dir`
/// (created if missing).
///
/// Each log is `(label, sidecar, records)`; with several logs every figure overlays them
/// with one colour and legend entry per label. Figures whose data is absent (no true
/// disturbance, no adaptive observer, no critic) are skipped and listed in the summary.
/// Non-finite values are left out of the plots, not of the metrics.
pub fn render_report(
    logs: &[LabelledLog],
    out_dir: &Path,
    opts: &ReportOptions,
) -> Result<ReportSummary, ReportError> {
    if logs.is_empty() {
        return Err(ReportError::NoLogs);
    }
    if !font::register() {
        return Err(ReportError::Font);
    }
    fs::create_dir_all(out_dir).map_err(|source| match crate::file_in_the_way(out_dir) {
        Some(path) => ReportError::NotADirectory { path },
        None => ReportError::Io {
            path: out_dir.to_path_buf(),
            source,
        },
    })?;

    let mut summary = ReportSummary {
        logs: logs
            .iter()
            .map(|(label, _, records)| LogSummary {
                label: label.clone(),
                metrics: metrics::compute(records, opts.metrics),
                phases: summary::phase_times(records),
                delta_known: records.iter().any(|r| r.delta_true.is_some()),
            })
            .collect(),
        figures: Vec::new(),
        skipped: Vec::new(),
        files: Vec::new(),
    };

    let ctx = Ctx {
        logs,
        max_points: opts.max_points,
    };
    let x = time_range(logs.iter().map(|(_, _, r)| r.as_slice()));
    let mut pngs = Vec::new();
    for (name, build) in FIGURES {
        let figure = match build(&ctx) {
            Ok(f) => f,
            Err(reason) => {
                summary.skipped.push(SkippedFigure { name, reason });
                continue;
            }
        };
        let png = out_dir.join(format!("{}.png", figure.name));
        let svg = out_dir.join(format!("{}.svg", figure.name));
        let plot_err = |path: &Path| {
            let path = path.to_path_buf();
            move |message| ReportError::Plot {
                figure: name,
                path,
                message,
            }
        };
        draw::png(&figure, &png, opts.size, &x).map_err(plot_err(&png))?;
        draw::svg(&figure, &svg, opts.size, &x).map_err(plot_err(&svg))?;
        pngs.push(fs::read(&png).map_err(|source| ReportError::Io {
            path: png.clone(),
            source,
        })?);
        summary.files.push(png.clone());
        summary.files.push(svg.clone());
        summary.figures.push(FigureFiles {
            name,
            caption: figure.caption,
            png,
            svg,
        });
    }

    let sidecars: Vec<_> = logs
        .iter()
        .map(|(label, side, _)| (label.clone(), side.as_ref()))
        .collect();
    let md_path = out_dir.join("summary.md");
    let html_path = out_dir.join("index.html");
    // The file lists inside the pages name the pages themselves.
    summary.files.push(md_path.clone());
    summary.files.push(html_path.clone());
    let md = summary::markdown(&summary, &sidecars, opts);
    let html = summary::html(&summary, &sidecars, opts, &pngs);
    for (path, text) in [(&md_path, md), (&html_path, html)] {
        fs::write(path, text).map_err(|source| ReportError::Io {
            path: path.clone(),
            source,
        })?;
    }
    Ok(summary)
}

/// The time axis shared by every panel: the span of all logs' finite times.
fn time_range<'a>(logs: impl Iterator<Item = &'a [LogRecord]>) -> Range<f64> {
    match extent(logs.flat_map(|r| r.iter().map(|r| r.t))) {
        Some((lo, hi)) if hi > lo => lo..hi,
        Some((t, _)) => (t - 0.5)..(t + 0.5),
        None => 0.0..1.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flightlog::testutil::{TempDir, synthetic_log};
    use crate::flightlog::{Frame, LogWriter, Sidecar, Source, read_log};

    /// Checks the PNG signature and the IHDR size; returns `(width, height)`.
    fn png_size(bytes: &[u8]) -> (u32, u32) {
        assert!(
            bytes.len() > 5_000,
            "suspiciously small PNG: {} bytes",
            bytes.len()
        );
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
        assert_eq!(&bytes[12..16], b"IHDR", "first chunk is IHDR");
        let be = |b: &[u8]| u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
        assert_eq!(
            &bytes[bytes.len() - 8..bytes.len() - 4],
            b"IEND",
            "ends with IEND"
        );
        (be(&bytes[16..20]), be(&bytes[20..24]))
    }

    fn check_svg(path: &Path, must_contain: &[&str]) {
        let text = fs::read_to_string(path).expect("svg is utf-8");
        assert!(
            text.starts_with("<svg") || text.starts_with("<?xml"),
            "{}",
            path.display()
        );
        assert!(text.contains("</svg>"), "{}", path.display());
        for s in must_contain {
            assert!(text.contains(s), "{} lacks {s:?}", path.display());
        }
    }

    /// Writes `records` (and a sidecar) to `dir/<name>.csv` and reads them back.
    fn through_csv(dir: &Path, name: &str, scheme: &str, records: &[LogRecord]) -> LabelledLog {
        let path = dir.join(format!("{name}.csv"));
        let mut w = LogWriter::create(&path).expect("create");
        for r in records {
            w.write(r).expect("row");
        }
        w.finish().expect("finish");
        let mut side = Sidecar::new(Source::Sim, Frame::Zup, scheme, serde_json::json!({}));
        side.notes.push(format!("synthetic {scheme} run"));
        side.write_next_to(&path).expect("sidecar");
        let (side, back) = read_log(&path).expect("read back");
        (name.to_owned(), side, back)
    }

    #[test]
    fn report_renders_every_figure_and_the_metrics_of_the_read_back_logs() {
        let dir = TempDir::new("report-full");
        let a = synthetic_log(2000, 0.01, 1.0, 1);
        let b = synthetic_log(2000, 0.01, 3.0, 2);
        let logs = vec![
            through_csv(dir.path(), "afxdo-adp", "afxdo-adp", &a),
            through_csv(dir.path(), "fido-adp", "fido-adp", &b),
        ];
        let out = dir.path().join("report");
        let opts = ReportOptions::default();
        let summary = render_report(&logs, &out, &opts).expect("renders");

        let names: Vec<&str> = summary.figures.iter().map(|f| f.name).collect();
        assert_eq!(names, FIGURES.map(|(n, _)| n));
        assert!(summary.skipped.is_empty(), "{:?}", summary.skipped);
        for f in &summary.figures {
            let bytes = fs::read(&f.png).expect("png written");
            assert_eq!(png_size(&bytes), (1000, 700), "{}", f.name);
            check_svg(&f.svg, &["time (s)", "afxdo-adp", "fido-adp"]);
        }
        check_svg(&out.join("position_error.svg"), &["e_p,x (m)", "e_p,z (m)"]);
        check_svg(
            &out.join("disturbance.svg"),
            &["Δ_y (m/s²)", "true Δ (afxdo-adp)"],
        );

        // The summary's metrics are those of the original records.
        for (log, original) in summary.logs.iter().zip([&a, &b]) {
            assert_eq!(log.metrics, metrics::compute(original, opts.metrics));
            assert!(log.delta_known);
        }
        let md = fs::read_to_string(out.join("summary.md")).expect("summary.md");
        let j = summary::num(summary.logs[0].metrics.j);
        assert!(md.contains(&format!("| J | {j} |")), "{md}");
        assert!(md.contains("![") && md.contains("(cost.png)"));
        assert!(md.contains("synthetic pid run") || md.contains("synthetic fido-adp run"));
        let html = fs::read_to_string(out.join("index.html")).expect("index.html");
        assert_eq!(
            html.matches("src=\"data:image/png;base64,").count(),
            FIGURES.len()
        );
        assert!(html.contains("<th>fido-adp</th>"));
        assert!(html.ends_with("</html>\n"));
        assert_eq!(summary.files.len(), 2 * FIGURES.len() + 2);
        assert!(summary.files.iter().all(|f| f.is_file()));
    }

    #[test]
    fn single_log_without_truth_gains_or_critic_skips_those_figures() {
        let dir = TempDir::new("report-skip");
        let mut recs = synthetic_log(500, 0.02, 2.0, 3);
        for r in &mut recs {
            r.delta_true = None;
            r.output.lambda1.fill(0.0);
            r.output.lambda2.fill(0.0);
            r.output.w.len = 0;
            r.output.w.values.fill(0.0);
        }
        let mut side = Sidecar::new(Source::Fly, Frame::Ned, "pid", serde_json::json!({}));
        side.link_senders = vec![
            crate::flightlog::SenderRow {
                system_id: 1,
                component_id: 1,
                frames: 900,
                sequence_gaps: 2,
                vehicle: true,
            },
            crate::flightlog::SenderRow {
                system_id: 255,
                component_id: 190,
                frames: 40,
                sequence_gaps: 426,
                vehicle: false,
            },
        ];
        let logs = vec![("pid".to_owned(), Some(side), recs)];
        let summary = render_report(&logs, dir.path(), &ReportOptions::default()).expect("renders");
        let md = fs::read_to_string(dir.path().join("summary.md")).expect("summary.md");
        assert!(md.contains("## Link senders"), "{md}");
        assert!(md.contains("| pid | 1 | 1 | 900 | 2 | yes |"), "{md}");
        assert!(md.contains("| pid | 255 | 190 | 40 | 426 |  |"), "{md}");
        let skipped: Vec<&str> = summary.skipped.iter().map(|s| s.name).collect();
        assert_eq!(skipped, ["estimation_error", "observer_gains", "weights"]);
        assert_eq!(summary.figures.len(), FIGURES.len() - 3);
        assert!(!summary.logs[0].delta_known);
        let md = fs::read_to_string(dir.path().join("summary.md")).expect("summary.md");
        assert!(md.contains("## Skipped figures"));
        assert!(md.contains("`weights`: no log has critic weights"));
        assert!(
            md.contains("n/a / n/a / n/a"),
            "disturbance settle unknown, not never"
        );
        assert!(md.contains("## Phases of pid") && md.contains("| tracking |"));
        assert!(!dir.path().join("weights.png").exists());
    }

    #[test]
    fn non_finite_values_do_not_stop_the_plots() {
        let dir = TempDir::new("report-nan");
        let mut recs = synthetic_log(300, 0.01, 2.0, 4);
        for (k, r) in recs.iter_mut().enumerate() {
            if k % 7 == 0 {
                r.output.e[0] = f64::NAN;
                r.output.u.y = f64::INFINITY;
                r.output.cost = f64::NEG_INFINITY;
                r.output.w.values[3] = 1e300;
            }
        }
        recs[5].t = f64::NAN;
        // Extreme but finite scales: tiny variations and huge values.
        for (k, r) in recs.iter_mut().enumerate() {
            r.output.delta_hat.x = 1e-200 * (1.0 + k as f64 * 1e-3);
            r.output.delta_hat.y = 1e90 * (k as f64).sin();
            r.output.lambda1[0] = f64::MIN_POSITIVE * k as f64;
        }
        // A channel that is NaN throughout.
        for r in &mut recs {
            r.state.p.z = f64::NAN;
        }
        let logs = vec![("broken".to_owned(), None, recs)];
        let summary = render_report(&logs, dir.path(), &ReportOptions::default()).expect("renders");
        assert_eq!(summary.figures.len(), FIGURES.len());
        for f in &summary.figures {
            png_size(&fs::read(&f.png).expect("png"));
        }
    }

    #[test]
    fn empty_inputs() {
        let dir = TempDir::new("report-empty");
        assert!(matches!(
            render_report(&[], dir.path(), &ReportOptions::default()),
            Err(ReportError::NoLogs)
        ));
        let logs = vec![("empty".to_owned(), None, Vec::new())];
        let summary = render_report(&logs, dir.path(), &ReportOptions::default()).expect("renders");
        assert!(summary.figures.is_empty());
        assert_eq!(summary.skipped.len(), FIGURES.len());
        assert!(dir.path().join("index.html").is_file());
    }

    #[test]
    fn time_range_handles_degenerate_logs() {
        let one = synthetic_log(1, 0.01, 2.0, 1);
        assert_eq!(time_range([one.as_slice()].into_iter()), -0.5..0.5);
        assert_eq!(time_range(std::iter::empty()), 0.0..1.0);
    }
}
