//! Test point sets for the surface operators of §2.4 (curvature, Laplacians, waves):
//! jittered hexagonal and square patches, Fibonacci spheres, a sampled thin sheet
//! (the Appendix 2.7 geometry), and periodic patches whose neighbourhoods see mirrored
//! copies of the patch (ghost points as in §2.3.5, so wave tests have no boundary).

use crate::geom::V3;
use crate::math::{Real, SplitMix64};
use crate::spatial::{Grid, Neighbours};
use crate::upres::kernel;

/// Jitter from the crate's seeded generator.
pub(crate) trait Jitter {
    /// Uniform in [−a, a).
    fn sym(&mut self, a: Real) -> Real;
}

impl Jitter for SplitMix64 {
    fn sym(&mut self, a: Real) -> Real {
        a * (2.0 * self.uniform() - 1.0)
    }
}

/// `nx × ny` points of a hexagonal lattice of spacing `a` in the plane z = 0, each moved by
/// a uniform jitter in [−jitter, jitter)² (absolute units). Rows are `a·√3/2` apart, so with
/// `ny` even the pattern repeats with periods `nx·a` and `ny·a·√3/2`.
pub(crate) fn hex_patch(nx: usize, ny: usize, a: Real, jitter: Real, seed: u64) -> Vec<V3> {
    let mut rng = SplitMix64::new(seed);
    let dy = a * (3.0 as Real).sqrt() / 2.0;
    let mut pts = Vec::with_capacity(nx * ny);
    for j in 0..ny {
        for i in 0..nx {
            let x = (i as Real + 0.5 * (j % 2) as Real) * a + rng.sym(jitter);
            let y = j as Real * dy + rng.sym(jitter);
            pts.push(V3::new(x, y, 0.0));
        }
    }
    pts
}

/// Row spacing of [`hex_patch`].
pub(crate) fn hex_row(a: Real) -> Real {
    a * (3.0 as Real).sqrt() / 2.0
}

/// `nx × ny` points of a square lattice of spacing `a` in z = 0, jittered like [`hex_patch`];
/// point `(i, j)` is at index `j·nx + i`.
pub(crate) fn square_patch(nx: usize, ny: usize, a: Real, jitter: Real, seed: u64) -> Vec<V3> {
    let mut rng = SplitMix64::new(seed);
    let mut pts = Vec::with_capacity(nx * ny);
    for j in 0..ny {
        for i in 0..nx {
            pts.push(V3::new(
                i as Real * a + rng.sym(jitter),
                j as Real * a + rng.sym(jitter),
                0.0,
            ));
        }
    }
    pts
}

/// `n` points of the Fibonacci (golden-angle) spiral on the sphere of `radius` about the
/// origin; its exact outward normals are `p / radius`.
pub(crate) fn fibonacci_sphere(n: usize, radius: Real) -> Vec<V3> {
    let golden = std::f64::consts::PI * (3.0 - (5.0 as Real).sqrt());
    (0..n)
        .map(|k| {
            let z = 1.0 - (2.0 * k as Real + 1.0) / n as Real;
            let r = (1.0 - z * z).max(0.0).sqrt();
            let phi = golden * k as Real;
            V3::new(r * phi.cos(), r * phi.sin(), z) * radius
        })
        .collect()
}

/// The thin sheet of Appendix 2.7 with radius `lc`: the half cylinder `y ≥ 0, y² + z² = lc²`
/// (axis x) continued by the planes `z = ±lc, y ≤ 0` down to `y = −plane_depth`, for
/// `|x| ≤ half_len`. The profile is sampled by arc length (the surface is developable, so a
/// lattice in (x, arc length) has uniform area density) with spacing `h` and jitter
/// `jitter·h`. Returns points and exact outward normals; the ridge `(x, lc, 0)` is the
/// Appendix evaluation point.
pub(crate) fn thin_sheet(
    lc: Real,
    half_len: Real,
    plane_depth: Real,
    h: Real,
    jitter: Real,
    seed: u64,
) -> (Vec<V3>, Vec<V3>) {
    use std::f64::consts::PI;
    let mut rng = SplitMix64::new(seed);
    let arc = PI * lc;
    let total = 2.0 * plane_depth + arc;
    let ns = (total / h).round() as usize;
    let hs = total / ns as Real;
    let nx = (2.0 * half_len / h).round() as usize;
    let hx = 2.0 * half_len / nx as Real;
    let mut pts = Vec::new();
    let mut nrm = Vec::new();
    for a in 0..=nx {
        for b in 0..=ns {
            let x = -half_len + a as Real * hx + rng.sym(jitter * hx);
            let s = (b as Real * hs + rng.sym(jitter * hs)).clamp(0.0, total);
            // Profile: plane z = −lc going up, the arc over the top, plane z = +lc going down.
            let (p, n) = if s < plane_depth {
                (V3::new(x, -plane_depth + s, -lc), V3::new(0.0, 0.0, -1.0))
            } else if s < plane_depth + arc {
                // Angle from −z through +y to +z.
                let t = (s - plane_depth) / lc - PI / 2.0;
                let n = V3::new(0.0, t.cos(), t.sin());
                (V3::new(x, 0.0, 0.0) + n * lc, n)
            } else {
                let u = s - plane_depth - arc;
                (V3::new(x, -u, lc), V3::new(0.0, 0.0, 1.0))
            };
            pts.push(p);
            nrm.push(n);
        }
    }
    (pts, nrm)
}

/// A planar patch repeated periodically in x and y: `pos` holds the patch (indices `0..n`)
/// and its 8 translated copies, and `nbrs` has one row per patch point (weights `W^δ`,
/// Eqs. 2.1–2.3, over patch points and copies). Wave values are copied onto the copies each
/// step ([`Periodic::tile`]), the ghost-point treatment of §2.3.5, so the patch behaves as a
/// torus. Needs both periods ≥ 2δ.
pub(crate) struct Periodic {
    pub(crate) pos: Vec<V3>,
    pub(crate) normals: Vec<V3>,
    pub(crate) n: usize,
    pub(crate) nbrs: Neighbours,
}

impl Periodic {
    pub(crate) fn new(patch: &[V3], px: Real, py: Real, delta: Real) -> Self {
        assert!(px >= 2.0 * delta && py >= 2.0 * delta);
        let n = patch.len();
        let mut offsets = vec![(0.0, 0.0)];
        for ox in [-1.0, 0.0, 1.0] {
            for oy in [-1.0, 0.0, 1.0] {
                if ox != 0.0 || oy != 0.0 {
                    offsets.push((ox * px, oy * py));
                }
            }
        }
        let mut pos = Vec::with_capacity(9 * n);
        for (ox, oy) in offsets {
            pos.extend(patch.iter().map(|&p| p + V3::new(ox, oy, 0.0)));
        }
        let grid = Grid::build(&pos, delta);
        let rho = kernel::densities(&grid, delta);
        let nbrs = kernel::weights(&pos[..n], &grid, &rho, delta, true);
        let normals = vec![V3::new(0.0, 0.0, 1.0); pos.len()];
        Periodic {
            pos,
            normals,
            n,
            nbrs,
        }
    }

    /// Copies the patch values `h` onto every copy (`out.len() == pos.len()`).
    pub(crate) fn tile(&self, h: &[Real], out: &mut Vec<Real>) {
        out.clear();
        for _ in 0..9 {
            out.extend_from_slice(&h[..self.n]);
        }
    }
}

/// Root mean square of `v`.
pub(crate) fn rms(v: &[Real]) -> Real {
    (crate::math::dot(v, v) / v.len().max(1) as Real).sqrt()
}

/// Largest absolute value of `v`.
pub(crate) fn max_abs(v: &[Real]) -> Real {
    v.iter().fold(0.0, |m: Real, x| m.max(x.abs()))
}
