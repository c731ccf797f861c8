//! Smooth band constraint, thesis §2.3.3, Eqs. 2.5–2.9.
//!
//! The band level `φ(y) = g(f(y))` is 0 on the union of inner spheres (radius r) and 1 on
//! the union of outer spheres (radius R) around the coarse particles, nearly linear in
//! between. `f(y) = Σ_i exp(−a|y − X_i|²)/ψ_i` (Eq. 2.5) with the metaball density
//! `ψ_i = Σ_j D(|X_i − X_j|)`, `D(z) = exp(−2(z/λc)²)` (Eq. 2.6); `g(z) = (√(−ln z / a) − r)/(R − r)`
//! (Eq. 2.7), exact for a lone particle; the falloff `a` (Eq. 2.8) makes two particles
//! μ = 3/2·R apart merge their inner spheres at the midpoint. Points leaving the band are
//! moved back along the normalised gradient (Eq. 2.9).
//!
//! Without ψ (the reference implementation's simpler form, [`BandParams::psi`] false)
//! ψ_i = 1 and Eq. 2.8 is re-derived for that `f`: the midpoint condition
//! `2·exp(−aμ²/4) = exp(−a r²)` gives `a = ln 2 / (μ²/4 − r²)`.
//!
//! Sums are truncated at `radius` (default 2R): the paper notes the truncation error is
//! negligible there (`exp(−a(2R)²) ≈ 1.6·10⁻⁴` at the default a).

use crate::geom::V3;
use crate::math::Real;
use crate::spatial::{Grid, Lazy};

/// Geometry of the band.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BandParams {
    /// Coarse length λc (input length units).
    pub lambda_c: Real,
    /// Outer radius R.
    pub outer: Real,
    /// Inner radius r < R.
    pub inner: Real,
    /// Merge distance μ of Eq. 2.8 (paper: 3/2·R).
    pub mu: Real,
    /// Truncation radius of the sums in Eqs. 2.5–2.6 (paper: 2R).
    pub radius: Real,
    /// Use the metaball density ψ_i of Eq. 2.6 (paper); false gives ψ_i = 1.
    pub psi: bool,
}

impl BandParams {
    /// The paper's band for coarse length `lambda_c`: R = λc, r = R/2, μ = 3/2·R, sums to 2R, ψ on.
    pub fn paper(lambda_c: Real) -> Self {
        BandParams {
            lambda_c,
            outer: lambda_c,
            inner: 0.5 * lambda_c,
            mu: 1.5 * lambda_c,
            radius: 2.0 * lambda_c,
            psi: true,
        }
    }

    /// `D(z)` of Eq. 2.6.
    pub fn d_kernel(&self, z: Real) -> Real {
        (-2.0 * (z / self.lambda_c).powi(2)).exp()
    }

    /// The falloff `a` of Eq. 2.8 (or its ψ-free counterpart).
    pub fn falloff(&self) -> Real {
        let denom = (0.5 * self.mu).powi(2) - self.inner * self.inner;
        let num = if self.psi {
            (2.0 / (1.0 + self.d_kernel(self.mu))).ln()
        } else {
            std::f64::consts::LN_2
        };
        num / denom
    }
}

/// The coarse particles within the band radius plus a margin of one anchor position: lets
/// the repeated band evaluations of a frame's maintenance iterations at a slowly moving
/// point skip the grid walk (points move well under a margin per iteration). Only valid
/// for the band it was filled on.
#[derive(Clone, Debug, Default)]
pub struct Near {
    anchor: V3,
    filled: bool,
    /// Grid-internal positions ([`Grid::sorted_within`]).
    list: Vec<u32>,
}

impl Near {
    /// Whether the list holds every particle within the band radius of `y` (filled within
    /// 0.9·margin of it).
    fn covers(&self, y: V3, margin: Real) -> bool {
        let slack = 0.9 * margin;
        self.filled && (y - self.anchor).norm2() <= slack * slack
    }
}

/// The band of one coarse frame: coarse positions, their ψ and a grid over them.
#[derive(Clone, Debug)]
pub struct Band {
    p: BandParams,
    a: Real,
    grid: Grid,
    /// 1/ψ_i, computed on first use (only particles near the surface are ever asked for).
    inv_psi: Lazy,
    /// Distinct per constructed band (clones share it): lets callers cache evaluations.
    id: u64,
}

impl Band {
    /// Builds the band of the coarse particles `coarse`. Requires `inner < mu/2` (else Eq. 2.8
    /// has no positive solution); callers validate parameters first.
    pub fn new(coarse: &[V3], p: BandParams) -> Self {
        // Cells of half the radius: a query visits 5³ small cells (125·(R/2)³ of volume)
        // instead of 3³ large ones (27·R³), 1.7× fewer distance tests.
        let grid = Grid::build(coarse, 0.5 * p.radius);
        let inv_psi = Lazy::new(coarse.len());
        static NEXT_ID: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        Band {
            p,
            a: p.falloff(),
            grid,
            inv_psi,
            id: NEXT_ID.fetch_add(1, std::sync::atomic::Ordering::Relaxed),
        }
    }

    /// An identifier distinct for every band built by [`Band::new`] (shared by clones).
    pub fn id(&self) -> u64 {
        self.id
    }

    /// Parameters of this band.
    pub fn params(&self) -> &BandParams {
        &self.p
    }

    /// The grid over the coarse particles (cell = band radius).
    pub fn grid(&self) -> &Grid {
        &self.grid
    }

    /// 1/ψ_j of Eq. 2.6 (1 without ψ), computed once per particle on first use.
    fn inv_psi(&self, j: usize) -> Real {
        if !self.p.psi {
            return 1.0;
        }
        self.inv_psi.get(j, || {
            let x = self.grid.points()[j];
            let mut s = 0.0;
            self.grid
                .for_each_within(x, self.p.radius, |_, d2| s += self.p.d_kernel(d2.sqrt()));
            1.0 / s
        })
    }

    /// `f(y)` of Eq. 2.5 and its gradient.
    pub fn metaball(&self, y: V3) -> (Real, V3) {
        let mut f = 0.0;
        let mut grad = V3::ZERO;
        let pts = self.grid.points();
        self.grid.for_each_within(y, self.p.radius, |j, d2| {
            let fi = (-self.a * d2).exp() * self.inv_psi(j);
            f += fi;
            grad += (y - pts[j]) * (-2.0 * self.a * fi);
        });
        (f, grad)
    }

    /// [`Band::metaball`] through a per-point candidate cache (see [`Near`]): the same
    /// sums, term for term in the same order, while `y` stays within `margin` of where the
    /// cache was filled.
    pub fn metaball_near(&self, y: V3, near: &mut Near, margin: Real) -> (Real, V3) {
        if !near.covers(y, margin) {
            near.list.clear();
            self.grid
                .sorted_within(y, self.p.radius + margin, &mut near.list);
            near.anchor = y;
            near.filled = true;
        }
        self.metaball_listed(y, &near.list)
    }

    /// Eq. 2.5 and its gradient over the listed candidates (grid-internal positions).
    fn metaball_listed(&self, y: V3, list: &[u32]) -> (Real, V3) {
        let mut f = 0.0;
        let mut grad = V3::ZERO;
        let pts = self.grid.points();
        self.grid.for_each_listed(y, self.p.radius, list, |j, d2| {
            let fi = (-self.a * d2).exp() * self.inv_psi(j);
            f += fi;
            grad += (y - pts[j]) * (-2.0 * self.a * fi);
        });
        (f, grad)
    }

    /// [`Band::level_and_direction`] through another point's candidate cache, left as it is:
    /// the cached list where it covers `y`, a grid query where it does not (bit-identical
    /// results either way).
    pub fn level_and_direction_seen(&self, y: V3, near: &Near, margin: Real) -> (Real, V3) {
        if !near.covers(y, margin) {
            return self.level_and_direction(y);
        }
        let (f, grad) = self.metaball_listed(y, &near.list);
        (self.rescale(f), (-grad).normalized())
    }

    /// [`Band::level_and_direction`] through a candidate cache (bit-identical results).
    pub fn level_and_direction_near(&self, y: V3, near: &mut Near, margin: Real) -> (Real, V3) {
        let (f, grad) = self.metaball_near(y, near, margin);
        (self.rescale(f), (-grad).normalized())
    }

    /// `g(z)` of Eq. 2.7. Above f = 1 (deep inside) the root is clamped at 0, giving the
    /// level −r/(R − r); at f = 0 (no particle in range) the level is +∞.
    pub fn rescale(&self, f: Real) -> Real {
        let (r, big_r) = (self.p.inner, self.p.outer);
        if f <= 0.0 {
            return Real::INFINITY;
        }
        ((-f.ln() / self.a).max(0.0).sqrt() - r) / (big_r - r)
    }

    /// Band level φ(y) (Eqs. 2.5–2.7).
    pub fn level(&self, y: V3) -> Real {
        self.rescale(self.metaball(y).0)
    }

    /// Band level and the outward unit gradient direction `g` (−∇f/|∇f|; zero where f is flat).
    pub fn level_and_direction(&self, y: V3) -> (Real, V3) {
        let (f, grad) = self.metaball(y);
        (self.rescale(f), (-grad).normalized())
    }

    /// Eq. 2.9: moves `y` back toward the band along `g` when its level is outside [0, 1].
    /// Points with no particle in range are returned unchanged (maintenance deletes them).
    pub fn project(&self, y: V3) -> V3 {
        let (phi, g) = self.level_and_direction(y);
        let w = self.p.outer - self.p.inner;
        if !phi.is_finite() {
            y
        } else if phi < 0.0 {
            y - g * (w * phi)
        } else if phi > 1.0 {
            y - g * (w * (phi - 1.0))
        } else {
            y
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lone_particle_level_is_zero_on_inner_and_one_on_outer_sphere() {
        let lc = 0.03125;
        let band = Band::new(&[V3::new(0.3, 0.4, 0.5)], BandParams::paper(lc));
        for dir in [
            V3::new(1.0, 0.0, 0.0),
            V3::new(0.6, -0.8, 0.0),
            V3::new(0.0, 0.0, -1.0),
        ] {
            let c = V3::new(0.3, 0.4, 0.5);
            assert!(band.level(c + dir * (0.5 * lc)).abs() < 1e-12);
            assert!((band.level(c + dir * lc) - 1.0).abs() < 1e-12);
            // linear in the distance (g is exact for one particle).
            assert!((band.level(c + dir * (0.75 * lc)) - 0.5).abs() < 1e-12);
            let (_, g) = band.level_and_direction(c + dir * (0.9 * lc));
            assert!((g - dir).norm() < 1e-12);
        }
    }

    #[test]
    fn two_particles_mu_apart_merge_their_inner_spheres_at_the_midpoint() {
        // Eq. 2.8: with centres μ = 3/2·R apart, the midpoint sits exactly on level 0.
        for psi in [true, false] {
            let lc = 1.0;
            let p = BandParams {
                psi,
                ..BandParams::paper(lc)
            };
            let a = V3::new(0.0, 0.0, 0.0);
            let b = V3::new(p.mu, 0.0, 0.0);
            let band = Band::new(&[a, b], p);
            let mid = (a + b) * 0.5;
            assert!(
                band.level(mid).abs() < 1e-12,
                "psi {psi}: {}",
                band.level(mid)
            );
            // Slightly farther apart, the midpoint leaves the inner union (level > 0).
            let band2 = Band::new(&[a, b * 1.05], p);
            assert!(band2.level((a + b * 1.05) * 0.5) > 0.0);
        }
        // The paper's value: a ≈ 2.18/λc² at R = λc, r = R/2, μ = 1.5R.
        let a = BandParams::paper(1.0).falloff();
        let want = (2.0 / (1.0 + (-4.5f64).exp())).ln() / 0.3125;
        assert!((a - want).abs() < 1e-15 && (a - 2.1824).abs() < 1e-3);
    }

    #[test]
    fn cached_evaluation_is_bit_identical() {
        let lc = 0.1;
        let pts: Vec<V3> = (0..400)
            .map(|i| {
                let t = i as Real;
                V3::new((t * 0.37).sin(), (t * 0.73).cos(), (t * 0.11).sin()) * 0.3
            })
            .collect();
        let band = Band::new(&pts, BandParams::paper(lc));
        let mut near = Near::default();
        for k in 0..300 {
            let y = V3::new(
                0.1 + 0.001 * k as Real,
                -0.05,
                0.02 * (k as Real * 0.1).sin(),
            );
            let a = band.level_and_direction(y);
            let b = band.level_and_direction_near(y, &mut near, 0.25 * lc);
            assert_eq!(a.0.to_bits(), b.0.to_bits());
            assert_eq!(a.1, b.1);
        }
    }

    #[test]
    fn projection_brings_points_back_into_the_band() {
        let lc = 0.1;
        let pts = [V3::ZERO, V3::new(0.08, 0.0, 0.0), V3::new(0.0, 0.09, 0.02)];
        let band = Band::new(&pts, BandParams::paper(lc));
        let mut worst: Real = 0.0;
        for k in 0..200 {
            let t = k as Real * 0.7;
            let dir = V3::new(
                t.cos() * (0.3 * t).sin(),
                t.sin() * (0.3 * t).sin(),
                (0.3 * t).cos(),
            );
            for s in [0.3, 0.45, 1.15, 1.3] {
                let y = dir * (s * lc) + V3::new(0.03, 0.03, 0.0);
                let out = |l: Real| (-l).max(l - 1.0).max(0.0);
                let before = out(band.level(y));
                let once = band.project(y);
                let after = out(band.level(once));
                assert!(after <= 0.5 * before + 1e-12, "{before} -> {after}");
                let thrice = band.project(band.project(once));
                worst = worst.max(out(band.level(thrice)));
            }
        }
        // Eq. 2.9 is a first-order step (the level is only nearly linear where spheres
        // overlap): each step at least halves the violation, and repeated steps converge.
        assert!(worst < 0.01, "worst residual after 3 steps {worst}");
    }
}
