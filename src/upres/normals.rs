//! Surface normals, thesis §2.3.4, Algorithm 2.1.
//!
//! Lines 1–5: start from the band gradient direction g_i, fit a weighted least-squares plane
//! to the λc neighbourhood in the frame [t¹, t², n] (height w = αu + βv + γ) and take its
//! normal. Lines 6–8: average the fitted normals over the λc neighbourhood and normalise.
//! Neighbourhoods may contain ghost points (their normals reflected, see [`super::ghost`]).

use rayon::prelude::*;

use crate::geom::V3;
use crate::math::Real;
use crate::spatial::Neighbours;

/// Solves the 3×3 system `m x = b` by Cramer's rule; `None` when it is (near) singular
/// relative to the scale of `m`. Hand-written on purpose: this runs per point per iteration,
/// and nalgebra's `Matrix3` LU costs ~5× as much per call (`examples/small_solvers.rs`).
pub fn solve3(m: [[Real; 3]; 3], b: [Real; 3]) -> Option<[Real; 3]> {
    let det = |m: &[[Real; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(&m);
    let scale = m.iter().flatten().map(|v| v.abs()).fold(0.0, Real::max);
    if !d.is_finite() || d.abs() <= 1e-12 * scale.powi(3) || scale == 0.0 {
        return None;
    }
    let mut x = [0.0; 3];
    for c in 0..3 {
        let mut mc = m;
        for r in 0..3 {
            mc[r][c] = b[r];
        }
        x[c] = det(&mc) / d;
    }
    Some(x)
}

/// Lines 1–5 of Algorithm 2.1 for the real points: `pos` is the extended set (reals first),
/// `init` the initial normal (band gradient) of each real point, `nbrs` rows of radius λc.
pub fn plane_fit(pos: &[V3], init: &[V3], nbrs: &Neighbours) -> Vec<V3> {
    (0..init.len())
        .into_par_iter()
        .map(|i| {
            let n = init[i];
            if n == V3::ZERO {
                return n;
            }
            let (t1, t2) = n.tangent_frame();
            let mut m = [[0.0; 3]; 3];
            let mut b = [0.0; 3];
            for (j, w) in nbrs.row(i) {
                let d = pos[j] - pos[i];
                let (u, v, h) = (d.dot(t1), d.dot(t2), d.dot(n));
                let row = [u, v, 1.0];
                for r in 0..3 {
                    for c in 0..3 {
                        m[r][c] += w * row[r] * row[c];
                    }
                    b[r] += w * row[r] * h;
                }
            }
            // The point itself lies on its own plane candidate (u = v = h = 0): include it
            // with the mean neighbour weight so small neighbourhoods stay well-posed.
            let k = nbrs.count(i).max(1) as Real;
            m[2][2] += 1.0 / k;
            match solve3(m, b) {
                Some([alpha, beta, _]) => (n - t1 * alpha - t2 * beta).normalized(),
                None => n,
            }
        })
        .collect()
}

/// Lines 6–8 of Algorithm 2.1: weighted average of `normals` (extended set) over each
/// real point's row, normalised; a point with no neighbours keeps its own normal.
pub fn average(normals: &[V3], nbrs: &Neighbours) -> Vec<V3> {
    (0..nbrs.len())
        .into_par_iter()
        .map(|i| {
            let mut s = V3::ZERO;
            for (j, w) in nbrs.row(i) {
                s += normals[j] * w;
            }
            let s = s.normalized();
            if s == V3::ZERO {
                normals[i]
            } else {
                s
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spatial::Grid;
    use crate::upres::kernel::surface_weights;

    #[test]
    fn tilted_plane_normal_is_recovered_from_a_wrong_initial_guess() {
        let n_true = V3::new(0.2, -0.3, 1.0).normalized();
        let (a, b) = n_true.tangent_frame();
        let mut pts = Vec::new();
        for i in -6..=6 {
            for j in -6..=6 {
                let jitter = ((i * 7 + j * 13) as Real).sin() * 0.02;
                pts.push(a * (i as Real * 0.1 + jitter) + b * (j as Real * 0.1 - jitter));
            }
        }
        let g = Grid::build(&pts, 0.35);
        let nb = surface_weights(&g, 0.35);
        let guess = vec![V3::new(0.0, 0.0, 1.0); pts.len()];
        let fit = plane_fit(&pts, &guess, &nb);
        let avg = average(&fit, &nb);
        for i in 0..pts.len() {
            assert!((fit[i] - n_true).norm() < 1e-12);
            assert!((avg[i] - n_true).norm() < 1e-12);
        }
    }

    #[test]
    fn sphere_normals_point_radially() {
        let pts = crate::upres::init::fibonacci_sphere(2000);
        let g = Grid::build(&pts, 0.2);
        let nb = surface_weights(&g, 0.2);
        let guess: Vec<V3> = pts
            .iter()
            .map(|p| (*p + V3::new(0.1, 0.0, 0.0)).normalized())
            .collect();
        let n = average(&plane_fit(&pts, &guess, &nb), &nb);
        let worst = pts
            .iter()
            .zip(&n)
            .map(|(p, n)| (*p - *n).norm())
            .fold(0.0, Real::max);
        // The plane fit at radius 0.2 on a unit sphere is biased by O(r²) only.
        assert!(worst < 0.02, "worst normal error {worst}");
    }
}
