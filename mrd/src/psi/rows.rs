//! psi2's row form, taken where the points' variances are small against the lengthscales:
//! `psi2n[a, b] = F[a] F[b] exp(x_ab)` from per-row factors `F` and a small cross term
//! `x_ab`, whose `exp` is a short polynomial where its bound allows ([`RowExp`]), in blocks
//! of eight entries of a row, for eight points at a time where a block is one register
//! (AVX-512), else four (the blocks of more would not fit the registers).
use super::prep::{Psi2Scratch, PsiPrep};
use crate::exp::{exp_blocks, exp_in_place, EXP_COEFFS};
use crate::lanes::{prefetch_write, Block, Ops, Simd, LANES};

/// How far ahead of its stores the row kernel prefetches a point's block, in entries.
const STORE_AHEAD: usize = 128;

/// `exp(x) = sum_k x^k / k!` to degree 8, highest first (the tail of [`EXP_COEFFS`]): for
/// `|x| <= CROSS_SHORT` the remainder is below 4e-17 relative, so no range reduction is
/// needed.
pub(super) const CROSS_COEFFS: &[f64] = EXP_COEFFS.split_at(3).1;
/// `exp(x / 2) = sum_k x^k / (2^k k!)` to degree 14, highest first: for `|x| <= 1` the
/// remainder is below 4e-17 relative, and the square is `exp(x)` within about 2 ulp, as
/// [`exp_blocks`], in 15 operations instead of 19.
pub(super) const HALF_COEFFS: [f64; 15] = {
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
    /// Range-reduced ([`exp_blocks`]).
    Reduced,
}

/// `exp` of a row form's blocks as `EXP` ([`RowExp`] as `u8`) says.
#[inline(always)]
pub(super) fn row_exp<S: Simd, const EXP: u8, const NP: usize>(
    simd: S,
    x: &[Block; NP],
) -> [Block; NP] {
    let ops = Ops(simd);
    if EXP == RowExp::Reduced as u8 {
        let mut e = *x;
        exp_blocks(simd, &mut e);
        return e;
    }
    let coeffs: &[f64] = if EXP == RowExp::HalfSquared as u8 {
        &HALF_COEFFS
    } else {
        CROSS_COEFFS
    };
    let mut h = [Block::splat(coeffs[0]); NP];
    for &c in &coeffs[1..] {
        for (hj, xj) in h.iter_mut().zip(x) {
            *hj = ops.fma(*hj, *xj, Block::splat(c));
        }
    }
    if EXP == RowExp::HalfSquared as u8 {
        for hj in &mut h {
            *hj = ops.mul(*hj, *hj);
        }
    }
    h
}

simd_dispatch! {
    /// One point's row factors `F[a] = exp(half_log_c - sum_q [d_q (mu_q - z_aq)^2 +
    /// c_q z_aq^2] / 2)` into `out` (M), from its mean, variance and cross coefficients `c`
    /// ([`cross_terms`](super::psi2::cross_terms)); `half_log_c` is half the log of the
    /// constant factor.
    pub fn row_factors => row_factors_impl(
        prep: &'a PsiPrep, point: (&'a [f64], &'a [f64], &'a [f64]), half_log_c: f64,
        out: &'a mut [f64],
    )
}

#[inline(always)]
fn row_factors_impl<S: Simd>(
    simd: S,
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
    exp_in_place(simd, out);
}

simd_dispatch! {
    /// The row form of [`psi2_packed`](super::psi2_packed), `exp(x)` as `exp` says.
    pub fn psi2_rows => psi2_rows_impl(
        prep: &'a PsiPrep, scratch: &'a mut Psi2Scratch, exp: RowExp,
        out: &'a mut [f64], sum: Option<&'a mut [f64]>,
    )
}

#[inline(always)]
fn psi2_rows_impl<S: Simd>(
    simd: S,
    prep: &PsiPrep,
    scratch: &mut Psi2Scratch,
    exp: RowExp,
    out: &mut [f64],
    sum: Option<&mut [f64]>,
) {
    const SHORT: u8 = RowExp::Short as u8;
    const HALF_SQUARED: u8 = RowExp::HalfSquared as u8;
    const REDUCED: u8 = RowExp::Reduced as u8;
    // Direct calls, not a function pointer: a call through a pointer is not inlined, and
    // only what is inlined into the dispatch is compiled for the tier.
    // The recipe's Q is compiled as a constant too: the dim loops unroll.
    match (exp, prep.q) {
        (RowExp::Short, 8) => psi2_row_groups::<S, SHORT, 8>(simd, prep, scratch, out, sum),
        (RowExp::Short, _) => psi2_row_groups::<S, SHORT, 0>(simd, prep, scratch, out, sum),
        (RowExp::HalfSquared, 8) => {
            psi2_row_groups::<S, HALF_SQUARED, 8>(simd, prep, scratch, out, sum)
        }
        (RowExp::HalfSquared, _) => {
            psi2_row_groups::<S, HALF_SQUARED, 0>(simd, prep, scratch, out, sum)
        }
        (RowExp::Reduced, 8) => psi2_row_groups::<S, REDUCED, 8>(simd, prep, scratch, out, sum),
        (RowExp::Reduced, _) => psi2_row_groups::<S, REDUCED, 0>(simd, prep, scratch, out, sum),
    }
}

#[inline(always)]
fn psi2_row_groups<S: Simd, const EXP: u8, const Q: usize>(
    simd: S,
    prep: &PsiPrep,
    scratch: &mut Psi2Scratch,
    out: &mut [f64],
    mut sum: Option<&mut [f64]>,
) {
    let k = out.len() / prep.num_pairs();
    let mut start = 0;
    if S::F64_LANES >= LANES {
        while start + 8 <= k {
            psi2_row_points::<S, 8, EXP, Q>(simd, prep, scratch, start, out, sum.as_deref_mut());
            start += 8;
        }
    }
    while start + 4 <= k {
        psi2_row_points::<S, 4, EXP, Q>(simd, prep, scratch, start, out, sum.as_deref_mut());
        start += 4;
    }
    while start < k {
        psi2_row_points::<S, 1, EXP, Q>(simd, prep, scratch, start, out, sum.as_deref_mut());
        start += 1;
    }
}

/// The row form for the `NP` points from `start` (`Q` latent dims, 0: any): row `a` of
/// every point, one block of entries `b..b + 8` at a time (the last block of a row reads
/// into the zero padding, and its zeros past the row are stored whole but at the block's
/// end), each added into `sum` in point order. Per lane: `x = sum_q (c_q z_aq) z_bq` from
/// `q = 0` up, `exp(x)` by [`row_exp`], then `(F[a] F[b]) exp(x)`.
#[inline(always)]
fn psi2_row_points<S: Simd, const NP: usize, const EXP: u8, const Q: usize>(
    simd: S,
    prep: &PsiPrep,
    scratch: &mut Psi2Scratch,
    start: usize,
    out: &mut [f64],
    mut sum: Option<&mut [f64]>,
) {
    let ops = Ops(simd);
    let (m, mp, p_len) = (prep.m, prep.mp, prep.num_pairs());
    // `Q` dims (0: `prep.q`).
    let q = if Q > 0 { Q } else { prep.q };
    let Psi2Scratch {
        cross,
        factor,
        row_coeffs,
        ..
    } = scratch;
    let factor = &factor[start * mp..(start + NP) * mp];
    let zt = prep.zt_pad();
    let mut row_start = 0;
    for a in 0..m {
        for j in 0..NP {
            for d in 0..q {
                row_coeffs[j * q + d] = cross[(start + j) * q + d] * prep.z[a * q + d];
            }
        }
        for b0 in (a..m).step_by(LANES) {
            let z0 = Block::load(&zt[b0..]);
            let mut x = [Block::ZERO; NP];
            for (j, xj) in x.iter_mut().enumerate() {
                *xj = ops.mul(Block::splat(row_coeffs[j * q]), z0);
            }
            for d in 1..q {
                let zd = Block::load(&zt[d * mp + b0..]);
                for (j, xj) in x.iter_mut().enumerate() {
                    *xj = ops.fma(Block::splat(row_coeffs[j * q + d]), zd, *xj);
                }
            }
            let mut p = row_exp::<S, EXP, NP>(simd, &x);
            for (j, pj) in p.iter_mut().enumerate() {
                let fj = &factor[j * mp..][..mp];
                *pj = ops.mul(*pj, ops.mul(Block::splat(fj[a]), Block::load(&fj[b0..])));
            }
            // A row's last block is stored whole where the point's block goes on: its lanes
            // past M are exact zeros (F is zero there), and they land on entries of later
            // rows, which are stored (and added into `sum`) after them.
            let off = row_start + b0 - a;
            let at = (start, off, p_len);
            if off + LANES <= p_len {
                store_points(simd, &p, at, LANES, out, sum.as_deref_mut());
            } else {
                store_points(simd, &p, at, (m - b0).min(LANES), out, sum.as_deref_mut());
            }
        }
        row_start += m - a;
    }
}

/// The first `len` lanes of the blocks `p` of the points from `start`, at entry `off` of
/// each point's block in `out` (P = `p_len` each), each also added into `sum` in point
/// order. Inlined where `len` is a constant, so whole blocks are plain stores.
#[inline(always)]
fn store_points<S: Simd, const NP: usize>(
    simd: S,
    p: &[Block; NP],
    (start, off, p_len): (usize, usize, usize),
    len: usize,
    out: &mut [f64],
    sum: Option<&mut [f64]>,
) {
    for (j, pj) in p.iter().enumerate() {
        let row = (start + j) * p_len + off;
        prefetch_write(out.as_ptr().wrapping_add(row + STORE_AHEAD));
        pj.store_partial(&mut out[row..][..len]);
    }
    if let Some(sum) = sum {
        let acc = &mut sum[off..off + len];
        let mut total = Block::load_partial(acc);
        for pj in p {
            total = Ops(simd).add(total, *pj);
        }
        total.store_partial(acc);
    }
}
