//! A kd-tree over a fixed point set (kiddo's `ImmutableKdTree`), with the fixed-radius query
//! of [`super::Grid`], for k-NN and sparse queries and for comparing the two structures
//! (`iterfx-bench upres`; thesis §2.5 names neighbour search as the bottleneck).
//!
//! kiddo's types stay inside this file (its v6 rewrote the API). Queries return the
//! same neighbours as [`super::Grid::for_each_within`] bit for bit: kiddo is asked for a
//! slightly larger inclusive radius, and the squared distances are recomputed here with the
//! grid's own formula and filtered with the grid's `d² < r²`. Neighbours are visited in
//! increasing index order (the grid visits cell by cell), so a row built from either
//! structure and then sorted by index is identical.

use kiddo::{ImmutableKdTree, SquaredEuclidean};

use crate::geom::V3;
use crate::math::Real;

/// A kd-tree over a fixed point set. Non-finite points are never returned by queries.
#[derive(Debug)]
pub struct KdTree {
    /// `None` when no point is finite (kiddo refuses empty trees).
    tree: Option<ImmutableKdTree<Real, 3>>,
    /// Index in `points` of each finite point, in the order given to kiddo.
    map: Vec<u32>,
    points: Vec<V3>,
}

impl KdTree {
    /// Builds the tree over `points`.
    pub fn build(points: &[V3]) -> Self {
        let map: Vec<u32> = (0..points.len() as u32)
            .filter(|&i| points[i as usize].is_finite())
            .collect();
        let coords: Vec<[Real; 3]> = map.iter().map(|&i| points[i as usize].0).collect();
        let tree = if coords.is_empty() {
            None
        } else {
            ImmutableKdTree::new_from_slice(&coords).ok()
        };
        KdTree {
            tree,
            map,
            points: points.to_vec(),
        }
    }

    /// The points the tree was built on.
    pub fn points(&self) -> &[V3] {
        &self.points
    }

    /// Calls `f(j, |p - x_j|²)` for every point `j` with `|p - x_j| < r`, in increasing
    /// index order; `scratch` is reused between calls (cleared here).
    pub fn for_each_within_sorted(
        &self,
        p: V3,
        r: Real,
        scratch: &mut Vec<(u32, Real)>,
        mut f: impl FnMut(usize, Real),
    ) {
        scratch.clear();
        let Some(tree) = &self.tree else { return };
        if !p.is_finite() || r.is_nan() || r <= 0.0 {
            return;
        }
        let r2 = r * r;
        // Inclusive and 1e-9 relatively larger: kiddo's own rounding can never drop a
        // point the exact filter below keeps.
        tree.query(&p.0)
            .within::<SquaredEuclidean<Real>>(r2 * (1.0 + 1e-9))
            .unsorted()
            .visit(|hit| {
                let j = self.map[hit.item as usize];
                let d2 = (self.points[j as usize] - p).norm2();
                if d2 < r2 {
                    scratch.push((j, d2));
                }
            });
        scratch.sort_unstable_by_key(|e| e.0);
        for &(j, d2) in scratch.iter() {
            f(j as usize, d2);
        }
    }

    /// [`Self::for_each_within_sorted`] with a fresh scratch buffer.
    pub fn for_each_within(&self, p: V3, r: Real, f: impl FnMut(usize, Real)) {
        let mut scratch = Vec::new();
        self.for_each_within_sorted(p, r, &mut scratch, f);
    }

    /// Indices of the points within `r` of `p`, sorted by index (as [`super::Grid::within`]).
    pub fn within(&self, p: V3, r: Real) -> Vec<u32> {
        let mut out = Vec::new();
        self.for_each_within(p, r, |j, _| out.push(j as u32));
        out
    }

    /// Index and distance of the nearest point to `p` other than `exclude` within `r_max`
    /// (ties by index, as [`super::Grid::nearest`]).
    pub fn nearest(&self, p: V3, exclude: Option<usize>, r_max: Real) -> Option<(usize, Real)> {
        let tree = self.tree.as_ref()?;
        if !p.is_finite() {
            return None;
        }
        let r2_max = r_max * r_max;
        let consider = |best: &mut Option<(usize, Real)>, j: usize| {
            if Some(j) == exclude {
                return;
            }
            let d2 = (self.points[j] - p).norm2();
            if d2 < r2_max && best.is_none_or(|(bj, bd)| d2 < bd || (d2 == bd && j < bj)) {
                *best = Some((j, d2));
            }
        };
        let mut best: Option<(usize, Real)> = None;
        let k = if exclude.is_some() { 2 } else { 1 };
        let k = std::num::NonZero::new(k.min(self.map.len())).expect("non-empty tree");
        for hit in tree
            .query(&p.0)
            .nearest_n::<SquaredEuclidean<Real>>(k)
            .execute()
        {
            consider(&mut best, self.map[hit.item as usize] as usize);
        }
        // Exact ties with the k-th hit are resolved by a radius query at the best distance.
        if let Some((_, d2)) = best {
            let mut tied = Vec::new();
            let r = (d2.sqrt() * (1.0 + 1e-12)).max(1e-150);
            self.for_each_within(p, r, |j, _| tied.push(j));
            for j in tied {
                consider(&mut best, j);
            }
        }
        best.map(|(j, d2)| (j, d2.sqrt()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::SplitMix64;
    use crate::spatial::Grid;

    fn random_points(n: usize, seed: u64) -> Vec<V3> {
        let mut rng = SplitMix64::new(seed);
        (0..n)
            .map(|_| V3::new(rng.uniform(), rng.uniform(), 0.3 * rng.uniform()))
            .collect()
    }

    #[test]
    fn radius_query_equals_the_grids() {
        let mut pts = random_points(4000, 5);
        // Exact duplicates and a point exactly r away exercise ties and the strict boundary.
        pts.push(pts[10]);
        pts.push(pts[20] + V3::new(0.05, 0.0, 0.0));
        let kd = KdTree::build(&pts);
        for r in [0.02, 0.05, 0.11] {
            let g = Grid::build(&pts, r);
            for (qi, &q) in pts.iter().enumerate().step_by(29) {
                let mut a: Vec<(usize, u64)> = Vec::new();
                g.for_each_within(q, r, |j, d2| a.push((j, d2.to_bits())));
                a.sort_unstable();
                let mut b: Vec<(usize, u64)> = Vec::new();
                kd.for_each_within(q, r, |j, d2| b.push((j, d2.to_bits())));
                assert_eq!(a, b, "query {qi} r {r}");
                assert_eq!(kd.within(q, r), g.within(q, r));
            }
            // Off-set query points too.
            for &q in random_points(50, 9).iter() {
                assert_eq!(kd.within(q, r), g.within(q, r));
            }
        }
    }

    #[test]
    fn nearest_equals_the_grids() {
        let mut pts = random_points(800, 13);
        pts.push(pts[3]);
        let kd = KdTree::build(&pts);
        let g = Grid::build(&pts, 0.05);
        for i in (0..pts.len()).step_by(7).chain([3, pts.len() - 1]) {
            assert_eq!(
                kd.nearest(pts[i], Some(i), 10.0),
                g.nearest(pts[i], Some(i), 10.0),
                "{i}"
            );
        }
        assert!(KdTree::build(&[V3::ZERO])
            .nearest(V3::ZERO, Some(0), 1.0)
            .is_none());
    }

    #[test]
    fn empty_and_non_finite_points_are_ignored() {
        let kd = KdTree::build(&[]);
        assert!(kd.within(V3::ZERO, 1.0).is_empty());
        assert!(kd.nearest(V3::ZERO, None, 1.0).is_none());
        let kd = KdTree::build(&[V3::new(Real::NAN, 0.0, 0.0), V3::ZERO]);
        assert_eq!(kd.within(V3::ZERO, 1.0), vec![1]);
        assert_eq!(
            kd.nearest(V3::new(0.1, 0.0, 0.0), None, 1.0),
            Some((1, 0.1))
        );
    }
}
