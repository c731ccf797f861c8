//! Measured properties of tabulated templates, the claims of thesis §3.4.2–3.4.6 checked on
//! what the simulation will actually evaluate: divergence (Eq. 3.6 fields are
//! divergence-free), zero and C¹ on the support boundary (Eqs. 3.9–3.11), unit norm
//! (Eq. 3.14, and Eq. 3.16 with the prefactor √(8k/3) instead of the printed 2k), and
//! overlaps with same-frequency neighbours on the φ = 1/2 lattice (Eq. 3.12: orthogonal)
//! and the φ = 1/4 lattice of §3.6 (only the even offsets are orthogonal, so 4 colour
//! groups per layer). `iterfx smoke basis` prints these.

use crate::math::Real;
use crate::smoke::basis::analytic::{extrusion_prefactor, Tiling};
use crate::smoke::basis::tabulated::{Template2, Template3};
use serde::Serialize;

/// |⟨b_i, b_j⟩| at or below this counts as orthogonal (the grid quadrature of an exactly
/// orthogonal pair gives ≈ 1e-11 at the default 128 cells, ≈ 1e-9 at 64; the smallest
/// non-zero φ = 1/4 overlap is ≈ 3e-6, at (4:1)).
pub const ORTHO_TOL: Real = 1e-8;

/// Overlap with one neighbour at lattice offset (i, j) (in units of φ × support).
#[derive(Clone, Debug, Serialize)]
pub struct NeighbourOverlap {
    pub offset: [i64; 2],
    pub overlap: Real,
}

/// Overlaps of a template with its same-frequency neighbours on one lattice.
#[derive(Clone, Debug, Serialize)]
pub struct LatticeOverlaps {
    pub phi: Real,
    /// Neighbours whose support overlaps (offsets |i|, |j| < 1/φ, not both 0).
    pub neighbours: usize,
    /// How many of them are orthogonal (|overlap| ≤ [`ORTHO_TOL`]).
    pub orthogonal: usize,
    pub max_abs: Real,
    /// Largest |overlap| with a neighbour of the same colour (parity classes at φ = 1/4).
    pub max_abs_same_colour: Real,
    /// Smallest |overlap| among the non-orthogonal neighbours (null if none).
    pub min_abs_non_orthogonal: Option<Real>,
    /// Colour groups of the layer, [`Tiling::colours`].
    pub colours: usize,
    /// Same colour ⇒ orthogonal: the grouping is enough for parallel Gauss–Seidel.
    pub colours_sufficient: bool,
    /// One basis of each colour, pairwise non-orthogonal: fewer colours cannot work.
    pub colours_necessary: bool,
    pub values: Vec<NeighbourOverlap>,
}

/// Measure the overlaps on a lattice by quadrature on the tabulated grid.
pub fn lattice_overlaps(t: &Template2, tiling: Tiling) -> LatticeOverlaps {
    let phi = tiling.phi();
    let reach = (1.0 / phi).round() as i64;
    let mut values = Vec::new();
    for j in -(reach - 1)..reach {
        for i in -(reach - 1)..reach {
            if (i, j) != (0, 0) {
                let overlap = t.lattice_overlap([i as Real * phi, j as Real * phi]);
                values.push(NeighbourOverlap {
                    offset: [i, j],
                    overlap,
                });
            }
        }
    }
    let abs = |v: &NeighbourOverlap| v.overlap.abs();
    let same: Vec<&NeighbourOverlap> = values
        .iter()
        .filter(|v| tiling.colour(v.offset) == tiling.colour([0, 0]))
        .collect();
    let max_abs_same_colour = same.iter().map(|v| abs(v)).fold(0.0, Real::max);
    // One representative per colour: (0,0), (1,0), (0,1), (1,1) at φ = 1/4.
    let reps: Vec<[i64; 2]> = [[0, 0], [1, 0], [0, 1], [1, 1]]
        .into_iter()
        .take(tiling.colours())
        .collect();
    let colours_necessary = reps.iter().enumerate().all(|(a, ra)| {
        reps[a + 1..].iter().all(|rb| {
            let d = [rb[0] - ra[0], rb[1] - ra[1]];
            t.lattice_overlap([d[0] as Real * phi, d[1] as Real * phi])
                .abs()
                > ORTHO_TOL
        })
    });
    LatticeOverlaps {
        phi,
        neighbours: values.len(),
        orthogonal: values.iter().filter(|v| abs(v) <= ORTHO_TOL).count(),
        max_abs: values.iter().map(abs).fold(0.0, Real::max),
        max_abs_same_colour,
        min_abs_non_orthogonal: values
            .iter()
            .map(abs)
            .filter(|&a| a > ORTHO_TOL)
            .min_by(Real::total_cmp),
        colours: tiling.colours(),
        colours_sufficient: max_abs_same_colour <= ORTHO_TOL,
        colours_necessary,
        values,
    }
}

/// Properties of a tabulated 2D template.
#[derive(Clone, Debug, Serialize)]
pub struct Properties2 {
    /// Grid cells per axis of the table.
    pub cells: usize,
    /// max |div b| from the interpolant's own derivatives (zero by construction).
    pub max_divergence: Real,
    /// max |div b| by 4th-order central differences of the tabulated velocity.
    pub max_divergence_fd: Real,
    /// max |∂b_c/∂x_d| over the same samples: the scale of the divergence numbers.
    pub max_gradient: Real,
    /// max |b| on the support boundary ∂S.
    pub boundary_max: Real,
    /// max |∂b_c/∂x_d| on ∂S (zero: C¹ across the boundary).
    pub boundary_max_gradient: Real,
    /// ‖b‖ by quadrature on the grid.
    pub norm: Real,
    /// max |b_table − b_analytic| over the samples.
    pub max_tabulation_error: Real,
    pub overlaps_phi_half: LatticeOverlaps,
    pub overlaps_phi_quarter: LatticeOverlaps,
}

/// Sample points strictly inside a box of half-extents `hw` (cell centres of an n-grid).
fn interior(hw: &[Real], n: usize, i: usize, axis: usize) -> Real {
    hw[axis] * (2.0 * (i as Real + 0.5) / n as Real - 1.0)
}

/// 4th-order central difference of component `axis` of f along `axis`.
fn fd_diag<const N: usize>(
    f: impl Fn([Real; N]) -> [Real; N],
    p: [Real; N],
    axis: usize,
    d: Real,
) -> Real {
    let at = |s: Real| {
        let mut q = p;
        q[axis] += s;
        f(q)[axis]
    };
    (at(-2.0 * d) - 8.0 * at(-d) + 8.0 * at(d) - at(2.0 * d)) / (12.0 * d)
}

fn max_abs<const N: usize>(v: [Real; N]) -> Real {
    v.iter().fold(0.0, |m, x| m.max(x.abs()))
}

/// Measure a tabulated 2D template (`samples` points per axis for the interior checks).
pub fn measure_2d(t: &Template2, samples: usize) -> Properties2 {
    let hw = t.support_half();
    let b = t.basis();
    let (mut div, mut div_fd, mut grad, mut tab) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for ix in 0..samples {
        for iy in 0..samples {
            let p = [interior(&hw, samples, ix, 0), interior(&hw, samples, iy, 1)];
            let j = t.jacobian(p);
            div = div.max((j[0][0] + j[1][1]).abs());
            grad = grad.max(max_abs(j[0])).max(max_abs(j[1]));
            let d: Real = (0..2)
                .map(|a| fd_diag(|q| t.velocity(q), p, a, 1e-4 * hw[a]))
                .sum();
            div_fd = div_fd.max(d.abs());
            let (u, v) = (t.velocity(p), b.velocity(p));
            tab = tab.max((u[0] - v[0]).abs()).max((u[1] - v[1]).abs());
        }
    }
    let (mut bmax, mut bgrad) = (0.0f64, 0.0f64);
    let m = 4 * samples;
    for i in 0..=m {
        let u = -1.0 + 2.0 * i as Real / m as Real;
        for p in [
            [hw[0] * u, -hw[1]],
            [hw[0] * u, hw[1]],
            [-hw[0], hw[1] * u],
            [hw[0], hw[1] * u],
        ] {
            bmax = bmax.max(max_abs(t.velocity(p)));
            let j = t.jacobian(p);
            bgrad = bgrad.max(max_abs(j[0])).max(max_abs(j[1]));
        }
    }
    Properties2 {
        cells: t.cells(),
        max_divergence: div,
        max_divergence_fd: div_fd,
        max_gradient: grad,
        boundary_max: bmax,
        boundary_max_gradient: bgrad,
        norm: t.norm_sq().sqrt(),
        max_tabulation_error: tab,
        overlaps_phi_half: lattice_overlaps(t, Tiling::Half),
        overlaps_phi_quarter: lattice_overlaps(t, Tiling::Quarter),
    }
}

/// Properties of one tabulated 3D template of a triplet.
#[derive(Clone, Debug, Serialize)]
pub struct Properties3 {
    pub axis: &'static str,
    pub k: [u32; 3],
    /// Reduced frequency of the tabulated plane template, and its scale (Eq. 3.15).
    pub plane_k: [u32; 2],
    pub plane_scale: u32,
    /// √(8 k_axis / 3), the corrected Eq. 3.16 prefactor.
    pub prefactor: Real,
    /// ‖h₃D‖ = √(3/(2k_axis))·‖h‖, the ‖b‖ row of Table 3.4.
    pub norm_h3d: Real,
    pub max_divergence: Real,
    pub max_divergence_fd: Real,
    pub max_gradient: Real,
    /// max |b| on the six faces of the support.
    pub boundary_max: Real,
    pub norm: Real,
}

/// Measure a tabulated 3D template.
pub fn measure_3d(t: &Template3, samples: usize) -> Properties3 {
    let hw = t.support_half();
    let (mut div, mut div_fd, mut grad) = (0.0f64, 0.0f64, 0.0f64);
    for ix in 0..samples {
        for iy in 0..samples {
            for iz in 0..samples {
                let p = [
                    interior(&hw, samples, ix, 0),
                    interior(&hw, samples, iy, 1),
                    interior(&hw, samples, iz, 2),
                ];
                let j = t.jacobian(p);
                div = div.max((j[0][0] + j[1][1] + j[2][2]).abs());
                for r in j {
                    grad = grad.max(max_abs(r));
                }
                let d: Real = (0..3)
                    .map(|a| fd_diag(|q| t.velocity(q), p, a, 1e-4 * hw[a]))
                    .sum();
                div_fd = div_fd.max(d.abs());
            }
        }
    }
    let mut bmax = 0.0f64;
    for axis in 0..3 {
        for sgn in [-1.0, 1.0] {
            for i in 0..=samples {
                for j in 0..=samples {
                    let u = -1.0 + 2.0 * i as Real / samples as Real;
                    let v = -1.0 + 2.0 * j as Real / samples as Real;
                    let mut p = [0.0; 3];
                    p[axis] = sgn * hw[axis];
                    p[(axis + 1) % 3] = u * hw[(axis + 1) % 3];
                    p[(axis + 2) % 3] = v * hw[(axis + 2) % 3];
                    bmax = bmax.max(max_abs(t.velocity(p)));
                }
            }
        }
    }
    let (plane, m) = t.plane();
    Properties3 {
        axis: t.axis().name(),
        k: t.k(),
        plane_k: plane.k(),
        plane_scale: m,
        prefactor: extrusion_prefactor(t.k_axis()),
        norm_h3d: (1.5 / t.k_axis() as Real).sqrt() * plane.basis().norm_h(),
        max_divergence: div,
        max_divergence_fd: div_fd,
        max_gradient: grad,
        boundary_max: bmax,
        norm: t.norm_sq().sqrt(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::smoke::basis::analytic::tests::{basis, RATIOS};
    use crate::smoke::basis::analytic::Axis;

    #[test]
    fn measured_properties_of_the_three_ratios() {
        for col in 0..3 {
            let t = Template2::new(basis(col), 64).unwrap();
            let p = measure_2d(&t, 21);
            let r = RATIOS[col];
            assert_eq!(p.max_divergence, 0.0);
            assert!(p.max_divergence_fd < 1e-8 * p.max_gradient, "{r}: {p:?}");
            assert!(p.boundary_max < 1e-13 && p.boundary_max_gradient < 1e-10 * p.max_gradient);
            assert!((p.norm - 1.0).abs() < 5e-9);
            let h = &p.overlaps_phi_half;
            assert_eq!((h.neighbours, h.orthogonal), (8, 8), "{r}");
            assert!(h.max_abs < 1e-9 && h.colours_sufficient && h.colours_necessary);
            let q = &p.overlaps_phi_quarter;
            assert_eq!((q.neighbours, q.orthogonal, q.colours), (48, 8, 4), "{r}");
            assert!(q.colours_sufficient && q.colours_necessary, "{r}");
            assert!(q.min_abs_non_orthogonal.unwrap() > 1e-6);
        }
    }

    #[test]
    fn measured_properties_of_a_3d_triplet() {
        for axis in Axis::ALL {
            let t = Template3::derive(axis, [1, 2, 1], 64).unwrap();
            let p = measure_3d(&t, 9);
            assert!(p.max_divergence < 1e-9 * p.max_gradient, "{p:?}");
            assert!(p.max_divergence_fd < 1e-8 * p.max_gradient, "{p:?}");
            assert!(p.boundary_max < 1e-13, "{p:?}");
            assert!((p.norm - 1.0).abs() < 5e-9, "{p:?}");
            let k_axis = p.k[axis.index()] as Real;
            assert!((p.prefactor * p.prefactor * 3.0 / 8.0 - k_axis).abs() < 1e-14);
        }
    }
}
