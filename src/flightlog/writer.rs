//! Streams [`LogRecord`]s to a flight-log CSV (columns in [`COLUMNS`]).
//!
//! Floats are written with Rust's shortest round-trip formatting (`{}`), so the reader
//! gets bit-identical `f64`s back. Rows are formatted through one reused buffer: after the
//! first row a write allocates nothing beyond what the csv crate's own buffer needs.

use std::fmt::Write as _;
use std::fs::File;
use std::io;
use std::path::{Path, PathBuf};

use crate::control::types::{MAX_BASIS, Vec3};
use crate::flightlog::error::LogError;
use crate::flightlog::record::LogRecord;
use crate::flightlog::schema::COLUMNS;

/// Writes a flight log, one row per [`LogRecord`], after a header row.
///
/// Buffered; the buffer is flushed on drop (ignoring errors, as a destructor must), so
/// call [`LogWriter::finish`] to learn about IO errors.
#[derive(Debug)]
pub struct LogWriter<W: io::Write> {
    csv: csv::Writer<W>,
    /// Formatting buffer reused for every number.
    buf: String,
    /// The file (or a name for it) for error messages.
    path: PathBuf,
    /// Rows written, header included (the line number of the last row).
    lines: u64,
}

impl LogWriter<File> {
    /// Creates (or truncates) the CSV at `path` and writes the header.
    pub fn create(path: impl AsRef<Path>) -> Result<Self, LogError> {
        let path = path.as_ref();
        let file = File::create(path).map_err(|source| LogError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_writer(file, path)
    }
}

impl<W: io::Write> LogWriter<W> {
    /// Writes the header to `inner`; `name` identifies the destination in errors.
    pub fn from_writer(inner: W, name: impl Into<PathBuf>) -> Result<Self, LogError> {
        let csv = csv::WriterBuilder::new()
            .has_headers(false)
            .from_writer(inner);
        let mut writer = Self {
            csv,
            buf: String::with_capacity(32),
            path: name.into(),
            lines: 0,
        };
        let result = writer.csv.write_record(COLUMNS);
        writer.check(result)?;
        Ok(writer)
    }

    /// Appends one record.
    pub fn write(&mut self, rec: &LogRecord) -> Result<(), LogError> {
        let result = self.write_row(rec);
        self.check(result)
    }

    /// Flushes buffered rows to the underlying writer.
    pub fn flush(&mut self) -> Result<(), LogError> {
        self.csv.flush().map_err(|source| LogError::Io {
            path: self.path.clone(),
            source,
        })
    }

    /// Flushes and returns the underlying writer; reports any IO error.
    pub fn finish(mut self) -> Result<W, LogError> {
        self.flush()?;
        let path = self.path;
        self.csv.into_inner().map_err(|e| LogError::Io {
            path,
            source: e.into_error(),
        })
    }

    /// Records written so far (the header not counted).
    pub fn rows(&self) -> u64 {
        self.lines.saturating_sub(1)
    }

    fn check(&mut self, result: csv::Result<()>) -> Result<(), LogError> {
        self.lines += 1;
        result.map_err(|cause| LogError::Csv {
            path: self.path.clone(),
            line: self.lines,
            cause,
        })
    }

    fn write_row(&mut self, rec: &LogRecord) -> csv::Result<()> {
        let mut row = Row {
            csv: &mut self.csv,
            buf: &mut self.buf,
        };
        let (r, s, o) = (&rec.reference, &rec.state, &rec.output);
        row.num(rec.t)?;
        row.opt(rec.vehicle_time)?;
        row.vec3(&r.p)?;
        row.vec3(&r.v)?;
        row.vec3(&r.a)?;
        row.vec3(&s.p)?;
        row.vec3(&s.v)?;
        row.nums(o.e.iter())?;
        row.vec3(&o.delta_hat)?;
        row.opt_vec3(rec.delta_true.as_ref())?;
        row.opt_vec3(rec.p_true.as_ref())?;
        row.nums(o.lambda1.iter())?;
        row.nums(o.lambda2.iter())?;
        row.vec3(&o.u_f)?;
        row.vec3(&o.u_q)?;
        row.vec3(&o.v_q)?;
        row.vec3(&o.u)?;
        row.vec3(&o.u_unlimited)?;
        row.csv.write_field(if o.limited { "1" } else { "0" })?;
        let len = o.w.len.min(MAX_BASIS);
        row.nums(o.w.values[..len].iter())?;
        for _ in len..MAX_BASIS {
            row.empty()?;
        }
        row.num(o.value)?;
        row.num(o.cost)?;
        row.num(o.cost_e)?;
        row.num(o.cost_v)?;
        row.csv.write_field(&rec.phase)?;
        row.csv.write_field(&rec.supervisor)?;
        row.csv.write_record(None::<&[u8]>)
    }
}

/// One row being written: the csv writer plus the number buffer.
struct Row<'a, W: io::Write> {
    csv: &'a mut csv::Writer<W>,
    buf: &'a mut String,
}

impl<W: io::Write> Row<'_, W> {
    fn num(&mut self, x: f64) -> csv::Result<()> {
        self.buf.clear();
        // Formatting into a String cannot fail.
        let _ = write!(self.buf, "{x}");
        self.csv.write_field(self.buf.as_bytes())
    }

    fn nums<'x>(&mut self, xs: impl Iterator<Item = &'x f64>) -> csv::Result<()> {
        xs.into_iter().try_for_each(|&x| self.num(x))
    }

    fn vec3(&mut self, v: &Vec3) -> csv::Result<()> {
        self.nums(v.iter())
    }

    fn empty(&mut self) -> csv::Result<()> {
        self.csv.write_field([])
    }

    fn opt(&mut self, x: Option<f64>) -> csv::Result<()> {
        match x {
            Some(x) => self.num(x),
            None => self.empty(),
        }
    }

    fn opt_vec3(&mut self, v: Option<&Vec3>) -> csv::Result<()> {
        match v {
            Some(v) => self.vec3(v),
            None => (0..3).try_for_each(|_| self.empty()),
        }
    }
}
