//! A dependency-free progress line for long runs (compare sweeps, the demo).
//!
//! On a terminal it redraws one line on stderr, `label [#########...........] 45% 9.0/20.0 s`,
//! at most ten times a second; elsewhere (a pipe, a log file, CI) it prints nothing, so
//! redirected output stays clean.

use std::io::{self, IsTerminal, Write};
use std::time::{Duration, Instant};

/// Width of the bar in characters.
const BAR: usize = 20;
/// Shortest time between two redraws.
const REDRAW: Duration = Duration::from_millis(100);

/// A progress indicator over `total` units of work (seconds of simulated time, runs, ...).
#[derive(Debug)]
pub struct Progress<W: Write = io::Stderr> {
    label: String,
    total: f64,
    done: f64,
    unit: &'static str,
    out: W,
    terminal: bool,
    last_draw: Option<Instant>,
    finished: bool,
}

impl Progress<io::Stderr> {
    /// A progress line on stderr; silent when stderr is not a terminal.
    pub fn new(label: impl Into<String>, total: f64) -> Self {
        let err = io::stderr();
        let terminal = err.is_terminal();
        Self::with_output(label, total, err, terminal)
    }
}

impl<W: Write> Progress<W> {
    /// A progress line on `out`; `terminal` says whether to draw at all.
    pub fn with_output(label: impl Into<String>, total: f64, out: W, terminal: bool) -> Self {
        Self {
            label: label.into(),
            total,
            done: 0.0,
            unit: "",
            out,
            terminal,
            last_draw: None,
            finished: false,
        }
    }

    /// Sets the unit shown after the counts (e.g. `"s"`); with a unit the counts get one
    /// decimal, without one they are shown as whole numbers.
    pub fn with_unit(mut self, unit: &'static str) -> Self {
        self.unit = unit;
        self
    }

    /// Reports progress `done` (same unit as `total`).
    pub fn set(&mut self, done: f64) {
        self.set_at(done, Instant::now());
    }

    /// Reports progress `done` at time `now` (redraws are rate-limited by `now`).
    pub fn set_at(&mut self, done: f64, now: Instant) {
        self.done = done;
        if !self.terminal || self.finished {
            return;
        }
        let due = self
            .last_draw
            .is_none_or(|last| now.saturating_duration_since(last) >= REDRAW);
        if due {
            self.last_draw = Some(now);
            self.draw(false);
        }
    }

    /// Draws the final state and ends the line (on a terminal).
    pub fn finish(&mut self) {
        if self.finished {
            return;
        }
        self.finished = true;
        if self.terminal {
            self.draw(true);
        }
    }

    /// The writer (for tests and callers that collect the output).
    pub fn output(&self) -> &W {
        &self.out
    }

    fn draw(&mut self, end: bool) {
        let line = format_line(&self.label, self.done, self.total, self.unit);
        // A progress line is cosmetic: a closed or full stderr must not stop the run.
        let _ = write!(self.out, "\r{line}\x1b[K");
        if end {
            let _ = writeln!(self.out);
        }
        let _ = self.out.flush();
    }
}

impl<W: Write> Drop for Progress<W> {
    fn drop(&mut self) {
        // Leave the cursor on a fresh line if the caller never finished.
        if self.terminal && !self.finished && self.last_draw.is_some() {
            let _ = writeln!(self.out);
        }
    }
}

/// Formats one progress line: `label [#########...........] 45% 9.0/20.0 s`.
///
/// `done` is clamped into `[0, total]` for the bar and the percentage; a total that is not
/// positive and finite shows an empty bar.
pub fn format_line(label: &str, done: f64, total: f64, unit: &str) -> String {
    let frac = if total > 0.0 && total.is_finite() && done.is_finite() {
        (done / total).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let filled = ((frac * BAR as f64).round() as usize).min(BAR);
    let percent = (frac * 100.0).floor() as u32;
    let counts = if unit.is_empty() {
        format!("{done:.0}/{total:.0}")
    } else {
        format!("{done:.1}/{total:.1} {unit}")
    };
    format!(
        "{label} [{}{}] {percent:>3}% {counts}",
        "#".repeat(filled),
        ".".repeat(BAR - filled)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_the_line() {
        assert_eq!(
            format_line("sim", 9.0, 20.0, "s"),
            "sim [#########...........]  45% 9.0/20.0 s"
        );
        assert_eq!(
            format_line("compare", 8.0, 8.0, ""),
            "compare [####################] 100% 8/8"
        );
        assert_eq!(
            format_line("x", -1.0, 10.0, ""),
            "x [....................]   0% -1/10"
        );
        assert_eq!(
            format_line("x", 5.0, 0.0, ""),
            "x [....................]   0% 5/0"
        );
        assert!(format_line("x", f64::NAN, f64::INFINITY, "s").contains("[....."));
    }

    #[test]
    fn silent_when_not_a_terminal() {
        let mut p = Progress::with_output("sim", 20.0, Vec::new(), false).with_unit("s");
        for k in 0..=200 {
            p.set(k as f64 * 0.1);
        }
        p.finish();
        assert!(p.output().is_empty());
    }

    #[test]
    fn terminal_redraws_are_rate_limited() {
        let t0 = Instant::now();
        let mut p = Progress::with_output("sim", 20.0, Vec::new(), true).with_unit("s");
        // 201 updates over 1 s: at most one draw per 100 ms.
        for k in 0..=200u64 {
            p.set_at(k as f64 * 0.1, t0 + Duration::from_millis(5 * k));
        }
        let draws = p.output().iter().filter(|&&b| b == b'\r').count();
        assert_eq!(draws, 11);
        p.finish();
        let text = String::from_utf8(p.output().clone()).expect("utf-8");
        assert!(
            text.ends_with("\rsim [####################] 100% 20.0/20.0 s\x1b[K\n"),
            "{text:?}"
        );
        p.finish();
        assert_eq!(
            String::from_utf8(p.output().clone()).expect("utf-8"),
            text,
            "idempotent"
        );
    }
}
