//! Uniform-grid fixed-radius neighbour search (the spatial hashing of thesis §2.5).
//!
//! Points are bucketed into cubic cells by a stable counting sort, so each cell lists its
//! points in increasing index order and every query visits neighbours in a fixed order
//! (results do not depend on thread count). The grid is dense over the points' bounding
//! box; when that box would need too many cells, the cell size grows (queries then visit
//! fewer, fuller cells but stay exact).

use rayon::prelude::*;

use crate::geom::V3;
use crate::math::Real;

/// Most cells a grid allocates per point (plus a constant), bounding memory for sparse sets.
const MAX_CELLS_PER_POINT: usize = 8;

/// Points per parallel piece of a build: smaller sets are bucketed on the calling thread
/// (a parallel loop of a few thousand cheap items costs more in waking a worker than it
/// saves; upres builds four grids of ~6k points per maintenance iteration).
const PAR_MIN: usize = 16 * 1024;

/// A uniform grid over a fixed point set.
#[derive(Clone, Debug)]
pub struct Grid {
    origin: V3,
    cell: Real,
    dims: [usize; 3],
    /// `cell_start[c]..cell_start[c + 1]` indexes `order` for cell `c`.
    cell_start: Vec<u32>,
    /// Point indices sorted by cell, then by index.
    order: Vec<u32>,
    /// The points in `order` (contiguous per cell, so scans stream through memory).
    sorted: Vec<V3>,
    points: Vec<V3>,
}

impl Grid {
    /// Buckets `points` into cells of edge at least `cell` (> 0). Non-finite points are
    /// never returned by queries.
    pub fn build(points: &[V3], cell: Real) -> Self {
        assert!(
            cell > 0.0 && cell.is_finite(),
            "grid cell size must be positive"
        );
        // Bounding box of the finite points (min/max are exact in any order).
        let far = V3::new(Real::MAX, Real::MAX, Real::MAX);
        let (mut lo, mut hi) = points
            .par_iter()
            .with_min_len(PAR_MIN)
            .filter(|p| p.is_finite())
            .fold(|| (far, -far), |(l, h), &p| (l.min(p), h.max(p)))
            .reduce(|| (far, -far), |a, b| (a.0.min(b.0), a.1.max(b.1)));
        if lo.x() > hi.x() {
            lo = V3::ZERO;
            hi = V3::ZERO;
        }
        let ext = hi - lo;
        let budget = MAX_CELLS_PER_POINT * points.len() + 4096;
        let mut cell = cell;
        let dims = loop {
            let d = [0, 1, 2].map(|a| ((ext[a] / cell).floor() as usize).saturating_add(1));
            if d[0].saturating_mul(d[1]).saturating_mul(d[2]) <= budget {
                break d;
            }
            cell *= 1.5;
        };
        let ncell = dims[0] * dims[1] * dims[2];
        assert!(
            ncell < u32::MAX as usize && points.len() < u32::MAX as usize,
            "grid too large"
        );
        let key = |p: V3| -> u32 {
            if !p.is_finite() {
                return u32::MAX;
            }
            let c = [0, 1, 2].map(|a| (((p[a] - lo[a]) / cell) as usize).min(dims[a] - 1));
            ((c[2] * dims[1] + c[1]) * dims[0] + c[0]) as u32
        };
        let keys: Vec<u32> = points
            .par_iter()
            .with_min_len(PAR_MIN)
            .map(|&p| key(p))
            .collect();
        // Counting sort in one array: histogram at k + 2, running sum (so `starts[k + 1]`
        // is where cell k begins), then the scatter advances `starts[k + 1]` to the end of
        // cell k, which leaves `starts[0..=ncell]` as the cell offsets.
        let mut starts = vec![0u32; ncell + 2];
        for &k in &keys {
            if k != u32::MAX {
                starts[k as usize + 2] += 1;
            }
        }
        let mut acc = 0u32;
        for c in starts.iter_mut() {
            acc += *c;
            *c = acc;
        }
        let mut order = vec![0u32; acc as usize];
        for (i, &k) in keys.iter().enumerate() {
            if k != u32::MAX {
                let at = &mut starts[k as usize + 1];
                order[*at as usize] = i as u32;
                *at += 1;
            }
        }
        starts.truncate(ncell + 1);
        let counts = starts;
        let sorted = order
            .par_iter()
            .with_min_len(PAR_MIN)
            .map(|&i| points[i as usize])
            .collect();
        Grid {
            origin: lo,
            cell,
            dims,
            cell_start: counts,
            order,
            sorted,
            points: points.to_vec(),
        }
    }

    /// The points the grid was built on.
    pub fn points(&self) -> &[V3] {
        &self.points
    }

    /// The cell edge actually used (at least the requested one).
    pub fn cell_size(&self) -> Real {
        self.cell
    }

    /// Calls `f(j, |p - x_j|²)` for every point `j` with `|p - x_j| < r`, in increasing
    /// cell order and, within a cell, increasing index.
    #[inline]
    pub fn for_each_within(&self, p: V3, r: Real, mut f: impl FnMut(usize, Real)) {
        self.visit_sorted(p, r, |k, d2| {
            f(self.order[k] as usize, d2);
            false
        });
    }

    /// Whether `f(j, |p − x_j|²)` holds for some point `j` within `r` of `p`; stops at the
    /// first (same visiting order as [`Grid::for_each_within`]).
    #[inline]
    pub fn any_within(&self, p: V3, r: Real, mut f: impl FnMut(usize, Real) -> bool) -> bool {
        self.visit_sorted(p, r, |k, d2| f(self.order[k] as usize, d2))
    }

    /// Whether some point p has |p_a − c_a| ≤ half_a on every axis a < `axes` (the others
    /// are ignored): a closed-box query. A non-empty cell that lies inside the box with a
    /// margin answers at once (all its points pass); the other cells of the box, one more
    /// on each side against rounding of the bucketing, test their points.
    pub fn any_in_box(&self, c: V3, half: V3, axes: usize) -> bool {
        if self.order.is_empty() || !c.is_finite() || !half.is_finite() {
            return false;
        }
        let inv = 1.0 / self.cell;
        // Per axis: the cells to test, and the cells inside the box ((1, 0): none).
        let mut range = [(0usize, 0usize); 3];
        let mut inside = [(1usize, 0usize); 3];
        for a in 0..3 {
            let max = self.dims[a] - 1;
            if a >= axes {
                range[a] = (0, max);
                inside[a] = (0, max);
                continue;
            }
            let (lo, hi) = (c[a] - half[a], c[a] + half[a]);
            let (l, h) = ((lo - self.origin[a]) * inv, (hi - self.origin[a]) * inv);
            if h < -1.0 || l >= (max + 2) as Real {
                return false;
            }
            let first = if l < 1.0 { 0 } else { l as usize - 1 };
            let last = if h < 0.0 {
                0
            } else {
                (h as usize + 1).min(max)
            };
            range[a] = (first.min(max), last);
            // Edge cells also hold points clamped into them: never inside.
            let eps = 1e-9 * (self.cell + c[a].abs() + half[a] + self.origin[a].abs());
            let cell_lo = |k: usize| self.origin[a] + k as Real * self.cell;
            let ks = (range[a].0.max(1)..=range[a].1.min(max.saturating_sub(1)))
                .filter(|&k| cell_lo(k) - eps >= lo && cell_lo(k + 1) + eps <= hi);
            let (mut i0, mut i1) = (usize::MAX, 0);
            for k in ks {
                i0 = i0.min(k);
                i1 = i1.max(k);
            }
            if i0 <= i1 {
                inside[a] = (i0, i1);
            }
        }
        if inside.iter().all(|&(a, b)| a <= b) && self.for_spans(inside, |a, b| b > a) {
            return true;
        }
        self.for_spans(range, |a, b| {
            self.sorted[a..b]
                .iter()
                .any(|p| (0..axes).all(|k| (p[k] - c[k]).abs() <= half[k]))
        })
    }

    /// Appends to `out` the positions in the grid's internal (cell, index) order of the
    /// points within `r` of `p`, in increasing order: a candidate list for
    /// [`Grid::for_each_listed`] at any `q` with `|q − p| + r' ≤ r`.
    pub fn sorted_within(&self, p: V3, r: Real, out: &mut Vec<u32>) {
        let Some(range) = self.cell_range(p, r) else {
            return;
        };
        let r2 = r * r;
        self.for_spans(range, |a, b| {
            // Branch-free, as in `collect_within`.
            let start = out.len();
            out.resize(start + (b - a), 0);
            let buf = &mut out[start..];
            let mut m = 0;
            for (k, &q) in (a..b).zip(&self.sorted[a..b]) {
                buf[m] = k as u32;
                m += ((q - p).norm2() < r2) as usize;
            }
            out.truncate(start + m);
            false
        });
    }

    /// [`Grid::for_each_within`]`(p, r, f)` over a candidate list from
    /// [`Grid::sorted_within`]`(a, R, ..)` with `|p − a| + r ≤ R` (the caller checks):
    /// the same neighbours with the same distances in the same order, without the cell walk.
    #[inline]
    pub fn for_each_listed(&self, p: V3, r: Real, list: &[u32], mut f: impl FnMut(usize, Real)) {
        if !p.is_finite() {
            return;
        }
        let r2 = r * r;
        // Branch-free filtering in blocks (see [`Grid::collect_within`]), then `f` on the
        // points inside, in list order.
        let mut hit = [(0u32, 0.0); 64];
        for block in list.chunks(64) {
            let mut m = 0;
            for &k in block {
                let k = k as usize;
                let d2 = (self.sorted[k] - p).norm2();
                hit[m] = (self.order[k], d2);
                m += (d2 < r2) as usize;
            }
            for &(j, d2) in &hit[..m] {
                f(j as usize, d2);
            }
        }
    }

    /// Appends `(j, |p − x_j|²)` for every point `j` within `r` of `p` to `out`, in the
    /// visiting order of [`Grid::for_each_within`]. The distance test is branch-free (each
    /// candidate is written, and kept by advancing the end past it only if it is inside),
    /// which avoids a mispredicted branch on every second or third candidate of the cell
    /// walk; the hot loop of row building.
    pub fn collect_within(&self, p: V3, r: Real, out: &mut Vec<(u32, Real)>) {
        let Some(range) = self.cell_range(p, r) else {
            return;
        };
        let r2 = r * r;
        self.for_spans(range, |a, b| {
            let start = out.len();
            out.resize(start + (b - a), (0, 0.0));
            let buf = &mut out[start..];
            let mut m = 0;
            for (&q, &j) in self.sorted[a..b].iter().zip(&self.order[a..b]) {
                let d2 = (q - p).norm2();
                buf[m] = (j, d2);
                m += (d2 < r2) as usize;
            }
            out.truncate(start + m);
            false
        });
    }

    /// Calls `f(a, b)` for the spans `a..b` of `sorted`/`order` covering the cells of
    /// `range`, one per (y, z) row of cells, in storage order, until `f` returns true;
    /// returns whether it did. (Nested loops with the body inlined: an iterator of spans
    /// measured 4–5 % slower on upres.)
    #[inline(always)]
    fn for_spans(
        &self,
        range: [(usize, usize); 3],
        mut f: impl FnMut(usize, usize) -> bool,
    ) -> bool {
        let (nx, ny) = (self.dims[0], self.dims[1]);
        for cz in range[2].0..=range[2].1 {
            for cy in range[1].0..=range[1].1 {
                let row = (cz * ny + cy) * nx;
                let a = self.cell_start[row + range[0].0] as usize;
                let b = self.cell_start[row + range[0].1 + 1] as usize;
                if f(a, b) {
                    return true;
                }
            }
        }
        false
    }

    /// The cell coordinate ranges of the query box of `(p, r)`, `None` when it misses the
    /// grid (or `p` is not finite).
    #[inline]
    fn cell_range(&self, p: V3, r: Real) -> Option<[(usize, usize); 3]> {
        if self.order.is_empty() || !p.is_finite() {
            return None;
        }
        // Cell coordinates by truncation of non-negative values (`floor` is a library call
        // on the baseline x86-64 target, and this is the innermost setup of every query).
        let inv = 1.0 / self.cell;
        let mut range = [(0usize, 0usize); 3];
        for a in 0..3 {
            let lo = (p[a] - r - self.origin[a]) * inv;
            let hi = (p[a] + r - self.origin[a]) * inv;
            let max = self.dims[a] - 1;
            if hi < 0.0 || lo >= (max + 1) as Real {
                return None;
            }
            range[a] = (
                if lo < 0.0 { 0 } else { lo as usize },
                (hi as usize).min(max),
            );
        }
        Some(range)
    }

    /// The cell walk of [`Grid::for_each_within`], calling `f(k, d²)` with `k` the position
    /// in `order`/`sorted` (increasing: cells are visited in storage order) until `f`
    /// returns true; returns whether it did.
    #[inline]
    fn visit_sorted(&self, p: V3, r: Real, mut f: impl FnMut(usize, Real) -> bool) -> bool {
        let Some(range) = self.cell_range(p, r) else {
            return false;
        };
        let r2 = r * r;
        // Every cell of the query's bounding box, one contiguous span of `sorted` per
        // (y, z) row. (Trimming each row to the ball's chord would test fewer points
        // but cost a square root and the cell-gap arithmetic per row; at the radii used
        // here, one to two cells, the plain box is faster: docs/BENCHMARKS.md.) The points
        // found and their order are the same.
        self.for_spans(range, |a, b| {
            for k in a..b {
                let d2 = (self.sorted[k] - p).norm2();
                if d2 < r2 && f(k, d2) {
                    return true;
                }
            }
            false
        })
    }

    /// Indices of the points within `r` of `p`, sorted by index.
    pub fn within(&self, p: V3, r: Real) -> Vec<u32> {
        let mut out = Vec::new();
        self.for_each_within(p, r, |j, _| out.push(j as u32));
        out.sort_unstable();
        out
    }

    /// Distance from `p` to its nearest point (`None` when the grid holds none or `p` is not
    /// finite), exactly the minimum of `|x_j − p|` over the points (same formula as the
    /// other queries), for `p` anywhere. Rings of cells around the cell nearest `p` give a
    /// first candidate; then the (y, z) rows of cells are visited outward from that cell,
    /// each over the x-range of cells that can still hold a closer point, until the gap to
    /// the next row exceeds the best distance so far. A query far outside the set (where
    /// [`Grid::nearest`]'s widening ball visits every point) costs the rows of the facing
    /// side that lie within the nearest distance's reach, each cut to its first cells.
    pub fn nearest_distance(&self, p: V3) -> Option<Real> {
        if self.order.is_empty() || !p.is_finite() {
            return None;
        }
        let inv = 1.0 / self.cell;
        let cell_of = |v: Real, a: usize| -> usize {
            let c = (v - self.origin[a]) * inv;
            if c <= 0.0 {
                0
            } else {
                (c as usize).min(self.dims[a] - 1)
            }
        };
        let c0 = [0, 1, 2].map(|a| cell_of(p[a], a));
        let mut best2 = self.first_candidate(p, c0);
        // Gap along axis `a` between `p` and cell `c`'s slab, less a margin so that a point
        // bucketed across a cell face by rounding is never skipped.
        let margin = self.cell * 1e-9;
        let gap = |a: usize, c: usize| -> Real {
            let lo = self.origin[a] + c as Real * self.cell;
            let g = (lo - p[a]).max(p[a] - (lo + self.cell)).max(0.0);
            (g - margin).max(0.0)
        };
        // No point is nearer along x than the grid's own x-extent.
        let x_end = self.origin[0] + self.dims[0] as Real * self.cell;
        let gx = ((self.origin[0] - p[0]).max(p[0] - x_end).max(0.0) - margin).max(0.0);
        let (nx, ny) = (self.dims[0], self.dims[1]);
        // Rows outward from `c0` in z, and in y within each: the gaps only grow, so a
        // direction stops at the first row that cannot hold a closer point.
        outward(c0[2], self.dims[2], |cz| {
            let dz = gap(2, cz);
            if dz * dz + gx * gx >= best2 {
                return false;
            }
            outward(c0[1], ny, |cy| {
                let dy = gap(1, cy);
                let rest = best2 - dz * dz - dy * dy;
                if rest <= gx * gx {
                    return false;
                }
                let w = rest.sqrt() + margin;
                let row = (cz * ny + cy) * nx;
                let a = self.cell_start[row + cell_of(p[0] - w, 0)] as usize;
                let b = self.cell_start[row + cell_of(p[0] + w, 0) + 1] as usize;
                for q in &self.sorted[a..b] {
                    best2 = best2.min((*q - p).norm2());
                }
                true
            });
            true
        });
        Some(best2.sqrt())
    }

    /// The squared distance from `p` to some point: the nearest in the first non-empty
    /// Chebyshev ring of cells around cell `c0`.
    fn first_candidate(&self, p: V3, c0: [usize; 3]) -> Real {
        let mut best2 = Real::INFINITY;
        let far = (0..3)
            .map(|a| c0[a].max(self.dims[a] - 1 - c0[a]))
            .max()
            .unwrap_or(0);
        for k in 0..=far {
            let lo = c0.map(|c| c.saturating_sub(k));
            let hi = [0, 1, 2].map(|a| (c0[a] + k).min(self.dims[a] - 1));
            let on_shell = |c: usize, a: usize| c + k == c0[a] || c == c0[a] + k;
            for cz in lo[2]..=hi[2] {
                for cy in lo[1]..=hi[1] {
                    let row = (cz * self.dims[1] + cy) * self.dims[0];
                    let face = on_shell(cz, 2) || on_shell(cy, 1);
                    // On a z or y face the whole x-range is on the ring; inside, its two ends.
                    let xs = if face {
                        (lo[0], hi[0], 1)
                    } else {
                        (lo[0], hi[0], (hi[0] - lo[0]).max(1))
                    };
                    let mut cx = xs.0;
                    while cx <= xs.1 {
                        if face || on_shell(cx, 0) {
                            let a = self.cell_start[row + cx] as usize;
                            let b = self.cell_start[row + cx + 1] as usize;
                            for q in &self.sorted[a..b] {
                                best2 = best2.min((*q - p).norm2());
                            }
                        }
                        cx += xs.2;
                    }
                }
            }
            if best2 < Real::INFINITY {
                break;
            }
        }
        best2
    }

    /// Index and distance of the nearest point to `p` other than `exclude`, searching out to
    /// `r_max`; `None` when nothing lies within it.
    pub fn nearest(&self, p: V3, exclude: Option<usize>, r_max: Real) -> Option<(usize, Real)> {
        let mut r = self.cell.min(r_max);
        loop {
            let mut best: Option<(usize, Real)> = None;
            self.for_each_within(p, r, |j, d2| {
                if Some(j) != exclude && best.is_none_or(|(bj, bd)| d2 < bd || (d2 == bd && j < bj))
                {
                    best = Some((j, d2));
                }
            });
            if let Some((j, d2)) = best {
                return Some((j, d2.sqrt()));
            }
            if r >= r_max {
                return None;
            }
            r = (r * 2.0).min(r_max);
        }
    }
}

/// Calls `f(c)` for `c = c0, c0 + 1, …, n − 1` until it returns false, then for
/// `c = c0 − 1, c0 − 2, …, 0` until it returns false.
fn outward(c0: usize, n: usize, mut f: impl FnMut(usize) -> bool) {
    for c in c0..n {
        if !f(c) {
            break;
        }
    }
    for c in (0..c0).rev() {
        if !f(c) {
            break;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::SplitMix64;

    /// The closed-box query is the brute-force test: points exactly on the faces count,
    /// dense cells answer by the inside shortcut, 2D queries ignore z, and far boxes miss.
    #[test]
    fn any_in_box_is_the_closed_box_test() {
        let mut rng = SplitMix64::new(41);
        // A lattice of spacing 1/16 (exact) plus a dense random cluster.
        let mut pts: Vec<V3> = Vec::new();
        for i in 0..12 {
            for j in 0..12 {
                for k in 0..6 {
                    pts.push(V3::new(i as Real, j as Real, k as Real) * 0.0625);
                }
            }
        }
        for _ in 0..3000 {
            pts.push(V3::new(
                rng.range(0.3, 0.4),
                rng.range(0.3, 0.4),
                rng.range(0.1, 0.2),
            ));
        }
        for cell in [0.0625, 0.03, 0.2] {
            let grid = Grid::build(&pts, cell);
            for axes in [2, 3] {
                let mut hits = 0;
                for t in 0..4000 {
                    // Half the boxes on the lattice, so that points sit on their faces.
                    let (c, half) = if t % 2 == 0 {
                        let mut q = |n: u64| (rng.next_u64() % n) as Real * 0.0625;
                        (V3::new(q(14), q(14), q(8)), V3::new(q(3), q(3), q(2)))
                    } else {
                        (
                            V3::new(
                                rng.range(-0.1, 0.8),
                                rng.range(-0.1, 0.8),
                                rng.range(-0.1, 0.4),
                            ),
                            V3::new(
                                rng.range(0.0, 0.1),
                                rng.range(0.0, 0.1),
                                rng.range(0.0, 0.1),
                            ),
                        )
                    };
                    let want = pts
                        .iter()
                        .any(|p| (0..axes).all(|a| (p[a] - c[a]).abs() <= half[a]));
                    assert_eq!(
                        grid.any_in_box(c, half, axes),
                        want,
                        "cell {cell} axes {axes} c {c:?} half {half:?}"
                    );
                    hits += want as usize;
                }
                assert!(hits > 1000 && hits < 3900, "{hits}");
            }
            assert!(!grid.any_in_box(V3::new(5.0, 5.0, 5.0), V3::new(0.5, 0.5, 0.5), 3));
        }
    }

    fn random_points(n: usize, seed: u64, scale: Real) -> Vec<V3> {
        let mut rng = SplitMix64::new(seed);
        (0..n)
            .map(|_| {
                V3::new(
                    rng.uniform() * scale,
                    rng.uniform() * scale,
                    rng.uniform() * scale * 0.3,
                )
            })
            .collect()
    }

    /// `nearest_distance` is the brute-force minimum, bit for bit: queries inside and far
    /// outside the set, on a flat set, with duplicates, and on a one-point grid.
    #[test]
    fn nearest_distance_equals_brute_force() {
        let brute = |pts: &[V3], q: V3| {
            pts.iter()
                .map(|&x| (x - q).norm2())
                .fold(Real::INFINITY, Real::min)
                .sqrt()
        };
        let mut flat = random_points(1500, 11, 1.0);
        for p in &mut flat {
            p.0[2] = 0.25;
        }
        let mut dup = random_points(500, 13, 0.2);
        dup.extend_from_within(..100);
        for (pts, cell) in [
            (random_points(3000, 7, 1.0), 0.05),
            (random_points(3000, 7, 1.0), 0.4),
            (flat, 0.03),
            (dup, 0.01),
            (vec![V3::new(0.3, -2.0, 5.0)], 1.0),
        ] {
            let g = Grid::build(&pts, cell);
            let far = random_points(30, 17, 1.0)
                .into_iter()
                .map(|q| q * 40.0 - V3::new(20.0, 20.0, 6.0));
            let queries = random_points(300, 19, 1.2).into_iter().chain(far);
            for q in queries.chain(pts.iter().copied().step_by(37)) {
                assert_eq!(
                    g.nearest_distance(q),
                    Some(brute(&pts, q)),
                    "{q:?} cell {cell}"
                );
            }
        }
        let g = Grid::build(&[], 0.1);
        assert_eq!(g.nearest_distance(V3::ZERO), None);
        let g = Grid::build(&[V3::ZERO], 0.1);
        assert_eq!(g.nearest_distance(V3::new(Real::NAN, 0.0, 0.0)), None);
    }

    #[test]
    fn radius_query_equals_brute_force() {
        let pts = random_points(3000, 7, 1.0);
        for cell in [0.03, 0.05, 0.2] {
            let g = Grid::build(&pts, cell);
            for (qi, &q) in pts.iter().enumerate().step_by(37) {
                for r in [0.02, 0.05, 0.11] {
                    let got = g.within(q, r);
                    let want: Vec<u32> = (0..pts.len())
                        .filter(|&j| (pts[j] - q).norm2() < r * r)
                        .map(|j| j as u32)
                        .collect();
                    assert_eq!(got, want, "query {qi} r {r} cell {cell}");
                }
            }
        }
    }

    #[test]
    fn listed_queries_equal_grid_queries_near_the_anchor() {
        let pts = random_points(3000, 5, 1.0);
        let g = Grid::build(&pts, 0.04);
        let mut list = Vec::new();
        for &a in pts.iter().step_by(41) {
            list.clear();
            g.sorted_within(a, 0.1, &mut list);
            for q in [
                a,
                a + V3::new(0.015, -0.01, 0.005),
                a + V3::new(0.0, 0.0, -0.02),
            ] {
                let (mut x, mut y) = (Vec::new(), Vec::new());
                g.for_each_within(q, 0.08, |j, d2| x.push((j, d2.to_bits())));
                g.for_each_listed(q, 0.08, &list, |j, d2| y.push((j, d2.to_bits())));
                assert_eq!(x, y);
            }
        }
    }

    #[test]
    fn collected_neighbours_equal_the_visited_ones_in_order() {
        let pts = random_points(3000, 9, 1.0);
        for cell in [0.03, 0.2] {
            let g = Grid::build(&pts, cell);
            let mut got = Vec::new();
            for &q in pts.iter().step_by(29) {
                for r in [0.02, 0.07] {
                    let mut want = Vec::new();
                    g.for_each_within(q, r, |j, d2| want.push((j as u32, d2)));
                    got.clear();
                    got.push((7, 7.0)); // appends after what is there
                    g.collect_within(q, r, &mut got);
                    assert_eq!(got[0], (7, 7.0));
                    assert_eq!(&got[1..], &want[..], "cell {cell} r {r}");
                }
            }
        }
    }

    #[test]
    fn sparse_points_bound_the_cell_count() {
        // Two clusters a million cells apart: the grid must coarsen rather than allocate 10^18 cells.
        let mut pts = random_points(100, 3, 0.01);
        pts.extend(
            random_points(100, 4, 0.01)
                .into_iter()
                .map(|p| p + V3::new(1e4, 1e4, 1e4)),
        );
        let g = Grid::build(&pts, 0.01);
        assert!(g.cell_size() > 0.01);
        let got = g.within(pts[150], 0.005);
        let want: Vec<u32> = (0..pts.len())
            .filter(|&j| (pts[j] - pts[150]).norm2() < 0.005 * 0.005)
            .map(|j| j as u32)
            .collect();
        assert_eq!(got, want);
    }

    #[test]
    fn nearest_matches_brute_force_and_skips_excluded() {
        let pts = random_points(500, 11, 1.0);
        let g = Grid::build(&pts, 0.05);
        for i in (0..pts.len()).step_by(13) {
            let (j, d) = g.nearest(pts[i], Some(i), 10.0).unwrap();
            let want = (0..pts.len())
                .filter(|&k| k != i)
                .map(|k| (pts[k] - pts[i]).norm())
                .fold(Real::MAX, Real::min);
            assert_ne!(j, i);
            assert!((d - want).abs() < 1e-15);
        }
        assert!(Grid::build(&[V3::ZERO], 0.1)
            .nearest(V3::ZERO, Some(0), 1.0)
            .is_none());
    }

    #[test]
    fn empty_and_non_finite_points_are_ignored() {
        let g = Grid::build(&[], 0.1);
        assert!(g.within(V3::ZERO, 1.0).is_empty());
        let g = Grid::build(&[V3::new(Real::NAN, 0.0, 0.0), V3::ZERO], 0.1);
        assert_eq!(g.within(V3::ZERO, 1.0), vec![1]);
    }
}
