//! The written part of a report: `summary.md` and a self-contained `index.html` (figures
//! embedded as data URIs), both from the same tables.

use std::fmt::Write as _;

use crate::flightlog::{LogRecord, Sidecar};
use crate::report::{LogSummary, ReportOptions, ReportSummary};

/// Time spent in a phase.
#[derive(Debug, Clone, PartialEq)]
pub struct PhaseTime {
    /// Phase name as logged (`hold`, `tracking`, ...).
    pub phase: String,
    /// Total time in the phase, s (left rectangle rule: a sample's phase holds until the
    /// next sample, as in the metrics).
    pub seconds: f64,
}

/// Phases in order of first appearance with the time spent in each.
pub(crate) fn phase_times(records: &[LogRecord]) -> Vec<PhaseTime> {
    let mut out: Vec<PhaseTime> = Vec::new();
    for (i, r) in records.iter().enumerate() {
        let dt = records
            .get(i + 1)
            .map_or(0.0, |next| (next.t - r.t).max(0.0));
        let dt = if dt.is_finite() { dt } else { 0.0 };
        match out.iter_mut().find(|p| p.phase == r.phase) {
            Some(p) => p.seconds += dt,
            None => out.push(PhaseTime {
                phase: r.phase.clone(),
                seconds: dt,
            }),
        }
    }
    out
}

/// A number with about four significant digits.
pub(crate) fn num(x: f64) -> String {
    if !x.is_finite() {
        return format!("{x}");
    }
    if x == 0.0 {
        return "0".to_owned();
    }
    let mag = x.abs().log10().floor();
    if !(-3.0..5.0).contains(&mag) {
        return format!("{x:.3e}");
    }
    let decimals = (3.0 - mag).clamp(0.0, 6.0) as usize;
    let s = format!("{x:.decimals$}");
    // Trailing zeros of the fraction carry no information here.
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_owned()
    } else {
        s
    }
}

fn settle(x: Option<f64>, known: bool) -> String {
    match (x, known) {
        (_, false) => "n/a".to_owned(),
        (None, true) => "never".to_owned(),
        (Some(s), true) => num(s),
    }
}

fn triple(v: [String; 3]) -> String {
    v.join(" / ")
}

/// The metrics table: one row per metric, one column per log.
fn metric_rows(logs: &[LogSummary]) -> Vec<(&'static str, Vec<String>)> {
    let col = |f: &dyn Fn(&LogSummary) -> String| logs.iter().map(f).collect::<Vec<_>>();
    vec![
        (
            "settle Δ - Δ̂ x / y / z (s)",
            col(&|l| triple(l.metrics.settle_delta.map(|s| settle(s, l.delta_known)))),
        ),
        (
            "settle e_p x / y / z (s)",
            col(&|l| triple(l.metrics.settle_pos.map(|s| settle(s, true)))),
        ),
        (
            "settle e_v x / y / z (s)",
            col(&|l| triple(l.metrics.settle_vel.map(|s| settle(s, true)))),
        ),
        ("J", col(&|l| num(l.metrics.j))),
        (
            "J_10 (J over the first 10 s)",
            col(&|l| num(l.metrics.j_10)),
        ),
        ("J_e (state part)", col(&|l| num(l.metrics.j_e))),
        ("J_v (input part)", col(&|l| num(l.metrics.j_v))),
        ("RMS \\|e_p\\| (m)", col(&|l| num(l.metrics.rms_pos))),
        ("RMS \\|e_v\\| (m/s)", col(&|l| num(l.metrics.rms_vel))),
        (
            "peak \\|u\\| x / y / z (m/s²)",
            col(&|l| triple(l.metrics.u_peak.map(num))),
        ),
        (
            "RMS u x / y / z (m/s²)",
            col(&|l| triple(l.metrics.u_rms.map(num))),
        ),
        (
            "energy ∫ \\|u\\|² dt (m²/s³)",
            col(&|l| num(l.metrics.energy)),
        ),
        (
            "final e_p x / y / z (m)",
            col(&|l| triple(l.metrics.e_p_final.map(num))),
        ),
        (
            "theoretical settle 2(1/(1-β) + 1/(α-1)) (s)",
            col(&|l| num(l.metrics.theoretical_settle)),
        ),
        ("duration (s)", col(&|l| num(l.metrics.duration))),
        ("samples", col(&|l| l.metrics.samples.to_string())),
    ]
}

fn run_rows(logs: &[(String, Option<&Sidecar>)]) -> Vec<[String; 6]> {
    logs.iter()
        .map(|(label, side)| match side {
            Some(s) => [
                label.clone(),
                s.source.name().to_owned(),
                s.scheme.clone(),
                s.frame.name().to_owned(),
                s.start_time.clone(),
                s.fxtrack_version.clone(),
            ],
            None => [
                label.clone(),
                "-".into(),
                "-".into(),
                "-".into(),
                "-".into(),
                "-".into(),
            ],
        })
        .collect()
}

const RUN_HEADER: [&str; 6] = [
    "label",
    "source",
    "scheme",
    "frame",
    "start (UTC)",
    "fxtrack",
];

fn band_note(opts: &ReportOptions) -> String {
    let m = &opts.metrics;
    format!(
        "Settle time: the first time after which the signal stays inside its band for the rest \
         of the run (Δ - Δ̂: {} % of max |Δ| per channel; e_p: {} m; e_v: {} m/s); \"never\" = \
         outside the band at the end or entering it in the last {} s; \"n/a\" = the true \
         disturbance is not in the log. Integrals use the left rectangle rule over the samples.",
        num(m.delta_band_fraction * 100.0),
        num(m.pos_band),
        num(m.vel_band),
        num(m.tail)
    )
}

/// The logs whose phases are worth a table: a single log's always, in a comparison only
/// those that went through more than one phase (simulations have just `sim`).
fn phase_logs(summary: &ReportSummary) -> impl Iterator<Item = &LogSummary> {
    let single = summary.logs.len() == 1;
    summary
        .logs
        .iter()
        .filter(move |l| !l.phases.is_empty() && (single || l.phases.len() > 1))
}

/// Escapes a markdown table cell.
fn md_cell(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

/// `summary.md`.
pub(crate) fn markdown(
    summary: &ReportSummary,
    sidecars: &[(String, Option<&Sidecar>)],
    opts: &ReportOptions,
) -> String {
    let mut s = String::new();
    // Writing into a String cannot fail; the results are ignored throughout.
    let _ = writeln!(s, "# {}\n", opts.title);
    let _ = writeln!(s, "Generated by fxtrack {}.\n", env!("CARGO_PKG_VERSION"));

    let _ = writeln!(s, "## Runs\n");
    let _ = writeln!(s, "| {} |", RUN_HEADER.join(" | "));
    let _ = writeln!(s, "|{}", "---|".repeat(RUN_HEADER.len()));
    for row in run_rows(sidecars) {
        let cells: Vec<String> = row.iter().map(|c| md_cell(c)).collect();
        let _ = writeln!(s, "| {} |", cells.join(" | "));
    }

    let _ = writeln!(s, "\n## Metrics\n");
    let labels: Vec<String> = summary.logs.iter().map(|l| md_cell(&l.label)).collect();
    let _ = writeln!(s, "| metric | {} |", labels.join(" | "));
    let _ = writeln!(s, "|---|{}", "---|".repeat(labels.len()));
    for (name, values) in metric_rows(&summary.logs) {
        let _ = writeln!(s, "| {name} | {} |", values.join(" | "));
    }
    let _ = writeln!(s, "\n{}", band_note(opts));

    for log in phase_logs(summary) {
        let _ = writeln!(s, "\n## Phases of {}\n", md_cell(&log.label));
        let _ = writeln!(s, "| phase | time (s) | share |\n|---|---|---|");
        let total: f64 = log.phases.iter().map(|p| p.seconds).sum();
        for p in &log.phases {
            let share = if total > 0.0 {
                format!("{} %", num(100.0 * p.seconds / total))
            } else {
                "-".to_owned()
            };
            let _ = writeln!(
                s,
                "| {} | {} | {share} |",
                md_cell(&p.phase),
                num(p.seconds)
            );
        }
    }

    let senders: Vec<_> = sidecars
        .iter()
        .filter_map(|(label, side)| side.map(|sd| (label, &sd.link_senders)))
        .filter(|(_, rows)| !rows.is_empty())
        .collect();
    if !senders.is_empty() {
        let _ = writeln!(
            s,
            "\n## Link senders\n\nSequence gaps are frames lost in transit only for the \
             vehicle's own stream; the autopilot forwards other senders' frames selectively.\n"
        );
        let _ = writeln!(
            s,
            "| log | system | component | frames | sequence gaps | vehicle |\n|---|---|---|---|---|---|"
        );
        for (label, rows) in senders {
            for r in rows {
                let _ = writeln!(
                    s,
                    "| {} | {} | {} | {} | {} | {} |",
                    md_cell(label),
                    r.system_id,
                    r.component_id,
                    r.frames,
                    r.sequence_gaps,
                    if r.vehicle { "yes" } else { "" }
                );
            }
        }
    }

    let _ = writeln!(s, "\n## Figures\n");
    for f in &summary.figures {
        let png = file_name(&f.png);
        let svg = file_name(&f.svg);
        let _ = writeln!(
            s,
            "### {}\n\n![{}]({png})\n\n{} ([SVG]({svg}))\n",
            f.name, f.caption, f.caption
        );
    }
    if !summary.skipped.is_empty() {
        let _ = writeln!(s, "## Skipped figures\n");
        for k in &summary.skipped {
            let _ = writeln!(s, "- `{}`: {}", k.name, k.reason);
        }
        s.push('\n');
    }
    let notes = notes(sidecars);
    if !notes.is_empty() {
        let _ = writeln!(s, "## Notes\n");
        for (label, note) in notes {
            let _ = writeln!(s, "- {}: {}", md_cell(label), note.replace('\n', " "));
        }
    }
    s
}

fn notes<'a>(sidecars: &'a [(String, Option<&'a Sidecar>)]) -> Vec<(&'a str, &'a str)> {
    sidecars
        .iter()
        .flat_map(|(label, side)| {
            side.iter()
                .flat_map(|s| s.notes.iter())
                .map(move |n| (label.as_str(), n.as_str()))
        })
        .collect()
}

fn file_name(p: &std::path::Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Escapes text for HTML.
pub(crate) fn html_escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// Standard base64 with padding (RFC 4648), for data URIs.
pub(crate) fn base64(bytes: &[u8]) -> String {
    const ABC: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            chunk.get(1).copied().unwrap_or(0),
            chunk.get(2).copied().unwrap_or(0),
        ];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        let sextet = |k: u32| char::from(ABC[((n >> k) & 63) as usize]);
        out.push(sextet(18));
        out.push(sextet(12));
        out.push(if chunk.len() > 1 { sextet(6) } else { '=' });
        out.push(if chunk.len() > 2 { sextet(0) } else { '=' });
    }
    out
}

/// `index.html`: every PNG embedded, so the page can be sent on its own.
pub(crate) fn html(
    summary: &ReportSummary,
    sidecars: &[(String, Option<&Sidecar>)],
    opts: &ReportOptions,
    pngs: &[Vec<u8>],
) -> String {
    let e = html_escape;
    let mut s = String::new();
    let _ = write!(
        s,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
         <title>{}</title>\n<style>\n\
         body {{ font-family: 'DejaVu Sans', Verdana, sans-serif; margin: 2em auto; \
         max-width: 1060px; color: #222; }}\n\
         table {{ border-collapse: collapse; margin: 1em 0; }}\n\
         th, td {{ border: 1px solid #ccc; padding: 0.3em 0.6em; text-align: left; }}\n\
         th {{ background: #f3f3f3; }}\n\
         td.num {{ text-align: right; font-variant-numeric: tabular-nums; }}\n\
         figure {{ margin: 2em 0; }}\n img {{ max-width: 100%; border: 1px solid #ddd; }}\n\
         figcaption {{ margin-top: 0.4em; }}\n p.note {{ color: #555; font-size: 0.9em; }}\n\
         </style>\n</head>\n<body>\n<h1>{}</h1>\n<p>Generated by fxtrack {}.</p>\n",
        e(&opts.title),
        e(&opts.title),
        env!("CARGO_PKG_VERSION")
    );

    let _ = writeln!(s, "<h2>Runs</h2>\n<table>\n<tr>");
    for h in RUN_HEADER {
        let _ = write!(s, "<th>{}</th>", e(h));
    }
    let _ = writeln!(s, "</tr>");
    for row in run_rows(sidecars) {
        let _ = write!(s, "<tr>");
        for c in &row {
            let _ = write!(s, "<td>{}</td>", e(c));
        }
        let _ = writeln!(s, "</tr>");
    }
    let _ = writeln!(s, "</table>");

    let _ = writeln!(s, "<h2>Metrics</h2>\n<table>\n<tr><th>metric</th>");
    for l in &summary.logs {
        let _ = write!(s, "<th>{}</th>", e(&l.label));
    }
    let _ = writeln!(s, "</tr>");
    for (name, values) in metric_rows(&summary.logs) {
        let _ = write!(s, "<tr><td>{}</td>", e(&name.replace("\\|", "|")));
        for v in values {
            let _ = write!(s, "<td class=\"num\">{}</td>", e(&v));
        }
        let _ = writeln!(s, "</tr>");
    }
    let _ = writeln!(s, "</table>\n<p class=\"note\">{}</p>", e(&band_note(opts)));

    for log in phase_logs(summary) {
        let _ = writeln!(
            s,
            "<h2>Phases of {}</h2>\n<table>\n<tr><th>phase</th><th>time (s)</th></tr>",
            e(&log.label)
        );
        for p in &log.phases {
            let _ = writeln!(
                s,
                "<tr><td>{}</td><td class=\"num\">{}</td></tr>",
                e(&p.phase),
                num(p.seconds)
            );
        }
        let _ = writeln!(s, "</table>");
    }

    let _ = writeln!(s, "<h2>Figures</h2>");
    for (f, png) in summary.figures.iter().zip(pngs) {
        let _ = writeln!(
            s,
            "<figure id=\"{}\">\n<img alt=\"{}\" src=\"data:image/png;base64,{}\">\n\
             <figcaption>{} (<a href=\"{}\">SVG</a>)</figcaption>\n</figure>",
            e(f.name),
            e(&f.caption),
            base64(png),
            e(&f.caption),
            e(&file_name(&f.svg))
        );
    }
    if !summary.skipped.is_empty() {
        let _ = writeln!(s, "<h2>Skipped figures</h2>\n<ul>");
        for k in &summary.skipped {
            let _ = writeln!(s, "<li><code>{}</code>: {}</li>", e(k.name), e(&k.reason));
        }
        let _ = writeln!(s, "</ul>");
    }
    let notes = notes(sidecars);
    if !notes.is_empty() {
        let _ = writeln!(s, "<h2>Notes</h2>\n<ul>");
        for (label, note) in notes {
            let _ = writeln!(s, "<li>{}: {}</li>", e(label), e(note));
        }
        let _ = writeln!(s, "</ul>");
    }
    let _ = writeln!(s, "</body>\n</html>");
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flightlog::testutil::synthetic_log;

    #[test]
    fn base64_matches_rfc4648_vectors() {
        let cases = [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ];
        for (input, expected) in cases {
            assert_eq!(base64(input.as_bytes()), expected);
        }
        assert_eq!(base64(&[0xff, 0xfe, 0xfd]), "//79");
    }

    #[test]
    fn numbers_keep_four_significant_digits() {
        assert_eq!(num(0.0), "0");
        assert_eq!(num(51.8034), "51.8");
        assert_eq!(num(5.0), "5");
        assert_eq!(num(0.45), "0.45");
        assert_eq!(num(-0.012345), "-0.01235");
        assert_eq!(num(1234.5), "1234");
        assert_eq!(num(123_456.0), "1.235e5");
        assert_eq!(num(0.000_12), "1.200e-4");
        assert_eq!(num(17.0 / 3.0), "5.667");
        assert_eq!(num(f64::NAN), "NaN");
    }

    #[test]
    fn phase_times_follow_the_left_rule() {
        // 2000 samples at 0.01 s: hold for t < 1, tracking until 18 s, released after.
        let recs = synthetic_log(2000, 0.01, 2.0, 1);
        let phases = phase_times(&recs);
        let names: Vec<&str> = phases.iter().map(|p| p.phase.as_str()).collect();
        assert_eq!(names, ["hold", "tracking", "released"]);
        assert!((phases[0].seconds - 1.0).abs() < 1e-9, "{phases:?}");
        assert!((phases[1].seconds - 17.0).abs() < 1e-9, "{phases:?}");
        // The last sample holds for no time.
        assert!((phases[2].seconds - 1.99).abs() < 1e-9, "{phases:?}");
        assert!(phase_times(&[]).is_empty());
    }

    #[test]
    fn html_escapes_text() {
        assert_eq!(
            html_escape("<a & 'b'>\""),
            "&lt;a &amp; &#39;b&#39;&gt;&quot;"
        );
    }
}
