//! psi2's flat form, for points whose variances are not small against the lengthscales: the
//! whole exponent `kz[p] + shift_n + sum_q zs_q[p] (beta_q + alpha_q zs_q[p])` over blocks
//! of eight pairs and a full `exp` per entry, eight points at a time where a block is one
//! register (AVX-512), else four.
use super::prep::{Psi2Scratch, PsiPrep};
use crate::exp::exp_blocks;
use crate::lanes::{Block, Ops, Simd, LANES};

simd_dispatch! {
    /// The exponents and `exp` of [`psi2_packed`](super::psi2_packed), block by block of
    /// pairs (the last one padded).
    pub fn psi2_tiles => psi2_tiles_impl(
        prep: &'a PsiPrep, scratch: &'a Psi2Scratch, out: &'a mut [f64], sum: Option<&'a mut [f64]>,
    )
}

#[inline(always)]
fn psi2_tiles_impl<S: Simd>(
    simd: S,
    prep: &PsiPrep,
    scratch: &Psi2Scratch,
    out: &mut [f64],
    mut sum: Option<&mut [f64]>,
) {
    for p0 in (0..prep.num_pairs()).step_by(LANES) {
        psi2_tile(simd, prep, scratch, p0, out, sum.as_deref_mut());
    }
}

/// The exponents, `exp` and stores of [`psi2_tile`] for the `NP` points from `start`, each
/// added into `acc` in point order.
#[inline(always)]
fn psi2_points<S: Simd, const NP: usize>(
    simd: S,
    prep: &PsiPrep,
    scratch: &Psi2Scratch,
    p0: usize,
    start: usize,
    out: &mut [f64],
    acc: &mut Block,
) {
    let ops = Ops(simd);
    let (q, p_len) = (prep.q, prep.num_pairs());
    let len = (p_len - p0).min(LANES);
    let flat = prep.flat();
    let kz = Block::load_partial(&flat.kz[p0..p0 + len]);
    let mut e = [Block::ZERO; NP];
    for (j, ej) in e.iter_mut().enumerate() {
        *ej = ops.add(kz, Block::splat(scratch.shift[start + j]));
    }
    for (d, zs) in flat.zs.chunks_exact(p_len).enumerate() {
        let zs = Block::load_partial(&zs[p0..p0 + len]);
        for (j, ej) in e.iter_mut().enumerate() {
            let i = (start + j) * q + d;
            let u = ops.fma(
                zs,
                Block::splat(scratch.alpha[i]),
                Block::splat(scratch.beta[i]),
            );
            *ej = ops.fma(u, zs, *ej);
        }
    }
    exp_blocks(simd, &mut e);
    for (j, ej) in e.iter().enumerate() {
        ej.store_partial(&mut out[(start + j) * p_len + p0..][..len]);
        *acc = ops.add(*acc, *ej);
    }
}

/// [`psi2_tiles`] for the pairs `p0..p0 + 8` of every point, several points' blocks at a
/// time so that their `exp` chains run interleaved.
#[inline(always)]
fn psi2_tile<S: Simd>(
    simd: S,
    prep: &PsiPrep,
    scratch: &Psi2Scratch,
    p0: usize,
    out: &mut [f64],
    sum: Option<&mut [f64]>,
) {
    let k = out.len() / prep.num_pairs();
    let mut acc = Block::ZERO;
    let mut start = 0;
    if S::F64_LANES >= LANES {
        while start + 8 <= k {
            psi2_points::<S, 8>(simd, prep, scratch, p0, start, out, &mut acc);
            start += 8;
        }
    }
    while start + 4 <= k {
        psi2_points::<S, 4>(simd, prep, scratch, p0, start, out, &mut acc);
        start += 4;
    }
    while start < k {
        psi2_points::<S, 1>(simd, prep, scratch, p0, start, out, &mut acc);
        start += 1;
    }
    if let Some(sum) = sum {
        let len = (prep.num_pairs() - p0).min(LANES);
        let sum = &mut sum[p0..p0 + len];
        Ops(simd)
            .add(Block::load_partial(sum), acc)
            .store_partial(sum);
    }
}
