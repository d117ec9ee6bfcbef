//! Moré–Thuente line search, a transcription of MINPACK-2 `dcsrch`/`dcstep` (the version
//! L-BFGS-B 3.0 ships), kept as a state machine so the caller owns the evaluations.

/// L-BFGS-B's line-search constants: sufficient decrease, curvature, interval width.
const FTOL: f64 = 1e-3;
const GTOL: f64 = 0.9;
const XTOL: f64 = 0.1;
/// Steps are not allowed to go backwards.
const STPMIN: f64 = 0.0;
const XTRAPL: f64 = 1.1;
const XTRAPU: f64 = 4.0;
const P5: f64 = 0.5;
const P66: f64 = 0.66;

/// What `dcsrch` asks for next.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Task {
    /// Evaluate f and f' at this step.
    Evaluate(f64),
    /// The search ended at the step just evaluated: converged, or one of `dcsrch`'s
    /// warnings, which L-BFGS-B also accepts as a new iterate.
    Done,
}

/// One end of the current interval: step, function value, derivative.
#[derive(Debug, Clone, Copy)]
struct Point {
    stp: f64,
    f: f64,
    g: f64,
}

/// `dcsrch`'s saved state between evaluations.
#[derive(Debug, Clone)]
pub(crate) struct MoreThuente {
    stpmax: f64,
    brackt: bool,
    stage_one: bool,
    finit: f64,
    ginit: f64,
    gtest: f64,
    width: f64,
    width1: f64,
    x: Point,
    y: Point,
    stmin: f64,
    stmax: f64,
    stp: f64,
}

impl MoreThuente {
    /// `task = 'START'`: `f0`, `g0` at step 0 (g0 < 0 is the caller's job); the caller
    /// evaluates the first trial `stp` next.
    pub(crate) fn start(f0: f64, g0: f64, stp: f64, stpmax: f64) -> Self {
        let width = stpmax - STPMIN;
        let origin = Point {
            stp: 0.0,
            f: f0,
            g: g0,
        };
        Self {
            stpmax,
            brackt: false,
            stage_one: true,
            finit: f0,
            ginit: g0,
            gtest: FTOL * g0,
            width,
            width1: width / P5,
            x: origin,
            y: origin,
            stmin: 0.0,
            stmax: stp + XTRAPU * stp,
            stp,
        }
    }

    /// Feeds f and f' at the step last asked for.
    pub(crate) fn next(&mut self, f: f64, g: f64) -> Task {
        let stp = self.stp;
        let ftest = self.finit + stp * self.gtest;
        if self.stage_one && f <= ftest && g >= 0.0 {
            self.stage_one = false;
        }
        let rounding = self.brackt && (stp <= self.stmin || stp >= self.stmax);
        let xtol_met = self.brackt && self.stmax - self.stmin <= XTOL * self.stmax;
        let at_max = stp == self.stpmax && f <= ftest && g <= self.gtest;
        let at_min = stp == STPMIN && (f > ftest || g >= self.gtest);
        let converged = f <= ftest && g.abs() <= GTOL * (-self.ginit);
        if rounding || xtol_met || at_max || at_min || converged {
            return Task::Done;
        }

        let trial = Point { stp, f, g };
        if self.stage_one && f <= self.x.f && f > ftest {
            // The modified function psi(stp) = f(stp) - f(0) - gtest * stp.
            let shift = |p: Point| Point {
                stp: p.stp,
                f: p.f - p.stp * self.gtest,
                g: p.g - self.gtest,
            };
            let unshift = |p: Point| Point {
                stp: p.stp,
                f: p.f + p.stp * self.gtest,
                g: p.g + self.gtest,
            };
            let (mut x, mut y) = (shift(self.x), shift(self.y));
            self.stp = dcstep(
                &mut x,
                &mut y,
                shift(trial),
                &mut self.brackt,
                self.stmin,
                self.stmax,
            );
            self.x = unshift(x);
            self.y = unshift(y);
        } else {
            self.stp = dcstep(
                &mut self.x,
                &mut self.y,
                trial,
                &mut self.brackt,
                self.stmin,
                self.stmax,
            );
        }

        if self.brackt {
            if (self.y.stp - self.x.stp).abs() >= P66 * self.width1 {
                self.stp = self.x.stp + P5 * (self.y.stp - self.x.stp);
            }
            self.width1 = self.width;
            self.width = (self.y.stp - self.x.stp).abs();
            self.stmin = self.x.stp.min(self.y.stp);
            self.stmax = self.x.stp.max(self.y.stp);
        } else {
            self.stmin = self.stp + XTRAPL * (self.stp - self.x.stp);
            self.stmax = self.stp + XTRAPU * (self.stp - self.x.stp);
        }
        self.stp = self.stp.max(STPMIN).min(self.stpmax);
        if self.brackt
            && (self.stp <= self.stmin
                || self.stp >= self.stmax
                || self.stmax - self.stmin <= XTOL * self.stmax)
        {
            self.stp = self.x.stp;
        }
        Task::Evaluate(self.stp)
    }

    /// A trial gave a non-finite value. `dcsrch` would turn it into NaN steps, so instead the
    /// step is halved towards the best point, which keeps the search inside the region where
    /// the objective is defined (GPy's paramz maps such failures to f = inf, with the same aim).
    pub(crate) fn retreat(&mut self) -> Task {
        self.stp = self.x.stp + P5 * (self.stp - self.x.stp);
        self.brackt = true;
        // The failed step becomes the far end of the bracket; its value is unknown, so it gets a
        // huge finite one that keeps dcstep's interpolation finite.
        self.y = Point {
            stp: self.stp * 2.0 - self.x.stp,
            f: f64::MAX / 4.0,
            g: 0.0,
        };
        self.stmin = self.x.stp.min(self.y.stp);
        self.stmax = self.x.stp.max(self.y.stp);
        Task::Evaluate(self.stp)
    }
}

/// MINPACK-2 `dcstep`: a safeguarded cubic/quadratic step; updates the interval ends `x`
/// (best so far) and `y`, returns the new trial step.
fn dcstep(
    x: &mut Point,
    y: &mut Point,
    p: Point,
    brackt: &mut bool,
    stpmin: f64,
    stpmax: f64,
) -> f64 {
    let (stx, fx, dx) = (x.stp, x.f, x.g);
    let (sty, fy, dy) = (y.stp, y.f, y.g);
    let (stp, fp, dp) = (p.stp, p.f, p.g);
    let sgnd = dp * (dx / dx.abs());
    // The minimiser of the cubic through (stx, fx, dx) and (stp, fp, dp); `clamp_root` is
    // the only difference between the cases that use it.
    let cubic_gamma = |theta: f64, clamp_root: bool| {
        let s = theta.abs().max(dx.abs()).max(dp.abs());
        let disc = (theta / s).powi(2) - (dx / s) * (dp / s);
        s * if clamp_root { disc.max(0.0) } else { disc }.sqrt()
    };

    let stpf = if fp > fx {
        // Case 1: higher function value; the minimum is bracketed.
        let theta = 3.0 * (fx - fp) / (stp - stx) + dx + dp;
        let mut gamma = cubic_gamma(theta, false);
        if stp < stx {
            gamma = -gamma;
        }
        let p = (gamma - dx) + theta;
        let q = ((gamma - dx) + gamma) + dp;
        let stpc = stx + (p / q) * (stp - stx);
        let stpq = stx + ((dx / ((fx - fp) / (stp - stx) + dx)) / 2.0) * (stp - stx);
        *brackt = true;
        if (stpc - stx).abs() < (stpq - stx).abs() {
            stpc
        } else {
            stpc + (stpq - stpc) / 2.0
        }
    } else if sgnd < 0.0 {
        // Case 2: lower value, derivatives of opposite sign; the minimum is bracketed.
        let theta = 3.0 * (fx - fp) / (stp - stx) + dx + dp;
        let mut gamma = cubic_gamma(theta, false);
        if stp > stx {
            gamma = -gamma;
        }
        let p = (gamma - dp) + theta;
        let q = ((gamma - dp) + gamma) + dx;
        let stpc = stp + (p / q) * (stx - stp);
        let stpq = stp + (dp / (dp - dx)) * (stx - stp);
        *brackt = true;
        if (stpc - stp).abs() > (stpq - stp).abs() {
            stpc
        } else {
            stpq
        }
    } else if dp.abs() < dx.abs() {
        // Case 3: lower value, same sign, the derivative's magnitude decreases.
        let theta = 3.0 * (fx - fp) / (stp - stx) + dx + dp;
        let mut gamma = cubic_gamma(theta, true);
        if stp > stx {
            gamma = -gamma;
        }
        let p = (gamma - dp) + theta;
        let q = (gamma + (dx - dp)) + gamma;
        let r = p / q;
        let stpc = if r < 0.0 && gamma != 0.0 {
            stp + r * (stx - stp)
        } else if stp > stx {
            stpmax
        } else {
            stpmin
        };
        let stpq = stp + (dp / (dp - dx)) * (stx - stp);
        if *brackt {
            let s = if (stpc - stp).abs() < (stpq - stp).abs() {
                stpc
            } else {
                stpq
            };
            if stp > stx {
                s.min(stp + P66 * (sty - stp))
            } else {
                s.max(stp + P66 * (sty - stp))
            }
        } else {
            let s = if (stpc - stp).abs() > (stpq - stp).abs() {
                stpc
            } else {
                stpq
            };
            s.min(stpmax).max(stpmin)
        }
    } else if *brackt {
        // Case 4: lower value, same sign, the derivative does not decrease; use y.
        let theta = 3.0 * (fp - fy) / (sty - stp) + dy + dp;
        let s = theta.abs().max(dy.abs()).max(dp.abs());
        let mut gamma = s * ((theta / s).powi(2) - (dy / s) * (dp / s)).sqrt();
        if stp > sty {
            gamma = -gamma;
        }
        let p = (gamma - dp) + theta;
        let q = ((gamma - dp) + gamma) + dy;
        stp + (p / q) * (sty - stp)
    } else if stp > stx {
        stpmax
    } else {
        stpmin
    };

    if fp > fx {
        *y = p;
    } else {
        if sgnd < 0.0 {
            *y = *x;
        }
        *x = p;
    }
    stpf
}

#[cfg(test)]
mod tests {
    use super::*;

    /// phi(a) = (a - 2)^2 from phi'(0) = -4: the cubic fit finds the minimum after one bracket.
    #[test]
    fn quadratic_accepts_a_strong_wolfe_step() {
        let phi = |a: f64| ((a - 2.0).powi(2), 2.0 * (a - 2.0));
        let (f0, g0) = phi(0.0);
        let mut ls = MoreThuente::start(f0, g0, 1.0, 1e10);
        let (mut stp, mut n) = (1.0, 0);
        loop {
            n += 1;
            let (f, g) = phi(stp);
            match ls.next(f, g) {
                Task::Evaluate(a) => stp = a,
                Task::Done => break,
            }
        }
        let (f, g) = phi(stp);
        assert!(f <= f0 + 1e-3 * stp * g0, "sufficient decrease");
        assert!(g.abs() <= 0.9 * g0.abs(), "curvature");
        assert!(n <= 4, "{n} evaluations");
    }
}
