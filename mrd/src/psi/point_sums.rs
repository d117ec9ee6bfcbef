//! The per-dim sums of one point's chain rule over the inducing points, and Z's terms of the
//! same entries, lane by lane (the AVX-512 form is [`super::avx512::point_sums`]).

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

/// [`point_sums`](super::chain::point_sums) lane by lane.
pub(super) fn point_sums_portable(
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
