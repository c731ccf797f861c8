//! Ghost points at domain walls and obstacles, thesis §2.3.5 and §2.4.3.
//!
//! Near a wall or obstacle the neighbourhood of a surface point is one-sided, which biases
//! every regularisation step. Each real point within `reach` of a boundary is mirrored
//! across the boundary's tangent plane at its closest point; the mirror images join the
//! neighbour sets of every stage (normals, regularisation, curvature, Laplacian) but never
//! move themselves. A ghost carries its source's normal reflected across the same plane and
//! its source's wave value (copied, which gives the Neumann condition and wave reflection
//! of §2.4.3).
//!
//! Mirroring each point once, across the plane at its own closest point, is exact for
//! planar walls and a first-order approximation of the paper's per-neighbourhood reflection
//! for curved obstacles (the planes of nearby points differ by O(reach/curvature radius)).

use crate::geom::V3;
use crate::math::Real;

/// A reflection plane: a point on it and its unit normal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    pub point: V3,
    pub normal: V3,
}

impl Plane {
    /// Mirror image of a point.
    pub fn reflect_point(&self, p: V3) -> V3 {
        p - self.normal * (2.0 * (p - self.point).dot(self.normal))
    }

    /// Mirror image of a direction.
    pub fn reflect_dir(&self, v: V3) -> V3 {
        v - self.normal * (2.0 * v.dot(self.normal))
    }
}

/// Something surface points can be mirrored across.
pub trait Mirror: Sync {
    /// Appends the planes to reflect a point at `p` across (those within `reach`).
    fn planes(&self, p: V3, reach: Real, out: &mut Vec<Plane>);
    /// Whether `p` is outside the liquid's allowed region (beyond a wall, inside an obstacle).
    fn excludes(&self, p: V3) -> bool;
}

/// Axis-aligned domain walls: the liquid lives inside `[min, max]`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Walls {
    pub min: [Real; 3],
    pub max: [Real; 3],
}

impl Mirror for Walls {
    fn planes(&self, p: V3, reach: Real, out: &mut Vec<Plane>) {
        for a in 0..3 {
            let mut e = [0.0; 3];
            e[a] = 1.0;
            if p[a] - self.min[a] < reach {
                let mut q = p.0;
                q[a] = self.min[a];
                out.push(Plane {
                    point: V3(q),
                    normal: V3(e),
                });
            }
            if self.max[a] - p[a] < reach {
                let mut q = p.0;
                q[a] = self.max[a];
                out.push(Plane {
                    point: V3(q),
                    normal: V3(e),
                });
            }
        }
    }

    fn excludes(&self, p: V3) -> bool {
        (0..3).any(|a| p[a] < self.min[a] || p[a] > self.max[a])
    }
}

/// Obstacles (spheres, boxes, triangle meshes, possibly moved): the liquid is outside.
impl Mirror for crate::geom::PlacedShape {
    fn planes(&self, p: V3, reach: Real, out: &mut Vec<Plane>) {
        if let Some(c) = self.closest_within(p, reach) {
            if c.distance.is_finite() && c.normal.is_finite() {
                out.push(Plane {
                    point: c.point,
                    normal: c.normal,
                });
            }
        }
    }

    fn excludes(&self, p: V3) -> bool {
        self.sdf(p) < 0.0
    }
}

/// The real points followed by their ghosts.
#[derive(Clone, Debug, Default)]
pub struct Extended {
    /// Positions: `n_real` real points, then ghosts.
    pub pos: Vec<V3>,
    /// For each entry, the real point it comes from (itself for real points).
    pub src: Vec<u32>,
    /// The reflection plane of each ghost (`planes[g - n_real]`).
    pub planes: Vec<Plane>,
    /// Number of real points.
    pub n_real: usize,
}

impl Extended {
    /// Mirrors every point of `pos` within `reach` of any of `bounds`.
    pub fn build(pos: &[V3], bounds: &[&dyn Mirror], reach: Real) -> Self {
        let mut ext = Extended {
            pos: pos.to_vec(),
            src: (0..pos.len() as u32).collect(),
            planes: Vec::new(),
            n_real: pos.len(),
        };
        if bounds.is_empty() {
            return ext;
        }
        // Ghosts per fixed chunk of points, in parallel, concatenated in point order (the
        // same list for any thread count).
        use rayon::prelude::*;
        const CHUNK: usize = 512;
        let parts: Vec<Vec<(u32, Plane)>> = pos
            .par_chunks(CHUNK)
            .enumerate()
            .map(|(c, chunk)| {
                let mut out = Vec::new();
                let mut planes = Vec::new();
                for (k, &p) in chunk.iter().enumerate() {
                    planes.clear();
                    for b in bounds {
                        b.planes(p, reach, &mut planes);
                    }
                    let i = (c * CHUNK + k) as u32;
                    out.extend(planes.iter().map(|&pl| (i, pl)));
                }
                out
            })
            .collect();
        let total: usize = parts.iter().map(Vec::len).sum();
        ext.pos.reserve(total);
        ext.src.reserve(total);
        ext.planes.reserve(total);
        for part in parts {
            for (i, pl) in part {
                ext.pos.push(pl.reflect_point(pos[i as usize]));
                ext.src.push(i);
                ext.planes.push(pl);
            }
        }
        ext
    }

    /// Which entries still exist once only the real points `keep` remain: those reals and
    /// their ghosts.
    pub fn alive(&self, keep: &[u32]) -> Vec<bool> {
        let mut alive = vec![false; self.pos.len()];
        for &k in keep {
            alive[k as usize] = true;
        }
        for g in self.n_real..self.pos.len() {
            alive[g] = alive[self.src[g] as usize];
        }
        alive
    }

    /// Extends a per-real-point direction field to the ghosts (reflected).
    pub fn directions(&self, real: &[V3]) -> Vec<V3> {
        let mut out = real.to_vec();
        for (g, pl) in self.planes.iter().enumerate() {
            out.push(pl.reflect_dir(real[self.src[self.n_real + g] as usize]));
        }
        out
    }

    /// Extends a per-real-point scalar field to the ghosts (copied).
    pub fn scalars(&self, real: &[Real]) -> Vec<Real> {
        let mut out = real.to_vec();
        out.extend(self.src[self.n_real..].iter().map(|&s| real[s as usize]));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corner_point_gets_three_mirror_images_at_equal_distances() {
        let w = Walls {
            min: [0.0; 3],
            max: [1.0; 3],
        };
        let p = V3::new(0.05, 0.97, 0.5);
        let ext = Extended::build(&[p, V3::new(0.5, 0.5, 0.5)], &[&w], 0.1);
        assert_eq!(ext.n_real, 2);
        assert_eq!(ext.pos.len(), 4);
        assert_eq!(ext.pos[2], V3::new(-0.05, 0.97, 0.5));
        assert!((ext.pos[3] - V3::new(0.05, 1.03, 0.5)).norm() < 1e-15);
        let d = ext.directions(&[V3::new(-0.6, 0.8, 0.0), V3::new(0.0, 0.0, 1.0)]);
        assert_eq!(d[2], V3::new(0.6, 0.8, 0.0));
        assert_eq!(d[3], V3::new(-0.6, -0.8, 0.0));
        assert_eq!(ext.scalars(&[3.0, 4.0]), vec![3.0, 4.0, 3.0, 3.0]);
        assert!(w.excludes(V3::new(1.01, 0.5, 0.5)) && !w.excludes(p));
    }

    #[test]
    fn sphere_obstacle_ghost_is_the_reflection_across_its_tangent_plane() {
        use crate::geom::{PlacedShape, Shape, Transform};
        let s = PlacedShape::new(Shape::sphere(V3::ZERO, 1.0).unwrap(), Transform::IDENTITY);
        let p = V3::new(0.0, 1.05, 0.0);
        let ext = Extended::build(&[p, V3::new(0.0, 3.0, 0.0)], &[&s], 0.1);
        assert_eq!(ext.pos.len(), 3);
        assert!((ext.pos[2] - V3::new(0.0, 0.95, 0.0)).norm() < 1e-12);
        assert!(s.excludes(V3::new(0.0, 0.5, 0.0)) && !s.excludes(p));
    }
}
