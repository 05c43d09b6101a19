//! Errors of the flight-log layer: IO, CSV structure, field parsing and the sidecar.

use std::path::PathBuf;

/// `:LINE` for a location, nothing for line 0 (not tied to one line).
pub fn at_line(line: u64) -> String {
    if line == 0 {
        String::new()
    } else {
        format!(":{line}")
    }
}

/// What a CSV error says, once.
fn csv_reason(e: &csv::Error) -> String {
    match e.kind() {
        csv::ErrorKind::Io(io) => io.to_string(),
        csv::ErrorKind::Utf8 { err, .. } => {
            format!("invalid UTF-8 in field {}", err.field() + 1)
        }
        csv::ErrorKind::UnequalLengths {
            expected_len, len, ..
        } => format!("{len} fields, expected {expected_len}"),
        _ => e.to_string(),
    }
}

/// A flight-log error. Parse errors name the file, the 1-based line and the column.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// The file could not be opened, created or written.
    #[error("{}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The CSV layer failed (structure, such as a row with the wrong number of fields, or IO).
    #[error("{}{}: {}", path.display(), at_line(*line), csv_reason(cause))]
    Csv {
        /// The file.
        path: PathBuf,
        /// Line of the offending record (0 when unknown).
        line: u64,
        /// The cause, stated in the message (the csv crate's own text repeats its cause and
        /// its position, which the message already gives).
        cause: csv::Error,
    },
    /// The file has no header row.
    #[error("{}: empty file (no header row)", path.display())]
    Empty {
        /// The file.
        path: PathBuf,
    },
    /// A header cell differs from the schema.
    #[error(
        "{}:{line}: header column {index} is `{found}`, expected `{expected}`",
        path.display()
    )]
    Header {
        /// The file.
        path: PathBuf,
        /// Line of the header.
        line: u64,
        /// 1-based column number.
        index: usize,
        /// The name the schema has there.
        expected: &'static str,
        /// The name found (empty when the header is too short).
        found: String,
    },
    /// A field does not parse.
    #[error(
        "{}:{line}: column {index} `{column}`: {reason} (found `{value}`)",
        path.display()
    )]
    Field {
        /// The file.
        path: PathBuf,
        /// 1-based line of the record.
        line: u64,
        /// 1-based column number.
        index: usize,
        /// Column name.
        column: &'static str,
        /// The cell as found.
        value: String,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// A MAVLink telemetry log holds nothing usable.
    #[error("{}: {message}", path.display())]
    Tlog {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The JSON sidecar does not parse (the cause names its line and column).
    #[error("{}", path.display())]
    Sidecar {
        /// The sidecar file.
        path: PathBuf,
        /// The cause.
        source: serde_json::Error,
    },
}
