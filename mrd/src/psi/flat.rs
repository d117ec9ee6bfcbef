//! psi2's flat form, for points whose variances are not small against the lengthscales: the
//! whole exponent `kz[p] + shift_n + sum_q zs_q[p] (beta_q + alpha_q zs_q[p])` over tiles of
//! pairs and a full `exp` per entry. Portable kernels, four points at a time;
//! [`super::avx512::pair_tiles`] takes eight.
use super::prep::{Psi2Scratch, PsiPrep};
use crate::exp::exp_lanes;
use crate::matrix::add_into;

simd_dispatch! {
    /// The exponents and `exp` of [`psi2_packed`](super::psi2_packed) for the pairs from
    /// `first`, tile by tile of pairs, four points at a time.
    pub fn psi2_tiles_from => psi2_tiles_impl(
        prep: &PsiPrep, scratch: &Psi2Scratch, first: usize, out: &mut [f64], sum: Option<&mut [f64]>,
    )
}

#[inline(always)]
pub(super) fn psi2_tiles_impl(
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

/// [`psi2_tiles`](super::psi2::psi2_tiles) for the pairs `p0..p0 + TW` of every point;
/// `W = 4 TW` lanes hold four points' exponents, so four `exp` chains run interleaved.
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
