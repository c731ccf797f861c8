//! Surface initialisation, thesis §2.3.2 (first paragraph).
//!
//! Spheres of radius R (= λc) are centred on every coarse particle and sampled uniformly;
//! a sample is kept only if it lies outside every other particle's sphere. Interior
//! particles' spheres are covered by their neighbours, so only points near the liquid
//! surface survive. The rough result is smoothed by the maintenance iterations
//! (30 on the first frame, §2.3.4).
//!
//! Sampling: a Fibonacci spiral with `⌈4πR² / (λf²·√3/2)⌉` points (the area of a hexagonal
//! cell of spacing λf), rotated by a random rotation per particle drawn from a generator
//! keyed by the particle index, so the result is independent of thread count.

use rayon::prelude::*;

use crate::geom::V3;
use crate::math::{Real, SplitMix64};
use crate::spatial::Grid;

/// Points per sphere of radius `radius` at spacing `lambda_f`.
pub fn samples_per_sphere(radius: Real, lambda_f: Real) -> usize {
    let cell = lambda_f * lambda_f * 3f64.sqrt() * 0.5;
    ((4.0 * std::f64::consts::PI * radius * radius) / cell)
        .ceil()
        .max(4.0) as usize
}

/// Unit Fibonacci-sphere directions.
pub fn fibonacci_sphere(n: usize) -> Vec<V3> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|k| {
            let z = 1.0 - (2.0 * k as Real + 1.0) / n as Real;
            let rho = (1.0 - z * z).max(0.0).sqrt();
            let t = golden * k as Real;
            V3::new(rho * t.cos(), rho * t.sin(), z)
        })
        .collect()
}

/// A uniformly random rotation (unit quaternion from three uniforms) applied to `v`.
fn random_rotation(rng: &mut SplitMix64) -> impl Fn(V3) -> V3 {
    let (u1, u2, u3) = (rng.uniform(), rng.uniform(), rng.uniform());
    let tau = 2.0 * std::f64::consts::PI;
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    let (w, x, y, z) = (
        a * (tau * u2).sin(),
        a * (tau * u2).cos(),
        b * (tau * u3).sin(),
        b * (tau * u3).cos(),
    );
    move |v: V3| {
        let q = V3::new(x, y, z);
        let t = q.cross(v) * 2.0;
        v + t * w + q.cross(t)
    }
}

/// Initial surface points around the coarse particles `coarse` (grid over them, any cell
/// size), on spheres of radius `radius`, at spacing `lambda_f`.
pub fn initial_points(coarse: &Grid, radius: Real, lambda_f: Real, seed: u64) -> Vec<V3> {
    let dirs = fibonacci_sphere(samples_per_sphere(radius, lambda_f));
    let per: Vec<Vec<V3>> = (0..coarse.points().len())
        .into_par_iter()
        .map_init(Vec::new, |near, i| {
            let mut kept = Vec::new();
            uncovered_samples(coarse, radius, &dirs, seed, i, near, |p| kept.push(p));
            kept
        })
        .collect();
    per.into_iter().flatten().collect()
}

/// How many points [`initial_points`] would give at spacing `lambda_f`, estimated without
/// allocating them: the uncovered fraction of each sphere is measured with a pilot sampling
/// of about 58 directions (spacing R/2) and scaled to the spheres' full sample count. Costs
/// O(particles) time and memory whatever `lambda_f` is, so that a refusal can come before
/// the surface is allocated.
pub fn estimated_initial_points(coarse: &Grid, radius: Real, lambda_f: Real, seed: u64) -> Real {
    let pilot = fibonacci_sphere(samples_per_sphere(radius, 0.5 * radius));
    let kept: usize = (0..coarse.points().len())
        .into_par_iter()
        .map_init(Vec::new, |near, i| {
            let mut n = 0usize;
            uncovered_samples(coarse, radius, &pilot, seed, i, near, |_| n += 1);
            n
        })
        .sum();
    kept as Real * samples_per_sphere(radius, lambda_f) as Real / pilot.len() as Real
}

/// Calls `keep` for each direction of `dirs` (rotated per particle) that puts a point on
/// particle `i`'s sphere outside every other particle's sphere.
fn uncovered_samples(
    coarse: &Grid,
    radius: Real,
    dirs: &[V3],
    seed: u64,
    i: usize,
    near: &mut Vec<(Real, V3)>,
    mut keep: impl FnMut(V3),
) {
    let pts = coarse.points();
    let c = pts[i];
    if !c.is_finite() {
        return;
    }
    // Neighbours nearest first: they cover most samples, so the coverage test of an
    // interior sample usually stops at the first few (the test itself is an `all`,
    // independent of the order).
    near.clear();
    coarse.for_each_within(c, 2.0 * radius, |j, d2| {
        if j != i {
            near.push((d2, pts[j]));
        }
    });
    near.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
    let mut rng = SplitMix64::keyed(seed, i as u64);
    let rot = random_rotation(&mut rng);
    let r2 = radius * radius;
    for &d in dirs {
        let p = c + rot(d) * radius;
        if near.iter().all(|&(_, q)| (p - q).norm2() >= r2) {
            keep(p);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lone_particle_gives_a_full_sphere_at_the_requested_spacing() {
        let r = 1.0;
        let lf = 0.2;
        let g = Grid::build(&[V3::new(1.0, 2.0, 3.0)], 2.0);
        let pts = initial_points(&g, r, lf, 1);
        assert_eq!(pts.len(), samples_per_sphere(r, lf));
        for p in &pts {
            assert!(((*p - V3::new(1.0, 2.0, 3.0)).norm() - r).abs() < 1e-12);
        }
        // Equal area per point as a hexagonal lattice of spacing λf; the spiral is less
        // regular than the lattice, so its nearest neighbour is a little closer (≈ 0.88λf).
        let g2 = Grid::build(&pts, lf);
        let mean: Real = (0..pts.len())
            .map(|i| g2.nearest(pts[i], Some(i), 1.0).unwrap().1)
            .sum::<Real>()
            / pts.len() as Real;
        assert!(mean / lf > 0.8 && mean / lf <= 1.0, "mean spacing {mean}");
    }

    #[test]
    fn estimated_initial_points_match_the_sampling_without_allocating_it() {
        // A jittered ball of particles at spacing R/2 (a FLIP liquid's blob) plus a few
        // isolated spray particles: the pilot estimate must be within a few per cent of the
        // count the full sampling gives, at two λf.
        let r = 1.0;
        let mut rng = SplitMix64::keyed(7, 0);
        let mut c = Vec::new();
        for i in -8..=8 {
            for j in -8..=8 {
                for k in -8..=8 {
                    let p = V3::new(i as Real, j as Real, k as Real) * 0.5;
                    if p.norm() < 4.0 {
                        let jitter = V3::new(rng.uniform(), rng.uniform(), rng.uniform());
                        c.push(p + (jitter - V3::new(0.5, 0.5, 0.5)) * 0.2);
                    }
                }
            }
        }
        for s in 0..5 {
            c.push(V3::new(10.0 + 3.0 * s as Real, 0.0, 0.0));
        }
        let g = Grid::build(&c, r);
        for lf in [0.25, 0.1] {
            let exact = initial_points(&g, r, lf, 1).len() as Real;
            let est = estimated_initial_points(&g, r, lf, 1);
            assert!(
                (est / exact - 1.0).abs() < 0.05,
                "λf {lf}: {est} vs {exact}"
            );
        }
        // A lone particle: exact.
        let one = Grid::build(&[V3::ZERO], 2.0);
        assert_eq!(
            estimated_initial_points(&one, r, 0.2, 1),
            samples_per_sphere(r, 0.2) as Real
        );
    }

    #[test]
    fn interior_particles_contribute_no_points() {
        // A 5×5×5 block at spacing R/2: every kept point must be outside all other spheres,
        // so the centre particle's sphere (covered by its neighbours) contributes none.
        let r = 1.0;
        let mut c = Vec::new();
        for i in 0..5 {
            for j in 0..5 {
                for k in 0..5 {
                    c.push(V3::new(i as Real, j as Real, k as Real) * 0.5);
                }
            }
        }
        let g = Grid::build(&c, 2.0);
        let pts = initial_points(&g, r, 0.25, 3);
        assert!(!pts.is_empty());
        for p in &pts {
            let inside = c.iter().filter(|&&q| (*p - q).norm() < r - 1e-9).count();
            assert_eq!(inside, 0);
            // and every kept point is on some sphere, outside the block's inner part
            let centre = V3::new(1.0, 1.0, 1.0);
            assert!((*p - centre).norm() > 1.0);
        }
    }
}
