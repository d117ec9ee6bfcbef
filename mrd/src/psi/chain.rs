//! The psi chain rule for a set of points: `dL_dpsi1` and `dL_dpsi2` into each point's mu
//! and S and, in training, the kernel and Z (GPy's `_psi1compDer`, `_psi2compDer`), each
//! point's block reduced by the tile pass ([`psi2_tile_sums`]) and then to per-dim sums
//! ([`point_terms`]).
use super::point_sums::{point_sums, ZUpdate};
use super::prep::{padded_len, pairs, PsiPrep};
use super::tiles::{psi2_tile_sums, TileSums, TILE};
use crate::kern::RbfGradient;
use crate::lanes::Simd;

/// A symmetric `dL_dpsi2`, packed as the psi2 chain rule reads it.
#[derive(Clone, Debug, Default)]
pub struct Psi2Weights {
    /// `g2[a, b]`, packed (P).
    g: Vec<f64>,
}

impl Psi2Weights {
    /// From `g2` (M x M row-major, symmetric).
    pub fn new(prep: &PsiPrep, g2: &[f64]) -> Self {
        let m = prep.m;
        Self {
            g: pairs(m).map(|(a, b)| g2[a * m + b]).collect(),
        }
    }
}

/// The gradient of the parameters shared by all points: kernel and Z.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SharedGrad {
    pub kern: RbfGradient,
    /// M x Q row-major.
    pub z: Vec<f64>,
}

impl SharedGrad {
    pub fn zeros(m: usize, q: usize) -> Self {
        Self {
            kern: RbfGradient::zeros(q),
            z: vec![0.0; m * q],
        }
    }
}

/// Accumulators of the shared gradient inside one chunk of points, Z transposed (Q x M) so
/// that the per-point loops over inducing points write contiguously instead of with stride Q.
#[derive(Clone, Debug, Default)]
pub struct SharedSums {
    pub(super) kern: RbfGradient,
    pub(super) zt: Vec<f64>,
}

impl SharedSums {
    pub(super) fn zeros(m: usize, q: usize) -> Self {
        Self {
            kern: RbfGradient::zeros(q),
            zt: vec![0.0; q * m],
        }
    }

    pub(super) fn reset(&mut self) {
        self.kern.variance = 0.0;
        self.kern.lengthscale.fill(0.0);
        self.zt.fill(0.0);
    }

    /// Adds these sums into `total` (callers add chunks in a fixed order).
    pub(super) fn add_to(&self, total: &mut SharedGrad) {
        total.kern.add(&self.kern);
        let q = self.kern.lengthscale.len();
        let m = self.zt.len() / q;
        for (i, row) in total.z.chunks_exact_mut(q).enumerate() {
            for (d, g) in row.iter_mut().enumerate() {
                *g += self.zt[d * m + i];
            }
        }
    }
}

/// Where one point's gradient goes: its own mu and S rows, and (training only) the shared
/// kernel accumulator.
pub struct PointGrad<'a> {
    pub dmu: &'a mut [f64],
    pub ds: &'a mut [f64],
    pub shared: Option<&'a mut SharedSums>,
}

/// `sum_i v_i` in eight interleaved accumulators (one running sum is a serial chain).
#[inline(always)]
fn lane_sum(v: &[f64]) -> f64 {
    let chunks = v.chunks_exact(8);
    let tail: f64 = chunks.remainder().iter().sum();
    let mut lanes = [0.0; 8];
    for c in chunks {
        for l in 0..8 {
            lanes[l] += c[l];
        }
    }
    lanes.iter().sum::<f64>() + tail
}

/// One point's inputs to [`point_terms`]: psi1's and psi2's chain rule reduced to M-vectors,
/// each zero-padded to mp entries.
pub struct PointSums<'a> {
    /// `t1 = psi1 .* dL_dpsi1` and its sum.
    t1: &'a [f64],
    s1: f64,
    /// `T = dL_dpsi2 .* psi2n`: its row sums and their sum, its diagonal, and the tile
    /// pass's `y` ((Q + 1) x mp, [`TileSums`]).
    r: &'a [f64],
    total: f64,
    diag: &'a [f64],
    y: &'a [f64],
}

simd_dispatch! {
    /// One point's chain rule through psi1 and psi2 into mu, S and (training) the kernel
    /// and Z (GPy's `_psi1compDer` and `_psi2compDer` for one point), one pass over the
    /// inducing points per dim for the sums and, in training, Z's terms. With `t = mu -
    /// zbar`: `sum T t = mu sum T - r'z`, `sum T t^2 = mu^2 sum T - 2 mu r'z + (r'z^2 +
    /// z'Tz) / 2`, `sum T dz^2 = 2 (r'z^2 - z'Tz)`, where `z_q' T z_q = z_q' (T Z)_q` and
    /// `(T Z)_a = y_a + T_aa z_a`; Z gets `r_a (2 d mu - (1 / l^2 + d) z_a) + cw (T Z)_a`
    /// with `cw = 1 / l^2 - d` from psi2 and `-t1_a (z_a - mu) / (S + l^2)` from psi1.
    pub fn point_terms => point_terms_impl(
        prep: &'a PsiPrep, point: (&'a [f64], &'a [f64]), sums: &'a PointSums<'a>,
        out: &'a mut PointGrad<'a>,
    )
}

#[inline(always)]
fn point_terms_impl<S: Simd>(
    simd: S,
    prep: &PsiPrep,
    (mu, s): (&[f64], &[f64]),
    sums: &PointSums<'_>,
    out: &mut PointGrad<'_>,
) {
    let (m, mp) = (prep.m, prep.mp);
    let PointSums {
        t1,
        s1,
        r,
        total,
        diag,
        y,
    } = *sums;
    for d in 0..prep.q {
        let (den, dd, mu_d) = (s[d] + prep.l2[d], prep.precision(s, d), mu[d]);
        let zd = &prep.zt_pad()[d * mp..(d + 1) * mp];
        let inputs = [zd, t1, r, diag, &y[d * mp..(d + 1) * mp]];
        let update = out.shared.as_deref_mut().map(|sh| ZUpdate {
            cr: 2.0 * dd * mu_d,
            cz: prep.inv_l2[d] + dd,
            cw: prep.inv_l2[d] - dd,
            inv_den: 1.0 / den,
            zt: &mut sh.zt[d * m..(d + 1) * m],
        });
        let [a1, a2, rz, rz2, zw] = point_sums(simd, inputs, m, mu_d, update).map(|v| v.sum());
        // psi1.
        out.dmu[d] += a1 / den;
        out.ds[d] += 0.5 * (a2 / den - s1) / den;
        // psi2.
        let st = mu_d * total - rz;
        let st2 = mu_d * mu_d * total - 2.0 * mu_d * rz + 0.5 * (rz2 + zw);
        out.dmu[d] += -2.0 * dd * st;
        out.ds[d] += 2.0 * dd * dd * st2 - dd * total;
        if let Some(sh) = out.shared.as_deref_mut() {
            let l = prep.lengthscale[d];
            sh.kern.lengthscale[d] += (a2 / den + s[d] * prep.inv_l2[d] * s1) * l / den;
            let sdz2 = 2.0 * rz2 - 2.0 * zw;
            sh.kern.lengthscale[d] += total * 2.0 * s[d] * dd / l
                + sdz2 * 0.5 * prep.inv_l2[d] / l
                + 2.0 * l * dd * dd * st2;
        }
    }
    if let Some(sh) = out.shared.as_deref_mut() {
        sh.kern.variance += (s1 + 2.0 * total) / prep.variance;
    }
}

/// One point's buffers of the psi chain rule ([`chain_rule`]).
#[derive(Clone, Debug, Default)]
pub struct Psi2GradScratch {
    /// Row sums of `T` (mp, zero past M).
    pub(super) r: Vec<f64>,
    /// The diagonal of `T` (mp, zero past M).
    pub(super) diag: Vec<f64>,
    /// The tile pass's sums ((Q + 1) x mp, see [`TileSums`]).
    pub(super) y: Vec<f64>,
    /// A row group's sums along its rows ((Q + 1) x 8).
    pub(super) along: Vec<f64>,
    /// `psi1 .* dL_dpsi1` of the point (mp, zero past M).
    pub(super) t1: Vec<f64>,
}

impl Psi2GradScratch {
    pub fn new(m: usize, q: usize) -> Self {
        let mp = padded_len(m);
        Self {
            r: vec![0.0; mp],
            diag: vec![0.0; mp],
            y: vec![0.0; (q + 1) * mp],
            along: vec![0.0; (q + 1) * TILE],
            t1: vec![0.0; mp],
        }
    }
}

/// The psi chain rule for `k` points whose psi1 rows and `dL_dpsi1` rows are `psi1` (k x
/// M each) and whose packed blocks are `blocks` (k x P), point by point into `dmu`, `ds`
/// (k x Q, added to) and `shared` (training): per point `T = dL_dpsi2 .* psi2n` is reduced
/// to `T Z`, its row sums and diagonal ([`psi2_tile_sums`]), and [`point_terms`] does the
/// rest. Returns `sum_n sum T_n`, the points' share of `sum dL_dpsi2 .* psi2`.
#[allow(clippy::too_many_arguments)]
pub fn chain_rule(
    prep: &PsiPrep,
    (mu, s): (&[f64], &[f64]),
    (psi1, dl_dpsi1): (&[f64], &[f64]),
    blocks: &[f64],
    weights: &Psi2Weights,
    scratch: &mut Psi2GradScratch,
    (dmu, ds): (&mut [f64], &mut [f64]),
    mut shared: Option<&mut SharedSums>,
) -> f64 {
    let (m, q, mp, p_len) = (prep.m, prep.q, prep.mp, prep.num_pairs());
    let Psi2GradScratch {
        r,
        diag,
        y,
        along,
        t1,
    } = scratch;
    let mut sum = 0.0;
    let rows = psi1.chunks_exact(m).zip(dl_dpsi1.chunks_exact(m));
    for (i, ((block, (dmu_i, ds_i)), (psi1_i, dl_i))) in blocks
        .chunks_exact(p_len)
        .zip(dmu.chunks_exact_mut(q).zip(ds.chunks_exact_mut(q)))
        .zip(rows)
        .enumerate()
    {
        let span = i * q..(i + 1) * q;
        let point = (&mu[span.clone()], &s[span]);
        for ((t, p), g) in t1.iter_mut().zip(psi1_i).zip(dl_i) {
            *t = p * g;
        }
        let tiles = TileSums {
            diag: &mut diag[..m],
            y: &mut y[..],
            along: &mut along[..],
        };
        psi2_tile_sums(prep, &weights.g, block, tiles);
        for ((rv, &dv), &yv) in r[..m].iter_mut().zip(diag.iter()).zip(&y[q * mp..]) {
            *rv = dv + yv;
        }
        let sums = PointSums {
            t1,
            s1: lane_sum(&t1[..m]),
            r,
            total: lane_sum(&r[..m]),
            diag,
            y,
        };
        let mut out = PointGrad {
            dmu: dmu_i,
            ds: ds_i,
            shared: shared.as_deref_mut(),
        };
        point_terms(prep, point, &sums, &mut out);
        sum += sums.total;
    }
    sum
}
