//! What each figure shows: builds backend-independent figure descriptions (panels, lines,
//! labels, decimated points) from logs, following the paper's Figures 2-16.
//!
//! One log: a figure shows that run's signals and their components. Several logs: every
//! figure overlays them with one colour and legend entry per label.

use plotters::style::RGBColor;

use crate::control::types::Vec3;
use crate::flightlog::{Frame, LogRecord, Sidecar};
use crate::report::series::decimate;

/// A labelled log as [`render_report`](super::render_report) takes it.
pub type LabelledLog = (String, Option<Sidecar>, Vec<LogRecord>);

/// How a line is stroked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Stroke {
    Solid,
    Dashed,
}

/// One plotted series.
#[derive(Debug, Clone)]
pub(crate) struct Line {
    /// Legend entry (`None`: not in the legend).
    pub label: Option<String>,
    pub colour: RGBColor,
    pub stroke: Stroke,
    /// Stroke width, px.
    pub width: u32,
    /// Decimated `(t, value)` points, all finite.
    pub points: Vec<(f64, f64)>,
}

/// One stacked panel of a figure.
#[derive(Debug, Clone)]
pub(crate) struct Panel {
    /// Y-axis description with unit.
    pub y_label: String,
    pub lines: Vec<Line>,
}

/// A figure: a title over stacked panels that share the time axis.
#[derive(Debug, Clone)]
pub(crate) struct Figure {
    /// File stem, e.g. `position_error`.
    pub name: &'static str,
    pub title: String,
    /// One sentence for the summary.
    pub caption: String,
    pub panels: Vec<Panel>,
    /// Extra room right of the data for a tall legend, as a fraction of the time span.
    pub legend_room: f64,
}

impl Figure {
    /// The time axis of this figure: the shared one plus any legend room.
    pub(crate) fn x_range(&self, x: &std::ops::Range<f64>) -> std::ops::Range<f64> {
        x.start..x.end + self.legend_room * (x.end - x.start)
    }
}

/// The figures in report order: file stem and a builder that returns the figure or why it
/// was skipped.
pub(crate) const FIGURES: [(&str, Builder); 9] = [
    ("position", position),
    ("position_error", position_error),
    ("velocity_error", velocity_error),
    ("disturbance", disturbance),
    ("estimation_error", estimation_error),
    ("observer_gains", observer_gains),
    ("control", control),
    ("weights", weights),
    ("cost", cost),
];

type Builder = fn(&Ctx<'_>) -> Result<Figure, String>;

/// Distinct colours (the Tableau 10 palette), one per log or per component.
pub(crate) const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

const BLACK: RGBColor = RGBColor(0, 0, 0);

/// Colour number `i` of the palette (cycling).
pub(crate) fn colour(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// A colour for weight `i` of up to 21: hues spread around the wheel, alternating lightness.
fn weight_colour(i: usize, n: usize) -> RGBColor {
    // 0.85 of the wheel, so the last hue does not come back to the first.
    let h = 0.85 * i as f64 / n.max(1) as f64;
    let l = if i.is_multiple_of(2) { 0.42 } else { 0.58 };
    hsl(h, 0.75, l)
}

fn hsl(h: f64, s: f64, l: f64) -> RGBColor {
    let c = (1.0 - (2.0 * l - 1.0).abs()) * s;
    let hp = (h.rem_euclid(1.0)) * 6.0;
    let x = c * (1.0 - (hp % 2.0 - 1.0).abs());
    let (r, g, b) = match hp as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = l - c / 2.0;
    let to = |v: f64| ((v + m) * 255.0).round().clamp(0.0, 255.0) as u8;
    RGBColor(to(r), to(g), to(b))
}

/// What the builders share.
pub(crate) struct Ctx<'a> {
    pub logs: &'a [LabelledLog],
    pub max_points: usize,
}

impl Ctx<'_> {
    fn multi(&self) -> bool {
        self.logs.len() > 1
    }

    /// Axis names.
    fn axes(&self) -> [&'static str; 3] {
        ["x", "y", "z"]
    }

    /// A note on the frame of the first log, appended to titles of per-axis figures.
    pub(crate) fn frame_note(&self) -> &'static str {
        let frame = self
            .logs
            .first()
            .and_then(|(_, s, _)| s.as_ref())
            .map(|s| s.frame);
        match frame {
            Some(Frame::Ned) => " (local NED: z down)",
            Some(Frame::Zup) => " (z up)",
            None => "",
        }
    }

    fn has_records(&self) -> bool {
        self.logs.iter().any(|(_, _, r)| !r.is_empty())
    }

    /// Decimated `(t, f(record))`.
    fn series(&self, records: &[LogRecord], f: impl Fn(&LogRecord) -> f64) -> Vec<(f64, f64)> {
        decimate(records.iter().map(|r| (r.t, f(r))), self.max_points)
    }

    fn line(
        &self,
        label: Option<String>,
        colour: RGBColor,
        stroke: Stroke,
        records: &[LogRecord],
        f: impl Fn(&LogRecord) -> f64,
    ) -> Line {
        Line {
            label,
            colour,
            stroke,
            width: 2,
            points: self.series(records, f),
        }
    }

    /// Three panels (one per axis), one solid line per log of `f(record)[axis]`.
    fn per_log_axes(
        &self,
        unit_label: impl Fn(&str) -> String,
        f: impl Fn(&LogRecord) -> Option<Vec3>,
    ) -> Vec<Panel> {
        let axes = self.axes();
        (0..3)
            .map(|a| Panel {
                y_label: unit_label(axes[a]),
                lines: self
                    .logs
                    .iter()
                    .enumerate()
                    .map(|(i, (label, _, recs))| {
                        self.line(Some(label.clone()), colour(i), Stroke::Solid, recs, |r| {
                            f(r).map_or(f64::NAN, |v| v[a])
                        })
                    })
                    .collect(),
            })
            .collect()
    }
}

fn no_records(ctx: &Ctx<'_>) -> Result<(), String> {
    if ctx.has_records() {
        Ok(())
    } else {
        Err("no records in any log".to_owned())
    }
}

/// (1) Reference and actual position per axis.
fn position(ctx: &Ctx<'_>) -> Result<Figure, String> {
    no_records(ctx)?;
    let mut panels = ctx.per_log_axes(|a| format!("{a} (m)"), |r| Some(r.state.p));
    let (_, _, first) = &ctx.logs[0];
    let single_truth = !ctx.multi() && first.iter().any(|r| r.p_true.is_some());
    for (a, panel) in panels.iter_mut().enumerate() {
        if !ctx.multi()
            && let Some(l) = panel.lines.first_mut()
        {
            l.label = Some("actual (logged)".to_owned());
        }
        if single_truth {
            // Under the estimate, wider, so both stay visible where they agree.
            let mut truth = ctx.line(
                Some("true (SITL)".to_owned()),
                colour(2),
                Stroke::Solid,
                first,
                |r| r.p_true.map_or(f64::NAN, |p| p[a]),
            );
            truth.width = 4;
            panel.lines.insert(0, truth);
        }
        panel.lines.push(ctx.line(
            Some("reference".to_owned()),
            BLACK,
            Stroke::Dashed,
            first,
            |r| r.reference.p[a],
        ));
    }
    Ok(Figure {
        name: "position",
        title: format!("Reference and actual position{}", ctx.frame_note()),
        caption: "Reference position p_d (dashed) and the vehicle position p per axis.".to_owned(),
        panels,
        legend_room: 0.0,
    })
}

/// (2) Position tracking error.
fn position_error(ctx: &Ctx<'_>) -> Result<Figure, String> {
    no_records(ctx)?;
    let panels = ctx.per_log_axes(
        |a| format!("e_p,{} (m)", a),
        |r| Some(r.output.e.fixed_rows::<3>(0).into_owned()),
    );
    Ok(Figure {
        name: "position_error",
        title: format!("Position tracking error e_p = p - p_d{}", ctx.frame_note()),
        caption: "Position tracking error per axis (paper Figures 5, 8, 14).".to_owned(),
        panels,
        legend_room: 0.0,
    })
}

/// (3) Velocity tracking error.
fn velocity_error(ctx: &Ctx<'_>) -> Result<Figure, String> {
    no_records(ctx)?;
    let panels = ctx.per_log_axes(
        |a| format!("e_v,{} (m/s)", a),
        |r| Some(r.output.e.fixed_rows::<3>(3).into_owned()),
    );
    Ok(Figure {
        name: "velocity_error",
        title: format!("Velocity tracking error e_v = v - v_d{}", ctx.frame_note()),
        caption: "Velocity tracking error per axis (paper Figures 6, 9, 15).".to_owned(),
        panels,
        legend_room: 0.0,
    })
}

fn has_truth(ctx: &Ctx<'_>) -> bool {
    ctx.logs
        .iter()
        .any(|(_, _, r)| r.iter().any(|r| r.delta_true.is_some()))
}

/// (4) Disturbance estimate against the true disturbance.
fn disturbance(ctx: &Ctx<'_>) -> Result<Figure, String> {
    no_records(ctx)?;
    let mut panels = ctx.per_log_axes(|a| format!("Δ_{} (m/s²)", a), |r| Some(r.output.delta_hat));
    drop_without_estimate(ctx, &mut panels);
    // The truth of the first log that has one; in a comparison on one plant the runs'
    // disturbances differ only through the drag term.
    let truth = ctx
        .logs
        .iter()
        .find(|(_, _, r)| r.iter().any(|r| r.delta_true.is_some()));
    for (a, panel) in panels.iter_mut().enumerate() {
        if !ctx.multi()
            && let Some(l) = panel.lines.first_mut()
        {
            l.label = Some("estimate".to_owned());
        }
        if let Some((label, _, recs)) = truth {
            let name = if ctx.multi() {
                format!("true Δ ({label})")
            } else {
                "true Δ".to_owned()
            };
            panel
                .lines
                .push(ctx.line(Some(name), BLACK, Stroke::Dashed, recs, |r| {
                    r.delta_true.map_or(f64::NAN, |d| d[a])
                }));
        }
    }
    let caption = if truth.is_some() {
        "Disturbance estimate Δ_est and the true disturbance Δ (dashed) per velocity channel \
         (paper Figure 2)."
    } else {
        "Disturbance estimate Δ_est per velocity channel (the true disturbance is not in the log)."
    };
    Ok(Figure {
        name: "disturbance",
        title: format!("Disturbance estimate{}", ctx.frame_note()),
        caption: caption.to_owned(),
        panels,
        legend_room: 0.0,
    })
}

/// Removes the lines of logs that carry no disturbance estimate at all (a law without an
/// observer, such as PID, logs zeros): a flat zero line would read as a perfect estimate.
/// `panels` hold one line per log, in log order.
fn drop_without_estimate(ctx: &Ctx<'_>, panels: &mut [Panel]) {
    if !ctx.multi() {
        return;
    }
    let without: Vec<usize> = ctx
        .logs
        .iter()
        .enumerate()
        .filter(|(_, (_, _, recs))| recs.iter().all(|r| r.output.delta_hat == Vec3::zeros()))
        .map(|(i, _)| i)
        .collect();
    for panel in panels.iter_mut() {
        for &i in without.iter().rev() {
            if i < panel.lines.len() {
                panel.lines.remove(i);
            }
        }
    }
}

/// (5) Disturbance estimation error.
fn estimation_error(ctx: &Ctx<'_>) -> Result<Figure, String> {
    no_records(ctx)?;
    if !has_truth(ctx) {
        return Err("no log holds the true disturbance (delta_x..z are empty)".to_owned());
    }
    let mut panels = ctx.per_log_axes(
        |a| format!("Δ_{0} - Δ_est,{0} (m/s²)", a),
        |r| r.delta_true.map(|d| d - r.output.delta_hat),
    );
    drop_without_estimate(ctx, &mut panels);
    Ok(Figure {
        name: "estimation_error",
        title: format!("Disturbance estimation error Δ - Δ_est{}", ctx.frame_note()),
        caption: "Disturbance estimation error per velocity channel (paper Figure 3).".to_owned(),
        panels,
        legend_room: 0.0,
    })
}

/// Error-channel names of the observer gains.
const CHANNELS: [&str; 6] = ["e_p,x", "e_p,y", "e_p,z", "e_v,x", "e_v,y", "e_v,z"];

/// (6) Adaptive observer gains.
fn observer_gains(ctx: &Ctx<'_>) -> Result<Figure, String> {
    no_records(ctx)?;
    let adaptive = ctx.logs.iter().any(|(_, _, recs)| {
        recs.iter().any(|r| {
            r.output
                .lambda1
                .iter()
                .chain(r.output.lambda2.iter())
                .any(|g| g.is_finite() && *g != 0.0)
        })
    });
    if !adaptive {
        return Err("observer gains are zero in every log (no adaptive observer)".to_owned());
    }
    let gains = |which: usize, r: &LogRecord| {
        if which == 0 {
            r.output.lambda1
        } else {
            r.output.lambda2
        }
    };
    let panels = (0..2)
        .map(|which| {
            let lines = if ctx.multi() {
                ctx.logs
                    .iter()
                    .enumerate()
                    .map(|(i, (label, _, recs))| {
                        ctx.line(Some(label.clone()), colour(i), Stroke::Solid, recs, |r| {
                            gains(which, r).iter().copied().fold(f64::NAN, f64::max)
                        })
                    })
                    .collect()
            } else {
                let recs = &ctx.logs[0].2;
                (0..6)
                    .map(|c| {
                        ctx.line(
                            Some(CHANNELS[c].to_owned()),
                            colour(c),
                            Stroke::Solid,
                            recs,
                            |r| gains(which, r)[c],
                        )
                    })
                    .collect()
            };
            let name = if which == 0 { "λ1" } else { "λ2" };
            Panel {
                y_label: if ctx.multi() {
                    format!("max {name} over channels")
                } else {
                    format!("{name} (-)")
                },
                lines,
            }
        })
        .collect();
    Ok(Figure {
        name: "observer_gains",
        title: "Adaptive observer gains λ1, λ2".to_owned(),
        caption: if ctx.multi() {
            "Adaptive observer gains, largest over the six error channels (paper Figure 4)."
        } else {
            "Adaptive observer gains per error channel (paper Figure 4)."
        }
        .to_owned(),
        panels,
        legend_room: 0.0,
    })
}

/// (7) Control inputs.
fn control(ctx: &Ctx<'_>) -> Result<Figure, String> {
    no_records(ctx)?;
    let mut panels = ctx.per_log_axes(|a| format!("u_{} (m/s²)", a), |r| Some(r.output.u));
    if !ctx.multi() {
        let recs = &ctx.logs[0].2;
        let limited = recs.iter().any(|r| r.output.limited);
        for (a, panel) in panels.iter_mut().enumerate() {
            if let Some(l) = panel.lines.first_mut() {
                l.label = Some("u (applied)".to_owned());
            }
            if limited {
                panel.lines.insert(
                    0,
                    ctx.line(
                        Some("u before limits".to_owned()),
                        colour(7),
                        Stroke::Dashed,
                        recs,
                        |r| r.output.u_unlimited[a],
                    ),
                );
            }
            panel.lines.push(ctx.line(
                Some("u_f (feedforward)".to_owned()),
                colour(1),
                Stroke::Solid,
                recs,
                |r| r.output.u_f[a],
            ));
            panel.lines.push(ctx.line(
                Some("u_q (compensation + v_q)".to_owned()),
                colour(2),
                Stroke::Solid,
                recs,
                |r| r.output.u_q[a],
            ));
        }
    }
    Ok(Figure {
        name: "control",
        title: format!("Control input u = u_f + u_q{}", ctx.frame_note()),
        caption: if ctx.multi() {
            "Applied acceleration command per channel (paper Figures 7, 12)."
        } else {
            "Applied acceleration command per channel with its feedforward and compensation parts \
             (paper Figures 7, 12)."
        }
        .to_owned(),
        panels,
        legend_room: 0.0,
    })
}

/// (8) Critic weights.
fn weights(ctx: &Ctx<'_>) -> Result<Figure, String> {
    no_records(ctx)?;
    let width = |recs: &[LogRecord]| recs.iter().map(|r| r.output.w.len).max().unwrap_or(0);
    if ctx.logs.iter().all(|(_, _, recs)| width(recs) == 0) {
        return Err("no log has critic weights (basis size 0)".to_owned());
    }
    let mut lines = Vec::new();
    // One legend entry per weight of a single log makes a tall legend: give it room.
    let legend_room = if !ctx.multi() && width(&ctx.logs[0].2) > 6 {
        0.14
    } else {
        0.0
    };
    for (i, (label, _, recs)) in ctx.logs.iter().enumerate() {
        let n = width(recs);
        for k in 0..n {
            let value = |r: &LogRecord| r.output.w.as_slice().get(k).copied().unwrap_or(f64::NAN);
            let (name, c) = if ctx.multi() {
                ((k == 0).then(|| label.clone()), colour(i))
            } else {
                (Some(format!("W{k}")), weight_colour(k, n))
            };
            let mut line = ctx.line(name, c, Stroke::Solid, recs, value);
            line.width = if ctx.multi() { 1 } else { 2 };
            lines.push(line);
        }
    }
    Ok(Figure {
        name: "weights",
        title: "Critic weights W".to_owned(),
        caption: "Critic weight estimates over time (paper Figures 10, 11, 16).".to_owned(),
        panels: vec![Panel {
            y_label: "W_i (-)".to_owned(),
            lines,
        }],
        legend_room,
    })
}

/// (9) Cumulative cost and its parts.
fn cost(ctx: &Ctx<'_>) -> Result<Figure, String> {
    no_records(ctx)?;
    let total = Panel {
        y_label: "J (-)".to_owned(),
        lines: ctx
            .logs
            .iter()
            .enumerate()
            .map(|(i, (label, _, recs))| {
                let name = if ctx.multi() {
                    label.clone()
                } else {
                    "J".to_owned()
                };
                ctx.line(Some(name), colour(i), Stroke::Solid, recs, |r| {
                    r.output.cost
                })
            })
            .collect(),
    };
    let mut parts = Vec::new();
    for (i, (label, _, recs)) in ctx.logs.iter().enumerate() {
        let (ce, cv, name_e, name_v) = if ctx.multi() {
            (
                colour(i),
                colour(i),
                format!("{label} J_e"),
                format!("{label} J_v"),
            )
        } else {
            (
                colour(1),
                colour(2),
                "J_e = ∫ e'Qe dt".to_owned(),
                "J_v = ∫ v_q'R v_q dt".to_owned(),
            )
        };
        parts.push(ctx.line(Some(name_e), ce, Stroke::Solid, recs, |r| r.output.cost_e));
        parts.push(ctx.line(Some(name_v), cv, Stroke::Dashed, recs, |r| r.output.cost_v));
    }
    Ok(Figure {
        name: "cost",
        title: "Cost J = ∫ (e'Qe + v_q'R v_q) dt".to_owned(),
        caption: "Running cost (eq. 17) and its state and input parts; in a comparison J_v is \
                  dashed (paper Figure 13)."
            .to_owned(),
        panels: vec![
            total,
            Panel {
                y_label: "J_e, J_v (-)".to_owned(),
                lines: parts,
            },
        ],
        legend_room: 0.0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flightlog::testutil::synthetic_log;

    fn build(logs: &[LabelledLog]) -> Vec<(&'static str, Result<Figure, String>)> {
        let ctx = Ctx {
            logs,
            max_points: 4000,
        };
        FIGURES.iter().map(|(name, b)| (*name, b(&ctx))).collect()
    }

    #[test]
    fn figure_names_match_their_builders() {
        let logs = vec![("a".to_owned(), None, synthetic_log(100, 0.01, 2.0, 1))];
        for (name, fig) in build(&logs) {
            assert_eq!(fig.expect("all data present").name, name);
        }
    }

    #[test]
    fn overlays_have_one_legend_entry_per_log() {
        let logs = vec![
            (
                "afxdo-adp".to_owned(),
                None,
                synthetic_log(100, 0.01, 1.0, 1),
            ),
            ("pid".to_owned(), None, synthetic_log(100, 0.01, 3.0, 2)),
        ];
        for (name, fig) in build(&logs) {
            let fig = fig.expect("all data present");
            let labels: Vec<&str> = fig.panels[0]
                .lines
                .iter()
                .filter_map(|l| l.label.as_deref())
                .collect();
            assert!(
                labels.contains(&"afxdo-adp") || labels.contains(&"afxdo-adp J_e"),
                "{name}: {labels:?}"
            );
            assert!(
                labels.iter().any(|l| l.starts_with("pid")),
                "{name}: {labels:?}"
            );
            let log_colours: Vec<RGBColor> = fig.panels[0].lines.iter().map(|l| l.colour).collect();
            assert!(
                log_colours.contains(&PALETTE[0]) && log_colours.contains(&PALETTE[1]),
                "{name}"
            );
        }
    }

    #[test]
    fn figures_without_data_are_skipped_with_a_reason() {
        let mut recs = synthetic_log(50, 0.01, 2.0, 1);
        for r in &mut recs {
            r.delta_true = None;
            r.output.lambda1.fill(0.0);
            r.output.lambda2.fill(0.0);
            r.output.w.len = 0;
        }
        let logs = vec![("pid".to_owned(), None, recs)];
        let skipped: Vec<&str> = build(&logs)
            .into_iter()
            .filter_map(|(name, f)| f.is_err().then_some(name))
            .collect();
        assert_eq!(skipped, ["estimation_error", "observer_gains", "weights"]);
        let empty = vec![("none".to_owned(), None, Vec::new())];
        assert!(build(&empty).iter().all(|(_, f)| f.is_err()));
    }

    #[test]
    fn weight_colours_are_distinct() {
        let cs: Vec<RGBColor> = (0..21).map(|i| weight_colour(i, 21)).collect();
        for (i, a) in cs.iter().enumerate() {
            for b in &cs[i + 1..] {
                assert_ne!(a, b);
            }
        }
        assert_eq!(hsl(0.0, 1.0, 0.5), RGBColor(255, 0, 0));
        assert_eq!(hsl(1.0 / 3.0, 1.0, 0.5), RGBColor(0, 255, 0));
    }
}
