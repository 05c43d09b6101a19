//! MAVLink telemetry logs on the command line: `fxtrack report FLIGHT.tlog` (plots of the
//! recorded position stream and setpoints) and `fxtrack replay FLIGHT.tlog` (fxtrack's
//! observer and critic run open loop over the recorded `LOCAL_POSITION_NED` stream).
//!
//! Both take the vehicle's estimates (the sender of most `LOCAL_POSITION_NED`s) in vehicle
//! time order and pair each with the latest position target logged before it
//! (`SET_POSITION_TARGET_LOCAL_NED` from fxtrack or any offboard program, or
//! `POSITION_TARGET_LOCAL_NED` from the autopilot): its acceleration is the recorded input,
//! its position the reference. Without a position target the reference holds the first
//! recorded position.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use super::CliError;
use crate::control::types::{Engagement, Reference, StateEstimate, StepInput, Vec3};
use crate::control::{Controller, config::Scheme};
use crate::flightlog::tlog::{self, Samples};
use crate::flightlog::{Frame, LogRecord, LogWriter, Sidecar, Source};
use crate::params::Settings;

/// `fxtrack replay`.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The `.tlog` (MAVProxy, QGroundControl or `fxtrack fly --tlog`).
    pub log: PathBuf,
    /// Output directory (CSV, sidecar, figures, summary).
    #[arg(long, default_value = "out/replay")]
    pub out: PathBuf,
    /// Scheme to replay (default: the flight defaults', kf-adp).
    #[arg(long)]
    pub scheme: Option<String>,
}

/// One estimate with the recorded target before it.
struct Step {
    time_us: u64,
    state: StateEstimate,
    reference: Reference,
    applied: Option<Vec3>,
}

/// What the log gives to replay or plot, with how much of it was unusable.
struct Series {
    steps: Vec<Step>,
    /// Estimates dropped: non-finite, or not after the previous one in vehicle time.
    dropped: usize,
}

fn series(s: &Samples) -> Series {
    let mut targets = s.targets.iter().peekable();
    let mut latest = None;
    let mut steps: Vec<Step> = Vec::new();
    let mut dropped = 0;
    let mut hold = None;
    for e in &s.estimates {
        while let Some(t) = targets.next_if(|t| t.logged_us <= e.logged_us) {
            latest = Some(t.value);
        }
        let est = e.value;
        let finite = est.p.iter().chain(est.v.iter()).all(|x| x.is_finite());
        if !finite || steps.last().is_some_and(|p| est.time_us <= p.time_us) {
            dropped += 1;
            continue;
        }
        let origin = *hold.get_or_insert(est.p);
        let reference = latest
            .and_then(|t| t.position)
            .map_or(Reference::hold(origin), Reference::hold);
        steps.push(Step {
            time_us: est.time_us,
            state: StateEstimate { p: est.p, v: est.v },
            reference,
            applied: latest.and_then(|t| t.accel),
        });
    }
    Series { steps, dropped }
}

fn read(path: &Path) -> Result<(Samples, Series), CliError> {
    let samples = tlog::read(path)?;
    if samples.skipped_bytes > 0 {
        tracing::warn!(
            "{}: skipped {} bytes that were not valid records (corrupt or truncated log)",
            path.display(),
            samples.skipped_bytes
        );
    }
    let series = series(&samples);
    if series.steps.len() < 2 {
        return Err(CliError::Usage(format!(
            "{}: {} frames but only {} usable LOCAL_POSITION_NED estimates; nothing to replay \
             or plot",
            path.display(),
            samples.frames,
            series.steps.len()
        )));
    }
    Ok((samples, series))
}

/// A record holding only the recorded state, reference and (as `u`) the recorded input.
fn recorded(step: &Step, t: f64, template: &crate::control::types::StepOutput) -> LogRecord {
    let mut output = *template;
    output.u = step.applied.unwrap_or_else(|| Vec3::repeat(f64::NAN));
    output.u_unlimited = output.u;
    LogRecord {
        t,
        reference: step.reference,
        state: step.state,
        output,
        vehicle_time: Some(step.time_us as f64 * 1e-6),
        delta_true: None,
        p_true: None,
        phase: "tracking".into(),
        supervisor: "ok".into(),
    }
}

/// An all-zero controller output (the fields a `.tlog` cannot know), from a frozen step.
fn blank_output(first: &Step) -> Result<crate::control::types::StepOutput, CliError> {
    let mut c = Controller::new(Settings::flight().controller)?;
    let mut out = c
        .step(&StepInput {
            state: first.state,
            reference: Reference::hold(first.state.p),
            dt: 0.02,
            engagement: Engagement::Frozen,
        })
        .map_err(|e| CliError::Internal(format!("blank output: {e}")))?;
    out.e.fill(0.0);
    out.delta_hat.fill(0.0);
    out.lambda1.fill(0.0);
    out.lambda2.fill(0.0);
    out.u_f.fill(0.0);
    out.u_q.fill(0.0);
    out.v_q.fill(0.0);
    out.w.len = 0;
    out.w.values.fill(0.0);
    out.value = 0.0;
    out.cost = 0.0;
    out.cost_e = 0.0;
    out.cost_v = 0.0;
    out.limited = false;
    Ok(out)
}

/// The records `fxtrack report` plots for a `.tlog`: the recorded estimates, the recorded
/// position targets as the reference, the recorded acceleration setpoints as `u`.
pub fn report_records(path: &Path) -> Result<Vec<LogRecord>, CliError> {
    let (_, series) = read(path)?;
    let t0 = series.steps[0].time_us;
    let blank = blank_output(&series.steps[0])?;
    Ok(series
        .steps
        .iter()
        .map(|s| recorded(s, (s.time_us - t0) as f64 * 1e-6, &blank))
        .collect())
}

/// Runs `fxtrack replay`.
pub fn run(args: &ReplayArgs) -> Result<ExitCode, CliError> {
    let (samples, series) = read(&args.log)?;
    let mut settings = Settings::flight();
    if let Some(name) = &args.scheme {
        let scheme = Scheme::from_name(name)
            .ok_or_else(|| CliError::Usage(format!("unknown scheme {name:?}")))?;
        settings.controller = settings.controller.with_scheme(scheme);
    }
    let dt_max = settings.controller.dt_max;
    let mut controller = Controller::new(settings.controller)?;
    let t0 = series.steps[0].time_us;
    let mut records = Vec::with_capacity(series.steps.len());
    let (mut gaps, mut failed) = (0usize, 0usize);
    let mut with_input = 0usize;
    for (i, pair) in series.steps.windows(2).enumerate() {
        let (prev, step) = (&pair[0], &pair[1]);
        // What the vehicle flew after this estimate: the setpoint recorded before the next.
        let flown = series.steps.get(i + 2).and_then(|s| s.applied);
        let dt = (step.time_us - prev.time_us) as f64 * 1e-6;
        if dt > dt_max {
            // A hole in the stream: start the observer and critic afresh after it.
            gaps += 1;
            controller.reset()?;
            continue;
        }
        let input = StepInput {
            state: step.state,
            reference: step.reference,
            dt,
            engagement: Engagement::Engaged,
        };
        let result = match &flown {
            Some(a) => controller.step_open_loop(&input, a),
            None => controller.step(&input),
        };
        match result {
            Ok(out) => {
                with_input += usize::from(flown.is_some());
                records.push(LogRecord {
                    t: (step.time_us - t0) as f64 * 1e-6,
                    reference: step.reference,
                    state: step.state,
                    output: out,
                    vehicle_time: Some(step.time_us as f64 * 1e-6),
                    delta_true: None,
                    p_true: None,
                    phase: "tracking".into(),
                    supervisor: "ok".into(),
                });
            }
            Err(e) => {
                failed += 1;
                tracing::warn!("step at t = {dt:.3} s refused: {e}");
                controller.reset()?;
            }
        }
    }
    CliError::create_dir(&args.out)?;
    let csv = args.out.join("replay.csv");
    let mut w = LogWriter::create(&csv)?;
    for r in &records {
        w.write(r)?;
    }
    w.finish()?;
    let recorded_csv = args.out.join("recorded.csv");
    let blank = blank_output(&series.steps[0])?;
    let mut w = LogWriter::create(&recorded_csv)?;
    for s in &series.steps {
        w.write(&recorded(s, (s.time_us - t0) as f64 * 1e-6, &blank))?;
    }
    w.finish()?;
    let scheme = settings.controller.scheme().map_or("custom", |s| s.name());
    let mut sidecar = Sidecar::new(
        Source::Fly,
        Frame::Ned,
        scheme,
        super::sim::settings_json(&settings),
    );
    let summary = serde_json::json!({
        "tlog": args.log.display().to_string(),
        "frames": samples.frames,
        "skipped_bytes": samples.skipped_bytes,
        "estimates": samples.estimates.len(),
        "estimates_dropped": series.dropped,
        "targets": samples.targets.len(),
        "steps": records.len(),
        "steps_with_recorded_input": with_input,
        "gaps_reset": gaps,
        "steps_refused": failed,
    });
    sidecar.notes.push(format!(
        "open-loop replay of {}: the recorded estimates through fxtrack's {scheme}; `u` is what \
         fxtrack would have commanded (recorded.csv holds the recorded setpoints as `u`)",
        args.log.display()
    ));
    sidecar.extra = serde_json::json!({ "replay": summary });
    sidecar.write_next_to(&csv)?;
    let recorded_records = crate::flightlog::read_log(&recorded_csv)?.1;
    let logs = vec![
        (
            format!("fxtrack {scheme} (open loop)"),
            Some(sidecar),
            records,
        ),
        ("recorded".to_string(), None, recorded_records),
    ];
    let opts = crate::report::ReportOptions {
        title: format!("fxtrack replay of {}", args.log.display()),
        ..Default::default()
    };
    let report = crate::report::render_report(&logs, &args.out, &opts)?;
    println!(
        "replayed {} estimates of {} ({} frames, {} bytes skipped, {} with a recorded \
         acceleration setpoint, {} gaps); wrote {}, {} figures and the summary to {}",
        logs[0].2.len(),
        args.log.display(),
        samples.frames,
        samples.skipped_bytes,
        with_input,
        gaps,
        csv.display(),
        report.figures.len(),
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}
