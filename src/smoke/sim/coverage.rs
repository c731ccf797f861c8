//! Coverage strategies (thesis §3.6, Fig. 3.11): which bases of the lattice are active at
//! a substep. The time loop ([`super::Sim`]) applies the set and zeroes the coefficients of
//! the bases it switches off.

use rayon::prelude::*;

use crate::geom::{PlacedShape, V3};
use crate::math::Real;
use crate::smoke::model::Model;
use crate::smoke::sim::scene::{v3, Scene, Strategy};
use crate::spatial::Grid;

/// Distance from x to the nearest domain wall (first `dim` axes; positive inside).
fn wall_distance(scene: &Scene, x: V3) -> Real {
    let (lo, hi) = scene.bounds();
    (0..scene.dimension)
        .map(|a| (x[a] - lo[a]).min(hi[a] - x[a]))
        .fold(Real::INFINITY, Real::min)
}

/// Whether layer l is finer than the coarsest layer.
fn is_finer(model: &dyn Model, l: usize) -> bool {
    let max = |k: [u32; 3]| *k.iter().max().unwrap_or(&1);
    max(model.layer_k(l)) > max(model.layer_k(0))
}

/// The active set of a coverage strategy (§3.6, Fig. 3.11):
/// * `regular`: every basis;
/// * `boundaries`: the coarsest layer everywhere, finer layers only where the basis centre
///   is within `boundary_distance` of a domain wall or an obstacle surface (|SDF|);
/// * `particles`: bases whose support, dilated by `particle_margin` on every side, contains
///   a particle (none when there are no particles);
/// * `view`: the coarsest layer everywhere, finer layer l only where the centre is within
///   `view_distance[l − 1]` (last entry repeated) of the camera.
pub fn coverage(
    model: &dyn Model,
    scene: &Scene,
    particles: &[V3],
    obstacles: &[PlacedShape],
) -> Vec<bool> {
    let n = model.len();
    let cov = &scene.coverage;
    let dim = scene.dimension;
    match cov.strategy {
        Strategy::Regular => vec![true; n],
        Strategy::Boundaries => (0..n)
            .into_par_iter()
            .map(|i| {
                if !is_finer(model, model.layer_of(i)) {
                    return true;
                }
                let x = model.centre(i);
                let mut d = wall_distance(scene, x);
                for o in obstacles {
                    d = d.min(o.sdf(x).abs());
                }
                d <= cov.boundary_distance
            })
            .collect(),
        Strategy::View => {
            let cam = v3(&cov.camera, "camera").unwrap_or(V3::ZERO);
            (0..n)
                .into_par_iter()
                .map(|i| {
                    let l = model.layer_of(i);
                    if !is_finer(model, l) || cov.view_distance.is_empty() {
                        return true;
                    }
                    let k = (l.max(1) - 1).min(cov.view_distance.len() - 1);
                    let mut d = model.centre(i) - cam;
                    if dim == 2 {
                        d.0[2] = 0.0;
                    }
                    d.norm() <= cov.view_distance[k]
                })
                .collect()
        }
        Strategy::Particles => {
            if particles.is_empty() {
                return vec![false; n];
            }
            let grid = particle_grid(particles, model, cov.particle_margin, dim);
            (0..n)
                .into_par_iter()
                .map(|i| {
                    let h = model.support_half(i) + V3::new(1.0, 1.0, 1.0) * cov.particle_margin;
                    grid.any_in_box(model.centre(i), h, dim)
                })
                .collect()
        }
    }
}

/// The particles (in 2D projected on z = 0) in a [`Grid`] of cell the smallest dilated
/// support half-extent, for [`Grid::any_in_box`].
fn particle_grid(pts: &[V3], model: &dyn Model, margin: Real, dim: usize) -> Grid {
    let mut h = Real::INFINITY;
    for i in 0..model.len() {
        let s = model.support_half(i);
        for a in 0..dim {
            h = h.min(s[a] + margin);
        }
    }
    if !(h.is_finite() && h > 0.0) {
        h = 1.0;
    }
    if dim == 2 {
        let flat: Vec<V3> = pts.iter().map(|p| V3::new(p[0], p[1], 0.0)).collect();
        Grid::build(&flat, h)
    } else {
        Grid::build(pts, h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The box query over `spatial::Grid` is the brute-force test over every particle, in 2D
    /// (z ignored) and 3D, for boxes around, between and far from the particles.
    #[test]
    fn any_in_box_equals_brute_force() {
        let mut rng = crate::math::SplitMix64::new(29);
        for dim in [2, 3] {
            let pts: Vec<V3> = (0..400)
                .map(|_| V3::new(rng.uniform(), rng.uniform(), rng.range(-1.0, 1.0)))
                .collect();
            // As `particle_grid` builds it: 2D particles projected on z = 0.
            let flat: Vec<V3> = pts.iter().map(|p| V3::new(p[0], p[1], 0.0)).collect();
            let grid = Grid::build(if dim == 2 { &flat } else { &pts }, 0.05);
            let (mut hits, mut misses) = (0, 0);
            for _ in 0..3000 {
                let c = V3::new(
                    rng.range(-0.2, 1.2),
                    rng.range(-0.2, 1.2),
                    rng.range(-1.0, 1.0),
                );
                let half = V3::new(
                    rng.range(0.0, 0.1),
                    rng.range(0.0, 0.05),
                    rng.range(0.0, 0.5),
                );
                let want = pts
                    .iter()
                    .any(|p| (0..dim).all(|a| (p[a] - c[a]).abs() <= half[a]));
                assert_eq!(
                    grid.any_in_box(c, half, dim),
                    want,
                    "dim {dim} c {c:?} half {half:?}"
                );
                if want {
                    hits += 1
                } else {
                    misses += 1
                }
            }
            assert!(hits > 300 && misses > 300, "{hits} hits, {misses} misses");
        }
    }
}
