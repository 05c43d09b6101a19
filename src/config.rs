//! Configuration files: TOML with a preset, parameter overrides by their configuration keys,
//! and the link, trajectory and log settings; errors name the file, the key and the line.
//!
//! # Format
//!
//! ```toml
//! preset = "flight"                  # or "paper"; the base every other key overrides
//! params_file = "fxtrack-params.toml" # run-time parameter changes (default: next to log.dir)
//!
//! [controller]
//! scheme = "afxdo-adp"               # shorthand for law + observer.kind + critic.learner
//!
//! [observer]
//! k1 = 10.0                          # any key of the parameter table, see docs/parameters.md
//!
//! [flight]
//! stale_timeout = 0.2
//!
//! [link]
//! vehicle = "udpin:0.0.0.0:14540"
//!
//! [trajectory]
//! kind = "circle"
//!
//! [log]
//! dir = "out"
//! ```
//!
//! The parameter sections (`controller`, `feedforward`, `observer`, `critic`, `pid`,
//! `limits`, `flight`) take exactly the keys of [`crate::params::PARAMS`] with their types:
//! reals as numbers, integers as integers, booleans, enums as their names. `scheme` may not be
//! combined with `controller.law`, `observer.kind` or `critic.learner` (one or the other). The
//! frame and model (`model.*`, the controller's `dt_max`) are fixed by the preset and are not
//! keys. Relative paths are taken relative to the working directory, like paths on the
//! command line. `config/default.toml` lists every key with its default and meaning.

use std::collections::HashMap;
use std::fmt;
use std::fs;
use std::io;
use std::ops::Range;
use std::path::{Path, PathBuf};

use toml::Spanned;
use toml::de::{DeTable, DeValue};

use crate::control::config::Scheme;
use crate::link::messages::EstimateChoice;
pub use crate::params::doc::documented_toml;
use crate::params::doc::sections as param_sections;
use crate::params::table::{self, PARAMS, ParamKind, TomlValueError};
use crate::params::{Preset, Settings, SettingsError};
use crate::trajectory_config::{TrajectoryConfig, TrajectoryKind};

/// A loaded configuration file.
#[derive(Debug, Clone, PartialEq)]
pub struct FileConfig {
    /// The preset the file started from.
    pub preset: Preset,
    /// Controller and flight settings: the preset with the file's keys over it, validated.
    pub settings: Settings,
    /// MAVLink connections and identity.
    pub link: LinkConfig,
    /// The trajectory to fly (raw fields; [`crate::trajectory`] builds it).
    pub trajectory: TrajectoryConfig,
    /// Flight logs.
    pub log: LogConfig,
    /// The parameter file of run-time changes ([`crate::params::store`]). Default:
    /// `fxtrack-params.toml` next to (not inside) the log directory, so clearing old logs
    /// keeps the tuning; `out` gives `./fxtrack-params.toml`.
    pub params_file: PathBuf,
}

/// MAVLink connections and fxtrack's identity (`[link]`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LinkConfig {
    /// Connection to the vehicle, a mavlink connection string (default
    /// `udpin:0.0.0.0:14540`, PX4's offboard port).
    pub vehicle: String,
    /// Optional own ground-station link.
    pub gcs: Option<String>,
    /// Our system id; 0 (default) = learn it from the vehicle's heartbeat.
    pub system_id: u8,
    /// Our component id (default 191, MAV_COMP_ID_ONBOARD_COMPUTER).
    pub component_id: u8,
    /// File with the 32-byte MAVLink 2 signing key; `None` = no signing.
    pub signing_key: Option<PathBuf>,
    /// With signing on, accept unsigned telemetry (estimates, heartbeats) from the vehicle;
    /// commands and parameter changes must always be signed (default false).
    pub accept_unsigned_telemetry: bool,
    /// Budget of the vehicle link for everything but setpoints, heartbeats and TIMESYNC
    /// answers, messages/s, sent one at a time (default 40: 25 ms apart, what PX4's
    /// forwarding to a ground station passes); 0 = unpaced.
    pub vehicle_budget: u32,
    /// The same for fxtrack's own ground-station link (default 500, 8 back to back).
    pub gcs_budget: u32,
    /// Which estimate stream flies the vehicle: `auto` (default: LOCAL_POSITION_NED, or
    /// ODOMETRY if only that arrives within 1 s), `local_position_ned` or `odometry`.
    pub estimate: EstimateChoice,
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            vehicle: "udpin:0.0.0.0:14540".to_owned(),
            gcs: None,
            system_id: 0,
            component_id: 191,
            signing_key: None,
            accept_unsigned_telemetry: false,
            vehicle_budget: 40,
            gcs_budget: 500,
            estimate: EstimateChoice::Auto,
        }
    }
}

/// Flight logs (`[log]`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogConfig {
    /// Directory of the flight logs (default `out`).
    pub dir: PathBuf,
}

impl Default for LogConfig {
    fn default() -> Self {
        Self {
            dir: PathBuf::from("out"),
        }
    }
}

impl Default for FileConfig {
    /// The flight preset with every default, as `config/default.toml` writes it out.
    fn default() -> Self {
        let log = LogConfig::default();
        Self {
            preset: Preset::Flight,
            settings: Settings::flight(),
            link: LinkConfig::default(),
            trajectory: TrajectoryConfig::default(),
            params_file: default_params_file(&log.dir),
            log,
        }
    }
}

/// `fxtrack-params.toml` next to the log directory.
pub fn default_params_file(log_dir: &Path) -> PathBuf {
    log_dir
        .parent()
        .unwrap_or(Path::new(""))
        .join("fxtrack-params.toml")
}

/// Where in which file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Location {
    /// The file as given.
    pub path: PathBuf,
    /// 1-based line; `None` when the problem has no line (a value from the preset).
    pub line: Option<usize>,
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.path.display())?;
        if let Some(line) = self.line {
            write!(f, ":{line}")?;
        }
        Ok(())
    }
}

/// A configuration file that cannot be used (boxed: errors are rare, results are common).
#[derive(Debug, thiserror::Error)]
#[error(transparent)]
pub struct ConfigError(Box<ConfigErrorKind>);

impl From<ConfigErrorKind> for ConfigError {
    fn from(kind: ConfigErrorKind) -> Self {
        Self(Box::new(kind))
    }
}

/// What is wrong with a configuration file; every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum ConfigErrorKind {
    /// The file cannot be read.
    #[error("{}: cannot read the configuration", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The IO error.
        source: io::Error,
    },
    /// Not valid TOML.
    #[error("{at}: invalid TOML: {message}")]
    Syntax {
        /// Where.
        at: Location,
        /// The parser's message.
        message: String,
    },
    /// A key that does not exist.
    #[error("{at}: unknown key `{key}`{hint}")]
    UnknownKey {
        /// Where.
        at: Location,
        /// The dotted key.
        key: String,
        /// A suggestion or the keys that exist there, starting with `; `.
        hint: String,
    },
    /// A value of the wrong TOML type.
    #[error("{at}: `{key}` must be {expected}, found {found}")]
    WrongType {
        /// Where.
        at: Location,
        /// The dotted key.
        key: String,
        /// What the key takes.
        expected: String,
        /// The TOML type found.
        found: &'static str,
    },
    /// A number outside the key's range.
    #[error("{at}: `{key}` = {value} is out of range ({reason}); allowed {allowed}")]
    OutOfRange {
        /// Where.
        at: Location,
        /// The dotted key.
        key: String,
        /// The value as written.
        value: String,
        /// What is wrong.
        reason: String,
        /// The allowed range with its unit.
        allowed: String,
    },
    /// A name that is not one of the allowed ones (enums, preset, trajectory kind, scheme).
    #[error("{at}: `{key}` = \"{value}\" is not valid; allowed: {allowed}")]
    InvalidValue {
        /// Where.
        at: Location,
        /// The dotted key.
        key: String,
        /// The value as written.
        value: String,
        /// The allowed values.
        allowed: String,
    },
    /// Values that are fine one by one but not together.
    #[error("{at}: `{key}`: {message}")]
    Invalid {
        /// Where (the key's line when the file sets it).
        at: Location,
        /// The dotted key at fault.
        key: String,
        /// What is wrong.
        message: String,
    },
}

impl ConfigError {
    /// What is wrong.
    pub fn kind(&self) -> &ConfigErrorKind {
        &self.0
    }

    /// The dotted key at fault, when there is one.
    pub fn key(&self) -> Option<&str> {
        match &*self.0 {
            ConfigErrorKind::Read { .. } | ConfigErrorKind::Syntax { .. } => None,
            ConfigErrorKind::UnknownKey { key, .. }
            | ConfigErrorKind::WrongType { key, .. }
            | ConfigErrorKind::OutOfRange { key, .. }
            | ConfigErrorKind::InvalidValue { key, .. }
            | ConfigErrorKind::Invalid { key, .. } => Some(key),
        }
    }

    /// The 1-based line at fault, when there is one.
    pub fn line(&self) -> Option<usize> {
        match &*self.0 {
            ConfigErrorKind::Read { .. } => None,
            ConfigErrorKind::Syntax { at, .. }
            | ConfigErrorKind::UnknownKey { at, .. }
            | ConfigErrorKind::WrongType { at, .. }
            | ConfigErrorKind::OutOfRange { at, .. }
            | ConfigErrorKind::InvalidValue { at, .. }
            | ConfigErrorKind::Invalid { at, .. } => at.line,
        }
    }
}

/// Reads and checks a configuration file.
pub fn load(path: impl AsRef<Path>) -> Result<FileConfig, ConfigError> {
    let path = path.as_ref();
    let text = fs::read_to_string(path).map_err(|source| {
        ConfigError::from(ConfigErrorKind::Read {
            path: path.to_path_buf(),
            source,
        })
    })?;
    parse(&text, path)
}

/// Checks configuration text; `path` names it in errors.
pub fn parse(text: &str, path: &Path) -> Result<FileConfig, ConfigError> {
    Parser { text, path }.file()
}

const OTHER_SECTIONS: [&str; 3] = ["link", "trajectory", "log"];
const TOP_KEYS: [&str; 2] = ["preset", "params_file"];
const CONNECTION_SCHEMES: [&str; 6] = [
    "udpin:",
    "udpout:",
    "udpbcast:",
    "tcpin:",
    "tcpout:",
    "serial:",
];

type Entry<'a, 'i> = (
    &'a Spanned<std::borrow::Cow<'i, str>>,
    &'a Spanned<DeValue<'i>>,
);

/// Entries of a table in the order they appear in the file, so the first problem reported
/// is the first one in the file.
fn in_file_order<'a, 'i>(table: &'a DeTable<'i>) -> Vec<Entry<'a, 'i>> {
    let mut v: Vec<_> = table.iter().collect();
    v.sort_by_key(|(k, _)| k.span().start);
    v
}

struct Parser<'t> {
    text: &'t str,
    path: &'t Path,
}

impl Parser<'_> {
    fn at(&self, span: Range<usize>) -> Location {
        Location {
            path: self.path.to_path_buf(),
            line: Some(crate::params::store::line_of(self.text, span.start)),
        }
    }

    fn source(&self, span: Range<usize>) -> String {
        self.text.get(span).unwrap_or("?").trim().to_owned()
    }

    fn file(&self) -> Result<FileConfig, ConfigError> {
        let root = DeTable::parse(self.text).map_err(|e| {
            ConfigError::from(ConfigErrorKind::Syntax {
                at: Location {
                    path: self.path.to_path_buf(),
                    line: e
                        .span()
                        .map(|s| crate::params::store::line_of(self.text, s.start)),
                },
                message: e.message().trim().to_owned(),
            })
        })?;
        let root = root.get_ref();
        let sections = param_sections();

        // The preset first: every other key overrides it, wherever it is written.
        let preset = match root.get("preset") {
            Some(v) => {
                let name = self.string("preset", v)?;
                Preset::from_name(name).ok_or_else(|| {
                    ConfigError::from(ConfigErrorKind::InvalidValue {
                        at: self.at(v.span()),
                        key: "preset".to_owned(),
                        value: name.to_owned(),
                        allowed: names(Preset::ALL.map(Preset::name)),
                    })
                })?
            }
            None => Preset::Flight,
        };
        let mut cfg = FileConfig {
            preset,
            settings: preset.settings(),
            ..FileConfig::default()
        };
        let mut params_file = None;
        // Lines of the parameter keys the file sets, for errors found after parsing.
        let mut lines: HashMap<&'static str, Range<usize>> = HashMap::new();
        let mut scheme: Option<(Scheme, Range<usize>)> = None;

        for (key, value) in in_file_order(root) {
            let name = key.get_ref().as_ref();
            match name {
                "preset" => {}
                "params_file" => {
                    params_file = Some(PathBuf::from(self.string("params_file", value)?));
                }
                s if sections.contains(&s) => {
                    let table = self.table(s, value)?;
                    for (k, v) in in_file_order(table) {
                        let k_name = k.get_ref().as_ref();
                        if s == "controller" && k_name == "scheme" {
                            let text = self.string("controller.scheme", v)?;
                            let parsed = Scheme::from_name(text).ok_or_else(|| {
                                ConfigError::from(ConfigErrorKind::InvalidValue {
                                    at: self.at(v.span()),
                                    key: "controller.scheme".to_owned(),
                                    value: text.to_owned(),
                                    allowed: names(Scheme::ALL.map(Scheme::name)),
                                })
                            })?;
                            scheme = Some((parsed, k.span()));
                            continue;
                        }
                        let dotted = format!("{s}.{k_name}");
                        let Some((_, def)) = table::by_key(&dotted) else {
                            let known: Vec<&str> = PARAMS
                                .iter()
                                .filter(|d| d.section() == s)
                                .map(|d| d.name())
                                .chain((s == "controller").then_some("scheme"))
                                .collect();
                            return Err(self.unknown(k, dotted, k_name, &known, s));
                        };
                        let value = self.param(def, &dotted, v)?;
                        (def.write)(&mut cfg.settings, value);
                        lines.insert(def.key, k.span());
                    }
                }
                "link" => cfg.link = self.link(self.table("link", value)?)?,
                "trajectory" => {
                    cfg.trajectory = self.trajectory(self.table("trajectory", value)?)?;
                }
                "log" => cfg.log = self.log(self.table("log", value)?)?,
                "model" | "dt_max" => {
                    return Err(ConfigError::from(ConfigErrorKind::UnknownKey {
                        at: self.at(key.span()),
                        key: name.to_owned(),
                        hint: "; the frame and model are fixed by the preset".to_owned(),
                    }));
                }
                other => {
                    let mut known: Vec<&str> = TOP_KEYS.to_vec();
                    known.extend(sections.iter().copied());
                    known.extend(OTHER_SECTIONS);
                    return Err(self.unknown(key, other.to_owned(), other, &known, ""));
                }
            }
        }

        if let Some((scheme, span)) = scheme {
            for k in ["controller.law", "observer.kind", "critic.learner"] {
                if lines.contains_key(k) {
                    return Err(ConfigError::from(ConfigErrorKind::Invalid {
                        at: self.at(span),
                        key: "controller.scheme".to_owned(),
                        message: format!("conflicts with `{k}`; give one or the other"),
                    }));
                }
            }
            cfg.settings.controller = cfg.settings.controller.with_scheme(scheme);
        }

        cfg.settings.validate().map_err(|e| {
            let key = e.param().map_or_else(
                || match &e {
                    SettingsError::Controller(c) => c.field.to_owned(),
                    SettingsError::Flight { key, .. } => (*key).to_owned(),
                    SettingsError::Value { .. } | SettingsError::NoSuchParam(_) => String::new(),
                },
                |d| d.key.to_owned(),
            );
            let line = lines
                .get(key.as_str())
                .map(|span| crate::params::store::line_of(self.text, span.start));
            ConfigError::from(ConfigErrorKind::Invalid {
                at: Location {
                    path: self.path.to_path_buf(),
                    line,
                },
                key,
                message: match &e {
                    SettingsError::Controller(c) => {
                        format!("{} is invalid: {}", table::fmt_num(c.value), c.reason)
                    }
                    SettingsError::Flight { reason, .. } => (*reason).to_owned(),
                    SettingsError::Value { .. } | SettingsError::NoSuchParam(_) => e.to_string(),
                },
            })
        })?;

        cfg.params_file = params_file.unwrap_or_else(|| default_params_file(&cfg.log.dir));
        Ok(cfg)
    }

    fn unknown(
        &self,
        key: &Spanned<std::borrow::Cow<'_, str>>,
        dotted: String,
        name: &str,
        known: &[&str],
        section: &str,
    ) -> ConfigError {
        let hint = match closest(name, known) {
            Some(best) if section.is_empty() => format!("; did you mean `{best}`?"),
            Some(best) => format!("; did you mean `{section}.{best}`?"),
            None if section.is_empty() => format!("; top-level keys: {}", known.join(", ")),
            None => format!("; keys in [{section}]: {}", known.join(", ")),
        };
        ConfigError::from(ConfigErrorKind::UnknownKey {
            at: self.at(key.span()),
            key: dotted,
            hint,
        })
    }

    fn wrong_type(&self, key: &str, expected: &str, v: &Spanned<DeValue<'_>>) -> ConfigError {
        ConfigError::from(ConfigErrorKind::WrongType {
            at: self.at(v.span()),
            key: key.to_owned(),
            expected: expected.to_owned(),
            found: v.get_ref().type_str(),
        })
    }

    fn table<'a, 'i>(
        &self,
        key: &str,
        v: &'a Spanned<DeValue<'i>>,
    ) -> Result<&'a DeTable<'i>, ConfigError> {
        match v.get_ref() {
            DeValue::Table(t) => Ok(t),
            _ => Err(self.wrong_type(key, "a table", v)),
        }
    }

    fn string<'a>(&self, key: &str, v: &'a Spanned<DeValue<'_>>) -> Result<&'a str, ConfigError> {
        match v.get_ref() {
            DeValue::String(s) => Ok(s.as_ref()),
            _ => Err(self.wrong_type(key, "a string", v)),
        }
    }

    fn boolean(&self, key: &str, v: &Spanned<DeValue<'_>>) -> Result<bool, ConfigError> {
        match v.get_ref() {
            DeValue::Boolean(b) => Ok(*b),
            _ => Err(self.wrong_type(key, "true or false", v)),
        }
    }

    /// A number (float or integer) within `[min, max]`.
    /// A number, unchecked (NaN or infinite if so written or out of `f64`'s range).
    fn any_number(&self, key: &str, v: &Spanned<DeValue<'_>>) -> Result<f64, ConfigError> {
        Ok(match v.get_ref() {
            DeValue::Float(f) => f.as_str().parse::<f64>().unwrap_or(f64::NAN),
            DeValue::Integer(i) => i.as_str().parse::<f64>().unwrap_or(f64::INFINITY),
            _ => return Err(self.wrong_type(key, "a number", v)),
        })
    }

    fn number(
        &self,
        key: &str,
        v: &Spanned<DeValue<'_>>,
        min: f64,
        max: f64,
        unit: &str,
    ) -> Result<f64, ConfigError> {
        let x = self.any_number(key, v)?;
        if x.is_finite() && x >= min && x <= max {
            return Ok(x);
        }
        let reason = if !x.is_finite() {
            "not a finite number".to_owned()
        } else if x < min {
            format!("< min {}", table::fmt_num(min))
        } else {
            format!("> max {}", table::fmt_num(max))
        };
        Err(ConfigError::from(ConfigErrorKind::OutOfRange {
            at: self.at(v.span()),
            key: key.to_owned(),
            value: self.source(v.span()),
            reason,
            allowed: format!("{} to {} {unit}", table::fmt_num(min), table::fmt_num(max))
                .trim_end()
                .to_owned(),
        }))
    }

    /// An integer within `[min, max]`.
    fn integer(
        &self,
        key: &str,
        v: &Spanned<DeValue<'_>>,
        min: i64,
        max: i64,
    ) -> Result<i64, ConfigError> {
        let DeValue::Integer(i) = v.get_ref() else {
            return Err(self.wrong_type(key, "an integer", v));
        };
        match i64::from_str_radix(i.as_str(), i.radix()) {
            Ok(n) if (min..=max).contains(&n) => Ok(n),
            parsed => Err(ConfigError::from(ConfigErrorKind::OutOfRange {
                at: self.at(v.span()),
                key: key.to_owned(),
                value: self.source(v.span()),
                reason: match parsed {
                    Ok(n) if n < min => format!("< min {min}"),
                    _ => format!("> max {max}"),
                },
                allowed: format!("{min} to {max}"),
            })),
        }
    }

    fn param(
        &self,
        def: &'static crate::params::ParamDef,
        key: &str,
        v: &Spanned<DeValue<'_>>,
    ) -> Result<f64, ConfigError> {
        if matches!(v.get_ref(), DeValue::Table(_)) {
            return Err(self.wrong_type(key, def.expected(), v));
        }
        def.from_toml(v.get_ref()).map_err(|e| match e {
            TomlValueError::WrongType { expected, found } => {
                ConfigError::from(ConfigErrorKind::WrongType {
                    at: self.at(v.span()),
                    key: key.to_owned(),
                    expected: match def.kind {
                        ParamKind::Enum(names) => {
                            format!("{expected} (one of {})", names.join(", "))
                        }
                        _ => expected.to_owned(),
                    },
                    found,
                })
            }
            TomlValueError::UnknownName(value) => {
                ConfigError::from(ConfigErrorKind::InvalidValue {
                    at: self.at(v.span()),
                    key: key.to_owned(),
                    value,
                    allowed: match def.kind {
                        ParamKind::Enum(names) => names.join(", "),
                        _ => def.allowed(),
                    },
                })
            }
            TomlValueError::Value(err) => ConfigError::from(ConfigErrorKind::OutOfRange {
                at: self.at(v.span()),
                key: key.to_owned(),
                value: self.source(v.span()),
                reason: err.to_string(),
                allowed: def.allowed(),
            }),
        })
    }

    fn connection(&self, key: &str, v: &Spanned<DeValue<'_>>) -> Result<String, ConfigError> {
        let s = self.string(key, v)?;
        let ok = CONNECTION_SCHEMES
            .iter()
            .any(|p| s.strip_prefix(p).is_some_and(|rest| !rest.is_empty()));
        if ok {
            Ok(s.to_owned())
        } else {
            Err(ConfigError::from(ConfigErrorKind::InvalidValue {
                at: self.at(v.span()),
                key: key.to_owned(),
                value: s.to_owned(),
                allowed: "udpin:<ip>:<port>, udpout:<host>:<port>, udpbcast:<ip>:<port>, \
                          tcpin:<ip>:<port>, tcpout:<host>:<port>, serial:<device>:<baud>"
                    .to_owned(),
            }))
        }
    }

    fn link(&self, table: &DeTable<'_>) -> Result<LinkConfig, ConfigError> {
        const KEYS: [&str; 9] = [
            "vehicle",
            "gcs",
            "system_id",
            "component_id",
            "signing_key",
            "accept_unsigned_telemetry",
            "vehicle_budget",
            "gcs_budget",
            "estimate",
        ];
        let mut link = LinkConfig::default();
        for (k, v) in in_file_order(table) {
            let name = k.get_ref().as_ref();
            let key = format!("link.{name}");
            match name {
                "vehicle" => link.vehicle = self.connection(&key, v)?,
                "gcs" => link.gcs = Some(self.connection(&key, v)?),
                "system_id" => link.system_id = self.integer(&key, v, 0, 255)? as u8,
                "component_id" => link.component_id = self.integer(&key, v, 1, 255)? as u8,
                "signing_key" => link.signing_key = Some(PathBuf::from(self.string(&key, v)?)),
                "accept_unsigned_telemetry" => {
                    link.accept_unsigned_telemetry = self.boolean(&key, v)?;
                }
                "vehicle_budget" => link.vehicle_budget = self.integer(&key, v, 0, 100_000)? as u32,
                "gcs_budget" => link.gcs_budget = self.integer(&key, v, 0, 100_000)? as u32,
                "estimate" => {
                    let s = self.string(&key, v)?;
                    link.estimate = EstimateChoice::from_name(s).ok_or_else(|| {
                        ConfigError::from(ConfigErrorKind::InvalidValue {
                            at: self.at(v.span()),
                            key: key.clone(),
                            value: s.to_owned(),
                            allowed: names(EstimateChoice::NAMES),
                        })
                    })?;
                }
                _ => return Err(self.unknown(k, key, name, &KEYS, "link")),
            }
        }
        Ok(link)
    }

    fn trajectory(&self, table: &DeTable<'_>) -> Result<TrajectoryConfig, ConfigError> {
        const KEYS: [&str; 6] = ["kind", "file", "radius", "period", "altitude", "duration"];
        let mut t = TrajectoryConfig::default();
        let mut kind_span = None;
        for (k, v) in in_file_order(table) {
            let name = k.get_ref().as_ref();
            let key = format!("trajectory.{name}");
            match name {
                "kind" => {
                    let s = self.string(&key, v)?;
                    t.kind = TrajectoryKind::from_name(s).ok_or_else(|| {
                        ConfigError::from(ConfigErrorKind::InvalidValue {
                            at: self.at(v.span()),
                            key: key.clone(),
                            value: s.to_owned(),
                            allowed: names(TrajectoryKind::ALL.map(TrajectoryKind::name)),
                        })
                    })?;
                    kind_span = Some(v.span());
                }
                "file" => t.file = Some(PathBuf::from(self.string(&key, v)?)),
                "radius" => t.radius = self.number(&key, v, 0.0, 1000.0, "m")?,
                "period" => t.period = self.number(&key, v, 1.0, 86_400.0, "s")?,
                "altitude" => t.altitude = self.number(&key, v, 0.0, 1000.0, "m")?,
                "duration" => {
                    // The rule `fly --duration` uses too.
                    let x = self.any_number(&key, v)?;
                    let d = crate::trajectory::FlightDuration::new(x).map_err(|e| {
                        ConfigError::from(ConfigErrorKind::OutOfRange {
                            at: self.at(v.span()),
                            key: key.clone(),
                            value: self.source(v.span()),
                            reason: e.reason.to_owned(),
                            allowed: crate::trajectory::DURATION_ALLOWED.to_owned(),
                        })
                    })?;
                    t.duration = d.seconds().unwrap_or(0.0);
                }
                _ => return Err(self.unknown(k, key, name, &KEYS, "trajectory")),
            }
        }
        if t.kind == TrajectoryKind::Csv && t.file.is_none() {
            return Err(ConfigError::from(ConfigErrorKind::Invalid {
                at: Location {
                    path: self.path.to_path_buf(),
                    line: kind_span.map(|s| crate::params::store::line_of(self.text, s.start)),
                },
                key: "trajectory.file".to_owned(),
                message: "kind = \"csv\" needs the CSV file".to_owned(),
            }));
        }
        Ok(t)
    }

    fn log(&self, table: &DeTable<'_>) -> Result<LogConfig, ConfigError> {
        let mut log = LogConfig::default();
        for (k, v) in in_file_order(table) {
            let name = k.get_ref().as_ref();
            let key = format!("log.{name}");
            match name {
                "dir" => log.dir = PathBuf::from(self.string(&key, v)?),
                _ => return Err(self.unknown(k, key, name, &["dir"], "log")),
            }
        }
        Ok(log)
    }
}

fn names<const N: usize>(names: [&str; N]) -> String {
    names.join(", ")
}

/// The known name closest to `name` if it is plausibly a typo of it.
fn closest<'a>(name: &str, known: &[&'a str]) -> Option<&'a str> {
    known
        .iter()
        .map(|k| (edit_distance(name, k), *k))
        .filter(|(d, k)| *d <= 1.max(k.len() / 3))
        .min_by_key(|(d, _)| *d)
        .map(|(_, k)| k)
}

/// Levenshtein distance over bytes (keys are ASCII).
fn edit_distance(a: &str, b: &str) -> usize {
    let b = b.as_bytes();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    let mut cur = vec![0; b.len() + 1];
    for (i, ca) in a.bytes().enumerate() {
        cur[0] = i + 1;
        for (j, &cb) in b.iter().enumerate() {
            let cost = usize::from(ca != cb);
            cur[j + 1] = (prev[j] + cost).min(prev[j + 1] + 1).min(cur[j] + 1);
        }
        std::mem::swap(&mut prev, &mut cur);
    }
    prev[b.len()]
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeSet;

    use crate::control::config::{BasisKind, LawKind, LearnerKind, ObserverKind};

    use super::*;

    fn config_dir() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("config")
    }

    fn err(text: &str) -> String {
        let e = parse(text, Path::new("conf/test.toml")).expect_err("an error");
        e.to_string()
    }

    /// The message names the file, the key and the line.
    fn assert_names(msg: &str, key: &str, line: usize) {
        assert!(msg.contains(&format!("conf/test.toml:{line}:")), "{msg}");
        assert!(msg.contains(&format!("`{key}`")), "{msg}");
    }

    #[test]
    fn empty_file_is_the_flight_default() {
        let cfg = parse("", Path::new("x.toml")).expect("valid");
        assert_eq!(cfg, FileConfig::default());
        assert_eq!(cfg.params_file, PathBuf::from("fxtrack-params.toml"));
        assert_eq!(cfg.link.vehicle, "udpin:0.0.0.0:14540");
        assert_eq!(cfg.link.component_id, 191);
    }

    #[test]
    fn keys_override_the_preset() {
        let cfg = parse(
            "# comment\n\
             [observer]\nk1 = 12\neps = 0.0\nlambda_max = -1.0\n\
             [critic]\nbasis = \"gaussian\"\ny0 = 50.0\n\
             [limits]\ntilt_max_deg = 30\n\
             [flight]\nstale_timeout = 0.3\narm = true\nretry_attempts = 3\nend_action = \"land\"\n\
             preset_note = 1\n",
            Path::new("x.toml"),
        );
        let msg = cfg.expect_err("preset_note is unknown").to_string();
        assert!(msg.contains("flight.preset_note"), "{msg}");

        let cfg = parse(
            "params_file = \"p.toml\"\npreset = \"paper\"\n\
             [observer]\nk1 = 12\neps = 0.0\nlambda_max = -1.0\n\
             [critic]\nbasis = \"gaussian\"\ny0 = 50.0\n\
             [limits]\ntilt_max_deg = 30\n\
             [flight]\nstale_timeout = 0.3\narm = true\nretry_attempts = 3\nend_action = \"land\"\n",
            Path::new("x.toml"),
        )
        .expect("valid");
        assert_eq!(cfg.preset, Preset::Paper);
        let mut expected = Settings::paper();
        expected.controller.observer.k1 = 12.0;
        expected.controller.observer.eps = 0.0;
        expected.controller.observer.lambda_max = None;
        expected.controller.critic.basis = BasisKind::Gaussian;
        expected.controller.critic.y0 = 50.0;
        expected.controller.limits.tilt_max = 30f64.to_radians();
        expected.flight.stale_timeout = 0.3;
        expected.flight.arm = true;
        expected.flight.retry_attempts = 3;
        expected.flight.end_action = crate::flight_settings::EndAction::Land;
        assert_eq!(cfg.settings, expected);
    }

    #[test]
    fn scheme_shorthand() {
        let cfg =
            parse("[controller]\nscheme = \"eso-adp\"\n", Path::new("x.toml")).expect("valid");
        let c = cfg.settings.controller;
        assert_eq!(
            (c.law, c.observer.kind, c.critic.learner),
            (LawKind::Adp, ObserverKind::Eso, LearnerKind::Vlr)
        );
        let cfg = parse("[controller]\nscheme = \"pid\"\n", Path::new("x.toml")).expect("pid");
        assert_eq!(cfg.settings.controller.law, LawKind::Pid);

        let msg = err("[controller]\nscheme = \"adp3\"\n");
        assert_names(&msg, "controller.scheme", 2);
        assert!(msg.contains("afxdo-adp, fido-adp"), "{msg}");

        let msg = err("[observer]\nkind = \"fido\"\n[controller]\nscheme = \"adp2\"\n");
        assert_names(&msg, "controller.scheme", 4);
        assert!(msg.contains("observer.kind"), "{msg}");
    }

    #[test]
    fn unknown_keys_name_file_key_line_and_neighbours() {
        let msg = err("[observer]\nk1 = 1.0\nk3 = 1.0\n");
        assert_names(&msg, "observer.k3", 3);
        assert!(msg.contains("did you mean `observer.k1`?"), "{msg}");

        let msg = err("\n[observer]\nwhatever = 1.0\n");
        assert_names(&msg, "observer.whatever", 3);
        assert!(
            msg.contains("keys in [observer]: kind, alpha, beta"),
            "{msg}"
        );

        let msg = err("[obsever]\nk1 = 1.0\n");
        assert_names(&msg, "obsever", 1);
        assert!(msg.contains("did you mean `observer`?"), "{msg}");

        let msg = err("[model]\ngravity = 9.8\n");
        assert_names(&msg, "model", 1);
        assert!(msg.contains("fixed by the preset"), "{msg}");

        let msg = err("[link]\nvehicel = \"udpin:0.0.0.0:1\"\n");
        assert_names(&msg, "link.vehicel", 2);
        assert!(msg.contains("did you mean `link.vehicle`?"), "{msg}");

        let msg = err("[trajectory]\nspeed = 1.0\n");
        assert_names(&msg, "trajectory.speed", 2);
    }

    #[test]
    fn wrong_types() {
        let msg = err("[observer]\n\nk1 = \"ten\"\n");
        assert_names(&msg, "observer.k1", 3);
        assert!(msg.contains("must be a number, found string"), "{msg}");

        let msg = err("[flight]\nretry_attempts = 3.5\n");
        assert_names(&msg, "flight.retry_attempts", 2);
        assert!(msg.contains("must be an integer, found float"), "{msg}");

        let msg = err("[flight]\narm = 1\n");
        assert_names(&msg, "flight.arm", 2);
        assert!(msg.contains("true or false"), "{msg}");

        let msg = err("[critic]\nbasis = 1\n");
        assert_names(&msg, "critic.basis", 2);
        assert!(msg.contains("one of gaussian, quadratic"), "{msg}");

        let msg = err("observer = 3\n");
        assert_names(&msg, "observer", 1);
        assert!(msg.contains("must be a table"), "{msg}");

        let msg = err("[link]\nsystem_id = \"1\"\n");
        assert_names(&msg, "link.system_id", 2);
    }

    #[test]
    fn out_of_range_gives_range_and_unit() {
        let msg = err("[observer]\nk1 = 5000.0\n");
        assert_names(&msg, "observer.k1", 2);
        assert!(msg.contains("5000 > max 1000"), "{msg}");
        assert!(msg.contains("allowed 0 to 1000"), "{msg}");

        let msg = err("[flight]\n\n\nstale_timeout = 9.0\n");
        assert_names(&msg, "flight.stale_timeout", 4);
        assert!(msg.contains("allowed 0.01 to 5 s"), "{msg}");

        let msg = err("[limits]\ntilt_max_deg = 95\n");
        assert_names(&msg, "limits.tilt_max_deg", 2);
        assert!(msg.contains("1 to 89 deg"), "{msg}");

        let msg = err("[observer]\nk1 = nan\n");
        assert_names(&msg, "observer.k1", 2);
        assert!(msg.contains("not a finite number"), "{msg}");

        let msg = err("[link]\ncomponent_id = 0\n");
        assert_names(&msg, "link.component_id", 2);
        assert!(msg.contains("allowed 1 to 255"), "{msg}");

        let msg = err("[trajectory]\nradius = -2\n");
        assert_names(&msg, "trajectory.radius", 2);
        assert!(msg.contains("0 to 1000 m"), "{msg}");
    }

    #[test]
    fn invalid_enum_values_list_the_allowed() {
        let msg = err("[observer]\nkind = \"kalman\"\n");
        assert_names(&msg, "observer.kind", 2);
        assert!(msg.contains("none, afxdo, fido, eso"), "{msg}");

        let msg = err("preset = \"race\"\n");
        assert_names(&msg, "preset", 1);
        assert!(msg.contains("flight, paper"), "{msg}");

        let msg = err("[trajectory]\nkind = \"spiral\"\n");
        assert_names(&msg, "trajectory.kind", 2);
        assert!(msg.contains("paper, hover, circle, figure8, csv"), "{msg}");

        let msg = err("[link]\nvehicle = \"udp:1.2.3.4:5\"\n");
        assert_names(&msg, "link.vehicle", 2);
        assert!(msg.contains("udpout:<host>:<port>"), "{msg}");
    }

    #[test]
    fn combinations_are_validated() {
        // In range for the table, but not below gravity.
        let msg = err("[limits]\na_down_max = 12.0\n");
        assert_names(&msg, "limits.a_down_max", 2);
        assert!(msg.contains("gravity"), "{msg}");

        let msg = err("[flight]\ndt_min = 0.05\ndt_max = 0.01\n");
        assert_names(&msg, "flight.dt_min", 2);

        let msg = err("[trajectory]\nkind = \"csv\"\n");
        assert_names(&msg, "trajectory.file", 2);

        let msg = err("[observer]\nk1 = 1.0\n[observer]\nk2 = 1.0\n");
        assert!(msg.contains("conf/test.toml:3:"), "{msg}");
        assert!(msg.contains("invalid TOML"), "{msg}");
    }

    #[test]
    fn link_trajectory_log_and_params_file() {
        let cfg = parse(
            "params_file = \"state/p.toml\"\n\
             [link]\nvehicle = \"udpout:127.0.0.1:14580\"\ngcs = \"udpin:0.0.0.0:14550\"\n\
             system_id = 1\ncomponent_id = 192\nsigning_key = \"key.bin\"\n\
             accept_unsigned_telemetry = true\nvehicle_budget = 25\ngcs_budget = 0\n\
             estimate = \"odometry\"\n\
             [trajectory]\nkind = \"csv\"\nfile = \"t.csv\"\nduration = 30\n\
             [log]\ndir = \"/var/log/fxtrack\"\n",
            Path::new("x.toml"),
        )
        .expect("valid");
        assert_eq!(
            cfg.link,
            LinkConfig {
                vehicle: "udpout:127.0.0.1:14580".to_owned(),
                gcs: Some("udpin:0.0.0.0:14550".to_owned()),
                system_id: 1,
                component_id: 192,
                signing_key: Some(PathBuf::from("key.bin")),
                accept_unsigned_telemetry: true,
                vehicle_budget: 25,
                gcs_budget: 0,
                estimate: EstimateChoice::Odometry,
            }
        );
        assert_eq!(cfg.trajectory.kind, TrajectoryKind::Csv);
        assert_eq!(cfg.trajectory.file, Some(PathBuf::from("t.csv")));
        assert_eq!(cfg.trajectory.duration, 30.0);
        assert_eq!(cfg.log.dir, PathBuf::from("/var/log/fxtrack"));
        assert_eq!(cfg.params_file, PathBuf::from("state/p.toml"));

        let cfg = parse("[log]\ndir = \"/var/log/fxtrack\"\n", Path::new("x.toml")).expect("ok");
        assert_eq!(
            cfg.params_file,
            PathBuf::from("/var/log/fxtrack-params.toml")
        );
    }

    #[test]
    fn missing_file_names_the_path() {
        let e = load("/nonexistent/fxtrack.toml").expect_err("missing");
        assert!(e.to_string().contains("/nonexistent/fxtrack.toml"), "{e}");
    }

    #[test]
    fn every_shipped_config_loads() {
        let mut n = 0;
        for entry in fs::read_dir(config_dir()).expect("config/") {
            let path = entry.expect("entry").path();
            if path.extension().is_some_and(|e| e == "toml") {
                load(&path).unwrap_or_else(|e| panic!("{e}"));
                n += 1;
            }
        }
        assert!(n >= 4, "default, paper and the two SITL files");
    }

    #[test]
    fn default_toml_lists_every_key_with_its_default() {
        let path = config_dir().join("default.toml");
        let text = fs::read_to_string(&path).expect("config/default.toml");
        let root = DeTable::parse(&text).expect("TOML");
        let sections = param_sections();
        let mut seen = BTreeSet::new();
        for (section, table) in root.get_ref() {
            let DeValue::Table(table) = table.get_ref() else {
                continue;
            };
            if !sections.contains(&section.get_ref().as_ref()) {
                continue;
            }
            for (k, v) in table {
                let key = format!("{}.{}", section.get_ref(), k.get_ref());
                let (_, def) = table::by_key(&key)
                    .unwrap_or_else(|| panic!("{key} in default.toml is not a parameter"));
                let value = def.from_toml(v.get_ref()).expect("valid value");
                assert_eq!(value, def.default, "{key} differs from the table default");
                seen.insert(def.key);
            }
        }
        let all: BTreeSet<&str> = PARAMS.iter().map(|d| d.key).collect();
        assert_eq!(seen, all, "default.toml must list exactly the table's keys");
        assert_eq!(load(&path).expect("loads"), FileConfig::default());
    }

    #[test]
    fn paper_toml_is_the_paper_preset() {
        let cfg = load(config_dir().join("paper.toml")).expect("loads");
        assert_eq!(cfg.preset, Preset::Paper);
        assert_eq!(cfg.settings, Settings::paper());
    }

    #[test]
    fn documented_toml_round_trips() {
        for base in [Settings::flight(), Settings::paper()] {
            let mut s = base;
            s.controller.observer.k1 = 17.25;
            s.flight.arm = true;
            let preset = if base == Settings::paper() {
                "paper"
            } else {
                "flight"
            };
            let text = format!("preset = \"{preset}\"\n{}", documented_toml(&s));
            let cfg = parse(&text, Path::new("export.toml")).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(cfg.settings, s);
        }
    }

    proptest::proptest! {
        /// Any text is either a configuration or an error naming the file; never a panic.
        #[test]
        fn any_text_parses_or_errs(text in "(\\PC|\n|=|\\[|\\]|\"|\\.){0,200}") {
            if let Err(e) = parse(&text, Path::new("any.toml")) {
                proptest::prop_assert!(e.to_string().starts_with("any.toml"));
            }
        }

        /// Single keys of the table with arbitrary numbers: accepted exactly when in range
        /// (or refused by the whole-settings validation, naming some key).
        #[test]
        fn numbers_are_range_checked(i in 0..PARAMS.len(), v in -2000.0f64..2000.0) {
            let def = &PARAMS[i];
            if def.kind == ParamKind::Real {
                let text = format!("[{}]\n{} = {v:?}\n", def.section(), def.name());
                match parse(&text, Path::new("n.toml")) {
                    Ok(cfg) => {
                        proptest::prop_assert!(def.check(v).is_ok());
                        let back = (def.read)(&cfg.settings);
                        proptest::prop_assert!((back - v).abs() <= 1e-9 * v.abs().max(1.0));
                    }
                    Err(e) => {
                        let combined = matches!(e.kind(), ConfigErrorKind::Invalid { .. });
                        proptest::prop_assert!(def.check(v).is_err() || combined, "{}", e);
                        if !combined {
                            proptest::prop_assert_eq!(e.key(), Some(def.key));
                            proptest::prop_assert_eq!(e.line(), Some(2));
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn edit_distance_basics() {
        assert_eq!(edit_distance("k3", "k1"), 1);
        assert_eq!(edit_distance("", "abc"), 3);
        assert_eq!(edit_distance("obsever", "observer"), 1);
        assert_eq!(closest("zzzzzz", &["k1", "k2"]), None);
        assert_eq!(closest("foo", &["log", "pid"]), None);
    }
}
