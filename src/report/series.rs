//! Plot data preparation: decimation that keeps spikes, and axis ranges that survive any
//! input (NaN, infinities, constants, huge values).

use std::ops::Range;

/// Values beyond this magnitude are not plotted: the axis arithmetic of the plotting
/// library overflows near `f64::MAX`, and a control log with such values is broken anyway.
const PLOT_LIMIT: f64 = 1e100;

/// True when a point can be plotted.
fn plottable(&(x, y): &(f64, f64)) -> bool {
    x.is_finite() && y.is_finite() && x.abs() <= PLOT_LIMIT && y.abs() <= PLOT_LIMIT
}

/// Reduces a series to at most about `max_points` points, dropping non-plottable ones.
///
/// The samples are cut into `max_points / 2` buckets of consecutive samples; each bucket
/// keeps its minimum and its maximum, in sample order, so a one-sample spike survives.
pub(crate) fn decimate(
    points: impl Iterator<Item = (f64, f64)>,
    max_points: usize,
) -> Vec<(f64, f64)> {
    let all: Vec<(f64, f64)> = points.filter(plottable).collect();
    let max_points = max_points.max(2);
    if all.len() <= max_points {
        return all;
    }
    let buckets = max_points / 2;
    let size = all.len().div_ceil(buckets);
    let mut out = Vec::with_capacity(2 * buckets);
    for chunk in all.chunks(size) {
        let (mut lo, mut hi) = (0, 0);
        for (i, p) in chunk.iter().enumerate() {
            if p.1 < chunk[lo].1 {
                lo = i;
            }
            if p.1 > chunk[hi].1 {
                hi = i;
            }
        }
        let (a, b) = if lo <= hi { (lo, hi) } else { (hi, lo) };
        out.push(chunk[a]);
        if b != a {
            out.push(chunk[b]);
        }
    }
    out
}

/// The `[min, max]` of the finite values, or `None` when there are none.
pub(crate) fn extent(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    values
        .filter(|v| v.is_finite() && v.abs() <= PLOT_LIMIT)
        .fold(None, |acc, v| match acc {
            None => Some((v, v)),
            Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
        })
}

/// An axis range around `[lo, hi]` with a margin of `pad` of the span; a zero span (or no
/// data) gets a unit-sized range so the axis still has ticks.
pub(crate) fn padded(extent: Option<(f64, f64)>, pad: f64) -> Range<f64> {
    let Some((lo, hi)) = extent else {
        return -1.0..1.0;
    };
    let span = hi - lo;
    if span > 1e-12 * lo.abs().max(hi.abs()) && span > f64::MIN_POSITIVE {
        let m = span * pad;
        (lo - m)..(hi + m)
    } else {
        let m = (lo.abs() * 0.1).max(1.0);
        (lo - m)..(hi + m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_series_pass_through_without_bad_points() {
        let pts = [
            (0.0, 1.0),
            (1.0, f64::NAN),
            (2.0, 3.0),
            (f64::INFINITY, 0.0),
            (3.0, 1e300),
        ];
        assert_eq!(decimate(pts.into_iter(), 100), vec![(0.0, 1.0), (2.0, 3.0)]);
    }

    #[test]
    fn decimation_bounds_the_size_and_keeps_a_spike() {
        let n = 1_000_000;
        let pts = (0..n).map(|i| {
            let t = i as f64 * 1e-3;
            let y = if i == 654_321 {
                50.0
            } else if i == 123_457 {
                -40.0
            } else {
                t.sin()
            };
            (t, y)
        });
        let out = decimate(pts, 4000);
        assert!(out.len() <= 4000 && out.len() >= 3000, "{}", out.len());
        assert!(out.contains(&(654_321.0 * 1e-3, 50.0)));
        assert!(out.contains(&(123_457.0 * 1e-3, -40.0)));
        assert!(out.windows(2).all(|w| w[0].0 < w[1].0), "time order kept");
        assert_eq!(out.first().map(|p| p.0), Some(0.0));
    }

    #[test]
    fn ranges_are_always_usable() {
        assert_eq!(padded(None, 0.05), -1.0..1.0);
        assert_eq!(padded(Some((2.0, 2.0)), 0.05), 1.0..3.0);
        assert_eq!(padded(Some((0.0, 10.0)), 0.05), -0.5..10.5);
        let r = padded(
            extent([f64::NAN, -1e100, 1e100, f64::INFINITY].into_iter()),
            0.05,
        );
        assert!(r.start.is_finite() && r.end.is_finite() && r.start < r.end);
        assert_eq!(extent([f64::NAN].into_iter()), None);
    }
}
