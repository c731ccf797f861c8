//! Surface regularisation along the normal and the tangents, thesis §2.3.4, Eqs. 2.10–2.12.
//!
//! Normal step (Eqs. 2.10–2.11): for each neighbour j, `n_j*` is n_j projected onto the
//! plane Π_ij spanned by n_i and x_j − x_i, normalised, and
//! `proj_ij = n_i · ((n_i + n_j*)·(x_j − x_i)) / (2 n_i·(n_i + n_j*))` moves x_i onto the circle
//! through both points orthogonal to both normals; x_i moves by `factor · Σ_j W_i^{λc}(x_j) proj_ij`.
//! Clarification: the thesis prints `(x_i − x_j)` in Eq. 2.10. With two points on parallel
//! normals, one lifted by δ, the circle degenerates to the mid-plane and x_i must move by
//! −δ/2 along n_i; only `(x_j − x_i)` does that (the unit test below checks it; on a sphere
//! with radial normals both signs give 0). `factor` is 1 in the paper; the reference
//! implementation damps it to 0.75.
//!
//! Tangent step (Eq. 2.12, read as moving *away* from the neighbours: the sign that spreads points out, which the printed equation leaves ambiguous):
//! `x_i ← x_i + s·λf Σ_j W_i^{λf}(x_j) TN_i(x_i − x_j)`, TN_i the projection onto the tangent
//! plane of i followed by normalisation; s = 0.5 in the paper (0.25 in the reference).
//!
//! Both steps are Jacobi-style: every displacement is computed from the same positions,
//! then applied, so the result does not depend on evaluation order or thread count.

use crate::geom::V3;
use crate::spatial::Neighbours;

/// Eq. 2.10 for one pair (returns zero for degenerate pairs).
pub fn circle_projection(xi: V3, ni: V3, xj: V3, nj: V3) -> V3 {
    let e = xj - xi;
    let m = ni.cross(e);
    let mn = m.norm();
    let nj_star = if mn > 1e-12 * e.norm().max(1e-300) {
        let m = m * (1.0 / mn);
        (nj - m * nj.dot(m)).normalized()
    } else {
        nj
    };
    let s = ni + nj_star;
    let den = 2.0 * ni.dot(s);
    if den.abs() < 1e-6 {
        return V3::ZERO;
    }
    ni * (s.dot(e) / den)
}

/// Displacement of real point `i` for the normal step (Eq. 2.11, before the factor);
/// `pos`/`normals` are the extended set, `nbrs` rows of radius λc.
pub fn normal_displacement(i: usize, pos: &[V3], normals: &[V3], nbrs: &Neighbours) -> V3 {
    let mut d = V3::ZERO;
    for (j, w) in nbrs.row(i) {
        d += circle_projection(pos[i], normals[i], pos[j], normals[j]) * w;
    }
    d
}

/// The weighted sum `Σ_j W_i(x_j) TN_i(x_i − x_j)` of Eq. 2.12 for real point `i`: the
/// direction away from the neighbours, of length ≤ 1 (zero without neighbours).
pub fn tangent_push_at(i: usize, pos: &[V3], normals: &[V3], nbrs: &Neighbours) -> V3 {
    let n = normals[i];
    let mut d = V3::ZERO;
    for (j, w) in nbrs.row(i) {
        let e = pos[i] - pos[j];
        d += (e - n * e.dot(n)).normalized() * w;
    }
    d
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Real;

    #[test]
    fn normal_step_moves_a_lifted_point_halfway_back_to_its_neighbour_plane() {
        let n = V3::new(0.0, 0.0, 1.0);
        let d = circle_projection(V3::new(0.0, 0.0, 0.1), n, V3::new(0.5, 0.0, 0.0), n);
        assert!((d - V3::new(0.0, 0.0, -0.05)).norm() < 1e-15, "{d:?}");
    }

    #[test]
    fn normal_step_leaves_points_on_a_sphere_in_place() {
        let r = 2.0;
        let xi = V3::new(0.0, 0.0, r);
        for (t, p) in [(0.3, 0.0), (0.5, 1.0), (0.2, 2.5)] {
            let nj = V3::new(
                (t as Real).sin() * (p as Real).cos(),
                (t as Real).sin() * (p as Real).sin(),
                (t as Real).cos(),
            );
            let d = circle_projection(xi, V3::new(0.0, 0.0, 1.0), nj * r, nj);
            assert!(d.norm() < 1e-14, "{d:?}");
        }
    }

    #[test]
    fn tangent_push_points_away_from_a_one_sided_neighbourhood() {
        let pos = [V3::ZERO, V3::new(0.1, 0.0, 0.03), V3::new(0.1, 0.05, -0.02)];
        let normals = [V3::new(0.0, 0.0, 1.0); 3];
        let nb = Neighbours::from_rows(vec![vec![(1, 0.5), (2, 0.5)]]);
        let t = [tangent_push_at(0, &pos, &normals, &nb)];
        assert!(t[0].x() < -0.9 && t[0].z() == 0.0 && t[0].norm() <= 1.0);
    }
}
