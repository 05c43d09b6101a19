//! Parses a flight-log CSV (and its JSON sidecar) back into [`LogRecord`]s.
//!
//! The reader accepts exactly what [`LogWriter`](super::LogWriter) writes: the header must
//! match [`COLUMNS`], every number must parse as `f64`, optional groups are all empty or
//! all present. Errors name the file, the line and the column.

use std::fs::File;
use std::io;
use std::path::{Path, PathBuf};

use crate::control::types::{MAX_BASIS, Reference, StateEstimate, StepOutput, Vec3, Vec6, Weights};
use crate::flightlog::error::LogError;
use crate::flightlog::record::LogRecord;
use crate::flightlog::schema::COLUMNS;
use crate::flightlog::sidecar::{Sidecar, sidecar_path};

/// Reads the log at `csv_path` and, when it exists, its sidecar (`<log>.json`).
pub fn read_log(csv_path: impl AsRef<Path>) -> Result<(Option<Sidecar>, Vec<LogRecord>), LogError> {
    let csv_path = csv_path.as_ref();
    let file = File::open(csv_path).map_err(|source| LogError::Io {
        path: csv_path.to_path_buf(),
        source,
    })?;
    let records = read_records(file, csv_path)?;
    let side = sidecar_path(csv_path);
    let sidecar = match File::open(&side) {
        Ok(file) => Some(Sidecar::from_reader(io::BufReader::new(file), &side)?),
        Err(e) if e.kind() == io::ErrorKind::NotFound => None,
        Err(source) => return Err(LogError::Io { path: side, source }),
    };
    Ok((sidecar, records))
}

/// Parses log records from any reader; `name` identifies the source in errors.
///
/// A log cut off in the middle of its last line (the disk filled up, or the process died,
/// while the row was being written) reads as the complete rows before it, with a warning:
/// only a malformed line that is the last one and has no line end is dropped; any other is
/// an error.
pub fn read_records(
    reader: impl io::Read,
    name: impl Into<PathBuf>,
) -> Result<Vec<LogRecord>, LogError> {
    let path = name.into();
    let mut csv = open_csv(LastByte::new(reader), &path, &COLUMNS)?;
    let mut row = csv::StringRecord::new();
    let mut records = Vec::new();
    loop {
        let parsed = match csv.read_record(&mut row) {
            Ok(true) => parse_record(&mut Cells::new(&row, &COLUMNS, &path)),
            Ok(false) => break,
            Err(source) => Err(csv_error(&path, source)),
        };
        match parsed {
            Ok(record) => records.push(record),
            Err(e) if cut_off_here(&mut csv) => {
                tracing::warn!(
                    "{}: the last line is incomplete (the log was cut off: a full disk or a \
                     crash) and is left out; {} complete rows read ({})",
                    path.display(),
                    records.len(),
                    crate::Chain(&e)
                );
                break;
            }
            Err(e) => return Err(e),
        }
    }
    Ok(records)
}

/// Whether the record just read was the input's last and the input ends without a line end.
fn cut_off_here<R: io::Read>(csv: &mut csv::Reader<LastByte<R>>) -> bool {
    let mut rest = csv::StringRecord::new();
    matches!(csv.read_record(&mut rest), Ok(false)) && csv.get_ref().last != Some(b'\n')
}

/// A reader that remembers the last byte it passed on (after the end: the input's last).
struct LastByte<R> {
    inner: R,
    last: Option<u8>,
}

impl<R> LastByte<R> {
    fn new(inner: R) -> Self {
        Self { inner, last: None }
    }
}

impl<R: io::Read> io::Read for LastByte<R> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let n = self.inner.read(buf)?;
        if let Some(&b) = buf[..n].last() {
            self.last = Some(b);
        }
        Ok(n)
    }
}

/// Opens a CSV stream and checks that its header is exactly `columns`.
pub(crate) fn open_csv<R: io::Read>(
    reader: R,
    path: &Path,
    columns: &'static [&'static str],
) -> Result<csv::Reader<R>, LogError> {
    let mut csv = csv::ReaderBuilder::new()
        .has_headers(true)
        .from_reader(reader);
    let header = csv.headers().map_err(|e| csv_error(path, e))?.clone();
    if header.is_empty() {
        return Err(LogError::Empty {
            path: path.to_path_buf(),
        });
    }
    let line = header.position().map_or(1, |p| p.line());
    for (i, &expected) in columns.iter().enumerate() {
        let found = header.get(i).unwrap_or("");
        if found != expected {
            return Err(LogError::Header {
                path: path.to_path_buf(),
                line,
                index: i + 1,
                expected,
                found: found.to_owned(),
            });
        }
    }
    if let Some(extra) = header.get(columns.len()) {
        return Err(LogError::Header {
            path: path.to_path_buf(),
            line,
            index: columns.len() + 1,
            expected: "(end of header)",
            found: extra.to_owned(),
        });
    }
    Ok(csv)
}

pub(crate) fn csv_error(path: &Path, cause: csv::Error) -> LogError {
    let line = cause.position().map_or(0, |p| p.line());
    LogError::Csv {
        path: path.to_path_buf(),
        line,
        cause,
    }
}

fn parse_record(c: &mut Cells<'_>) -> Result<LogRecord, LogError> {
    let t = c.num()?;
    let vehicle_time = c.opt()?;
    let reference = Reference {
        p: c.vec3()?,
        v: c.vec3()?,
        a: c.vec3()?,
    };
    let state = StateEstimate {
        p: c.vec3()?,
        v: c.vec3()?,
    };
    let e = c.vec6()?;
    let delta_hat = c.vec3()?;
    let delta_true = c.opt_vec3()?;
    let p_true = c.opt_vec3()?;
    let lambda1 = c.vec6()?;
    let lambda2 = c.vec6()?;
    let u_f = c.vec3()?;
    let u_q = c.vec3()?;
    let v_q = c.vec3()?;
    let u = c.vec3()?;
    let u_unlimited = c.vec3()?;
    let limited = c.flag()?;
    let w = c.weights()?;
    let value = c.num()?;
    let cost = c.num()?;
    let cost_e = c.num()?;
    let cost_v = c.num()?;
    let phase = c.text().to_owned();
    let supervisor = c.text().to_owned();
    Ok(LogRecord {
        t,
        reference,
        state,
        output: StepOutput {
            u,
            u_unlimited,
            limited,
            e,
            delta_hat,
            lambda1,
            lambda2,
            u_f,
            u_q,
            v_q,
            w,
            value,
            cost,
            cost_e,
            cost_v,
        },
        vehicle_time,
        delta_true,
        p_true,
        phase,
        supervisor,
    })
}

/// A cursor over the cells of one CSV row that knows the column names, for error messages.
pub(crate) struct Cells<'a> {
    row: &'a csv::StringRecord,
    columns: &'static [&'static str],
    path: &'a Path,
    line: u64,
    index: usize,
}

impl<'a> Cells<'a> {
    pub(crate) fn new(
        row: &'a csv::StringRecord,
        columns: &'static [&'static str],
        path: &'a Path,
    ) -> Self {
        let line = row.position().map_or(0, |p| p.line());
        Self {
            row,
            columns,
            path,
            line,
            index: 0,
        }
    }

    /// The next cell (empty past the end of the row, which the csv reader rules out).
    pub(crate) fn text(&mut self) -> &'a str {
        let cell = self.row.get(self.index).unwrap_or("");
        self.index += 1;
        cell
    }

    /// An error about the cell just taken.
    pub(crate) fn error(&self, reason: &'static str) -> LogError {
        self.error_at(self.index.saturating_sub(1), reason)
    }

    /// An error about the cell at 0-based index `i`, quoting that cell.
    pub(crate) fn error_at(&self, i: usize, reason: &'static str) -> LogError {
        LogError::Field {
            path: self.path.to_path_buf(),
            line: self.line,
            index: i + 1,
            column: self.columns.get(i).copied().unwrap_or("?"),
            value: self.row.get(i).unwrap_or("").to_owned(),
            reason,
        }
    }

    pub(crate) fn opt(&mut self) -> Result<Option<f64>, LogError> {
        let cell = self.text();
        if cell.is_empty() {
            return Ok(None);
        }
        cell.parse::<f64>()
            .map(Some)
            .map_err(|_| self.error("not a number"))
    }

    pub(crate) fn num(&mut self) -> Result<f64, LogError> {
        self.opt()?
            .ok_or_else(|| self.error("empty cell where a number is required"))
    }

    pub(crate) fn vec3(&mut self) -> Result<Vec3, LogError> {
        Ok(Vec3::new(self.num()?, self.num()?, self.num()?))
    }

    fn vec6(&mut self) -> Result<Vec6, LogError> {
        let mut v = Vec6::zeros();
        for x in v.iter_mut() {
            *x = self.num()?;
        }
        Ok(v)
    }

    /// Three cells that are all empty (`None`) or all numbers.
    fn opt_vec3(&mut self) -> Result<Option<Vec3>, LogError> {
        let first = self.index;
        let x = self.opt()?;
        let y = self.opt()?;
        let z = self.opt()?;
        match (x, y, z) {
            (Some(x), Some(y), Some(z)) => Ok(Some(Vec3::new(x, y, z))),
            (None, None, None) => Ok(None),
            (x, y, _) => {
                // Name the first cell that breaks the pattern set by the first one.
                let odd = if x.is_some() != y.is_some() { 1 } else { 2 };
                Err(self.error_at(
                    first + odd,
                    "the three cells of this vector must be all empty or all numbers",
                ))
            }
        }
    }

    /// `0` or `1`; `true`/`false` are accepted as well.
    pub(crate) fn flag(&mut self) -> Result<bool, LogError> {
        match self.text() {
            "1" | "true" | "True" => Ok(true),
            "0" | "false" | "False" => Ok(false),
            _ => Err(self.error("expected 0 or 1")),
        }
    }

    /// The weight block: numbers, then empty cells beyond the basis size.
    fn weights(&mut self) -> Result<Weights, LogError> {
        let mut w = Weights::default();
        let mut ended = false;
        for slot in w.values.iter_mut().take(MAX_BASIS) {
            match self.opt()? {
                Some(x) if !ended => {
                    *slot = x;
                    w.len += 1;
                }
                Some(_) => {
                    return Err(
                        self.error("a weight after an empty weight cell (w_0.. fill without gaps)")
                    );
                }
                None => ended = true,
            }
        }
        Ok(w)
    }
}

#[cfg(test)]
mod tests {
    use std::io::Write as _;

    use proptest::prelude::*;

    use super::*;
    use crate::flightlog::LogWriter;
    use crate::flightlog::sidecar::{Frame, Source};
    use crate::flightlog::testutil::{TempDir, floats, synthetic_log};

    fn to_csv(records: &[LogRecord]) -> Vec<u8> {
        let mut w = LogWriter::from_writer(Vec::new(), "mem.csv").expect("header");
        for r in records {
            w.write(r).expect("row");
        }
        w.finish().expect("flush to memory")
    }

    fn assert_same(a: &[LogRecord], b: &[LogRecord]) {
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(b) {
            assert_eq!(x, y);
            let (fx, fy) = (floats(x), floats(y));
            assert_eq!(fx.len(), fy.len());
            for (i, (p, q)) in fx.iter().zip(&fy).enumerate() {
                assert!(
                    p.to_bits() == q.to_bits() || (p.is_nan() && q.is_nan()),
                    "float {i}: {p:e} vs {q:e}"
                );
            }
        }
    }

    /// Every f64 except NaN (which never compares equal): normals, subnormals, +-0, +-inf.
    fn float() -> impl Strategy<Value = f64> {
        use proptest::num::f64 as pf;
        pf::POSITIVE | pf::NEGATIVE | pf::NORMAL | pf::SUBNORMAL | pf::ZERO | pf::INFINITE
    }

    fn vec3() -> impl Strategy<Value = Vec3> {
        prop::array::uniform3(float()).prop_map(Vec3::from)
    }

    fn vec6() -> impl Strategy<Value = Vec6> {
        prop::array::uniform6(float()).prop_map(Vec6::from)
    }

    prop_compose! {
        fn output()(
            u in vec3(), u_unlimited in vec3(), limited in any::<bool>(), e in vec6(),
            delta_hat in vec3(), lambda1 in vec6(), lambda2 in vec6(),
            u_f in vec3(), u_q in vec3(), v_q in vec3(),
            w in prop::collection::vec(float(), 0..=MAX_BASIS),
            value in float(), cost in float(), cost_e in float(), cost_v in float(),
        ) -> StepOutput {
            let mut weights = Weights { len: w.len(), ..Weights::default() };
            weights.values[..w.len()].copy_from_slice(&w);
            StepOutput {
                u, u_unlimited, limited, e, delta_hat, lambda1, lambda2, u_f, u_q, v_q,
                w: weights, value, cost, cost_e, cost_v,
            }
        }
    }

    prop_compose! {
        fn record()(
            t in float(), rp in vec3(), rv in vec3(), ra in vec3(), sp in vec3(), sv in vec3(),
            output in output(),
            vehicle_time in prop::option::of(float()),
            delta_true in prop::option::of(vec3()),
            p_true in prop::option::of(vec3()),
            phase in any::<String>(),
            supervisor in any::<String>(),
        ) -> LogRecord {
            LogRecord {
                t,
                reference: Reference { p: rp, v: rv, a: ra },
                state: StateEstimate { p: sp, v: sv },
                output, vehicle_time, delta_true, p_true, phase, supervisor,
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn csv_round_trip_is_exact(records in prop::collection::vec(record(), 0..8)) {
            let bytes = to_csv(&records);
            let back = read_records(&bytes[..], "mem.csv").expect("reads what it wrote");
            assert_same(&records, &back);
        }
    }

    #[test]
    fn synthetic_log_round_trips() {
        let records = synthetic_log(500, 0.01, 2.0, 1);
        let back = read_records(&to_csv(&records)[..], "mem.csv").expect("reads");
        assert_same(&records, &back);
    }

    #[test]
    fn nan_and_infinities_are_written_and_read_back() {
        let mut r = synthetic_log(1, 0.01, 2.0, 1).remove(0);
        r.t = 0.5;
        r.output.u.x = f64::NAN;
        r.output.e[4] = f64::INFINITY;
        r.output.value = f64::NEG_INFINITY;
        let bytes = to_csv(std::slice::from_ref(&r));
        let text = String::from_utf8(bytes.clone()).expect("utf-8");
        assert!(text.contains(",NaN,"), "{text}");
        assert!(text.contains(",inf,") && text.contains(",-inf,"), "{text}");
        let back = read_records(&bytes[..], "mem.csv")
            .expect("reads")
            .remove(0);
        assert!(back.output.u.x.is_nan());
        assert_eq!(back.output.e[4], f64::INFINITY);
        assert_eq!(back.output.value, f64::NEG_INFINITY);
    }

    #[test]
    fn empty_cells_stand_for_none_and_unused_weights() {
        let mut r = synthetic_log(1, 0.01, 2.0, 1).remove(0);
        r.vehicle_time = None;
        r.delta_true = None;
        r.p_true = None;
        r.output.w.len = 2;
        r.output.w.values[2..].fill(0.0);
        r.output.limited = true;
        let text = String::from_utf8(to_csv(&[r])).expect("utf-8");
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().expect("header").split(',').collect();
        assert_eq!(header, COLUMNS);
        let cells: Vec<&str> = lines.next().expect("row").split(',').collect();
        let cell = |name: &str| cells[COLUMNS.iter().position(|c| *c == name).expect("column")];
        assert_eq!(cell("t_vehicle"), "");
        assert_eq!(cell("delta_y"), "");
        assert_eq!(cell("ptrue_z"), "");
        assert_ne!(cell("w_1"), "");
        assert_eq!(cell("w_2"), "");
        assert_eq!(cell("w_20"), "");
        assert_eq!(cell("limited"), "1");
        assert_eq!(cell("phase"), "hold");
        assert_eq!(cell("supervisor"), "ok");
    }

    /// A log of three records with one cell of row `row` (0-based) replaced.
    fn corrupt(row: usize, column: &str, value: &str) -> Vec<u8> {
        let text = String::from_utf8(to_csv(&synthetic_log(3, 0.01, 2.0, 1))).expect("utf-8");
        let col = COLUMNS.iter().position(|c| *c == column).expect("column");
        let mut out = String::new();
        for (i, line) in text.lines().enumerate() {
            let mut cells: Vec<String> = line.split(',').map(str::to_owned).collect();
            if i == row + 1 {
                cells[col] = value.to_owned();
            }
            out.push_str(&cells.join(","));
            out.push('\n');
        }
        out.into_bytes()
    }

    #[test]
    fn a_bad_number_is_reported_with_file_line_and_column() {
        let err = read_records(&corrupt(1, "ev_y", "1.2.3")[..], "run.csv").expect_err("bad");
        match &err {
            LogError::Field {
                line,
                index,
                column,
                value,
                ..
            } => {
                assert_eq!(*line, 3);
                assert_eq!(*column, "ev_y");
                assert_eq!(*index, 22);
                assert_eq!(value, "1.2.3");
            }
            other => panic!("unexpected error {other:?}"),
        }
        let msg = err.to_string();
        assert!(msg.starts_with("run.csv:3: column 22 `ev_y`"), "{msg}");
    }

    #[test]
    fn malformed_groups_and_flags_are_rejected_with_their_column() {
        let cases = [
            (0, "J", "", "J"),
            (2, "delta_y", "", "delta_y"),
            (0, "ptrue_x", "", "ptrue_y"),
            (0, "limited", "yes", "limited"),
            (1, "w_3", "", "w_4"),
        ];
        for (row, col, value, named) in cases {
            let err = read_records(&corrupt(row, col, value)[..], "run.csv").expect_err(col);
            match err {
                LogError::Field { line, column, .. } => {
                    assert_eq!(line, row as u64 + 2, "{col}");
                    assert_eq!(column, named, "{col}");
                }
                other => panic!("{col}: unexpected error {other:?}"),
            }
        }
    }

    #[test]
    fn wrong_field_count_and_header_are_errors() {
        let mut text = String::from_utf8(to_csv(&synthetic_log(2, 0.01, 2.0, 1))).expect("utf-8");
        text.push_str("1,2,3\n");
        let err = read_records(text.as_bytes(), "run.csv").expect_err("short row");
        assert!(matches!(err, LogError::Csv { line: 4, .. }), "{err:?}");
        assert!(err.to_string().starts_with("run.csv:4: "), "{err}");

        let renamed = text.replacen("ep_y", "ep_q", 1);
        let err = read_records(renamed.as_bytes(), "run.csv").expect_err("header");
        assert!(
            matches!(err, LogError::Header { index: 19, expected: "ep_y", ref found, .. } if found == "ep_q"),
            "{err:?}"
        );
        let err = read_records(&b""[..], "run.csv").expect_err("empty");
        assert!(matches!(err, LogError::Empty { .. }), "{err:?}");
    }

    #[test]
    fn read_log_finds_the_sidecar_and_drop_flushes() {
        let dir = TempDir::new("read-log");
        let path = dir.path().join("run.csv");
        let records = synthetic_log(50, 0.02, 2.0, 3);
        {
            let mut w = LogWriter::create(&path).expect("create");
            for r in &records {
                w.write(r).expect("row");
            }
            // Dropped without finish(): the rows must still reach the file.
        }
        let (sidecar, back) = read_log(&path).expect("reads");
        assert!(sidecar.is_none());
        assert_same(&records, &back);

        let side = Sidecar::new(Source::Sim, Frame::Zup, "pid", serde_json::json!({"k": 1}));
        assert_eq!(
            side.write_next_to(&path).expect("sidecar"),
            dir.path().join("run.json")
        );
        let (sidecar, _) = read_log(&path).expect("reads");
        assert_eq!(sidecar, Some(side));

        std::fs::File::create(dir.path().join("run.json"))
            .and_then(|mut f| f.write_all(b"{ not json"))
            .expect("overwrite");
        let err = read_log(&path).expect_err("bad sidecar");
        assert!(matches!(err, LogError::Sidecar { .. }), "{err:?}");
        let err = read_log(dir.path().join("missing.csv")).expect_err("missing");
        assert!(matches!(err, LogError::Io { .. }), "{err:?}");
    }

    /// A writer that accepts `room` bytes, then fails.
    #[derive(Debug)]
    struct Full {
        room: usize,
    }

    impl io::Write for Full {
        fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
            if self.room == 0 {
                return Err(io::Error::new(io::ErrorKind::StorageFull, "disk full"));
            }
            let n = buf.len().min(self.room);
            self.room -= n;
            Ok(n)
        }
        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn finish_reports_io_errors() {
        let mut w = LogWriter::from_writer(Full { room: 100 }, "full.csv")
            .expect("header fits in the buffer");
        for r in &synthetic_log(3, 0.01, 2.0, 1) {
            w.write(r).expect("rows fit in the buffer");
        }
        let err = w.finish().expect_err("disk full");
        assert!(matches!(err, LogError::Io { .. }), "{err:?}");
        let msg = crate::Chain(&err).to_string();
        assert_eq!(msg.matches("disk full").count(), 1, "{msg}");
    }

    #[test]
    fn a_log_cut_off_in_its_last_line_reads_up_to_the_cut() {
        let records = synthetic_log(20, 0.01, 2.0, 1);
        let bytes = to_csv(&records);
        let last_start = bytes[..bytes.len() - 1]
            .iter()
            .rposition(|&b| b == b'\n')
            .expect("rows")
            + 1;
        // Cut anywhere inside the last row: the 19 complete rows, exactly.
        for cut in [last_start + 1, last_start + 40, bytes.len() - 30] {
            let back = read_records(&bytes[..cut], "cut.csv").expect("reads the complete rows");
            assert_same(&records[..19], &back);
        }
        // Only the final line end missing: the last row is whole and kept.
        let back = read_records(&bytes[..bytes.len() - 1], "cut.csv").expect("reads");
        assert_same(&records, &back);
        // A malformed last row that does end its line is corruption, not a cut: an error.
        let mut bad = bytes[..last_start + 40].to_vec();
        bad.push(b'\n');
        let err = read_records(&bad[..], "bad.csv").expect_err("malformed");
        assert!(err.to_string().starts_with("bad.csv:21:"), "{err}");
        // So is a malformed row before the end, even when the file ends without a line end.
        let mut mid = bytes[..last_start].to_vec();
        mid.splice(last_start - 20..last_start - 20, *b",extra");
        mid.extend_from_slice(&bytes[last_start..bytes.len() - 1]);
        let err = read_records(&mid[..], "mid.csv").expect_err("malformed");
        assert!(err.to_string().starts_with("mid.csv:20:"), "{err}");
    }
}
