//! 3D interaction coefficients without per-pair storage (thesis §3.5.4, Table 3.2).
//!
//! The lattice is regular, so (BᵀB)_ij (§3.5.1), t_ij (Eq. 3.21) and r_ij (Eq. 3.24)
//! depend only on the layer pair, the alignments and the relative lattice offset. For a
//! row i at absolute index I of layer l_i and a column layer l_j = l_i + e, write
//! I = R Q + ρ with R = 2^max(−e, 0) and ρ ∈ [0, R)³; the columns are J = 2^max(e, 0) Q + D
//! and c_j − c_i depends only on (e, ρ, D). Every distinct value is computed once at the
//! normalised scale (m = min(k) → 1, offsets × m) and rescaled by m^α with Table 3.2's 3D
//! exponents: 0 for BᵀB, 3/2 for t, 5/2 for r. The stencil lists also carry the linear
//! flat-index offset of each column, so rows away from the layer boundary are applied by
//! pure index arithmetic.
//!
//! Quadrature exploits the extruded structure: every component of a basis is a sum of 9
//! products of 1D atoms (see [`crate::smoke::model::lattice_3d`]), so BᵀB and t are sums of products of
//! 1D integrals (12-point Gauss–Legendre on pieces of ≤ 1/(4 max m), ~1e-15). r has the
//! non-separable weight 1/‖x − c_i‖²: it is a 3D product Gauss rule on the support
//! intersection, split at c_i, with the basis evaluated separably on the product grid.
//!
//! The normalised values are the [`Dictionary3`], keyed by (e, ρ, D) and computed lazily
//! per layer difference e; it depends only on φ, the layer offsets, the basis expansion
//! and the quadrature rules, so one saved dictionary ([`crate::smoke::model::dictionary_file`]) serves any
//! domain, coarsest frequency and level count, and [`Stencils::from_dictionary`] rescales
//! it for a lattice.
//!
//! t_ij and r_ij depend on the alignment of b_j only (S_i is a cube whatever b_i's axis).
//! Same-layer same-colour Gram entries (exact orthogonality, [`Lattice3::colour_of`]) are
//! checked to be below 1e-10 and stored as structural zeros; other entries below 1e-13
//! (zeros by the odd/even symmetry of the templates) are dropped.

use crate::math::Real;
use crate::smoke::basis::analytic::{Axis, Tiling};
use crate::smoke::basis::tabulated::gauss_legendre;
use crate::smoke::model::dictionary_file::{self, FileError, Params, Value};
use crate::smoke::model::lattice_3d::{Atoms, Expansion, Lattice3, Layer3};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::io::{Read, Write};

/// Gram entries below this are dropped (symmetry zeros up to rounding).
pub const DROP: Real = 1e-13;
/// Largest quadrature value accepted for a claimed-orthogonal same-colour pair.
pub const ORTHO_TOL: Real = 1e-10;
/// Table 3.2, 3D exponents.
pub const ALPHA_GRAM: Real = 0.0;
pub const ALPHA_T: Real = 1.5;
pub const ALPHA_R: Real = 2.5;
const SNAP: Real = 1e-9;

/// One term of a basis component: coefficient and atom index per global axis.
#[derive(Clone, Copy, Debug)]
struct Term {
    comp: usize,
    coef: Real,
    atom: [usize; 3],
}

/// The 18 terms of the basis aligned with `axis` (k = 1): component p0 with atoms
/// sin(a_i) ⊗ cos(a_j) ⊗ g, component p1 with cos(a_i) ⊗ sin(a_j) ⊗ g.
fn terms(e: &Expansion, axis: usize) -> Vec<Term> {
    let [p0, p1] = Axis::ALL[axis].plane();
    let mut out = Vec::with_capacity(18);
    for i in 0..3 {
        for j in 0..3 {
            let mut a = [0usize; 3];
            a[p0] = i;
            a[p1] = 3 + j;
            a[axis] = 6;
            out.push(Term {
                comp: p0,
                coef: e.alpha0[i][j],
                atom: a,
            });
            let mut b = [0usize; 3];
            b[p0] = 3 + i;
            b[p1] = j;
            b[axis] = 6;
            out.push(Term {
                comp: p1,
                coef: e.alpha1[i][j],
                atom: b,
            });
        }
    }
    out
}

/// Gauss nodes on [lo, hi] split at `splits` and into pieces of at most `maxlen`.
fn nodes(
    lo: Real,
    hi: Real,
    maxlen: Real,
    splits: &[Real],
    gl: &[(Real, Real)],
) -> Vec<(Real, Real)> {
    let mut brk = vec![lo, hi];
    brk.extend(splits.iter().copied().filter(|&s| s > lo && s < hi));
    brk.sort_by(Real::total_cmp);
    let mut out = Vec::new();
    for w in brk.windows(2) {
        let len = w[1] - w[0];
        if len <= 0.0 {
            continue;
        }
        let pieces = (len / maxlen).ceil().max(1.0) as usize;
        let h = len / pieces as Real;
        for p in 0..pieces {
            let a = w[0] + p as Real * h;
            for &(x, wt) in gl {
                out.push((a + 0.5 * h * (x + 1.0), 0.5 * h * wt));
            }
        }
    }
    out
}

/// Per-axis 1D integrals of a pair at scales (mi, mj), j offset by δ from i (centred at
/// 0): M[f][g] = ∫ f_i(mi x) g_j(mj (x − δ)) dx and J[g] = ∫ g_j(mj (x − δ)) dx over the
/// intersection of the two supports.
fn axis_integrals(
    mi: Real,
    mj: Real,
    delta: Real,
    gl: &[(Real, Real)],
) -> ([[Real; 7]; 7], [Real; 7]) {
    let (hi, hj) = (0.5 / mi, 0.5 / mj);
    let lo = (-hi).max(delta - hj);
    let up = hi.min(delta + hj);
    let mut m = [[0.0; 7]; 7];
    let mut j = [0.0; 7];
    if up <= lo {
        return (m, j);
    }
    for (x, w) in nodes(lo, up, PIECE / mi.max(mj), &[], gl) {
        let a = Atoms::at(mi * x);
        let b = Atoms::at(mj * (x - delta));
        for g in 0..7 {
            let bg = w * b.get(g);
            j[g] += bg;
            for (f, row) in m.iter_mut().enumerate() {
                row[g] += a.get(f) * bg;
            }
        }
    }
    (m, j)
}

/// Interaction values of one relative position (at the given scales): Gram for every
/// (a_i, a_j) pair (row-major 3 × 3), t and r for every a_j.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PairValues {
    pub gram: [[Real; 3]; 3],
    pub t: [[Real; 3]; 3],
    pub r: [[Real; 3]; 3],
}

/// Direct computation of all coefficients of bases at scales (mi, mj) (frequencies), b_j
/// offset by δ = c_j − c_i. Used both for the normalised stencil values and, in tests, for
/// pairs at their own scale (Table 3.2 check).
pub fn pair_values(e: &Expansion, mi: Real, mj: Real, delta: [Real; 3]) -> PairValues {
    let gl12 = gauss_legendre(GAUSS_SEP);
    let ax: Vec<_> = (0..3)
        .map(|a| axis_integrals(mi, mj, delta[a], &gl12))
        .collect();
    let ts: Vec<Vec<Term>> = (0..3).map(|a| terms(e, a)).collect();
    let amp = (mi * mj).powf(1.5);
    let mut out = PairValues::default();
    for ai in 0..3 {
        for aj in 0..3 {
            let mut s = 0.0;
            for p in &ts[ai] {
                for q in ts[aj].iter().filter(|q| q.comp == p.comp) {
                    let v = ax[0].0[p.atom[0]][q.atom[0]]
                        * ax[1].0[p.atom[1]][q.atom[1]]
                        * ax[2].0[p.atom[2]][q.atom[2]];
                    s += p.coef * q.coef * v;
                }
            }
            out.gram[ai][aj] = amp * s;
        }
    }
    // t_ij = ∫_{S_i} b_j / |S_i|, |S_i| = mi⁻³ (Eq. 3.21).
    let tamp = mj.powf(1.5) * mi * mi * mi;
    for aj in 0..3 {
        for q in &ts[aj] {
            out.t[aj][q.comp] +=
                tamp * q.coef * ax[0].1[q.atom[0]] * ax[1].1[q.atom[1]] * ax[2].1[q.atom[2]];
        }
    }
    // r_ij = ∫_{S_i} (x − c_i) × b_j / ‖x − c_i‖² / |S_i| (Eq. 3.24).
    let gl6 = gauss_legendre(GAUSS_R);
    let (hi, hj) = (0.5 / mi, 0.5 / mj);
    let mut nd: Vec<Vec<(Real, Real)>> = Vec::with_capacity(3);
    for &d in &delta {
        let lo = (-hi).max(d - hj);
        let up = hi.min(d + hj);
        if up <= lo {
            return out;
        }
        nd.push(nodes(lo, up, PIECE / mi.max(mj), &[0.0], &gl6));
    }
    let atoms: Vec<Vec<Atoms>> = (0..3)
        .map(|a| {
            nd[a]
                .iter()
                .map(|&(x, _)| Atoms::at(mj * (x - delta[a])))
                .collect()
        })
        .collect();
    let ampj = mj.powf(1.5) * mi * mi * mi;
    for aj in 0..3 {
        let [p0, p1] = Axis::ALL[aj].plane();
        let (n0, n1) = (nd[p0].len(), nd[p1].len());
        let mut pl = vec![[0.0; 2]; n0 * n1];
        for i0 in 0..n0 {
            let u = &atoms[p0][i0];
            let mut a0 = [0.0; 3];
            let mut a1 = [0.0; 3];
            for h in 0..3 {
                for j in 0..3 {
                    a0[j] += e.alpha0[h][j] * u.s[h];
                    a1[j] += e.alpha1[h][j] * u.c[h];
                }
            }
            for i1 in 0..n1 {
                let v = &atoms[p1][i1];
                pl[i0 * n1 + i1] = [
                    a0[0] * v.c[0] + a0[1] * v.c[1] + a0[2] * v.c[2],
                    a1[0] * v.s[0] + a1[1] * v.s[1] + a1[2] * v.s[2],
                ];
            }
        }
        let mut r = [0.0; 3];
        let mut idx = [0usize; 3];
        for (iz, &(z, wz)) in nd[2].iter().enumerate() {
            idx[2] = iz;
            for (iy, &(y, wy)) in nd[1].iter().enumerate() {
                idx[1] = iy;
                for (ix, &(x, wx)) in nd[0].iter().enumerate() {
                    idx[0] = ix;
                    let g = atoms[aj][idx[aj]].g;
                    if g == 0.0 {
                        continue;
                    }
                    let p = pl[idx[p0] * n1 + idx[p1]];
                    let mut b = [0.0; 3];
                    b[p0] = g * p[0];
                    b[p1] = g * p[1];
                    let d = [x, y, z];
                    let rr = x * x + y * y + z * z;
                    let w = wx * wy * wz / rr;
                    r[0] += w * (d[1] * b[2] - d[2] * b[1]);
                    r[1] += w * (d[2] * b[0] - d[0] * b[2]);
                    r[2] += w * (d[0] * b[1] - d[1] * b[0]);
                }
            }
        }
        out.r[aj] = r.map(|v| v * ampj);
    }
    out
}

/// One Gram column of a stencil row.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GEntry {
    /// Flat-index offset from the row's base (3 · linear node offset + a_j).
    pub lin: i64,
    /// Node offset D.
    pub d: [i64; 3],
    pub aj: usize,
    pub v: Real,
}

/// One transport/rotation column of a stencil row.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TEntry {
    pub lin: i64,
    pub d: [i64; 3],
    pub aj: usize,
    pub t: [Real; 3],
    pub r: [Real; 3],
}

/// Entries of one (row class) with the bounding box of their offsets.
#[derive(Clone, Debug, Default)]
pub struct List<E> {
    pub entries: Vec<E>,
    pub dmin: [i64; 3],
    pub dmax: [i64; 3],
    /// Packed (flat offset, value) of Gram lists for the interior fast path.
    pub packed: Vec<(i64, Real)>,
}

impl<E> List<E> {
    fn new(entries: Vec<E>, d: impl Fn(&E) -> [i64; 3]) -> Self {
        let mut dmin = [i64::MAX; 3];
        let mut dmax = [i64::MIN; 3];
        for e in &entries {
            let v = d(e);
            for a in 0..3 {
                dmin[a] = dmin[a].min(v[a]);
                dmax[a] = dmax[a].max(v[a]);
            }
        }
        List {
            entries,
            dmin,
            dmax,
            packed: Vec::new(),
        }
    }
}

/// The stencils of one (row layer, column layer) pair.
#[derive(Clone, Debug)]
pub struct PairStencil {
    /// R: row index I = R Q + ρ.
    pub down: i64,
    /// Column base J0 = up · Q.
    pub up: i64,
    /// Gram lists indexed a_i · R³ + ρ-linear.
    pub gram: Vec<List<GEntry>>,
    /// t/r lists indexed by ρ-linear.
    pub tr: Vec<List<TEntry>>,
}

impl PairStencil {
    /// (column base J0, residue-linear index) of row index I. Always inlined: it runs
    /// between the entry loops of [`visit_fold`]'s callers, and out of line it is a call
    /// there, across which the loops' sums must leave the registers.
    #[inline(always)]
    pub fn base(&self, idx: [i64; 3]) -> ([i64; 3], usize) {
        // Written out, not with array maps ([`Layer3::node_flat`]).
        let (r, up) = (self.down, self.up);
        let rho = [
            idx[0].rem_euclid(r),
            idx[1].rem_euclid(r),
            idx[2].rem_euclid(r),
        ];
        let q = [
            idx[0].div_euclid(r),
            idx[1].div_euclid(r),
            idx[2].div_euclid(r),
        ];
        (
            [q[0] * up, q[1] * up, q[2] * up],
            (rho[0] + r * (rho[1] + r * rho[2])) as usize,
        )
    }
}

/// Calls `f(flat_j, entry)` for every entry of `list` whose column node J0 + D exists.
#[inline(always)]
pub fn visit<E>(
    layer: &Layer3,
    list: &List<E>,
    j0: [i64; 3],
    lin: impl Fn(&E) -> (i64, [i64; 3], usize),
    mut f: impl FnMut(usize, &E),
) {
    visit_fold(layer, list, j0, lin, (), |(), j, e| f(j, e))
}

/// The flat index of column node J0 when every entry of `list` lands inside `layer` (the
/// fast path: column j = base + the entry's flat offset), else `None` (each entry's node is
/// checked).
#[inline(always)]
fn whole_base<E>(layer: &Layer3, list: &List<E>, j0: [i64; 3]) -> Option<i64> {
    let inside = (0..3).all(|a| {
        j0[a] + list.dmin[a] >= layer.lo[a]
            && j0[a] + list.dmax[a] < layer.lo[a] + layer.n[a] as i64
    });
    // Written out, not with an array map ([`Layer3::node_flat`]).
    let rel = [
        j0[0] - layer.lo[0],
        j0[1] - layer.lo[1],
        j0[2] - layer.lo[2],
    ];
    inside.then(|| layer.first as i64 + 3 * layer.lin(rel))
}

/// [`visit`] that threads `acc` through the calls (`acc = f(acc, flat_j, entry)`) and
/// returns it. Sums carried this way stay in registers: captured by a closure, some builds
/// kept them in memory across the loop (a store and reload per entry), and basis
/// advection took 1.7× as long (0.6 → 1.0 s a frame on the Table 3.3 plume) after a
/// change to unrelated code moved the crate's codegen units.
#[inline(always)]
pub fn visit_fold<E, A>(
    layer: &Layer3,
    list: &List<E>,
    j0: [i64; 3],
    lin: impl Fn(&E) -> (i64, [i64; 3], usize),
    mut acc: A,
    mut f: impl FnMut(A, usize, &E) -> A,
) -> A {
    if list.entries.is_empty() {
        return acc;
    }
    if let Some(base) = whole_base(layer, list, j0) {
        for e in &list.entries {
            acc = f(acc, (base + lin(e).0) as usize, e);
        }
    } else {
        for e in &list.entries {
            let (_, d, aj) = lin(e);
            if let Some(n) = layer.node_flat([j0[0] + d[0], j0[1] + d[1], j0[2] + d[2]]) {
                acc = f(acc, n + aj, e);
            }
        }
    }
    acc
}

/// Problems building the stencils.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum StencilError {
    #[error("claimed-orthogonal same-colour pair (layer {layer}, axis {axis}, offset {d:?}) has Gram {v:e}")]
    NotOrthogonal {
        layer: usize,
        axis: usize,
        d: [i64; 3],
        v: Real,
    },
    #[error("{0}")]
    Dictionary(String),
}

/// All stencils of a lattice: `pairs[li · L + lj]`, plus (BᵀB)_ii per layer and axis.
#[derive(Clone, Debug)]
pub struct Stencils {
    pub layers: usize,
    pub pairs: Vec<PairStencil>,
    pub diag: Vec<[Real; 3]>,
    /// Distinct normalised positions computed for this build (0 when every value came
    /// from a [`Dictionary3`]).
    pub computed: usize,
}

/// A normalised position (ρ, D, δ).
type Position = ([i64; 3], [i64; 3], [Real; 3]);
/// A position (ρ, D) with its values.
type Valued = ([i64; 3], [i64; 3], PairValues);

/// Normalised positions of level difference e: (R, up, positions).
fn positions(tiling: Tiling, offset: bool, e: i32) -> (i64, i64, Vec<Position>) {
    let phi = tiling.phi();
    let mi = (1i64 << (-e).max(0)) as Real;
    let mj = (1i64 << e.max(0)) as Real;
    let (si, sj) = (phi / mi, phi / mj);
    let odiff = if offset {
        0.5 * phi * (1.0 / mi - 1.0 / mj)
    } else {
        0.0
    };
    let reach = 0.5 / mi + 0.5 / mj;
    let down = 1i64 << (-e).max(0);
    let up = 1i64 << e.max(0);
    let mut out = Vec::new();
    for rz in 0..down {
        for ry in 0..down {
            for rx in 0..down {
                let rho = [rx, ry, rz];
                let mut rng = [(0i64, 0i64); 3];
                for a in 0..3 {
                    let base = odiff - rho[a] as Real * si;
                    let lo = ((-reach - base) / sj + SNAP).floor() as i64 + 1;
                    let hi = ((reach - base) / sj - SNAP).ceil() as i64 - 1;
                    rng[a] = (lo, hi);
                }
                for dz in rng[2].0..=rng[2].1 {
                    for dy in rng[1].0..=rng[1].1 {
                        for dx in rng[0].0..=rng[0].1 {
                            let d = [dx, dy, dz];
                            let delta =
                                [0, 1, 2].map(|a| odiff + d[a] as Real * sj - rho[a] as Real * si);
                            out.push((rho, d, delta));
                        }
                    }
                }
            }
        }
    }
    (down, up, out)
}

/// Whether two same-layer bases at node offset d (same alignment a) share a colour.
pub fn same_colour(tiling: Tiling, a: usize, d: [i64; 3]) -> bool {
    if d == [0, 0, 0] {
        return false;
    }
    let [p0, p1] = Axis::ALL[a].plane();
    match tiling {
        Tiling::Quarter => d[p0] % 2 == 0 && d[p1] % 2 == 0 && d[a] % 4 == 0,
        Tiling::Half => d[a] % 2 == 0,
    }
}

/// Bump when the quadrature or the basis evaluation change the stored values.
pub const REVISION: u64 = 1;
/// Gauss–Legendre points per piece of the separable integrals (BᵀB, t) and of r.
const GAUSS_SEP: usize = 12;
const GAUSS_R: usize = 6;
/// Longest quadrature piece, in units of the finer support.
const PIECE: Real = 0.25;
/// Bytes of one stored position: ρ, D (6 × i64) and 27 values (f64).
const RECORD: usize = 48 + 27 * 8;

/// Problems of a 3D dictionary.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Dictionary3Error {
    #[error("dictionary is for {file}, the lattice uses {run}")]
    Lattice { file: String, run: String },
    #[error("dictionary lacks layer difference {0} (fill it for this lattice first)")]
    Missing(i32),
    #[error(transparent)]
    File(#[from] FileError),
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

/// The 3D interaction dictionary (§3.5.4): the normalised values of every relative position
/// (ρ, D) of every layer difference e = l_j − l_i, computed lazily per e. The values depend
/// on φ, the layer offsets (Eq. 3.28) and the basis expansion only, so one dictionary
/// serves every domain, coarsest frequency and level count of those; [`Stencils`] rescale
/// them by Table 3.2 for a given lattice.
#[derive(Clone, Debug, PartialEq)]
pub struct Dictionary3 {
    tiling: Tiling,
    offset: bool,
    expansion: u64,
    by_e: BTreeMap<i32, Vec<Valued>>,
}

fn tiling_name(t: Tiling, offset: bool) -> String {
    format!(
        "phi = {}{}",
        t.phi(),
        if offset {
            " with offsets"
        } else {
            " without offsets"
        }
    )
}

fn expansion_hash(e: &Expansion) -> u64 {
    dictionary_file::hash_reals(e.alpha0.iter().chain(&e.alpha1).flatten().copied())
}

impl Dictionary3 {
    /// An empty dictionary for the tiling, offsets and expansion of `lat`.
    pub fn for_lattice(lat: &Lattice3) -> Dictionary3 {
        Dictionary3 {
            tiling: lat.spec().tiling,
            offset: lat.spec().offset,
            expansion: expansion_hash(lat.expansion()),
            by_e: BTreeMap::new(),
        }
    }

    /// Layer differences present.
    pub fn differences(&self) -> impl Iterator<Item = i32> + '_ {
        self.by_e.keys().copied()
    }
    /// Number of stored positions.
    pub fn len(&self) -> usize {
        self.by_e.values().map(Vec::len).sum()
    }
    pub fn is_empty(&self) -> bool {
        self.by_e.is_empty()
    }

    fn check(&self, lat: &Lattice3) -> Result<(), Dictionary3Error> {
        let spec = lat.spec();
        if spec.tiling != self.tiling || spec.offset != self.offset {
            return Err(Dictionary3Error::Lattice {
                file: tiling_name(self.tiling, self.offset),
                run: tiling_name(spec.tiling, spec.offset),
            });
        }
        if expansion_hash(lat.expansion()) != self.expansion {
            return Err(Dictionary3Error::Lattice {
                file: format!("basis expansion {:016x}", self.expansion),
                run: format!("{:016x}", expansion_hash(lat.expansion())),
            });
        }
        Ok(())
    }

    /// Compute the layer differences `lat` needs that are missing; returns the number of
    /// positions computed (0: every lookup answered from the dictionary).
    pub fn fill(&mut self, lat: &Lattice3) -> Result<usize, Dictionary3Error> {
        self.check(lat)?;
        let nl = lat.layers().len() as i32;
        let mut computed = 0;
        for e in -(nl - 1)..=(nl - 1) {
            if self.by_e.contains_key(&e) {
                continue;
            }
            let (_, _, pos) = positions(self.tiling, self.offset, e);
            let mi = (1i64 << (-e).max(0)) as Real;
            let mj = (1i64 << e.max(0)) as Real;
            let ex = lat.expansion();
            let vals: Vec<PairValues> = pos
                .par_iter()
                .map(|&(_, _, delta)| pair_values(ex, mi, mj, delta))
                .collect();
            computed += pos.len();
            self.by_e.insert(
                e,
                pos.into_iter()
                    .zip(vals)
                    .map(|((r, d, _), v)| (r, d, v))
                    .collect(),
            );
        }
        Ok(computed)
    }

    fn params(&self) -> Params {
        vec![
            ("revision", Value::Int(REVISION)),
            ("phi", Value::Real(self.tiling.phi())),
            ("offset", Value::Bool(self.offset)),
            ("expansion", Value::Hash(self.expansion)),
            ("gauss_separable", Value::Int(GAUSS_SEP as u64)),
            ("gauss_rotation", Value::Int(GAUSS_R as u64)),
            ("piece", Value::Real(PIECE)),
        ]
    }

    /// Write in the format of [`crate::smoke::model::dictionary_file`] (dimension 3). Payload: the number of
    /// layer differences (u32), then per difference e (ascending) e (i32), the position
    /// count (u64) and per position ρ, D (6 × i64) and the normalised values BᵀB[a_i][a_j],
    /// t[a_j][·], r[a_j][·] (27 × f64, row-major): 264 bytes.
    pub fn save(&self, w: &mut impl Write) -> Result<(), Dictionary3Error> {
        let mut buf = Vec::with_capacity(4 + self.len() * RECORD + 12 * self.by_e.len());
        buf.extend_from_slice(&(self.by_e.len() as u32).to_le_bytes());
        for (e, vals) in &self.by_e {
            buf.extend_from_slice(&e.to_le_bytes());
            buf.extend_from_slice(&(vals.len() as u64).to_le_bytes());
            for (rho, d, v) in vals {
                for x in rho.iter().chain(d) {
                    buf.extend_from_slice(&x.to_le_bytes());
                }
                for x in v.gram.iter().chain(&v.t).chain(&v.r).flatten() {
                    buf.extend_from_slice(&x.to_le_bytes());
                }
            }
        }
        dictionary_file::write(w, 3, &self.params(), &buf)?;
        Ok(())
    }

    /// Read a dictionary written by [`Dictionary3::save`] that must fit `lat` (same φ,
    /// offsets, expansion and quadrature). Every position list is checked against the one
    /// this build enumerates; other parameters, truncation and corruption are errors.
    pub fn load(r: &mut impl Read, lat: &Lattice3) -> Result<Dictionary3, Dictionary3Error> {
        let mut d = Dictionary3::for_lattice(lat);
        let p = dictionary_file::read(r, 3, &d.params())?;
        let bad = |m: String| Dictionary3Error::File(FileError::Corrupt(m));
        let short = || bad("payload shorter than its counts".into());
        if p.len() < 4 {
            return Err(short());
        }
        let ne = u32::from_le_bytes([p[0], p[1], p[2], p[3]]);
        let max_e = crate::smoke::model::lattice_3d::MAX_LEVELS3 as i32 - 1;
        if ne > 2 * max_e as u32 + 1 {
            return Err(bad(format!("{ne} layer differences")));
        }
        let mut at = 4usize;
        for _ in 0..ne {
            if p.len() < at + 12 {
                return Err(short());
            }
            let e = i32::from_le_bytes([p[at], p[at + 1], p[at + 2], p[at + 3]]);
            let n = dictionary_file::u64_at(&p, at + 4);
            at += 12;
            if e.abs() > max_e || d.by_e.contains_key(&e) {
                return Err(bad(format!("layer difference {e}")));
            }
            // The expected positions bound the count before anything is allocated for it.
            let (_, _, want) = positions(d.tiling, d.offset, e);
            if n != want.len() as u64 {
                return Err(bad(format!(
                    "layer difference {e}: {n} positions, expected {}",
                    want.len()
                )));
            }
            if ((p.len() - at) as u64) < n * RECORD as u64 {
                return Err(short());
            }
            let mut vals = Vec::with_capacity(want.len());
            for (k, &(wr, wd, _)) in want.iter().enumerate() {
                let rec = &p[at..at + RECORD];
                at += RECORD;
                let i = |o: usize| dictionary_file::u64_at(rec, 8 * o) as i64;
                let (rho, dd) = ([i(0), i(1), i(2)], [i(3), i(4), i(5)]);
                if rho != wr || dd != wd {
                    return Err(bad(format!(
                        "layer difference {e}, position {k}: offset {rho:?}/{dd:?}, expected {wr:?}/{wd:?}"
                    )));
                }
                let f = |o: usize| f64::from_bits(dictionary_file::u64_at(rec, 48 + 8 * o));
                let m = |o: usize| -> [[Real; 3]; 3] {
                    std::array::from_fn(|a| std::array::from_fn(|b| f(o + 3 * a + b)))
                };
                let v = PairValues {
                    gram: m(0),
                    t: m(9),
                    r: m(18),
                };
                if !v
                    .gram
                    .iter()
                    .chain(&v.t)
                    .chain(&v.r)
                    .flatten()
                    .all(|x| x.is_finite())
                {
                    return Err(bad(format!(
                        "layer difference {e}, position {k}: non-finite value"
                    )));
                }
                vals.push((rho, dd, v));
            }
            d.by_e.insert(e, vals);
        }
        if at != p.len() {
            return Err(bad("bytes after the last position".into()));
        }
        Ok(d)
    }
}

impl Stencils {
    /// The stencils of `lat` from a fresh dictionary.
    pub fn build(lat: &Lattice3) -> Result<Stencils, StencilError> {
        let mut dict = Dictionary3::for_lattice(lat);
        let computed = dict
            .fill(lat)
            .map_err(|e| StencilError::Dictionary(e.to_string()))?;
        let mut st = Stencils::from_dictionary(lat, &dict)?;
        st.computed = computed;
        Ok(st)
    }

    /// The stencils of `lat` from the normalised values of `dict` (which must hold every
    /// layer difference of `lat`, see [`Dictionary3::fill`]), rescaled by Table 3.2.
    pub fn from_dictionary(lat: &Lattice3, dict: &Dictionary3) -> Result<Stencils, StencilError> {
        dict.check(lat)
            .map_err(|e| StencilError::Dictionary(e.to_string()))?;
        let nl = lat.layers().len();
        let spec = lat.spec();
        let mut by_e: BTreeMap<i32, (i64, i64, &[Valued])> = BTreeMap::new();
        for e in -(nl as i32 - 1)..=(nl as i32 - 1) {
            let vals = dict.by_e.get(&e).ok_or_else(|| {
                StencilError::Dictionary(Dictionary3Error::Missing(e).to_string())
            })?;
            by_e.insert(e, (1i64 << (-e).max(0), 1i64 << e.max(0), vals.as_slice()));
        }
        let layers = lat.layers();
        let mut pairs = Vec::with_capacity(nl * nl);
        let mut diag = vec![[0.0; 3]; nl];
        for li in 0..nl {
            for lj in 0..nl {
                let e = lj as i32 - li as i32;
                let (down, up, vals) = &by_e[&e];
                let vals = *vals;
                let m = layers[li].k.min(layers[lj].k) as Real;
                let (st, sr) = (m.powf(ALPHA_T), m.powf(ALPHA_R));
                let sg = m.powf(ALPHA_GRAM);
                let nres = (down * down * down) as usize;
                let mut gram: Vec<Vec<GEntry>> = vec![Vec::new(); 3 * nres];
                let mut tr: Vec<Vec<TEntry>> = vec![Vec::new(); nres];
                let lj_layer = &layers[lj];
                for (rho, d, v) in vals {
                    let rl = (rho[0] + down * (rho[1] + down * rho[2])) as usize;
                    let node = 3 * lj_layer.lin(*d);
                    for aj in 0..3 {
                        tr[rl].push(TEntry {
                            lin: node + aj as i64,
                            d: *d,
                            aj,
                            t: v.t[aj].map(|x| x * st),
                            r: v.r[aj].map(|x| x * sr),
                        });
                        for ai in 0..3 {
                            let g = v.gram[ai][aj] * sg;
                            if li == lj && ai == aj && *d == [0, 0, 0] {
                                diag[li][ai] = g;
                            }
                            if li == lj && ai == aj && same_colour(spec.tiling, ai, *d) {
                                if g.abs() > ORTHO_TOL {
                                    return Err(StencilError::NotOrthogonal {
                                        layer: li,
                                        axis: ai,
                                        d: *d,
                                        v: g,
                                    });
                                }
                                continue;
                            }
                            if g.abs() <= DROP {
                                continue;
                            }
                            gram[ai * nres + rl].push(GEntry {
                                lin: node + aj as i64,
                                d: *d,
                                aj,
                                v: g,
                            });
                        }
                    }
                }
                pairs.push(PairStencil {
                    down: *down,
                    up: *up,
                    gram: gram
                        .into_iter()
                        .map(|v| {
                            let mut l = List::new(v, |e| e.d);
                            l.packed = l.entries.iter().map(|e| (e.lin, e.v)).collect();
                            l
                        })
                        .collect(),
                    tr: tr.into_iter().map(|v| List::new(v, |e| e.d)).collect(),
                });
            }
        }
        Ok(Stencils {
            layers: nl,
            pairs,
            diag,
            computed: 0,
        })
    }

    #[inline(always)]
    pub fn pair(&self, li: usize, lj: usize) -> &PairStencil {
        &self.pairs[li * self.layers + lj]
    }

    /// Number of stored Gram and t/r entries (memory estimate: 48 and 88 bytes each).
    pub fn entries(&self) -> (usize, usize) {
        let g = self
            .pairs
            .iter()
            .flat_map(|p| &p.gram)
            .map(|l| l.entries.len())
            .sum();
        let t = self
            .pairs
            .iter()
            .flat_map(|p| &p.tr)
            .map(|l| l.entries.len())
            .sum();
        (g, t)
    }

    /// Calls `f(j, G_ij)` for every stored Gram entry of row i (node `idx` of layer li,
    /// alignment ai), restricted to column layers `cols`.
    ///
    /// Always inlined: it is the inner loop of the projection (BᵀB c, most of a 3D frame),
    /// and when the compiler left it out of line, with `f` called through a closure per
    /// entry, the 3D plume's projection took 2× as long (the slowdown that came and went
    /// between builds of unrelated changes).
    #[inline(always)]
    pub fn gram_row(
        &self,
        lat: &Lattice3,
        li: usize,
        idx: [i64; 3],
        ai: usize,
        cols: std::ops::Range<usize>,
        mut f: impl FnMut(usize, Real),
    ) {
        self.gram_fold(lat, (li, idx, ai), cols, (), |(), j, g| f(j, g))
    }

    /// [`Stencils::gram_row`] for the row (li, idx, ai) = `row` (what
    /// [`Lattice3::locate`] returns), threading `acc` through the calls
    /// (`acc = f(acc, j, G_ij)`; [`visit_fold`]: sums that stay in registers).
    #[inline(always)]
    pub fn gram_fold<A>(
        &self,
        lat: &Lattice3,
        row: (usize, [i64; 3], usize),
        cols: std::ops::Range<usize>,
        mut acc: A,
        mut f: impl FnMut(A, usize, Real) -> A,
    ) -> A {
        let (li, idx, ai) = row;
        for lj in cols {
            let p = self.pair(li, lj);
            let (j0, rl) = p.base(idx);
            let nres = (p.down * p.down * p.down) as usize;
            let list = &p.gram[ai * nres + rl];
            let layer = &lat.layers()[lj];
            if list.entries.is_empty() {
                continue;
            }
            if let Some(base) = whole_base(layer, list, j0) {
                for &(l, v) in &list.packed {
                    acc = f(acc, (base + l) as usize, v);
                }
                continue;
            }
            acc = visit_fold(
                layer,
                list,
                j0,
                |e| (e.lin, e.d, e.aj),
                acc,
                |acc, j, e| f(acc, j, e.v),
            );
        }
        acc
    }

    /// Most entries [`Stencils::gram_row`] visits for the row (li, idx, ai) over every
    /// column layer: the lengths of its lists, before the box cuts them.
    pub fn gram_row_len(&self, li: usize, idx: [i64; 3], ai: usize) -> usize {
        (0..self.layers)
            .map(|lj| {
                let p = self.pair(li, lj);
                let (_, rl) = p.base(idx);
                let nres = (p.down * p.down * p.down) as usize;
                p.gram[ai * nres + rl].entries.len()
            })
            .sum()
    }

    /// Calls `f(j, t_ij, r_ij)` for every column of row i (any alignment of i).
    #[inline]
    pub fn tr_row(
        &self,
        lat: &Lattice3,
        li: usize,
        idx: [i64; 3],
        mut f: impl FnMut(usize, &[Real; 3], &[Real; 3]),
    ) {
        self.tr_fold(lat, li, idx, (), |(), j, t, r| f(j, t, r))
    }

    /// [`Stencils::tr_row`] threading `acc` through the calls ([`visit_fold`]: sums that
    /// stay in registers).
    #[inline(always)]
    pub fn tr_fold<A>(
        &self,
        lat: &Lattice3,
        li: usize,
        idx: [i64; 3],
        mut acc: A,
        mut f: impl FnMut(A, usize, &[Real; 3], &[Real; 3]) -> A,
    ) -> A {
        for lj in 0..self.layers {
            let p = self.pair(li, lj);
            let (j0, rl) = p.base(idx);
            acc = visit_fold(
                &lat.layers()[lj],
                &p.tr[rl],
                j0,
                |e| (e.lin, e.d, e.aj),
                acc,
                |acc, j, e| f(acc, j, &e.t, &e.r),
            );
        }
        acc
    }
}
