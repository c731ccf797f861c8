//! Surface-point advection with the coarse particles, thesis §2.3.2, Eq. 2.4.
//!
//! `x_i ← x_i + Σ_k W_i^{2λc}(X_k^{n−1}) (X_k^n − X_k^{n−1})`, the weights of Eqs. 2.1–2.3
//! taken over the coarse particles of the previous frame (their densities among themselves).
//! Particles that have no counterpart in the new frame (deleted) contribute no
//! displacement: they are left out of the normalisation, so a surface point next to a
//! vanished particle follows the remaining ones instead of slowing down. A point with no
//! moving particle in range stays put (maintenance deletes it if it is far from the liquid).
//!
//! With `density` false the weights are the plain triangular kernel of Eq. 2.1 (ρ_k = 1),
//! which is what the reference implementation (mantaflow's plugin) does; the densities are
//! the larger part of this stage's cost (each is itself a 2λc neighbourhood sum).

use rayon::prelude::*;

use super::kernel::tri;
use crate::geom::V3;
use crate::math::Real;
use crate::spatial::{Grid, Lazy};

/// Moves `points` by the weighted coarse displacements. `coarse_prev` is a grid over the
/// previous frame's particles and `disp[k]` the displacement of its particle `k`;
/// `density` false leaves out the density division (ρ_k = 1).
pub fn advect(
    points: &mut [V3],
    coarse_prev: &Grid,
    disp: &[Option<V3>],
    radius: Real,
    density: bool,
) {
    // Densities of Eq. 2.2 among the coarse particles, only for those near the surface.
    let rho = Lazy::new(coarse_prev.points().len());
    let pts = coarse_prev.points();
    let density = |k: usize| {
        if !density {
            return 1.0;
        }
        rho.get(k, || {
            let mut s = 0.0;
            coarse_prev.for_each_within(pts[k], radius, |_, d2| s += tri(d2.sqrt(), radius));
            s
        })
    };
    points.par_iter_mut().for_each_init(Vec::new, |near, x| {
        let mut sw = 0.0;
        let mut d = V3::ZERO;
        near.clear();
        coarse_prev.collect_within(*x, radius, near);
        for &(k, d2) in near.iter() {
            let k = k as usize;
            if let Some(dk) = disp[k] {
                let w = tri(d2.sqrt(), radius) / density(k);
                sw += w;
                d += dk * w;
            }
        }
        if sw > 0.0 {
            *x += d * (1.0 / sw);
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rigid_translation_moves_every_point_by_the_same_vector() {
        let coarse: Vec<V3> = (0..50)
            .map(|i| V3::new((i % 5) as Real, ((i / 5) % 5) as Real, (i / 25) as Real) * 0.5)
            .collect();
        let g = Grid::build(&coarse, 2.0);
        let t = V3::new(0.1, -0.2, 0.05);
        let disp = vec![Some(t); coarse.len()];
        let mut pts = vec![V3::new(0.3, 0.7, 0.2), V3::new(1.9, 1.1, 0.6)];
        let orig = pts.clone();
        advect(&mut pts, &g, &disp, 1.0, true);
        for (p, o) in pts.iter().zip(&orig) {
            assert!((*p - *o - t).norm() < 1e-14);
        }
    }

    #[test]
    fn deleted_particles_do_not_slow_points_down() {
        let coarse = vec![V3::ZERO, V3::new(0.2, 0.0, 0.0)];
        let g = Grid::build(&coarse, 1.0);
        let t = V3::new(0.0, 0.1, 0.0);
        let mut pts = vec![V3::new(0.1, 0.0, 0.0), V3::new(5.0, 0.0, 0.0)];
        advect(&mut pts, &g, &[Some(t), None], 1.0, true);
        assert!((pts[0] - V3::new(0.1, 0.1, 0.0)).norm() < 1e-14);
        assert_eq!(pts[1], V3::new(5.0, 0.0, 0.0));
    }

    #[test]
    fn density_division_weighs_a_lone_particle_against_a_cluster() {
        // A lone particle at 0 and three coincident ones at 0.2 (radius 1), query at 0.1:
        // plain kernel weights are all tri(0.1) = 0.9, so d = (t1 + 3·t2)/4; with Eq. 2.2
        // densities ρ_lone = 1 + 3·0.8 = 3.4 and ρ_cluster = 3 + 0.8 = 3.8.
        let coarse = vec![
            V3::ZERO,
            V3::new(0.2, 0.0, 0.0),
            V3::new(0.2, 0.0, 0.0),
            V3::new(0.2, 0.0, 0.0),
        ];
        let g = Grid::build(&coarse, 0.5);
        let (t1, t2) = (V3::new(0.0, 1.0, 0.0), V3::new(0.0, 0.0, 1.0));
        let disp = [Some(t1), Some(t2), Some(t2), Some(t2)];
        let q = V3::new(0.1, 0.0, 0.0);
        let mut plain = vec![q];
        advect(&mut plain, &g, &disp, 1.0, false);
        assert!((plain[0] - q - (t1 + t2 * 3.0) * 0.25).norm() < 1e-14);
        let mut dens = vec![q];
        advect(&mut dens, &g, &disp, 1.0, true);
        let (a, b) = (1.0 / 3.4, 3.0 / 3.8);
        let want = (t1 * a + t2 * b) * (1.0 / (a + b));
        assert!((dens[0] - q - want).norm() < 1e-14);
    }
}
