//! Two surface point sets compared: how much of a reference surface a result
//! covers, and how far each set lies from the other's surface. Speed claims against
//! mantaflow's surface-turbulence plugin are made at equal quality by these numbers
//! (docs/BENCHMARKS.md): coverage ≥ 98 % and mean point-to-plane distance ≤ 0.08λc.
//!
//! - **Coverage**: the fraction of the reference's points that have one of ours within
//!   `radius` (0.5λc by default); **precision** the same the other way round.
//! - **Point-to-plane distance** from a point `p` to a set `S`: take `p`'s nearest point of
//!   `S`, fit a plane to the points of `S` within `plane_radius` of it (centroid and the
//!   covariance's smallest eigenvector), and measure `|(p − centroid)·n|`. Points with no
//!   point of `S` within `plane_radius` are left out of the mean (coverage counts them).
//!   Neither set needs normals, so the plugin's position-only files compare as they are.

use rayon::prelude::*;
use serde::Serialize;

use crate::geom::V3;
use crate::math::Real;
use crate::spatial::Grid;

/// The comparison of a surface (`ours`) with a reference, distances in units of `unit`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Comparison {
    pub points: usize,
    pub reference_points: usize,
    /// Fraction of the reference's points with a point of ours within the radius.
    pub coverage: Real,
    /// Fraction of our points with a reference point within the radius.
    pub precision: Real,
    /// Mean point-to-plane distance of our points to the reference surface.
    pub to_reference: Real,
    /// Mean point-to-plane distance of the reference's points to our surface.
    pub from_reference: Real,
}

/// Compares `ours` with `reference` (see the module docs): coverage within `radius`,
/// point-to-plane distances over planes fitted within `plane_radius`, both divided by `unit`.
pub fn compare(
    ours: &[V3],
    reference: &[V3],
    radius: Real,
    plane_radius: Real,
    unit: Real,
) -> Comparison {
    let (ga, gb) = (
        Grid::build(ours, plane_radius),
        Grid::build(reference, plane_radius),
    );
    let covered = |g: &Grid, pts: &[V3]| -> Real {
        if pts.is_empty() {
            return 0.0;
        }
        let n = pts
            .par_iter()
            .filter(|&&p| g.nearest(p, None, radius).is_some())
            .count();
        n as Real / pts.len() as Real
    };
    Comparison {
        points: ours.len(),
        reference_points: reference.len(),
        coverage: covered(&ga, reference),
        precision: covered(&gb, ours),
        to_reference: mean_plane_distance(ours, &gb, plane_radius) / unit,
        from_reference: mean_plane_distance(reference, &ga, plane_radius) / unit,
    }
}

/// Mean of [`plane_distance`] over the points of `from` that have a neighbour in `to`.
fn mean_plane_distance(from: &[V3], to: &Grid, plane_radius: Real) -> Real {
    let (sum, n) = from
        .par_iter()
        .filter_map(|&p| plane_distance(p, to, plane_radius))
        .map(|d| (d, 1usize))
        .reduce(|| (0.0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    if n == 0 {
        Real::NAN
    } else {
        sum / n as Real
    }
}

/// Distance from `p` to the plane fitted to the points of `to` within `plane_radius` of
/// `p`'s nearest point there; `None` when none is that close.
pub fn plane_distance(p: V3, to: &Grid, plane_radius: Real) -> Option<Real> {
    let (q, _) = to.nearest(p, None, plane_radius)?;
    let pts = to.points();
    let q = pts[q];
    let mut near = Vec::new();
    to.for_each_within(q, plane_radius, |j, _| near.push(pts[j]));
    if near.len() < 3 {
        return Some((p - q).norm());
    }
    let c = near.iter().fold(V3::ZERO, |s, &x| s + x) * (1.0 / near.len() as Real);
    let mut cov = [[0.0; 3]; 3];
    for &x in &near {
        let d = x - c;
        for (i, row) in cov.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v += d[i] * d[j];
            }
        }
    }
    Some((p - c).dot(smallest_eigenvector(cov)).abs())
}

/// The unit eigenvector of the smallest eigenvalue of a symmetric 3×3 matrix: eigenvalues
/// by the trigonometric closed form, the vector as the longest cross product of two rows
/// of `A − λI` (which spans its null space).
fn smallest_eigenvector(a: [[Real; 3]; 3]) -> V3 {
    let p1 = a[0][1].powi(2) + a[0][2].powi(2) + a[1][2].powi(2);
    let q = (a[0][0] + a[1][1] + a[2][2]) / 3.0;
    let p2 = (a[0][0] - q).powi(2) + (a[1][1] - q).powi(2) + (a[2][2] - q).powi(2) + 2.0 * p1;
    let p = (p2 / 6.0).sqrt();
    if p.is_nan() || p <= 0.0 {
        return V3::new(0.0, 0.0, 1.0); // a multiple of the identity: any direction
    }
    let b = |i: usize, j: usize| (a[i][j] - if i == j { q } else { 0.0 }) / p;
    let det = b(0, 0) * (b(1, 1) * b(2, 2) - b(1, 2) * b(2, 1))
        - b(0, 1) * (b(1, 0) * b(2, 2) - b(1, 2) * b(2, 0))
        + b(0, 2) * (b(1, 0) * b(2, 1) - b(1, 1) * b(2, 0));
    let phi = (det / 2.0).clamp(-1.0, 1.0).acos() / 3.0;
    // The three eigenvalues are q + 2p·cos(φ + 2πk/3); k = 1 gives the smallest.
    let lambda = q + 2.0 * p * (phi + 2.0 * std::f64::consts::PI / 3.0).cos();
    let row = |i: usize| {
        V3::new(
            a[i][0] - if i == 0 { lambda } else { 0.0 },
            a[i][1] - if i == 1 { lambda } else { 0.0 },
            a[i][2] - if i == 2 { lambda } else { 0.0 },
        )
    };
    let (r0, r1, r2) = (row(0), row(1), row(2));
    let best = [r0.cross(r1), r0.cross(r2), r1.cross(r2)]
        .into_iter()
        .max_by(|x, y| x.norm2().total_cmp(&y.norm2()))
        .expect("three candidates");
    if best.norm2() > 0.0 {
        best.normalized()
    } else {
        // Two equal smallest eigenvalues (a line of points): any vector normal to it.
        let axis = [r0, r1, r2]
            .into_iter()
            .max_by(|x, y| x.norm2().total_cmp(&y.norm2()))
            .expect("three rows");
        axis.normalized()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::SplitMix64;

    fn plane(n: usize, z: impl Fn(Real, Real) -> Real, seed: u64) -> Vec<V3> {
        let mut r = SplitMix64::new(seed);
        (0..n)
            .map(|_| {
                let (x, y) = (r.uniform(), r.uniform());
                V3::new(x, y, z(x, y))
            })
            .collect()
    }

    #[test]
    fn smallest_eigenvector_of_known_matrices() {
        let d = smallest_eigenvector([[3.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 2.0]]);
        assert!(
            (d.dot(V3::new(0.0, 1.0, 0.0)).abs() - 1.0).abs() < 1e-12,
            "{d:?}"
        );
        // A rotated diagonal matrix: R diag(5, 4, 0.5) Rᵀ with R about z by 30°.
        let (c, s) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
        let r = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]];
        let l = [5.0, 0.5, 4.0];
        let mut a = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                a[i][j] = (0..3).map(|k| r[i][k] * l[k] * r[j][k]).sum();
            }
        }
        let v = smallest_eigenvector(a);
        assert!(
            (v.dot(V3::new(-s, c, 0.0)).abs() - 1.0).abs() < 1e-12,
            "{v:?}"
        );
    }

    #[test]
    fn a_shifted_plane_is_at_its_offset_and_fully_covered() {
        let a = plane(4000, |_, _| 0.0, 1);
        let b = plane(4000, |_, _| 0.01, 2);
        let c = compare(&a, &b, 0.05, 0.05, 0.1);
        assert_eq!(c.coverage, 1.0);
        assert_eq!(c.precision, 1.0);
        // Point-to-plane: exactly the offset (0.01 = 0.1 units), whatever the sampling.
        assert!((c.to_reference - 0.1).abs() < 1e-9, "{c:?}");
        assert!((c.from_reference - 0.1).abs() < 1e-9, "{c:?}");
    }

    #[test]
    fn a_tilted_plane_measures_the_normal_distance_not_the_point_distance() {
        // z = 0.5x against z = 0.5x + 0.02: normal distance 0.02/√1.25.
        let a = plane(5000, |x, _| 0.5 * x, 3);
        let b = plane(5000, |x, _| 0.5 * x + 0.02, 4);
        let c = compare(&a, &b, 0.05, 0.05, 1.0);
        let want = 0.02 / 1.25f64.sqrt();
        assert!((c.to_reference - want).abs() < 1e-9, "{c:?} vs {want}");
    }

    #[test]
    fn half_a_reference_uncovered_is_half_coverage() {
        let b = plane(4000, |_, _| 0.0, 5);
        let a: Vec<V3> = b.iter().copied().filter(|p| p.x() < 0.5).collect();
        let c = compare(&a, &b, 0.02, 0.05, 1.0);
        let left = b.iter().filter(|p| p.x() < 0.5).count() as Real / b.len() as Real;
        // Covered: the left half, plus a strip of width ≤ 0.02 beyond it.
        assert!(c.coverage >= left && c.coverage < left + 0.03, "{c:?}");
        assert_eq!(c.precision, 1.0);
        assert!(c.to_reference < 1e-12);
    }
}
