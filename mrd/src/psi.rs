//! Psi statistics of q(X) = prod_n N(mu_n, diag S_n) for the RBF-ARD kernel, and their
//! chain rule (GPy `rbf_psi_comp.py`: `psicomputations`, `_psi1compDer`, `_psi2compDer`).
//!
//! psi1 is formed in log space per row and exponentiated, as GPy does. psi2n, one point's
//! M x M block, is symmetric, so only its upper triangle is kept, packed row by row into
//! `P = M (M + 1) / 2` entries (pair `p = (a, b)`, `a <= b`). With `d_q = 1 / (2 S_q + l_q^2)`
//! the exponent splits into an n-independent part `kz[p] = -sum_q (z_aq - z_bq)^2 / (4 l_q^2)`
//! (kept exact), a per-point scalar and `-sum_q d_q (mu_q - zbar_q)^2`, `zbar = (z_a + z_b) / 2`,
//! which expands into two FMAs per latent dim against the n-independent sums
//! `zs_q[p] = z_aq + z_bq`; pairs are tiled flat (no per-row terms), four points at a time
//! (eight on AVX-512, in [`avx512`]), and each entry then costs one `exp`. Where the
//! points' variances are small against the lengthscales (in training, nearly always), the
//! same exponent is split instead into per-row factors and a small cross term
//! `x_ab = sum_q c_q z_aq z_bq`, and an entry costs Q FMAs and `exp(x)`, often a short
//! polynomial ([`psi2_packed`] says when).
//!
//! The chain rule needs, per point, the block `T = dL_dpsi2 .* psi2n` only through its row
//! sums `r` and `zw_q = z_q' T z_q`, which is how GPy's `Lpsi2sum / Lpsi2Z / Lpsi2Z2 /
//! Lpsi2Z2p` contractions read when expanded, and Z needs `sum_n (1 / l^2 - d_n) T_n Z`. All
//! come from one pass over each point's block ([`psi2_tile_sums`]): `T` is symmetric, so each
//! stored entry of its strict upper triangle serves both `(T Z)_a` and `(T Z)_b`; 8 x 8 tiles
//! of the triangle are summed down their columns and along their rows, and only Z and
//! (Q + 1) x M sums are touched besides the block.
//!
//! Every point's packed block is kept between the forward pass and the chain rule (N x P,
//! 8 MB for N = 200, M = 100), because dL_dpsi2 is known only after psi2 has been summed and
//! rebuilding the blocks costs more than reading them back. Work is split into fixed chunks
//! of points that do not depend on the number of threads, and partial sums are added in
//! chunk order, so results are bit-identical run to run.
use std::sync::OnceLock;

use rayon::prelude::*;

use crate::kern::{Rbf, RbfGradient};
use crate::matrix::Matrix;

#[cfg(target_arch = "x86_64")]
mod avx512;

/// While alive, this thread's SSE/AVX arithmetic flushes subnormal results to zero and reads
/// subnormal inputs as zero (MXCSR's FTZ and DAZ bits), as the psi passes run (and so does
/// any rayon job the thread takes up while it waits). Their terms are products of
/// exponentials; at a line-search trial far from the data many fall below 2^-1022, where
/// each operation takes a microcode assist: single evaluations took 20-60 ms instead of 3.
/// Against sums of order one such values are far under the rounding: the recipe trains to
/// the same bits with and without the flush.
pub(crate) struct FlushSubnormals {
    #[cfg(target_arch = "x86_64")]
    saved: u32,
}

#[cfg(target_arch = "x86_64")]
mod mxcsr {
    /// Flush-to-zero and denormals-are-zero.
    pub const FTZ_DAZ: u32 = 0x8040;

    pub fn get() -> u32 {
        let mut v = 0u32;
        // SAFETY: STMXCSR stores the 32-bit register to the given address, which is `v`.
        unsafe {
            std::arch::asm!("stmxcsr [{}]", in(reg) &mut v, options(nostack, preserves_flags))
        };
        v
    }

    pub fn set(v: u32) {
        // SAFETY: LDMXCSR loads the register from `v`; the bits set are defined control bits.
        unsafe {
            std::arch::asm!("ldmxcsr [{}]", in(reg) &v, options(nostack, preserves_flags, readonly))
        };
    }
}

impl FlushSubnormals {
    pub(crate) fn new() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            let saved = mxcsr::get();
            mxcsr::set(saved | mxcsr::FTZ_DAZ);
            Self { saved }
        }
        #[cfg(not(target_arch = "x86_64"))]
        Self {}
    }
}

impl Drop for FlushSubnormals {
    fn drop(&mut self) {
        #[cfg(target_arch = "x86_64")]
        mxcsr::set(self.saved);
    }
}

/// Points per chunk of the psi passes: two of the forward kernel's eight-point groups, and
/// small enough that N = 200 makes 13 tasks per view to balance over the cores. Fixed, so
/// the chunking (and every sum's order) depends on N only.
const CHUNK_POINTS: usize = 16;

/// Length of a packed upper triangle of an M x M matrix.
pub fn packed_len(m: usize) -> usize {
    m * (m + 1) / 2
}

/// Row length of the row form's padded tables for M inducing points: M plus at least seven,
/// a multiple of eight, so the row kernels read whole lane blocks past a row's end.
fn padded_len(m: usize) -> usize {
    (m + 7).next_multiple_of(8)
}

/// A zeroed buffer whose first entry sits on a 64-byte boundary, so that blocks of eight
/// entries at multiples of eight are whole cache lines (a `Vec<f64>` is only 16-aligned).
/// The buffer is never resized, so the aligned start found at construction stays valid.
#[derive(Debug, Default)]
struct Aligned {
    buf: Vec<f64>,
    start: usize,
    len: usize,
}

impl Aligned {
    fn zeros(len: usize) -> Self {
        let buf = vec![0.0; len + 7];
        let start = buf.as_ptr().align_offset(64).min(7);
        Self { buf, start, len }
    }

    fn as_slice(&self) -> &[f64] {
        &self.buf[self.start..self.start + self.len]
    }

    fn as_mut_slice(&mut self) -> &mut [f64] {
        &mut self.buf[self.start..self.start + self.len]
    }
}

impl Clone for Aligned {
    fn clone(&self) -> Self {
        let mut c = Self::zeros(self.len);
        c.as_mut_slice().copy_from_slice(self.as_slice());
        c
    }
}

/// The pairs `(a, b)`, `a <= b`, in packed order.
pub fn pairs(m: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..m).flat_map(move |a| (a..m).map(move |b| (a, b)))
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
    /// Z (mp x Q row-major), zero past M: the tile pass reads whole tiles' rows of it.
    z: Vec<f64>,
    /// Packed block length P.
    p_len: usize,
    /// The flat form's per-pair tables, built on its first use: the row form, which
    /// training takes nearly always, needs none of them.
    flat: OnceLock<FlatTables>,
    /// Row length of `zt_pad` and of the row factors ([`padded_len`]).
    mp: usize,
    /// Z transposed, each row zero-padded to `mp` (Q x mp), rows 64-byte aligned.
    zt_pad: Aligned,
    /// `max_a z_aq^2` per latent dim: bounds the cross term of the row form.
    z_sq_max: Vec<f64>,
}

impl PsiPrep {
    pub fn new(kern: &Rbf, z: &Matrix) -> Self {
        let (m, q) = (z.rows(), z.cols());
        let p_len = packed_len(m);
        let l2: Vec<f64> = kern.lengthscale.iter().map(|l| l * l).collect();
        let inv_l2 = kern.inv_l2();
        let mp = padded_len(m);
        let mut zt_pad = Aligned::zeros(q * mp);
        for (d, row) in zt_pad.as_mut_slice().chunks_exact_mut(mp).enumerate() {
            for (i, v) in row[..m].iter_mut().enumerate() {
                *v = z.get(i, d);
            }
        }
        let z_sq_max = zt_pad
            .as_slice()
            .chunks_exact(mp)
            .map(|col| col[..m].iter().map(|v| v * v).fold(0.0, f64::max))
            .collect();
        let mut z_pad = vec![0.0; mp * q];
        z_pad[..m * q].copy_from_slice(z.data());
        Self {
            m,
            q,
            variance: kern.variance,
            lengthscale: kern.lengthscale.clone(),
            l2,
            inv_l2,
            z: z_pad,
            p_len,
            flat: OnceLock::new(),
            mp,
            zt_pad,
            z_sq_max,
        }
    }

    pub fn num_inducing(&self) -> usize {
        self.m
    }

    pub fn input_dim(&self) -> usize {
        self.q
    }

    /// Packed block length P.
    pub fn num_pairs(&self) -> usize {
        self.p_len
    }

    /// The flat form's tables, built on first use.
    fn flat(&self) -> &FlatTables {
        self.flat.get_or_init(|| {
            let (m, q, p_len) = (self.m, self.q, self.p_len);
            let mut kz = vec![0.0; p_len];
            let mut zs = vec![0.0; q * p_len];
            for (p, (a, b)) in pairs(m).enumerate() {
                for d in 0..q {
                    let (za, zb) = (self.z[a * q + d], self.z[b * q + d]);
                    kz[p] -= 0.25 * (za - zb) * (za - zb) * self.inv_l2[d];
                    zs[d * p_len + p] = za + zb;
                }
            }
            FlatTables { kz, zs }
        })
    }

    /// Z transposed and padded (Q x mp, rows 64-byte aligned).
    fn zt_pad(&self) -> &[f64] {
        self.zt_pad.as_slice()
    }

    /// Latent dim `d` of the M inducing points (Z's column, contiguous).
    fn z_col(&self, d: usize) -> &[f64] {
        &self.zt_pad()[d * self.mp..][..self.m]
    }

    /// `d_q = 1 / (2 S_q + l_q^2)` of one point.
    fn precision(&self, s: &[f64], d: usize) -> f64 {
        1.0 / (2.0 * s[d] + self.l2[d])
    }
}

/// Per-pair tables of the flat form (see [`psi2_packed`]).
#[derive(Clone, Debug)]
struct FlatTables {
    /// `-sum_q (z_aq - z_bq)^2 / (4 l_q^2)` per pair (P).
    kz: Vec<f64>,
    /// `zs_q[p] = z_aq + z_bq` (Q x P row-major).
    zs: Vec<f64>,
}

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

    /// Adds these sums into `total` (callers add chunks in a fixed order).
    fn add_to(&self, total: &mut SharedGrad) {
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

/// 1.5 * 2^52: adding it rounds to an integer.
const EXP_SHIFT: f64 = 6_755_399_441_055_744.0;
/// ln 2 split as fdlibm does; the high part has zero low bits, so `k * EXP_LN2_HI` is exact.
const EXP_LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
const EXP_LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
/// The Taylor coefficients after the leading [`EXP_LAST`] = 1 / 12!, highest first.
const EXP_COEFFS: [f64; 12] = [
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
const EXP_LAST: f64 = 1.0 / 479_001_600.0;

/// `exp` of W lanes by Cody–Waite reduction and a degree-12 Taylor polynomial, branch-free
/// and staged coefficient by coefficient so the lanes form independent FMA chains (the libm
/// call neither vectorises nor pipelines). Relative error about 2 ulp on [-708, 709];
/// outside, the argument is clamped (below: ~3e-308 instead of 0, harmless in a sum of
/// exponentials; NaN stays NaN).
#[inline(always)]
fn exp_lanes<const W: usize>(x: &mut [f64; W]) {
    let mut t = [0.0; W];
    let mut r = [0.0; W];
    for l in 0..W {
        let xc = x[l].clamp(-708.0, 709.0);
        t[l] = xc.mul_add(std::f64::consts::LOG2_E, EXP_SHIFT);
        let k = t[l] - EXP_SHIFT;
        r[l] = (-k).mul_add(EXP_LN2_LO, (-k).mul_add(EXP_LN2_HI, xc));
    }
    let mut p = [EXP_LAST; W];
    for c in EXP_COEFFS {
        for l in 0..W {
            p[l] = p[l].mul_add(r[l], c);
        }
    }
    for l in 0..W {
        // The low mantissa bits of t hold k; shifting k + 1023 into the exponent gives 2^k.
        x[l] = p[l] * f64::from_bits(t[l].to_bits().wrapping_add(1023) << 52);
    }
}

/// `exp` of every entry: blocks of 32 and 4 lanes, then single lanes.
#[inline(always)]
fn exp_in_place(v: &mut [f64]) {
    let mut blocks = v.chunks_exact_mut(32);
    for b in &mut blocks {
        exp_lanes::<32>(b.try_into().expect("32 lanes"));
    }
    let mut quads = blocks.into_remainder().chunks_exact_mut(4);
    for b in &mut quads {
        exp_lanes::<4>(b.try_into().expect("4 lanes"));
    }
    for x in quads.into_remainder() {
        exp_lanes::<1>(std::slice::from_mut(x).try_into().expect("1 lane"));
    }
}

simd_dispatch! {
    /// `exp` of every entry, vectorised (accuracy and clamping as [`exp_lanes`]).
    pub fn exp_slice => exp_in_place(v: &mut [f64])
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
        for (o, &zv) in out.iter_mut().zip(prep.z_col(d)) {
            let diff = mu[d] - zv;
            *o -= diff * diff * half_inv_den;
        }
    }
    exp_in_place(out);
}

/// Scratch of [`psi2_packed`] for up to `rows` points: each point's coefficients of the
/// exponent, in the flat form (`alpha`, `beta`, `shift`) or the row form (`cross`, `factor`).
#[derive(Clone, Debug, Default)]
pub struct Psi2Scratch {
    /// `-d_q / 4` (rows x Q).
    alpha: Vec<f64>,
    /// `d_q mu_q` (rows x Q).
    beta: Vec<f64>,
    shift: Vec<f64>,
    /// `c_q = S_q d_q / l_q^2` (rows x Q).
    cross: Vec<f64>,
    /// The row factors `F[a]` (rows x mp, zero past M).
    factor: Vec<f64>,
    /// One row's `c_q z_aq` per point (rows x Q), rebuilt row by row by the row kernels.
    row_coeffs: Vec<f64>,
}

impl Psi2Scratch {
    /// For up to `rows` points, `m` inducing points and `q` latent dims.
    pub fn new(rows: usize, m: usize, q: usize) -> Self {
        Self {
            alpha: vec![0.0; rows * q],
            beta: vec![0.0; rows * q],
            shift: vec![0.0; rows],
            cross: vec![0.0; rows * q],
            factor: vec![0.0; rows * padded_len(m)],
            row_coeffs: vec![0.0; rows * q],
        }
    }
}

/// Largest bound on the row form's cross term `|x|` for which `exp(x)` is [`CROSS_COEFFS`]'
/// polynomial.
const CROSS_SHORT: f64 = 0.0625;
/// Largest bound on `|x|` for which `exp(x)` is the square of [`HALF_COEFFS`]' polynomial;
/// above it, the range-reduced [`exp_lanes`].
const CROSS_SQUARED: f64 = 1.0;
/// Largest bound on `|x|` for which the row form is used at all: below it, a row factor that
/// underflows belongs to entries under `exp(-708 + 64)`, negligible in every sum.
const CROSS_LIMIT: f64 = 64.0;
/// `exp(x) = sum_k x^k / k!` to degree 8, highest first (the tail of [`EXP_COEFFS`]): for
/// `|x| <= CROSS_SHORT` the remainder is below 4e-17 relative, so no range reduction is
/// needed.
const CROSS_COEFFS: &[f64] = EXP_COEFFS.split_at(3).1;
/// `exp(x / 2) = sum_k x^k / (2^k k!)` to degree 14, highest first: for `|x| <= 1` the
/// remainder is below 4e-17 relative, and the square is `exp(x)` within about 2 ulp, as
/// [`exp_lanes`], in 15 operations instead of 19.
const HALF_COEFFS: [f64; 15] = {
    let mut c = [0.0; 15];
    let (mut k, mut term) = (0, 1.0);
    while k < 15 {
        c[14 - k] = term;
        k += 1;
        term /= 2.0 * k as f64;
    }
    c
};

/// How the row form evaluates `exp(x)` of its cross term, by the bound on `|x|` (the
/// kernels take it as a `u8` const parameter).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum RowExp {
    /// [`CROSS_COEFFS`]' polynomial.
    Short,
    /// The square of [`HALF_COEFFS`]' polynomial.
    HalfSquared,
    /// Range-reduced ([`exp_lanes`]).
    Reduced,
}

/// How [`psi2_packed`] forms a set of points' blocks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Psi2Form {
    /// Row form, with `exp(x)` as given.
    Rows(RowExp),
    /// Flat tiles of pairs, the whole exponent through `exp`.
    Flat,
}

/// `exp` of a row form's lanes as `EXP` ([`RowExp`] as `u8`) says.
#[inline(always)]
fn row_exp<const EXP: u8, const NP: usize, const L: usize>(x: &[[f64; L]; NP]) -> [[f64; L]; NP] {
    let horner = |coeffs: &[f64]| {
        let mut h = [[coeffs[0]; L]; NP];
        for c in &coeffs[1..] {
            for (hj, xj) in h.iter_mut().zip(x) {
                for l in 0..L {
                    hj[l] = hj[l].mul_add(xj[l], *c);
                }
            }
        }
        h
    };
    if EXP == RowExp::Reduced as u8 {
        let mut e = *x;
        e.iter_mut().for_each(exp_lanes);
        e
    } else if EXP == RowExp::HalfSquared as u8 {
        let mut h = horner(&HALF_COEFFS);
        h.iter_mut().flatten().for_each(|v| *v *= *v);
        h
    } else {
        horner(CROSS_COEFFS)
    }
}

/// Each point's cross coefficients `c_q = S_q d_q / l_q^2` (`s`: k x Q) into `cross`, and
/// the form their bound `max_n sum_q c_nq max_a z_aq^2` on `|x|` allows.
fn cross_terms(prep: &PsiPrep, s: &[f64], cross: &mut [f64]) -> Psi2Form {
    let q = prep.q;
    let mut bound: f64 = 0.0;
    for (s_i, c_i) in s.chunks_exact(q).zip(cross.chunks_exact_mut(q)) {
        for (d, c) in c_i.iter_mut().enumerate() {
            *c = s_i[d] * prep.precision(s_i, d) * prep.inv_l2[d];
        }
        bound = bound.max(c_i.iter().zip(&prep.z_sq_max).map(|(c, z)| c * z).sum());
    }
    if bound <= CROSS_SHORT {
        Psi2Form::Rows(RowExp::Short)
    } else if bound <= CROSS_SQUARED {
        Psi2Form::Rows(RowExp::HalfSquared)
    } else if bound <= CROSS_LIMIT {
        Psi2Form::Rows(RowExp::Reduced)
    } else {
        Psi2Form::Flat
    }
}

/// The packed psi2n blocks of `k` points (`mu`, `s`: k x Q row-major) into `out` (k x P
/// row-major), each also added into `sum` if given (training sums them).
///
/// With `d_q = 1 / (2 S_q + l_q^2)` and `c_q = S_q d_q / l_q^2 = (1 / l_q^2 - d_q) / 2 >= 0`,
/// the exponent of entry `(a, b)` is `log sf^4 - sum_q log(1 + 2 S_q / l_q^2) / 2
/// - sum_q [d_q ((mu_q - z_aq)^2 + (mu_q - z_bq)^2) + c_q (z_aq - z_bq)^2] / 2`, so
/// `psi2n[a, b] = F[a] F[b] exp(x_ab)` with `x_ab = sum_q c_q z_aq z_bq` and per-row
/// factors `F`. `|x_ab| <= sum_q c_q max_a z_aq^2`; where that bound is at most
/// [`CROSS_LIMIT`] for every point, an entry costs Q FMAs and `exp(x)`, row by row
/// ([`psi2_rows`]), and where it is at most [`CROSS_SHORT`] (small variances against the
/// lengthscales, as late in training) or [`CROSS_SQUARED`] that `exp` is a polynomial
/// without range reduction ([`RowExp`]). Otherwise the
/// exponent is `kz[p] + shift_n + sum_q zs_q[p] (beta_q + alpha_q zs_q[p])` (`shift_n`
/// absorbing `-sum_q d_q mu_q^2`), tiled flat over pairs with a full `exp`.
pub fn psi2_packed(
    prep: &PsiPrep,
    mu: &[f64],
    s: &[f64],
    scratch: &mut Psi2Scratch,
    out: &mut [f64],
    sum: Option<&mut [f64]>,
) {
    let q = prep.q;
    let log_sf4 = 2.0 * prep.variance.ln();
    let points = mu.chunks_exact(q).zip(s.chunks_exact(q));
    let form = cross_terms(prep, s, &mut scratch.cross);
    if let Psi2Form::Rows(exp) = form {
        for (i, (mu_i, s_i)) in points.enumerate() {
            let half_log_c = 0.5 * log_sf4
                - 0.25
                    * (0..q)
                        .map(|d| (2.0 * s_i[d] * prep.inv_l2[d]).ln_1p())
                        .sum::<f64>();
            let factor = &mut scratch.factor[i * prep.mp..(i + 1) * prep.mp];
            let cross = &scratch.cross[i * q..(i + 1) * q];
            row_factors(prep, (mu_i, s_i, cross), half_log_c, &mut factor[..prep.m]);
        }
        return psi2_rows(prep, scratch, exp, out, sum);
    }
    let Psi2Scratch {
        alpha, beta, shift, ..
    } = scratch;
    for (i, (mu_i, s_i)) in points.enumerate() {
        shift[i] = log_sf4;
        for d in 0..q {
            let dd = prep.precision(s_i, d);
            alpha[i * q + d] = -0.25 * dd;
            beta[i * q + d] = dd * mu_i[d];
            shift[i] -= 0.5 * (2.0 * s_i[d] * prep.inv_l2[d]).ln_1p() + dd * mu_i[d] * mu_i[d];
        }
    }
    psi2_tiles(prep, scratch, out, sum);
}

simd_dispatch! {
    /// One point's row factors `F[a] = exp(half_log_c - sum_q [d_q (mu_q - z_aq)^2 +
    /// c_q z_aq^2] / 2)` into `out` (M), from its mean, variance and cross coefficients `c`
    /// ([`cross_terms`]); `half_log_c` is half the log of the constant factor.
    pub fn row_factors => row_factors_impl(
        prep: &PsiPrep, point: (&[f64], &[f64], &[f64]), half_log_c: f64, out: &mut [f64],
    )
}

#[inline(always)]
fn row_factors_impl(
    prep: &PsiPrep,
    (mu, s, cross): (&[f64], &[f64], &[f64]),
    half_log_c: f64,
    out: &mut [f64],
) {
    out.fill(half_log_c);
    for d in 0..prep.q {
        let dd = prep.precision(s, d);
        let (half_d, half_c) = (0.5 * dd, 0.5 * cross[d]);
        for (o, &zv) in out.iter_mut().zip(prep.z_col(d)) {
            let u = mu[d] - zv;
            *o -= half_d * u * u + half_c * zv * zv;
        }
    }
    exp_in_place(out);
}

/// The row form of [`psi2_packed`], `exp(x)` as `exp` says: on AVX-512 eight points at a
/// time ([`avx512::row_points`]), the rest by [`psi2_rows_from`].
fn psi2_rows(
    prep: &PsiPrep,
    scratch: &mut Psi2Scratch,
    exp: RowExp,
    out: &mut [f64],
    mut sum: Option<&mut [f64]>,
) {
    let mut first = 0;
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU supports AVX-512F.
        first = unsafe { avx512::row_points(prep, scratch, exp, out, sum.as_deref_mut()) };
    }
    psi2_rows_from(prep, scratch, first, exp, out, sum)
}

simd_dispatch! {
    /// The row form of [`psi2_packed`] for the points from `first`, four at a time.
    pub fn psi2_rows_from => psi2_rows_impl(
        prep: &PsiPrep, scratch: &mut Psi2Scratch, first: usize, exp: RowExp,
        out: &mut [f64], sum: Option<&mut [f64]>,
    )
}

#[inline(always)]
fn psi2_rows_impl(
    prep: &PsiPrep,
    scratch: &mut Psi2Scratch,
    first: usize,
    exp: RowExp,
    out: &mut [f64],
    sum: Option<&mut [f64]>,
) {
    const SHORT: u8 = RowExp::Short as u8;
    const HALF_SQUARED: u8 = RowExp::HalfSquared as u8;
    const REDUCED: u8 = RowExp::Reduced as u8;
    match exp {
        RowExp::Short => psi2_row_groups::<SHORT>(prep, scratch, first, out, sum),
        RowExp::HalfSquared => psi2_row_groups::<HALF_SQUARED>(prep, scratch, first, out, sum),
        RowExp::Reduced => psi2_row_groups::<REDUCED>(prep, scratch, first, out, sum),
    }
}

#[inline(always)]
fn psi2_row_groups<const EXP: u8>(
    prep: &PsiPrep,
    scratch: &mut Psi2Scratch,
    first: usize,
    out: &mut [f64],
    mut sum: Option<&mut [f64]>,
) {
    let k = out.len() / prep.num_pairs();
    let mut start = first;
    while start + 4 <= k {
        psi2_row_points::<4, EXP>(prep, scratch, start, out, sum.as_deref_mut());
        start += 4;
    }
    while start < k {
        psi2_row_points::<1, EXP>(prep, scratch, start, out, sum.as_deref_mut());
        start += 1;
    }
}

/// The row form for the `NP` points from `start`: row `a` of every point, eight entries
/// `b..b + 8` at a time (the last block of a row reads into the zero padding and stores
/// only the row's entries), each added into `sum` in point order. Per lane:
/// `x = sum_q (c_q z_aq) z_bq` from `q = 0` up, `exp(x)` by [`row_exp`], then
/// `(F[a] F[b]) exp(x)`: [`avx512::row_points`]
/// performs the same operations.
#[inline(always)]
fn psi2_row_points<const NP: usize, const EXP: u8>(
    prep: &PsiPrep,
    scratch: &mut Psi2Scratch,
    start: usize,
    out: &mut [f64],
    mut sum: Option<&mut [f64]>,
) {
    const L: usize = 8;
    let (m, q, mp, p_len) = (prep.m, prep.q, prep.mp, prep.num_pairs());
    let Psi2Scratch {
        cross,
        factor,
        row_coeffs,
        ..
    } = scratch;
    let factor: [&[f64]; NP] = std::array::from_fn(|j| &factor[(start + j) * mp..][..mp]);
    let mut row_start = 0;
    for a in 0..m {
        for j in 0..NP {
            for d in 0..q {
                row_coeffs[j * q + d] = cross[(start + j) * q + d] * prep.z[a * q + d];
            }
        }
        for b0 in (a..m).step_by(L) {
            let mut x = [[0.0; L]; NP];
            let zt = &prep.zt_pad()[b0..b0 + L];
            for (j, xj) in x.iter_mut().enumerate() {
                for l in 0..L {
                    xj[l] = row_coeffs[j * q] * zt[l];
                }
            }
            for d in 1..q {
                let zt = &prep.zt_pad()[d * mp + b0..][..L];
                for (j, xj) in x.iter_mut().enumerate() {
                    let c = row_coeffs[j * q + d];
                    for l in 0..L {
                        xj[l] = c.mul_add(zt[l], xj[l]);
                    }
                }
            }
            let mut p = row_exp::<EXP, NP, L>(&x);
            let (off, len) = (row_start + b0 - a, (m - b0).min(L));
            for (j, pj) in p.iter_mut().enumerate() {
                let (fa, fb) = (factor[j][a], &factor[j][b0..b0 + L]);
                for l in 0..L {
                    pj[l] *= fa * fb[l];
                }
                out[(start + j) * p_len + off..][..len].copy_from_slice(&pj[..len]);
            }
            if let Some(sum) = sum.as_deref_mut() {
                for (l, acc) in sum[off..off + len].iter_mut().enumerate() {
                    for pj in &p {
                        *acc += pj[l];
                    }
                }
            }
        }
        row_start += m - a;
    }
}

simd_dispatch! {
    /// The exponents and `exp` of [`psi2_packed`] for the pairs from `first`, tile by tile of
    /// pairs, four points at a time.
    pub fn psi2_tiles_from => psi2_tiles_impl(
        prep: &PsiPrep, scratch: &Psi2Scratch, first: usize, out: &mut [f64], sum: Option<&mut [f64]>,
    )
}

/// The exponents and `exp` of [`psi2_packed`]: on AVX-512 eight points at a time for the
/// whole tiles of pairs ([`avx512::pair_tiles`]), the rest by [`psi2_tiles_from`].
fn psi2_tiles(prep: &PsiPrep, scratch: &Psi2Scratch, out: &mut [f64], mut sum: Option<&mut [f64]>) {
    let mut first = 0;
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU supports AVX-512F.
        first = unsafe { avx512::pair_tiles(prep, scratch, out, sum.as_deref_mut()) };
    }
    psi2_tiles_from(prep, scratch, first, out, sum)
}

#[inline(always)]
fn psi2_tiles_impl(
    prep: &PsiPrep,
    scratch: &Psi2Scratch,
    first: usize,
    out: &mut [f64],
    mut sum: Option<&mut [f64]>,
) {
    let p_len = prep.num_pairs();
    let full = first.max(p_len / 8 * 8);
    for p0 in (first..full).step_by(8) {
        psi2_tile::<8, 32>(prep, scratch, p0, out, sum.as_deref_mut());
    }
    for p0 in full..p_len {
        psi2_tile::<1, 4>(prep, scratch, p0, out, sum.as_deref_mut());
    }
}

/// The exponents, `exp` and stores of [`psi2_tile`] for the `NP` points from `start`
/// (`W = NP TW` lanes), each added into `acc` in point order.
#[inline(always)]
fn psi2_points<const TW: usize, const NP: usize, const W: usize>(
    prep: &PsiPrep,
    scratch: &Psi2Scratch,
    p0: usize,
    start: usize,
    out: &mut [f64],
    acc: &mut [f64; TW],
) {
    let (q, p_len) = (prep.q, prep.num_pairs());
    let flat = prep.flat();
    let kz: &[f64; TW] = flat.kz[p0..p0 + TW].try_into().expect("TW pairs");
    let mut e = [[0.0; TW]; NP];
    for (j, ej) in e.iter_mut().enumerate() {
        let shift = scratch.shift[start + j];
        for t in 0..TW {
            ej[t] = kz[t] + shift;
        }
    }
    let alpha: [&[f64]; NP] = std::array::from_fn(|j| &scratch.alpha[(start + j) * q..][..q]);
    let beta: [&[f64]; NP] = std::array::from_fn(|j| &scratch.beta[(start + j) * q..][..q]);
    for (d, zs) in flat.zs.chunks_exact(p_len).enumerate() {
        let zs: &[f64; TW] = zs[p0..p0 + TW].try_into().expect("TW pairs");
        for (j, ej) in e.iter_mut().enumerate() {
            let (al, be) = (alpha[j][d], beta[j][d]);
            for t in 0..TW {
                let u = zs[t].mul_add(al, be);
                ej[t] = u.mul_add(zs[t], ej[t]);
            }
        }
    }
    let mut f = [0.0; W];
    for (j, ej) in e.iter().enumerate() {
        f[j * TW..(j + 1) * TW].copy_from_slice(ej);
    }
    exp_lanes::<W>(&mut f);
    for (j, fj) in f.chunks_exact(TW).enumerate() {
        out[(start + j) * p_len + p0..][..TW].copy_from_slice(fj);
        for t in 0..TW {
            acc[t] += fj[t];
        }
    }
}

/// [`psi2_tiles`] for the pairs `p0..p0 + TW` of every point; `W = 4 TW` lanes hold four
/// points' exponents, so four `exp` chains run interleaved.
#[inline(always)]
fn psi2_tile<const TW: usize, const W: usize>(
    prep: &PsiPrep,
    scratch: &Psi2Scratch,
    p0: usize,
    out: &mut [f64],
    sum: Option<&mut [f64]>,
) {
    let k = out.len() / prep.num_pairs();
    let mut acc = [0.0; TW];
    let mut start = 0;
    while start + W / TW <= k {
        psi2_points::<TW, 4, W>(prep, scratch, p0, start, out, &mut acc);
        start += 4;
    }
    while start < k {
        psi2_points::<TW, 1, TW>(prep, scratch, p0, start, out, &mut acc);
        start += 1;
    }
    if let Some(sum) = sum {
        add_into(&mut sum[p0..p0 + TW], &acc);
    }
}

/// Where the tile pass of the psi2 chain rule writes one point's sums of `T = g .* block`.
pub struct TileSums<'a> {
    /// The diagonal of `T` (M).
    diag: &'a mut [f64],
    /// `y[q, a] = sum_{b != a} T[a, b] z_bq` for `q < Q`, and `y[Q, a] = sum_{b != a}
    /// T[a, b]` ((Q + 1) x mp; written up to the last tile's columns, zero past M).
    y: &'a mut [f64],
    /// A row group's sums along its rows ((Q + 1) x 8).
    along: &'a mut [f64],
}

/// Rows per tile of the tile pass, and its columns: one register of lanes.
const TILE: usize = 8;

/// Where row `a`'s entries start in a packed upper triangle of M rows.
fn packed_row_start(m: usize, a: usize) -> usize {
    a * m - a * a.saturating_sub(1) / 2
}

/// The tile pass over one point's packed block. `T` is symmetric and only its strict upper
/// triangle is stored, so each entry serves two sums: the 8 x 8 tiles `(a0, b0)`, `b0 >=
/// a0`, of that triangle (entries outside `a < b < M` zero) are summed down their columns,
/// weighted by `z_a` (into `y`, read and written per tile), and along their rows, weighted
/// by `z_b` (a row group's sums stay in registers over its tiles and are added to `y` after
/// them). One read of the block gives the full `T Z` and the row sums. The first row
/// group's tiles start `y`'s sums, so it needs no clearing. On AVX-512 with
/// Q = 8 ([`avx512::tile_sums`], which turns each tile once to sum along its rows), else
/// [`psi2_tile_sums_portable`], which performs the same operations lane by lane.
pub fn psi2_tile_sums(prep: &PsiPrep, g: &[f64], block: &[f64], out: TileSums<'_>) {
    #[cfg(target_arch = "x86_64")]
    if prep.q == 8 && std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU supports AVX-512F.
        return unsafe { avx512::tile_sums(prep, g, block, out) };
    }
    psi2_tile_sums_portable(prep, g, block, out)
}

simd_dispatch! {
    /// [`psi2_tile_sums`] lane by lane.
    pub fn psi2_tile_sums_portable => psi2_tile_sums_impl(
        prep: &PsiPrep, g: &[f64], block: &[f64], out: TileSums<'_>,
    )
}

#[inline(always)]
fn psi2_tile_sums_impl(prep: &PsiPrep, g: &[f64], block: &[f64], out: TileSums<'_>) {
    let (m, q, mp) = (prep.m, prep.q, prep.mp);
    let TileSums { diag, y, along } = out;
    let z = &prep.z;
    for a0 in (0..m).step_by(TILE) {
        along.fill(0.0);
        for b0 in (a0..m).step_by(TILE) {
            let mut tile = [[0.0; TILE]; TILE];
            for (i, row) in tile.iter_mut().enumerate() {
                let a = a0 + i;
                for (l, t) in row.iter_mut().enumerate() {
                    let b = b0 + l;
                    if a < b && b < m {
                        let p = packed_row_start(m, a) + b - a;
                        *t = g[p] * block[p];
                    }
                }
            }
            for d in 0..=q {
                let yd = &mut y[d * mp + b0..][..TILE];
                if a0 == 0 {
                    yd.fill(0.0);
                }
                for (i, row) in tile.iter().enumerate() {
                    for l in 0..TILE {
                        yd[l] = if d < q {
                            row[l].mul_add(z[(a0 + i) * q + d], yd[l])
                        } else {
                            yd[l] + row[l]
                        };
                    }
                }
                let ad = &mut along[d * TILE..][..TILE];
                for l in 0..TILE {
                    for (i, row) in tile.iter().enumerate() {
                        ad[i] = if d < q {
                            row[l].mul_add(z[(b0 + l) * q + d], ad[i])
                        } else {
                            ad[i] + row[l]
                        };
                    }
                }
            }
        }
        for d in 0..=q {
            for (yv, &av) in y[d * mp + a0..][..TILE].iter_mut().zip(&along[d * TILE..]) {
                *yv += av;
            }
        }
    }
    for (a, dv) in diag.iter_mut().enumerate() {
        let p = packed_row_start(m, a);
        *dv = g[p] * block[p];
    }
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
        prep: &PsiPrep, point: (&[f64], &[f64]), sums: &PointSums<'_>, out: &mut PointGrad<'_>,
    )
}

/// What [`point_sums`] adds to one dim of Z's gradient (`zt`, M) in the same pass, in
/// training: `zt_a += r_a (cr - cz z_a) + cw (T_aa z_a + y_a) - t1_a (z_a - mu) inv_den`.
pub(crate) struct ZUpdate<'a> {
    pub cr: f64,
    pub cz: f64,
    pub cw: f64,
    pub inv_den: f64,
    pub zt: &'a mut [f64],
}

/// [`point_terms`]' five sums for one dim, eight lanes each: `sum t1 w`, `sum t1 w^2`
/// (`w = z - mu`), `r'z`, `r'z^2` and `z'(T Z)`, from `inputs` = z, t1, r, the diagonal
/// and y, zero-padded past M (where every lane adds an exact zero), over blocks of eight
/// inducing points, and Z's terms of the same entries if `update` is given. On AVX-512 in
/// registers ([`avx512::point_sums`]), else [`point_sums_portable`], which performs the
/// same operations lane by lane.
fn point_sums(
    inputs: [&[f64]; 5],
    m: usize,
    mu: f64,
    update: Option<ZUpdate<'_>>,
) -> [[f64; 8]; 5] {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU supports AVX-512F.
        return unsafe { avx512::point_sums(inputs, m, mu, update) };
    }
    point_sums_portable(inputs, m, mu, update)
}

/// [`point_sums`] lane by lane.
fn point_sums_portable(
    inputs: [&[f64]; 5],
    m: usize,
    mu: f64,
    mut update: Option<ZUpdate<'_>>,
) -> [[f64; 8]; 5] {
    let mut acc = [[0.0; 8]; 5];
    for a0 in (0..m).step_by(8) {
        let [z, t, r, dg, y] = inputs.map(|v| &v[a0..a0 + 8]);
        for l in 0..8 {
            let w = z[l] - mu;
            acc[0][l] = t[l].mul_add(w, acc[0][l]);
            acc[1][l] = (t[l] * w).mul_add(w, acc[1][l]);
            acc[2][l] = r[l].mul_add(z[l], acc[2][l]);
            acc[3][l] = (r[l] * z[l]).mul_add(z[l], acc[3][l]);
            acc[4][l] = dg[l].mul_add(z[l], y[l]).mul_add(z[l], acc[4][l]);
            if let Some(u) = update.as_mut().filter(|_| a0 + l < m) {
                let psi2 =
                    r[l].mul_add(z[l].mul_add(-u.cz, u.cr), u.cw * dg[l].mul_add(z[l], y[l]));
                u.zt[a0 + l] += psi2 - t[l] * w * u.inv_den;
            }
        }
    }
    acc
}

#[inline(always)]
fn point_terms_impl(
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
        let [a1, a2, rz, rz2, zw] =
            point_sums(inputs, m, mu_d, update).map(|v| v.iter().sum::<f64>());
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
    r: Vec<f64>,
    /// The diagonal of `T` (mp, zero past M).
    diag: Vec<f64>,
    /// The tile pass's sums ((Q + 1) x mp, see [`TileSums`]).
    y: Vec<f64>,
    /// A row group's sums along its rows ((Q + 1) x 8).
    along: Vec<f64>,
    /// `psi1 .* dL_dpsi1` of the point (mp, zero past M).
    t1: Vec<f64>,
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

/// One chunk of points: its scratch and partial sums.
#[derive(Clone, Debug, Default)]
struct Chunk {
    scratch: Psi2Scratch,
    grad_scratch: Psi2GradScratch,
    /// Partial packed psi2 over the chunk's points (P).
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
    /// Sizes the buffers for `n` points, `m` inducing points and `q` latent dims.
    fn ensure(&mut self, n: usize, m: usize, q: usize) {
        let p_len = packed_len(m);
        let count = n.div_ceil(CHUNK_POINTS);
        let fits = self.chunks.len() == count
            && self.blocks.len() == n * p_len
            && self
                .chunks
                .first()
                .is_none_or(|c| c.shared.zt.len() == q * m && c.psi2.len() == p_len);
        if !fits {
            self.chunks = (0..count)
                .map(|_| Chunk {
                    scratch: Psi2Scratch::new(CHUNK_POINTS, m, q),
                    grad_scratch: Psi2GradScratch::new(m, q),
                    psi2: vec![0.0; p_len],
                    shared: SharedSums::zeros(m, q),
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
    let (n, m, q) = (mu.rows(), prep.m, prep.q);
    let p_len = prep.num_pairs();
    ws.ensure(n, m, q);
    ws.chunks
        .par_iter_mut()
        .zip(ws.blocks.par_chunks_mut(CHUNK_POINTS * p_len))
        .zip(psi1.par_chunks_mut(CHUNK_POINTS * m))
        .enumerate()
        .for_each(|(c, ((chunk, blocks), psi1_rows))| {
            let _flush = FlushSubnormals::new();
            let rows = c * CHUNK_POINTS..c * CHUNK_POINTS + psi1_rows.len() / m;
            let (mu_c, s_c) = (
                &mu.data()[rows.start * q..rows.end * q],
                &s.data()[rows.start * q..rows.end * q],
            );
            for ((out, mu_i), s_i) in psi1_rows
                .chunks_exact_mut(m)
                .zip(mu_c.chunks_exact(q))
                .zip(s_c.chunks_exact(q))
            {
                psi1_row(prep, mu_i, s_i, out);
            }
            chunk.psi2.fill(0.0);
            psi2_packed(
                prep,
                mu_c,
                s_c,
                &mut chunk.scratch,
                blocks,
                Some(&mut chunk.psi2),
            );
        });
    let mut psi2 = vec![0.0; p_len];
    for chunk in &ws.chunks {
        add_into(&mut psi2, &chunk.psi2);
    }
    unpack_symmetric(&psi2, m)
}

/// `acc += x`.
pub(crate) fn add_into(acc: &mut [f64], x: &[f64]) {
    for (a, &b) in acc.iter_mut().zip(x) {
        *a += b;
    }
}

/// The full symmetric M x M matrix (row-major) of a packed upper triangle.
pub fn unpack_symmetric(packed: &[f64], m: usize) -> Vec<f64> {
    let mut full = vec![0.0; m * m];
    for ((a, b), &v) in pairs(m).zip(packed) {
        full[a * m + b] = v;
        full[b * m + a] = v;
    }
    full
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
    let p_len = prep.num_pairs();
    ws.ensure(n, m, q);
    let weights = Psi2Weights::new(prep, dl_dpsi2);
    ws.chunks
        .par_iter_mut()
        .zip(ws.blocks.par_chunks(CHUNK_POINTS * p_len))
        .zip(dmu.par_chunks_mut(CHUNK_POINTS * q))
        .zip(ds.par_chunks_mut(CHUNK_POINTS * q))
        .enumerate()
        .for_each(|(c, (((chunk, blocks), dmu_rows), ds_rows))| {
            let _flush = FlushSubnormals::new();
            let Chunk {
                grad_scratch,
                shared,
                ..
            } = chunk;
            shared.reset();
            dmu_rows.fill(0.0);
            ds_rows.fill(0.0);
            let rows = c * CHUNK_POINTS..c * CHUNK_POINTS + dmu_rows.len() / q;
            let (span, span_m) = (rows.start * q..rows.end * q, rows.start * m..rows.end * m);
            chain_rule(
                prep,
                (&mu.data()[span.clone()], &s.data()[span]),
                (&psi1[span_m.clone()], &dl_dpsi1[span_m]),
                blocks,
                &weights,
                grad_scratch,
                (dmu_rows, ds_rows),
                Some(shared),
            );
        });
    let mut total = SharedGrad::zeros(m, q);
    for chunk in &ws.chunks {
        chunk.shared.add_to(&mut total);
    }
    total
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn subnormals_are_flushed_inside_the_guard_only() {
        let tiny = || std::hint::black_box(1e-300) * std::hint::black_box(1e-10);
        assert!(tiny() > 0.0, "gradual underflow outside");
        {
            let _flush = FlushSubnormals::new();
            assert_eq!(tiny(), 0.0);
            // A subnormal input reads as zero.
            assert_eq!(std::hint::black_box(f64::MIN_POSITIVE / 4.0) * 4.0, 0.0);
        }
        assert!(tiny() > 0.0, "the guard restores the thread's mode");
    }

    /// psi2n[a, b] straight from GPy's formula, in log space.
    fn psi2_direct(kern: &Rbf, z: &Matrix, mu: &[f64], s: &[f64], a: usize, b: usize) -> f64 {
        let mut e = 2.0 * kern.variance.ln();
        for (d, l) in kern.lengthscale.iter().enumerate() {
            let (l2, za, zb) = (l * l, z.get(a, d), z.get(b, d));
            let zbar = 0.5 * (za + zb);
            e -= 0.5 * (1.0 + 2.0 * s[d] / l2).ln()
                + (za - zb) * (za - zb) / (4.0 * l2)
                + (mu[d] - zbar) * (mu[d] - zbar) / (2.0 * s[d] + l2);
        }
        e.exp()
    }

    /// One form's test case: Z (21 x 8), a kernel and 19 points ([`tile_points`]) that take
    /// that form, and scratch in which [`cross_terms`] has chosen it.
    struct FormCase {
        z: Matrix,
        kern: Rbf,
        prep: PsiPrep,
        mu: Vec<f64>,
        s: Vec<f64>,
        scratch: Psi2Scratch,
    }

    fn form_case(form: Psi2Form) -> FormCase {
        let (m, q, k) = (21, 8, 19);
        let scale = if form == Psi2Form::Flat { 30.0 } else { 2.0 };
        let z = Matrix::new(
            m,
            q,
            (0..m * q)
                .map(|i| (i as f64 * 0.37).sin() * scale)
                .collect(),
        )
        .unwrap();
        // Longer lengthscales put the cross term's bound near the polynomials' limits,
        // where their every coefficient matters: ~0.04 (six times) and ~0.9 (LONGER).
        let longer = match form {
            Psi2Form::Rows(RowExp::Short) => 6.0,
            Psi2Form::Rows(RowExp::HalfSquared) => LONGER,
            _ => 1.0,
        };
        let lengthscale = [0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 1e3, 1e15];
        let kern = Rbf::new(0.6, lengthscale.iter().map(|l| l * longer).collect()).unwrap();
        let prep = PsiPrep::new(&kern, &z);
        let (mu, s) = tile_points(k, q);
        let mut scratch = Psi2Scratch::new(k, m, q);
        assert_eq!(cross_terms(&prep, &s, &mut scratch.cross), form);
        FormCase {
            z,
            kern,
            prep,
            mu,
            s,
            scratch,
        }
    }

    /// `k` points' means and variances (k x q), small variances and large ones.
    fn tile_points(k: usize, q: usize) -> (Vec<f64>, Vec<f64>) {
        let mu = (0..k * q).map(|i| (i as f64 * 1.3).cos()).collect();
        let s = (0..k * q)
            .map(|i| if i % (2 * q) < q { 1e-3 } else { 0.9 })
            .collect();
        (mu, s)
    }

    const LONGER: f64 = 2.4;
    const FORMS: [Psi2Form; 4] = [
        Psi2Form::Rows(RowExp::Short),
        Psi2Form::Rows(RowExp::HalfSquared),
        Psi2Form::Rows(RowExp::Reduced),
        Psi2Form::Flat,
    ];

    /// Every form against GPy's formula, entry by entry and summed: 19 points (groups of
    /// eight and four, and single points), 231 pairs (whole tiles and rows' partial blocks).
    #[test]
    fn packed_psi2_matches_the_formula() {
        for form in FORMS {
            let FormCase {
                z,
                kern,
                prep,
                mu,
                s,
                mut scratch,
            } = form_case(form);
            let (m, q, k) = (z.rows(), z.cols(), mu.len() / z.cols());
            let p_len = prep.num_pairs();
            let mut out = vec![0.0; k * p_len];
            let mut sum = vec![0.0; p_len];
            psi2_packed(&prep, &mu, &s, &mut scratch, &mut out, Some(&mut sum));
            // Relative to the exponent's size: an exponent of -700 carries an absolute
            // rounding error of ~1e-13 in either evaluation order.
            let mut worst: f64 = 0.0;
            let mut error = |got: f64, want: f64| {
                if want > 1e-290 {
                    let e = ((got - want) / want).abs() / (1.0 + want.ln().abs() / 100.0);
                    worst = worst.max(e);
                }
            };
            for (p, (a, b)) in pairs(m).enumerate() {
                let mut total = 0.0;
                for n in 0..k {
                    let want = psi2_direct(&kern, &z, &mu[n * q..][..q], &s[n * q..][..q], a, b);
                    error(out[n * p_len + p], want);
                    total += want;
                }
                error(sum[p], total);
            }
            assert!(
                worst < 1e-13,
                "{form:?}: worst scaled relative error {worst}"
            );
        }
    }

    /// The CPU's tier (AVX-512 groups of eight points where the CPU has them) against the
    /// portable kernels, bit for bit, in every form; the flat case reaches the clamped
    /// underflow.
    #[test]
    fn every_tier_gives_the_same_blocks() {
        for form in FORMS {
            let FormCase {
                prep,
                mu,
                s,
                mut scratch,
                ..
            } = form_case(form);
            let (p_len, k) = (prep.num_pairs(), mu.len() / prep.q);
            let (mut fast, mut portable) = (vec![0.0; k * p_len], vec![0.0; k * p_len]);
            let (mut fast_sum, mut portable_sum) = (vec![0.0; p_len], vec![0.0; p_len]);
            psi2_packed(&prep, &mu, &s, &mut scratch, &mut fast, Some(&mut fast_sum));
            let (out, sum) = (&mut portable, Some(&mut portable_sum[..]));
            match form {
                Psi2Form::Flat => psi2_tiles_impl(&prep, &scratch, 0, out, sum),
                Psi2Form::Rows(exp) => psi2_rows_impl(&prep, &mut scratch, 0, exp, out, sum),
            }
            if form == Psi2Form::Flat {
                let smallest = portable.iter().copied().fold(f64::INFINITY, f64::min);
                assert!(
                    smallest < 1e-300,
                    "the case should reach the clamp, smallest {smallest}"
                );
            }
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&fast), bits(&portable), "{form:?}");
            assert_eq!(bits(&fast_sum), bits(&portable_sum), "{form:?}");
        }
    }

    #[test]
    fn every_tier_gives_the_same_tile_sums() {
        let FormCase {
            prep,
            mu,
            s,
            mut scratch,
            ..
        } = form_case(Psi2Form::Rows(RowExp::Reduced));
        let (m, q, p_len) = (prep.m, prep.q, prep.num_pairs());
        assert!(
            prep.mp > m + 7,
            "the case should have padding past M's last block"
        );
        let mut blocks = vec![0.0; mu.len() / q * p_len];
        psi2_packed(&prep, &mu, &s, &mut scratch, &mut blocks, None);
        let g: Vec<f64> = (0..p_len)
            .map(|p| (p * 7919 % 23) as f64 / 11.0 - 1.0)
            .collect();
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let mp = prep.mp;
        for block in blocks.chunks_exact(p_len) {
            let run = |fast: bool| {
                let mut sc = Psi2GradScratch::new(m, q);
                sc.y.fill(0.5);
                let out = TileSums {
                    diag: &mut sc.diag[..m],
                    y: &mut sc.y,
                    along: &mut sc.along,
                };
                if fast {
                    psi2_tile_sums(&prep, &g, block, out);
                } else {
                    psi2_tile_sums_impl(&prep, &g, block, out);
                }
                (sc.diag[..m].to_vec(), sc.y)
            };
            let (diag, y) = run(true);
            assert_eq!((bits(&diag), bits(&y)), {
                let (d, y) = run(false);
                (bits(&d), bits(&y))
            });
            // Against the full symmetric T, entry by entry.
            let t = |a: usize, b: usize| {
                let p = packed_row_start(m, a.min(b)) + a.max(b) - a.min(b);
                g[p] * block[p]
            };
            for a in 0..m {
                assert_eq!(diag[a], t(a, a));
                let others = (0..m).filter(|&b| b != a);
                let plain: f64 = others.clone().map(|b| t(a, b)).sum();
                assert!((y[q * mp + a] - plain).abs() <= 1e-12 * (1.0 + plain.abs()));
                for d in 0..q {
                    let tz: f64 = others.clone().map(|b| t(a, b) * prep.z[b * q + d]).sum();
                    let got = y[d * mp + a];
                    assert!(
                        (got - tz).abs() <= 1e-12 * (1.0 + tz.abs()),
                        "{a} {d}: {got} {tz}"
                    );
                }
            }
            assert!(y[q * mp + m..q * mp + m.next_multiple_of(TILE)]
                .iter()
                .all(|&v| v == 0.0));
        }
    }

    #[test]
    fn every_tier_gives_the_same_point_sums() {
        let (m, mp) = (21, padded_len(21));
        let inputs: Vec<Vec<f64>> = (0..5)
            .map(|k| {
                (0..mp)
                    .map(|a| {
                        if a < m {
                            ((a * 7 + k * 13) as f64 * 0.31).sin()
                        } else {
                            0.0
                        }
                    })
                    .collect()
            })
            .collect();
        let inputs: [&[f64]; 5] = std::array::from_fn(|k| &inputs[k][..]);
        let bits = |v: [[f64; 8]; 5]| v.map(|l| l.map(f64::to_bits));
        let start: Vec<f64> = (0..m).map(|a| (a as f64 * 0.7).cos()).collect();
        let (mut zt_fast, mut zt_portable) = (start.clone(), start.clone());
        fn update(zt: &mut [f64]) -> ZUpdate<'_> {
            let (cr, cz, cw, inv_den) = (0.4, 1.3, -0.6, 2.1);
            ZUpdate {
                cr,
                cz,
                cw,
                inv_den,
                zt,
            }
        }
        let fast = point_sums(inputs, m, 0.3, Some(update(&mut zt_fast)));
        let portable = point_sums_portable(inputs, m, 0.3, Some(update(&mut zt_portable)));
        assert_eq!(bits(fast), bits(portable));
        assert_eq!(bits(fast), bits(point_sums(inputs, m, 0.3, None)));
        let zt_bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(zt_bits(&zt_fast), zt_bits(&zt_portable));
        // Z's terms, entry by entry as the update's doc says.
        let [z, t1, r, dg, y] = inputs;
        for a in 0..m {
            let psi2 = r[a] * (0.4 - 1.3 * z[a]) - 0.6 * (dg[a] * z[a] + y[a]);
            let want = start[a] + psi2 - t1[a] * (z[a] - 0.3) * 2.1;
            assert!(
                (zt_fast[a] - want).abs() < 1e-12,
                "{a}: {} {want}",
                zt_fast[a]
            );
        }
        // The padding adds exact zeros: the sums are those of the M entries.
        let want: f64 = (0..m).map(|a| inputs[2][a] * inputs[0][a]).sum();
        let got: f64 = fast[2].iter().sum();
        assert!((got - want).abs() < 1e-14, "{got} {want}");
    }

    #[test]
    fn row_polynomials_match_libm_on_their_ranges() {
        for (exp, limit, tol) in [
            (RowExp::Short, CROSS_SHORT, 3e-16),
            (RowExp::HalfSquared, CROSS_SQUARED, 5e-16),
        ] {
            let worst = (0..=20_000)
                .map(|k| limit * (k as f64 / 10_000.0 - 1.0))
                .map(|x| {
                    let y = match exp {
                        RowExp::Short => row_exp::<{ RowExp::Short as u8 }, 1, 1>(&[[x]]),
                        _ => row_exp::<{ RowExp::HalfSquared as u8 }, 1, 1>(&[[x]]),
                    }[0][0];
                    ((y - x.exp()) / x.exp()).abs()
                })
                .fold(0.0, f64::max);
            assert!(worst < tol, "{exp:?}: worst relative error {worst}");
        }
    }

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
