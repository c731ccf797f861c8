//! The 3D basis lattice, thesis §3.4.6 and §3.6: isotropic power-of-two frequency layers
//! k = (2^a, 2^a, 2^a) over a domain box, each tiled with centres o(k) + I φ/k per axis
//! (φ = 1/2 or 1/4) with the layer offsets o(k) = φ(1 − 1/k)/2 of Eq. 3.28, identical on
//! all three axes so that every centre carries a collocated x-, y-, z-aligned triplet
//! (Eq. 3.16 with the prefactor √(8k/3) that makes it unit-norm; the printed 2k gives
//! ‖b‖² = 3k/2). Only bases whose closed support lies inside the box are placed.
//!
//! Flat index of the basis aligned with axis `a` at lattice node n of a layer:
//! `first + 3 n + a`, n = (I_z ny + I_y) nx + I_x (relative indices).
//!
//! Evaluation uses the closed-form expansion of the template: every component of a basis
//! is Σ_{9 harmonics} coef · f(x_p0) f(x_p1) g(x_axis) with 1D "atoms" sin(aθ), cos(aθ)
//! (θ = π(u + 1/2), a ∈ {1, 3, 5}) and the profile g(u) = √(8/3) cos²(πu) (Eq. 3.16,
//! scaled by Eq. 3.20). [`Lattice3::for_each_at`] finds the ≤ 4 contributing lattice
//! indices per axis by arithmetic, evaluates the atoms once per (axis, index) and the
//! in-plane sums once per (plane, index pair), so the 3 × 64 bases of a φ = 1/4 layer
//! cost 12 sin/cos and ~2k flops. The tabulated [`Template3`] triplet (§3.4.5) is kept
//! for cross-checks ([`Lattice3::basis_velocity_tabulated`]); it agrees to ~1e-7.

use crate::math::Real;
use crate::smoke::basis::analytic::{Axis, Basis2, Basis3, Tiling};
use crate::smoke::basis::constraints::HARMONICS;
use crate::smoke::basis::tabulated::{Template3, TemplateError};
use std::f64::consts::PI;

/// Largest number of frequency octaves (the cross-layer stencils grow as 8^Δlevel).
pub const MAX_LEVELS3: u32 = 4;
/// Largest frequency exponent of any layer.
pub const MAX_EXP3: u32 = 12;
/// Largest number of bases of one 3D lattice.
pub const MAX_BASES3: usize = 1 << 23;
/// Relative tolerance of the lattice arithmetic (in units of the lattice spacing).
const SNAP: Real = 1e-9;
/// Most contributing indices per axis and layer (φ ≥ 1/4: support / spacing = 4).
pub(crate) const MAXN: usize = 4;

/// What a 3D lattice is built from.
#[derive(Clone, Debug, PartialEq)]
pub struct Lattice3Spec {
    /// Domain box lower corner, in units of the k = 1 support (the unit cube).
    pub lo: [Real; 3],
    /// Domain box upper corner.
    pub hi: [Real; 3],
    /// Tiling density φ of every layer (default φ = 1/4, §3.6).
    pub tiling: Tiling,
    /// Exponent of the coarsest layer: k = 2^coarsest (default 0).
    pub coarsest: u32,
    /// Number of layers (default 2), at most [`MAX_LEVELS3`].
    pub levels: u32,
    /// Apply the layer offsets of Eq. 3.28 (default true).
    pub offset: bool,
    /// Tabulation cells of the cross-check templates (default 32).
    pub cells: usize,
}

impl Default for Lattice3Spec {
    fn default() -> Self {
        Lattice3Spec {
            lo: [0.0; 3],
            hi: [1.0; 3],
            tiling: Tiling::Quarter,
            coarsest: 0,
            levels: 2,
            offset: true,
            cells: 32,
        }
    }
}

/// Problems building a 3D lattice.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Lattice3Error {
    #[error("domain box must be finite with lo < hi on every axis, got lo {lo:?}, hi {hi:?}")]
    BadDomain { lo: [Real; 3], hi: [Real; 3] },
    #[error("levels must be in 1..={MAX_LEVELS3} and coarsest + levels ≤ {MAX_EXP3}, got coarsest {coarsest}, levels {levels}")]
    BadLevels { coarsest: u32, levels: u32 },
    #[error("the domain is too small for any basis of the coarsest layer k = {0}")]
    Empty(u32),
    #[error("lattice would have {0} bases, more than {MAX_BASES3}")]
    TooMany(usize),
    #[error(transparent)]
    Template(#[from] TemplateError),
}

/// One isotropic layer: nodes at absolute indices lo..lo + n per axis, 3 bases per node.
#[derive(Clone, Debug, PartialEq)]
pub struct Layer3 {
    /// Frequency k (all three components).
    pub k: u32,
    /// Offset o(k) of Eq. 3.28 (same on every axis; 0 when offsets are off).
    pub offset: Real,
    /// Lattice spacing φ/k.
    pub spacing: Real,
    /// Half extent 1/(2k) of the support.
    pub half: Real,
    /// Smallest absolute lattice index per axis.
    pub lo: [i64; 3],
    /// Nodes per axis.
    pub n: [usize; 3],
    /// Flat index of its first basis.
    pub first: usize,
}

impl Layer3 {
    pub fn nodes(&self) -> usize {
        self.n[0] * self.n[1] * self.n[2]
    }
    /// Number of bases (3 per node).
    pub fn len(&self) -> usize {
        3 * self.nodes()
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    pub fn centre(&self, idx: [i64; 3]) -> [Real; 3] {
        idx.map(|i| self.offset + i as Real * self.spacing)
    }
    /// Whether an absolute index lies in the layer.
    #[inline(always)]
    pub fn contains(&self, idx: [i64; 3]) -> bool {
        (0..3).all(|a| idx[a] >= self.lo[a] && idx[a] < self.lo[a] + self.n[a] as i64)
    }
    /// Flat index of the node's first basis (x-aligned), if the node is in the layer.
    #[inline(always)]
    pub fn node_flat(&self, idx: [i64; 3]) -> Option<usize> {
        if !self.contains(idx) {
            return None;
        }
        // Written out, not `[0, 1, 2].map(..)`: the array map is not always inlined, and a
        // call inside an entry loop moves the loop's sums out of the registers.
        let r = [
            (idx[0] - self.lo[0]) as usize,
            (idx[1] - self.lo[1]) as usize,
            (idx[2] - self.lo[2]) as usize,
        ];
        Some(self.first + 3 * ((r[2] * self.n[1] + r[1]) * self.n[0] + r[0]))
    }
    /// Linear node offset of a relative index vector (may be negative).
    #[inline(always)]
    pub fn lin(&self, d: [i64; 3]) -> i64 {
        (d[2] * self.n[1] as i64 + d[1]) * self.n[0] as i64 + d[0]
    }
    /// (absolute node index, axis) of a flat index inside the layer.
    pub fn index(&self, flat: usize) -> ([i64; 3], usize) {
        let r = flat - self.first;
        let (node, axis) = (r / 3, r % 3);
        let ix = node % self.n[0];
        let iy = (node / self.n[0]) % self.n[1];
        let iz = node / (self.n[0] * self.n[1]);
        (
            [
                self.lo[0] + ix as i64,
                self.lo[1] + iy as i64,
                self.lo[2] + iz as i64,
            ],
            axis,
        )
    }
    /// Absolute indices along an axis whose centre c satisfies |c − x| < r, clamped.
    pub fn range_within(&self, x: Real, r: Real, axis: usize) -> (i64, i64) {
        let lo = ((x - r - self.offset) / self.spacing + SNAP).floor() as i64 + 1;
        let hi = ((x + r - self.offset) / self.spacing - SNAP).ceil() as i64 - 1;
        (
            lo.max(self.lo[axis]),
            hi.min(self.lo[axis] + self.n[axis] as i64 - 1),
        )
    }
}

/// The closed-form template k̂ = (1, 1, 1): α0[i][j] = w_ij a_j / ‖h‖ (component p0,
/// atoms sin(a_i θ_p0) cos(a_j θ_p1)) and α1[i][j] = −w_ij a_i / ‖h‖ (component p1,
/// atoms cos(a_i θ_p0) sin(a_j θ_p1)), times g on the axis.
#[derive(Clone, Debug, PartialEq)]
pub struct Expansion {
    pub alpha0: [[Real; 3]; 3],
    pub alpha1: [[Real; 3]; 3],
}

impl Expansion {
    pub fn new(b: &Basis2) -> Expansion {
        let w = b.weights().0;
        let nh = b.norm_h();
        let a = HARMONICS.map(|v| v as Real);
        Expansion {
            alpha0: std::array::from_fn(|i| std::array::from_fn(|j| w[i][j] * a[j] / nh)),
            alpha1: std::array::from_fn(|i| std::array::from_fn(|j| -w[i][j] * a[i] / nh)),
        }
    }
}

/// The 1D atoms at local coordinate u (|u| < 1/2): sin(aθ), cos(aθ) for a = 1, 3, 5
/// (θ = π(u + 1/2)) and the profile g(u) = √(8/3) cos²(πu) = √(8/3) sin²θ.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Atoms {
    pub s: [Real; 3],
    pub c: [Real; 3],
    pub g: Real,
}

/// √(8/3), the corrected Eq. 3.16 prefactor at k = 1.
pub fn profile_prefactor() -> Real {
    (8.0 / 3.0 as Real).sqrt()
}

impl Atoms {
    /// Atoms at u; all zero outside the closed support |u| ≤ 1/2.
    #[inline]
    pub fn at(u: Real) -> Atoms {
        if u.is_nan() || u.abs() > 0.5 {
            return Atoms::default();
        }
        let (s1, c1) = (PI * (u + 0.5)).sin_cos();
        let (s2, c2) = (2.0 * s1 * c1, c1 * c1 - s1 * s1);
        let (s3, c3) = (s1 * c2 + c1 * s2, c1 * c2 - s1 * s2);
        let (s5, c5) = (s3 * c2 + c3 * s2, c3 * c2 - s3 * s2);
        Atoms {
            s: [s1, s3, s5],
            c: [c1, c3, c5],
            g: profile_prefactor() * s1 * s1,
        }
    }
    /// Atom by index: 0..3 sin(a θ), 3..6 cos(a θ), 6 the profile g.
    #[inline]
    pub fn get(&self, f: usize) -> Real {
        match f {
            0..=2 => self.s[f],
            3..=5 => self.c[f - 3],
            _ => self.g,
        }
    }
}

/// A set of 3D basis triplets on isotropic power-of-two layers over a box.
#[derive(Clone, Debug)]
pub struct Lattice3 {
    spec: Lattice3Spec,
    layers: Vec<Layer3>,
    /// Tabulated x-, y-, z-aligned templates at k = (1, 1, 1) (cross-checks).
    templates: Vec<Template3>,
    /// Analytic triplet at k = 1 (naive reference evaluation).
    analytic: Vec<Basis3>,
    expansion: Expansion,
    len: usize,
}

/// Eq. 3.28: o(k) = φ(1 − 1/k)/2.
pub fn layer_offset(phi: Real, k: u32) -> Real {
    0.5 * phi * (1.0 - 1.0 / k as Real)
}

impl Lattice3 {
    /// Lay out the layers, refusing bad boxes and oversized lattices before allocating.
    pub fn new(spec: Lattice3Spec) -> Result<Lattice3, Lattice3Error> {
        let finite = spec.lo.iter().chain(&spec.hi).all(|v| v.is_finite());
        if !finite || (0..3).any(|a| spec.lo[a] >= spec.hi[a]) {
            return Err(Lattice3Error::BadDomain {
                lo: spec.lo,
                hi: spec.hi,
            });
        }
        if spec.levels == 0
            || spec.levels > MAX_LEVELS3
            || spec.coarsest.saturating_add(spec.levels) > MAX_EXP3
        {
            return Err(Lattice3Error::BadLevels {
                coarsest: spec.coarsest,
                levels: spec.levels,
            });
        }
        let phi = spec.tiling.phi();
        let mut layers = Vec::new();
        let mut first = 0usize;
        for a in spec.coarsest..spec.coarsest + spec.levels {
            let k = 1u32 << a;
            let spacing = phi / k as Real;
            let half = 0.5 / k as Real;
            let offset = if spec.offset {
                layer_offset(phi, k)
            } else {
                0.0
            };
            let mut lo = [0i64; 3];
            let mut n = [0usize; 3];
            for axis in 0..3 {
                let s = (spec.lo[axis] + half - offset) / spacing;
                let e = (spec.hi[axis] - half - offset) / spacing;
                if !(s.abs() < 1e15 && e.abs() < 1e15) {
                    return Err(Lattice3Error::TooMany(usize::MAX));
                }
                let (i0, i1) = ((s - SNAP).ceil() as i64, (e + SNAP).floor() as i64);
                lo[axis] = i0;
                n[axis] = if i1 >= i0 { (i1 - i0 + 1) as usize } else { 0 };
            }
            let count = n[0]
                .saturating_mul(n[1])
                .saturating_mul(n[2])
                .saturating_mul(3);
            first = first.saturating_add(count);
            if first > MAX_BASES3 {
                return Err(Lattice3Error::TooMany(first));
            }
            layers.push(Layer3 {
                k,
                offset,
                spacing,
                half,
                lo,
                n,
                first: first - count,
            });
        }
        if layers.first().is_none_or(|l| l.is_empty()) {
            return Err(Lattice3Error::Empty(1 << spec.coarsest));
        }
        let templates = Axis::ALL
            .iter()
            .map(|&ax| Template3::derive(ax, [1, 1, 1], spec.cells))
            .collect::<Result<Vec<_>, _>>()?;
        let plane = templates[2].plane().0.basis().clone();
        let expansion = Expansion::new(&plane);
        let analytic = Axis::ALL
            .iter()
            .map(|&ax| Basis3::from_plane(ax, plane.clone(), 1))
            .collect();
        Ok(Lattice3 {
            spec,
            layers,
            templates,
            analytic,
            expansion,
            len: first,
        })
    }

    pub fn spec(&self) -> &Lattice3Spec {
        &self.spec
    }
    pub fn tiling(&self) -> Tiling {
        self.spec.tiling
    }
    pub fn layers(&self) -> &[Layer3] {
        &self.layers
    }
    pub fn templates(&self) -> &[Template3] {
        &self.templates
    }
    pub fn expansion(&self) -> &Expansion {
        &self.expansion
    }
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    /// Layer number of a flat index.
    pub fn layer_of(&self, flat: usize) -> usize {
        self.layers.partition_point(|l| l.first + l.len() <= flat)
    }
    /// (layer, absolute node index, axis) of a flat index.
    pub fn locate(&self, flat: usize) -> (usize, [i64; 3], usize) {
        let l = self.layer_of(flat);
        let (idx, a) = self.layers[l].index(flat);
        (l, idx, a)
    }
    pub fn centre(&self, flat: usize) -> [Real; 3] {
        let (l, idx, _) = self.locate(flat);
        self.layers[l].centre(idx)
    }

    /// Number of colour groups per layer: 3 axes × 16 at φ = 1/4 (in-plane index parity ×
    /// axial index mod 4), 3 × 2 at φ = 1/2 (axial index mod 2).
    pub fn colours(&self) -> usize {
        match self.spec.tiling {
            Tiling::Quarter => 48,
            Tiling::Half => 6,
        }
    }
    /// Colour of the basis at node `idx` aligned with `axis`. Two bases of one layer, one
    /// alignment and one colour are orthogonal: their in-plane offset is even on both
    /// plane axes (2D templates at even lattice offsets are orthogonal) unless it is zero,
    /// and then their axial offset is a multiple of the support (disjoint). Bases of other
    /// alignments or layers are not orthogonal in general (Appendix 3.9 only makes
    /// same-alignment same-slice bases orthogonal).
    pub fn colour_of(&self, idx: [i64; 3], axis: usize) -> usize {
        let [p0, p1] = Axis::ALL[axis].plane();
        match self.spec.tiling {
            Tiling::Quarter => {
                axis * 16
                    + idx[p0].rem_euclid(2) as usize
                    + 2 * idx[p1].rem_euclid(2) as usize
                    + 4 * idx[axis].rem_euclid(4) as usize
            }
            Tiling::Half => axis * 2 + idx[axis].rem_euclid(2) as usize,
        }
    }
    pub fn colour(&self, flat: usize) -> usize {
        let (_, idx, a) = self.locate(flat);
        self.colour_of(idx, a)
    }
    /// Colour groups in sweep order (layer by layer, colour by colour), sorted, non-empty,
    /// restricted to bases with `keep(flat)`.
    pub fn colour_groups(&self, keep: impl Fn(usize) -> bool) -> Vec<Vec<usize>> {
        let nc = self.colours();
        let mut out = Vec::new();
        for layer in &self.layers {
            let mut groups = vec![Vec::new(); nc];
            for flat in layer.first..layer.first + layer.len() {
                if keep(flat) {
                    let (idx, a) = layer.index(flat);
                    groups[self.colour_of(idx, a)].push(flat);
                }
            }
            out.extend(groups.into_iter().filter(|g| !g.is_empty()));
        }
        out
    }

    /// b_i(x) from the analytic [`Basis3`] (Eq. 3.16 corrected, Eq. 3.20), one basis at a
    /// time: the naive reference.
    pub fn basis_velocity(&self, flat: usize, x: [Real; 3]) -> [Real; 3] {
        let (l, idx, a) = self.locate(flat);
        let layer = &self.layers[l];
        let c = layer.centre(idx);
        let b = self.analytic[a].scaled(layer.k);
        b.velocity([x[0] - c[0], x[1] - c[1], x[2] - c[2]])
    }
    /// b_i(x) from the tabulated [`Template3`] (Eq. 3.20 on lookup).
    pub fn basis_velocity_tabulated(&self, flat: usize, x: [Real; 3]) -> [Real; 3] {
        let (l, idx, a) = self.locate(flat);
        let layer = &self.layers[l];
        let c = layer.centre(idx);
        self.templates[a].velocity_scaled(layer.k as Real, [x[0] - c[0], x[1] - c[1], x[2] - c[2]])
    }

    /// Calls `f(flat, b_i(x))` for every basis of layer `l` whose open support contains x
    /// (factored evaluation, see the module doc).
    #[inline]
    pub fn for_each_in_layer(&self, l: usize, x: [Real; 3], f: &mut impl FnMut(usize, [Real; 3])) {
        let layer = &self.layers[l];
        let m = layer.k as Real;
        let amp = m * m.sqrt();
        let mut start = [0i64; 3];
        let mut cnt = [0usize; 3];
        let mut at = [[Atoms::default(); MAXN]; 3];
        for axis in 0..3 {
            let (i0, i1) = layer.range_within(x[axis], layer.half, axis);
            if i1 < i0 {
                return;
            }
            let n = ((i1 - i0 + 1) as usize).min(MAXN);
            start[axis] = i0;
            cnt[axis] = n;
            for (t, slot) in at[axis].iter_mut().enumerate().take(n) {
                let c = layer.offset + (i0 + t as i64) as Real * layer.spacing;
                *slot = Atoms::at(m * (x[axis] - c));
            }
        }
        // In-plane sums per alignment: plane[a][i0][i1] = (P0, P1).
        let e = &self.expansion;
        let mut plane = [[[[0.0; 2]; MAXN]; MAXN]; 3];
        for (a, pa) in plane.iter_mut().enumerate() {
            let [p0, p1] = Axis::ALL[a].plane();
            for i in 0..cnt[p0] {
                let u = &at[p0][i];
                let mut a0 = [0.0; 3];
                let mut a1 = [0.0; 3];
                for (h, (r0, r1)) in e.alpha0.iter().zip(&e.alpha1).enumerate() {
                    for j in 0..3 {
                        a0[j] += r0[j] * u.s[h];
                        a1[j] += r1[j] * u.c[h];
                    }
                }
                for j in 0..cnt[p1] {
                    let v = &at[p1][j];
                    pa[i][j] = [
                        a0[0] * v.c[0] + a0[1] * v.c[1] + a0[2] * v.c[2],
                        a1[0] * v.s[0] + a1[1] * v.s[1] + a1[2] * v.s[2],
                    ];
                }
            }
        }
        let nx = layer.n[0];
        let nxy = layer.n[0] * layer.n[1];
        for iz in 0..cnt[2] {
            let gz = amp * at[2][iz].g;
            for iy in 0..cnt[1] {
                let gy = amp * at[1][iy].g;
                let row = layer.first
                    + 3 * ((start[2] + iz as i64 - layer.lo[2]) as usize * nxy
                        + (start[1] + iy as i64 - layer.lo[1]) as usize * nx);
                for ix in 0..cnt[0] {
                    let gx = amp * at[0][ix].g;
                    let flat = row + 3 * (start[0] + ix as i64 - layer.lo[0]) as usize;
                    // x-aligned: plane (y, z); y-aligned: plane (z, x); z-aligned: (x, y).
                    let px = plane[0][iy][iz];
                    let py = plane[1][iz][ix];
                    let pz = plane[2][ix][iy];
                    f(flat, [0.0, gx * px[0], gx * px[1]]);
                    f(flat + 1, [gy * py[1], 0.0, gy * py[0]]);
                    f(flat + 2, [gz * pz[0], gz * pz[1], 0.0]);
                }
            }
        }
    }

    /// Calls `f(flat, b_i(x))` for every basis whose open support contains x.
    #[inline]
    pub fn for_each_at(&self, x: [Real; 3], mut f: impl FnMut(usize, [Real; 3])) {
        if !(x[0].is_finite() && x[1].is_finite() && x[2].is_finite()) {
            return;
        }
        for l in 0..self.layers.len() {
            self.for_each_in_layer(l, x, &mut f);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smoke_lattice3_layout_and_indexing() {
        let lat = Lattice3::new(Lattice3Spec {
            hi: [1.0, 2.0, 1.0],
            ..Lattice3Spec::default()
        })
        .unwrap();
        let l0 = &lat.layers()[0];
        let l1 = &lat.layers()[1];
        assert_eq!((l0.k, l1.k), (1, 2));
        assert_eq!((l0.offset, l1.offset), (0.0, 0.0625));
        // k = 1, φ = 1/4: x centres {0.5} (1), y 0.5..1.5 (5).
        assert_eq!(l0.n, [1, 5, 1]);
        assert_eq!(l1.n, [4, 12, 4]);
        assert_eq!(lat.len(), 3 * (5 + 192));
        for flat in 0..lat.len() {
            let (l, idx, a) = lat.locate(flat);
            let layer = &lat.layers()[l];
            assert_eq!(layer.node_flat(idx).map(|f| f + a), Some(flat));
            let c = layer.centre(idx);
            for ax in 0..3 {
                let hi = [1.0, 2.0, 1.0][ax];
                assert!(c[ax] - layer.half >= -1e-12 && c[ax] + layer.half <= hi + 1e-12);
            }
        }
        for bad in [
            Lattice3Spec {
                hi: [0.5, 1.0, 1.0],
                ..Lattice3Spec::default()
            },
            Lattice3Spec {
                lo: [0.0, Real::NAN, 0.0],
                ..Lattice3Spec::default()
            },
            Lattice3Spec {
                levels: 9,
                ..Lattice3Spec::default()
            },
            Lattice3Spec {
                hi: [100.0, 100.0, 100.0],
                coarsest: 3,
                ..Lattice3Spec::default()
            },
            Lattice3Spec {
                hi: [1e300, 1.0, 1.0],
                ..Lattice3Spec::default()
            },
        ] {
            assert!(Lattice3::new(bad).is_err());
        }
    }
}
