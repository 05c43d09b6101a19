//! The JSON sidecar of a flight log (`<log>.json` next to `<log>.csv`): provenance and the
//! full configuration of the run, so a log can be interpreted without the command line.

use std::fs::File;
use std::io::{self, Write as _};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

use crate::atomic_file::{Access, write_atomic};
use crate::flightlog::error::LogError;

/// Which command produced the log.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Source {
    /// `fxtrack sim`: the offline plant.
    Sim,
    /// `fxtrack fly`: a real or SITL vehicle over MAVLink.
    Fly,
    /// `fxtrack demo`: the bundled SITL demonstration.
    Demo,
}

impl Source {
    /// The name stored in the sidecar (`sim`, `fly`, `demo`).
    pub fn name(self) -> &'static str {
        match self {
            Source::Sim => "sim",
            Source::Fly => "fly",
            Source::Demo => "demo",
        }
    }
}

/// The frame of the log's `x, y, z` columns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Frame {
    /// MAVLink local NED (z down), used in flight.
    Ned,
    /// The paper's frame (z up), used by the `paper` scenario.
    Zup,
}

impl Frame {
    /// The name stored in the sidecar (`ned`, `zup`).
    pub fn name(self) -> &'static str {
        match self {
            Frame::Ned => "ned",
            Frame::Zup => "zup",
        }
    }
}

/// What a log's sidecar records about the run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sidecar {
    /// Version of fxtrack that wrote the log.
    pub fxtrack_version: String,
    /// Which command produced the log.
    pub source: Source,
    /// Frame of the `x, y, z` columns.
    pub frame: Frame,
    /// Control scheme name (e.g. `afxdo-adp`, `pid`).
    pub scheme: String,
    /// The full configuration and parameter snapshot, as the caller serialised it.
    #[serde(default)]
    pub config: serde_json::Value,
    /// Wall-clock start of the run, UTC, RFC 3339 (e.g. `2025-01-02T03:04:05.678Z`).
    pub start_time: String,
    /// Free-form remarks (warnings during the run, failsafes, ...).
    #[serde(default)]
    pub notes: Vec<String>,
    /// Anything else the caller wants to keep (metrics, vehicle identity, ...).
    #[serde(default)]
    pub extra: serde_json::Value,
    /// Who was heard on the vehicle link, one row per MAVLink sender (empty for
    /// simulations).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub link_senders: Vec<SenderRow>,
}

/// One sender heard on a link: frames received and gaps in its sequence numbers. Gaps are
/// frames lost in transit only for the vehicle's own stream (`vehicle`); for others (ground
/// stations whose frames the autopilot forwards selectively) they count frames not
/// forwarded.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SenderRow {
    /// MAVLink system id.
    pub system_id: u32,
    /// MAVLink component id.
    pub component_id: u8,
    /// Frames received.
    pub frames: u64,
    /// Frames missing from its sequence.
    pub sequence_gaps: u64,
    /// Whether this is the vehicle's autopilot.
    pub vehicle: bool,
}

impl Sidecar {
    /// A sidecar for a run starting now, with this build's version, no notes and no extra.
    pub fn new(
        source: Source,
        frame: Frame,
        scheme: impl Into<String>,
        config: serde_json::Value,
    ) -> Self {
        Self {
            fxtrack_version: env!("CARGO_PKG_VERSION").to_owned(),
            source,
            frame,
            scheme: scheme.into(),
            config,
            start_time: rfc3339(SystemTime::now()),
            notes: Vec::new(),
            extra: serde_json::Value::Null,
            link_senders: Vec::new(),
        }
    }

    /// Writes the sidecar of the log at `csv_path` ([`sidecar_path`]); returns its path.
    pub fn write_next_to(&self, csv_path: impl AsRef<Path>) -> Result<PathBuf, LogError> {
        let path = sidecar_path(csv_path.as_ref());
        self.write(&path)?;
        Ok(path)
    }

    /// Writes the sidecar to `path` as pretty-printed JSON, atomically: on any error (a full
    /// disk) no partial sidecar is left behind, and an existing one is untouched.
    pub fn write(&self, path: &Path) -> Result<(), LogError> {
        let mut bytes = serde_json::to_vec_pretty(self).map_err(|source| LogError::Sidecar {
            path: path.to_path_buf(),
            source,
        })?;
        bytes.push(b'\n');
        write_atomic(path, Access::Default, |f| f.write_all(&bytes)).map_err(|source| {
            LogError::Io {
                path: path.to_path_buf(),
                source,
            }
        })
    }

    /// Reads a sidecar from `path`.
    pub fn read(path: &Path) -> Result<Self, LogError> {
        let file = File::open(path).map_err(|source| LogError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_reader(io::BufReader::new(file), path)
    }

    /// Parses a sidecar; `path` names the source in errors.
    pub fn from_reader(reader: impl io::Read, path: &Path) -> Result<Self, LogError> {
        serde_json::from_reader(reader).map_err(|source| LogError::Sidecar {
            path: path.to_path_buf(),
            source,
        })
    }
}

/// The sidecar path of a log: `<log>.csv` -> `<log>.json`.
pub fn sidecar_path(csv_path: &Path) -> PathBuf {
    csv_path.with_extension("json")
}

/// Formats a time as UTC RFC 3339 with millisecond precision, e.g. `1970-01-01T00:00:00.000Z`.
pub fn rfc3339(time: SystemTime) -> String {
    // Milliseconds since the epoch, negative before it.
    let ms: i128 = match time.duration_since(UNIX_EPOCH) {
        Ok(d) => d.as_millis() as i128,
        Err(e) => -(e.duration().as_millis() as i128),
    };
    let secs = ms.div_euclid(1000);
    let milli = ms.rem_euclid(1000);
    let days = secs.div_euclid(86_400);
    let sod = secs.rem_euclid(86_400);
    let (y, m, d) = civil_from_days(days);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}.{milli:03}Z",
        sod / 3600,
        sod % 3600 / 60,
        sod % 60
    )
}

/// The proleptic Gregorian date of a day count since 1970-01-01 (H. Hinnant's algorithm).
fn civil_from_days(days: i128) -> (i128, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097); // [0, 146096]
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365; // [0, 399]
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100); // [0, 365]
    let mp = (5 * doy + 2) / 153; // [0, 11], March-based
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = yoe + era * 400 + i128::from(m <= 2);
    (y, m, d)
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;

    fn at(secs: u64, millis: u64) -> String {
        rfc3339(UNIX_EPOCH + Duration::from_millis(secs * 1000 + millis))
    }

    #[test]
    fn rfc3339_known_instants() {
        assert_eq!(at(0, 0), "1970-01-01T00:00:00.000Z");
        assert_eq!(at(951_782_400, 0), "2000-02-29T00:00:00.000Z"); // leap day of a /400 year
        assert_eq!(at(1_709_251_199, 999), "2024-02-29T23:59:59.999Z");
        assert_eq!(at(1_735_689_600, 5), "2025-01-01T00:00:00.005Z");
        assert_eq!(at(4_107_542_400, 0), "2100-03-01T00:00:00.000Z"); // 2100 is no leap year
        assert_eq!(
            rfc3339(UNIX_EPOCH - Duration::from_millis(1)),
            "1969-12-31T23:59:59.999Z"
        );
    }

    #[test]
    fn sidecar_round_trips_and_uses_lowercase_names() {
        let mut s = Sidecar::new(
            Source::Demo,
            Frame::Zup,
            "afxdo-adp",
            serde_json::json!({"observer": {"k1": 10.0}}),
        );
        s.notes.push("a note".into());
        s.extra = serde_json::json!({"seed": 7});
        let json = serde_json::to_string(&s).expect("serialisable");
        assert!(json.contains(r#""source":"demo""#), "{json}");
        assert!(json.contains(r#""frame":"zup""#), "{json}");
        assert!(json.contains(r#""fxtrack_version":"0.1.0""#), "{json}");
        let back = Sidecar::from_reader(json.as_bytes(), Path::new("x.json")).expect("parses");
        assert_eq!(back, s);
        assert_eq!(s.start_time.len(), "1970-01-01T00:00:00.000Z".len());
    }

    #[test]
    fn malformed_sidecar_names_the_file_and_line() {
        let err = Sidecar::from_reader(&b"{\n\"source\": 3\n}"[..], Path::new("run.json"))
            .expect_err("not a sidecar");
        let msg = crate::Chain(&err).to_string();
        assert!(msg.starts_with("run.json: "), "{msg}");
        assert!(msg.contains("line 2"), "{msg}");
    }

    #[test]
    fn sidecar_path_replaces_the_extension() {
        assert_eq!(
            sidecar_path(Path::new("a/run.csv")),
            Path::new("a/run.json")
        );
        assert_eq!(sidecar_path(Path::new("run")), Path::new("run.json"));
    }
}
