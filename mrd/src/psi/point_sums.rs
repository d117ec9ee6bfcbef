//! The per-dim sums of one point's chain rule over the inducing points, and Z's terms of the
//! same entries, in blocks of eight lanes.
use crate::lanes::{Block, Ops, Simd, LANES};

/// What [`point_sums`](super::chain::point_sums) adds to one dim of Z's gradient (`zt`, M) in the
/// same pass, in training: `zt_a += r_a (cr - cz z_a) + cw (T_aa z_a + y_a) - t1_a (z_a - mu)
/// inv_den`.
pub(super) struct ZUpdate<'a> {
    pub cr: f64,
    pub cz: f64,
    pub cw: f64,
    pub inv_den: f64,
    pub zt: &'a mut [f64],
}

/// [`point_terms`](super::chain::point_terms)' five sums for one dim, a block each: `sum t1
/// w`, `sum t1 w^2` (`w = z - mu`), `r'z`, `r'z^2` and `z'(T Z)`, from `inputs` = z, t1, r,
/// the diagonal and y, zero-padded past M (where every lane adds an exact zero), over blocks
/// of eight inducing points, and Z's terms of the same entries if `update` is given.
#[inline(always)]
pub(super) fn point_sums<S: Simd>(
    simd: S,
    inputs: [&[f64]; 5],
    m: usize,
    mu: f64,
    mut update: Option<ZUpdate<'_>>,
) -> [Block; 5] {
    let ops = Ops(simd);
    let mut acc = [Block::ZERO; 5];
    let mu = Block::splat(mu);
    for a0 in (0..m).step_by(LANES) {
        let [z, t, r, dg, y] = inputs;
        let (z, t, r) = (
            Block::load(&z[a0..]),
            Block::load(&t[a0..]),
            Block::load(&r[a0..]),
        );
        let (dg, y) = (Block::load(&dg[a0..]), Block::load(&y[a0..]));
        let w = ops.sub(z, mu);
        let tw = ops.mul(t, w);
        let zw = ops.fma(dg, z, y);
        acc[0] = ops.fma(t, w, acc[0]);
        acc[1] = ops.fma(tw, w, acc[1]);
        acc[2] = ops.fma(r, z, acc[2]);
        acc[3] = ops.fma(ops.mul(r, z), z, acc[3]);
        acc[4] = ops.fma(zw, z, acc[4]);
        if let Some(u) = update.as_mut() {
            let coeff = ops.fma(z, Block::splat(-u.cz), Block::splat(u.cr));
            let psi2 = ops.fma(r, coeff, ops.mul(Block::splat(u.cw), zw));
            let terms = ops.sub(psi2, ops.mul(tw, Block::splat(u.inv_den)));
            let zt = &mut u.zt[a0..(a0 + LANES).min(m)];
            ops.add(Block::load_partial(zt), terms).store_partial(zt);
        }
    }
    acc
}
