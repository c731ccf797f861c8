//! Discrete Laplacians of a wave field on a point surface, thesis §2.4.3 (Eq. 2.15) and
//! Appendix 2.8 (Eqs. 2.24–2.26).
//!
//! Every operator works in the tangent plane of point `i`: neighbours `j` (the `W^{2λf}`
//! rows of [`super::kernel`], self excluded) are projected on the frame `(t1, t2)` of
//! `normals[i].tangent_frame()`, giving coordinates `(u_j, v_j)`.
//!
//! * [`LaplacianKind::Affine`] (Eq. 2.15, the default): a weighted least-squares affine fit
//!   `P(u, v) = p0 + p1·u + p2·v` of the neighbours' values, then
//!   `Δh_i = Σ_j W_ij · 4((h_j − P(x_j)) − (h_i − P(x_i))) / |x_i − x_j|²`, the weighted
//!   sum of directional second differences (the 4 makes it exact for quadratics on a
//!   symmetric, uniform distribution, Appendix 2.8.1). Only the fit's gradient enters.
//! * [`LaplacianKind::Quadratic`]: the usual point-cloud Laplacian (§2.4.3, Liang et al.),
//!   a weighted least-squares fit of the full quadric
//!   `h00 + h10·u + h01·v + h20·u² + h11·uv + h02·v²` and `Δh = 2h20 + 2h02`. Exact for
//!   quadratics on any distribution, but the fit sees only the neighbours, not `h_i`, so a
//!   mode at the Nyquist limit (a checkerboard) is read as a smooth bowl of the opposite
//!   curvature: its eigenvalue is positive and the waves blow up (Figure 2.7).
//! * [`LaplacianKind::LaplaceBeltrami`]: Eq. 2.15 plus the first-order metric correction of
//!   Appendix 2.8.2. The normal offsets `f_j = n_i·(x_j − x_i)` are fitted by a quadric
//!   through the origin (`f(0) = 0`: the point lies on its own tangent plane), giving
//!   `f10, f01, f20, f11, f02`, and `h10, h01` come from the affine fit of Eq. 2.15, as the
//!   thesis prescribes. The correction is the first-order (in `f10, f01`) part of the
//!   graph-surface operator `Δ_M h = g^{ab}(∂_ab h − Γ^c_ab ∂_c h)`,
//!   `Γ^c_ab = f_c f_ab / (1 + |∇f|²)`: `Δ_M h ≈ Δh − Δf (∇f·∇h)`, i.e.
//!   `2h20 + 2h02 − 2(f20 + f02)(f10·h10 + f01·h01)`.
//!   *Erratum*: Eq. 2.26 as printed, `… + (3f01f02 + f01f20 + 2f10f11)h01 +
//!   (3f10f20 + f10f02 + 2f01f11)h10`, is not this first-order term: on the cylinder
//!   `z = a·x + b·x²` with `h = x` (exact `Δ_M h = −2ab/(1 + a²)²`) it gives `+3ab`; the
//!   tests check the form used here against that exact value.
//!
//! Degenerate neighbourhoods never give NaN: an empty row (or one whose neighbours all
//! coincide with the point) gives 0; a singular affine fit (fewer than 3 neighbours, or all
//! on a line through the point) drops the fit (`P` = constant, plain second differences);
//! a singular or under-determined quadric fit (fewer than 6, resp. 5, neighbours) falls back
//! to Eq. 2.15 without the quadratic, resp. metric, term. Neighbours closer than 1e-6 of the
//! row's radius to the point are skipped (Eq. 2.15 divides by the squared distance).
//!
//! Rows are independent and each is summed in neighbour order, so results are identical
//! for any thread count; the per-point work uses fixed-size stack arrays only.

use rayon::prelude::*;

use crate::geom::V3;
use crate::math::Real;
use crate::spatial::Neighbours;

/// Which discrete Laplacian the wave equation (Eq. 2.14) uses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LaplacianKind {
    /// Affine tangent-plane fit and weighted second differences, Eq. 2.15 (the paper's
    /// operator; stable up to the Nyquist limit).
    #[default]
    Affine,
    /// Quadratic least-squares fit, `Δ = 2h20 + 2h02` (§2.4.3; more accurate on smooth
    /// fields, unstable near the Nyquist limit, Figure 2.7).
    Quadratic,
    /// Eq. 2.15 plus the first-order Laplace–Beltrami correction of Appendix 2.8.2.
    LaplaceBeltrami,
}

/// Relative pivot below which the affine normal matrix counts as singular (only truly
/// collinear neighbourhoods: three nearly aligned neighbours at a patch corner give
/// pivots ≈ 1e-8 and still fit exactly).
const PIVOT_AFFINE: Real = 1e-12;

/// Relative pivot below which a quadric normal matrix counts as singular: these fits feed
/// second derivatives (and the Laplace–Beltrami slopes), so near-degenerate ones are
/// dropped earlier.
const PIVOT_QUADRIC: Real = 1e-9;

/// Squared distance (relative to the row's largest) below which a neighbour is skipped.
const COINCIDENT: Real = 1e-12;

/// The Laplacian of `h` at the first `out.len() == nbrs.len()` points. `pos`, `normals` and
/// `h` may be longer: points past `nbrs.len()` are ghosts (§2.3.5) that only appear as
/// neighbours. `nbrs` holds the `W^{2λf}` rows (self excluded); `normals` are unit.
pub fn laplacian(
    kind: LaplacianKind,
    pos: &[V3],
    normals: &[V3],
    h: &[Real],
    nbrs: &Neighbours,
    out: &mut [Real],
) {
    assert_eq!(out.len(), nbrs.len(), "one output per row");
    assert!(pos.len() >= nbrs.len() && normals.len() >= nbrs.len());
    assert_eq!(h.len(), pos.len(), "one value per point");
    let f = match kind {
        LaplacianKind::Affine => at::<false, false>,
        LaplacianKind::Quadratic => at::<true, false>,
        LaplacianKind::LaplaceBeltrami => at::<false, true>,
    };
    out.par_iter_mut()
        .enumerate()
        .for_each(|(i, o)| *o = f(i, pos, normals, h, nbrs));
}

/// One row. `QUAD`: quadric fit of `h`; `LB`: quadric fit of the normal offsets.
fn at<const QUAD: bool, const LB: bool>(
    i: usize,
    pos: &[V3],
    normals: &[V3],
    h: &[Real],
    nbrs: &Neighbours,
) -> Real {
    let r = nbrs.start[i]..nbrs.start[i + 1];
    let (idx, wts) = (&nbrs.index[r.clone()], &nbrs.weight[r]);
    let xi = pos[i];
    let n = normals[i];
    let hi = h[i];

    // Work in coordinates scaled by the row's radius so the normal matrices are O(1).
    let mut s2: Real = 0.0;
    for &j in idx {
        s2 = s2.max((pos[j as usize] - xi).norm2());
    }
    if !(s2 > 0.0 && s2.is_finite()) {
        return 0.0;
    }
    let inv = 1.0 / s2.sqrt();
    let (t1, t2) = n.tangent_frame();
    let (t1, t2, n) = (t1 * inv, t2 * inv, n * inv);
    let skip = COINCIDENT * s2;

    let mut a3 = [[0.0; 3]; 3];
    let mut b3 = [0.0; 3];
    let mut a6 = [[0.0; 6]; 6];
    let mut b6 = [0.0; 6];
    let mut a5 = [[0.0; 5]; 5];
    let mut b5 = [0.0; 5];
    let mut used = 0usize;
    for (&j, &w) in idx.iter().zip(wts) {
        let d = pos[j as usize] - xi;
        if d.norm2() <= skip {
            continue;
        }
        used += 1;
        let (u, v) = (d.dot(t1), d.dot(t2));
        let dh = h[j as usize] - hi;
        accumulate(&mut a3, &mut b3, &[1.0, u, v], w, dh);
        if QUAD {
            accumulate(&mut a6, &mut b6, &[1.0, u, v, u * u, u * v, v * v], w, dh);
        }
        if LB {
            accumulate(&mut a5, &mut b5, &[u, v, u * u, u * v, v * v], w, d.dot(n));
        }
    }
    if used == 0 {
        return 0.0;
    }

    // Gradient of the affine fit, in scaled coordinates (zero if the fit is singular).
    let (gu, gv) = if used >= 3 && solve(&mut a3, &mut b3, PIVOT_AFFINE) {
        (b3[1], b3[2])
    } else {
        (0.0, 0.0)
    };

    if QUAD && used >= 6 && solve(&mut a6, &mut b6, PIVOT_QUADRIC) {
        return 2.0 * (b6[3] + b6[5]) * inv * inv;
    }

    // Eq. 2.15 in scaled units: the squared distance is |d|²/s².
    let mut sum = 0.0;
    for (&j, &w) in idx.iter().zip(wts) {
        let d = pos[j as usize] - xi;
        let r2 = d.norm2();
        if r2 <= skip {
            continue;
        }
        let res = (h[j as usize] - hi) - (gu * d.dot(t1) + gv * d.dot(t2));
        sum += w * 4.0 * res / (r2 * inv * inv);
    }

    if LB && used >= 5 && solve(&mut a5, &mut b5, PIVOT_QUADRIC) {
        // Scaled fit F(u', v') = f/s: f10 = c0, f01 = c1, f20 = c2/s, f11 = c3/s, f02 = c4/s;
        // h10 = gu/s, h01 = gv/s. Correction −2(f20 + f02)(f10·h10 + f01·h01).
        sum -= 2.0 * (b5[2] + b5[4]) * (b5[0] * gu + b5[1] * gv);
    }
    sum * inv * inv
}

/// Adds `w·p·pᵀ` (lower triangle) to `a` and `w·y·p` to `b`.
#[inline]
fn accumulate<const N: usize>(
    a: &mut [[Real; N]; N],
    b: &mut [Real; N],
    p: &[Real; N],
    w: Real,
    y: Real,
) {
    for r in 0..N {
        let wp = w * p[r];
        b[r] += wp * y;
        for c in 0..=r {
            a[r][c] += wp * p[c];
        }
    }
}

/// Solves `a·x = b` in place (`b ← x`) for a symmetric positive semi-definite `a` given by
/// its lower triangle, by Cholesky; `false` when a pivot falls below `rel` times the
/// largest diagonal entry (the fit is singular or nearly so). Hand-written on purpose: this
/// runs per point per wave substep, and nalgebra's `Cholesky` on `SMatrix` costs 1.7–2.6× as
/// much per call for N = 6…3 (`examples/small_solvers.rs`).
pub fn solve<const N: usize>(a: &mut [[Real; N]; N], b: &mut [Real; N], rel: Real) -> bool {
    let dmax = (0..N).fold(0.0, |m: Real, k| m.max(a[k][k]));
    if !(dmax > 0.0 && dmax.is_finite()) {
        return false;
    }
    let tol = rel * dmax;
    for k in 0..N {
        let mut d = a[k][k];
        for m in 0..k {
            d -= a[k][m] * a[k][m];
        }
        if d.is_nan() || d <= tol {
            return false;
        }
        let l = d.sqrt();
        a[k][k] = l;
        for r in k + 1..N {
            let mut x = a[r][k];
            for m in 0..k {
                x -= a[r][m] * a[k][m];
            }
            a[r][k] = x / l;
        }
    }
    for k in 0..N {
        let mut x = b[k];
        for m in 0..k {
            x -= a[k][m] * b[m];
        }
        b[k] = x / a[k][k];
    }
    for k in (0..N).rev() {
        let mut x = b[k];
        for m in k + 1..N {
            x -= a[m][k] * b[m];
        }
        b[k] = x / a[k][k];
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::SplitMix64;
    use crate::spatial::Grid;
    use crate::upres::kernel::surface_weights;
    use crate::upres::testpts::{fibonacci_sphere, hex_patch, Jitter};

    const KINDS: [LaplacianKind; 3] = [
        LaplacianKind::Affine,
        LaplacianKind::Quadratic,
        LaplacianKind::LaplaceBeltrami,
    ];

    fn flat(n: usize) -> Vec<V3> {
        vec![V3::new(0.0, 0.0, 1.0); n]
    }

    fn apply(
        kind: LaplacianKind,
        pos: &[V3],
        nrm: &[V3],
        h: &[Real],
        nb: &Neighbours,
    ) -> Vec<Real> {
        let mut out = vec![0.0; nb.len()];
        laplacian(kind, pos, nrm, h, nb, &mut out);
        out
    }

    /// Indices of patch points at least `margin` inside the patch's bounding box.
    fn interior(pts: &[V3], margin: Real) -> Vec<usize> {
        let (lo, hi) = pts.iter().fold(
            (V3::new(1e300, 1e300, 0.0), V3::new(-1e300, -1e300, 0.0)),
            |(lo, hi), &p| (lo.min(p), hi.max(p)),
        );
        (0..pts.len())
            .filter(|&i| {
                let p = pts[i];
                p.x() > lo.x() + margin
                    && p.x() < hi.x() - margin
                    && p.y() > lo.y() + margin
                    && p.y() < hi.y() - margin
            })
            .collect()
    }

    #[test]
    fn symmetric_solver_solves_and_flags_singular_systems() {
        let mut a = [[4.0, 0.0, 0.0], [1.0, 3.0, 0.0], [0.5, 0.2, 2.0]];
        let full = [[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]];
        let x = [1.0, -2.0, 0.5];
        let mut b = [0.0; 3];
        for r in 0..3 {
            b[r] = (0..3).map(|c| full[r][c] * x[c]).sum();
        }
        assert!(solve(&mut a, &mut b, 1e-12));
        assert!((0..3).all(|k| (b[k] - x[k]).abs() < 1e-14));
        let mut s = [[1.0, 0.0], [2.0, 4.0]];
        assert!(!solve(&mut s, &mut [1.0, 2.0], 1e-12));
    }

    #[test]
    fn paraboloid_on_a_jittered_patch_gives_four() {
        // h = x² + y² (Δ = 4) on a hex patch of spacing λf = 1, uniform jitter ±0.1λf per
        // coordinate, radius 2λf, interior rows. The quadric fit reproduces a quadratic
        // exactly (error ≈ 1e-12). Eq. 2.15 is exact on a symmetric neighbourhood; with
        // jitter its affine gradient picks up the quadratic part of the asymmetric
        // neighbourhood (δg = O(jitter)), multiplied by the first-moment asymmetry
        // Σ W d/|d|² = O(jitter/λf²): an O(jitter²) error that does not shrink with λf.
        // Measured RMS / max: 0.0045 / 0.016 (jitter 0.05), 0.0165 / 0.068 (0.1),
        // 0.067 / 0.33 (0.2) — quadratic in the jitter as predicted. (An anisotropic
        // quadratic, h = 2x², also sees the second-moment anisotropy of the neighbourhood,
        // which is first order: 0.063, 0.13, 0.29 RMS.) Tolerances: twice the measured
        // values at jitter 0.1.
        let pts = hex_patch(30, 30, 1.0, 0.1, 11);
        let nrm = flat(pts.len());
        let h: Vec<Real> = pts.iter().map(|p| p.x() * p.x() + p.y() * p.y()).collect();
        let nb = surface_weights(&Grid::build(&pts, 2.0), 2.0);
        let inner = interior(&pts, 4.5);
        for kind in KINDS {
            let l = apply(kind, &pts, &nrm, &h, &nb);
            let e: Vec<Real> = inner.iter().map(|&i| l[i] - 4.0).collect();
            let rms = (e.iter().map(|e| e * e).sum::<Real>() / e.len() as Real).sqrt();
            let max = e.iter().fold(0.0, |m: Real, e| m.max(e.abs()));
            if kind == LaplacianKind::Quadratic {
                assert!(max < 1e-9, "{kind:?}: max {max}");
            } else {
                assert!(rms < 0.035 && max < 0.14, "{kind:?}: rms {rms} max {max}");
            }
        }
    }

    #[test]
    fn linear_functions_have_zero_laplacian() {
        let pts = hex_patch(20, 20, 1.0, 0.3, 2);
        let nrm = flat(pts.len());
        let h: Vec<Real> = pts
            .iter()
            .map(|p| 3.0 * p.x() - 2.0 * p.y() + 1.0)
            .collect();
        let nb = surface_weights(&Grid::build(&pts, 2.0), 2.0);
        let inner = interior(&pts, 2.0);
        for kind in KINDS {
            let l = apply(kind, &pts, &nrm, &h, &nb);
            // The fits are exact for linear data: round-off in the interior; at a patch
            // corner three nearly aligned neighbours (condition ≈ 1e8) amplify it to 1e-6.
            assert!(inner.iter().all(|&i| l[i].abs() < 1e-10), "{kind:?}");
            assert!(l.iter().all(|v| v.abs() < 1e-5), "{kind:?}");
        }
    }

    /// Degree-l harmonic homogeneous polynomials: on the unit sphere they are spherical
    /// harmonics, eigenfunctions of Δ_M with eigenvalue −l(l+1).
    /// A degree and a function of the point.
    type Harmonic = (u32, fn(V3) -> Real);

    fn harmonics() -> Vec<Harmonic> {
        vec![
            (1, |p| p.z()),
            (1, |p| p.x() + 0.5 * p.y()),
            (2, |p| 2.0 * p.z() * p.z() - p.x() * p.x() - p.y() * p.y()),
            (2, |p| p.x() * p.y()),
            (3, |p| {
                2.0 * p.z().powi(3) - 3.0 * p.z() * (p.x() * p.x() + p.y() * p.y())
            }),
            (3, |p| p.x().powi(3) - 3.0 * p.x() * p.y() * p.y()),
            (4, |p| {
                let (x, y, z) = (p.x(), p.y(), p.z());
                let r2 = x * x + y * y;
                8.0 * z.powi(4) - 24.0 * z * z * r2 + 3.0 * r2 * r2
            }),
            (4, |p| {
                let (x, y) = (p.x(), p.y());
                x.powi(4) - 6.0 * x * x * y * y + y.powi(4)
            }),
        ]
    }

    #[test]
    fn spherical_harmonics_are_eigenfunctions_on_a_dense_sphere() {
        // Fibonacci sphere of radius ρ = 2 with exact normals, N = 6000 points (spacing
        // λf ≈ 0.049ρ on the hex-like lattice), radius 2λf (≈ 14 neighbours). The functions
        // are evaluated in a rotated frame so they do not align with the spiral's axis.
        // Expected −l(l+1)/ρ². Errors: the Rayleigh quotient Σ h·Δh / Σ h² against the
        // eigenvalue, and the pointwise relative RMS ‖Δh + l(l+1)h/ρ²‖ / ‖l(l+1)h/ρ²‖.
        // Measured (l = 1…4, two functions each):
        //   Eq. 2.15 (and LB, identical with exact normals): Rayleigh −0.02%…−0.46%,
        //     RMS 0.07% (l = 1), 4.1–4.7% (l ≥ 2);
        //   quadric fit: Rayleigh +0.23%…−0.86%, RMS 0.23%…1.4%.
        // The Rayleigh quotient averages the lattice out and is left with the
        // discretisation error, growing like (l·λf/ρ)². The pointwise error of Eq. 2.15 for
        // l ≥ 2 is the first-order effect of the local anisotropy of the Fibonacci lattice
        // on a non-isotropic Hessian (the h = 2x² case of the flat test; for l = 1 the
        // tangent-plane Hessian is isotropic, −(a·n)/ρ·I, hence the small error); it does
        // not shrink with λf. Tolerances ≈ 1.5–2× the measured values.
        let rho = 2.0;
        let n = 6000;
        let pts = fibonacci_sphere(n, rho);
        let nrm: Vec<V3> = pts.iter().map(|p| p.normalized()).collect();
        let lf = (4.0 * std::f64::consts::PI * rho * rho / n as Real / 0.866).sqrt();
        let nb = surface_weights(&Grid::build(&pts, 2.0 * lf), 2.0 * lf);
        let rot = |p: V3| {
            let (c1, s1, c2, s2) = (0.6f64.cos(), 0.6f64.sin(), 1.1f64.cos(), 1.1f64.sin());
            let q = V3::new(c1 * p.x() - s1 * p.y(), s1 * p.x() + c1 * p.y(), p.z());
            V3::new(q.x(), c2 * q.y() - s2 * q.z(), s2 * q.y() + c2 * q.z()) / rho
        };
        let mut report = String::new();
        for kind in KINDS {
            for (l, f) in harmonics() {
                let h: Vec<Real> = pts.iter().map(|&p| f(rot(p))).collect();
                let lap = apply(kind, &pts, &nrm, &h, &nb);
                let want = -((l * (l + 1)) as Real) / (rho * rho);
                let ray = crate::math::dot(&h, &lap) / crate::math::dot(&h, &h);
                let err: Vec<Real> = (0..n).map(|i| lap[i] - want * h[i]).collect();
                let rel =
                    (crate::math::dot(&err, &err) / crate::math::dot(&h, &h)).sqrt() / want.abs();
                let ray_err = ray / want - 1.0;
                report += &format!("{kind:?} l={l}: rayleigh {ray_err:+.4} rms {rel:.4}\n");
                let (tr, tp) = match kind {
                    LaplacianKind::Quadratic => (0.015, 0.025),
                    _ => (0.008, 0.07),
                };
                assert!(ray_err.abs() < tr && rel < tp, "{report}");
            }
        }
        println!("{report}");
    }

    #[test]
    fn laplace_beltrami_term_is_exact_to_first_order_on_a_tilted_frame() {
        // Surface z = a·x + b·x², normals deliberately (0, 0, 1) so the tangent frame is
        // tilted by atan(a); h = x. In that frame h is linear, so Eq. 2.15 and the quadratic
        // fit give 0, while Δ_M h = −2ab/(1 + a²)² ≈ −2ab. The metric term must supply it
        // (first order in a: error O(a²) relative). The printed Eq. 2.26 would give +3ab.
        let (a, b) = (0.1, 0.25);
        let mut pts = hex_patch(24, 24, 0.1, 0.02, 9);
        for p in &mut pts {
            *p = V3::new(
                p.x() - 1.2,
                p.y() - 1.0,
                a * (p.x() - 1.2) + b * (p.x() - 1.2).powi(2),
            );
        }
        let nrm = flat(pts.len());
        let h: Vec<Real> = pts.iter().map(|p| p.x()).collect();
        let nb = surface_weights(&Grid::build(&pts, 0.2), 0.2);
        let flat_l = apply(LaplacianKind::Affine, &pts, &nrm, &h, &nb);
        let lb = apply(LaplacianKind::LaplaceBeltrami, &pts, &nrm, &h, &nb);
        let i0 = (0..pts.len())
            .min_by(|&i, &j| pts[i].norm2().total_cmp(&pts[j].norm2()))
            .unwrap();
        // At the point's own x0 the slope is f' = a + 2b·x0: Δ_M h = −f'·f''/(1 + f'²)².
        let fp = a + 2.0 * b * pts[i0].x();
        let exact = -fp * 2.0 * b / (1.0 + fp * fp).powi(2);
        assert!(flat_l[i0].abs() < 1e-10);
        // First order gives −2f'b; the exact value differs by the factor (1 + f'²)² ≈ 1.02.
        assert!(
            (lb[i0] - exact).abs() < 0.03 * exact.abs(),
            "lb {} exact {exact}",
            lb[i0]
        );
    }

    #[test]
    fn degenerate_rows_never_give_nan() {
        // Rows: empty; one neighbour; two; three collinear; a coincident point; and 4
        // points (below the quadric's 6 unknowns).
        let pts = vec![
            V3::ZERO,
            V3::new(0.5, 0.0, 0.0),
            V3::new(-0.5, 0.0, 0.0),
            V3::new(1.0, 0.0, 0.0),
            V3::ZERO,
            V3::new(0.0, 0.5, 0.0),
        ];
        let h: Vec<Real> = (0..pts.len()).map(|k| k as Real).collect();
        let nrm = flat(pts.len());
        let rows: Vec<Vec<(u32, Real)>> = vec![
            vec![],
            vec![(0, 1.0)],
            vec![(0, 0.5), (1, 0.5)],
            vec![(0, 0.3), (1, 0.3), (2, 0.4)],
            vec![(0, 0.5), (1, 0.5)],
            vec![(0, 0.25), (1, 0.25), (2, 0.25), (3, 0.25)],
        ];
        let nb = Neighbours::from_rows(rows);
        for kind in KINDS {
            let l = apply(kind, &pts, &nrm, &h, &nb);
            assert_eq!(l[0], 0.0);
            assert!(l.iter().all(|v| v.is_finite()), "{kind:?}: {l:?}");
        }
        // Row 4 sits on point 0: the coincident neighbour is skipped, the other one used.
        let l = apply(LaplacianKind::Affine, &pts, &nrm, &h, &nb);
        assert!((l[4] - 0.5 * 4.0 * (1.0 - 4.0) / 0.25).abs() < 1e-12);
    }

    #[test]
    fn results_do_not_depend_on_thread_count() {
        let pts = fibonacci_sphere(1500, 1.0);
        let nrm: Vec<V3> = pts.iter().map(|p| p.normalized()).collect();
        let mut rng = SplitMix64::new(4);
        let h: Vec<Real> = pts.iter().map(|_| rng.sym(1.0)).collect();
        let nb = surface_weights(&Grid::build(&pts, 0.2), 0.2);
        for kind in KINDS {
            let run = |t| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(t)
                    .build()
                    .unwrap()
                    .install(|| apply(kind, &pts, &nrm, &h, &nb))
            };
            let (a, b) = (run(1), run(4));
            assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
        }
    }
}
