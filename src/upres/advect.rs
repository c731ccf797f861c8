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

/// The weighted mean displacement at `x` (Eq. 2.4) over the particles of `grid`, and the
/// largest displacement among them; `None` when no moving particle is in range.
fn mean_displacement(
    x: V3,
    grid: &Grid,
    disp: &[Option<V3>],
    radius: Real,
    density: &dyn Fn(usize) -> Real,
    near: &mut Vec<(u32, Real)>,
) -> Option<(V3, Real)> {
    let mut sw = 0.0;
    let mut d = V3::ZERO;
    let mut largest: Real = 0.0;
    near.clear();
    grid.collect_within(x, radius, near);
    for &(k, d2) in near.iter() {
        let k = k as usize;
        if let Some(dk) = disp[k] {
            let w = tri(d2.sqrt(), radius) / density(k);
            sw += w;
            d += dk * w;
            largest = largest.max(dk.norm2());
        }
    }
    (sw > 0.0).then(|| (d * (1.0 / sw), largest.sqrt()))
}

/// Densities of Eq. 2.2 among the particles of `grid`, computed on first use (only the
/// particles near the surface are ever asked for); all 1 without `density`.
fn densities(grid: &Grid, radius: Real, density: bool) -> impl Fn(usize) -> Real + Sync + '_ {
    let rho = Lazy::new(if density { grid.points().len() } else { 0 });
    move |k: usize| {
        if !density {
            return 1.0;
        }
        rho.get(k, || {
            let mut s = 0.0;
            grid.for_each_within(grid.points()[k], radius, |_, d2| {
                s += tri(d2.sqrt(), radius)
            });
            s
        })
    }
}

/// Largest number of advection sub-steps per frame.
pub const MAX_SUBSTEPS: usize = 64;

/// Moves `points` by the weighted coarse displacements. `prev` holds the previous frame's
/// particles and `disp[k]` the displacement of particle `k` (`None`: it has no counterpart);
/// `density` false leaves out the density division (ρ_k = 1).
///
/// `max_step`: where the particles within `radius` of a point move farther than this in
/// the frame, the point is carried through the frame in `k` sub-steps instead of one (`k`
/// the smallest power of two with displacement / k ≤ `max_step`, at most [`MAX_SUBSTEPS`]):
/// each particle moves along its straight path, `X_k^{n−1} + s·(X_k^n − X_k^{n−1})`, and the
/// point takes the weighted mean of their displacements at its current position at each
/// `s = j/k`. One step averages the displacements found where the point *was*, which cuts
/// the corner where a sheet turns (a run-up along a wall); sub-steps follow the turn. Points
/// in slower regions get the single step, bit-identical to `max_step = None`.
pub fn advect(
    points: &mut [V3],
    prev: &[V3],
    disp: &[Option<V3>],
    radius: Real,
    density: bool,
    max_step: Option<Real>,
) {
    let cell = 0.5 * radius;
    let grid0 = Grid::build(prev, cell);
    let rho0 = densities(&grid0, radius, density);
    let substeps = |largest: Real| -> usize {
        match max_step {
            Some(h) if largest > h => ((largest / h).ceil() as usize)
                .next_power_of_two()
                .min(MAX_SUBSTEPS),
            _ => 1,
        }
    };
    // One step everywhere; the points that need more keep this first sub-step's mean
    // displacement (the mean at s = 0 is the same for every k).
    let need: Vec<(usize, V3)> = points
        .par_iter_mut()
        .map_init(Vec::new, |near, x| {
            match mean_displacement(*x, &grid0, disp, radius, &rho0, near) {
                Some((d, largest)) => {
                    let k = substeps(largest);
                    if k == 1 {
                        *x += d;
                    }
                    (k, d)
                }
                None => (1, V3::ZERO),
            }
        })
        .collect();
    let most = need.iter().map(|n| n.0).max().unwrap_or(1);
    if most == 1 {
        return;
    }
    // Particle positions at s = j/most, j = 1 … most−1 (s = 0 was `grid0`).
    let grids: Vec<Grid> = (1..most)
        .map(|j| {
            let s = j as Real / most as Real;
            let at: Vec<V3> = prev
                .iter()
                .zip(disp)
                .map(|(&x, d)| x + d.unwrap_or(V3::ZERO) * s)
                .collect();
            Grid::build(&at, cell)
        })
        .collect();
    let rhos: Vec<_> = grids
        .iter()
        .map(|g| densities(g, radius, density))
        .collect();
    points
        .par_iter_mut()
        .zip(&need)
        .filter(|(_, n)| n.0 > 1)
        .for_each_init(Vec::new, |near, (x, &(k, d0))| {
            let stride = most / k;
            let inv = 1.0 / k as Real;
            *x += d0 * inv;
            for j in 1..k {
                let slot = j * stride - 1;
                if let Some((d, _)) =
                    mean_displacement(*x, &grids[slot], disp, radius, &rhos[slot], near)
                {
                    *x += d * inv;
                }
            }
        });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `n` particles on a 5×5×… lattice of spacing 0.5.
    fn lattice(n: usize) -> Vec<V3> {
        (0..n)
            .map(|i| V3::new((i % 5) as Real, ((i / 5) % 5) as Real, (i / 25) as Real) * 0.5)
            .collect()
    }

    #[test]
    fn two_sub_steps_follow_the_particles_to_mid_frame() {
        // Radius 1, plain triangular weights. A at x = 0 moves +1, B at x = 1 stays; the
        // point at 0.25. One step: weights 0.75 and 0.25, mean 0.75 → x = 1. Two sub-steps
        // (max step 0.6 < 1): s = 0 as before, half of it → 0.625; at s = 1/2 A is at 0.5,
        // weights 0.875 and 0.625, mean 0.875/1.5, half of it → 0.625 + 0.875/3.
        let coarse = [V3::ZERO, V3::new(1.0, 0.0, 0.0)];
        let disp = [Some(V3::new(1.0, 0.0, 0.0)), Some(V3::ZERO)];
        let start = V3::new(0.25, 0.0, 0.0);
        let (mut one, mut two) = ([start], [start]);
        advect(&mut one, &coarse, &disp, 1.0, false, None);
        advect(&mut two, &coarse, &disp, 1.0, false, Some(0.6));
        assert!((one[0].x() - 1.0).abs() < 1e-15, "{:?}", one[0]);
        assert!(
            (two[0].x() - (0.625 + 0.875 / 3.0)).abs() < 1e-15,
            "{:?}",
            two[0]
        );
        // 1/0.55 = 1.8 sub-steps round up to the same two.
        let mut again = [start];
        advect(&mut again, &coarse, &disp, 1.0, false, Some(0.55));
        assert_eq!(again, two);
    }

    #[test]
    fn rigid_translation_moves_every_point_by_the_same_vector() {
        let coarse = lattice(50);
        let t = V3::new(0.1, -0.2, 0.05);
        let disp = vec![Some(t); coarse.len()];
        let mut pts = vec![V3::new(0.3, 0.7, 0.2), V3::new(1.9, 1.1, 0.6)];
        let orig = pts.clone();
        advect(&mut pts, &coarse, &disp, 1.0, true, None);
        for (p, o) in pts.iter().zip(&orig) {
            assert!((*p - *o - t).norm() < 1e-14);
        }
    }

    #[test]
    fn sub_steps_keep_a_translation_exact_and_leave_slow_regions_bit_identical() {
        let coarse = lattice(125);
        let t = V3::new(0.9, -0.4, 0.2);
        let disp = vec![Some(t); coarse.len()];
        let pts0 = vec![V3::new(0.3, 0.7, 0.2), V3::new(1.9, 1.1, 0.6)];
        // |t| ≈ 1.0: a step of 0.2 needs 8 sub-steps, each t/8 wherever the point is.
        let mut pts = pts0.clone();
        advect(&mut pts, &coarse, &disp, 1.0, true, Some(0.2));
        for (p, o) in pts.iter().zip(&pts0) {
            assert!((*p - *o - t).norm() < 1e-12, "{p:?}");
        }
        // A step larger than every displacement: the single step, bit for bit.
        let slow: Vec<Option<V3>> = (0..coarse.len())
            .map(|k| Some(V3::new(0.01 * k as Real, 0.0, -0.002 * k as Real)))
            .collect();
        let (mut a, mut b) = (pts0.clone(), pts0.clone());
        advect(&mut a, &coarse, &slow, 1.0, true, None);
        advect(&mut b, &coarse, &slow, 1.0, true, Some(5.0));
        assert_eq!(a, b);
    }

    #[test]
    fn deleted_particles_do_not_slow_points_down() {
        let coarse = vec![V3::ZERO, V3::new(0.2, 0.0, 0.0)];
        let t = V3::new(0.0, 0.1, 0.0);
        let mut pts = vec![V3::new(0.1, 0.0, 0.0), V3::new(5.0, 0.0, 0.0)];
        advect(&mut pts, &coarse, &[Some(t), None], 1.0, true, None);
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
        let (t1, t2) = (V3::new(0.0, 1.0, 0.0), V3::new(0.0, 0.0, 1.0));
        let disp = [Some(t1), Some(t2), Some(t2), Some(t2)];
        let q = V3::new(0.1, 0.0, 0.0);
        let mut plain = vec![q];
        advect(&mut plain, &coarse, &disp, 1.0, false, None);
        assert!((plain[0] - q - (t1 + t2 * 3.0) * 0.25).norm() < 1e-14);
        let mut dens = vec![q];
        advect(&mut dens, &coarse, &disp, 1.0, true, None);
        let (a, b) = (1.0 / 3.4, 3.0 / 3.8);
        let want = (t1 * a + t2 * b) * (1.0 / (a + b));
        assert!((dens[0] - q - want).norm() < 1e-14);
    }
}
