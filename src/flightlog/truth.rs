//! The SITL stub's truth CSV and merging it into flight records by vehicle time.
//!
//! The stub knows what fxtrack can only estimate: the true position and the disturbance
//! acceleration it injects. Merging them into the flight log lets the report show the
//! observer's estimate against the truth, as the paper's figures do in simulation.

use std::fs::File;
use std::path::Path;

use crate::control::types::Vec3;
use crate::flightlog::error::LogError;
use crate::flightlog::reader::{Cells, csv_error, open_csv};
use crate::flightlog::record::LogRecord;

/// The header of the SITL truth CSV, in file order.
pub const TRUTH_COLUMNS: [&str; 22] = [
    "t", "x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "acmd_x", "acmd_y", "acmd_z",
    "aapp_x", "aapp_y", "aapp_z", "dist_x", "dist_y", "dist_z", "mode", "armed", "offboard",
];

/// One row of the SITL truth (local NED).
#[derive(Debug, Clone, PartialEq)]
pub struct TruthRow {
    /// Vehicle time, s (the clock of [`LogRecord::vehicle_time`]).
    pub t: f64,
    /// True position, NED, m.
    pub p: Vec3,
    /// True velocity, NED, m/s.
    pub v: Vec3,
    /// Roll, pitch, yaw, rad.
    pub attitude: Vec3,
    /// Acceleration setpoint the stub received, NED, m/s^2.
    pub a_cmd: Vec3,
    /// Acceleration the stub applied (after its own response model), NED, m/s^2.
    pub a_applied: Vec3,
    /// True disturbance acceleration, NED, m/s^2.
    pub dist: Vec3,
    /// Flight mode name as the stub reports it.
    pub mode: String,
    /// Whether the vehicle was armed.
    pub armed: bool,
    /// Whether the vehicle was in offboard/guided control.
    pub offboard: bool,
}

/// Reads a truth CSV. Rows must be in non-decreasing, finite time.
pub fn read_truth(path: impl AsRef<Path>) -> Result<Vec<TruthRow>, LogError> {
    let path = path.as_ref();
    let file = File::open(path).map_err(|source| LogError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    read_truth_from(file, path)
}

/// Parses truth rows from any reader; `path` names the source in errors.
pub fn read_truth_from(reader: impl std::io::Read, path: &Path) -> Result<Vec<TruthRow>, LogError> {
    let mut csv = open_csv(reader, path, &TRUTH_COLUMNS)?;
    let mut row = csv::StringRecord::new();
    let mut rows: Vec<TruthRow> = Vec::new();
    loop {
        match csv.read_record(&mut row) {
            Ok(true) => {}
            Ok(false) => break,
            Err(source) => return Err(csv_error(path, source)),
        }
        let mut c = Cells::new(&row, &TRUTH_COLUMNS, path);
        let t = c.num()?;
        if !t.is_finite() {
            return Err(c.error("time must be finite"));
        }
        if rows.last().is_some_and(|prev| t < prev.t) {
            return Err(c.error("time goes backwards"));
        }
        rows.push(TruthRow {
            t,
            p: c.vec3()?,
            v: c.vec3()?,
            attitude: c.vec3()?,
            a_cmd: c.vec3()?,
            a_applied: c.vec3()?,
            dist: c.vec3()?,
            mode: c.text().to_owned(),
            armed: c.flag()?,
            offboard: c.flag()?,
        });
    }
    Ok(rows)
}

/// Fills `delta_true` (from `dist`) and `p_true` of each record by linear interpolation in
/// time between the truth rows around its `vehicle_time`.
///
/// `truth` must be sorted by `t` (as [`read_truth`] returns it). Records without a vehicle
/// time, or whose time lies outside `[truth[0].t, truth[last].t]`, are left unchanged.
/// Returns how many records were filled.
pub fn merge_truth(records: &mut [LogRecord], truth: &[TruthRow]) -> usize {
    let (Some(first), Some(last)) = (truth.first(), truth.last()) else {
        return 0;
    };
    let mut filled = 0;
    for rec in records.iter_mut() {
        let Some(tv) = rec.vehicle_time else { continue };
        // Also rejects NaN.
        if !(tv >= first.t && tv <= last.t) {
            continue;
        }
        // First row strictly after tv; it exists unless tv is the last time.
        let k = truth.partition_point(|r| r.t <= tv);
        let (p, dist) = match (k.checked_sub(1).and_then(|i| truth.get(i)), truth.get(k)) {
            (Some(a), Some(b)) => {
                // a.t <= tv < b.t, so the span is positive.
                let s = (tv - a.t) / (b.t - a.t);
                (a.p.lerp(&b.p, s), a.dist.lerp(&b.dist, s))
            }
            (Some(a), None) => (a.p, a.dist),
            // k == 0 would mean tv < first.t, excluded above.
            (None, _) => continue,
        };
        rec.p_true = Some(p);
        rec.delta_true = Some(dist);
        filled += 1;
    }
    filled
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flightlog::testutil::{TempDir, synthetic_log};

    const HEADER: &str = "t,x,y,z,vx,vy,vz,roll,pitch,yaw,acmd_x,acmd_y,acmd_z,aapp_x,aapp_y,\
                          aapp_z,dist_x,dist_y,dist_z,mode,armed,offboard\n";

    fn truth_csv() -> String {
        let mut s = HEADER.to_owned();
        s.push_str("100,0,0,-1,1,0,0,0,0,0,0,0,0,0,0,0,0.5,0,-1,OFFBOARD,1,1\n");
        s.push_str("100.5,1,2,-3,1,0,0,0,0,0,0,0,0,0,0,0,1.5,-2,-1,OFFBOARD,1,1\n");
        s.push_str("101,2,2,-3,1,0,0,0.1,0.2,0.3,0,0,0,0,0,0,0.5,-2,0,POSCTL,True,False\n");
        s
    }

    #[test]
    fn header_constant_matches_the_stub_contract() {
        assert_eq!(TRUTH_COLUMNS.join(",") + "\n", HEADER);
    }

    #[test]
    fn reads_truth_rows() {
        let dir = TempDir::new("truth-read");
        let path = dir.path().join("truth.csv");
        std::fs::write(&path, truth_csv()).expect("write");
        let rows = read_truth(&path).expect("reads");
        assert_eq!(rows.len(), 3);
        assert_eq!(rows[2].attitude, Vec3::new(0.1, 0.2, 0.3));
        assert_eq!(rows[2].mode, "POSCTL");
        assert!(rows[2].armed && !rows[2].offboard);
        assert_eq!(rows[1].dist, Vec3::new(1.5, -2.0, -1.0));
    }

    #[test]
    fn merge_interpolates_inside_the_span_only() {
        let truth = read_truth_from(truth_csv().as_bytes(), Path::new("t.csv")).expect("reads");
        let mut recs = synthetic_log(8, 0.01, 2.0, 1);
        let times = [
            Some(99.9),
            Some(100.0),
            Some(100.25),
            Some(100.75),
            Some(101.0),
            Some(101.1),
            None,
            Some(f64::NAN),
        ];
        for (r, tv) in recs.iter_mut().zip(times) {
            r.vehicle_time = tv;
            r.delta_true = None;
            r.p_true = None;
        }
        assert_eq!(merge_truth(&mut recs, &truth), 4);
        let p = |i: usize| recs[i].p_true;
        let d = |i: usize| recs[i].delta_true;
        assert_eq!(p(0), None);
        assert_eq!(p(1), Some(Vec3::new(0.0, 0.0, -1.0)));
        assert_eq!(d(1), Some(Vec3::new(0.5, 0.0, -1.0)));
        assert_eq!(p(2), Some(Vec3::new(0.5, 1.0, -2.0)));
        assert_eq!(d(2), Some(Vec3::new(1.0, -1.0, -1.0)));
        assert_eq!(p(3), Some(Vec3::new(1.5, 2.0, -3.0)));
        assert_eq!(d(3), Some(Vec3::new(1.0, -2.0, -0.5)));
        assert_eq!(p(4), Some(Vec3::new(2.0, 2.0, -3.0)));
        for i in 5..8 {
            assert_eq!((p(i), d(i)), (None, None), "record {i}");
        }
    }

    #[test]
    fn merge_with_no_truth_changes_nothing() {
        let mut recs = synthetic_log(3, 0.01, 2.0, 1);
        let before = recs.clone();
        assert_eq!(merge_truth(&mut recs, &[]), 0);
        assert_eq!(recs, before);
    }

    #[test]
    fn truth_errors_name_line_and_column() {
        let backwards = truth_csv().replace("101,2,2", "99,2,2");
        let err = read_truth_from(backwards.as_bytes(), Path::new("t.csv")).expect_err("order");
        assert!(
            matches!(
                err,
                LogError::Field {
                    line: 4,
                    column: "t",
                    ..
                }
            ),
            "{err:?}"
        );
        let bad_flag = truth_csv().replace("POSCTL,True", "POSCTL,maybe");
        let err = read_truth_from(bad_flag.as_bytes(), Path::new("t.csv")).expect_err("flag");
        assert!(
            matches!(
                err,
                LogError::Field {
                    line: 4,
                    column: "armed",
                    index: 21,
                    ..
                }
            ),
            "{err:?}"
        );
        assert!(
            err.to_string().starts_with("t.csv:4: column 21 `armed`"),
            "{err}"
        );
    }
}
