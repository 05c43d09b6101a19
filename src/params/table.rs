//! The parameter table: every tunable of the controller and the flight session, declared once
//! with its MAVLink id, configuration key, type, default, range, unit and description.
//!
//! Everything else derives from [`PARAMS`]: the flight defaults ([`super::Settings::flight`]),
//! per-value checks, the configuration-file keys, the persisted parameter file, the
//! parameter-protocol server (index = position in the table, so indices are stable while
//! running) and the parameter reference ([`reference_markdown`], and `docs/parameters.md`
//! from [`super::doc`]).
//!
//! Values travel as `f64` through the typed accessors: integers and booleans as whole numbers,
//! enums as the index of their named value. Two encodings need a note:
//!
//! - Per-axis vectors are grouped `xy` / `z`: writing `*_xy` sets x and y, reading it returns x.
//! - `FXT_OBS_LAM_MAX` stands for an `Option<f64>`: `-1` means no bound (the paper), values in
//!   `[0, 1000]` bound the adaptive gains. Nothing else between is accepted, so a value reads
//!   back exactly as it was written.
//! - `FXT_LIM_TILT` is in degrees (the unit PX4's `MPC_TILTMAX_AIR` uses); the controller
//!   holds radians. Reads round to 1e-9 degree so that a value set in degrees reads back as
//!   set.
//!
//! # Why the flight defaults are what they are
//!
//! The defaults here are the only declaration of the flight preset (the control core keeps
//! only the paper's preset and its own invariants, see [`crate::control::config`]).
//!
//! - Observer: the Kalman disturbance observer flies by default (see
//!   `control::observer::KalmanObserver` for why); the AFXDO gains stay tuned for
//!   `--scheme afxdo-adp`. Tuned for 30-250 Hz estimate rates (see `docs/control-law.md`):
//!   at 50 Hz the exact-sign law chatters by (k2 + lambda2) dt per step, so `k2` is
//!   halved to 5 (still above the paper disturbance's rate of change, 3.5 m/s^3), a thin
//!   boundary layer (`eps` 0.003) removes most of the remaining chatter, and the gains are
//!   bounded tightly (`lambda_max` 0.01): in discrete time lambda1 h~ opens a dead zone of
//!   width about lambda1 r in which Delta^ stops correcting, so their printed growth
//!   (mu > 0) widens the estimation error over time (flight sim, 6-20 s: 0.11 m/s^2 max
//!   error with the bound at 0.1, 0.02 at 0.01, at 1 kHz).
//! - Critic: the per-axis quadratic basis, the decoupled error system's value function with
//!   nine weights instead of 21 (the same closed loop warm-started: `fxtrack sim --preset
//!   flight`, J 51.740 either way), at a fraction of the step cost; warm-started at the
//!   Riccati solution.
//! - Feedforward `pd`; the PID baseline low-passes its velocity-error derivative at 5 Hz, as
//!   PX4 does (`MPC_VELD_LP`), so that it is compared fairly under noise.

use std::fmt;

use toml::de::DeValue;

use crate::control::config::{BasisKind, Feedforward, LawKind, LearnerKind, ObserverKind};
use crate::flight_settings::{DivergenceAction, EndAction};

use super::Settings;

/// The type of a parameter and how its `f64` value is to be read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamKind {
    /// A real number; MAVLink `REAL32`.
    Real,
    /// A whole number; MAVLink `INT32`.
    Int,
    /// `0` (false) or `1` (true); MAVLink `INT32`.
    Bool,
    /// One of the named values, carried as its index; MAVLink `INT32`.
    Enum(&'static [&'static str]),
}

impl ParamKind {
    /// The short name used in the reference and in error messages.
    pub fn name(self) -> &'static str {
        match self {
            ParamKind::Real => "REAL32",
            ParamKind::Int => "INT32",
            ParamKind::Bool => "bool",
            ParamKind::Enum(_) => "enum",
        }
    }

    /// True for the kinds MAVLink carries as `INT32`.
    pub fn is_integer(self) -> bool {
        !matches!(self, ParamKind::Real)
    }
}

/// One parameter.
#[derive(Clone, Copy)]
pub struct ParamDef {
    /// MAVLink id: `FXT_` prefix, at most 16 ASCII bytes, unique.
    pub id: &'static str,
    /// Configuration-file key, `section.name`, unique.
    pub key: &'static str,
    /// Type.
    pub kind: ParamKind,
    /// Default (the flight preset), in the parameter's unit.
    pub default: f64,
    /// Smallest accepted value, inclusive.
    pub min: f64,
    /// Largest accepted value, inclusive.
    pub max: f64,
    /// A value outside `[min, max]` that is accepted as well and switches the feature off,
    /// with its meaning.
    pub off: Option<(f64, &'static str)>,
    /// Unit, empty when dimensionless.
    pub unit: &'static str,
    /// One-line description.
    pub description: &'static str,
    /// A structural choice (law, observer, learner, basis, feedforward structure...): may
    /// change only while fxtrack is not in control of the vehicle.
    pub structural: bool,
    /// Reads the value from settings, in the parameter's unit.
    pub read: fn(&Settings) -> f64,
    /// Writes a value that passed [`ParamDef::check`].
    pub write: fn(&mut Settings, f64),
}

impl fmt::Debug for ParamDef {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ParamDef")
            .field("id", &self.id)
            .field("key", &self.key)
            .finish_non_exhaustive()
    }
}

/// Why a value is not acceptable for a parameter (the parameter's type and range only; the
/// combination is checked by [`super::Settings::validate`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ValueError {
    /// NaN or infinite.
    NotFinite,
    /// An integer, boolean or enum parameter given a fractional value.
    NotInteger(f64),
    /// Below the minimum.
    BelowMin(f64, f64),
    /// Above the maximum.
    AboveMax(f64, f64),
    /// Not the index of a named value.
    NotAnOption(f64, &'static [&'static str]),
    /// A boolean given something other than 0 or 1.
    NotABool(f64),
}

impl fmt::Display for ValueError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            ValueError::NotFinite => write!(f, "not a finite number"),
            ValueError::NotInteger(v) => write!(f, "{} is not an integer", fmt_num(v)),
            ValueError::BelowMin(v, min) => write!(f, "{} < min {}", fmt_num(v), fmt_num(min)),
            ValueError::AboveMax(v, max) => write!(f, "{} > max {}", fmt_num(v), fmt_num(max)),
            ValueError::NotAnOption(v, names) => {
                write!(
                    f,
                    "{} is not 0..{}",
                    fmt_num(v),
                    names.len().saturating_sub(1)
                )
            }
            ValueError::NotABool(v) => write!(f, "{} is not 0 or 1", fmt_num(v)),
        }
    }
}

impl std::error::Error for ValueError {}

impl ParamDef {
    /// Checks a value against the type and range of this parameter.
    pub fn check(&self, value: f64) -> Result<(), ValueError> {
        if !value.is_finite() {
            return Err(ValueError::NotFinite);
        }
        if self.kind.is_integer() && value.fract() != 0.0 {
            return Err(ValueError::NotInteger(value));
        }
        match self.kind {
            ParamKind::Bool if value != 0.0 && value != 1.0 => {
                return Err(ValueError::NotABool(value));
            }
            ParamKind::Enum(names) if value < 0.0 || value >= names.len() as f64 => {
                return Err(ValueError::NotAnOption(value, names));
            }
            _ => {}
        }
        if self.off.is_some_and(|(off, _)| off == value) {
            return Ok(());
        }
        if value < self.min {
            Err(ValueError::BelowMin(value, self.min))
        } else if value > self.max {
            Err(ValueError::AboveMax(value, self.max))
        } else {
            Ok(())
        }
    }

    /// The allowed values in words, with the unit: `0 to 1000 1/s`, `-1 (no bound) or 0 to
    /// 1000`, `one of none, afxdo, fido, eso`.
    pub fn allowed(&self) -> String {
        match self.kind {
            ParamKind::Enum(names) => format!("one of {}", names.join(", ")),
            ParamKind::Bool => "true or false".to_owned(),
            ParamKind::Real | ParamKind::Int => {
                let mut s = String::new();
                if let Some((off, meaning)) = self.off {
                    s.push_str(&format!("{} ({meaning}) or ", fmt_num(off)));
                }
                s.push_str(&format!("{} to {}", fmt_num(self.min), fmt_num(self.max)));
                if !self.unit.is_empty() {
                    s.push(' ');
                    s.push_str(self.unit);
                }
                s
            }
        }
    }

    /// The value as people read it: the name of an enum value, `true`/`false`, or the
    /// number (12 significant digits).
    pub fn display(&self, value: f64) -> String {
        match self.kind {
            ParamKind::Enum(names) => enum_name(names, value)
                .map(str::to_owned)
                .unwrap_or_else(|| fmt_num(value)),
            ParamKind::Bool => (value != 0.0).to_string(),
            ParamKind::Real | ParamKind::Int => fmt_num(value),
        }
    }

    /// The value as a TOML literal that parses back to exactly `value`: a quoted name for
    /// enums, `true`/`false`, an integer, or a float that always has a `.` or an exponent.
    pub fn toml_literal(&self, value: f64) -> String {
        match self.kind {
            ParamKind::Enum(names) => match enum_name(names, value) {
                Some(name) => format!("\"{name}\""),
                None => fmt_num(value),
            },
            ParamKind::Bool => (value != 0.0).to_string(),
            // Checked values are whole and within i32, so the cast is exact.
            ParamKind::Int => format!("{}", value as i64),
            // `Debug` prints the shortest text that round-trips and always marks a float
            // (`1.0`, `1e-5`), which is valid TOML for every finite value.
            ParamKind::Real => format!("{value:?}"),
        }
    }

    /// Parses text typed by a person (the `fxtrack params set` command): a number, an enum
    /// name, or `true`/`false`/`on`/`off` for booleans. The result still needs
    /// [`ParamDef::check`].
    pub fn parse_text(&self, text: &str) -> Option<f64> {
        let text = text.trim();
        match self.kind {
            ParamKind::Enum(names) => names
                .iter()
                .position(|n| n.eq_ignore_ascii_case(text))
                .map(|i| i as f64)
                .or_else(|| text.parse::<f64>().ok()),
            ParamKind::Bool => match text.to_ascii_lowercase().as_str() {
                "true" | "on" | "yes" => Some(1.0),
                "false" | "off" | "no" => Some(0.0),
                other => other.parse::<f64>().ok(),
            },
            ParamKind::Real | ParamKind::Int => text.parse::<f64>().ok(),
        }
    }

    /// The section of the configuration key (`observer` for `observer.k1`).
    pub fn section(&self) -> &'static str {
        self.key.split_once('.').map_or(self.key, |(s, _)| s)
    }

    /// The name of the configuration key within its section (`k1` for `observer.k1`).
    pub fn name(&self) -> &'static str {
        self.key.split_once('.').map_or(self.key, |(_, n)| n)
    }
}

/// Why a TOML value does not fit a parameter.
#[derive(Debug, Clone, PartialEq)]
pub enum TomlValueError {
    /// The TOML type does not match the parameter's type.
    WrongType {
        /// What the parameter takes, in words.
        expected: &'static str,
        /// The TOML type found.
        found: &'static str,
    },
    /// A string that is not one of the enum's names.
    UnknownName(String),
    /// The right type, but outside the parameter's range.
    Value(ValueError),
}

impl fmt::Display for TomlValueError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TomlValueError::WrongType { expected, found } => {
                write!(f, "must be {expected}, found {found}")
            }
            TomlValueError::UnknownName(name) => write!(f, "\"{name}\" is not a known value"),
            TomlValueError::Value(e) => e.fmt(f),
        }
    }
}

impl std::error::Error for TomlValueError {}

impl ParamDef {
    /// What a TOML value for this parameter must be, in words.
    pub fn expected(&self) -> &'static str {
        match self.kind {
            ParamKind::Real => "a number",
            ParamKind::Int => "an integer",
            ParamKind::Bool => "true or false",
            ParamKind::Enum(_) => "a string",
        }
    }

    /// Reads and checks a TOML value: a float or integer for reals, an integer for
    /// integers, a boolean, or one of the names (as a string) for enums.
    pub fn from_toml(&self, value: &DeValue<'_>) -> Result<f64, TomlValueError> {
        let wrong = || TomlValueError::WrongType {
            expected: self.expected(),
            found: value.type_str(),
        };
        let v = match (self.kind, value) {
            (ParamKind::Real, DeValue::Float(f)) => {
                // Parsing text the TOML parser accepted as a float cannot fail except for
                // `nan`/`inf` spellings Rust shares; keep NaN so the check reports it.
                f.as_str().parse::<f64>().unwrap_or(f64::NAN)
            }
            (ParamKind::Real | ParamKind::Int, DeValue::Integer(i)) => {
                match i64::from_str_radix(i.as_str(), i.radix()) {
                    Ok(n) => n as f64,
                    // Beyond i64 and so beyond every range: keep the magnitude for the
                    // message when it is decimal.
                    Err(_) if i.radix() == 10 => i.as_str().parse().unwrap_or(f64::INFINITY),
                    Err(_) => f64::INFINITY,
                }
            }
            (ParamKind::Bool, DeValue::Boolean(b)) => flag(*b),
            (ParamKind::Enum(names), DeValue::String(s)) => names
                .iter()
                .position(|n| *n == s.as_ref())
                .map(|i| i as f64)
                .ok_or_else(|| TomlValueError::UnknownName(s.to_string()))?,
            _ => return Err(wrong()),
        };
        self.check(v).map_err(TomlValueError::Value)?;
        Ok(v)
    }
}

/// The name of an enum value from its index.
fn enum_name(names: &'static [&'static str], value: f64) -> Option<&'static str> {
    if value.fract() != 0.0 || value < 0.0 {
        return None;
    }
    names.get(value as usize).copied()
}

/// A number for people: at most 12 significant digits, no exponent for ordinary magnitudes,
/// so that `45.00000000000001` prints as `45` and `1e-5` as `0.00001`.
pub fn fmt_num(value: f64) -> String {
    if !value.is_finite() {
        return value.to_string();
    }
    let rounded: f64 = format!("{value:.11e}").parse().unwrap_or(value);
    // `-0` would only confuse.
    if rounded == 0.0 {
        return "0".to_owned();
    }
    rounded.to_string()
}

/// The number of parameters, `count` of every PARAM_VALUE.
pub const COUNT: usize = PARAMS.len();

/// Looks a parameter up by MAVLink id (exact, case-sensitive as on the wire).
pub fn by_id(id: &str) -> Option<(usize, &'static ParamDef)> {
    PARAMS.iter().enumerate().find(|(_, d)| d.id == id)
}

/// Looks a parameter up by configuration key (`observer.k1`).
pub fn by_key(key: &str) -> Option<(usize, &'static ParamDef)> {
    PARAMS.iter().enumerate().find(|(_, d)| d.key == key)
}

/// Looks a parameter up by id (ignoring ASCII case) or configuration key, for people typing.
pub fn lookup(name: &str) -> Option<(usize, &'static ParamDef)> {
    PARAMS
        .iter()
        .enumerate()
        .find(|(_, d)| d.id.eq_ignore_ascii_case(name) || d.key == name)
}

// Enum parameters: the names (the wire index is the position) and the values in the same
// order; `choice!` checks at compile time that the two lists have the same length.
const LAWS: &[&str] = &["adp", "pid"];
const LAW_VALUES: &[LawKind] = &[LawKind::Adp, LawKind::Pid];
const FEEDFORWARDS: &[&str] = &["literal", "pd"];
const FEEDFORWARD_VALUES: &[Feedforward] = &[Feedforward::Literal, Feedforward::Pd];
const OBSERVERS: &[&str] = &["none", "afxdo", "fido", "eso", "kf"];
const OBSERVER_VALUES: &[ObserverKind] = &[
    ObserverKind::None,
    ObserverKind::Afxdo,
    ObserverKind::Fido,
    ObserverKind::Eso,
    ObserverKind::Kalman,
];
const LEARNERS: &[&str] = &["none", "vlr", "frl", "adp2"];
const LEARNER_VALUES: &[LearnerKind] = &[
    LearnerKind::None,
    LearnerKind::Vlr,
    LearnerKind::Frl,
    LearnerKind::Adp2,
];
const BASES: &[&str] = &["gaussian", "quadratic", "quadratic-axis"];
const BASIS_VALUES: &[BasisKind] = &[
    BasisKind::Gaussian,
    BasisKind::Quadratic,
    BasisKind::QuadraticAxis,
];
const END_ACTIONS: &[&str] = &["hold", "land"];
const END_ACTION_VALUES: &[EndAction] = &[EndAction::Hold, EndAction::Land];
const DIVERGENCE_ACTIONS: &[&str] = &["hold", "pid"];
const DIVERGENCE_ACTION_VALUES: &[DivergenceAction] =
    &[DivergenceAction::Hold, DivergenceAction::Pid];

/// The wire index of `value`: its position in `values` (every value is listed).
fn index_of<T: PartialEq>(values: &[T], value: T) -> f64 {
    values.iter().position(|v| *v == value).unwrap_or(0) as f64
}

/// The value at wire index `index` (truncated, as the integer it was sent as), if any.
fn value_at<T: Copy>(values: &[T], index: f64) -> Option<T> {
    usize::try_from(index as i64)
        .ok()
        .and_then(|i| values.get(i))
        .copied()
}

const fn flag(v: bool) -> f64 {
    if v { 1.0 } else { 0.0 }
}

/// The sentinel of `FXT_OBS_LAM_MAX` for "no bound".
const LAMBDA_UNBOUNDED: f64 = -1.0;

/// Degrees as set, from the radians the controller holds (see the module docs).
fn tilt_deg(rad: f64) -> f64 {
    (rad.to_degrees() * 1e9).round() / 1e9
}

/// A real parameter mapped onto one `f64` field.
macro_rules! real {
    ($id:literal, $key:literal, $default:expr, $min:expr, $max:expr, $unit:literal,
     $desc:literal, $($field:ident).+) => {
        ParamDef {
            id: $id,
            key: $key,
            kind: ParamKind::Real,
            default: $default,
            min: $min,
            max: $max,
            off: None,
            unit: $unit,
            description: $desc,
            structural: false,
            read: |s| s.$($field).+,
            write: |s, v| s.$($field).+ = v,
        }
    };
}

/// A real parameter mapped onto the x and y entries of a `Vec3` field.
macro_rules! real_xy {
    ($id:literal, $key:literal, $default:expr, $min:expr, $max:expr, $unit:literal,
     $desc:literal, $($field:ident).+) => {
        ParamDef {
            id: $id,
            key: $key,
            kind: ParamKind::Real,
            default: $default,
            min: $min,
            max: $max,
            off: None,
            unit: $unit,
            description: $desc,
            structural: false,
            read: |s| s.$($field).+[0],
            write: |s, v| {
                s.$($field).+[0] = v;
                s.$($field).+[1] = v;
            },
        }
    };
}

/// A real parameter mapped onto one entry of a vector field.
macro_rules! real_at {
    ($id:literal, $key:literal, $default:expr, $min:expr, $max:expr, $unit:literal,
     $desc:literal, $($field:ident).+ [$i:literal]) => {
        ParamDef {
            id: $id,
            key: $key,
            kind: ParamKind::Real,
            default: $default,
            min: $min,
            max: $max,
            off: None,
            unit: $unit,
            description: $desc,
            structural: false,
            read: |s| s.$($field).+[$i],
            write: |s, v| s.$($field).+[$i] = v,
        }
    };
}

/// A boolean parameter.
macro_rules! boolean {
    ($id:literal, $key:literal, $default:expr, $structural:expr, $desc:literal,
     $($field:ident).+) => {
        ParamDef {
            id: $id,
            key: $key,
            kind: ParamKind::Bool,
            default: flag($default),
            min: 0.0,
            max: 1.0,
            off: None,
            unit: "",
            description: $desc,
            structural: $structural,
            read: |s| flag(s.$($field).+),
            write: |s, v| s.$($field).+ = v != 0.0,
        }
    };
}

/// An integer parameter mapped onto a `u32` field.
macro_rules! count {
    ($id:literal, $key:literal, $default:expr, $min:expr, $max:expr, $desc:literal,
     $($field:ident).+) => {
        ParamDef {
            id: $id,
            key: $key,
            kind: ParamKind::Int,
            default: $default,
            min: $min,
            max: $max,
            off: None,
            unit: "",
            description: $desc,
            structural: false,
            read: |s| f64::from(s.$($field).+),
            // Checked values are whole and within [min, max] (>= 1), so the cast is exact.
            write: |s, v| s.$($field).+ = v as u32,
        }
    };
}

/// An enum parameter with its index conversions.
macro_rules! choice {
    ($id:literal, $key:literal, $names:expr, $default:expr, $structural:expr, $desc:literal,
     $values:expr, $($field:ident).+) => {
        ParamDef {
            id: $id,
            key: $key,
            kind: ParamKind::Enum($names),
            default: $default,
            min: 0.0,
            max: {
                assert!($names.len() == $values.len(), "one value per name");
                ($names.len() - 1) as f64
            },
            off: None,
            unit: "",
            description: $desc,
            structural: $structural,
            read: |s| index_of($values, s.$($field).+),
            write: |s, v| {
                // An unchecked index leaves the value alone rather than inventing one.
                if let Some(k) = value_at($values, v) {
                    s.$($field).+ = k;
                }
            },
        }
    };
}

/// Every parameter, in protocol index order. Append only, never reorder: the index is part of
/// the protocol and of saved ground-station parameter files.
pub static PARAMS: [ParamDef; 92] = [
    // controller
    choice!(
        "FXT_LAW",
        "controller.law",
        LAWS,
        0.0,
        true,
        "Control law: adp = feedforward + observer + critic (the paper), pid = PX4-style cascade",
        LAW_VALUES,
        controller.law
    ),
    // feedforward
    choice!(
        "FXT_FF_STRUCT",
        "feedforward.structure",
        FEEDFORWARDS,
        1.0,
        true,
        "Feedforward: literal = Sec. 3.1 as printed (no position feedback), pd = with K_p e_p",
        FEEDFORWARD_VALUES,
        controller.feedforward.structure
    ),
    real_xy!(
        "FXT_FF_KP_XY",
        "feedforward.kp_xy",
        1.0,
        0.0,
        100.0,
        "1/s^2",
        "Position gain K_p on x and y (> 0 for pd)",
        controller.feedforward.kp
    ),
    real_at!(
        "FXT_FF_KP_Z",
        "feedforward.kp_z",
        1.0,
        0.0,
        100.0,
        "1/s^2",
        "Position gain K_p on z (> 0 for pd)",
        controller.feedforward.kp[2]
    ),
    real_xy!(
        "FXT_FF_KV_XY",
        "feedforward.kv_xy",
        1.0,
        0.0,
        100.0,
        "1/s",
        "Velocity gain K_v on x and y (> 0 for pd)",
        controller.feedforward.kv
    ),
    real_at!(
        "FXT_FF_KV_Z",
        "feedforward.kv_z",
        1.0,
        0.0,
        100.0,
        "1/s",
        "Velocity gain K_v on z (> 0 for pd)",
        controller.feedforward.kv[2]
    ),
    // observer
    choice!(
        "FXT_OBS_KIND",
        "observer.kind",
        OBSERVERS,
        4.0,
        true,
        "Disturbance observer: none, afxdo (eq. 10-11), fido (finite-time), eso (linear), kf (Kalman)",
        OBSERVER_VALUES,
        controller.observer.kind
    ),
    real!(
        "FXT_OBS_ALPHA",
        "observer.alpha",
        2.0,
        1.001,
        10.0,
        "",
        "Exponent alpha (> 1) used while |e~| > 1 (eq. 10)",
        controller.observer.alpha
    ),
    real!(
        "FXT_OBS_BETA",
        "observer.beta",
        5.0 / 11.0,
        0.001,
        0.499,
        "",
        "Exponent beta in (0, 1/2) used while |e~| < 1 (eq. 10); the gain laws use |e~|^(1-2 beta)",
        controller.observer.beta
    ),
    real!(
        "FXT_OBS_K1",
        "observer.k1",
        10.0,
        0.0,
        1000.0,
        "",
        "Gain k1 of the error-estimate law (eq. 10)",
        controller.observer.k1
    ),
    real!(
        "FXT_OBS_K2",
        "observer.k2",
        5.0,
        0.0,
        1000.0,
        "",
        "Gain k2 of the disturbance-estimate law (eq. 10)",
        controller.observer.k2
    ),
    real!(
        "FXT_OBS_L1",
        "observer.l1",
        0.01,
        0.0,
        100.0,
        "",
        "Adaptation rate l1 of lambda1 (eq. 11)",
        controller.observer.l1
    ),
    real!(
        "FXT_OBS_L2",
        "observer.l2",
        0.01,
        0.0,
        100.0,
        "",
        "Adaptation rate l2 of lambda2 (eq. 11)",
        controller.observer.l2
    ),
    real!(
        "FXT_OBS_MU1",
        "observer.mu1",
        0.001,
        0.0,
        10.0,
        "1/s",
        "Constant growth mu1 of lambda1 (eq. 11)",
        controller.observer.mu1
    ),
    real!(
        "FXT_OBS_MU2",
        "observer.mu2",
        0.001,
        0.0,
        10.0,
        "1/s",
        "Constant growth mu2 of lambda2 (eq. 11)",
        controller.observer.mu2
    ),
    real!(
        "FXT_OBS_R",
        "observer.r",
        1.0,
        0.001,
        100.0,
        "",
        "Amplitude r of h~ = r sign(e~)",
        controller.observer.r
    ),
    real!(
        "FXT_OBS_EPS",
        "observer.eps",
        0.003,
        0.0,
        10.0,
        "m, m/s",
        "Boundary layer: sign(s) becomes sat(s/eps); 0 = exact sign (the paper)",
        controller.observer.eps
    ),
    ParamDef {
        id: "FXT_OBS_LAM_MAX",
        key: "observer.lambda_max",
        kind: ParamKind::Real,
        default: 0.01,
        min: 0.0,
        max: 1000.0,
        off: Some((LAMBDA_UNBOUNDED, "no bound")),
        unit: "",
        description: "Upper bound on lambda1 and lambda2; -1 lets them grow as printed (the paper)",
        structural: false,
        read: |s| s.controller.observer.lambda_max.unwrap_or(LAMBDA_UNBOUNDED),
        write: |s, v| {
            s.controller.observer.lambda_max = if v == LAMBDA_UNBOUNDED { None } else { Some(v) }
        },
    },
    real!(
        "FXT_OBS_DHAT0",
        "observer.dhat0",
        0.0,
        -50.0,
        50.0,
        "m/s^2",
        "Initial disturbance estimate on the velocity rows",
        controller.observer.dhat0
    ),
    real!(
        "FXT_OBS_ESO_W0",
        "observer.eso_w0",
        8.0,
        0.1,
        200.0,
        "rad/s",
        "Bandwidth w0 of the extended-state observer",
        controller.observer.eso_w0
    ),
    real!(
        "FXT_KF_POS_SD",
        "observer.kf_pos_sd",
        0.02,
        0.0001,
        10.0,
        "m",
        "Kalman observer: noise (std dev) of the position estimate it is fed",
        controller.observer.kf_pos_sd
    ),
    real!(
        "FXT_KF_VEL_SD",
        "observer.kf_vel_sd",
        0.05,
        0.0001,
        10.0,
        "m/s",
        "Kalman observer: noise (std dev) of the velocity estimate it is fed",
        controller.observer.kf_vel_sd
    ),
    real!(
        "FXT_KF_JERK_PSD",
        "observer.kf_jerk_psd",
        30.0,
        0.001,
        1.0e7,
        "m^2/s^5",
        "Kalman observer: intensity of the noise driving the disturbance rate (larger = faster, noisier)",
        controller.observer.kf_jerk_psd
    ),
    real!(
        "FXT_KF_DELAY",
        "observer.kf_delay",
        0.0,
        0.0,
        0.5,
        "s",
        "Kalman observer: age of the estimate on arrival (the estimator's latency), undone by prediction",
        controller.observer.kf_delay
    ),
    real!(
        "FXT_KF_ACT_LAG",
        "observer.kf_act_lag",
        0.1,
        0.0,
        2.0,
        "s",
        "Kalman observer: time constant of the vehicle's response to a setpoint (first order)",
        controller.observer.kf_act_lag
    ),
    real!(
        "FXT_KF_ACT_DELAY",
        "observer.kf_act_delay",
        0.0,
        0.0,
        0.5,
        "s",
        "Kalman observer: horizontal dead time from setpoint to response (link, autopilot loops); the reference is previewed by it",
        controller.observer.kf_act_delay
    ),
    real!(
        "FXT_KF_ACT_DLY_Z",
        "observer.kf_act_delay_z",
        0.0,
        0.0,
        0.5,
        "s",
        "Kalman observer: vertical dead time from setpoint to response (FXT_KF_ACT_DELAY's, for thrust)",
        controller.observer.kf_act_delay_z
    ),
    boolean!(
        "FXT_KF_LEAD",
        "observer.kf_lead",
        true,
        false,
        "Kalman observer: lead the command by the actuation lag times its smooth parts' rate",
        controller.observer.kf_lead
    ),
    real!(
        "FXT_KF_SLEW",
        "observer.kf_slew",
        8.0,
        0.0,
        1000.0,
        "m/s^3",
        "Kalman observer: largest rate of the disturbance estimate the law uses; 0 = unlimited",
        controller.observer.kf_slew
    ),
    real!(
        "FXT_KF_VB_SD",
        "observer.kf_vb_sd",
        0.05,
        0.0,
        10.0,
        "m/s",
        "Kalman observer: wandering (Gauss-Markov) error of the velocity estimate; 0 = white only",
        controller.observer.kf_vb_sd
    ),
    real!(
        "FXT_KF_VB_TAU",
        "observer.kf_vb_tau",
        1.0,
        0.01,
        100.0,
        "s",
        "Kalman observer: correlation time of that velocity error",
        controller.observer.kf_vb_tau
    ),
    boolean!(
        "FXT_KF_ADAPT",
        "observer.kf_adapt",
        true,
        false,
        "Kalman observer: adapt the noise model to the estimate's inconsistency (FXT_KN_* when inconsistent)",
        controller.observer.kf_adapt
    ),
    real!(
        "FXT_KN_JERK_PSD",
        "observer.kn_jerk_psd",
        0.1,
        0.001,
        1.0e7,
        "m^2/s^5",
        "Noisy-estimate model: FXT_KF_JERK_PSD for an inconsistent estimate",
        controller.observer.kn_jerk_psd
    ),
    real!(
        "FXT_KN_POS_SD",
        "observer.kn_pos_sd",
        0.05,
        0.0001,
        10.0,
        "m",
        "Noisy-estimate model: FXT_KF_POS_SD for an inconsistent estimate",
        controller.observer.kn_pos_sd
    ),
    real!(
        "FXT_KN_VEL_SD",
        "observer.kn_vel_sd",
        0.1,
        0.0001,
        10.0,
        "m/s",
        "Noisy-estimate model: FXT_KF_VEL_SD for an inconsistent estimate",
        controller.observer.kn_vel_sd
    ),
    real!(
        "FXT_KN_VB_SD",
        "observer.kn_vb_sd",
        0.2,
        0.0,
        10.0,
        "m/s",
        "Noisy-estimate model: FXT_KF_VB_SD for an inconsistent estimate",
        controller.observer.kn_vb_sd
    ),
    real!(
        "FXT_KN_VB_TAU",
        "observer.kn_vb_tau",
        20.0,
        0.01,
        100.0,
        "s",
        "Noisy-estimate model: FXT_KF_VB_TAU for an inconsistent estimate",
        controller.observer.kn_vb_tau
    ),
    // critic
    choice!(
        "FXT_ADP_LEARNER",
        "critic.learner",
        LEARNERS,
        1.0,
        true,
        "Critic learning law: none, vlr (eq. 30), frl (fixed rate), adp2 (actor-critic)",
        LEARNER_VALUES,
        controller.critic.learner
    ),
    choice!(
        "FXT_ADP_BASIS",
        "critic.basis",
        BASES,
        2.0,
        true,
        "Critic basis: gaussian (15 terms, eq. 50), quadratic (21 monomials) or quadratic-axis (3 per axis, learned per axis)",
        BASIS_VALUES,
        controller.critic.basis
    ),
    real_xy!(
        "FXT_ADP_Q_PXY",
        "critic.q_pos_xy",
        1.0,
        0.001,
        1000.0,
        "",
        "State weight Q on the x and y position errors",
        controller.critic.q
    ),
    real_at!(
        "FXT_ADP_Q_PZ",
        "critic.q_pos_z",
        1.0,
        0.001,
        1000.0,
        "",
        "State weight Q on the z position error",
        controller.critic.q[2]
    ),
    ParamDef {
        id: "FXT_ADP_Q_VXY",
        key: "critic.q_vel_xy",
        kind: ParamKind::Real,
        default: 1.0,
        min: 0.001,
        max: 1000.0,
        off: None,
        unit: "",
        description: "State weight Q on the x and y velocity errors",
        structural: false,
        read: |s| s.controller.critic.q[3],
        write: |s, v| {
            s.controller.critic.q[3] = v;
            s.controller.critic.q[4] = v;
        },
    },
    real_at!(
        "FXT_ADP_Q_VZ",
        "critic.q_vel_z",
        1.0,
        0.001,
        1000.0,
        "",
        "State weight Q on the z velocity error",
        controller.critic.q[5]
    ),
    real_xy!(
        "FXT_ADP_R_XY",
        "critic.r_xy",
        1.0,
        0.001,
        1000.0,
        "",
        "Input weight R on x and y",
        controller.critic.r
    ),
    real_at!(
        "FXT_ADP_R_Z",
        "critic.r_z",
        1.0,
        0.001,
        1000.0,
        "",
        "Input weight R on z",
        controller.critic.r[2]
    ),
    real!(
        "FXT_ADP_Y0",
        "critic.y0",
        5.0,
        0.0,
        1000.0,
        "",
        "Base learning rate Y0 (paper: 100 with the gaussian basis)",
        controller.critic.y0
    ),
    real!(
        "FXT_ADP_DELTA",
        "critic.delta",
        2.1,
        0.01,
        100.0,
        "",
        "Width delta of the variable learning rate Y0 exp(-|e|^2/delta^2)",
        controller.critic.delta
    ),
    real!(
        "FXT_ADP_C",
        "critic.c",
        1.0,
        0.001,
        100.0,
        "1/s",
        "Forgetting rate c of the M, N filters (eq. 29)",
        controller.critic.c
    ),
    ParamDef {
        structural: true,
        ..real!(
            "FXT_ADP_G_WIDTH",
            "critic.gauss_width",
            5.0,
            0.01,
            100.0,
            "",
            "Width q of the gaussian basis (eq. 50)",
            controller.critic.gauss_width
        )
    },
    ParamDef {
        structural: true,
        ..real!(
            "FXT_ADP_G_SPAN",
            "critic.gauss_span",
            5.0,
            0.0,
            100.0,
            "",
            "Gaussian centres span [-span, span] on the cube diagonal (eq. 50)",
            controller.critic.gauss_span
        )
    },
    boolean!(
        "FXT_ADP_WARM",
        "critic.warm_start",
        true,
        true,
        "Start the quadratic critic at the Riccati solution instead of W = 0",
        controller.critic.warm_start
    ),
    real!(
        "FXT_ADP2_YA",
        "critic.adp2_ya",
        100.0,
        0.0,
        10000.0,
        "",
        "ADP2 actor rate Ya",
        controller.critic.adp2_ya
    ),
    real!(
        "FXT_ADP2_YC",
        "critic.adp2_yc",
        10.0,
        0.0,
        10000.0,
        "",
        "ADP2 critic rate Yc",
        controller.critic.adp2_yc
    ),
    real!(
        "FXT_ADP_W_MAX",
        "critic.w_max",
        1000.0,
        1.0,
        1e9,
        "",
        "Largest allowed |W| entry (a last-resort clip of the weight update)",
        controller.critic.w_max
    ),
    // pid
    real_xy!(
        "FXT_PID_P_XY",
        "pid.kp_pos_xy",
        0.95,
        0.0,
        20.0,
        "1/s",
        "Position P gain on x and y (MPC_XY_P)",
        controller.pid.kp_pos
    ),
    real_at!(
        "FXT_PID_P_Z",
        "pid.kp_pos_z",
        1.0,
        0.0,
        20.0,
        "1/s",
        "Position P gain on z (MPC_Z_P)",
        controller.pid.kp_pos[2]
    ),
    real_xy!(
        "FXT_PID_VP_XY",
        "pid.kp_vel_xy",
        1.8,
        0.0,
        50.0,
        "1/s",
        "Velocity P gain on x and y (MPC_XY_VEL_P_ACC)",
        controller.pid.kp_vel
    ),
    real_at!(
        "FXT_PID_VP_Z",
        "pid.kp_vel_z",
        4.0,
        0.0,
        50.0,
        "1/s",
        "Velocity P gain on z (MPC_Z_VEL_P_ACC)",
        controller.pid.kp_vel[2]
    ),
    real_xy!(
        "FXT_PID_VI_XY",
        "pid.ki_vel_xy",
        0.4,
        0.0,
        50.0,
        "1/s^2",
        "Velocity I gain on x and y (MPC_XY_VEL_I_ACC)",
        controller.pid.ki_vel
    ),
    real_at!(
        "FXT_PID_VI_Z",
        "pid.ki_vel_z",
        2.0,
        0.0,
        50.0,
        "1/s^2",
        "Velocity I gain on z (MPC_Z_VEL_I_ACC)",
        controller.pid.ki_vel[2]
    ),
    real_xy!(
        "FXT_PID_VD_XY",
        "pid.kd_vel_xy",
        0.2,
        0.0,
        10.0,
        "",
        "Velocity D gain on x and y (MPC_XY_VEL_D_ACC)",
        controller.pid.kd_vel
    ),
    real_at!(
        "FXT_PID_VD_Z",
        "pid.kd_vel_z",
        0.0,
        0.0,
        10.0,
        "",
        "Velocity D gain on z (MPC_Z_VEL_D_ACC)",
        controller.pid.kd_vel[2]
    ),
    real!(
        "FXT_PID_INT_MAX",
        "pid.int_max",
        5.0,
        0.0,
        50.0,
        "m/s^2",
        "Bound on each velocity integrator state (anti-windup)",
        controller.pid.int_max
    ),
    real!(
        "FXT_PID_D_CUT",
        "pid.d_cutoff_hz",
        5.0,
        0.0,
        500.0,
        "Hz",
        "Cut-off of the derivative filter (PX4 MPC_VELD_LP: 5 Hz); 0 = unfiltered",
        controller.pid.d_cutoff_hz
    ),
    // limits
    boolean!(
        "FXT_LIM_EN",
        "limits.enabled",
        true,
        false,
        "Apply the output limits below (off only in the paper scenario)",
        controller.limits.enabled
    ),
    real!(
        "FXT_LIM_A_H",
        "limits.a_h_max",
        8.0,
        0.1,
        30.0,
        "m/s^2",
        "Largest horizontal acceleration command",
        controller.limits.a_h_max
    ),
    real!(
        "FXT_LIM_A_UP",
        "limits.a_up_max",
        4.0,
        0.1,
        30.0,
        "m/s^2",
        "Largest upward acceleration command",
        controller.limits.a_up_max
    ),
    real!(
        "FXT_LIM_A_DOWN",
        "limits.a_down_max",
        4.0,
        0.1,
        20.0,
        "m/s^2",
        "Largest downward acceleration command (must stay below gravity)",
        controller.limits.a_down_max
    ),
    ParamDef {
        id: "FXT_LIM_TILT",
        key: "limits.tilt_max_deg",
        kind: ParamKind::Real,
        default: 45.0,
        min: 1.0,
        max: 89.0,
        off: None,
        unit: "deg",
        description: "Largest tilt of the thrust vector (like MPC_TILTMAX_AIR)",
        structural: false,
        read: |s| tilt_deg(s.controller.limits.tilt_max),
        write: |s, v| s.controller.limits.tilt_max = v.to_radians(),
    },
    real!(
        "FXT_LIM_JERK",
        "limits.jerk_max",
        0.0,
        0.0,
        1000.0,
        "m/s^3",
        "Largest change of the command per second; 0 = no rate limit",
        controller.limits.jerk_max
    ),
    // flight
    real!(
        "FXT_FS_STALE_T",
        "flight.stale_timeout",
        0.2,
        0.01,
        5.0,
        "s",
        "Estimate age that counts as stale and triggers the failsafe",
        flight.stale_timeout
    ),
    count!(
        "FXT_FS_INVALID",
        "flight.invalid_limit",
        5.0,
        1.0,
        1000.0,
        "Consecutive invalid estimates that trigger the failsafe",
        flight.invalid_limit
    ),
    real!(
        "FXT_FS_MAX_POS",
        "flight.max_position",
        10_000.0,
        1.0,
        1e6,
        "m",
        "Largest plausible position magnitude of an estimate",
        flight.max_position
    ),
    real!(
        "FXT_FS_MAX_SPD",
        "flight.max_speed",
        50.0,
        0.1,
        500.0,
        "m/s",
        "Largest plausible speed of an estimate",
        flight.max_speed
    ),
    real!(
        "FXT_FS_MAX_JUMP",
        "flight.max_jump",
        5.0,
        0.01,
        1000.0,
        "m",
        "Largest plausible position jump between consecutive estimates",
        flight.max_jump
    ),
    real!(
        "FXT_PRESTREAM",
        "flight.prestream",
        1.2,
        0.0,
        30.0,
        "s",
        "Hold setpoints streamed before requesting OFFBOARD (PX4 needs >= 1 s; none for ArduPilot)",
        flight.prestream
    ),
    real!(
        "FXT_RETRY_INIT",
        "flight.retry_initial",
        0.5,
        0.01,
        60.0,
        "s",
        "First retry delay of a rejected mode request; doubles per retry",
        flight.retry_initial
    ),
    real!(
        "FXT_RETRY_MAX",
        "flight.retry_max",
        4.0,
        0.01,
        600.0,
        "s",
        "Largest retry delay of a mode request",
        flight.retry_max
    ),
    count!(
        "FXT_RETRY_N",
        "flight.retry_attempts",
        8.0,
        1.0,
        100.0,
        "Mode request attempts before giving up",
        flight.retry_attempts
    ),
    boolean!(
        "FXT_ARM",
        "flight.arm",
        false,
        false,
        "Arm the vehicle if it is disarmed (and take off if landed)",
        flight.arm
    ),
    real!(
        "FXT_TKO_ALT",
        "flight.takeoff_altitude",
        2.5,
        0.5,
        100.0,
        "m",
        "Takeoff altitude above the start point for a landed vehicle",
        flight.takeoff_altitude
    ),
    real!(
        "FXT_BLEND_T",
        "flight.blend_time",
        2.0,
        0.0,
        60.0,
        "s",
        "Blend-in time from the vehicle's position onto the trajectory",
        flight.blend_time
    ),
    choice!(
        "FXT_END_ACT",
        "flight.end_action",
        END_ACTIONS,
        0.0,
        false,
        "At the end of the trajectory: hold (autopilot position hold) or land",
        END_ACTION_VALUES,
        flight.end_action
    ),
    real!(
        "FXT_EST_RATE",
        "flight.estimate_rate",
        50.0,
        1.0,
        500.0,
        "Hz",
        "Estimate rate requested from the vehicle",
        flight.estimate_rate
    ),
    real!(
        "FXT_TLM_RATE",
        "flight.telemetry_rate",
        10.0,
        0.0,
        100.0,
        "Hz",
        "Live telemetry rate to ground stations; 0 = off",
        flight.telemetry_rate
    ),
    real!(
        "FXT_DT_MIN",
        "flight.dt_min",
        0.001,
        0.0001,
        0.1,
        "s",
        "Smallest step handed to the controller (shorter steps are clamped up)",
        flight.dt_min
    ),
    real!(
        "FXT_DT_MAX",
        "flight.dt_max",
        0.1,
        0.001,
        0.5,
        "s",
        "Largest step handed to the controller (longer gaps are clamped down)",
        flight.dt_max
    ),
    real!(
        "FXT_DIV_ERR",
        "flight.divergence_error",
        3.0,
        0.1,
        1000.0,
        "m",
        "Tracking error (estimate vs reference, in control) that trips the divergence guard",
        flight.divergence_error
    ),
    real!(
        "FXT_DIV_TIME",
        "flight.divergence_time",
        2.0,
        0.1,
        60.0,
        "s",
        "Divergence guard: how long the error may keep growing above FXT_DIV_MIN",
        flight.divergence_time
    ),
    real!(
        "FXT_DIV_MIN",
        "flight.divergence_floor",
        1.0,
        0.05,
        1000.0,
        "m",
        "Divergence guard: error below which its growth is not watched",
        flight.divergence_floor
    ),
    choice!(
        "FXT_DIV_ACT",
        "flight.divergence_action",
        DIVERGENCE_ACTIONS,
        0.0,
        false,
        "On divergence: hold (autopilot position hold) or pid (fly on with the PID baseline)",
        DIVERGENCE_ACTION_VALUES,
        flight.divergence_action
    ),
    boolean!(
        "FXT_AP_CONFIG",
        "flight.configure_autopilot",
        false,
        false,
        "Let fxtrack set the autopilot's configuration it needs (ArduPilot GUID_OPTIONS 48) for the flight, restored at release",
        flight.configure_autopilot
    ),
];

/// The parameter reference: a markdown table with one row per parameter, in index order
/// (`fxtrack params export --format markdown`; `docs/parameters.md` has the same rows, one
/// table per section, see [`super::doc::reference_page`]).
pub fn reference_markdown() -> String {
    let mut s = String::new();
    s.push_str(&format!(
        "{COUNT} parameters, served over MAVLink by fxtrack's component (PARAM_VALUE index = row \
         order) and accepted in configuration files under their key (`[observer] k1 = 10.0`).\n\
         REAL32 values are plain floats; INT32, bool and enum values are integers (enums by the \
         index shown), encoded byte-wise for PX4 and as a C cast for ArduPilot. Structural \
         parameters change only while fxtrack is not in control of the vehicle. Per-axis gains \
         are grouped `xy` / `z`.\n\n"
    ));
    s.push_str("| ID | Key | Type | Default | Min | Max | Unit | Structural | Description |\n");
    s.push_str("|---|---|---|---|---|---|---|---|---|\n");
    for def in &PARAMS {
        s.push_str(&markdown_row(def));
    }
    s
}

/// One row of the markdown reference table (`| ID | Key | Type | Default | Min | Max | Unit |
/// Structural | Description |`), with its newline.
pub fn markdown_row(def: &ParamDef) -> String {
    let ty = match def.kind {
        ParamKind::Enum(names) => {
            let opts: Vec<String> = names
                .iter()
                .enumerate()
                .map(|(i, n)| format!("{i} `{n}`"))
                .collect();
            format!("enum: {}", opts.join(", "))
        }
        kind => kind.name().to_owned(),
    };
    let (min, max) = match def.kind {
        ParamKind::Real | ParamKind::Int => {
            let min = match def.off {
                Some((off, meaning)) => {
                    format!("{} ({meaning}), {}", fmt_num(off), fmt_num(def.min))
                }
                None => fmt_num(def.min),
            };
            (min, fmt_num(def.max))
        }
        ParamKind::Bool | ParamKind::Enum(_) => (String::new(), String::new()),
    };
    format!(
        "| `{}` | `{}` | {} | {} | {} | {} | {} | {} | {} |\n",
        def.id,
        def.key,
        ty,
        def.display(def.default),
        min,
        max,
        def.unit,
        if def.structural { "yes" } else { "" },
        def.description.replace('|', "\\|"),
    )
}

#[cfg(test)]
mod tests {
    use std::collections::HashSet;

    use super::*;

    #[test]
    fn ids_are_short_ascii_unique_and_prefixed() {
        let mut ids = HashSet::new();
        let mut keys = HashSet::new();
        for def in &PARAMS {
            assert!(def.id.len() <= 16, "{} longer than 16 bytes", def.id);
            assert!(def.id.is_ascii(), "{} not ASCII", def.id);
            assert!(def.id.starts_with("FXT_"), "{} lacks the prefix", def.id);
            assert!(
                def.id
                    .bytes()
                    .all(|b| b.is_ascii_uppercase() || b.is_ascii_digit() || b == b'_'),
                "{} has characters QGC and MAVProxy do not expect",
                def.id
            );
            assert!(ids.insert(def.id), "duplicate id {}", def.id);
            assert!(keys.insert(def.key), "duplicate key {}", def.key);
            assert_eq!(
                def.key.split('.').count(),
                2,
                "{} is not section.name",
                def.key
            );
            assert!(
                crate::link::messages::ParamId::new(def.id).is_some(),
                "{} is not a ParamId",
                def.id
            );
        }
    }

    #[test]
    fn every_enum_index_writes_and_reads_back() {
        for def in PARAMS
            .iter()
            .filter(|d| matches!(d.kind, ParamKind::Enum(_)))
        {
            for i in 0..=def.max as usize {
                let mut s = Settings::flight();
                (def.write)(&mut s, i as f64);
                assert_eq!((def.read)(&s), i as f64, "{} index {i}", def.id);
            }
            // An index past the end leaves the value alone.
            let mut s = Settings::flight();
            (def.write)(&mut s, def.max + 1.0);
            assert_eq!((def.read)(&s), def.default, "{}", def.id);
        }
    }

    #[test]
    fn defaults_and_bounds_pass_their_own_check() {
        for def in &PARAMS {
            assert!(def.min <= def.max, "{}", def.id);
            def.check(def.default)
                .unwrap_or_else(|e| panic!("{} default: {e}", def.id));
            def.check(def.min).expect("min");
            def.check(def.max).expect("max");
            if let Some((off, _)) = def.off {
                def.check(off).expect("off value");
            }
            if def.kind.is_integer() {
                // INT32 on the wire: the range must fit.
                assert!(def.min >= f64::from(i32::MIN) && def.max <= f64::from(i32::MAX));
            }
            // Every default reads back after a write.
            let mut s = Settings::flight();
            (def.write)(&mut s, def.default);
            assert_eq!((def.read)(&s), def.default, "{}", def.id);
        }
    }

    #[test]
    fn check_rejects_by_kind() {
        let (_, k1) = by_id("FXT_OBS_K1").expect("k1");
        assert_eq!(k1.check(1000.5), Err(ValueError::AboveMax(1000.5, 1000.0)));
        assert_eq!(k1.check(-1.0), Err(ValueError::BelowMin(-1.0, 0.0)));
        assert_eq!(k1.check(f64::NAN), Err(ValueError::NotFinite));
        assert_eq!(k1.check(f64::INFINITY), Err(ValueError::NotFinite));
        let (_, n) = by_id("FXT_RETRY_N").expect("retry");
        assert_eq!(n.check(2.5), Err(ValueError::NotInteger(2.5)));
        let (_, arm) = by_id("FXT_ARM").expect("arm");
        assert_eq!(arm.check(2.0), Err(ValueError::NotABool(2.0)));
        let (_, obs) = by_id("FXT_OBS_KIND").expect("kind");
        assert!(matches!(obs.check(5.0), Err(ValueError::NotAnOption(..))));
        assert!(obs.check(4.0).is_ok());
        let (_, lam) = by_id("FXT_OBS_LAM_MAX").expect("lambda");
        assert!(lam.check(-1.0).is_ok());
        assert!(lam.check(-0.5).is_err());
        assert!(k1.check(500.0).is_ok());
        assert_eq!(
            ValueError::AboveMax(5000.0, 1000.0).to_string(),
            "5000 > max 1000"
        );
    }

    #[test]
    fn lambda_bound_encoding_round_trips() {
        let (_, lam) = by_id("FXT_OBS_LAM_MAX").expect("lambda");
        let mut s = Settings::flight();
        (lam.write)(&mut s, -1.0);
        assert_eq!(s.controller.observer.lambda_max, None);
        assert_eq!((lam.read)(&s), -1.0);
        (lam.write)(&mut s, 0.0);
        assert_eq!(s.controller.observer.lambda_max, Some(0.0));
        assert_eq!((lam.read)(&s), 0.0);
    }

    #[test]
    fn tilt_is_in_degrees() {
        let (_, tilt) = by_id("FXT_LIM_TILT").expect("tilt");
        let mut s = Settings::flight();
        for deg in [1.0, 12.5, 30.0, 35.0, 45.0, 60.0, 89.0] {
            (tilt.write)(&mut s, deg);
            assert_eq!(s.controller.limits.tilt_max, f64::to_radians(deg));
            assert_eq!((tilt.read)(&s), deg);
        }
    }

    #[test]
    fn xy_groups_write_both_axes() {
        let mut s = Settings::flight();
        let (_, kp) = by_id("FXT_FF_KP_XY").expect("kp");
        (kp.write)(&mut s, 3.0);
        assert_eq!(s.controller.feedforward.kp[0], 3.0);
        assert_eq!(s.controller.feedforward.kp[1], 3.0);
        assert_eq!(s.controller.feedforward.kp[2], 1.0);
        let (_, qv) = by_id("FXT_ADP_Q_VXY").expect("q");
        (qv.write)(&mut s, 7.0);
        assert_eq!(
            s.controller.critic.q.as_slice(),
            &[1.0, 1.0, 1.0, 7.0, 7.0, 1.0]
        );
    }

    #[test]
    fn literals_parse_back_exactly() {
        for def in &PARAMS {
            let text = format!("v = {}", def.toml_literal(def.default));
            let table: toml::Table = toml::from_str(&text).expect("valid TOML");
            let v = &table["v"];
            let back = match def.kind {
                ParamKind::Real => v.as_float().expect("float"),
                ParamKind::Int => v.as_integer().expect("int") as f64,
                ParamKind::Bool => flag(v.as_bool().expect("bool")),
                ParamKind::Enum(names) => {
                    let name = v.as_str().expect("name");
                    names.iter().position(|n| *n == name).expect("known") as f64
                }
            };
            assert_eq!(back, def.default, "{}", def.id);
        }
    }

    #[test]
    fn parse_text_accepts_names_and_numbers() {
        let (_, basis) = by_id("FXT_ADP_BASIS").expect("basis");
        assert_eq!(basis.parse_text("Gaussian"), Some(0.0));
        assert_eq!(basis.parse_text("1"), Some(1.0));
        assert_eq!(basis.parse_text("cubic"), None);
        let (_, arm) = by_id("FXT_ARM").expect("arm");
        assert_eq!(arm.parse_text("on"), Some(1.0));
        assert_eq!(arm.parse_text("false"), Some(0.0));
        assert_eq!(
            lookup("fxt_obs_k1").map(|(i, _)| i),
            lookup("observer.k1").map(|(i, _)| i)
        );
    }

    #[test]
    fn numbers_print_for_people() {
        assert_eq!(fmt_num(45.000000000000014), "45");
        assert_eq!(fmt_num(1e-5), "0.00001");
        assert_eq!(fmt_num(5.0 / 11.0), "0.454545454545");
        assert_eq!(fmt_num(-0.0), "0");
        assert_eq!(fmt_num(1e9), "1000000000");
    }
}
