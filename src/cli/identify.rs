//! `fxtrack identify LOG`: fits the vehicle's actuation (command -> applied acceleration:
//! delay, lag, rate limit, gain per axis) and the estimate's noise from one flight log
//! (fxtrack CSV or MAVLink `.tlog`), prints the fit and its residual, and writes a parameter
//! file of the identified `FXT_*` values. The fitting is [`crate::sim::identify`].
//!
//! The parameter file has the format of fxtrack's parameter store (`ID = value` lines,
//! [`crate::params::store`]): `fly` loads it as the `params_file` of a configuration, and
//! `fxtrack params --file FILE list` shows it. It sets `FXT_KF_ACT_LAG` and
//! `FXT_KF_ACT_DELAY` (the horizontal fit's lag and dead time: the command's delay on its way
//! to the vehicle, so the reference is previewed by it), `FXT_KF_ACT_DLY_Z` (the vertical
//! fit's dead time, when that fit explains at least half of the vertical acceleration),
//! `FXT_LIM_JERK` (the horizontal rate limit of the
//! applied acceleration, `K J`, times `--jerk-margin`, left out when no limit was
//! identified; see [`AxisFit::applied_jerk`] for why the product), `FXT_KF_POS_SD` and
//! `FXT_KF_VEL_SD` (the estimate noise), each clamped into its parameter's range.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use super::CliError;
use crate::flightlog::LogRecord;
use crate::params::store::ParamStore;
use crate::params::table::{self, PARAMS};
use crate::sim::identify::{self, AxisFit, Fit, Options, Sample, Series};

/// `fxtrack identify`.
#[derive(Debug, clap::Args)]
pub struct IdentifyArgs {
    /// The flight: an fxtrack log CSV (`fly`, `demo`, `sim`) or a MAVLink `.tlog`.
    pub log: PathBuf,
    /// Write the identified parameters to this file (fxtrack's parameter-file format).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// SITL truth CSV to merge into a CSV log: the applied acceleration is then measured
    /// from the true position, less the true disturbance. (A log that already holds the
    /// truth columns, as `demo` writes, is used the same way without it.)
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Use the log from this time on (s, the log's `t`).
    #[arg(long)]
    pub from: Option<f64>,
    /// Use the log up to this time (s, the log's `t`).
    #[arg(long)]
    pub to: Option<f64>,
    /// `FXT_LIM_JERK` is the identified horizontal rate limit times this margin.
    #[arg(long, default_value_t = 0.8)]
    pub jerk_margin: f64,
}

/// Phases in which fxtrack flies the vehicle (`sim` for offline logs).
const FLOWN: &[&str] = &["tracking", "sim"];

/// The samples of the longest run of consecutive records in a flown phase with a finite
/// command, within `[from, to]`.
fn samples(records: &[LogRecord], from: Option<f64>, to: Option<f64>) -> Vec<Sample> {
    let vehicle_clock = records.iter().all(|r| r.vehicle_time.is_some());
    let usable = |r: &LogRecord| {
        FLOWN.contains(&r.phase.as_str())
            && r.output.u.iter().all(|x| x.is_finite())
            && from.is_none_or(|f| r.t >= f)
            && to.is_none_or(|t| r.t <= t)
    };
    let mut best: &[LogRecord] = &[];
    let mut start = None;
    for (i, r) in records.iter().enumerate() {
        match (usable(r), start) {
            (true, None) => start = Some(i),
            (false, Some(s)) => {
                if i - s > best.len() {
                    best = &records[s..i];
                }
                start = None;
            }
            _ => {}
        }
    }
    if let Some(s) = start
        && records.len() - s > best.len()
    {
        best = &records[s..];
    }
    let arr = |v: &crate::control::types::Vec3| [v[0], v[1], v[2]];
    best.iter()
        .map(|r| {
            let t = if vehicle_clock {
                r.vehicle_time.unwrap_or(r.t)
            } else {
                r.t
            };
            (
                t,
                arr(&r.output.u),
                arr(&r.state.p),
                arr(&r.state.v),
                r.p_true.as_ref().map(arr),
                r.delta_true.as_ref().map(arr),
            )
        })
        .collect()
}

fn read(args: &IdentifyArgs) -> Result<Vec<LogRecord>, CliError> {
    let path = &args.log;
    let mut records = if crate::flightlog::tlog::is_tlog(path) {
        if args.truth.is_some() {
            return Err(CliError::Usage(
                "--truth merges into a CSV log, not a .tlog".into(),
            ));
        }
        let mut r = super::replay::report_records(path)?;
        for rec in &mut r {
            rec.phase = "tracking".into();
        }
        r
    } else {
        crate::flightlog::read_log(path)?.1
    };
    if let Some(truth) = &args.truth {
        let rows = crate::flightlog::read_truth(truth)?;
        crate::flightlog::merge_truth(&mut records, &rows);
    }
    Ok(records)
}

/// The largest residual (RMS error over the signal's RMS) of the vertical fit whose dead time
/// is written: a fit that explains less than half of the signal does not say what the delay is.
const Z_FIT_MAX: f64 = 0.5;

/// The parameter values a fit gives, `(id, value)`, clamped into range; and notes.
pub fn parameters(fit: &Fit, jerk_margin: f64) -> (Vec<(&'static str, f64)>, Vec<String>) {
    let mut out = Vec::new();
    let mut notes = Vec::new();
    let h = &fit.horizontal;
    out.push(("FXT_KF_ACT_LAG", h.lag));
    out.push(("FXT_KF_ACT_DELAY", h.delay));
    let z = &fit.axes[2];
    let z_residual = if z.signal_rms > 0.0 {
        z.rms / z.signal_rms
    } else {
        f64::INFINITY
    };
    if z_residual <= Z_FIT_MAX {
        out.push(("FXT_KF_ACT_DLY_Z", z.delay));
    } else {
        notes.push(format!(
            "FXT_KF_ACT_DLY_Z not written: the vertical fit leaves {:.0} % of the vertical \
             acceleration unexplained (at most {:.0} % is used; an autopilot that holds the \
             height itself, as ArduCopter's GUIDED does, leaves little to fit)",
            100.0 * z_residual,
            100.0 * Z_FIT_MAX
        ));
    }
    match h.applied_jerk() {
        Some(j) => out.push(("FXT_LIM_JERK", j * jerk_margin)),
        None => notes.push(
            "FXT_LIM_JERK not written: no rate limit acted in this flight (the commands never \
             asked for more than the vehicle allows)"
                .into(),
        ),
    }
    out.push(("FXT_KF_POS_SD", fit.pos_sd));
    out.push(("FXT_KF_VEL_SD", fit.vel_sd));
    let clamped = out
        .into_iter()
        .filter_map(|(id, v)| {
            let (_, def) = table::by_id(id)?;
            let c = v.clamp(def.min, def.max);
            if c != v {
                notes.push(format!(
                    "{id}: {v:.6} is outside [{}, {}]; written as {c}",
                    def.min, def.max
                ));
            }
            Some((def.id, c))
        })
        .collect();
    (clamped, notes)
}

fn row(name: &str, f: &AxisFit, two: bool) -> String {
    let jerk = match (f.jerk, f.applied_jerk()) {
        (Some(j), Some(kj)) => format!("{j:.2} {kj:.2} ({:.0} %)", 100.0 * f.binding),
        _ => "none".to_string(),
    };
    let pair = |x: [f64; 2], p: usize| {
        if two {
            format!("{:.*}/{:.*}", p, x[0], p, x[1])
        } else {
            format!("{:.*}", p, x[0])
        }
    };
    format!(
        "{name:<4} {:>7.3} {:>7.3} {:>20} {:>11} {:>13} {:>9.4} {:>7.1} %",
        f.delay,
        f.lag,
        jerk,
        pair(f.gain, 2),
        pair(f.bias, 3),
        f.rms,
        100.0 * f.relative()
    )
}

/// The report printed for a fit.
pub fn report(log: &Path, fit: &Fit, span: f64) -> String {
    let mut s = format!(
        "{}: {} samples at {:.1} Hz ({span:.1} s); applied acceleration = {}{}\n",
        log.display(),
        fit.samples,
        1.0 / fit.dt,
        fit.source,
        if fit.disturbance_removed {
            " less the true disturbance"
        } else {
            ""
        }
    );
    s.push_str(
        "axis  delay s   lag s   J, K J m/s^3 (bind)        gain   bias m/s^2  rms m/s^2  \
         rms/signal\n",
    );
    for (name, f) in ["x", "y", "z"].iter().zip(&fit.axes) {
        s.push_str(&row(name, f, false));
        s.push('\n');
    }
    s.push_str(&row("xy", &fit.horizontal, true));
    s.push_str("   (x and y together, 2-D vector rate limit)\n");
    s.push_str(&format!(
        "signal rms m/s^2: x {:.3}, y {:.3}, z {:.3}, xy {:.3}; without a rate limit the xy \
         residual is {:.4} m/s^2 ({:.1} %)\n",
        fit.axes[0].signal_rms,
        fit.axes[1].signal_rms,
        fit.axes[2].signal_rms,
        fit.horizontal.signal_rms,
        fit.horizontal.rms_unlimited,
        100.0 * fit.horizontal.rms_unlimited / fit.horizontal.signal_rms
    ));
    s.push_str(&format!(
        "estimate noise: position {:.5} m, velocity {:.5} m/s\n",
        fit.pos_sd, fit.vel_sd
    ));
    s
}

/// Runs `fxtrack identify`.
pub fn run(args: &IdentifyArgs) -> Result<ExitCode, CliError> {
    if !(args.jerk_margin.is_finite() && args.jerk_margin > 0.0 && args.jerk_margin <= 1.0) {
        return Err(CliError::Usage(format!(
            "--jerk-margin {}: must be in (0, 1]",
            args.jerk_margin
        )));
    }
    let records = read(args)?;
    let picked = samples(&records, args.from, args.to);
    if picked.len() < identify::MIN_SAMPLES {
        return Err(CliError::Usage(format!(
            "{}: {} usable samples (consecutive rows in phase {} with a command{}); a fit \
             needs at least {}",
            args.log.display(),
            picked.len(),
            FLOWN.join("/"),
            if args.from.is_some() || args.to.is_some() {
                ", inside --from/--to"
            } else {
                ""
            },
            identify::MIN_SAMPLES
        )));
    }
    let span = picked[picked.len() - 1].0 - picked[0].0;
    let fail = |e: identify::IdentifyError| CliError::Usage(format!("{}: {e}", args.log.display()));
    let series = Series::resample(&picked).map_err(fail)?;
    let fit = identify::identify(&series, &Options::default()).map_err(fail)?;
    print!("{}", report(&args.log, &fit, span));
    let (values, notes) = parameters(&fit, args.jerk_margin);
    for n in &notes {
        println!("note: {n}");
    }
    if let Some(out) = &args.out {
        let mut store = ParamStore::new(out);
        for (id, v) in &values {
            let (index, _) = table::by_id(id)
                .ok_or_else(|| CliError::Internal(format!("{id} is not in the table")))?;
            store.set(index, *v)?;
        }
        store.save()?;
        // The file loads back as fxtrack's own (what `fly` and `params` read).
        ParamStore::open(out)?;
        let listed: Vec<String> = values
            .iter()
            .filter_map(|(id, v)| {
                let (_, def) = table::by_id(id)?;
                Some(format!("{id} = {}", def.display(*v)))
            })
            .collect();
        println!("wrote {}: {}", out.display(), listed.join(", "));
    }
    debug_assert!(
        values
            .iter()
            .all(|(id, _)| PARAMS.iter().any(|d| d.id == *id))
    );
    Ok(ExitCode::SUCCESS)
}
