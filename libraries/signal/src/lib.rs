//! Signal processing shared by the live preprocessor and the offline training path, so that a
//! model is trained on exactly what the operator computes at run time.

/// Causal running median over the last `window` samples, per channel.
#[derive(Clone, Debug)]
pub struct CausalMedian {
    window: usize,
    history: Vec<std::collections::VecDeque<f64>>,
    scratch: Vec<f64>,
}

impl CausalMedian {
    pub fn new(channels: usize, window: usize) -> CausalMedian {
        let window = window.max(1);
        CausalMedian {
            window,
            history: vec![std::collections::VecDeque::with_capacity(window); channels],
            scratch: Vec::with_capacity(window),
        }
    }

    /// Pushes one sample and writes the medians of the last `window` samples into `out`.
    /// Until the window is full the median is over what has arrived.
    pub fn push(&mut self, sample: &[f64], out: &mut [f64]) {
        for ((h, &x), o) in self.history.iter_mut().zip(sample).zip(out.iter_mut()) {
            if h.len() == self.window {
                h.pop_front();
            }
            h.push_back(x);
            self.scratch.clear();
            self.scratch.extend(h.iter().copied());
            *o = median(&mut self.scratch);
        }
    }
}

/// Median of a slice (mean of the middle two for even lengths); NaNs sort last.
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Offline causal median of a whole series of rows (same result as feeding `CausalMedian`).
pub fn median_filter(rows: &[Vec<f64>], window: usize) -> Vec<Vec<f64>> {
    let channels = rows.first().map_or(0, Vec::len);
    let mut f = CausalMedian::new(channels, window);
    rows.iter()
        .map(|r| {
            let mut out = vec![0.0; channels];
            f.push(r, &mut out);
            out
        })
        .collect()
}

/// Natural cubic spline through (t, y) evaluated at `at`; `t` strictly increasing.
pub fn cubic_resample(t: &[f64], y: &[f64], at: &[f64]) -> Vec<f64> {
    let n = t.len();
    if n < 3 {
        return at.iter().map(|&x| linear(t, y, x)).collect();
    }
    // Second derivatives by the tridiagonal system of a natural spline (Thomas algorithm).
    let mut m = vec![0.0; n];
    let mut c = vec![0.0; n];
    let mut d = vec![0.0; n];
    for i in 1..n - 1 {
        let h0 = t[i] - t[i - 1];
        let h1 = t[i + 1] - t[i];
        let a = h0;
        let b = 2.0 * (h0 + h1);
        let rhs = 6.0 * ((y[i + 1] - y[i]) / h1 - (y[i] - y[i - 1]) / h0);
        let denom = b - a * c[i - 1];
        c[i] = h1 / denom;
        d[i] = (rhs - a * d[i - 1]) / denom;
    }
    for i in (1..n - 1).rev() {
        m[i] = d[i] - c[i] * m[i + 1];
    }
    at.iter()
        .map(|&x| {
            let k = match t.partition_point(|&ti| ti <= x) {
                0 => 0,
                p if p >= n => n - 2,
                p => p - 1,
            };
            let h = t[k + 1] - t[k];
            let a = (t[k + 1] - x) / h;
            let b = (x - t[k]) / h;
            a * y[k]
                + b * y[k + 1]
                + ((a * a * a - a) * m[k] + (b * b * b - b) * m[k + 1]) * h * h / 6.0
        })
        .collect()
}

/// Online resampling of a stream onto another rate: the natural cubic of [`cubic_resample`]
/// (the offline path's spline) through the newest few samples, evaluated where asked and
/// clamped into their span, so it never extrapolates.
pub struct CausalResampler {
    knots: std::collections::VecDeque<(u64, Vec<f64>)>,
    capacity: usize,
}

impl CausalResampler {
    /// `capacity` samples span the spline (at least 3 make it cubic).
    pub fn new(capacity: usize) -> CausalResampler {
        CausalResampler {
            knots: std::collections::VecDeque::with_capacity(capacity),
            capacity: capacity.max(2),
        }
    }

    /// Adds a sample; one not newer than the newest is ignored (the spline needs increasing
    /// times, and a late sample must not move the estimate back).
    pub fn push(&mut self, stamp_ns: u64, row: &[f64]) {
        if self.newest_ns().is_some_and(|t| stamp_ns <= t) {
            return;
        }
        if self.knots.len() == self.capacity {
            self.knots.pop_front();
        }
        self.knots.push_back((stamp_ns, row.to_vec()));
    }

    pub fn newest_ns(&self) -> Option<u64> {
        self.knots.back().map(|k| k.0)
    }

    /// Mean interval between the samples held (None with fewer than two).
    pub fn interval_ns(&self) -> Option<u64> {
        let (first, last) = (self.knots.front()?.0, self.knots.back()?.0);
        let gaps = self.knots.len().checked_sub(1).filter(|&g| g > 0)?;
        Some((last - first) / gaps as u64)
    }

    /// The stream at `t_ns` (clamped into the held span); false when nothing is held.
    pub fn at(&self, t_ns: u64, out: &mut [f64]) -> bool {
        let (Some(first), Some(last)) = (self.knots.front(), self.knots.back()) else {
            return false;
        };
        let t = t_ns.clamp(first.0, last.0);
        let times: Vec<f64> = self
            .knots
            .iter()
            .map(|k| (k.0 - first.0) as f64 * 1e-9)
            .collect();
        let at = [(t - first.0) as f64 * 1e-9];
        for (c, o) in out.iter_mut().enumerate() {
            let column: Vec<f64> = self.knots.iter().map(|k| k.1[c]).collect();
            *o = cubic_resample(&times, &column, &at)[0];
        }
        true
    }
}

/// Piecewise-linear (t, y) at `x`; `t` strictly increasing.
pub fn linear(t: &[f64], y: &[f64], x: f64) -> f64 {
    match t.len() {
        0 => f64::NAN,
        1 => y[0],
        _ => {
            let k = t.partition_point(|&ti| ti <= x).clamp(1, t.len() - 1) - 1;
            let w = (x - t[k]) / (t[k + 1] - t[k]);
            y[k] + w * (y[k + 1] - y[k])
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_removes_a_spike_causally() {
        let rows: Vec<Vec<f64>> = [1.0, 1.0, 9.0, 1.0, 1.0].iter().map(|&x| vec![x]).collect();
        let out = median_filter(&rows, 3);
        assert_eq!(
            out.iter().map(|r| r[0]).collect::<Vec<_>>(),
            vec![1.0, 1.0, 1.0, 1.0, 1.0]
        );
    }

    #[test]
    fn online_resampling_follows_a_line_without_extrapolating() {
        let mut r = CausalResampler::new(4);
        let mut out = [0.0];
        assert!(!r.at(0, &mut out));
        for i in 0..10u64 {
            r.push(i * 10_000_000, &[i as f64]);
        }
        r.push(50_000_000, &[-100.0]); // late: ignored
        assert_eq!(r.interval_ns(), Some(10_000_000));
        assert!(r.at(85_000_000, &mut out));
        assert!((out[0] - 8.5).abs() < 1e-9, "{}", out[0]);
        r.at(500_000_000, &mut out);
        assert!((out[0] - 9.0).abs() < 1e-12, "clamped to the newest sample");
    }

    #[test]
    fn spline_reproduces_knots_and_lines() {
        let t: Vec<f64> = (0..6).map(f64::from).collect();
        let y: Vec<f64> = t.iter().map(|x| 2.0 * x + 1.0).collect();
        let at = [0.0, 0.5, 2.25, 5.0];
        for (x, v) in at.iter().zip(cubic_resample(&t, &y, &at)) {
            assert!((v - (2.0 * x + 1.0)).abs() < 1e-12);
        }
    }
}
