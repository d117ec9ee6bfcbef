//! Psi statistics of q(X) = prod_n N(mu_n, diag S_n) for the RBF-ARD kernel, and their
//! chain rule (GPy `rbf_psi_comp.py`: `psicomputations`, `_psi1compDer`, `_psi2compDer`).
//!
//! psi1 is formed in log space per row and exponentiated, as GPy does. psi2n, one point's
//! M x M block, is symmetric, so only its upper triangle is kept, row by row, each row padded
//! to whole SIMD vectors ([`PackedLayout`]). With `d_q = 1 / (2 S_q + l_q^2)` the exponent
//! of entry `(a, b)` splits into an n-independent part `kz = -sum_q (z_aq - z_bq)^2 / (4 l_q^2)`
//! (kept exact), per-point scalars, per-row terms `h[a] + h[b]` and a cross term
//! `sum_q (-d_q z_aq / 2) z_bq`; one fused kernel forms the exponent lane by lane along a row,
//! exponentiates it and adds the block into the running psi2 sum.
//!
//! The chain rule needs, per point, the block `T = dL_dpsi2 .* psi2n` only through its
//! products with the columns of `[1, Z]`: `r = T 1` and `V_q = T z_q`, which is how GPy's
//! `Lpsi2sum / Lpsi2Z / Lpsi2Z2 / Lpsi2Z2p` contractions read when expanded (`z_q' T z_q =
//! z_q' V_q`, and Z's `sum_n (1 / l^2 - d_n) T_n Z` is `sum_n cw_n V_n`). One sweep over the
//! packed block gives both, the row part reduced across lanes and the column part added
//! lane-wise.
//!
//! Every point's packed block is kept between the forward pass and the chain rule (N x P,
//! about 8.6 MB for N = 200, M = 100), because dL_dpsi2 is known only after psi2 has been
//! summed and rebuilding the blocks costs their `exp` again. Work is split into fixed chunks
//! of points that do not depend on the number of threads, and partial sums are added in chunk
//! order, so results are bit-identical run to run.
use std::ops::Range;

use rayon::prelude::*;

use crate::kern::{Rbf, RbfGradient};
use crate::matrix::Matrix;

/// Points per parallel chunk. Fixed, so the chunking (and every sum's order) depends on N
/// only.
const CHUNK_POINTS: usize = 16;
/// Lanes of the psi2 row kernels; every packed row is a whole number of them.
const LANES: usize = 8;
/// Columns of `[1, Z]` contracted per sweep of a block: their row accumulators stay in
/// registers (3 divides Q + 1 = 9, the HSI2020 model's column count).
const GROUP: usize = 3;

/// The upper triangle of a symmetric M x M matrix, row by row: row `a` holds `b = a..m` and
/// then padding up to a multiple of [`LANES`], so the kernels never handle a ragged tail.
/// Padding entries are finite and carry zero weight wherever they are summed.
#[derive(Clone, Debug)]
pub struct PackedLayout {
    m: usize,
    /// Offset of each row, and the total length at the end (M + 1).
    start: Vec<usize>,
}

impl PackedLayout {
    pub fn new(m: usize) -> Self {
        let mut start = Vec::with_capacity(m + 1);
        start.push(0);
        for a in 0..m {
            start.push(start[a] + (m - a).next_multiple_of(LANES));
        }
        Self { m, start }
    }

    /// Packed length P (padding included).
    pub fn len(&self) -> usize {
        self.start[self.m]
    }

    /// Whether M is 0.
    pub fn is_empty(&self) -> bool {
        self.m == 0
    }

    /// Length of the per-column arrays the kernels index by `b`: a row's lanes reach
    /// `b < M + LANES`.
    fn width(&self) -> usize {
        self.m + LANES
    }

    /// Packed range of row `a`.
    fn row(&self, a: usize) -> Range<usize> {
        self.start[a]..self.start[a + 1]
    }

    /// `(a, b, index)` of every real entry, `a <= b`.
    pub fn entries(&self) -> impl Iterator<Item = (usize, usize, usize)> + '_ {
        (0..self.m).flat_map(move |a| (a..self.m).map(move |b| (a, b, self.start[a] + b - a)))
    }

    /// The full symmetric M x M matrix (row-major) of a packed one.
    pub fn unpack(&self, packed: &[f64]) -> Vec<f64> {
        let m = self.m;
        let mut full = vec![0.0; m * m];
        for (a, b, i) in self.entries() {
            full[a * m + b] = packed[i];
            full[b * m + a] = packed[i];
        }
        full
    }
}

/// Quantities of one view's kernel and Z shared by every point.
#[derive(Clone, Debug)]
pub struct PsiPrep {
    m: usize,
    q: usize,
    variance: f64,
    lengthscale: Vec<f64>,
    l2: Vec<f64>,
    inv_l2: Vec<f64>,
    layout: PackedLayout,
    /// The columns of `[1, Z]`, each padded with zeros to the layout's width, then zero
    /// columns up to a multiple of [`GROUP`] (row-major, columns x width).
    cols: Vec<f64>,
    /// `-sum_q (z_aq - z_bq)^2 / (4 l_q^2)`, packed (padding 0).
    kz: Vec<f64>,
}

impl PsiPrep {
    pub fn new(kern: &Rbf, z: &Matrix) -> Self {
        let (m, q) = (z.rows(), z.cols());
        let layout = PackedLayout::new(m);
        let width = layout.width();
        let l2: Vec<f64> = kern.lengthscale.iter().map(|l| l * l).collect();
        let inv_l2 = kern.inv_l2();
        let mut cols = vec![0.0; (q + 1).next_multiple_of(GROUP) * width];
        cols[..m].fill(1.0);
        for i in 0..m {
            for d in 0..q {
                cols[(d + 1) * width + i] = z.get(i, d);
            }
        }
        let mut kz = vec![0.0; layout.len()];
        for (a, b, i) in layout.entries() {
            for (d, &w) in inv_l2.iter().enumerate() {
                let (za, zb) = (z.get(a, d), z.get(b, d));
                kz[i] -= 0.25 * (za - zb) * (za - zb) * w;
            }
        }
        Self {
            m,
            q,
            variance: kern.variance,
            lengthscale: kern.lengthscale.clone(),
            l2,
            inv_l2,
            layout,
            cols,
            kz,
        }
    }

    pub fn num_inducing(&self) -> usize {
        self.m
    }

    pub fn input_dim(&self) -> usize {
        self.q
    }

    pub fn layout(&self) -> &PackedLayout {
        &self.layout
    }

    /// Column `c` of `[1, Z]`, padded (width).
    fn col(&self, c: usize) -> &[f64] {
        let w = self.layout.width();
        &self.cols[c * w..(c + 1) * w]
    }

    /// `z_q` over the M inducing points.
    fn zt(&self, d: usize) -> &[f64] {
        &self.col(d + 1)[..self.m]
    }

    /// Number of columns in `cols` (a multiple of [`GROUP`]).
    fn num_cols(&self) -> usize {
        self.cols.len() / self.layout.width()
    }

    /// `d_q = 1 / (2 S_q + l_q^2)` of one point.
    fn precision(&self, s: &[f64], d: usize) -> f64 {
        1.0 / (2.0 * s[d] + self.l2[d])
    }
}

/// A symmetric `dL_dpsi2` in the form the psi2 chain rule reads: packed, with the diagonal
/// halved because the contraction kernel visits each stored entry once from its row and once
/// from its column, and zero padding.
#[derive(Clone, Debug, Default)]
pub struct Psi2Weights {
    g: Vec<f64>,
}

impl Psi2Weights {
    /// From `g2` (M x M row-major, symmetric).
    pub fn new(prep: &PsiPrep, g2: &[f64]) -> Self {
        let m = prep.m;
        let mut g = vec![0.0; prep.layout.len()];
        for (a, b, i) in prep.layout.entries() {
            g[i] = if a == b { 0.5 } else { 1.0 } * g2[a * m + b];
        }
        Self { g }
    }
}

/// The gradient of the parameters shared by all points: kernel and Z (M x Q row-major).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SharedGrad {
    pub kern: RbfGradient,
    pub z: Vec<f64>,
}

/// Accumulators of the shared gradient inside a chunk of points, Z transposed (Q x M) so
/// that the per-point loops over inducing points write contiguously.
#[derive(Clone, Debug, Default)]
pub struct SharedSums {
    kern: RbfGradient,
    zt: Vec<f64>,
}

impl SharedSums {
    fn zeros(m: usize, q: usize) -> Self {
        Self {
            kern: RbfGradient::zeros(q),
            zt: vec![0.0; q * m],
        }
    }

    fn reset(&mut self) {
        self.kern.variance = 0.0;
        self.kern.lengthscale.fill(0.0);
        self.zt.fill(0.0);
    }
}

/// Defines `$name`, which runs `$imp` compiled for AVX-512 (else AVX2 + FMA) when the CPU has
/// it, so that the lane-blocked loops and `exp` vectorise with fused multiply-adds, else
/// portably. Every tier performs the same IEEE operations lane by lane (the lane-blocked code
/// fixes the order of every sum), so the tiers agree bit for bit.
macro_rules! simd_dispatch {
    ($(#[$meta:meta])* pub fn $name:ident => $imp:ident($($arg:ident: $ty:ty),* $(,)?)) => {
        $(#[$meta])*
        pub fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx2,fma")]
                unsafe fn wide($($arg: $ty),*) {
                    $imp($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn fast($($arg: $ty),*) {
                    $imp($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU supports AVX-512F (which implies AVX2 and FMA).
                    return unsafe { wide($($arg),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                    // SAFETY: the CPU supports AVX2 and FMA, checked on the line above.
                    return unsafe { fast($($arg),*) };
                }
            }
            $imp($($arg),*)
        }
    };
}

/// `exp` of W lanes by Cody–Waite reduction and a degree-12 Taylor polynomial, branch-free
/// and staged coefficient by coefficient so the lanes form independent FMA chains (the libm
/// call neither vectorises nor pipelines). Relative error about 2 ulp on [-708, 709];
/// outside, the argument is clamped (below: ~3e-308 instead of 0, harmless in a sum of
/// exponentials; NaN stays NaN).
#[inline(always)]
fn exp_lanes<const W: usize>(x: &mut [f64; W]) {
    const SHIFT: f64 = 6_755_399_441_055_744.0; // 1.5 * 2^52: adding it rounds to an integer
                                                // ln 2 split as fdlibm does; LN2_HI has zero low bits, so k * LN2_HI is exact.
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
    const COEFFS: [f64; 12] = [
        1.0 / 39_916_800.0,
        1.0 / 3_628_800.0,
        1.0 / 362_880.0,
        1.0 / 40_320.0,
        1.0 / 5_040.0,
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ];
    let mut t = [0.0; W];
    let mut r = [0.0; W];
    for l in 0..W {
        let xc = x[l].clamp(-708.0, 709.0);
        t[l] = xc.mul_add(std::f64::consts::LOG2_E, SHIFT);
        let k = t[l] - SHIFT;
        r[l] = (-k).mul_add(LN2_LO, (-k).mul_add(LN2_HI, xc));
    }
    let mut p = [1.0f64 / 479_001_600.0; W];
    for c in COEFFS {
        for l in 0..W {
            p[l] = p[l].mul_add(r[l], c);
        }
    }
    for l in 0..W {
        // The low mantissa bits of t hold k; shifting k + 1023 into the exponent gives 2^k.
        x[l] = p[l] * f64::from_bits(t[l].to_bits().wrapping_add(1023) << 52);
    }
}

/// `exp` of every entry: blocks of 16 and 4 lanes, then single lanes.
#[inline(always)]
fn exp_in_place(v: &mut [f64]) {
    let mut blocks = v.chunks_exact_mut(16);
    for b in &mut blocks {
        exp_lanes::<16>(b.try_into().expect("16 lanes"));
    }
    let mut quads = blocks.into_remainder().chunks_exact_mut(4);
    for b in &mut quads {
        exp_lanes::<4>(b.try_into().expect("4 lanes"));
    }
    for x in quads.into_remainder() {
        exp_lanes::<1>(std::slice::from_mut(x).try_into().expect("1 lane"));
    }
}

/// Where one point's gradient goes: its own mu and S rows, and (training only) the shared
/// kernel and Z accumulators.
pub struct PointGrad<'a> {
    pub dmu: &'a mut [f64],
    pub ds: &'a mut [f64],
    pub shared: Option<&'a mut SharedSums>,
}

simd_dispatch! {
    /// One point's psi1 row: `out[m] = psi1[n, m]`.
    pub fn psi1_row => psi1_row_impl(prep: &PsiPrep, mu: &[f64], s: &[f64], out: &mut [f64])
}

#[inline(always)]
fn psi1_row_impl(prep: &PsiPrep, mu: &[f64], s: &[f64], out: &mut [f64]) {
    let log_det: f64 = (0..prep.q).map(|d| (s[d] * prep.inv_l2[d]).ln_1p()).sum();
    out.fill(prep.variance.ln() - 0.5 * log_det);
    for d in 0..prep.q {
        let half_inv_den = 0.5 / (s[d] + prep.l2[d]);
        for (o, &zv) in out.iter_mut().zip(prep.zt(d)) {
            let diff = mu[d] - zv;
            *o -= diff * diff * half_inv_den;
        }
    }
    exp_in_place(out);
}

simd_dispatch! {
    /// Chain rule of `dL_dpsi1[n, :]` through one point's psi1 row (`_psi1compDer`).
    pub fn psi1_row_grads => psi1_row_grads_impl(
        prep: &PsiPrep, mu: &[f64], s: &[f64], psi1: &[f64], dl_dpsi1: &[f64],
        scratch: &mut PointScratch, out: &mut PointGrad<'_>,
    )
}

#[inline(always)]
fn psi1_row_grads_impl(
    prep: &PsiPrep,
    mu: &[f64],
    s: &[f64],
    psi1: &[f64],
    dl_dpsi1: &[f64],
    scratch: &mut PointScratch,
    out: &mut PointGrad<'_>,
) {
    let m = prep.m;
    let t1 = &mut scratch.t1;
    for ((t, p), g) in t1.iter_mut().zip(psi1).zip(dl_dpsi1) {
        *t = p * g;
    }
    let s1: f64 = t1.iter().sum();
    for d in 0..prep.q {
        let den = s[d] + prep.l2[d];
        let zt = prep.zt(d);
        let (mut a1, mut a2) = (0.0, 0.0);
        for (&t, &zv) in t1.iter().zip(zt) {
            let diff = zv - mu[d];
            a1 += t * diff;
            a2 += t * diff * diff;
        }
        out.dmu[d] += a1 / den;
        out.ds[d] += 0.5 * (a2 / den - s1) / den;
        if let Some(sh) = out.shared.as_deref_mut() {
            sh.kern.lengthscale[d] +=
                (a2 / den + s[d] * prep.inv_l2[d] * s1) * prep.lengthscale[d] / den;
            for ((g, &t), &zv) in sh.zt[d * m..(d + 1) * m].iter_mut().zip(&*t1).zip(zt) {
                *g -= t * (zv - mu[d]) / den;
            }
        }
    }
    if let Some(sh) = out.shared.as_deref_mut() {
        sh.kern.variance += s1 / prep.variance;
    }
}

/// One point's scratch for the psi2 kernels.
#[derive(Clone, Debug, Default)]
pub struct PointScratch {
    /// Row terms `h[b]` of the exponent (width, zero padding).
    h: Vec<f64>,
    /// `-d_q / 2` (Q).
    coef: Vec<f64>,
    /// `-d_q z_aq / 2` of the current row (Q).
    row_coef: Vec<f64>,
    /// `T w_c` for the columns `w_c` of `[1, Z]` (columns x width).
    v: Vec<f64>,
    /// `psi1 .* dL_dpsi1` (M).
    t1: Vec<f64>,
}

impl PointScratch {
    pub fn new(prep: &PsiPrep) -> Self {
        let width = prep.layout.width();
        Self {
            h: vec![0.0; width],
            coef: vec![0.0; prep.q],
            row_coef: vec![0.0; prep.q],
            v: vec![0.0; prep.cols.len()],
            t1: vec![0.0; prep.m],
        }
    }
}

simd_dispatch! {
    /// One point's packed psi2n block into `block`, and added into `acc` if given (training
    /// sums the blocks): per row, exponent, `exp` and sum lane by lane.
    pub fn psi2_block => psi2_block_impl(
        prep: &PsiPrep, mu: &[f64], s: &[f64], scratch: &mut PointScratch, block: &mut [f64],
        acc: Option<&mut [f64]>,
    )
}

#[inline(always)]
fn psi2_block_impl(
    prep: &PsiPrep,
    mu: &[f64],
    s: &[f64],
    scratch: &mut PointScratch,
    block: &mut [f64],
    mut acc: Option<&mut [f64]>,
) {
    let (m, q, width) = (prep.m, prep.q, prep.layout.width());
    let PointScratch {
        h, coef, row_coef, ..
    } = scratch;
    h.fill(0.0);
    let mut shift = 2.0 * prep.variance.ln();
    for d in 0..q {
        let dd = prep.precision(s, d);
        coef[d] = -0.5 * dd;
        shift -= 0.5 * (2.0 * s[d] * prep.inv_l2[d]).ln_1p() + dd * mu[d] * mu[d];
        for (hv, &zv) in h.iter_mut().zip(prep.zt(d)) {
            *hv += dd * zv * (mu[d] - 0.25 * zv);
        }
    }
    for a in 0..m {
        for d in 0..q {
            row_coef[d] = coef[d] * prep.cols[(d + 1) * width + a];
        }
        let base = shift + h[a];
        let row = prep.layout.row(a);
        let lanes = row.clone().step_by(LANES).zip((a..).step_by(LANES));
        for (i, b) in lanes {
            let mut x = [0.0; LANES];
            for (d, &c) in row_coef.iter().enumerate() {
                let zb = &prep.col(d + 1)[b..b + LANES];
                for l in 0..LANES {
                    x[l] = c.mul_add(zb[l], x[l]);
                }
            }
            let (kz, hb) = (&prep.kz[i..i + LANES], &h[b..b + LANES]);
            for l in 0..LANES {
                x[l] += kz[l] + hb[l] + base;
            }
            exp_lanes::<LANES>(&mut x);
            block[i..i + LANES].copy_from_slice(&x);
            if let Some(acc) = acc.as_deref_mut() {
                for (o, v) in acc[i..i + LANES].iter_mut().zip(x) {
                    *o += v;
                }
            }
        }
    }
}

simd_dispatch! {
    /// `v[c] = T w_c` (columns x width, overwritten) for the columns `w_c` of `[1, Z]`, with
    /// `T = g .* block` the full symmetric matrix of one point: each stored entry adds into
    /// its row's sum (accumulated across lanes) and its column's (lane-wise), `g`'s halved
    /// diagonal counting the diagonal once. [`GROUP`] columns per sweep.
    pub fn psi2_contract => psi2_contract_impl(prep: &PsiPrep, g: &[f64], block: &[f64], v: &mut [f64])
}

#[inline(always)]
fn psi2_contract_impl(prep: &PsiPrep, g: &[f64], block: &[f64], v: &mut [f64]) {
    let width = prep.layout.width();
    v.fill(0.0);
    for c0 in (0..prep.num_cols()).step_by(GROUP) {
        let w = &prep.cols[c0 * width..(c0 + GROUP) * width];
        let out = &mut v[c0 * width..(c0 + GROUP) * width];
        for a in 0..prep.m {
            let za: [f64; GROUP] = std::array::from_fn(|j| w[j * width + a]);
            let mut row_acc = [[0.0; LANES]; GROUP];
            let row = prep.layout.row(a);
            for (i, b) in row.clone().step_by(LANES).zip((a..).step_by(LANES)) {
                let mut t = [0.0; LANES];
                for l in 0..LANES {
                    t[l] = g[i + l] * block[i + l];
                }
                for j in 0..GROUP {
                    let wb = &w[j * width + b..j * width + b + LANES];
                    let ob = &mut out[j * width + b..j * width + b + LANES];
                    for l in 0..LANES {
                        row_acc[j][l] = t[l].mul_add(wb[l], row_acc[j][l]);
                        ob[l] = t[l].mul_add(za[j], ob[l]);
                    }
                }
            }
            for (j, acc) in row_acc.iter().enumerate() {
                out[j * width + a] += acc.iter().sum::<f64>();
            }
        }
    }
}

/// One point's psi2 chain rule from its packed block into mu, S and (training) the kernel
/// and Z (`_psi2compDer` for one point); returns `sum T`, the point's share of
/// `sum dL_dpsi2 .* psi2`. With `t = mu - zbar`: `sum T t = mu sum T - r'z`,
/// `sum T t^2 = mu^2 sum T - 2 mu r'z + (r'z^2 + z'Tz) / 2`, `sum T dz^2 = 2 (r'z^2 - z'Tz)`.
pub fn psi2_point_grads(
    prep: &PsiPrep,
    (mu, s): (&[f64], &[f64]),
    block: &[f64],
    weights: &Psi2Weights,
    scratch: &mut PointScratch,
    out: &mut PointGrad<'_>,
) -> f64 {
    let (m, q, width) = (prep.m, prep.q, prep.layout.width());
    psi2_contract(prep, &weights.g, block, &mut scratch.v);
    let r = &scratch.v[..m];
    let total: f64 = r.iter().sum();
    for d in 0..q {
        let dd = prep.precision(s, d);
        let zt = prep.zt(d);
        let tz = &scratch.v[(d + 1) * width..(d + 1) * width + m];
        let (mut rz, mut rz2, mut zw) = (0.0, 0.0, 0.0);
        for ((&rv, &zv), &tv) in r.iter().zip(zt).zip(tz) {
            rz += rv * zv;
            rz2 += rv * zv * zv;
            zw += zv * tv;
        }
        let st = mu[d] * total - rz;
        let st2 = mu[d] * mu[d] * total - 2.0 * mu[d] * rz + 0.5 * (rz2 + zw);
        out.dmu[d] += -2.0 * dd * st;
        out.ds[d] += 2.0 * dd * dd * st2 - dd * total;
        if let Some(sh) = out.shared.as_deref_mut() {
            let l = prep.lengthscale[d];
            let sdz2 = 2.0 * rz2 - 2.0 * zw;
            sh.kern.lengthscale[d] += total * 2.0 * s[d] * dd / l
                + sdz2 * 0.5 * prep.inv_l2[d] / l
                + 2.0 * l * dd * dd * st2;
            // r's part, and T Z's with weight 1 / l^2 - d.
            let (cr, cz, cw) = (2.0 * dd * mu[d], prep.inv_l2[d] + dd, prep.inv_l2[d] - dd);
            let dz = &mut sh.zt[d * m..(d + 1) * m];
            for (((g, &rv), &zv), &tv) in dz.iter_mut().zip(r).zip(zt).zip(tz) {
                *g += rv * (cr - zv * cz) + cw * tv;
            }
        }
    }
    if let Some(sh) = out.shared.as_deref_mut() {
        sh.kern.variance += 2.0 * total / prep.variance;
    }
    total
}

/// One chunk of points: its scratch and partial sums.
#[derive(Clone, Debug, Default)]
struct Chunk {
    scratch: PointScratch,
    /// Partial packed psi2 over the chunk's points.
    psi2: Vec<f64>,
    shared: SharedSums,
}

/// Reusable buffers for the psi passes of one view, and the forward pass's blocks that the
/// chain rule reads back.
#[derive(Clone, Debug, Default)]
pub struct PsiWorkspace {
    chunks: Vec<Chunk>,
    /// Every point's packed psi2n block (N x P).
    blocks: Vec<f64>,
}

impl PsiWorkspace {
    /// Sizes the buffers for `n` points and `prep`'s shapes.
    fn ensure(&mut self, n: usize, prep: &PsiPrep) {
        let p_len = prep.layout.len();
        let count = n.div_ceil(CHUNK_POINTS);
        let fits = self.chunks.len() == count
            && self.blocks.len() == n * p_len
            && self.chunks[0].shared.zt.len() == prep.m * prep.q;
        if !fits {
            self.chunks = (0..count)
                .map(|_| Chunk {
                    scratch: PointScratch::new(prep),
                    psi2: vec![0.0; p_len],
                    shared: SharedSums::zeros(prep.m, prep.q),
                })
                .collect();
            self.blocks = vec![0.0; n * p_len];
        }
    }
}

/// psi1 (N x M row-major, written to `psi1`) and psi2 = sum_n psi2n (returned, M x M full).
/// The blocks stay in `ws` for [`psi_gradients`].
pub fn psi_statistics(
    prep: &PsiPrep,
    mu: &Matrix,
    s: &Matrix,
    ws: &mut PsiWorkspace,
    psi1: &mut [f64],
) -> Vec<f64> {
    let (n, m) = (mu.rows(), prep.m);
    let p_len = prep.layout.len();
    ws.ensure(n, prep);
    ws.chunks
        .par_iter_mut()
        .zip(ws.blocks.par_chunks_mut(CHUNK_POINTS * p_len))
        .zip(psi1.par_chunks_mut(CHUNK_POINTS * m))
        .enumerate()
        .for_each(|(c, ((chunk, blocks), psi1_rows))| {
            chunk.psi2.fill(0.0);
            for (j, (block, out)) in blocks
                .chunks_exact_mut(p_len)
                .zip(psi1_rows.chunks_exact_mut(m))
                .enumerate()
            {
                let i = c * CHUNK_POINTS + j;
                let (mu_i, s_i) = (mu.row(i), s.row(i));
                psi1_row(prep, mu_i, s_i, out);
                psi2_block(
                    prep,
                    mu_i,
                    s_i,
                    &mut chunk.scratch,
                    block,
                    Some(&mut chunk.psi2),
                );
            }
        });
    let mut psi2 = vec![0.0; p_len];
    for chunk in &ws.chunks {
        for (a, &b) in psi2.iter_mut().zip(&chunk.psi2) {
            *a += b;
        }
    }
    prep.layout.unpack(&psi2)
}

/// psi1 and the bound's partial derivatives that the psi chain rule consumes.
#[derive(Clone, Copy, Debug)]
pub struct PsiPartials<'a> {
    /// psi1 (N x M row-major), as [`psi_statistics`] wrote it.
    pub psi1: &'a [f64],
    /// dL/dpsi1 (N x M row-major).
    pub dl_dpsi1: &'a [f64],
    /// dL/dpsi2 (M x M row-major, symmetric), the same for every point.
    pub dl_dpsi2: &'a [f64],
}

/// Chain rule of `dL_dpsi1` (N x M row-major) and the symmetric `dL_dpsi2` (M x M row-major,
/// the same for every point) into mu and S (written to `dmu`, `ds`, N x Q, overwritten) and
/// the kernel and Z (returned). `ws` must hold [`psi_statistics`] of the same `prep`, `mu`
/// and `s`. The psi0 part (`d sf2 += sum_n dL_dpsi0[n]`) is the caller's.
pub fn psi_gradients(
    prep: &PsiPrep,
    (mu, s): (&Matrix, &Matrix),
    partials: &PsiPartials<'_>,
    ws: &mut PsiWorkspace,
    dmu: &mut [f64],
    ds: &mut [f64],
) -> SharedGrad {
    let PsiPartials {
        psi1,
        dl_dpsi1,
        dl_dpsi2,
    } = *partials;
    let (n, m, q) = (mu.rows(), prep.m, prep.q);
    let p_len = prep.layout.len();
    ws.ensure(n, prep);
    let weights = Psi2Weights::new(prep, dl_dpsi2);
    ws.chunks
        .par_iter_mut()
        .zip(ws.blocks.par_chunks(CHUNK_POINTS * p_len))
        .zip(dmu.par_chunks_mut(CHUNK_POINTS * q))
        .zip(ds.par_chunks_mut(CHUNK_POINTS * q))
        .enumerate()
        .for_each(|(c, (((chunk, blocks), dmu_rows), ds_rows))| {
            let Chunk {
                scratch, shared, ..
            } = chunk;
            shared.reset();
            dmu_rows.fill(0.0);
            ds_rows.fill(0.0);
            for (j, ((dmu_i, ds_i), block)) in dmu_rows
                .chunks_exact_mut(q)
                .zip(ds_rows.chunks_exact_mut(q))
                .zip(blocks.chunks_exact(p_len))
                .enumerate()
            {
                let i = c * CHUNK_POINTS + j;
                let (mu_i, s_i) = (mu.row(i), s.row(i));
                let span = i * m..(i + 1) * m;
                let mut out = PointGrad {
                    dmu: dmu_i,
                    ds: ds_i,
                    shared: Some(&mut *shared),
                };
                psi1_row_grads(
                    prep,
                    mu_i,
                    s_i,
                    &psi1[span.clone()],
                    &dl_dpsi1[span],
                    scratch,
                    &mut out,
                );
                psi2_point_grads(prep, (mu_i, s_i), block, &weights, scratch, &mut out);
            }
        });
    let mut total = SharedGrad {
        kern: RbfGradient::zeros(q),
        z: vec![0.0; m * q],
    };
    for chunk in &ws.chunks {
        total.kern.add(&chunk.shared.kern);
        for (i, row) in total.z.chunks_exact_mut(q).enumerate() {
            for (d, g) in row.iter_mut().enumerate() {
                *g += chunk.shared.zt[d * m + i];
            }
        }
    }
    total
}

#[cfg(test)]
mod tests {
    use super::exp_in_place;

    #[test]
    fn fast_exp_matches_libm() {
        let xs: Vec<f64> = (0..200_001).map(|k| -700.0 + k as f64 * 0.0035).collect();
        let mut ys = xs.clone();
        exp_in_place(&mut ys);
        let worst = xs
            .iter()
            .zip(&ys)
            .map(|(x, y)| ((y - x.exp()) / x.exp()).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-15, "worst relative error {worst}");
        let mut special = [-1000.0, f64::NAN, 0.0];
        exp_in_place(&mut special);
        assert!(special[0] < 1e-307 && special[1].is_nan() && special[2] == 1.0);
    }
}
