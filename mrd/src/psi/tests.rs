//! psi's kernels against GPy's formula on every SIMD tier the CPU has, and every tier against
//! the scalar one bit for bit.
use super::point_sums::{point_sums, ZUpdate};
use super::prep::{packed_row_start, padded_len, pairs, Psi2Scratch, PsiPrep};
use super::psi2::{cross_terms, psi2_packed, Psi2Form, CROSS_SHORT, CROSS_SQUARED};
use super::rows::{row_exp, RowExp};
use super::tiles::{psi2_tile_sums, TileSums, TILE};
use super::Psi2GradScratch;
use crate::kern::Rbf;
use crate::lanes::{Block, Simd};
use crate::matrix::Matrix;
use crate::simd::{assert_same_bits_on_every_tier, on_every_tier};

simd_dispatch! {
    /// [`point_sums`] on the active tier, as [`point_terms`](super::chain::point_terms) runs it.
    fn point_sums_on_tier => point_sums_with(
        inputs: [&'a [f64]; 5], m: usize, mu: f64, update: Option<ZUpdate<'a>>,
    ) -> [Block; 5]
}

#[inline(always)]
fn point_sums_with<S: Simd>(
    simd: S,
    inputs: [&[f64]; 5],
    m: usize,
    mu: f64,
    update: Option<ZUpdate<'_>>,
) -> [Block; 5] {
    point_sums(simd, inputs, m, mu, update)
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

/// Every form against GPy's formula on every tier, entry by entry and summed: 19 points
/// (groups of eight and four, and single points), 231 pairs (whole tiles and rows' partial
/// blocks).
#[test]
fn packed_psi2_matches_the_formula() {
    on_every_tier(|_| packed_psi2_matches_the_formula_on_this_tier());
}

fn packed_psi2_matches_the_formula_on_this_tier() {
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

/// Every tier against the scalar one, bit for bit, in every form; the flat case reaches
/// the clamped underflow.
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
        let mut run = || {
            let (mut out, mut sum) = (vec![0.0; k * p_len], vec![0.0; p_len]);
            psi2_packed(&prep, &mu, &s, &mut scratch, &mut out, Some(&mut sum));
            out.extend(sum);
            out
        };
        if form == Psi2Form::Flat {
            let smallest = run().into_iter().fold(f64::INFINITY, f64::min);
            assert!(
                smallest < 1e-300,
                "the case should reach the clamp, smallest {smallest}"
            );
        }
        assert_same_bits_on_every_tier(&format!("{form:?}"), run);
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
    let mp = prep.mp;
    for block in blocks.chunks_exact(p_len) {
        let run = || {
            let mut sc = Psi2GradScratch::new(m, q);
            sc.y.fill(0.5);
            let out = TileSums {
                diag: &mut sc.diag[..m],
                y: &mut sc.y,
                along: &mut sc.along,
            };
            psi2_tile_sums(&prep, &g, block, out);
            (sc.diag[..m].to_vec(), sc.y)
        };
        assert_same_bits_on_every_tier("tile sums", || {
            let (diag, y) = run();
            [diag, y].concat()
        });
        let (diag, y) = run();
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
    let start: Vec<f64> = (0..m).map(|a| (a as f64 * 0.7).cos()).collect();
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
    let flat = |sums: [Block; 5]| sums.iter().flat_map(|b| b.0).collect::<Vec<_>>();
    let run = || {
        let mut zt = start.clone();
        let sums = point_sums_on_tier(inputs, m, 0.3, Some(update(&mut zt)));
        assert_eq!(flat(sums), flat(point_sums_on_tier(inputs, m, 0.3, None)));
        (sums, zt)
    };
    assert_same_bits_on_every_tier("point sums", || {
        let (sums, zt) = run();
        [flat(sums), zt].concat()
    });
    let (fast, zt_fast) = run();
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
    let got = fast[2].sum();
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
                let (scalar, x1) = (pulp::Scalar::new(), [Block::splat(x)]);
                let y = match exp {
                    RowExp::Short => row_exp::<_, { RowExp::Short as u8 }, 1>(scalar, &x1),
                    _ => row_exp::<_, { RowExp::HalfSquared as u8 }, 1>(scalar, &x1),
                }[0]
                .0[0];
                ((y - x.exp()) / x.exp()).abs()
            })
            .fold(0.0, f64::max);
        assert!(worst < tol, "{exp:?}: worst relative error {worst}");
    }
}
