//! Smoke particles as a sparse voxel volume (`iterfx smoke --vdb`): the voxel lattice over
//! the scene and the cloud-in-cell density splat whose voxels `io::vdb` writes.
//!
//! Voxels of edge `h` tile the domain from its lower corner: voxel (i, j, k) is the cube
//! `lo + h·[i, i+1] × …`, its centre `lo + h·(i + ½, j + ½, k + ½)`. A 2D scene is a slab one
//! voxel thick: k = 0 only, centred on z = 0 (where the 2D model is sampled).
//!
//! Density: every particle spreads a unit weight over the 2³ voxels whose centres surround
//! it (2² in 2D) with trilinear (bilinear) cloud-in-cell weights, and a voxel's density is
//! the sum of the weights it receives — the expected number of particles in the voxel.
//! The densities therefore sum to the particle count, and a uniform distribution of n
//! particles per unit volume gives density ≈ n·h³ (n·h² per unit area in 2D). A voxel is
//! active when it receives a positive weight. The sums run in particle order and the
//! voxels come out sorted (x, then y, then z), so the result does not depend on threads.

use std::collections::HashMap;

use crate::geom::V3;
use crate::math::Real;
use crate::smoke::sim::scene::Scene;

/// Largest |index| of a voxel: beyond this a position is refused (VDB coordinates are
/// int32; a particle that far out of the domain is a broken simulation anyway).
const MAX_INDEX: Real = (1u64 << 30) as Real;

/// The voxel lattice of a scene at voxel size `h`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Voxels {
    /// Voxel edge (scene units).
    pub h: Real,
    /// Centre of voxel (0, 0, 0).
    pub origin: V3,
    /// 2 (a slab at k = 0) or 3.
    pub dim: usize,
}

/// The active voxels of a splat, sorted, and their densities.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Density {
    pub coords: Vec<[i32; 3]>,
    pub density: Vec<Real>,
}

impl Voxels {
    /// The lattice of `scene` at voxel size `h` (> 0).
    pub fn new(scene: &Scene, h: Real) -> Voxels {
        let (lo, _) = scene.bounds();
        let z = if scene.dimension == 2 {
            0.0
        } else {
            lo[2] + 0.5 * h
        };
        Voxels {
            h,
            origin: V3::new(lo[0] + 0.5 * h, lo[1] + 0.5 * h, z),
            dim: scene.dimension,
        }
    }

    /// Most voxels a splat of particles inside the domain can touch: the voxels from index
    /// −1 to ⌊extent/h⌋ per axis (1 along z in 2D).
    pub fn max_count(scene: &Scene, h: Real) -> Real {
        let (lo, hi) = scene.bounds();
        (0..3)
            .map(|a| {
                if a >= scene.dimension {
                    1.0
                } else {
                    ((hi[a] - lo[a]) / h).floor() + 2.0
                }
            })
            .product()
    }

    /// Centre of voxel `ijk`.
    pub fn centre(&self, ijk: [i32; 3]) -> V3 {
        V3(std::array::from_fn(|a| {
            self.origin[a] + ijk[a] as Real * self.h
        }))
    }

    /// The cloud-in-cell splat of `pos` (see the module doc). A non-finite position or one
    /// more than 2³⁰ voxels from the domain is an error naming the particle.
    pub fn splat(&self, pos: &[V3]) -> Result<Density, String> {
        let mut acc: HashMap<[i32; 3], Real> = HashMap::new();
        for (p, x) in pos.iter().enumerate() {
            let mut base = [0i32; 3];
            let mut frac = [0.0; 3];
            for a in 0..self.dim {
                let u = (x[a] - self.origin[a]) / self.h;
                if !u.is_finite() || u.abs() >= MAX_INDEX {
                    return Err(format!(
                        "particle {p} at {:?} is outside the voxel range",
                        x.0
                    ));
                }
                let f = u.floor();
                base[a] = f as i32;
                frac[a] = u - f;
            }
            let corners = if self.dim == 2 { 4 } else { 8 };
            for c in 0..corners {
                let mut w = 1.0;
                let mut ijk = base;
                for a in 0..self.dim {
                    if c >> a & 1 == 1 {
                        w *= frac[a];
                        ijk[a] += 1;
                    } else {
                        w *= 1.0 - frac[a];
                    }
                }
                if w > 0.0 {
                    *acc.entry(ijk).or_insert(0.0) += w;
                }
            }
        }
        let mut v: Vec<([i32; 3], Real)> = acc.into_iter().collect();
        v.sort_unstable_by_key(|e| e.0);
        Ok(Density {
            coords: v.iter().map(|e| e.0).collect(),
            density: v.iter().map(|e| e.1).collect(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::SplitMix64;

    fn scene(dim: usize) -> Scene {
        let text = if dim == 2 {
            r#"{"dimension": 2, "domain": {"min": [-1, 0], "max": [1, 2]}}"#
        } else {
            r#"{"dimension": 3, "domain": {"min": [-1, 0, 0.5], "max": [1, 2, 1.5]}}"#
        };
        Scene::parse(text, "t").unwrap()
    }

    #[test]
    fn one_particle_spreads_trilinear_weights_over_its_eight_neighbours() {
        let g = Voxels::new(&scene(3), 0.5);
        assert_eq!(g.origin, V3::new(-0.75, 0.25, 0.75));
        assert_eq!(g.centre([2, -1, 3]), V3::new(0.25, -0.25, 2.25));
        // u = (x − origin)/h = (0.25, 0.5, 0.75) + (1, 0, 2): base (1, 0, 2).
        let d = g.splat(&[V3::new(-0.125, 0.5, 2.125)]).unwrap();
        assert_eq!(d.coords.len(), 8);
        let (fx, fy, fz) = (0.25, 0.5, 0.75);
        for (c, w) in d.coords.iter().zip(&d.density) {
            let wx = if c[0] == 2 { fx } else { 1.0 - fx };
            let wy = if c[1] == 1 { fy } else { 1.0 - fy };
            let wz = if c[2] == 3 { fz } else { 1.0 - fz };
            assert!((1..=2).contains(&c[0]) && (0..=1).contains(&c[1]) && (2..=3).contains(&c[2]));
            assert!((w - wx * wy * wz).abs() < 1e-15, "{c:?}: {w}");
        }
        assert!(d.coords.windows(2).all(|w| w[0] < w[1]), "sorted");
        // A particle on a voxel centre puts everything there: one active voxel.
        let d = g.splat(&[g.centre([3, 1, -1])]).unwrap();
        assert_eq!((d.coords, d.density), (vec![[3, 1, -1]], vec![1.0]));
    }

    #[test]
    fn densities_sum_to_the_particle_count_and_a_uniform_cloud_gives_n_h3() {
        let s = scene(3);
        let (lo, hi) = s.bounds();
        let h = 0.125;
        let g = Voxels::new(&s, h);
        let mut rng = SplitMix64::new(3);
        let n = 200_000;
        let pos: Vec<V3> = (0..n)
            .map(|_| {
                V3(std::array::from_fn(|a| {
                    lo[a] + (hi[a] - lo[a]) * (rng.next_u64() >> 11) as Real / (1u64 << 53) as Real
                }))
            })
            .collect();
        let d = g.splat(&pos).unwrap();
        let total: Real = d.density.iter().sum();
        assert!((total - n as Real).abs() < 1e-6, "{total}");
        assert!(d.coords.len() as Real <= Voxels::max_count(&s, h));
        // Voxels whose weight support (centre ± h per axis) lies inside the domain get
        // n/volume · h³ on average: 50 000 per unit volume · h³ ≈ 97.7.
        let expect = n as Real / 4.0 * h * h * h;
        let interior: Vec<Real> = d
            .coords
            .iter()
            .zip(&d.density)
            .filter(|(c, _)| (0..3).all(|a| c[a] >= 1 && (c[a] as Real + 1.5) * h <= hi[a] - lo[a]))
            .map(|(_, &v)| v)
            .collect();
        let mean = interior.iter().sum::<Real>() / interior.len() as Real;
        assert!((mean / expect - 1.0).abs() < 0.01, "{mean} vs {expect}");
        // Deterministic: the same particles give the same bits (the hash map's order is
        // random per process, the sums run in particle order and the voxels are sorted).
        assert_eq!(g.splat(&pos).unwrap(), d);
    }

    #[test]
    fn a_2d_scene_is_a_one_voxel_slab_with_bilinear_weights() {
        let s = scene(2);
        let g = Voxels::new(&s, 0.25);
        assert_eq!(g.origin, V3::new(-0.875, 0.125, 0.0));
        let d = g
            .splat(&[V3::new(0.0, 1.0, 0.0), V3::new(-1.0, 0.0, 0.0)])
            .unwrap();
        assert!(d.coords.iter().all(|c| c[2] == 0));
        let total: Real = d.density.iter().sum();
        assert!((total - 2.0).abs() < 1e-12);
        // (0, 1): u = (3.5, 3.5): four voxels of 1/4 each; the corner (−1, 0): u = (−½, −½).
        assert_eq!(d.coords.len(), 8);
        assert!(d.density.iter().all(|&w| (w - 0.25).abs() < 1e-15));
        assert_eq!(d.coords[0], [-1, -1, 0]);
        assert_eq!(Voxels::max_count(&s, 0.25), 10.0 * 10.0);
        // The --vdb default: half of φ/k at the finest layer (defaults: φ = ¼, k = 2).
        assert_eq!(s.finest_basis_spacing(), 0.125);
        let mut fine = s.clone();
        (fine.layers.coarsest, fine.layers.levels) = (2, 2);
        assert_eq!(fine.finest_basis_spacing(), 0.25 / 8.0);
        assert!(g
            .splat(&[V3::new(Real::NAN, 0.0, 0.0)])
            .unwrap_err()
            .contains("particle 0"));
    }
}
