//! `exp` of lane arrays and slices, vectorised and reproducible bit for bit on every SIMD
//! tier: libm's `exp` neither vectorises nor pipelines, and the kernel and psi statistics
//! spend most of their time in it.

use crate::lanes::{Block, Ops, Simd, LANES};

/// 1.5 * 2^52: adding it rounds to an integer.
pub(crate) const EXP_SHIFT: f64 = 6_755_399_441_055_744.0;
/// ln 2 split as fdlibm does; the high part has zero low bits, so `k * EXP_LN2_HI` is exact.
pub(crate) const EXP_LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
pub(crate) const EXP_LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
/// The Taylor coefficients after the leading [`EXP_LAST`] = 1 / 12!, highest first.
pub(crate) const EXP_COEFFS: [f64; 12] = [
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
pub(crate) const EXP_LAST: f64 = 1.0 / 479_001_600.0;

/// `exp` of `N` blocks by Cody–Waite reduction and a degree-12 Taylor polynomial,
/// branch-free and staged coefficient by coefficient so the blocks form independent FMA
/// chains (the libm call neither vectorises nor pipelines). Relative error about 2 ulp on
/// [-708, 709]; outside, the argument is clamped (below: ~3e-308 instead of 0, harmless in a
/// sum of exponentials; NaN stays NaN).
#[inline(always)]
pub(crate) fn exp_blocks<S: Simd, const N: usize>(simd: S, x: &mut [Block; N]) {
    let ops = Ops(simd);
    let mut t = [Block::ZERO; N];
    let mut r = [Block::ZERO; N];
    for j in 0..N {
        let xc = ops.clamp(x[j], -708.0, 709.0);
        t[j] = ops.fma(
            xc,
            Block::splat(std::f64::consts::LOG2_E),
            Block::splat(EXP_SHIFT),
        );
        let k = ops.sub(t[j], Block::splat(EXP_SHIFT));
        r[j] = ops.fnma(
            k,
            Block::splat(EXP_LN2_LO),
            ops.fnma(k, Block::splat(EXP_LN2_HI), xc),
        );
    }
    let mut p = [Block::splat(EXP_LAST); N];
    for c in EXP_COEFFS {
        for j in 0..N {
            p[j] = ops.fma(p[j], r[j], Block::splat(c));
        }
    }
    for j in 0..N {
        // The low mantissa bits of t hold k; shifting k + 1023 into the exponent gives 2^k.
        x[j] = ops.mul(p[j], ops.pow2_of_shifted(t[j]));
    }
}

/// `exp` of every entry: four blocks at a time, then single blocks, the last one padded.
#[inline(always)]
pub(crate) fn exp_in_place<S: Simd>(simd: S, v: &mut [f64]) {
    let mut quads = v.chunks_exact_mut(4 * LANES);
    for q in &mut quads {
        let mut b = [Block::ZERO; 4];
        for (j, bj) in b.iter_mut().enumerate() {
            *bj = Block::load(&q[j * LANES..]);
        }
        exp_blocks(simd, &mut b);
        for (j, bj) in b.iter().enumerate() {
            bj.store(&mut q[j * LANES..]);
        }
    }
    for rest in quads.into_remainder().chunks_mut(LANES) {
        let mut b = [Block::load_partial(rest)];
        exp_blocks(simd, &mut b);
        b[0].store_partial(rest);
    }
}

simd_dispatch! {
    /// `exp` of every entry, vectorised (accuracy and clamping as [`exp_blocks`]).
    pub(crate) fn exp_slice => exp_in_place(v: &'a mut [f64])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_exp_matches_libm_on_every_tier() {
        let xs: Vec<f64> = (0..200_001).map(|k| -700.0 + k as f64 * 0.0035).collect();
        crate::simd::assert_same_bits_on_every_tier("exp", || {
            let mut ys = xs.clone();
            exp_slice(&mut ys);
            ys
        });
        let mut ys = xs.clone();
        exp_slice(&mut ys);
        let worst = xs
            .iter()
            .zip(&ys)
            .map(|(x, y)| ((y - x.exp()) / x.exp()).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-15, "worst relative error {worst}");
        for (tier, special) in crate::simd::on_every_tier(|_| {
            let mut special = [-1000.0, f64::NAN, 0.0, 1000.0];
            exp_slice(&mut special);
            special
        }) {
            assert!(
                special[0] < 1e-307 && special[1].is_nan() && special[2] == 1.0,
                "{tier}: {special:?}"
            );
            assert!(special[3] > 1e307 && special[3].is_finite(), "{tier}");
        }
    }
}
