//! The 2D basis lattice, thesis §3.4.1 and §3.6: power-of-two frequency layers
//! k = (2^a, 2^b) over a domain box, each tiled with centres o(k) + (i φ/k_x, j φ/k_y)
//! (φ = 1/2 or 1/4), the layer offsets o(k) = φ(1 − 1/k)/2 of Eq. 3.28 (per axis), a flat
//! basis index, the colour groups of the multicolour Gauss–Seidel sweep (§3.5.1: one group
//! per layer at φ = 1/2, four by index parity at φ = 1/4, where only even offsets are
//! orthogonal; layers never share a colour because different layers are not orthogonal),
//! and the velocity reconstruction u(x) = Σ_i c_i b_i(x) (Eq. 3.3), which visits only the
//! bases whose support contains x by lattice arithmetic per layer.
//!
//! Units: the frequency k = (1, 1) has the unit square as support; a layer of frequency k
//! has support 1/k_x × 1/k_y and lattice spacing φ/k_x × φ/k_y. Lattice indices are
//! absolute (anchored at the origin, not at the domain corner), so relative offsets of
//! two bases are dyadic rationals and the interaction dictionary can key them exactly.
//! Only bases whose closed support lies inside the domain box are placed, so the flow has
//! no normal component on the box walls.

use crate::math::Real;
use crate::smoke::basis::analytic::{split_frequency, Tiling};
use crate::smoke::basis::tabulated::{Template2, TemplateError};

/// Largest number of frequency octaves per axis.
pub const MAX_LEVELS: u32 = 12;
/// Largest number of bases of one lattice.
pub const MAX_BASES: usize = 1 << 24;
/// Relative tolerance of the lattice arithmetic (in units of the lattice spacing).
const SNAP: Real = 1e-9;

/// What the lattice is built from.
#[derive(Clone, Debug, PartialEq)]
pub struct LatticeSpec {
    /// Domain box lower corner, in units of the k = (1, 1) support.
    pub lo: [Real; 2],
    /// Domain box upper corner.
    pub hi: [Real; 2],
    /// Tiling density φ of every layer (default φ = 1/4, the thesis' choice, §3.6).
    pub tiling: Tiling,
    /// Exponent of the coarsest frequency: layers start at k = 2^coarsest (default 0).
    pub coarsest: u32,
    /// Number of octaves per axis (default 3: k = 1, 2, 4).
    pub levels: u32,
    /// Largest |a − b| of a layer k = (2^a, 2^b): 0 gives isotropic layers only, 1 adds the
    /// (1:2) and (2:1) ratios, 2 also (1:4) and (4:1) (default 0).
    pub max_aniso_log2: u32,
    /// Apply the layer offsets of Eq. 3.28 (default true).
    pub offset: bool,
    /// Tabulation cells per axis of every template (default 32; see `template`).
    pub cells: usize,
}

impl Default for LatticeSpec {
    fn default() -> Self {
        LatticeSpec {
            lo: [0.0, 0.0],
            hi: [1.0, 1.0],
            tiling: Tiling::Quarter,
            coarsest: 0,
            levels: 3,
            max_aniso_log2: 0,
            offset: true,
            cells: 32,
        }
    }
}

/// Problems building a lattice.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum LatticeError {
    #[error("domain box must be finite with lo < hi on both axes, got lo {lo:?}, hi {hi:?}")]
    BadDomain { lo: [Real; 2], hi: [Real; 2] },
    #[error("levels must be in 1..={MAX_LEVELS} and coarsest + levels ≤ {MAX_LEVELS}, got coarsest {coarsest}, levels {levels}")]
    BadLevels { coarsest: u32, levels: u32 },
    #[error("anisotropy log2 must be ≤ 2 (Table 3.1 ratios up to 4:1), got {0}")]
    BadAnisotropy(u32),
    #[error("the domain is too small for any basis of the coarsest layer k = {0:?}")]
    Empty([u32; 2]),
    #[error("lattice would have {0} bases, more than {MAX_BASES}")]
    TooMany(usize),
    #[error(transparent)]
    Template(#[from] TemplateError),
}

/// One frequency layer: bases at absolute lattice indices lo..lo + n per axis.
#[derive(Clone, Debug, PartialEq)]
pub struct Layer {
    /// Frequency k = (k_x, k_y).
    pub k: [u32; 2],
    /// Index into [`Lattice::templates`] of its primitive template k̂ = k/m.
    pub template: usize,
    /// Scale m of Eq. 3.15 (k = m k̂).
    pub scale: u32,
    /// Offset o(k) of Eq. 3.28 (zero when offsets are off).
    pub offset: [Real; 2],
    /// Lattice spacing φ/k per axis.
    pub spacing: [Real; 2],
    /// Half-extent of the support 1/(2k) per axis.
    pub half: [Real; 2],
    /// Smallest absolute lattice index per axis.
    pub lo: [i64; 2],
    /// Number of bases per axis.
    pub n: [usize; 2],
    /// Flat index of its first basis.
    pub first: usize,
}

impl Layer {
    /// Number of bases of the layer.
    pub fn len(&self) -> usize {
        self.n[0] * self.n[1]
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Centre of the basis at absolute lattice index `idx`.
    pub fn centre(&self, idx: [i64; 2]) -> [Real; 2] {
        [
            self.offset[0] + idx[0] as Real * self.spacing[0],
            self.offset[1] + idx[1] as Real * self.spacing[1],
        ]
    }
    /// Flat index of the basis at absolute lattice index `idx`, if it is in the layer.
    pub fn flat(&self, idx: [i64; 2]) -> Option<usize> {
        let (i, j) = (idx[0] - self.lo[0], idx[1] - self.lo[1]);
        if i < 0 || j < 0 || i as usize >= self.n[0] || j as usize >= self.n[1] {
            return None;
        }
        Some(self.first + j as usize * self.n[0] + i as usize)
    }
    /// Absolute lattice index of a flat index inside the layer.
    pub fn index(&self, flat: usize) -> [i64; 2] {
        let r = flat - self.first;
        [
            self.lo[0] + (r % self.n[0]) as i64,
            self.lo[1] + (r / self.n[0]) as i64,
        ]
    }
    /// Lattice coordinate (x − o)/spacing along an axis.
    pub fn coord(&self, x: Real, axis: usize) -> Real {
        (x - self.offset[axis]) / self.spacing[axis]
    }
    /// Absolute indices along an axis whose centre c satisfies |c − x| < r (strictly,
    /// up to the lattice tolerance), clamped to the layer.
    pub fn range_within(&self, x: Real, r: Real, axis: usize) -> std::ops::RangeInclusive<i64> {
        let lo = ((x - r - self.offset[axis]) / self.spacing[axis] + SNAP).floor() as i64 + 1;
        let hi = ((x + r - self.offset[axis]) / self.spacing[axis] - SNAP).ceil() as i64 - 1;
        let lo = lo.max(self.lo[axis]);
        let hi = hi.min(self.lo[axis] + self.n[axis] as i64 - 1);
        lo..=hi
    }
}

/// A set of bases on power-of-two frequency layers over a 2D box.
#[derive(Clone, Debug)]
pub struct Lattice {
    spec: LatticeSpec,
    layers: Vec<Layer>,
    templates: Vec<Template2>,
    len: usize,
}

/// Eq. 3.28: o(k) = Σ_{i < log₂ k} (φ/4)(1/2)^i = φ(1 − 1/k)/2.
pub fn layer_offset(phi: Real, k: u32) -> Real {
    0.5 * phi * (1.0 - 1.0 / k as Real)
}

impl Lattice {
    /// Build the layers and tabulate their templates.
    pub fn new(spec: LatticeSpec) -> Result<Lattice, LatticeError> {
        let finite = spec.lo.iter().chain(&spec.hi).all(|v| v.is_finite());
        if !finite || spec.lo[0] >= spec.hi[0] || spec.lo[1] >= spec.hi[1] {
            return Err(LatticeError::BadDomain {
                lo: spec.lo,
                hi: spec.hi,
            });
        }
        if spec.levels == 0 || spec.coarsest + spec.levels > MAX_LEVELS {
            return Err(LatticeError::BadLevels {
                coarsest: spec.coarsest,
                levels: spec.levels,
            });
        }
        if spec.max_aniso_log2 > 2 {
            return Err(LatticeError::BadAnisotropy(spec.max_aniso_log2));
        }
        let phi = spec.tiling.phi();
        let mut layers = Vec::new();
        let mut templates: Vec<Template2> = Vec::new();
        let mut first = 0usize;
        // Layers ordered coarse to fine by a + b, then by a (deterministic).
        let mut ks = Vec::new();
        for a in spec.coarsest..spec.coarsest + spec.levels {
            for b in spec.coarsest..spec.coarsest + spec.levels {
                if a.abs_diff(b) <= spec.max_aniso_log2 {
                    ks.push((a + b, a, [1u32 << a, 1u32 << b]));
                }
            }
        }
        ks.sort();
        for (_, _, k) in ks {
            let Some((kh, m)) = split_frequency(k) else {
                continue;
            };
            let template = match templates.iter().position(|t| t.k() == kh) {
                Some(t) => t,
                None => {
                    templates.push(Template2::derive(kh, spec.cells)?);
                    templates.len() - 1
                }
            };
            let spacing = [phi / k[0] as Real, phi / k[1] as Real];
            let half = [0.5 / k[0] as Real, 0.5 / k[1] as Real];
            let offset = if spec.offset {
                [layer_offset(phi, k[0]), layer_offset(phi, k[1])]
            } else {
                [0.0, 0.0]
            };
            let mut lo = [0i64; 2];
            let mut n = [0usize; 2];
            for axis in 0..2 {
                let a = (spec.lo[axis] + half[axis] - offset[axis]) / spacing[axis];
                let b = (spec.hi[axis] - half[axis] - offset[axis]) / spacing[axis];
                if !(a.abs() < 1e15 && b.abs() < 1e15) {
                    return Err(LatticeError::TooMany(usize::MAX));
                }
                let (i0, i1) = ((a - SNAP).ceil() as i64, (b + SNAP).floor() as i64);
                lo[axis] = i0;
                n[axis] = if i1 >= i0 { (i1 - i0 + 1) as usize } else { 0 };
            }
            let count = n[0].saturating_mul(n[1]);
            first = first.saturating_add(count);
            if first > MAX_BASES {
                return Err(LatticeError::TooMany(first));
            }
            layers.push(Layer {
                k,
                template,
                scale: m,
                offset,
                spacing,
                half,
                lo,
                n,
                first: first - count,
            });
        }
        if layers.first().is_none_or(|l| l.is_empty()) {
            let k = 1u32 << spec.coarsest;
            return Err(LatticeError::Empty([k, k]));
        }
        Ok(Lattice {
            spec,
            layers,
            templates,
            len: first,
        })
    }

    pub fn spec(&self) -> &LatticeSpec {
        &self.spec
    }
    pub fn tiling(&self) -> Tiling {
        self.spec.tiling
    }
    pub fn layers(&self) -> &[Layer] {
        &self.layers
    }
    pub fn templates(&self) -> &[Template2] {
        &self.templates
    }
    /// Total number of bases.
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    /// Whether the layers are all isotropic (k_x = k_y).
    pub fn isotropic(&self) -> bool {
        self.layers.iter().all(|l| l.k[0] == l.k[1])
    }

    /// Layer number of a flat basis index.
    pub fn layer_of(&self, flat: usize) -> usize {
        self.layers.partition_point(|l| l.first + l.len() <= flat)
    }
    /// Layer number of frequency k, if present.
    pub fn layer_with(&self, k: [u32; 2]) -> Option<usize> {
        self.layers.iter().position(|l| l.k == k)
    }
    /// (layer, absolute lattice index) of a flat basis index.
    pub fn locate(&self, flat: usize) -> (usize, [i64; 2]) {
        let l = self.layer_of(flat);
        (l, self.layers[l].index(flat))
    }
    /// Centre of a basis.
    pub fn centre(&self, flat: usize) -> [Real; 2] {
        let (l, idx) = self.locate(flat);
        self.layers[l].centre(idx)
    }
    /// Colour of a basis inside its layer (0..tiling.colours()).
    pub fn colour(&self, flat: usize) -> usize {
        let (_, idx) = self.locate(flat);
        self.spec.tiling.colour(idx)
    }

    /// Colour groups in sweep order (layer by layer, colour by colour), each a sorted list
    /// of mutually orthogonal (or disjoint) bases of one layer.
    pub fn colour_groups(&self) -> Vec<Vec<usize>> {
        let nc = self.spec.tiling.colours();
        let mut out = Vec::with_capacity(self.layers.len() * nc);
        for layer in &self.layers {
            let mut groups = vec![Vec::new(); nc];
            for flat in layer.first..layer.first + layer.len() {
                groups[self.spec.tiling.colour(layer.index(flat))].push(flat);
            }
            out.extend(groups.into_iter().filter(|g| !g.is_empty()));
        }
        out
    }

    /// b_i(x) for a flat basis index.
    pub fn basis_velocity(&self, flat: usize, x: [Real; 2]) -> [Real; 2] {
        let (l, idx) = self.locate(flat);
        let layer = &self.layers[l];
        let c = layer.centre(idx);
        self.templates[layer.template]
            .velocity_scaled(layer.scale as Real, [x[0] - c[0], x[1] - c[1]])
    }

    /// Calls `f(flat, b_i(x))` for every basis whose open support contains x.
    pub fn for_each_at(&self, x: [Real; 2], mut f: impl FnMut(usize, [Real; 2])) {
        for layer in &self.layers {
            let t = &self.templates[layer.template];
            let m = layer.scale as Real;
            let rx = layer.range_within(x[0], layer.half[0], 0);
            let ry = layer.range_within(x[1], layer.half[1], 1);
            for j in ry {
                for i in rx.clone() {
                    let c = layer.centre([i, j]);
                    if let Some(flat) = layer.flat([i, j]) {
                        f(flat, t.velocity_scaled(m, [x[0] - c[0], x[1] - c[1]]));
                    }
                }
            }
        }
    }

    /// u(x) = Σ_i c_i b_i(x) over the bases whose support contains x.
    pub fn velocity(&self, coeffs: &[Real], x: [Real; 2]) -> [Real; 2] {
        let mut u = [0.0, 0.0];
        self.for_each_at(x, |i, b| {
            let c = coeffs.get(i).copied().unwrap_or(0.0);
            u[0] += c * b[0];
            u[1] += c * b[1];
        });
        u
    }

    /// Flat indices of the bases of layer `l` whose support overlaps (with positive area)
    /// a box centred at `c` with half-extents `half`, in index order.
    pub fn overlapping_in_layer(&self, l: usize, c: [Real; 2], half: [Real; 2]) -> Vec<usize> {
        let layer = &self.layers[l];
        let rx = layer.range_within(c[0], half[0] + layer.half[0], 0);
        let ry = layer.range_within(c[1], half[1] + layer.half[1], 1);
        let mut out = Vec::new();
        for j in ry {
            for i in rx.clone() {
                if let Some(f) = layer.flat([i, j]) {
                    out.push(f);
                }
            }
        }
        out
    }

    /// Flat indices of every basis (all layers) overlapping basis `flat`, sorted,
    /// including `flat` itself.
    pub fn overlapping(&self, flat: usize) -> Vec<usize> {
        let (l, idx) = self.locate(flat);
        let layer = &self.layers[l];
        let c = layer.centre(idx);
        let mut out = Vec::new();
        for m in 0..self.layers.len() {
            out.extend(self.overlapping_in_layer(m, c, layer.half));
        }
        out.sort_unstable();
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> Lattice {
        Lattice::new(LatticeSpec {
            lo: [0.0, 0.0],
            hi: [2.0, 1.5],
            levels: 2,
            ..LatticeSpec::default()
        })
        .unwrap()
    }

    #[test]
    fn smoke_lattice_layout_offsets_and_indexing() {
        let lat = small();
        assert_eq!(lat.layers().len(), 2);
        let (l0, l1) = (&lat.layers()[0], &lat.layers()[1]);
        assert_eq!((l0.k, l1.k), ([1, 1], [2, 2]));
        // Eq. 3.28: o(1) = 0, o(2) = φ/4.
        assert_eq!(l0.offset, [0.0, 0.0]);
        assert_eq!(l1.offset, [0.0625, 0.0625]);
        assert_eq!(layer_offset(0.25, 4), 0.25 * 0.25 * (1.0 + 0.5));
        // k = 1 in [0,2]×[0,1.5], φ = 1/4: centres 0.5..1.5 step 0.25 (5) × 0.5..1.0 (3).
        assert_eq!(l0.n, [5, 3]);
        for flat in 0..lat.len() {
            let (l, idx) = lat.locate(flat);
            assert_eq!(lat.layers()[l].flat(idx), Some(flat));
            let c = lat.centre(flat);
            let h = lat.layers()[l].half;
            assert!(c[0] - h[0] >= -1e-12 && c[0] + h[0] <= 2.0 + 1e-12);
            assert!(c[1] - h[1] >= -1e-12 && c[1] + h[1] <= 1.5 + 1e-12);
        }
        let groups = lat.colour_groups();
        assert_eq!(groups.len(), 8);
        assert_eq!(groups.iter().map(Vec::len).sum::<usize>(), lat.len());
        assert!(Lattice::new(LatticeSpec {
            hi: [0.5, 0.5],
            ..LatticeSpec::default()
        })
        .is_err());
        assert!(Lattice::new(LatticeSpec {
            lo: [0.0, Real::NAN],
            ..LatticeSpec::default()
        })
        .is_err());
    }

    #[test]
    fn smoke_lattice_velocity_matches_brute_force() {
        let lat = small();
        let coeffs: Vec<Real> = (0..lat.len())
            .map(|i| ((i * 37 % 11) as Real) - 5.0)
            .collect();
        for p in 0..50 {
            let x = [0.04 * p as Real, 0.031 * p as Real];
            let fast = lat.velocity(&coeffs, x);
            let mut slow = [0.0, 0.0];
            for (i, c) in coeffs.iter().enumerate() {
                let b = lat.basis_velocity(i, x);
                slow[0] += c * b[0];
                slow[1] += c * b[1];
            }
            assert!((fast[0] - slow[0]).abs() < 1e-12 && (fast[1] - slow[1]).abs() < 1e-12);
        }
    }
}
