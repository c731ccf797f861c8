//! Curvature measure and its seeding thresholds, thesis §2.4.1, Eq. 2.13, and Appendix 2.7.
//!
//! `c_i = Σ_j W_i^{λc}(x_j) n_i·(x_i − x_j)` (Eq. 2.13): the weighted signed distance of the
//! neighbours below the tangent plane of point `i`, positive on convex (drop-like) parts
//! for outward normals. It is not the mean curvature but it is bounded and robust, and
//! Algorithm 2.2 thresholds it between `c_min` (a thin sheet) and `c_max` (a single drop).
//!
//! [`thresholds`] evaluates the Appendix 2.7 integrals — Eq. 2.13 on a surface of infinite,
//! uniform point density, where `W` becomes the triangular kernel `K` of Eq. 2.1 — for a
//! kernel radius `ρ·λc`, on the drop (sphere of radius λc) and on the thin sheet (a half
//! cylinder of radius λc capped by the planes `|z| = λc` below its axis). For ρ = 1 they give
//! `c_max = 3/20·λc` and `c_min = 0.0771413·λc`; for another radius the thresholds are
//! recomputed, since the paper's values hold for ρ = 1 only.
//!
//! The 2D integrals reduce to 1D ones: along any straight line at distance `q` from the
//! evaluation point (a cylinder ruling or a horizontal line of a plane), the kernel integrates
//! in closed form, `∫ K(√(x² + q²)) dx = X − (q²/R)·asinh(X/q)` with `X = √(R² − q²)`, and
//! Eq. 2.13's height is constant on that line. The remaining integral across the lines is
//! done by adaptive Gauss–Kronrod (7/15) quadrature.

use rayon::prelude::*;

use crate::geom::V3;
use crate::math::Real;
use crate::spatial::Neighbours;

/// Eq. 2.13 for the first `nbrs.len()` points (points past that are ghosts that only appear
/// as neighbours). `nbrs` holds the `W^{λc}` rows (self excluded, [`super::kernel`]);
/// `normals` are unit. An empty row gives 0. Each row is summed in index order, so the
/// result does not depend on the thread count.
pub fn curvature(pos: &[V3], normals: &[V3], nbrs: &Neighbours) -> Vec<Real> {
    assert!(pos.len() >= nbrs.len() && normals.len() >= nbrs.len());
    (0..nbrs.len())
        .into_par_iter()
        .map(|i| {
            let (xi, ni) = (pos[i], normals[i]);
            nbrs.row(i).map(|(j, w)| w * ni.dot(xi - pos[j])).sum()
        })
        .collect()
}

/// The curvature thresholds `(c_min, c_max)` of Appendix 2.7 in units of λc, for a
/// curvature kernel of radius `radius_over_lambda_c·λc`: `c_min` is Eq. 2.13 at the ridge
/// of a thin sheet and `c_max` at any point of a drop, both of radius λc and infinitely
/// densely sampled. Multiply by λc for lengths. At radius λc: `(0.0771413…, 0.15)`.
///
/// For radii up to 2λc the drop value is `3ρ²/20` in closed form (it saturates at 1 once the
/// kernel covers the whole drop). The sheet value grows without bound once the kernel
/// reaches the sheet's planes (ρ > √2): measured 0.0189, 0.0428, 0.0771, 0.160, 0.329, 0.489,
/// 0.649 at ρ = 0.5, 0.75, 1, √2, 2, 2.5, 3 (drop 0.0375, 0.0844, 0.15, 0.30, 0.6, 0.771,
/// 0.84). The two cross at ρ ≈ 3.752, beyond which `c_min ≥ c_max` and the thresholds stop
/// meaning anything: the caller should reject such radii. A non-positive or non-finite
/// radius gives NaNs.
pub fn thresholds(radius_over_lambda_c: Real) -> (Real, Real) {
    let r = radius_over_lambda_c;
    if !(r > 0.0 && r.is_finite()) {
        return (Real::NAN, Real::NAN);
    }
    (sheet(r), drop(r))
}

/// Absolute tolerance of each 1D integral (the integrals are O(ρ²)…O(ρ⁴)).
const TOL: Real = 1e-14;

/// Eq. 2.13 on the unit sphere for kernel radius `r`: with θ the polar angle from the
/// evaluation point, the chord is `2 sin(θ/2)`, the height `1 − cos θ` and the area element
/// `2π sin θ dθ` (the 2π cancels).
fn drop(r: Real) -> Real {
    let te = 2.0 * (r / 2.0).min(1.0).asin();
    let k = |t: Real| tri(2.0 * (t / 2.0).sin(), r) * t.sin();
    let num = integrate(&|t| (1.0 - t.cos()) * k(t), 0.0, te, TOL);
    let den = integrate(&k, 0.0, te, TOL);
    num / den
}

/// Eq. 2.13 at the ridge `(0, 1, 0)` of the unit thin sheet for kernel radius `r`. Cylinder
/// ruling at angle θ from the ridge: distance `2 sin(θ/2)`, height `1 − cos θ`, element
/// `dx dθ`, θ ∈ [0, π/2] (twice, by symmetry). Plane line at depth `w = 1 − y ≥ 1` on
/// `z = ±1`: distance `√(w² + 1)`, height `w`, element `dx dw` (twice).
fn sheet(r: Real) -> Real {
    use std::f64::consts::FRAC_PI_2;
    let te = (2.0 * (r / 2.0).min(1.0).asin()).min(FRAC_PI_2);
    let lc = |t: Real| line(2.0 * (t / 2.0).sin(), r);
    let mut num = integrate(&|t| (1.0 - t.cos()) * lc(t), 0.0, te, TOL);
    let mut den = integrate(&lc, 0.0, te, TOL);
    if r * r > 2.0 {
        let we = (r * r - 1.0).sqrt();
        let lp = |w: Real| line((w * w + 1.0).sqrt(), r);
        num += integrate(&|w| w * lp(w), 1.0, we, TOL);
        den += integrate(&lp, 1.0, we, TOL);
    }
    num / den
}

/// Triangular kernel of Eq. 2.1.
fn tri(d: Real, r: Real) -> Real {
    (1.0 - d / r).max(0.0)
}

/// `∫_ℝ K(√(x² + q²)) dx` for the triangular kernel of radius `r`: with `X = √(r² − q²)`,
/// `2∫₀^X (1 − √(x² + q²)/r) dx = X − (q²/r)·asinh(X/q)`, zero for `q ≥ r`.
fn line(q: Real, r: Real) -> Real {
    if q >= r {
        return 0.0;
    }
    let x = (r * r - q * q).sqrt();
    if q <= 0.0 {
        return x;
    }
    (x - q * q / r * (x / q).asinh()).max(0.0)
}

/// Adaptive Gauss–Kronrod (G7/K15) quadrature of `f` on `[a, b]`: an interval is accepted
/// when its Kronrod and Gauss estimates differ by at most its share of `tol`, else it is
/// halved (at most 60 levels).
pub(crate) fn integrate(f: &dyn Fn(Real) -> Real, a: Real, b: Real, tol: Real) -> Real {
    if b <= a {
        return 0.0;
    }
    gk_adaptive(f, a, b, tol, 60)
}

fn gk_adaptive(f: &dyn Fn(Real) -> Real, a: Real, b: Real, tol: Real, depth: u32) -> Real {
    let (k, g) = gk15(f, a, b);
    if (k - g).abs() <= tol || depth == 0 {
        return k;
    }
    let m = 0.5 * (a + b);
    gk_adaptive(f, a, m, 0.5 * tol, depth - 1) + gk_adaptive(f, m, b, 0.5 * tol, depth - 1)
}

/// Kronrod 15-point nodes on [0, 1] (symmetric), QUADPACK's `qk15`.
const XGK: [Real; 8] = [
    0.991_455_371_120_812_6,
    0.949_107_912_342_758_5,
    0.864_864_423_359_769_1,
    0.741_531_185_599_394_4,
    0.586_087_235_467_691_1,
    0.405_845_151_377_397_2,
    0.207_784_955_007_898_5,
    0.0,
];
/// Kronrod weights for [`XGK`].
const WGK: [Real; 8] = [
    0.022_935_322_010_529_22,
    0.063_092_092_629_978_55,
    0.104_790_010_322_250_2,
    0.140_653_259_715_525_9,
    0.169_004_726_639_267_9,
    0.190_350_578_064_785_4,
    0.204_432_940_075_298_9,
    0.209_482_141_084_727_8,
];
/// Gauss 7-point weights for the odd-indexed nodes of [`XGK`] (1, 3, 5, 7).
const WG: [Real; 4] = [
    0.129_484_966_168_869_7,
    0.279_705_391_489_276_7,
    0.381_830_050_505_118_9,
    0.417_959_183_673_469_4,
];

/// Kronrod and Gauss estimates of `∫_a^b f`.
fn gk15(f: &dyn Fn(Real) -> Real, a: Real, b: Real) -> (Real, Real) {
    let c = 0.5 * (a + b);
    let h = 0.5 * (b - a);
    let fc = f(c);
    let mut k = WGK[7] * fc;
    let mut g = WG[3] * fc;
    for i in 0..7 {
        let s = f(c - h * XGK[i]) + f(c + h * XGK[i]);
        k += WGK[i] * s;
        if i % 2 == 1 {
            g += WG[i / 2] * s;
        }
    }
    (k * h, g * h)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spatial::Grid;
    use crate::upres::kernel::surface_weights;
    use crate::upres::testpts::{fibonacci_sphere, hex_patch, thin_sheet};

    #[test]
    fn kronrod_rule_is_exact_for_polynomials_and_adapts_to_singularities() {
        // K15 integrates degree 22 exactly, G7 degree 13.
        let (k, g) = gk15(&|x| x.powi(13), 0.0, 1.0);
        assert!((k - 1.0 / 14.0).abs() < 1e-15 && (g - 1.0 / 14.0).abs() < 1e-15);
        let (k, _) = gk15(&|x| x.powi(22), -1.0, 1.0);
        assert!((k - 2.0 / 23.0).abs() < 1e-15);
        // sqrt endpoint singularity, like the kernel's edge.
        let v = integrate(&|x: Real| x.sqrt(), 0.0, 1.0, 1e-14);
        assert!((v - 2.0 / 3.0).abs() < 1e-12, "{v}");
    }

    #[test]
    fn closed_form_line_integral_matches_quadrature() {
        for (q, r) in [(0.0, 1.0), (0.3, 1.0), (0.99, 1.0), (1.2, 2.5)] {
            let x = (r * r - q * q as Real).sqrt();
            let num = integrate(&|t| 2.0 * tri((t * t + q * q).sqrt(), r), 0.0, x, 1e-14);
            assert!((line(q, r) - num).abs() < 1e-12, "q {q} r {r}");
        }
    }

    #[test]
    fn appendix_thresholds_at_radius_lambda_c() {
        let (cmin, cmax) = thresholds(1.0);
        assert!((cmax - 0.15).abs() < 1e-12, "{cmax}");
        // The printed digits of Appendix 2.7.
        assert!((cmin - 0.0771413).abs() < 5e-8, "{cmin:.10}");
    }

    #[test]
    fn drop_threshold_follows_closed_form_and_sheet_reaches_planes() {
        for r in [0.5, 0.75, 1.3, 1.9] {
            let (_, cmax) = thresholds(r);
            assert!((cmax - 0.15 * r * r).abs() < 1e-12, "r {r}: {cmax}");
        }
        // Below √2 only the cylinder is reached; the planes then add the steeper part.
        let (s1, d1) = thresholds(1.4);
        let (s2, d2) = thresholds(1.6);
        assert!(s1 < d1 && s2 < d2);
        let (s3, d3) = thresholds(3.7);
        let (s4, d4) = thresholds(3.8);
        assert!(
            s3 < d3 && s4 > d4,
            "the sheet and drop values cross near ρ = 3.75"
        );
        assert!(thresholds(0.0).0.is_nan() && thresholds(Real::NAN).1.is_nan());
    }

    #[test]
    fn dense_sphere_gives_the_drop_threshold() {
        // Radius λc = 1, kernel radius λc, N = 4000 Fibonacci points (spacing ≈ √(4π/N) ≈
        // 0.056, ≈ 1000 neighbours per row). Rows exclude the point itself (height 0,
        // K(0) = 1), which the continuous integral counts with its share of area: the
        // discrete value is biased up by 1/n_eff, n_eff = (N/4π)·∫K dA = (N/4π)·2π/6 = N/12,
        // i.e. 3.0e-3 here (measured mean relative error 2.97e-3; it halves as N doubles:
        // 1.16e-2, 6.0e-3, 3.0e-3, 1.5e-3, 7.5e-4 for N = 1000…16000). Around that bias
        // the quadrature noise of the Lipschitz integrand is ≤ 3e-4 (measured max
        // 3.26e-3 − 2.97e-3); tolerance 6e-4 around the bias.
        let n = 4000;
        let pts = fibonacci_sphere(n, 1.0);
        let normals: Vec<V3> = pts.iter().map(|p| p.normalized()).collect();
        let nbrs = surface_weights(&Grid::build(&pts, 1.0), 1.0);
        let c = curvature(&pts, &normals, &nbrs);
        let bias = 12.0 / n as Real;
        for (i, &c) in c.iter().enumerate() {
            let e = c / 0.15 - 1.0;
            assert!(
                (e - bias).abs() < 6e-4,
                "point {i}: relative error {e}, bias {bias}"
            );
        }
    }

    #[test]
    fn dense_thin_sheet_gives_the_sheet_threshold() {
        // Spacing h = 0.04λc (area density 1/h²), jitter 0.2h, kernel radius λc; evaluated on
        // the ridge away from the sheet ends. As for the sphere, excluding the point itself
        // biases the value up by 1/n_eff with n_eff = ∫K dS / h² ≈ 650 (1.5e-3); the jitter
        // adds noise of a few 1e-4 (measured worst total 2.25e-3). Tolerance 1.2e-3 around
        // the bias.
        let h = 0.04;
        let (pts, normals) = thin_sheet(1.0, 2.5, 1.2, h, 0.2, 5);
        let nbrs = surface_weights(&Grid::build(&pts, 1.0), 1.0);
        let c = curvature(&pts, &normals, &nbrs);
        let (cmin, _) = thresholds(1.0);
        let area = integrate(&|t| 2.0 * line(2.0 * (t / 2.0).sin(), 1.0), 0.0, 1.1, 1e-13);
        let bias = h * h / area;
        let mut checked = 0;
        for (i, p) in pts.iter().enumerate() {
            if p.x().abs() < 0.4 && p.y() > 0.999 {
                checked += 1;
                let e = c[i] / cmin - 1.0;
                assert!(
                    (e - bias).abs() < 1.2e-3,
                    "point {i}: relative error {e}, bias {bias}"
                );
            }
        }
        assert!(checked >= 10);
    }

    #[test]
    fn plane_has_zero_curvature_and_is_thread_count_independent() {
        let pts = hex_patch(30, 30, 0.1, 0.02, 3);
        let normals = vec![V3::new(0.0, 0.0, 1.0); pts.len()];
        let nbrs = surface_weights(&Grid::build(&pts, 0.5), 0.5);
        let c = curvature(&pts, &normals, &nbrs);
        assert!(c.iter().all(|c| c.abs() < 1e-15));
        // A curved set, for the thread-count check.
        let s = fibonacci_sphere(800, 1.0);
        let n: Vec<V3> = s.iter().map(|p| p.normalized()).collect();
        let w = surface_weights(&Grid::build(&s, 1.0), 1.0);
        let run = |t| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap()
                .install(|| curvature(&s, &n, &w))
        };
        let (a, b) = (run(1), run(4));
        assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
    }
}
