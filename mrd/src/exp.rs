//! `exp` of lane arrays and slices, vectorised and reproducible bit for bit on every SIMD
//! tier: libm's `exp` neither vectorises nor pipelines, and the kernel and psi statistics
//! spend most of their time in it.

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

/// `exp` of W lanes by Cody–Waite reduction and a degree-12 Taylor polynomial, branch-free
/// and staged coefficient by coefficient so the lanes form independent FMA chains (the libm
/// call neither vectorises nor pipelines). Relative error about 2 ulp on [-708, 709];
/// outside, the argument is clamped (below: ~3e-308 instead of 0, harmless in a sum of
/// exponentials; NaN stays NaN).
#[inline(always)]
pub(crate) fn exp_lanes<const W: usize>(x: &mut [f64; W]) {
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
pub(crate) fn exp_in_place(v: &mut [f64]) {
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
    pub(crate) fn exp_slice => exp_in_place(v: &mut [f64])
}

#[cfg(test)]
mod tests {
    use super::*;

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
