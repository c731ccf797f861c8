//! Moving-obstacle coupling (thesis §3.6.2, Eq. 3.29).
//!
//! The normal flow near a moving obstacle is
//! f(x) = ((SDF^{t−1}(x) − SDF^t(x)) / Δt) ∇SDF^t(x) max(1 − |SDF^t(x)|/σ, 0)  (Eq. 3.29),
//! with ∇SDF^t the unit gradient of the current SDF (negative inside the obstacle). It is
//! non-zero only in the band |SDF^t| < σ on both sides of the surface; for a rigid
//! translation by v it is (v·n) n (1 − |SDF^t|/σ) up to O(Δt).
//!
//! The thesis projects f onto the bases within the band, including those overlapping the
//! obstacle, without deformation: [`band_samples`] gives the quadrature samples whose
//! `Model::rhs` approximates ⟨b_i, f⟩ (cell centres of a regular grid of spacing h in the
//! band, weight h^dim; in 2D the plane z = 0 only), and [`band_mask`] the bases whose
//! support meets the band {|SDF^t| < σ} — exactly the bases with a possibly non-zero
//! ⟨b_i, f⟩. Choices: the band is two-sided (the thesis uses |SDF^t|); a support "meets the
//! band" when min over the support of |SDF^t| < σ, decided by branch and bound on the
//! 1-Lipschitz SDF, with leaves at 1/32 of the support counted in when undecided
//! (conservative).

// `!(a < b)` is deliberate throughout: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use rayon::prelude::*;

use crate::geom::sdf::Sdf;
use crate::geom::shape::Aabb;
use crate::geom::vec3::V3;
use crate::math::Real;
use crate::smoke::model::ForceSample;

/// Most quadrature cells [`band_samples`] will scan.
pub const MAX_BAND_CELLS: usize = 1 << 27;

/// Subdivision depth of [`band_mask`]'s branch and bound (leaf = support / 2^depth).
pub const BAND_MASK_DEPTH: u32 = 5;

/// A failure of the coupling set-up (bad Δt, σ, h or region).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct CouplingError(pub String);

/// The normal flow of Eq. 3.29 between two obstacle SDFs.
#[derive(Clone, Copy, Debug)]
pub struct NormalFlow<'a> {
    /// SDF^{t−1}.
    pub prev: &'a dyn Sdf,
    /// SDF^t.
    pub cur: &'a dyn Sdf,
    pub dt: Real,
    pub sigma: Real,
}

impl<'a> NormalFlow<'a> {
    /// Checks Δt > 0 and σ > 0, both finite.
    pub fn new(
        prev: &'a dyn Sdf,
        cur: &'a dyn Sdf,
        dt: Real,
        sigma: Real,
    ) -> Result<NormalFlow<'a>, CouplingError> {
        if !(dt > 0.0 && dt.is_finite() && sigma > 0.0 && sigma.is_finite()) {
            return Err(CouplingError(format!(
                "obstacle coupling needs Δt > 0 and σ > 0 (got Δt = {dt}, σ = {sigma})"
            )));
        }
        Ok(NormalFlow {
            prev,
            cur,
            dt,
            sigma,
        })
    }

    /// The falloff max(1 − |SDF^t|/σ, 0) and SDF^t at `p`.
    fn falloff(&self, p: V3) -> (Real, Real) {
        let d = self.cur.distance(p);
        ((1.0 - d.abs() / self.sigma).max(0.0), d)
    }

    /// Eq. 3.29 at `p` (zero outside the band and wherever a value is not finite).
    pub fn eval(&self, p: V3) -> V3 {
        let (w, d) = self.falloff(p);
        if !(w > 0.0) {
            return V3::ZERO;
        }
        let f = self.cur.gradient(p) * ((self.prev.distance(p) - d) / self.dt * w);
        if f.is_finite() {
            f
        } else {
            V3::ZERO
        }
    }
}

/// Quadrature samples of the normal flow over the band |SDF^t| < σ inside `region`: the
/// centres of the cells of a grid of spacing `h` anchored at `region.min` (covering the
/// region, rounded up to whole cells), kept where |SDF^t| < σ, weight h^dims. With
/// `dims = 2` the grid is the plane z = 0 and the flow's z component is dropped. Passing
/// these samples to `Model::rhs` gives Σ_p h^dim b_i(x_p)·f(x_p) ≈ ⟨b_i, f⟩ (midpoint rule;
/// the band edge is resolved to O(h)). `region` is typically the obstacle's bounds grown by
/// σ, intersected with the domain.
pub fn band_samples(
    flow: &NormalFlow,
    region: Aabb,
    h: Real,
    dims: usize,
) -> Result<Vec<ForceSample>, CouplingError> {
    let dims = if dims == 2 { 2 } else { 3 };
    if !(h > 0.0 && h.is_finite()) {
        return Err(CouplingError(format!(
            "band sample spacing must be positive, got {h}"
        )));
    }
    if !region.min.is_finite() || !region.max.is_finite() {
        return Err(CouplingError("band sample region is not finite".into()));
    }
    let mut n = [1usize; 3];
    for (a, na) in n.iter_mut().enumerate().take(dims) {
        let len = region.max[a] - region.min[a];
        if !(len >= 0.0) {
            return Ok(Vec::new());
        }
        let c = (len / h).ceil().max(1.0);
        if c > MAX_BAND_CELLS as Real {
            return Err(CouplingError(format!(
                "band grid too fine ({c} cells on axis {a})"
            )));
        }
        *na = c as usize;
    }
    let total = n[0].saturating_mul(n[1]).saturating_mul(n[2]);
    if total > MAX_BAND_CELLS {
        return Err(CouplingError(format!(
            "band grid too fine: {total} cells (at most {MAX_BAND_CELLS}); increase h"
        )));
    }
    let w = h.powi(dims as i32);
    let rows = n[1] * n[2];
    let out: Vec<ForceSample> = (0..rows)
        .into_par_iter()
        .flat_map_iter(|row| {
            let (iy, iz) = (row % n[1], row / n[1]);
            let y = region.min[1] + (iy as Real + 0.5) * h;
            let z = if dims == 2 {
                0.0
            } else {
                region.min[2] + (iz as Real + 0.5) * h
            };
            (0..n[0]).filter_map(move |ix| {
                let x = V3::new(region.min[0] + (ix as Real + 0.5) * h, y, z);
                let (fall, _) = flow.falloff(x);
                if !(fall > 0.0) {
                    return None;
                }
                let mut f = flow.eval(x);
                if dims == 2 {
                    f.0[2] = 0.0;
                }
                Some(ForceSample { x, f, w })
            })
        })
        .collect();
    Ok(out)
}

/// Whether the box (centre c, half sizes h, first `dims` axes) meets {|SDF| < σ}.
fn box_meets_band(c: V3, h: V3, dims: usize, sdf: &dyn Sdf, sigma: Real, depth: u32) -> bool {
    let d = sdf.distance(c);
    if d.is_nan() {
        return false;
    }
    if d.abs() < sigma {
        return true;
    }
    let r = (0..dims).map(|a| h[a] * h[a]).sum::<Real>().sqrt();
    if d.abs() >= sigma + r {
        return false;
    }
    if depth == 0 {
        return true;
    }
    let hh = h * 0.5;
    (0..1usize << dims).any(|k| {
        let mut q = c;
        for a in 0..dims {
            q.0[a] += if (k >> a) & 1 == 1 { hh[a] } else { -hh[a] };
        }
        box_meets_band(q, hh, dims, sdf, sigma, depth - 1)
    })
}

/// The bases whose (undeformed) support meets the band |SDF| < σ of the obstacle `sdf`:
/// within σ of the boundary, on either side, so bases intersecting the obstacle are
/// included. `halves[i].z == 0` marks a 2D basis (plane z = centres[i].z). Bases without a
/// half size (`halves` shorter), or with a non-finite one, are `false`.
pub fn band_mask(centres: &[V3], halves: &[V3], sdf: &dyn Sdf, sigma: Real) -> Vec<bool> {
    centres
        .par_iter()
        .enumerate()
        .map(|(i, &c)| {
            let Some(&h) = halves.get(i) else {
                return false;
            };
            if !c.is_finite() || !h.is_finite() || !(sigma > 0.0) {
                return false;
            }
            let dims = if h[2] == 0.0 { 2 } else { 3 };
            box_meets_band(c, h.max(V3::ZERO), dims, sdf, sigma, BAND_MASK_DEPTH)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::shape::tests::RandomV3;
    use crate::geom::shape::{PlacedShape, Shape, Transform};
    use crate::math::SplitMix64;
    use crate::smoke::basis::tabulated::Template2;
    use std::f64::consts::PI;

    fn sphere_at(c: V3, r: Real) -> PlacedShape {
        PlacedShape::new(
            Shape::sphere(V3::ZERO, r).unwrap(),
            Transform::from_translation(c),
        )
    }

    #[test]
    fn eq_3_29_translating_sphere_on_boundary_is_v_dot_n_n() {
        let (c, r, v) = (V3::new(0.1, 0.2, -0.1), 0.4, V3::new(0.7, -1.2, 0.4));
        let mut rng = SplitMix64::new(21);
        let mut errs = Vec::new();
        for dt in [1e-2, 1e-3] {
            let cur = sphere_at(c, r);
            let prev = sphere_at(c - v * dt, r);
            let flow = NormalFlow::new(&prev, &cur, dt, 0.1).unwrap();
            let mut worst: Real = 0.0;
            for _ in 0..500 {
                let n = rng.v3(-1.0, 1.0).normalized();
                let p = c + n * r;
                let want = n * v.dot(n);
                worst = worst.max((flow.eval(p) - want).norm());
            }
            // |error| ≤ Δt |v|²/(2r) from the expansion of |r n + vΔt| − r.
            assert!(worst <= dt * v.norm2() / (2.0 * r) * 1.01, "{dt} {worst}");
            errs.push(worst);
        }
        // First order in Δt.
        assert!(errs[1] < errs[0] / 8.0, "{errs:?}");
    }

    #[test]
    fn eq_3_29_static_is_zero_and_falloff_is_linear() {
        let s = sphere_at(V3::ZERO, 0.5);
        let flow = NormalFlow::new(&s, &s, 0.01, 0.1).unwrap();
        let mut rng = SplitMix64::new(22);
        for _ in 0..500 {
            assert_eq!(flow.eval(rng.v3(-1.0, 1.0)), V3::ZERO);
        }
        // A large box moving along +x by v: near the middle of its +x face the SDF
        // difference is exactly v Δt, so the flow is v (1 − |d|/σ) e_x exactly.
        let (v, dt, sigma) = (0.8, 0.01, 0.1);
        let b = Shape::cuboid(V3::new(-5.0, -5.0, -5.0), V3::new(0.0, 5.0, 5.0)).unwrap();
        let cur = PlacedShape::new(b.clone(), Transform::IDENTITY);
        let prev = PlacedShape::new(b, Transform::from_translation(V3::new(-v * dt, 0.0, 0.0)));
        let flow = NormalFlow::new(&prev, &cur, dt, sigma).unwrap();
        for i in -12..=12 {
            let d = i as Real * 0.01;
            let f = flow.eval(V3::new(d, 0.3, -0.2));
            let want = v * (1.0 - d.abs() / sigma).max(0.0);
            assert!((f[0] - want).abs() < 1e-12, "{d} {f:?} {want}");
            assert_eq!((f[1], f[2]), (0.0, 0.0));
        }
        assert!(NormalFlow::new(&cur, &cur, 0.0, 0.1).is_err());
        assert!(NormalFlow::new(&cur, &cur, 0.1, -1.0).is_err());
    }

    #[test]
    fn band_samples_weight_is_band_area_and_volume() {
        let (r, sigma) = (0.3, 0.05);
        let s = sphere_at(V3::ZERO, r);
        let flow = NormalFlow::new(&s, &s, 0.01, sigma).unwrap();
        let region = s.aabb().expanded(sigma);
        // 2D: annulus π((r+σ)² − (r−σ)²) = 4πrσ.
        let h = sigma / 40.0;
        let samples = band_samples(&flow, region, h, 2).unwrap();
        assert!(samples.iter().all(|p| p.x[2] == 0.0 && p.w == h * h));
        let area: Real = samples.iter().map(|p| p.w).sum();
        let want = 4.0 * PI * r * sigma;
        assert!(((area - want) / want).abs() < 2e-3, "{area} {want}");
        // 3D: spherical shell (4/3)π((r+σ)³ − (r−σ)³).
        let h = sigma / 10.0;
        let samples = band_samples(&flow, region, h, 3).unwrap();
        let vol: Real = samples.iter().map(|p| p.w).sum();
        let want = 4.0 / 3.0 * PI * ((r + sigma).powi(3) - (r - sigma).powi(3));
        assert!(((vol - want) / want).abs() < 5e-3, "{vol} {want}");
        assert!(band_samples(&flow, region, 0.0, 2).is_err());
        assert!(band_samples(&flow, region, 1e-9, 3).is_err());
    }

    #[test]
    fn band_samples_integrate_the_flow_and_a_basis_projection() {
        // 2D circle translating by v: ∫ f ≈ v · ½ · ∫(1 − |d|/σ) dA = v π r σ (to O(Δt)).
        let (r, sigma, dt) = (0.3, 0.06, 1e-4);
        let v = V3::new(0.5, -0.25, 0.0);
        let cur = sphere_at(V3::ZERO, r);
        let prev = sphere_at(-v * dt, r);
        let flow = NormalFlow::new(&prev, &cur, dt, sigma).unwrap();
        let region = cur.aabb().expanded(sigma);
        let samples = band_samples(&flow, region, sigma / 40.0, 2).unwrap();
        let total = samples.iter().fold(V3::ZERO, |a, p| a + p.f * p.w);
        let want = v * (PI * r * sigma);
        assert!(
            (total - want).norm() < 3e-3 * want.norm(),
            "{total:?} {want:?}"
        );
        // ⟨b, f⟩ for a k = 1 basis straddling the boundary: the midpoint sums converge.
        let t = Template2::derive([1, 1], 32).unwrap();
        let centre = V3::new(0.25, 0.2, 0.0);
        let proj = |h: Real| -> Real {
            band_samples(&flow, region, h, 2)
                .unwrap()
                .iter()
                .map(|p| {
                    let b = t.velocity([p.x[0] - centre[0], p.x[1] - centre[1]]);
                    p.w * (b[0] * p.f[0] + b[1] * p.f[1])
                })
                .sum()
        };
        let (coarse, fine) = (proj(sigma / 10.0), proj(sigma / 40.0));
        assert!(fine.abs() > 1e-3, "{fine}");
        assert!((coarse - fine).abs() < 0.01 * fine.abs(), "{coarse} {fine}");
    }

    #[test]
    fn band_mask_matches_exact_sphere_oracle() {
        let (c, r, sigma) = (V3::new(0.5, 0.5, 0.5), 0.2, 0.05);
        let s = sphere_at(c, r);
        let mut rng = SplitMix64::new(23);
        for dims in [2usize, 3] {
            let mut centres = Vec::new();
            let mut halves = Vec::new();
            for _ in 0..400 {
                let mut p = rng.v3(0.0, 1.0);
                let hw = rng.range(0.03, 0.15);
                let mut h = V3::new(hw, hw, hw);
                if dims == 2 {
                    p.0[2] = 0.5;
                    h.0[2] = 0.0;
                }
                centres.push(p);
                halves.push(h);
            }
            let mask = band_mask(&centres, &halves, &s, sigma);
            let (mut yes, mut no) = (0, 0);
            for i in 0..centres.len() {
                let (p, h) = (centres[i], halves[i]);
                // Exact min over the box of |‖q − c‖ − r|.
                let mut near2: Real = 0.0;
                let mut far2: Real = 0.0;
                for a in 0..dims {
                    let (lo, hi) = (p[a] - h[a], p[a] + h[a]);
                    near2 += (lo - c[a]).max(c[a] - hi).max(0.0).powi(2);
                    far2 += (c[a] - lo).abs().max((hi - c[a]).abs()).powi(2);
                }
                let (near, far) = (near2.sqrt(), far2.sqrt());
                let exact = if near > r {
                    near - r
                } else if far < r {
                    r - far
                } else {
                    0.0
                };
                let leaf = h.norm() / 32.0;
                if exact < sigma - 1e-12 {
                    assert!(mask[i], "{i} {exact}");
                    yes += 1;
                } else if exact > sigma + leaf {
                    assert!(!mask[i], "{i} {exact}");
                    no += 1;
                }
            }
            assert!(yes > 30 && no > 30, "{yes} {no}");
        }
        assert_eq!(band_mask(&[V3::ZERO], &[], &s, sigma), vec![false]);
    }
}
