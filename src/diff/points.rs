//! Point-set distances for `iterfx diff`: counts, the symmetric Chamfer and Hausdorff
//! distances, and per-attribute RMS differences of particles matched by id.
//!
//! With d(p, S) = min over q ∈ S of |p − q| (Euclidean), the directed distances from A to B
//! are their mean, m(A→B) = (1/|A|) Σ_{a∈A} d(a, B), and their maximum,
//! h(A→B) = max_{a∈A} d(a, B). Then
//!
//! - Chamfer C(A, B) = ½ (m(A→B) + m(B→A)) — the mean of the two directed mean distances
//!   (not squared, so that it is a length like the Hausdorff distance);
//! - Hausdorff H(A, B) = max(h(A→B), h(B→A)).
//!
//! Both are 0 for equal sets and ∞ when exactly one set is empty. A set shifted by a vector
//! of length d shorter than half its particle spacing has C = H = d; one extra particle at
//! distance D from the rest gives H = D.
//!
//! Nearest neighbours come from [`crate::spatial::Grid::nearest_distance`] on a grid of
//! about two points per cell (O(1) cells per query inside the set; a query far outside it
//! scans the facing side of the grid, never every point). Per-point distances are computed
//! in parallel and summed in a fixed order ([`crate::math::det_sum`]), so the
//! numbers do not depend on the thread count.

use std::collections::HashMap;

use rayon::prelude::*;

use crate::geom::V3;
use crate::io::particles::ParticleFrame;
use crate::math::{det_sum, Real};
use crate::spatial::Grid;

/// The comparison of two particle frames. Lengths are in `--lambda` units when one is
/// given (divided by it), else in the files' own units.
#[derive(Clone, Debug, PartialEq)]
pub struct PointMetrics {
    pub count_a: usize,
    pub count_b: usize,
    /// m(A→B), m(B→A), h(A→B), h(B→A) (see the module docs).
    pub mean_ab: Real,
    pub mean_ba: Real,
    pub max_ab: Real,
    pub max_ba: Real,
    /// Per-id comparison, when both frames have ids.
    pub by_id: Option<IdMatch>,
    /// Attributes present in one frame only (`"velocity only in A"`, `"ids only in B"`):
    /// differences whatever the tolerances.
    pub one_sided: Vec<String>,
}

impl PointMetrics {
    /// |count A − count B|.
    pub fn count_difference(&self) -> usize {
        self.count_a.abs_diff(self.count_b)
    }

    /// Symmetric Chamfer distance C(A, B).
    pub fn chamfer(&self) -> Real {
        0.5 * (self.mean_ab + self.mean_ba)
    }

    /// Symmetric Hausdorff distance H(A, B).
    pub fn hausdorff(&self) -> Real {
        self.max_ab.max(self.max_ba)
    }
}

/// Particles matched by id across the two frames.
#[derive(Clone, Debug, PartialEq)]
pub struct IdMatch {
    /// Ids present in both.
    pub matched: usize,
    /// Ids in A not in B, and in B not in A.
    pub only_a: usize,
    pub only_b: usize,
    /// `(attribute, RMS of |x_A − x_B| over matched ids)`: `position` (λ units with
    /// `--lambda`) and, when both frames have them, `velocity` and `age`. Empty when ids repeat within
    /// a frame (no matching is then possible; see `note`).
    pub rms: Vec<(&'static str, Real)>,
    /// Why no per-id comparison was made, if it was not.
    pub note: Option<String>,
}

/// Compares two frames; `lambda` (> 0) divides every length.
pub fn compare(a: &ParticleFrame, b: &ParticleFrame, lambda: Option<Real>) -> PointMetrics {
    let scale = 1.0 / lambda.unwrap_or(1.0);
    let pa: Vec<V3> = a.positions.iter().map(|&p| V3(p)).collect();
    let pb: Vec<V3> = b.positions.iter().map(|&p| V3(p)).collect();
    let (mean_ab, max_ab) = directed(&pa, &pb);
    let (mean_ba, max_ba) = directed(&pb, &pa);
    let mut one_sided = Vec::new();
    for (what, in_a, in_b) in [
        ("velocity", a.velocities.is_some(), b.velocities.is_some()),
        ("ids", a.ids.is_some(), b.ids.is_some()),
    ] {
        if in_a != in_b {
            let side = if in_a { "A" } else { "B" };
            one_sided.push(format!("{what} only in {side}"));
        }
    }
    let by_id = match (&a.ids, &b.ids) {
        (Some(ia), Some(ib)) => Some(match_ids(a, ia, b, ib, scale)),
        _ => None,
    };
    PointMetrics {
        count_a: a.len(),
        count_b: b.len(),
        mean_ab: mean_ab * scale,
        mean_ba: mean_ba * scale,
        max_ab: max_ab * scale,
        max_ba: max_ba * scale,
        by_id,
        one_sided,
    }
}

/// (m(A→B), h(A→B)): 0 for an empty A, ∞ for an empty B under a non-empty A.
pub fn directed(a: &[V3], b: &[V3]) -> (Real, Real) {
    if a.is_empty() {
        return (0.0, 0.0);
    }
    if b.is_empty() {
        return (Real::INFINITY, Real::INFINITY);
    }
    let grid = Grid::build(b, cell_for(b));
    let d: Vec<Real> = a
        .par_iter()
        .with_min_len(1024)
        .map(|&p| grid.nearest_distance(p).unwrap_or(Real::INFINITY))
        .collect();
    let mean = det_sum(d.len(), |i| d[i]) / d.len() as Real;
    let max = d.iter().copied().fold(0.0, Real::max);
    (mean, max)
}

/// A cell edge for about two points per cell: from the extent of the axes the points
/// spread along (a flat set gets square cells in its plane), 1 for a single point.
fn cell_for(points: &[V3]) -> Real {
    let far = V3::new(Real::MAX, Real::MAX, Real::MAX);
    let (lo, hi) = points
        .iter()
        .filter(|p| p.is_finite())
        .fold((far, -far), |(l, h), &p| (l.min(p), h.max(p)));
    let ext = [0, 1, 2].map(|a| (hi[a] - lo[a]).max(0.0));
    let top = ext.iter().copied().fold(0.0, Real::max);
    let spread: Vec<Real> = ext.into_iter().filter(|&e| e > 1e-9 * top).collect();
    if spread.is_empty() {
        return 1.0;
    }
    let volume: Real = spread.iter().product();
    let cell = (2.0 * volume / points.len() as Real).powf(1.0 / spread.len() as Real);
    if cell.is_finite() && cell > 0.0 {
        cell
    } else {
        top.max(1.0)
    }
}

fn match_ids(a: &ParticleFrame, ia: &[u64], b: &ParticleFrame, ib: &[u64], scale: Real) -> IdMatch {
    let index = |ids: &[u64]| -> Option<HashMap<u64, usize>> {
        let mut m = HashMap::with_capacity(ids.len());
        ids.iter()
            .enumerate()
            .all(|(i, &id)| m.insert(id, i).is_none())
            .then_some(m)
    };
    let (Some(map_a), Some(map_b)) = (index(ia), index(ib)) else {
        let side = if index(ia).is_none() { "A" } else { "B" };
        return IdMatch {
            matched: 0,
            only_a: 0,
            only_b: 0,
            rms: Vec::new(),
            note: Some(format!("ids repeat in {side}: no per-id comparison")),
        };
    };
    // Pairs in A's order (a fixed order, whatever the hash map's).
    let pairs: Vec<(usize, usize)> = ia
        .iter()
        .enumerate()
        .filter_map(|(i, id)| map_b.get(id).map(|&j| (i, j)))
        .collect();
    let only_a = ia.len() - pairs.len();
    let only_b = ib.iter().filter(|id| !map_a.contains_key(id)).count();
    // RMS over the matched pairs of the distance whose square `d2(i, j)` gives.
    let rms_of = |d2: &(dyn Fn(usize, usize) -> Real + Sync)| -> Real {
        if pairs.is_empty() {
            return 0.0;
        }
        let sum = det_sum(pairs.len(), |k| d2(pairs[k].0, pairs[k].1));
        (sum / pairs.len() as Real).sqrt()
    };
    let (pa, pb) = (&a.positions, &b.positions);
    let mut rms = vec![(
        "position",
        rms_of(&|i, j| (V3(pa[i]) - V3(pb[j])).norm2()) * scale,
    )];
    if let (Some(va), Some(vb)) = (&a.velocities, &b.velocities) {
        rms.push(("velocity", rms_of(&|i, j| (V3(va[i]) - V3(vb[j])).norm2())));
    }
    if let (Some(aa), Some(ab)) = (&a.ages, &b.ages) {
        rms.push(("age", rms_of(&|i, j| (aa[i] - ab[j]).powi(2))));
    }
    IdMatch {
        matched: pairs.len(),
        only_a,
        only_b,
        rms,
        note: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::SplitMix64;

    /// A jittered lattice of `n³` points with spacing `h` (jitter ±h/4), ids 0.., velocities.
    fn lattice(n: usize, h: Real, seed: u64) -> ParticleFrame {
        let mut rng = SplitMix64::new(seed);
        let mut positions = Vec::new();
        for i in 0..n * n * n {
            let c = [i % n, (i / n) % n, i / (n * n)];
            positions.push(c.map(|k| (k as Real + 0.5 * (rng.uniform() - 0.5)) * h));
        }
        let velocities = positions.iter().map(|p| [p[1], -p[0], 0.5]).collect();
        ParticleFrame {
            ids: Some((0..positions.len() as u64).collect()),
            positions,
            velocities: Some(velocities),
            ages: None,
        }
    }

    /// Ages matched by id: their RMS difference is reported (an offset of 0.25 everywhere
    /// gives 0.25), ages on one side only give no `age` entry.
    #[test]
    fn ages_are_compared_by_id() {
        let mut a = lattice(3, 0.5, 5);
        let n = a.len();
        a.ages = Some((0..n).map(|i| 0.5 * i as Real).collect());
        let mut b = a.clone();
        b.ages = Some((0..n).map(|i| 0.5 * i as Real + 0.25).collect());
        let id = compare(&a, &b, None).by_id.unwrap();
        assert_eq!(
            id.rms,
            vec![("position", 0.0), ("velocity", 0.0), ("age", 0.25)]
        );
        // One changed age among n: RMS = |Δ| / √n.
        let mut c = a.clone();
        c.ages.as_mut().unwrap()[4] += 3.0;
        let rms = compare(&a, &c, None).by_id.unwrap().rms;
        assert!(
            (rms[2].1 - 3.0 / (n as Real).sqrt()).abs() < 1e-12,
            "{rms:?}"
        );
        b.ages = None;
        let m = compare(&a, &b, None);
        assert_eq!(
            m.by_id.unwrap().rms,
            vec![("position", 0.0), ("velocity", 0.0)]
        );
        assert!(m.one_sided.is_empty(), "{:?}", m.one_sided);
    }

    #[test]
    fn equal_sets_are_at_distance_zero() {
        let a = lattice(8, 0.1, 1);
        let m = compare(&a, &a, None);
        assert_eq!((m.count_a, m.count_b, m.count_difference()), (512, 512, 0));
        assert_eq!((m.chamfer(), m.hausdorff()), (0.0, 0.0));
        let id = m.by_id.unwrap();
        assert_eq!((id.matched, id.only_a, id.only_b), (512, 0, 0));
        assert_eq!(id.rms, vec![("position", 0.0), ("velocity", 0.0)]);
        assert!(m.one_sided.is_empty());
    }

    /// A shift by d (well under half the spacing) moves every nearest neighbour to the
    /// shifted copy: C = H = d, and the per-id position RMS is d too.
    #[test]
    fn shift_gives_chamfer_and_hausdorff_equal_to_the_shift() {
        let h = 0.1;
        let a = lattice(10, h, 2);
        let d = 0.004;
        let mut b = a.clone();
        let dir = V3::new(1.0, 2.0, 2.0).normalized();
        for p in &mut b.positions {
            *p = (V3(*p) + dir * d).0;
        }
        let m = compare(&a, &b, None);
        assert!((m.chamfer() - d).abs() < 1e-12, "{}", m.chamfer());
        assert!((m.hausdorff() - d).abs() < 1e-12, "{}", m.hausdorff());
        let rms = &m.by_id.as_ref().unwrap().rms;
        assert!((rms[0].1 - d).abs() < 1e-12, "{rms:?}");
        assert_eq!(rms[1], ("velocity", 0.0));
        // In λ units: divided by λ.
        let m = compare(&a, &b, Some(0.5 * h));
        assert!((m.chamfer() - d / (0.5 * h)).abs() < 1e-10);
        assert!((m.hausdorff() - d / (0.5 * h)).abs() < 1e-10);
    }

    /// One extra point at distance D from every other: h(B→A) = D, m(B→A) = D/(n+1),
    /// m(A→B) = h(A→B) = 0.
    #[test]
    fn one_extra_point_gives_hausdorff_its_distance() {
        let a = lattice(6, 0.1, 3);
        let n = a.len();
        let mut b = a.clone();
        // The farthest corner point is at most (5 + 0.25)·0.1 per axis; put the extra one
        // 2.0 beyond the corner lattice point's own position along +x.
        let corner = (0..n)
            .max_by(|&i, &j| a.positions[i][0].total_cmp(&a.positions[j][0]))
            .unwrap();
        let mut extra = a.positions[corner];
        extra[0] += 2.0;
        b.positions.push(extra);
        b.velocities.as_mut().unwrap().push([0.0; 3]);
        b.ids.as_mut().unwrap().push(n as u64);
        let m = compare(&a, &b, None);
        assert_eq!(m.count_difference(), 1);
        assert_eq!((m.mean_ab, m.max_ab), (0.0, 0.0));
        assert_eq!(m.max_ba, 2.0);
        assert_eq!(m.hausdorff(), 2.0);
        assert!((m.mean_ba - 2.0 / (n + 1) as Real).abs() < 1e-15);
        assert!((m.chamfer() - 1.0 / (n + 1) as Real).abs() < 1e-15);
        let id = m.by_id.unwrap();
        assert_eq!((id.matched, id.only_a, id.only_b), (n, 0, 1));
    }

    #[test]
    fn empty_sets_and_one_sided_attributes() {
        let e = ParticleFrame::default();
        let m = compare(&e, &e, None);
        assert_eq!((m.chamfer(), m.hausdorff()), (0.0, 0.0));
        let a = lattice(3, 0.1, 4);
        let m = compare(&a, &e, None);
        assert_eq!(m.chamfer(), Real::INFINITY);
        assert_eq!(m.hausdorff(), Real::INFINITY);
        assert_eq!(m.one_sided, ["velocity only in A", "ids only in A"]);
        assert!(m.by_id.is_none());
    }

    #[test]
    fn repeated_ids_are_not_matched() {
        let a = lattice(3, 0.1, 5);
        let mut b = a.clone();
        b.ids.as_mut().unwrap()[1] = 0;
        let id = compare(&a, &b, None).by_id.unwrap();
        assert!(id.rms.is_empty());
        assert_eq!(
            id.note.as_deref(),
            Some("ids repeat in B: no per-id comparison")
        );
    }

    /// The same numbers on 1 and 3 threads.
    #[test]
    fn thread_count_does_not_change_the_numbers() {
        let a = lattice(12, 0.1, 6);
        let b = lattice(12, 0.1, 7);
        let on = |t: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap()
                .install(|| compare(&a, &b, Some(0.05)))
        };
        let (m1, m3) = (on(1), on(3));
        assert_eq!(m1, m3);
        assert!(m1.chamfer() > 0.0);
    }
}
