//! Reference trajectories: `paper` (Table 2), `hover`, `circle`, `figure8` and `csv`, each
//! giving `p_d`, `v_d` and `a_d = dv_d/dt` at any time.
//!
//! Built-in trajectories are defined in a z-up frame relative to their start point (all of
//! them start at the origin except `paper`, whose own `p_d(0) = 0` as well); CSV files are
//! local NED relative to the start point. [`Trajectory::sample_in`] maps a sample to the
//! frame the controller runs in (z-up to NED: `(x, y, z) -> (x, y, -z)`, so climbing is
//! negative z). Past its end a trajectory holds its last position at rest.

use std::f64::consts::PI;
use std::path::Path;

use crate::control::config::VerticalAxis;
use crate::control::types::{Reference, Vec3};
use crate::trajectory_config::TrajectoryConfig;

/// A reference trajectory.
#[derive(Debug, Clone, PartialEq)]
pub enum Trajectory {
    /// The paper's Table 2: `p_d = [10(1 - cos(0.1 pi t)), 5 sin(0.2 pi t), 9(1 - exp(-0.3 t))]`.
    Paper,
    /// Hold a point `altitude` m above the start point.
    Hover {
        /// Height above the start point (z-up), m.
        altitude: f64,
    },
    /// A horizontal circle through the start point.
    Circle {
        /// Radius, m.
        radius: f64,
        /// Period of one lap, s.
        period: f64,
        /// Height above the start point (z-up), m.
        altitude: f64,
    },
    /// A horizontal figure eight (lemniscate of Gerono) through the start point.
    Figure8 {
        /// Half-length along x, m (the width along y is half of it).
        size: f64,
        /// Period of one figure, s.
        period: f64,
        /// Height above the start point (z-up), m.
        altitude: f64,
    },
    /// Samples read from a CSV file.
    Csv(CsvTrajectory),
}

/// Longest flight length, s (a day).
pub const MAX_DURATION: f64 = 86_400.0;

/// The allowed flight lengths, as error messages state them.
pub const DURATION_ALLOWED: &str = "0 to 86400 s (0 = the trajectory's own length)";

/// A validated flight length: the one rule behind both `[trajectory] duration` and
/// `fly --duration`. Finite, from 0 to [`MAX_DURATION`] s; 0 means the trajectory's own
/// length (periodic trajectories then fly until stopped).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlightDuration(Option<f64>);

/// Why a flight length was refused.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("duration {value} is {reason}; allowed {DURATION_ALLOWED}")]
pub struct DurationError {
    /// The refused value.
    pub value: f64,
    /// What is wrong with it.
    pub reason: &'static str,
}

impl FlightDuration {
    /// Validates `seconds`.
    pub fn new(seconds: f64) -> Result<Self, DurationError> {
        let refuse = |reason| {
            Err(DurationError {
                value: seconds,
                reason,
            })
        };
        if !seconds.is_finite() {
            refuse("not a finite number")
        } else if seconds < 0.0 {
            refuse("negative")
        } else if seconds > MAX_DURATION {
            refuse("longer than a day")
        } else {
            Ok(Self((seconds > 0.0).then_some(seconds)))
        }
    }

    /// The tracking time, s; `None` = the trajectory's own length.
    pub fn seconds(self) -> Option<f64> {
        self.0
    }
}

impl std::str::FromStr for FlightDuration {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let x: f64 = s
            .trim()
            .parse()
            .map_err(|_| format!("{s:?} is not a number of seconds"))?;
        Self::new(x).map_err(|e| e.to_string())
    }
}

/// Why a trajectory could not be built.
#[derive(Debug, thiserror::Error)]
pub enum TrajectoryError {
    /// The file could not be read.
    #[error("{path}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// The file's content is not a valid trajectory.
    #[error("{path}{}: {message}", crate::flightlog::at_line(*line))]
    Invalid {
        /// File.
        path: String,
        /// 1-based line (0 when not tied to one line).
        line: u64,
        /// What is wrong.
        message: String,
    },
    /// A `--trajectory` spelling is not valid.
    #[error("--trajectory {spec:?}: {message}")]
    Spec {
        /// As given.
        spec: String,
        /// What is wrong.
        message: String,
    },
    /// The flight length is invalid.
    #[error(transparent)]
    Duration(#[from] DurationError),
    /// A built-in trajectory has an invalid parameter.
    #[error("invalid trajectory parameter {name} = {value}: {reason}")]
    Parameter {
        /// Parameter name.
        name: &'static str,
        /// Value.
        value: f64,
        /// Why.
        reason: &'static str,
    },
}

impl Trajectory {
    /// The frame the trajectory is defined in.
    pub fn frame(&self) -> VerticalAxis {
        match self {
            Trajectory::Csv(_) => VerticalAxis::ZDown,
            _ => VerticalAxis::ZUp,
        }
    }

    /// The trajectory's natural length, s (`None`: it goes on until stopped).
    pub fn duration(&self) -> Option<f64> {
        match self {
            Trajectory::Paper => Some(20.0),
            Trajectory::Csv(c) => c.t.last().copied(),
            _ => None,
        }
    }

    /// The period of a periodic trajectory, s (`None`: not periodic, or a file's).
    pub fn period(&self) -> Option<f64> {
        match self {
            Trajectory::Circle { period, .. } | Trajectory::Figure8 { period, .. } => Some(*period),
            Trajectory::Hover { .. } => Some(1.0),
            _ => None,
        }
    }

    /// Checks the parameters of built-in trajectories.
    pub fn validate(&self) -> Result<(), TrajectoryError> {
        let positive = |name, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(TrajectoryError::Parameter {
                    name,
                    value,
                    reason: "must be finite and > 0",
                })
            }
        };
        let finite = |name, value: f64| {
            if value.is_finite() {
                Ok(())
            } else {
                Err(TrajectoryError::Parameter {
                    name,
                    value,
                    reason: "must be finite",
                })
            }
        };
        match *self {
            Trajectory::Circle {
                radius,
                period,
                altitude,
            } => {
                positive("radius", radius)?;
                positive("period", period)?;
                finite("altitude", altitude)
            }
            Trajectory::Figure8 {
                size,
                period,
                altitude,
            } => {
                positive("size", size)?;
                positive("period", period)?;
                finite("altitude", altitude)
            }
            Trajectory::Hover { altitude } => finite("altitude", altitude),
            _ => Ok(()),
        }
    }

    /// The reference at time `t` (s since the trajectory started), in its own frame.
    pub fn sample(&self, t: f64) -> Reference {
        let t = t.max(0.0);
        match self {
            Trajectory::Paper => {
                let w1 = 0.1 * PI;
                // 0.2 pi = 2 (0.1 pi) in floating point too, so w2 t = 2 (w1 t): one
                // sin_cos and the double-angle identities give both harmonics.
                let w2 = 2.0 * w1;
                let (s1, c1) = (w1 * t).sin_cos();
                let (s2, c2) = (2.0 * s1 * c1, (c1 - s1) * (c1 + s1));
                let ez = (-0.3 * t).exp();
                Reference {
                    p: Vec3::new(10.0 * (1.0 - c1), 5.0 * s2, 9.0 * (1.0 - ez)),
                    v: Vec3::new(10.0 * w1 * s1, 5.0 * w2 * c2, 2.7 * ez),
                    a: Vec3::new(10.0 * w1 * w1 * c1, -5.0 * w2 * w2 * s2, -0.81 * ez),
                }
            }
            Trajectory::Hover { altitude } => Reference::hold(Vec3::new(0.0, 0.0, *altitude)),
            Trajectory::Circle {
                radius: r,
                period,
                altitude,
            } => {
                let w = 2.0 * PI / period;
                let (s, c) = (w * t).sin_cos();
                Reference {
                    p: Vec3::new(r * (c - 1.0), r * s, *altitude),
                    v: Vec3::new(-r * w * s, r * w * c, 0.0),
                    a: Vec3::new(-r * w * w * c, -r * w * w * s, 0.0),
                }
            }
            Trajectory::Figure8 {
                size: a,
                period,
                altitude,
            } => {
                let w = 2.0 * PI / period;
                let (s, c) = (w * t).sin_cos();
                let (s2, c2) = (2.0 * w * t).sin_cos();
                Reference {
                    p: Vec3::new(a * s, 0.5 * a * s2, *altitude),
                    v: Vec3::new(a * w * c, a * w * c2, 0.0),
                    a: Vec3::new(-a * w * w * s, -2.0 * a * w * w * s2, 0.0),
                }
            }
            Trajectory::Csv(csv) => csv.sample(t),
        }
    }

    /// The reference at `t` mapped into the frame `target`.
    pub fn sample_in(&self, t: f64, target: VerticalAxis) -> Reference {
        let r = self.sample(t);
        if self.frame() == target { r } else { flip_z(r) }
    }
}

fn flip_z(r: Reference) -> Reference {
    let f = |v: Vec3| Vec3::new(v.x, v.y, -v.z);
    Reference {
        p: f(r.p),
        v: f(r.v),
        a: f(r.a),
    }
}

/// How a CSV trajectory interpolates between its samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CsvInterpolation {
    /// Only positions given: a natural cubic spline per axis gives `p`, `v` (= `p'`) and
    /// `a` (= `p''`, continuous).
    PositionSpline,
    /// Positions and velocities: cubic Hermite per segment; `a` is its second derivative
    /// (piecewise linear, may jump at samples).
    Hermite,
    /// Positions, velocities and accelerations: cubic Hermite for `p` and `v`, `a`
    /// interpolated linearly between the given samples.
    HermiteWithAcceleration,
}

/// A trajectory read from CSV (header `t,x,y,z` plus optional `vx,vy,vz` and `ax,ay,az`;
/// local NED, m, relative to the start point; `t` in s, strictly increasing from 0 or later).
#[derive(Debug, Clone, PartialEq)]
pub struct CsvTrajectory {
    t: Vec<f64>,
    p: Vec<Vec3>,
    v: Vec<Vec3>,
    a: Vec<Vec3>,
    /// Second derivatives of the position spline at the samples (spline mode only).
    m: Vec<Vec3>,
    mode: CsvInterpolation,
}

impl CsvTrajectory {
    /// Reads and checks a CSV file.
    pub fn from_path(path: &Path) -> Result<Self, TrajectoryError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| TrajectoryError::Io {
            path: name.clone(),
            source,
        })?;
        Self::parse(&text, &name)
    }

    /// Parses CSV text; `name` labels errors.
    pub fn parse(text: &str, name: &str) -> Result<Self, TrajectoryError> {
        let invalid = |line: u64, message: String| TrajectoryError::Invalid {
            path: name.to_string(),
            line,
            message,
        };
        let mut reader = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .from_reader(text.as_bytes());
        let headers = reader
            .headers()
            .map_err(|e| invalid(1, e.to_string()))?
            .clone();
        let col = |n: &str| headers.iter().position(|h| h == n);
        let cols3 = |a: &str, b: &str, c: &str| match (col(a), col(b), col(c)) {
            (Some(x), Some(y), Some(z)) => Ok(Some([x, y, z])),
            (None, None, None) => Ok(None),
            _ => Err(invalid(
                1,
                format!("columns {a}, {b}, {c} must come together"),
            )),
        };
        let t_col = col("t").ok_or_else(|| invalid(1, "missing column t".into()))?;
        let p_cols =
            cols3("x", "y", "z")?.ok_or_else(|| invalid(1, "missing columns x, y, z".into()))?;
        let v_cols = cols3("vx", "vy", "vz")?;
        let a_cols = cols3("ax", "ay", "az")?;
        if a_cols.is_some() && v_cols.is_none() {
            return Err(invalid(
                1,
                "accelerations need velocities (vx, vy, vz) too".into(),
            ));
        }
        for h in headers.iter() {
            if !["t", "x", "y", "z", "vx", "vy", "vz", "ax", "ay", "az"].contains(&h) {
                return Err(invalid(1, format!("unknown column {h:?}")));
            }
        }
        let (mut t, mut p, mut v, mut a) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for rec in reader.records() {
            let rec =
                rec.map_err(|e| invalid(e.position().map_or(0, |p| p.line()), e.to_string()))?;
            let line = rec.position().map_or(0, |p| p.line());
            let num = |i: usize| -> Result<f64, TrajectoryError> {
                let s = rec.get(i).unwrap_or("");
                let v: f64 = s.parse().map_err(|_| {
                    invalid(
                        line,
                        format!("column {} is not a number: {s:?}", &headers[i]),
                    )
                })?;
                if v.is_finite() {
                    Ok(v)
                } else {
                    Err(invalid(
                        line,
                        format!("column {} is not finite", &headers[i]),
                    ))
                }
            };
            let vec = |c: [usize; 3]| -> Result<Vec3, TrajectoryError> {
                Ok(Vec3::new(num(c[0])?, num(c[1])?, num(c[2])?))
            };
            let ti = num(t_col)?;
            if ti < 0.0 {
                return Err(invalid(line, format!("t = {ti} is negative")));
            }
            if let Some(&prev) = t.last()
                && ti <= prev
            {
                return Err(invalid(
                    line,
                    format!("t = {ti} does not increase (previous {prev})"),
                ));
            }
            t.push(ti);
            p.push(vec(p_cols)?);
            if let Some(c) = v_cols {
                v.push(vec(c)?);
            }
            if let Some(c) = a_cols {
                a.push(vec(c)?);
            }
        }
        if t.len() < 2 {
            return Err(invalid(
                0,
                format!("need at least two samples, found {}", t.len()),
            ));
        }
        let mode = match (v_cols.is_some(), a_cols.is_some()) {
            (false, _) => CsvInterpolation::PositionSpline,
            (true, false) => CsvInterpolation::Hermite,
            (true, true) => CsvInterpolation::HermiteWithAcceleration,
        };
        let m = if mode == CsvInterpolation::PositionSpline {
            natural_spline(&t, &p)
        } else {
            Vec::new()
        };
        Ok(Self {
            t,
            p,
            v,
            a,
            m,
            mode,
        })
    }

    /// The interpolation in use.
    pub fn interpolation(&self) -> CsvInterpolation {
        self.mode
    }

    fn sample(&self, t: f64) -> Reference {
        let n = self.t.len();
        if t <= self.t[0] {
            // Before the first sample: hold it at rest.
            return Reference::hold(self.p[0]);
        }
        if t >= self.t[n - 1] {
            return Reference::hold(self.p[n - 1]);
        }
        let i = match self.t.binary_search_by(|x| x.total_cmp(&t)) {
            Ok(i) => i.min(n - 2),
            Err(i) => i - 1,
        };
        let (t0, t1) = (self.t[i], self.t[i + 1]);
        let h = t1 - t0;
        let s = (t - t0) / h;
        match self.mode {
            CsvInterpolation::PositionSpline => {
                let (m0, m1, y0, y1) = (self.m[i], self.m[i + 1], self.p[i], self.p[i + 1]);
                let (a_, b_) = (t1 - t, t - t0);
                let p = m0 * (a_.powi(3) / (6.0 * h))
                    + m1 * (b_.powi(3) / (6.0 * h))
                    + (y0 / h - m0 * (h / 6.0)) * a_
                    + (y1 / h - m1 * (h / 6.0)) * b_;
                let v = -m0 * (a_ * a_ / (2.0 * h)) + m1 * (b_ * b_ / (2.0 * h))
                    - (y0 / h - m0 * (h / 6.0))
                    + (y1 / h - m1 * (h / 6.0));
                let acc = m0 * (a_ / h) + m1 * (b_ / h);
                Reference { p, v, a: acc }
            }
            CsvInterpolation::Hermite | CsvInterpolation::HermiteWithAcceleration => {
                let (p0, p1, v0, v1) = (self.p[i], self.p[i + 1], self.v[i], self.v[i + 1]);
                let (s2, s3) = (s * s, s * s * s);
                let p = p0 * (2.0 * s3 - 3.0 * s2 + 1.0)
                    + v0 * (h * (s3 - 2.0 * s2 + s))
                    + p1 * (-2.0 * s3 + 3.0 * s2)
                    + v1 * (h * (s3 - s2));
                let v = p0 * ((6.0 * s2 - 6.0 * s) / h)
                    + v0 * (3.0 * s2 - 4.0 * s + 1.0)
                    + p1 * ((-6.0 * s2 + 6.0 * s) / h)
                    + v1 * (3.0 * s2 - 2.0 * s);
                let acc = if self.mode == CsvInterpolation::HermiteWithAcceleration {
                    self.a[i] * (1.0 - s) + self.a[i + 1] * s
                } else {
                    p0 * ((12.0 * s - 6.0) / (h * h))
                        + v0 * ((6.0 * s - 4.0) / h)
                        + p1 * ((-12.0 * s + 6.0) / (h * h))
                        + v1 * ((6.0 * s - 2.0) / h)
                };
                Reference { p, v, a: acc }
            }
        }
    }
}

/// Second derivatives of the natural cubic spline through `(t_i, y_i)` (Thomas algorithm).
fn natural_spline(t: &[f64], y: &[Vec3]) -> Vec<Vec3> {
    let n = t.len();
    let mut m = vec![Vec3::zeros(); n];
    if n < 3 {
        return m;
    }
    let h: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    // Interior equations i = 1..n-2: h[i-1] M[i-1] + 2 (h[i-1] + h[i]) M[i] + h[i] M[i+1] = r[i].
    let mut diag = vec![0.0; n];
    let mut rhs = vec![Vec3::zeros(); n];
    let mut upper = vec![0.0; n];
    for i in 1..n - 1 {
        diag[i] = 2.0 * (h[i - 1] + h[i]);
        upper[i] = h[i];
        rhs[i] = ((y[i + 1] - y[i]) / h[i] - (y[i] - y[i - 1]) / h[i - 1]) * 6.0;
    }
    // Forward elimination (M[0] = 0 so the first row has no lower term).
    for i in 2..n - 1 {
        let w = h[i - 1] / diag[i - 1];
        diag[i] -= w * upper[i - 1];
        let prev = rhs[i - 1];
        rhs[i] -= prev * w;
    }
    for i in (1..n - 1).rev() {
        let next = if i + 1 < n - 1 {
            m[i + 1]
        } else {
            Vec3::zeros()
        };
        m[i] = (rhs[i] - next * upper[i]) / diag[i];
    }
    m
}

impl Trajectory {
    /// Builds the trajectory a configuration file describes; also returns the flight length
    /// (`None`: the trajectory's own, or until stopped).
    pub fn from_config(
        cfg: &TrajectoryConfig,
    ) -> Result<(Trajectory, Option<f64>), TrajectoryError> {
        use crate::trajectory_config::TrajectoryKind as K;
        let traj = match cfg.kind {
            K::Paper => Trajectory::Paper,
            K::Hover => Trajectory::Hover {
                altitude: cfg.altitude,
            },
            K::Circle => Trajectory::Circle {
                radius: cfg.radius,
                period: cfg.period,
                altitude: cfg.altitude,
            },
            K::Figure8 => Trajectory::Figure8 {
                size: cfg.radius,
                period: cfg.period,
                altitude: cfg.altitude,
            },
            K::Csv => {
                let file = cfg.file.as_ref().ok_or(TrajectoryError::Parameter {
                    name: "file",
                    value: f64::NAN,
                    reason: "kind = \"csv\" needs trajectory.file",
                })?;
                Trajectory::Csv(CsvTrajectory::from_path(file)?)
            }
        };
        traj.validate()?;
        Ok((traj, FlightDuration::new(cfg.duration)?.seconds()))
    }

    /// Parses a command-line spelling, `paper`, `hover`, `circle`, `figure8` or `csv:FILE`,
    /// taking the shape parameters from `base`.
    pub fn from_spec(
        spec: &str,
        base: &TrajectoryConfig,
    ) -> Result<(Trajectory, Option<f64>), TrajectoryError> {
        use crate::trajectory_config::TrajectoryKind as K;
        let mut cfg = base.clone();
        if let Some(file) = spec.strip_prefix("csv:") {
            if file.trim().is_empty() {
                return Err(TrajectoryError::Spec {
                    spec: spec.to_owned(),
                    message: "no file name: use csv:FILE".into(),
                });
            }
            cfg.kind = K::Csv;
            cfg.file = Some(file.into());
        } else {
            cfg.kind = match spec {
                "paper" => K::Paper,
                "hover" => K::Hover,
                "circle" => K::Circle,
                "figure8" => K::Figure8,
                other => {
                    return Err(TrajectoryError::Spec {
                        spec: other.to_owned(),
                        message:
                            "unknown trajectory: use paper, hover, circle, figure8 or csv:FILE"
                                .into(),
                    });
                }
            };
        }
        Self::from_config(&cfg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flight_durations_share_one_rule_and_zero_means_the_trajectorys_own() {
        assert_eq!(
            FlightDuration::new(0.0).map(FlightDuration::seconds),
            Ok(None)
        );
        assert_eq!(
            FlightDuration::new(12.5).map(FlightDuration::seconds),
            Ok(Some(12.5))
        );
        assert_eq!(
            FlightDuration::new(MAX_DURATION).map(FlightDuration::seconds),
            Ok(Some(MAX_DURATION))
        );
        for (bad, why) in [
            (-5.0, "negative"),
            (f64::NAN, "not a finite number"),
            (f64::INFINITY, "not a finite number"),
            (MAX_DURATION + 1.0, "longer than a day"),
        ] {
            let e = FlightDuration::new(bad).expect_err("refused");
            assert_eq!(e.reason, why);
        }
        assert!("nan".parse::<FlightDuration>().is_err());
        assert!("-5".parse::<FlightDuration>().is_err());
        assert!("ten".parse::<FlightDuration>().is_err());
        assert_eq!(
            "0".parse::<FlightDuration>().map(FlightDuration::seconds),
            Ok(None)
        );
        // The configuration applies the same rule, with the same meaning of 0.
        let mut cfg = TrajectoryConfig {
            duration: 0.0,
            ..Default::default()
        };
        assert_eq!(Trajectory::from_config(&cfg).expect("ok").1, None);
        cfg.duration = -1.0;
        assert!(matches!(
            Trajectory::from_config(&cfg),
            Err(TrajectoryError::Duration(_))
        ));
        let text = "[trajectory]\nduration = -5\n";
        let e = crate::config::parse(text, Path::new("d.toml")).expect_err("refused");
        assert!(e.to_string().contains("negative"), "{e}");
        let text = "[trajectory]\nduration = nan\n";
        let e = crate::config::parse(text, Path::new("d.toml")).expect_err("refused");
        assert!(e.to_string().contains("not a finite number"), "{e}");
    }

    fn fd_check(traj: &Trajectory, t: f64) {
        let h = 1e-5;
        let (a, b, c) = (traj.sample(t - h), traj.sample(t), traj.sample(t + h));
        assert!(((c.p - a.p) / (2.0 * h) - b.v).norm() < 1e-5, "v at {t}");
        assert!(((c.v - a.v) / (2.0 * h) - b.a).norm() < 1e-4, "a at {t}");
    }

    #[test]
    fn built_in_derivatives_are_consistent() {
        for traj in [
            Trajectory::Paper,
            Trajectory::Circle {
                radius: 2.0,
                period: 10.0,
                altitude: 1.0,
            },
            Trajectory::Figure8 {
                size: 3.0,
                period: 12.0,
                altitude: 0.0,
            },
        ] {
            for t in [0.3, 1.7, 5.0, 13.2] {
                fd_check(&traj, t);
            }
            // Every built-in starts at its origin.
            let p0 = traj.sample(0.0).p;
            assert!(
                p0.xy().norm() < 1e-12
                    && (p0.z == 0.0
                        || matches!(traj, Trajectory::Circle { .. } | Trajectory::Figure8 { .. }))
            );
        }
        let r = Trajectory::Paper.sample(0.0);
        assert!((r.v - Vec3::new(0.0, PI, 2.7)).norm() < 1e-12);
        // The harmonics from one sin_cos agree with Table 2 evaluated directly.
        assert_eq!(0.2 * PI, 2.0 * (0.1 * PI));
        for k in 0..20_000 {
            let t = k as f64 * 0.001_3;
            let (w1, w2) = (0.1 * PI, 0.2 * PI);
            let r = Trajectory::Paper.sample(t);
            let p = Vec3::new(10.0 * (1.0 - (w1 * t).cos()), 5.0 * (w2 * t).sin(), r.p.z);
            let v = Vec3::new(10.0 * w1 * (w1 * t).sin(), 5.0 * w2 * (w2 * t).cos(), r.v.z);
            let a = Vec3::new(
                10.0 * w1 * w1 * (w1 * t).cos(),
                -5.0 * w2 * w2 * (w2 * t).sin(),
                r.a.z,
            );
            assert!((r.p - p).amax() < 1e-13, "p at {t}");
            assert!(
                (r.v - v).amax() < 1e-13 && (r.a - a).amax() < 1e-13,
                "v, a at {t}"
            );
        }
    }

    #[test]
    fn ned_mapping_makes_climbing_negative() {
        let r = Trajectory::Paper.sample_in(5.0, VerticalAxis::ZDown);
        assert!(r.p.z < 0.0 && r.v.z < 0.0);
    }

    #[test]
    fn csv_spline_reproduces_a_cubic_exactly_inside() {
        // p = t^2 is not a natural spline's end condition, so test interior accuracy.
        let mut text = String::from("t,x,y,z\n");
        for k in 0..=40 {
            let t = k as f64 * 0.25;
            text.push_str(&format!("{t},{},{},0\n", (0.5 * t).sin(), t));
        }
        let c = Trajectory::Csv(CsvTrajectory::parse(&text, "mem").expect("parse"));
        let r = c.sample(5.1);
        assert!((r.p.x - (0.5f64 * 5.1).sin()).abs() < 1e-4);
        assert!((r.v.x - 0.5 * (0.5f64 * 5.1).cos()).abs() < 1e-3);
        assert!((r.a.x + 0.25 * (0.5f64 * 5.1).sin()).abs() < 1e-2);
        assert!((r.v.y - 1.0).abs() < 1e-9);
        fd_check(&c, 3.3);
        // Past the end: hold at rest.
        let end = c.sample(100.0);
        assert_eq!(end.v, Vec3::zeros());
    }

    #[test]
    fn csv_errors_name_the_line() {
        let err = CsvTrajectory::parse("t,x,y,z\n0,0,0,0\n1,0,0,0\n1,1,1,1\n", "f.csv")
            .expect_err("dup t");
        assert!(err.to_string().contains("f.csv:4"), "{err}");
        let err = CsvTrajectory::parse("t,x,y\n0,0,0\n", "f.csv").expect_err("no z");
        assert!(err.to_string().contains("x, y, z"), "{err}");
        let err = CsvTrajectory::parse("t,x,y,z\n0,0,0,0\n1,nan,0,0\n", "f.csv").expect_err("nan");
        assert!(err.to_string().contains(":3"), "{err}");
    }

    #[test]
    fn csv_hermite_uses_given_velocities() {
        let text = "t,x,y,z,vx,vy,vz\n0,0,0,0,1,0,0\n1,1,0,0,1,0,0\n2,2,0,0,1,0,0\n";
        let c = CsvTrajectory::parse(text, "mem").expect("parse");
        assert_eq!(c.interpolation(), CsvInterpolation::Hermite);
        let r = Trajectory::Csv(c).sample(1.5);
        assert!((r.p.x - 1.5).abs() < 1e-12 && (r.v.x - 1.0).abs() < 1e-12 && r.a.x.abs() < 1e-12);
    }
}
