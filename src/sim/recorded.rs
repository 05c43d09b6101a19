//! A recorded estimate error replayed in the simulator: the difference between a real
//! autopilot's published estimate and its simulator's true state, so an offline run flies on
//! the same estimate errors a real flight had (an EKF's wander, its velocity bias, its
//! correlation between position and velocity), which no white or Gauss-Markov model has.
//!
//! The file is CSV with a header naming at least `t, ex, ey, ez, evx, evy, evz`: time in s
//! (increasing), position error in m and velocity error in m/s, local NED, estimate minus
//! truth. `sitl/autopilots/esterror.py` writes it from a real-SITL flight's `estimate.csv`
//! and `truth.csv`. The error is interpolated linearly at the simulated time, measured from
//! the file's first row, and the file is replayed from its start again when the run outlasts
//! it (at a seam the error jumps; the replay says how long the file is).

use std::path::Path;

use crate::control::types::Vec3;

/// The columns a recorded error file must have.
pub const COLUMNS: [&str; 7] = ["t", "ex", "ey", "ez", "evx", "evy", "evz"];

/// Why a recorded error file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum RecordedError {
    /// The file cannot be read or is not CSV.
    #[error("{path}: {reason}")]
    Read {
        /// The file.
        path: String,
        /// What went wrong.
        reason: String,
    },
    /// A row or column is unusable.
    #[error("{path}, row {row}: {reason}")]
    Row {
        /// The file.
        path: String,
        /// 1-based data row.
        row: usize,
        /// What is wrong with it.
        reason: String,
    },
}

/// A recorded estimate error, resampled for replay.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimateError {
    t: Vec<f64>,
    p: Vec<Vec3>,
    v: Vec<Vec3>,
}

impl EstimateError {
    /// Builds a recording from samples `(t, position error, velocity error)`; needs two or
    /// more, at strictly increasing finite times, with finite errors.
    pub fn from_samples(samples: &[(f64, Vec3, Vec3)]) -> Result<Self, String> {
        if samples.len() < 2 {
            return Err(format!("{} samples: need at least 2", samples.len()));
        }
        let t0 = samples[0].0;
        let mut out = Self {
            t: Vec::with_capacity(samples.len()),
            p: Vec::with_capacity(samples.len()),
            v: Vec::with_capacity(samples.len()),
        };
        for (i, (t, p, v)) in samples.iter().enumerate() {
            let finite = t.is_finite() && p.iter().chain(v.iter()).all(|x| x.is_finite());
            if !finite {
                return Err(format!("sample {}: not finite", i + 1));
            }
            if let Some(last) = out.t.last()
                && t - t0 <= *last
            {
                return Err(format!("sample {}: time {t} does not increase", i + 1));
            }
            out.t.push(t - t0);
            out.p.push(*p);
            out.v.push(*v);
        }
        Ok(out)
    }

    /// Reads a recording from a CSV file (see the module documentation).
    pub fn read(path: &Path) -> Result<Self, RecordedError> {
        let name = path.display().to_string();
        let read = |reason: String| RecordedError::Read {
            path: name.clone(),
            reason,
        };
        let mut reader = csv::Reader::from_path(path).map_err(|e| read(e.to_string()))?;
        let header = reader.headers().map_err(|e| read(e.to_string()))?.clone();
        let mut index = [0usize; 7];
        for (slot, col) in index.iter_mut().zip(COLUMNS) {
            *slot = header
                .iter()
                .position(|h| h.trim() == col)
                .ok_or_else(|| read(format!("no column {col:?} (needs {})", COLUMNS.join(", "))))?;
        }
        let mut samples = Vec::new();
        for (row, record) in reader.records().enumerate() {
            let bad = |reason: String| RecordedError::Row {
                path: name.clone(),
                row: row + 1,
                reason,
            };
            let record = record.map_err(|e| bad(e.to_string()))?;
            let mut x = [0.0; 7];
            for (value, (&i, col)) in x.iter_mut().zip(index.iter().zip(COLUMNS)) {
                let cell = record.get(i).unwrap_or("").trim();
                *value = cell
                    .parse::<f64>()
                    .map_err(|_| bad(format!("{col} = {cell:?} is not a number")))?;
            }
            samples.push((
                x[0],
                Vec3::new(x[1], x[2], x[3]),
                Vec3::new(x[4], x[5], x[6]),
            ));
        }
        Self::from_samples(&samples).map_err(read)
    }

    /// The span of the recording, s.
    pub fn span(&self) -> f64 {
        self.t[self.t.len() - 1]
    }

    /// The errors `(position, velocity)` at time `t` s of a run (replayed from the start
    /// again past the recording's end).
    pub fn at(&self, t: f64) -> (Vec3, Vec3) {
        let span = self.span();
        let t = if t >= 0.0 { t % span } else { 0.0 };
        let i = self
            .t
            .partition_point(|&x| x <= t)
            .clamp(1, self.t.len() - 1);
        let (t0, t1) = (self.t[i - 1], self.t[i]);
        let w = ((t - t0) / (t1 - t0)).clamp(0.0, 1.0);
        (
            self.p[i - 1] + (self.p[i] - self.p[i - 1]) * w,
            self.v[i - 1] + (self.v[i] - self.v[i - 1]) * w,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp() -> EstimateError {
        let s: Vec<_> = (0..5)
            .map(|k| {
                let t = 10.0 + k as f64;
                (
                    t,
                    Vec3::new(k as f64, 0.0, 0.0),
                    Vec3::new(0.0, -(k as f64), 0.0),
                )
            })
            .collect();
        EstimateError::from_samples(&s).expect("a valid recording")
    }

    #[test]
    fn it_interpolates_from_the_first_row_and_loops() {
        let r = ramp();
        assert_eq!(r.span(), 4.0);
        let (p, v) = r.at(1.5);
        assert!((p.x - 1.5).abs() < 1e-12 && (v.y + 1.5).abs() < 1e-12);
        // 5.5 s into a 4 s recording: 1.5 s into its second pass.
        assert!((r.at(5.5).0.x - 1.5).abs() < 1e-12);
    }

    #[test]
    fn bad_recordings_are_refused_with_the_reason() {
        let one = [(0.0, Vec3::zeros(), Vec3::zeros())];
        assert!(
            EstimateError::from_samples(&one)
                .expect_err("refused")
                .contains("at least 2")
        );
        let back = [
            (1.0, Vec3::zeros(), Vec3::zeros()),
            (0.5, Vec3::zeros(), Vec3::zeros()),
        ];
        assert!(
            EstimateError::from_samples(&back)
                .expect_err("refused")
                .contains("increase")
        );
        let nan = [
            (0.0, Vec3::zeros(), Vec3::zeros()),
            (1.0, Vec3::new(f64::NAN, 0.0, 0.0), Vec3::zeros()),
        ];
        assert!(
            EstimateError::from_samples(&nan)
                .expect_err("refused")
                .contains("finite")
        );
    }
}
