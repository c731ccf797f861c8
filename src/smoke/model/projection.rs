//! Force projection, thesis §3.5.1: f̃ = (BᵀB)⁻¹ Bᵀ f. The right-hand side ⟨b_i, f⟩ comes
//! from a field given as a function (quadrature on a grid of constant axial resolution
//! over each support, 32 in the thesis) or sampled at points (Σ_p w_p b_i(x_p) · f_p, e.g.
//! buoyancy at smoke particles). BᵀB is inverted by multicolour Gauss–Seidel (≤ 10 sweeps
//! by default): groups of mutually orthogonal bases (colour groups of [`Lattice`]) are
//! updated in parallel, which equals the sequential sweep bit for bit because same-group
//! Gram entries are structural zeros in [`Interactions`]. The relative residual
//! ‖f − BᵀB c‖ / ‖f‖ is reported after every sweep.
//!
//! [`Solver::Cg`] and [`Solver::CgJacobi`] solve the same active block by conjugate
//! gradients instead (not in the thesis): BᵀB is symmetric positive semi-definite, and CG
//! minimises the error in the norm (c − c*)ᵀBᵀB(c − c*) = ‖B(c − c*)‖², which is the
//! velocity error itself, so the near-null space that makes Gauss–Seidel crawl at φ = 1/4
//! costs it nothing. `Cg` is preconditioned by one symmetric multicolour Gauss–Seidel sweep
//! (the colour groups forward, then backward: symmetric, so CG stays CG), `CgJacobi` by the
//! diagonal. `Cg` runs in Eisenstat's form on a sweep-ordered copy of the rows when memory
//! allows ([`crate::smoke::model::split_cg`]): one product per iteration instead of three. Dot products are summed in fixed chunks, so results do not depend on the
//! thread count. Every solver works through [`ActiveGram`], which both models implement.

use crate::math::Real;
use crate::smoke::basis::tabulated::gauss_legendre;
use crate::smoke::model::interactions_2d::Interactions;
use crate::smoke::model::lattice_2d::Lattice;
use crate::smoke::model::split_cg::{self, Split};
use rayon::prelude::*;

/// The linear solver of the projection.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Solver {
    /// Multicolour Gauss–Seidel (the thesis).
    #[default]
    GaussSeidel,
    /// Conjugate gradients preconditioned by a symmetric Gauss–Seidel sweep. With memory
    /// for a sweep-ordered copy of the rows ([`GsParams::assemble_mb`]) an iteration
    /// costs about one Gram product (Eisenstat's form, [`crate::smoke::model::split_cg`]);
    /// without, a product and the two half-sweeps (about three sweeps).
    Cg,
    /// Conjugate gradients preconditioned by the diagonal; one iteration costs about one
    /// sweep.
    CgJacobi,
}

/// What one Gauss–Seidel update solves for (the sweeps of [`Solver::GaussSeidel`] and of
/// the `Cg` preconditioner, and the diagonal of `CgJacobi`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Blocks {
    /// One coefficient at a time (the thesis).
    #[default]
    Point,
    /// Every active basis on one lattice line of a 3D layer, along the axis the bases are
    /// aligned with, at once: an exact solve of the line's banded block of BᵀB (not in the
    /// thesis). At φ = 1/4 the near-null space of BᵀB alternates in sign along exactly these
    /// lines (four quarter-shifted cos² profiles span only three functions), which a point
    /// update barely touches. Costs the same row products as a point sweep. Models without
    /// lines ([`ActiveGram::lines`] is `None`, 2D) fall back to points.
    Line,
}

/// Projection solver parameters (named for the thesis' solver, which is the default).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GsParams {
    /// Which solver (default Gauss–Seidel).
    pub solver: Solver,
    /// Point or line updates (default point).
    pub blocks: Blocks,
    /// Most memory, in MiB, for copying the active block's rows once per solve: in model
    /// order when the model recomputes them at every product (3D: the same results,
    /// products 2–4× faster), in sweep order split at the diagonal blocks for
    /// [`Solver::Cg`] (2D and 3D: the same iterates up to rounding at a third of the cost
    /// per iteration). Default 4096, 0: never.
    pub assemble_mb: usize,
    /// Most sweeps, or CG iterations (default 10, the thesis' "no more than 10 Gauss–Seidel
    /// iterations").
    pub max_sweeps: usize,
    /// Stop when the relative residual falls below this (default 1e-10).
    pub tol: Real,
    /// Update each colour group in parallel (default true); false sweeps sequentially.
    pub parallel: bool,
    /// Sweeps between residual checks (default 1: after every sweep). A check costs about
    /// as much as a sweep; 0 checks only after the last sweep, so `tol` cannot stop early.
    pub residual_every: usize,
    /// ω of the sweeps, in (0, 2) (default 1: Gauss–Seidel). Each update adds ω times its
    /// correction: successive over- (ω > 1) or under-relaxation (ω < 1); `cg`'s symmetric
    /// sweep becomes SSOR(ω). `cg-jacobi` does not sweep and ignores it.
    pub relaxation: Real,
}

impl GsParams {
    /// Whether the residual is computed after sweep `k` (1-based) of at most `max_sweeps`.
    pub fn check_after(&self, k: usize) -> bool {
        k >= self.max_sweeps || (self.residual_every > 0 && k.is_multiple_of(self.residual_every))
    }
}

impl Default for GsParams {
    fn default() -> Self {
        GsParams {
            solver: Solver::GaussSeidel,
            blocks: Blocks::Point,
            assemble_mb: 4096,
            max_sweeps: 10,
            tol: 1e-10,
            parallel: true,
            residual_every: 1,
            relaxation: 1.0,
        }
    }
}

/// Why the sweeps stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stop {
    Converged,
    MaxSweeps,
    /// The right-hand side is zero (solution zero).
    ZeroRhs,
    /// A residual was not finite (non-finite input).
    NotFinite,
}

/// Residual curve and stop reason of one projection.
#[derive(Clone, Debug, PartialEq)]
pub struct GsReport {
    /// Relative residual before the first sweep and after every checked sweep
    /// ([`GsParams::residual_every`]; the last sweep is always checked). For CG, the
    /// recurrence residual (no extra Gram product).
    pub residuals: Vec<Real>,
    /// Sweeps, or CG iterations, done.
    pub sweeps: usize,
    pub stop: Stop,
}

/// ⟨b_i, f⟩ for every basis, f given as a function, by Gauss–Legendre (3 points) on
/// `res` × `res` cells over each support (`res` ≥ 1; 32 in the thesis).
pub fn rhs_from_fn<F>(lattice: &Lattice, f: F, res: usize) -> Vec<Real>
where
    F: Fn([Real; 2]) -> [Real; 2] + Sync,
{
    let res = res.max(1);
    let g = gauss_legendre(3);
    (0..lattice.len())
        .into_par_iter()
        .map(|i| {
            let (l, _) = lattice.locate(i);
            let half = lattice.layers()[l].half;
            let c = lattice.centre(i);
            let h = [2.0 * half[0] / res as Real, 2.0 * half[1] / res as Real];
            let mut sum = 0.0;
            for cy in 0..res {
                for cx in 0..res {
                    let m = [
                        c[0] - half[0] + (cx as Real + 0.5) * h[0],
                        c[1] - half[1] + (cy as Real + 0.5) * h[1],
                    ];
                    let mut cell = 0.0;
                    for (gy, wy) in &g {
                        for (gx, wx) in &g {
                            let x = [m[0] + 0.5 * h[0] * gx, m[1] + 0.5 * h[1] * gy];
                            let b = lattice.basis_velocity(i, x);
                            let v = f(x);
                            cell += wx * wy * (b[0] * v[0] + b[1] * v[1]);
                        }
                    }
                    sum += cell;
                }
            }
            sum * 0.25 * h[0] * h[1]
        })
        .collect()
}

/// A sample of a force field: position, value and quadrature weight (e.g. particle volume).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    pub x: [Real; 2],
    pub f: [Real; 2],
    pub w: Real,
}

/// ⟨b_i, f⟩ ≈ Σ_p w_p b_i(x_p) · f_p (sequential over samples, so deterministic).
pub fn rhs_from_samples(lattice: &Lattice, samples: &[Sample]) -> Vec<Real> {
    let mut rhs = vec![0.0; lattice.len()];
    for s in samples {
        if !(s.x.iter().chain(&s.f).all(|v| v.is_finite()) && s.w.is_finite()) {
            continue;
        }
        lattice.for_each_at(s.x, |i, b| {
            rhs[i] += s.w * (b[0] * s.f[0] + b[1] * s.f[1]);
        });
    }
    rhs
}

/// (BᵀB c)_i.
pub fn gram_apply(inter: &Interactions, c: &[Real]) -> Vec<Real> {
    inter
        .rows
        .par_iter()
        .map(|row| row.iter().map(|e| e.c.gram * c[e.j]).sum())
        .collect()
}

/// The active block of BᵀB, as the solvers see it.
pub trait ActiveGram: Sync {
    /// Number of bases (active or not).
    fn bases(&self) -> usize;
    fn is_active(&self, i: usize) -> bool;
    /// (BᵀB)_ii.
    fn diag(&self, i: usize) -> Real;
    /// (BᵀB c)_i over every j (the solvers keep inactive coefficients at zero).
    fn row_dot(&self, i: usize, c: &[Real]) -> Real;
    /// out_i = [`ActiveGram::row_dot`]`(i, v)` on the active rows, 0 on the others: the
    /// bits of `row_dot` row by row, with the rows visited in whatever order reads them
    /// fastest.
    fn apply_rows(&self, v: &[Real], out: &mut [Real]) {
        out.par_iter_mut().enumerate().for_each(|(i, o)| {
            *o = if self.is_active(i) {
                self.row_dot(i, v)
            } else {
                0.0
            };
        });
    }
    /// Calls `f(j, G_ij)` for every stored entry of row i, in the order `row_dot` sums.
    fn row_entries(&self, i: usize, f: impl FnMut(usize, Real));
    /// Whether rows are recomputed at every product (so that [`Assembled`] pays).
    fn rows_are_computed(&self) -> bool {
        false
    }
    /// At least the number of entries [`ActiveGram::row_entries`] visits for row i.
    fn row_len_bound(&self, _i: usize) -> usize {
        usize::MAX
    }
    /// Colour groups of the active bases in sweep order: no Gram entry between two bases
    /// of a group.
    fn groups(&self) -> &[Vec<usize>];
    /// The active bases in line blocks ([`Blocks::Line`]), when the model has them.
    fn lines(&self) -> Option<&Lines> {
        None
    }
}

/// Band width of a line block: bases more than this many lattice steps apart along their
/// axis do not overlap (support / spacing − 1 = 3 at φ = 1/4, 1 at φ = 1/2).
pub const BAND: usize = 3;

/// The active bases on one lattice line (one layer, one alignment, fixed in-plane indices,
/// increasing axial index) with the LDLᵀ factors of their block of BᵀB.
#[derive(Clone, Debug, PartialEq)]
pub struct Line {
    bases: Vec<usize>,
    /// l[s][k − 1] = L[s][s − k], k = 1..=BAND.
    l: Vec<[Real; BAND]>,
    d: Vec<Real>,
    /// The factors are of the block itself (false: [`Line::diagonal`]'s fallback).
    pub(crate) exact: bool,
}

impl Line {
    /// Factors the block whose entry between the bases at axial indices `pos[s]` and
    /// `pos[t]` is `g[|pos[s] − pos[t]|]` (0 beyond [`BAND`]; `g[0]` is the diagonal).
    /// `pos` must increase. `None` when a pivot falls below 1e-10 of its diagonal entry
    /// (not positive definite in working precision).
    pub fn new(bases: &[usize], pos: &[i64], g: &[Real; BAND + 1]) -> Option<Line> {
        let m = bases.len();
        debug_assert_eq!(pos.len(), m);
        let entry = |s: usize, t: usize| {
            let dp = pos[s].abs_diff(pos[t]) as usize;
            if dp <= BAND {
                g[dp]
            } else {
                0.0
            }
        };
        let mut l = vec![[0.0; BAND]; m];
        let mut d = vec![0.0; m];
        for s in 0..m {
            for t in s.saturating_sub(BAND)..s {
                let mut v = entry(s, t);
                for u in s.saturating_sub(BAND)..t {
                    v -= l[s][s - u - 1] * l[t][t - u - 1] * d[u];
                }
                l[s][s - t - 1] = v / d[t];
            }
            let mut v = entry(s, s);
            for u in s.saturating_sub(BAND)..s {
                v -= l[s][s - u - 1] * l[s][s - u - 1] * d[u];
            }
            if !(v.is_finite() && v > 1e-10 * entry(s, s)) {
                return None;
            }
            d[s] = v;
        }
        Some(Line {
            bases: bases.to_vec(),
            l,
            d,
            exact: true,
        })
    }
    /// The block's diagonal `diag` alone (no coupling along the line): a point update of
    /// one basis, or of several at once when the factors fail.
    pub fn diagonal(bases: &[usize], diag: Real) -> Line {
        Line {
            bases: bases.to_vec(),
            l: vec![[0.0; BAND]; bases.len()],
            d: vec![diag; bases.len()],
            exact: bases.len() <= 1,
        }
    }
    pub fn bases(&self) -> &[usize] {
        &self.bases
    }
    /// r ← (block)⁻¹ r.
    pub fn solve(&self, r: &mut [Real]) {
        let m = r.len();
        for s in 0..m {
            let mut v = r[s];
            for k in 1..=BAND.min(s) {
                v -= self.l[s][k - 1] * r[s - k];
            }
            r[s] = v;
        }
        for s in 0..m {
            r[s] /= self.d[s];
        }
        for s in (0..m).rev() {
            let mut v = r[s];
            for k in 1..=BAND.min(m - 1 - s) {
                v -= self.l[s + k][k - 1] * r[s + k];
            }
            r[s] = v;
        }
    }
}

/// The active block of BᵀB assembled as compressed rows over active columns only, for a
/// model whose rows are otherwise recomputed from stencils at every product (3D: about
/// twice the entries, half of them inactive, and most rows near a wall of the box, where
/// the stencil visit checks bounds per entry). Rows are kept in chunks of [`CHUNK`] rows
/// (built in parallel, never concatenated), stored in the order the sweeps visit them:
/// a colour group's rows are then read in one forward run through memory, where model
/// order scatters them over the whole block (1.75–2.1× faster sweeps on the 3D plumes).
/// Entries within a row keep the model's order, so a product gives the bits of the
/// model's own, up to the sign of an exact zero (inactive coefficients are zero), and the
/// storage order changes no result.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Assembled {
    chunks: Vec<Rows>,
    /// Where each basis' row is stored (`u32::MAX`: inactive, no row): rows sit in the
    /// order the sweeps visit them, so a colour group's rows are read in one run.
    pos: Vec<u32>,
    /// The basis of each stored row, in storage order.
    order: Vec<u32>,
    /// The rows in sweep order, split at the diagonal blocks, for [`Solver::Cg`]
    /// ([`crate::smoke::model::split_cg`]).
    split: Split,
    /// What the rows were filled for: the model's active-set generation, the blocks,
    /// whether they are the split rows, and the entry budget (`None`: refill at the next
    /// solve).
    filled: Option<(u64, Blocks, bool, usize)>,
}

/// Rows of sparse entries, their values stored once per distinct row. Gram rows are
/// translates of a few stencils: where a row's neighbourhood is whole (every column
/// active, none cut by the box) its values equal those of every other row of its class
/// (layer, axis, residue, colour), bit for bit. A row whose values equal an earlier row's
/// of the same [`Rows`] points at that row's values. On the Table 3.3 plume 210M entries
/// have 19.8M distinct values within chunks of [`CHUNK`] rows, and the run's peak memory
/// halves (2.72 → 1.24 GB); on the bench plume, whose rows are cut by the walls and by the
/// active set, almost every row is distinct. A fill stops looking after [`GIVE_UP`]
/// distinct rows in a row, so a row may keep values equal to an earlier one's. Products are
/// no faster for streaming 4 bytes an entry instead of 12 (0.84 ns an entry either way).
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct Rows {
    /// Start of each row in `cols`, and the end of the last.
    start: Vec<u32>,
    cols: Vec<u32>,
    /// Start of each row's values in `vals` (as long as the row); empty when no row shares
    /// (the values then sit at the columns' offsets).
    vstart: Vec<u32>,
    vals: Vec<Real>,
    /// While filling: sampled-value hash → the last distinct row with it, an index into
    /// `distinct`, which holds (where its values start, the previous distinct row with the
    /// same hash or `u32::MAX`).
    seen: std::collections::HashMap<u64, u32, std::hash::BuildHasherDefault<KeyHasher>>,
    distinct: Vec<(u32, u32)>,
    /// Rows since the last one that shared: after [`GIVE_UP`] of them the fill stops
    /// looking (a chunk of rows cut by walls or by the active set's edge shares nothing,
    /// and the lookups cost 5 % of the bench plume's projection).
    misses: usize,
}

/// Distinct rows in a row after which a fill stops looking for equal rows ([`Rows`]).
const GIVE_UP: usize = 64;

/// The hasher of keys that are hashes already ([`sample_hash`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct KeyHasher(u64);

impl std::hash::Hasher for KeyHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = self.0.rotate_left(8) ^ b as u64;
        }
    }
    fn write_u64(&mut self, v: u64) {
        self.0 = v;
    }
}

impl Rows {
    pub(crate) fn clear(&mut self) {
        self.start.clear();
        self.cols.clear();
        self.vstart.clear();
        self.vals.clear();
        self.seen.clear();
        self.distinct.clear();
        self.misses = 0;
        self.start.push(0);
    }
    /// Room for `entries` entries without moving (untouched pages cost nothing).
    pub(crate) fn reserve(&mut self, entries: usize) {
        self.cols.reserve(entries);
        self.vals.reserve(entries);
    }
    /// Appends an entry to the row being built.
    #[inline(always)]
    pub(crate) fn push(&mut self, col: u32, val: Real) {
        self.cols.push(col);
        self.vals.push(val);
    }
    /// Closes the row being built: its values are kept unless an earlier row of `self` has
    /// the same values (bit for bit), whose copy it then shares.
    pub(crate) fn end_row(&mut self) {
        const NONE: u32 = u32::MAX;
        let s = *self.start.last().unwrap_or(&0) as usize;
        let v0 = self.vals.len() - (self.cols.len() - s);
        let own = &self.vals[v0..];
        let mut at = v0 as u32;
        if !own.is_empty() && self.misses < GIVE_UP {
            let head = self.seen.entry(sample_hash(own)).or_insert(NONE);
            let mut k = *head;
            while k != NONE {
                let (w, next) = self.distinct[k as usize];
                let w = w as usize;
                let same = (self.vals[w..w + own.len()].iter().zip(own))
                    .all(|(x, y)| x.to_bits() == y.to_bits());
                if same {
                    break;
                }
                k = next;
            }
            if k == NONE {
                self.distinct.push((v0 as u32, *head));
                *head = (self.distinct.len() - 1) as u32;
                self.misses += 1;
            } else {
                at = self.distinct[k as usize].0;
                self.vals.truncate(v0);
                self.misses = 0;
            }
        }
        self.vstart.push(at);
        self.start.push(self.cols.len() as u32);
    }
    /// Row r: its columns and values.
    #[inline(always)]
    pub(crate) fn row(&self, r: usize) -> (&[u32], &[Real]) {
        let (a, b) = (self.start[r] as usize, self.start[r + 1] as usize);
        let v = if self.vstart.is_empty() {
            a
        } else {
            self.vstart[r] as usize
        };
        (&self.cols[a..b], &self.vals[v..v + (b - a)])
    }
    pub(crate) fn rows(&self) -> usize {
        self.start.len().saturating_sub(1)
    }
    /// Entries (columns) stored.
    pub(crate) fn entries(&self) -> usize {
        self.cols.len()
    }
    /// Values stored (distinct rows' entries).
    pub(crate) fn values(&self) -> usize {
        self.vals.len()
    }
    /// Ends a fill: drops the lookup, and the value starts when no row shares (the rows
    /// then read as plain compressed rows).
    pub(crate) fn seal(&mut self) {
        self.seen = Default::default();
        self.distinct = Vec::new();
        if self.vals.len() == self.cols.len() {
            self.vstart.clear();
        }
    }
}

/// A hash of a row's length and of up to 16 of its values (the first and last eight):
/// rows of one class agree on all of them, rows of different classes rarely do, and a
/// match is confirmed on every value.
fn sample_hash(v: &[Real]) -> u64 {
    let n = v.len();
    let mut h = (n as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    let head = &v[..n.min(8)];
    let tail = &v[n.saturating_sub(8)..];
    for x in head.iter().chain(tail) {
        h = (h.rotate_left(23) ^ x.to_bits()).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    }
    h
}

/// Bytes per stored entry of [`Assembled`] (a u32 column and an f64 value).
pub const ASSEMBLED_ENTRY_BYTES: usize = 12;

impl Assembled {
    /// The rows of `a`'s active bases, or `None` when they could hold more than
    /// `max_entries` entries ([`ActiveGram::row_len_bound`] summed over the active rows)
    /// or there are more than u32::MAX bases.
    pub fn build(a: &impl ActiveGram, max_entries: usize) -> Option<Assembled> {
        let mut out = Assembled::default();
        out.fill(a, None, max_entries).then_some(out)
    }
    /// [`Assembled::build`] into `self`, reusing its memory (a solve per substep then
    /// touches no fresh pages); false (and `self` emptied) when it does not fit. The rows
    /// are stored in the order of `lines` (line blocks) or of `a`'s colour groups, then any
    /// active basis neither holds.
    pub fn fill(&mut self, a: &impl ActiveGram, lines: Option<&Lines>, max_entries: usize) -> bool {
        let n = a.bases();
        if n >= u32::MAX as usize {
            self.clear_rows();
            return false;
        }
        const NONE: u32 = u32::MAX;
        self.order.clear();
        self.pos.clear();
        self.pos.resize(n, NONE);
        let sweep: Vec<usize> = match lines {
            Some(l) => (l.groups.iter().flatten())
                .flat_map(|line| line.bases().iter().copied())
                .collect(),
            None => a.groups().iter().flatten().copied().collect(),
        };
        for i in sweep.into_iter().chain(0..n) {
            if i < n && a.is_active(i) && self.pos[i] == NONE {
                self.pos[i] = self.order.len() as u32;
                self.order.push(i as u32);
            }
        }
        let (order, rows) = (&self.order, self.order.len());
        let Some(bounds) = chunk_bounds(rows, |r| a.row_len_bound(order[r] as usize), max_entries)
        else {
            self.clear_rows();
            return false;
        };
        self.chunks.resize_with(bounds.len(), Rows::default);
        self.chunks
            .par_iter_mut()
            .zip(bounds.par_iter())
            .enumerate()
            .for_each(|(k, (ch, &b))| {
                ch.clear();
                ch.reserve(b);
                for &i in &order[k * CHUNK..((k + 1) * CHUNK).min(rows)] {
                    a.row_entries(i as usize, |j, g| {
                        if a.is_active(j) {
                            ch.push(j as u32, g);
                        }
                    });
                    ch.end_row();
                }
                ch.seal();
            });
        true
    }
    /// Stored entries (model-order rows and split rows).
    pub fn entries(&self) -> usize {
        self.chunks.iter().map(Rows::entries).sum::<usize>() + self.split.entries()
    }
    /// Values held for the stored entries (rows of one class share theirs: [`Rows`]), model-order
    /// rows and split rows.
    pub fn values(&self) -> usize {
        self.chunks.iter().map(Rows::values).sum::<usize>() + self.split.values()
    }
    /// Entries of the split rows of [`Solver::Cg`].
    pub fn split_entries(&self) -> usize {
        self.split.entries()
    }
    /// The active-set generation the kept rows were copied for (`None`: none kept).
    pub fn kept_generation(&self) -> Option<u64> {
        self.filled.map(|f| f.0)
    }
    /// Empties the model-order rows with their storage maps (the split rows stay): a
    /// [`Assembled::row_dot`] then gives 0, never a row of another fill.
    fn clear_rows(&mut self) {
        self.chunks.clear();
        self.pos.clear();
        self.order.clear();
    }
    /// Makes the next [`solve_in`] copy the rows again even for an unchanged active set
    /// (the memory is kept).
    pub fn forget(&mut self) {
        self.filled = None;
    }
    /// The bases whose rows are stored, in storage order.
    #[cfg(test)]
    pub(crate) fn stored_order(&self) -> Vec<usize> {
        let mut at: Vec<(u32, usize)> = (self.pos.iter().enumerate())
            .filter(|(_, &p)| p != u32::MAX)
            .map(|(i, &p)| (p, i))
            .collect();
        at.sort_unstable();
        at.into_iter().map(|(_, i)| i).collect()
    }
    /// (BᵀB c)_i over the active columns (0 for an inactive i: it has no row).
    #[inline]
    pub fn row_dot(&self, i: usize, c: &[Real]) -> Real {
        let Some(&p) = self.pos.get(i).filter(|&&p| p != u32::MAX) else {
            return 0.0;
        };
        let p = p as usize;
        let (cols, vals) = self.chunks[p / CHUNK].row(p % CHUNK);
        dot4(cols, vals, c)
    }
    /// out_i = [`Assembled::row_dot`]`(i, v)` for every basis (0 for inactive ones), the
    /// rows read in storage order.
    pub fn apply(&self, v: &[Real], out: &mut [Real]) {
        let dots: Vec<Vec<Real>> = (self.chunks.par_iter())
            .map(|ch| {
                (0..ch.rows())
                    .map(|r| {
                        let (cols, vals) = ch.row(r);
                        dot4(cols, vals, v)
                    })
                    .collect()
            })
            .collect();
        out.iter_mut().for_each(|o| *o = 0.0);
        for (&i, d) in self.order.iter().zip(dots.iter().flatten()) {
            out[i as usize] = *d;
        }
    }
}

/// Entries per chunk of [`CHUNK`] rows, `bound(r)` for row r of `0..rows`, or `None` when
/// they exceed `max_entries` in all, a chunk exceeds u32 offsets, or the rows u32 columns:
/// the check both row copies ([`Assembled`], [`Split`]) make before allocating.
pub(crate) fn chunk_bounds(
    rows: usize,
    bound: impl Fn(usize) -> usize + Sync,
    max_entries: usize,
) -> Option<Vec<usize>> {
    if rows > u32::MAX as usize {
        return None;
    }
    let bounds: Vec<usize> = (0..rows.div_ceil(CHUNK))
        .into_par_iter()
        .map(|k| {
            (k * CHUNK..((k + 1) * CHUNK).min(rows))
                .map(&bound)
                .fold(0usize, |s, b| s.saturating_add(b))
        })
        .collect();
    let total = bounds.iter().fold(0usize, |s, &b| s.saturating_add(b));
    (total <= max_entries && bounds.iter().all(|&b| b <= u32::MAX as usize)).then_some(bounds)
}

/// A model's active block with its rows read from an [`Assembled`] copy.
pub struct WithAssembled<'a, A: ActiveGram> {
    pub model: &'a A,
    pub rows: &'a Assembled,
}

impl<A: ActiveGram> ActiveGram for WithAssembled<'_, A> {
    fn bases(&self) -> usize {
        self.model.bases()
    }
    fn is_active(&self, i: usize) -> bool {
        self.model.is_active(i)
    }
    fn diag(&self, i: usize) -> Real {
        self.model.diag(i)
    }
    #[inline]
    fn row_dot(&self, i: usize, c: &[Real]) -> Real {
        self.rows.row_dot(i, c)
    }
    fn apply_rows(&self, v: &[Real], out: &mut [Real]) {
        self.rows.apply(v, out)
    }
    fn row_entries(&self, i: usize, f: impl FnMut(usize, Real)) {
        self.model.row_entries(i, f)
    }
    fn row_len_bound(&self, i: usize) -> usize {
        self.model.row_len_bound(i)
    }
    fn groups(&self) -> &[Vec<usize>] {
        self.model.groups()
    }
    fn lines(&self) -> Option<&Lines> {
        self.model.lines()
    }
}

/// Line blocks in groups: no Gram entry between two lines of a group, so a group is
/// updated in parallel with the bits of the sequential sweep.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Lines {
    pub groups: Vec<Vec<Line>>,
}

/// The 2D model's active block: [`Interactions`] rows, [`Lattice`] colours.
struct Active2<'a> {
    inter: &'a Interactions,
    active: Option<&'a [bool]>,
    groups: Vec<Vec<usize>>,
}

impl ActiveGram for Active2<'_> {
    fn bases(&self) -> usize {
        self.inter.rows.len()
    }
    fn is_active(&self, i: usize) -> bool {
        self.active.is_none_or(|a| a[i])
    }
    fn diag(&self, i: usize) -> Real {
        self.inter.gram_diag(i)
    }
    fn row_dot(&self, i: usize, c: &[Real]) -> Real {
        sum4(&self.inter.rows[i], |e| e.c.gram * c[e.j])
    }
    fn row_entries(&self, i: usize, mut f: impl FnMut(usize, Real)) {
        for e in &self.inter.rows[i] {
            f(e.j, e.c.gram);
        }
    }
    fn row_len_bound(&self, i: usize) -> usize {
        self.inter.rows[i].len()
    }
    fn groups(&self) -> &[Vec<usize>] {
        &self.groups
    }
}

/// Σ f(x) over `items` in four lanes: item k goes to lane k mod 4, and the lanes are summed
/// as (0 + 1) + (2 + 3). Four independent chains of additions instead of one: a row product
/// with a single accumulator waits on the add latency at every entry (1.4× slower on the 3D
/// bench's rows). Every Gram row product sums this way ([`Lanes`] for visited rows), so the
/// stored rows and the stencils give the same bits.
#[inline(always)]
pub fn sum4<T>(items: &[T], f: impl Fn(&T) -> Real) -> Real {
    let mut s = [0.0; 4];
    let mut it = items.chunks_exact(4);
    for q in &mut it {
        s[0] += f(&q[0]);
        s[1] += f(&q[1]);
        s[2] += f(&q[2]);
        s[3] += f(&q[3]);
    }
    for (t, x) in it.remainder().iter().enumerate() {
        s[t] += f(x);
    }
    (s[0] + s[1]) + (s[2] + s[3])
}

/// Σ vals_k x[cols_k] in the lanes of [`sum4`].
#[inline(always)]
pub fn dot4(cols: &[u32], vals: &[Real], x: &[Real]) -> Real {
    dot4_from(cols, vals, x, 0)
}

/// Σ vals_k x[cols_k − off] in the lanes of [`sum4`]: `x` holds the vector from index
/// `off` on (every column is ≥ `off`).
#[inline(always)]
pub fn dot4_from(cols: &[u32], vals: &[Real], x: &[Real], off: usize) -> Real {
    let mut s = [0.0; 4];
    dot4_lanes(cols, vals, x, off, &mut s, 0);
    (s[0] + s[1]) + (s[2] + s[3])
}

/// Adds vals_k x[cols_k − off] to lane (first + k) mod 4 of `s`: a row stored in several
/// slices, each continued from the lane where the last one stopped, sums with the bits of
/// [`dot4_from`] on the whole row.
#[inline(always)]
pub fn dot4_lanes(
    cols: &[u32],
    vals: &[Real],
    x: &[Real],
    off: usize,
    s: &mut [Real; 4],
    first: usize,
) {
    let n = cols.len().min(vals.len());
    let (cols, vals) = (&cols[..n], &vals[..n]);
    s.rotate_left(first % 4);
    let mut c = cols.chunks_exact(4);
    let mut v = vals.chunks_exact(4);
    for (q, g) in (&mut c).zip(&mut v) {
        s[0] += g[0] * x[q[0] as usize - off];
        s[1] += g[1] * x[q[1] as usize - off];
        s[2] += g[2] * x[q[2] as usize - off];
        s[3] += g[3] * x[q[3] as usize - off];
    }
    for (t, (&q, &g)) in c.remainder().iter().zip(v.remainder()).enumerate() {
        s[t] += g * x[q as usize - off];
    }
    s.rotate_right(first % 4);
}

/// The lanes of [`sum4`] for terms that arrive one at a time (a row visited by a closure).
#[derive(Clone, Copy, Debug, Default)]
pub struct Lanes {
    s: [Real; 4],
    k: usize,
}

impl Lanes {
    #[inline(always)]
    pub fn add(&mut self, v: Real) {
        self.s[self.k & 3] += v;
        self.k += 1;
    }
    #[inline(always)]
    pub fn sum(&self) -> Real {
        (self.s[0] + self.s[1]) + (self.s[2] + self.s[3])
    }
}

/// Chunk length of the deterministic dot products.
pub(crate) const CHUNK: usize = 1024;

/// Σ f(i) over `0..n`, in fixed chunks summed in order (the same bits on any thread count).
pub(crate) fn sum_fixed(n: usize, f: impl Fn(usize) -> Real + Sync) -> Real {
    let parts: Vec<Real> = (0..n.div_ceil(CHUNK))
        .into_par_iter()
        .map(|k| (k * CHUNK..((k + 1) * CHUNK).min(n)).map(&f).sum())
        .collect();
    parts.iter().sum()
}

/// The Gauss–Seidel update of `c_i` for `A c = rhs`.
#[inline]
fn update(a: &impl ActiveGram, rhs: &[Real], c: &[Real], i: usize, omega: Real) -> Real {
    c[i] + omega * ((rhs[i] - a.row_dot(i, c)) / a.diag(i))
}

/// One Gauss–Seidel pass over `groups` (in the given order) for `A c = rhs`.
fn sweep<'g>(
    a: &impl ActiveGram,
    groups: impl Iterator<Item = &'g Vec<usize>>,
    rhs: &[Real],
    c: &mut [Real],
    parallel: bool,
    omega: Real,
) {
    for g in groups {
        if parallel {
            let snapshot: &[Real] = c;
            let new: Vec<Real> = (g.par_iter())
                .map(|&i| update(a, rhs, snapshot, i, omega))
                .collect();
            for (&i, v) in g.iter().zip(new) {
                c[i] = v;
            }
        } else {
            for &i in g {
                c[i] = update(a, rhs, c, i, omega);
            }
        }
    }
}

/// The correction of one line block for `A c = rhs`: (block)⁻¹ (rhs − A c) on its bases.
fn line_correction(a: &impl ActiveGram, line: &Line, rhs: &[Real], c: &[Real]) -> Vec<Real> {
    let mut r: Vec<Real> = line
        .bases
        .iter()
        .map(|&i| rhs[i] - a.row_dot(i, c))
        .collect();
    line.solve(&mut r);
    r
}

/// One block Gauss–Seidel pass over line `groups` (in the given order) for `A c = rhs`.
fn sweep_lines<'g>(
    a: &impl ActiveGram,
    groups: impl Iterator<Item = &'g Vec<Line>>,
    rhs: &[Real],
    c: &mut [Real],
    parallel: bool,
    omega: Real,
) {
    for g in groups {
        if parallel {
            let snapshot: &[Real] = c;
            let dz: Vec<Vec<Real>> = g
                .par_iter()
                .map(|line| line_correction(a, line, rhs, snapshot))
                .collect();
            for (line, dz) in g.iter().zip(dz) {
                for (&i, v) in line.bases.iter().zip(dz) {
                    c[i] += omega * v;
                }
            }
        } else {
            for line in g {
                let dz = line_correction(a, line, rhs, c);
                for (&i, v) in line.bases.iter().zip(dz) {
                    c[i] += omega * v;
                }
            }
        }
    }
}

/// The line blocks `p` asks for, if the model has them.
fn lines_of(a: &impl ActiveGram, p: GsParams) -> Option<&Lines> {
    match p.blocks {
        Blocks::Point => None,
        Blocks::Line => a.lines(),
    }
}

/// One forward (or backward) pass of the sweep `p` asks for.
fn pass(a: &impl ActiveGram, rhs: &[Real], c: &mut [Real], p: GsParams, backward: bool) {
    let (par, w) = (p.parallel, p.relaxation);
    match (lines_of(a, p), backward) {
        (Some(l), false) => sweep_lines(a, l.groups.iter(), rhs, c, par, w),
        (Some(l), true) => sweep_lines(a, l.groups.iter().rev(), rhs, c, par, w),
        (None, false) => sweep(a, a.groups().iter(), rhs, c, par, w),
        (None, true) => sweep(a, a.groups().iter().rev(), rhs, c, par, w),
    }
}

/// ‖rhs − A c‖ over the active rows.
fn residual_norm(a: &impl ActiveGram, rhs: &[Real], c: &[Real]) -> Real {
    let mut q = vec![0.0; a.bases()];
    a.apply_rows(c, &mut q);
    sum_fixed(a.bases(), |i| {
        if a.is_active(i) {
            let r = rhs[i] - q[i];
            r * r
        } else {
            0.0
        }
    })
    .sqrt()
}

/// Solve BᵀB c = rhs by multicolour Gauss–Seidel, starting from `c` (warm start).
/// A wrong-length `rhs` or `c` gives an empty report with [`Stop::NotFinite`].
pub fn gauss_seidel(
    lattice: &Lattice,
    inter: &Interactions,
    rhs: &[Real],
    c: &mut [Real],
    params: GsParams,
) -> GsReport {
    gauss_seidel_active(lattice, inter, rhs, c, params, None)
}

/// [`gauss_seidel`] (or the solver `params` names) on the active bases only (`active[i]`;
/// all when `None`): inactive coefficients are set to 0 and their rows are neither updated
/// nor counted in the residual, so the system solved is the active block of BᵀB.
pub fn gauss_seidel_active(
    lattice: &Lattice,
    inter: &Interactions,
    rhs: &[Real],
    c: &mut [Real],
    params: GsParams,
    active: Option<&[bool]>,
) -> GsReport {
    let n = lattice.len();
    if inter.rows.len() != n || active.is_some_and(|a| a.len() != n) {
        return GsReport::not_finite();
    }
    let on = |i: usize| active.is_none_or(|a| a[i]);
    let groups: Vec<Vec<usize>> = lattice
        .colour_groups()
        .into_iter()
        .map(|g| g.into_iter().filter(|&i| on(i)).collect::<Vec<_>>())
        .filter(|g| !g.is_empty())
        .collect();
    let a = Active2 {
        inter,
        active,
        groups,
    };
    solve(&a, rhs, c, params)
}

impl GsReport {
    fn not_finite() -> Self {
        GsReport {
            residuals: Vec::new(),
            sweeps: 0,
            stop: Stop::NotFinite,
        }
    }
}

/// Solves the active block of `a` for `rhs` with the solver `params` names, starting from
/// `c` (warm start; inactive and non-finite entries are set to 0, inactive right-hand
/// sides are ignored). A wrong-length `rhs` or `c` gives an empty report with
/// [`Stop::NotFinite`].
pub fn solve(a: &impl ActiveGram, rhs: &[Real], c: &mut [Real], params: GsParams) -> GsReport {
    solve_in(a, rhs, c, params, &mut Assembled::default(), None)
}

/// [`solve`] with the rows copied into `rows`, its memory reused from solve to solve. With
/// `generation` (the model's count of active-set changes), rows filled for the same
/// generation and the same kind of solve are used again without copying: the active block
/// of BᵀB depends on the active set only.
pub fn solve_in(
    a: &impl ActiveGram,
    rhs: &[Real],
    c: &mut [Real],
    params: GsParams,
    rows: &mut Assembled,
    generation: Option<u64>,
) -> GsReport {
    let n = a.bases();
    if rhs.len() != n || c.len() != n {
        return GsReport::not_finite();
    }
    let rhs: Vec<Real> = (0..n)
        .map(|i| if a.is_active(i) { rhs[i] } else { 0.0 })
        .collect();
    for (i, v) in c.iter_mut().enumerate() {
        if !a.is_active(i) || !v.is_finite() {
            *v = 0.0;
        }
    }
    let norm = sum_fixed(n, |i| rhs[i] * rhs[i]).sqrt();
    if !norm.is_finite() {
        return GsReport::not_finite();
    }
    if norm == 0.0 {
        c.iter_mut().for_each(|v| *v = 0.0);
        return GsReport {
            residuals: vec![0.0],
            sweeps: 0,
            stop: Stop::ZeroRhs,
        };
    }
    let max = params.assemble_mb.saturating_mul(1 << 20) / ASSEMBLED_ENTRY_BYTES;
    let tag = |split: bool| generation.map(|g| (g, params.blocks, split, max));
    let kept = |split: bool| generation.is_some() && rows.filled == tag(split);
    if split_cg::applies(&params) && (kept(true) || rows.split.fill(a, lines_of(a, params), max)) {
        rows.clear_rows();
        rows.filled = tag(true);
        return split_cg::solve(a, &rows.split, &rhs, c, norm, params);
    }
    rows.split = Split::default();
    let wanted = params.assemble_mb > 0 && a.rows_are_computed();
    if wanted && (kept(false) || rows.fill(a, lines_of(a, params), max)) {
        rows.filled = tag(false);
        run(&WithAssembled { model: a, rows }, &rhs, c, norm, params)
    } else {
        // `rows` holds what the last solve read: nothing (`fill` empties it too).
        rows.clear_rows();
        rows.filled = None;
        run(a, &rhs, c, norm, params)
    }
}

fn run(a: &impl ActiveGram, rhs: &[Real], c: &mut [Real], norm: Real, p: GsParams) -> GsReport {
    match p.solver {
        Solver::GaussSeidel => gs_loop(a, rhs, c, norm, p),
        Solver::Cg | Solver::CgJacobi => pcg(a, rhs, c, norm, p),
    }
}

fn gs_loop(a: &impl ActiveGram, rhs: &[Real], c: &mut [Real], norm: Real, p: GsParams) -> GsReport {
    let mut residuals = vec![residual_norm(a, rhs, c) / norm];
    let mut stop = Stop::MaxSweeps;
    let mut sweeps = 0;
    if residuals[0] <= p.tol {
        stop = Stop::Converged;
    }
    while stop == Stop::MaxSweeps && sweeps < p.max_sweeps {
        pass(a, rhs, c, p, false);
        sweeps += 1;
        if !p.check_after(sweeps) {
            continue;
        }
        let r = residual_norm(a, rhs, c) / norm;
        residuals.push(r);
        if !r.is_finite() {
            stop = Stop::NotFinite;
        } else if r <= p.tol {
            stop = Stop::Converged;
        }
    }
    GsReport {
        residuals,
        sweeps,
        stop,
    }
}

/// z = M⁻¹ r for the preconditioner of `p` (inactive entries stay 0).
fn precondition(a: &impl ActiveGram, p: GsParams, r: &[Real]) -> Vec<Real> {
    match (p.solver, lines_of(a, p)) {
        (Solver::Cg, _) => {
            let mut z = vec![0.0; a.bases()];
            pass(a, r, &mut z, p, false);
            pass(a, r, &mut z, p, true);
            z
        }
        // Line blocks: block Jacobi, every line solved exactly and independently.
        // (Gauss–Seidel never calls this; it gets what `cg-jacobi` gets.)
        (Solver::CgJacobi | Solver::GaussSeidel, Some(lines)) => {
            let parts: Vec<(&Line, Vec<Real>)> = (lines.groups.par_iter())
                .flat_map_iter(|g| g.iter())
                .map(|line| {
                    let mut v: Vec<Real> = line.bases.iter().map(|&i| r[i]).collect();
                    line.solve(&mut v);
                    (line, v)
                })
                .collect();
            let mut z = vec![0.0; a.bases()];
            for (line, v) in parts {
                for (&i, x) in line.bases.iter().zip(v) {
                    z[i] = x;
                }
            }
            z
        }
        (Solver::CgJacobi | Solver::GaussSeidel, None) => (0..a.bases())
            .into_par_iter()
            .map(|i| {
                if a.is_active(i) {
                    r[i] / a.diag(i)
                } else {
                    0.0
                }
            })
            .collect(),
    }
}

/// The preconditioner of `p` applied to `r`, for tests of other modules.
#[cfg(test)]
pub(crate) fn precondition_for_test(a: &impl ActiveGram, p: GsParams, r: &[Real]) -> Vec<Real> {
    precondition(a, p, r)
}

/// The operations of one preconditioned CG, in the variables it runs in ([`pcg`]: the
/// coefficients; [`split_cg`]: Eisenstat's transformed ones), for [`cg_loop`].
pub(crate) trait CgOps {
    /// q = (the operator) d, and in `step` the direction the solution moves along for d.
    fn apply(&mut self, d: &[Real], q: &mut [Real], step: &mut [Real]);
    /// z = M⁻¹ r.
    fn precondition(&mut self, r: &[Real], z: &mut [Real]);
    /// ‖f − BᵀB c‖ / ‖f‖ for the CG residual r.
    fn residual(&mut self, r: &[Real]) -> Real;
}

/// Preconditioned conjugate gradients from `x` with residual `r` (both in the variables of
/// `ops`) and relative residual `initial`; stops at `tol` (checked as [`GsParams::check_after`] says), at `max_sweeps`
/// iterations, or when the search direction has no energy left (dᵀ A d ≤ 0: the rest of
/// the residual lies in the null space, which changes no velocity).
pub(crate) fn cg_loop(
    ops: &mut impl CgOps,
    x: &mut [Real],
    r: &mut [Real],
    initial: Real,
    p: GsParams,
) -> GsReport {
    let n = x.len();
    let mut residuals = vec![initial];
    let mut stop = Stop::MaxSweeps;
    let mut its = 0;
    if !residuals[0].is_finite() {
        stop = Stop::NotFinite;
    } else if residuals[0] <= p.tol {
        stop = Stop::Converged;
    }
    let mut z = vec![0.0; n];
    ops.precondition(r, &mut z);
    let mut rz = sum_fixed(n, |i| r[i] * z[i]);
    let mut dir = z.clone();
    let (mut q, mut step) = (vec![0.0; n], vec![0.0; n]);
    // Iterations whose residual is in `residuals` (0: the initial one).
    let mut reported = 0;
    while stop == Stop::MaxSweeps && its < p.max_sweeps {
        ops.apply(&dir, &mut q, &mut step);
        let dq = sum_fixed(n, |i| dir[i] * q[i]);
        if !(dq.is_finite() && rz.is_finite()) {
            stop = Stop::NotFinite;
            break;
        }
        if dq <= 0.0 || rz <= 0.0 {
            stop = Stop::Converged;
            break;
        }
        let alpha = rz / dq;
        x.par_iter_mut()
            .zip(r.par_iter_mut())
            .zip(step.par_iter().zip(q.par_iter()))
            .for_each(|((xi, ri), (si, qi))| {
                *xi += alpha * si;
                *ri -= alpha * qi;
            });
        its += 1;
        if p.check_after(its) {
            let res = ops.residual(r);
            residuals.push(res);
            reported = its;
            if !res.is_finite() {
                stop = Stop::NotFinite;
                break;
            } else if res <= p.tol {
                stop = Stop::Converged;
                break;
            }
        }
        if its == p.max_sweeps {
            break;
        }
        ops.precondition(r, &mut z);
        let rz_new = sum_fixed(n, |i| r[i] * z[i]);
        let beta = rz_new / rz;
        rz = rz_new;
        dir.par_iter_mut()
            .zip(z.par_iter())
            .for_each(|(d, zi)| *d = zi + beta * *d);
    }
    // An early stop (no energy left in the search direction) after unchecked iterations
    // still reports where it stopped.
    if reported < its {
        residuals.push(ops.residual(r));
    }
    GsReport {
        residuals,
        sweeps: its,
        stop,
    }
}

/// CG on the coefficients themselves: products over the model's rows, the preconditioner
/// of `p` applied explicitly.
struct Explicit<'a, A: ActiveGram> {
    a: &'a A,
    p: GsParams,
    norm: Real,
}

impl<A: ActiveGram> CgOps for Explicit<'_, A> {
    fn apply(&mut self, d: &[Real], q: &mut [Real], step: &mut [Real]) {
        self.a.apply_rows(d, q);
        step.copy_from_slice(d);
    }
    fn precondition(&mut self, r: &[Real], z: &mut [Real]) {
        z.copy_from_slice(&precondition(self.a, self.p, r));
    }
    fn residual(&mut self, r: &[Real]) -> Real {
        sum_fixed(r.len(), |i| r[i] * r[i]).sqrt() / self.norm
    }
}

/// Preconditioned conjugate gradients on the active block in the coefficients ([`cg_loop`]).
fn pcg(a: &impl ActiveGram, rhs: &[Real], c: &mut [Real], norm: Real, p: GsParams) -> GsReport {
    let mut r = vec![0.0; a.bases()];
    a.apply_rows(c, &mut r);
    (r.par_iter_mut().enumerate()).for_each(|(i, ri)| {
        *ri = if a.is_active(i) { rhs[i] - *ri } else { 0.0 };
    });
    let mut ops = Explicit { a, p, norm };
    let initial = ops.residual(&r);
    cg_loop(&mut ops, c, &mut r, initial, p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::smoke::model::interactions_2d::fixture;

    /// Rows with bit-equal values share one copy; any other row keeps its own, including
    /// one that differs only in the sign of a zero or only between the sampled values.
    #[test]
    fn rows_share_the_values_of_equal_rows_only() {
        let long: Vec<Real> = (0..20).map(|k| 1.0 / (k + 1) as Real).collect();
        let mut middle = long.clone();
        middle[10] = 7.0;
        let rows: Vec<(Vec<u32>, Vec<Real>)> = vec![
            (vec![1, 2, 3], vec![0.5, 0.25, -0.0]),
            (vec![4, 5, 6], vec![0.5, 0.25, -0.0]),
            (vec![1, 2, 3], vec![0.5, 0.25, 0.0]),
            (vec![], vec![]),
            ((0..20).collect(), long.clone()),
            ((20..40).collect(), middle.clone()),
            ((40..60).collect(), middle.clone()),
            ((60..80).collect(), long.clone()),
            (vec![9, 8], vec![0.5, 0.25]),
        ];
        let mut r = Rows::default();
        r.clear();
        r.reserve(100);
        for (cols, vals) in &rows {
            for (&c, &v) in cols.iter().zip(vals) {
                r.push(c, v);
            }
            r.end_row();
        }
        r.seal();
        assert_eq!(r.rows(), rows.len());
        for (k, (cols, vals)) in rows.iter().enumerate() {
            let (c, v) = r.row(k);
            assert_eq!(c, &cols[..]);
            let bits = |x: &[Real]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(v), bits(vals), "row {k}");
        }
        assert_eq!(r.entries(), 3 * 3 + 20 * 4 + 2);
        // Kept: rows 0, 2 (+0 is not −0), 4 and 5 (one middle value apart), and 8 (a
        // prefix of row 0's values is not row 0); rows 1, 6 and 7 share.
        assert_eq!(r.values(), 3 + 3 + 20 + 20 + 2);
        // A refill starts afresh.
        r.clear();
        r.push(4, 0.5);
        r.end_row();
        r.push(5, 0.25);
        r.end_row();
        r.seal();
        assert_eq!((r.rows(), r.entries(), r.values()), (2, 2, 2));
        // No row shares: the values are read at the columns' offsets.
        assert_eq!(
            (r.row(0), r.row(1)),
            ((&[4][..], &[0.5][..]), (&[5][..], &[0.25][..]))
        );
        // After GIVE_UP distinct rows in a row the fill stops looking: a repeat of the first
        // row then keeps its own values.
        r.clear();
        for k in 0..=GIVE_UP {
            r.push(0, k as Real);
            r.end_row();
        }
        r.push(0, 0.0);
        r.end_row();
        r.seal();
        assert_eq!((r.entries(), r.values()), (GIVE_UP + 2, GIVE_UP + 2));
        assert_eq!(r.row(GIVE_UP + 1).1, &[0.0]);
    }

    /// The three forms of the four-lane sum (slices, column/value rows, terms one at a
    /// time) give the same bits at every length, remainders included; the lanes are the
    /// residues mod 4 (checked against a sum that is exact in that order and not in the
    /// sequential one).
    #[test]
    fn four_lane_sums_agree_bit_for_bit() {
        let x: Vec<Real> = (0..40).map(|k| 1.0 + 0.37 * k as Real).collect();
        for n in 0..=13 {
            let cols: Vec<u32> = (0..n).map(|k| ((7 * k + 3) % 40) as u32).collect();
            let vals: Vec<Real> = (0..n).map(|k| (k as Real - 4.5) / 3.0).collect();
            let a = dot4(&cols, &vals, &x);
            // The same sum with the vector given from index 3 on (columns shifted by 3).
            let shifted: Vec<u32> = cols.iter().map(|&q| q + 3).collect();
            let mut wide = vec![Real::NAN; 3];
            wide.extend_from_slice(&x);
            assert_eq!(
                dot4_from(&shifted, &vals, &wide[3..], 3).to_bits(),
                a.to_bits()
            );
            let pairs: Vec<(u32, Real)> = cols.iter().copied().zip(vals.iter().copied()).collect();
            let b = sum4(&pairs, |&(q, g)| g * x[q as usize]);
            let mut l = Lanes::default();
            pairs.iter().for_each(|&(q, g)| l.add(g * x[q as usize]));
            assert_eq!(a.to_bits(), b.to_bits(), "n = {n}");
            assert_eq!(a.to_bits(), l.sum().to_bits(), "n = {n}");
            let seq: Real = pairs.iter().map(|&(q, g)| g * x[q as usize]).sum();
            assert!((a - seq).abs() <= 1e-12 * (1.0 + seq.abs()), "n = {n}");
            // The row cut into three slices at every pair of places (the split rows' L, D
            // and Lᵀ), each continued from the lane where the last stopped: dot4's bits.
            for i in 0..=n {
                for j in i..=n {
                    let mut s = [0.0; 4];
                    for (lo, hi) in [(0, i), (i, j), (j, n)] {
                        dot4_lanes(&cols[lo..hi], &vals[lo..hi], &x, 0, &mut s, lo);
                    }
                    let cut = (s[0] + s[1]) + (s[2] + s[3]);
                    assert_eq!(cut.to_bits(), a.to_bits(), "n = {n}, cuts {i} {j}");
                }
            }
        }
        // 1e16 + 1 − 1e16 − 1 in lanes 0, 1, 2, 3: (1e16 + 1) + (−1e16 − 1) = 0 exactly
        // in lane order, while the sequential sum loses the first 1 (gives −1).
        let t = [1e16, 1.0, -1e16, -1.0];
        assert_eq!(sum4(&t, |&v| v), 0.0);
        assert_eq!(t.iter().sum::<Real>(), -1.0);
        // A fifth term goes to lane 0, where 1e16 absorbs it: still 0 (added last, it
        // would give 0.5).
        let t5 = [1e16, 1.0, -1e16, -1.0, 0.5];
        assert_eq!(sum4(&t5, |&v| v), 0.0);
        // Cut after the first term: continued from lane 1 the sum stays 0; restarted at
        // lane 0 the 1 would join 1e16 and be lost (−1).
        let (ones, cols) = ([1.0; 4], [0u32, 1, 2, 3]);
        let mut s = [0.0; 4];
        dot4_lanes(&cols[..1], &ones[..1], &t, 0, &mut s, 0);
        dot4_lanes(&cols[1..], &ones[1..], &t, 0, &mut s, 1);
        assert_eq!((s[0] + s[1]) + (s[2] + s[3]), 0.0);
        let mut s = [0.0; 4];
        dot4_lanes(&cols[..1], &ones[..1], &t, 0, &mut s, 0);
        dot4_lanes(&cols[1..], &ones[1..], &t, 0, &mut s, 0);
        assert_eq!((s[0] + s[1]) + (s[2] + s[3]), -1.0);
    }

    /// A line block's factors solve its block exactly, gaps in the line included, and a
    /// block that is not positive definite is refused.
    #[test]
    fn line_block_solves_its_banded_block() {
        let g = [1.0, 0.55, 0.2, 0.03];
        let pos = [0i64, 1, 2, 4, 5, 6, 7, 11, 12, 14];
        let m = pos.len();
        let bases: Vec<usize> = (0..m).collect();
        let line = Line::new(&bases, &pos, &g).expect("positive definite");
        let a = |s: usize, t: usize| {
            g.get(pos[s].abs_diff(pos[t]) as usize)
                .copied()
                .unwrap_or(0.0)
        };
        let want: Vec<Real> = (0..m).map(|s| (s as Real * 0.7).sin() + 0.2).collect();
        let mut r: Vec<Real> = (0..m)
            .map(|s| (0..m).map(|t| a(s, t) * want[t]).sum())
            .collect();
        line.solve(&mut r);
        for (x, y) in r.iter().zip(&want) {
            assert!((x - y).abs() < 1e-12, "{x} vs {y}");
        }
        // g[1] > g[0] / 2 on a contiguous line is indefinite ([1, -1, …] has negative energy).
        assert!(Line::new(&bases[..6], &[0, 1, 2, 3, 4, 5], &[1.0, 0.9, 0.0, 0.0]).is_none());
        let two = Line::diagonal(&[7, 9], 2.0);
        let mut v = [3.0, -1.0];
        two.solve(&mut v);
        assert_eq!((two.bases(), v), (&[7usize, 9][..], [1.5, -0.5]));
    }

    fn fmt_res(r: &[Real]) -> String {
        r.iter()
            .map(|v| format!("{v:.2e}"))
            .collect::<Vec<_>>()
            .join(" ")
    }

    fn target(n: usize) -> Vec<Real> {
        (0..n)
            .map(|i| ((i * 7919 % 23) as Real / 11.0 - 1.0) * if i < 15 { 2.0 } else { 1.0 })
            .collect()
    }

    #[test]
    fn smoke_project_single_layer_converges_fast() {
        use crate::smoke::model::interactions_2d::Dictionary;
        use crate::smoke::model::lattice_2d::LatticeSpec;
        let lat = Lattice::new(LatticeSpec {
            lo: [0.0, 0.0],
            hi: [3.0, 3.0],
            levels: 1,
            cells: 16,
            ..LatticeSpec::default()
        })
        .unwrap();
        let mut dict = Dictionary::new(16);
        let inter = Interactions::build(&lat, &mut dict).unwrap();
        let want = target(lat.len());
        let rhs = gram_apply(&inter, &want);
        let mut c = vec![0.0; lat.len()];
        let rep = gauss_seidel(&lat, &inter, &rhs, &mut c, GsParams::default());
        let err = want
            .iter()
            .zip(&c)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, Real::max);
        eprintln!(
            "one layer φ=1/4 ({} bases): residual per sweep {}; max coeff error {err:.2e}",
            lat.len(),
            fmt_res(&rep.residuals)
        );
        assert!(*rep.residuals.last().unwrap() < 1e-3);
        assert!(err < 1e-2);
    }

    #[test]
    fn smoke_project_recovers_combination_parallel_equals_sequential() {
        let (lat, _, inter) = fixture();
        let want = target(lat.len());
        // Exactly consistent right-hand side: BᵀB c*.
        let rhs = gram_apply(inter, &want);
        let params = GsParams {
            solver: Solver::GaussSeidel,
            blocks: Blocks::Point,
            assemble_mb: 4096,
            max_sweeps: 200,
            tol: 1e-12,
            parallel: true,
            residual_every: 1,
            relaxation: 1.0,
        };
        let mut c_par = vec![0.0; lat.len()];
        let rep = gauss_seidel(lat, inter, &rhs, &mut c_par, params);
        let mut c_seq = vec![0.0; lat.len()];
        let rep_seq = gauss_seidel(
            lat,
            inter,
            &rhs,
            &mut c_seq,
            GsParams {
                parallel: false,
                residual_every: 1,
                ..params
            },
        );
        eprintln!(
            "GS residual per sweep (first 11): {}; sweeps {} stop {:?}",
            fmt_res(&rep.residuals[..11.min(rep.residuals.len())]),
            rep.sweeps,
            rep.stop
        );
        assert!(
            c_par == c_seq,
            "parallel colour groups must equal the sequential sweep"
        );
        assert_eq!(rep.residuals, rep_seq.residuals);
        assert!(rep
            .residuals
            .windows(2)
            .all(|w| w[1] <= w[0] * (1.0 + 1e-9)));
        let err = want
            .iter()
            .zip(&c_par)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, Real::max);
        eprintln!("max coefficient error {err:.3e}");
        // Two φ = 1/4 layers are nearly dependent (layers are not orthogonal), so plain
        // Gauss–Seidel converges slowly: 1.6e-2 after 10 sweeps, ~1e-6 in the
        // coefficients after 200.
        assert!(rep.residuals[10] < 0.05);
        assert!(err < 1e-4);
        // Same result on 1 and 4 threads.
        let run = |t: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap();
            pool.install(|| {
                let mut c = vec![0.0; lat.len()];
                gauss_seidel(lat, inter, &rhs, &mut c, GsParams::default());
                c
            })
        };
        assert!(run(1) == run(4));
        // The field given as a function: the same coefficients to quadrature accuracy.
        let f = |x: [Real; 2]| lat.velocity(&want, x);
        let rhs_f = rhs_from_fn(lat, f, 32);
        let rel = rhs_f
            .iter()
            .zip(&rhs)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, Real::max);
        let mut c_f = vec![0.0; lat.len()];
        let rep_f = gauss_seidel(lat, inter, &rhs_f, &mut c_f, GsParams::default());
        let err_f = want
            .iter()
            .zip(&c_f)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, Real::max);
        eprintln!(
            "function rhs: max |Δrhs| {rel:.2e}; default 10 sweeps residuals {}; max coeff error {err_f:.3e}",
            fmt_res(&rep_f.residuals)
        );
        assert!(rep_f.residuals.len() == 11 || rep_f.stop == Stop::Converged);
        // Samples and malformed input.
        let s = [Sample {
            x: [1.0, 0.75],
            f: [1.0, 0.0],
            w: 0.01,
        }];
        assert!(rhs_from_samples(lat, &s).iter().any(|v| *v != 0.0));
        let mut short = vec![0.0; 3];
        assert_eq!(
            gauss_seidel(lat, inter, &rhs, &mut short, params).stop,
            Stop::NotFinite
        );
    }

    /// Skipping residual checks changes only the report: the iterates are the same bits, the
    /// residual list holds the initial and the final value, and the final one is the same.
    #[test]
    fn smoke_project_residual_checks_do_not_change_the_iterates() {
        let (lat, _, inter) = fixture();
        let want = target(lat.len());
        let rhs = gram_apply(inter, &want);
        let run = |every: usize| {
            let mut c = vec![0.0; lat.len()];
            let p = GsParams {
                max_sweeps: 7,
                residual_every: every,
                ..GsParams::default()
            };
            let rep = gauss_seidel(lat, inter, &rhs, &mut c, p);
            (c, rep)
        };
        let (c1, r1) = run(1);
        let (c0, r0) = run(0);
        let (c3, r3) = run(3);
        assert_eq!(c1, c0);
        assert_eq!(c1, c3);
        assert_eq!(r1.residuals.len(), 8);
        assert_eq!(r0.residuals.len(), 2);
        assert_eq!(r3.residuals.len(), 4); // initial, after 3, 6 and the last (7)
        assert_eq!(r0.residuals.last(), r1.residuals.last());
        assert_eq!(r3.residuals[2], r1.residuals[6]);
        assert_eq!((r0.sweeps, r0.stop), (7, Stop::MaxSweeps));
    }

    /// (c − c*)ᵀ BᵀB (c − c*): the squared velocity error of `c` against `c*`.
    fn energy_error(inter: &Interactions, c: &[Real], star: &[Real]) -> Real {
        let d: Vec<Real> = c.iter().zip(star).map(|(a, b)| a - b).collect();
        gram_apply(inter, &d)
            .iter()
            .zip(&d)
            .map(|(a, b)| a * b)
            .sum()
    }

    fn cg(solver: Solver, iterations: usize, tol: Real) -> GsParams {
        GsParams {
            solver,
            blocks: Blocks::Point,
            assemble_mb: 4096,
            max_sweeps: iterations,
            tol,
            parallel: true,
            residual_every: 1,
            relaxation: 1.0,
        }
    }

    /// Relaxation ω: one Gauss–Seidel sweep updates each basis, in colour order, by ω times
    /// its correction (a dense sequential SOR sweep written out here), and SOR converges
    /// to the same solution for ω in (0, 2).
    #[test]
    fn relaxation_scales_each_update() {
        let (lat, _, inter) = fixture();
        let n = lat.len();
        let active: Vec<bool> = (0..n).map(|i| i % 5 != 2).collect();
        let want: Vec<Real> = (target(n).iter().zip(&active))
            .map(|(w, &a)| if a { *w } else { 0.0 })
            .collect();
        let rhs = gram_apply(inter, &want);
        let g = |i: usize, j: usize| {
            (inter.rows[i].iter())
                .find(|e| e.j == j)
                .map_or(0.0, |e| e.c.gram)
        };
        let gs = |sweeps: usize, omega: Real, start: &[Real]| {
            let mut c = start.to_vec();
            let p = GsParams {
                relaxation: omega,
                ..cg(Solver::GaussSeidel, sweeps, 0.0)
            };
            gauss_seidel_active(lat, inter, &rhs, &mut c, p, Some(&active));
            c
        };
        let start: Vec<Real> = (0..n)
            .map(|i| if active[i] { 0.3 * want[i] - 0.1 } else { 0.0 })
            .collect();
        for omega in [0.6, 1.0, 1.5] {
            let mut dense = start.clone();
            for group in lat.colour_groups() {
                for i in group.into_iter().filter(|&i| active[i]) {
                    let ax: Real = (0..n)
                        .filter(|&j| active[j])
                        .map(|j| g(i, j) * dense[j])
                        .sum();
                    dense[i] += omega * (rhs[i] - ax) / g(i, i);
                }
            }
            let one = gs(1, omega, &start);
            for i in 0..n {
                assert!(
                    (one[i] - dense[i]).abs() <= 1e-12 * (1.0 + dense[i].abs()),
                    "ω {omega}, basis {i}: {} vs {}",
                    one[i],
                    dense[i]
                );
            }
            let c = gs(3000, omega, &start);
            let e0 = energy_error(inter, &start, &want).sqrt();
            assert!(
                energy_error(inter, &c, &want).sqrt() < 1e-6 * e0,
                "ω {omega}"
            );
        }
    }

    /// Both CG variants solve the nearly dependent two-layer φ = 1/4 system that Gauss–Seidel
    /// crawls on; the error in the BᵀB norm (the velocity error) never rises from one
    /// iteration to the next (CG minimises exactly that norm over a growing space), and after
    /// 10 iterations it is below 1 % of Gauss–Seidel's after 10 sweeps for `cg` (squared
    /// norms: a tenth of the velocity error or less) and below it for `cg-jacobi`.
    #[test]
    fn smoke_project_cg_converges_monotonically_in_the_velocity_norm() {
        let (lat, _, inter) = fixture();
        let want = target(lat.len());
        let rhs = gram_apply(inter, &want);
        let scale = energy_error(inter, &vec![0.0; lat.len()], &want);
        let mut gs10 = vec![0.0; lat.len()];
        gauss_seidel(lat, inter, &rhs, &mut gs10, GsParams::default());
        let gs10 = energy_error(inter, &gs10, &want) / scale;
        for solver in [Solver::Cg, Solver::CgJacobi] {
            let errors: Vec<Real> = (0..=12)
                .map(|k| {
                    let mut c = vec![0.0; lat.len()];
                    gauss_seidel(lat, inter, &rhs, &mut c, cg(solver, k, 0.0));
                    energy_error(inter, &c, &want) / scale
                })
                .collect();
            eprintln!(
                "{solver:?}: relative energy error per iteration {}",
                fmt_res(&errors)
            );
            assert_eq!(errors[0], 1.0);
            assert!(
                errors
                    .windows(2)
                    .all(|w| w[1] <= w[0] * (1.0 + 1e-9) + 1e-28),
                "{solver:?}: {errors:?}"
            );
            // Measured (squared norms): cg 6.6e-6, cg-jacobi 2.4e-3, Gauss–Seidel 3.1e-3.
            let bar = if solver == Solver::Cg { 1e-2 } else { 1.0 };
            assert!(
                errors[10] < bar * gs10,
                "{solver:?}: {} vs GS {gs10}",
                errors[10]
            );
            // To a tolerance: converged, and the coefficients themselves recovered.
            let mut c = vec![0.0; lat.len()];
            let rep = gauss_seidel(lat, inter, &rhs, &mut c, cg(solver, 500, 1e-12));
            assert_eq!(
                rep.stop,
                Stop::Converged,
                "{solver:?} {}",
                fmt_res(&rep.residuals)
            );
            assert!(*rep.residuals.last().unwrap() <= 1e-12);
            let err = want
                .iter()
                .zip(&c)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, Real::max);
            assert!(err < 1e-8, "{solver:?}: max coefficient error {err:e}");
            // The reported (recurrence) residual is the true one to rounding.
            let g = gram_apply(inter, &c);
            let true_res = rhs
                .iter()
                .zip(&g)
                .map(|(a, b)| (a - b).powi(2))
                .sum::<Real>()
                .sqrt()
                / rhs.iter().map(|v| v * v).sum::<Real>().sqrt();
            assert!(true_res < 1e-10, "{solver:?}: true residual {true_res:e}");
        }
    }

    /// The symmetric Gauss–Seidel preconditioner is what it claims: one forward and one
    /// backward pass from zero give a symmetric operator, (M⁻¹u)·v = u·(M⁻¹v).
    #[test]
    fn smoke_project_sgs_preconditioner_is_symmetric() {
        let (lat, _, inter) = fixture();
        let n = lat.len();
        let a = Active2 {
            inter,
            active: None,
            groups: lat.colour_groups(),
        };
        let u: Vec<Real> = (0..n)
            .map(|i| ((i * 37 % 11) as Real - 5.0) / 5.0)
            .collect();
        let v: Vec<Real> = (0..n)
            .map(|i| ((i * 53 % 13) as Real - 6.0) / 6.0)
            .collect();
        let p = GsParams {
            solver: Solver::Cg,
            blocks: Blocks::Point,
            assemble_mb: 4096,
            ..GsParams::default()
        };
        let mu = precondition(&a, p, &u);
        let mv = precondition(&a, p, &v);
        let (x, y): (Real, Real) = (
            mu.iter().zip(&v).map(|(a, b)| a * b).sum(),
            u.iter().zip(&mv).map(|(a, b)| a * b).sum(),
        );
        assert!((x - y).abs() <= 1e-12 * x.abs().max(1.0), "{x} vs {y}");
        assert!(mu.iter().zip(&u).map(|(a, b)| a * b).sum::<Real>() > 0.0);
    }

    /// CG gives the same bits on 1 and 3 threads, keeps inactive bases at zero, stops
    /// cleanly (finite, `MaxSweeps`) at its cap, and reports non-finite input.
    #[test]
    fn smoke_project_cg_is_deterministic_and_stops_cleanly() {
        let (lat, _, inter) = fixture();
        let n = lat.len();
        let want = target(n);
        let rhs = gram_apply(inter, &want);
        let active: Vec<bool> = (0..n).map(|i| i % 5 != 2).collect();
        let run = |t: usize, solver: Solver| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap();
            pool.install(|| {
                let mut c = vec![1.0; n];
                let rep = gauss_seidel_active(
                    lat,
                    inter,
                    &rhs,
                    &mut c,
                    cg(solver, 3, 0.0),
                    Some(&active),
                );
                (c, rep)
            })
        };
        for solver in [Solver::Cg, Solver::CgJacobi] {
            let (c1, r1) = run(1, solver);
            let (c3, r3) = run(3, solver);
            assert!(
                c1 == c3 && r1 == r3,
                "{solver:?}: thread count changed the result"
            );
            assert_eq!(
                (r1.sweeps, r1.stop, r1.residuals.len()),
                (3, Stop::MaxSweeps, 4)
            );
            assert!(c1.iter().all(|v| v.is_finite()));
            assert!((0..n).filter(|&i| !active[i]).all(|i| c1[i] == 0.0));
        }
        let mut bad = rhs.clone();
        bad[3] = Real::NAN;
        let mut c = vec![0.0; n];
        let rep = gauss_seidel(lat, inter, &bad, &mut c, cg(Solver::Cg, 5, 0.0));
        assert_eq!(rep.stop, Stop::NotFinite);
        let mut c = vec![0.0; n];
        let rep = gauss_seidel(lat, inter, &vec![0.0; n], &mut c, cg(Solver::Cg, 5, 0.0));
        assert_eq!(rep.stop, Stop::ZeroRhs);
    }

    /// `cg` on split rows (the default: memory for them) and the explicit symmetric-sweep
    /// CG (`assemble_mb: 0`) give the same iterates up to rounding on a partial active set,
    /// cold and warm, and the same residual curve; the split rows hold the active entries
    /// of the stored rows without the zeros between bases of one colour group.
    #[test]
    fn smoke_project_split_cg_is_the_symmetric_sweep_cg() {
        let (lat, _, inter) = fixture();
        let n = lat.len();
        let active: Vec<bool> = (0..n).map(|i| i % 7 != 3 && i % 4 != 1).collect();
        let mut want = target(n);
        for (w, &a) in want.iter_mut().zip(&active) {
            if !a {
                *w = 0.0;
            }
        }
        let rhs = gram_apply(inter, &want);
        let groups: Vec<Vec<usize>> = (lat.colour_groups().into_iter())
            .map(|g| g.into_iter().filter(|&i| active[i]).collect::<Vec<_>>())
            .filter(|g| !g.is_empty())
            .collect();
        let a = Active2 {
            inter,
            active: Some(&active),
            groups,
        };
        let mut split = Split::default();
        assert!(split.fill(&a, None, usize::MAX));
        let nonzero: usize = (0..n)
            .filter(|&i| active[i])
            .map(|i| {
                (inter.rows[i].iter())
                    .filter(|e| active[e.j] && e.c.gram != 0.0)
                    .count()
            })
            .sum();
        assert_eq!(
            (split.len(), split.entries()),
            (active.iter().filter(|&&x| x).count(), nonzero)
        );
        let all: usize = (0..n)
            .filter(|&i| active[i])
            .map(|i| inter.rows[i].len())
            .sum();
        assert!(!split.fill(&a, None, all - 1) && split.is_empty());
        // ω = 1: the symmetric Gauss–Seidel sweep; otherwise SSOR(ω), explicit as a
        // forward and a backward SOR pass, split as Eisenstat's form with D/ω.
        for (start, omega) in [(0.0, 1.0), (0.7, 1.0), (0.0, 0.6), (0.7, 0.6), (0.7, 1.5)] {
            for its in [1, 3, 8, 20] {
                let run = |assemble_mb| {
                    let mut c: Vec<Real> = want.iter().map(|w| start * w).collect();
                    let p = GsParams {
                        assemble_mb,
                        relaxation: omega,
                        ..cg(Solver::Cg, its, 0.0)
                    };
                    let rep = gauss_seidel_active(lat, inter, &rhs, &mut c, p, Some(&active));
                    (c, rep)
                };
                let ((explicit, er), (split, sr)) = (run(0), run(4096));
                let diff = energy_error(inter, &split, &explicit).sqrt();
                let err = energy_error(inter, &explicit, &want).sqrt();
                // Rounding: relative to the error, or at the floor once converged.
                let floor = 1e-12 * energy_error(inter, &vec![0.0; n], &want).sqrt();
                assert!(
                    diff <= 1e-9 * err + floor,
                    "start {start}, ω {omega}, {its}: {diff:e} vs {err:e}"
                );
                assert_eq!(er.residuals.len(), sr.residuals.len());
                for (x, y) in er.residuals.iter().zip(&sr.residuals) {
                    assert!((x - y).abs() <= 1e-8 * x, "{x} vs {y}");
                }
                assert!((0..n).filter(|&i| !active[i]).all(|i| split[i] == 0.0));
            }
        }
    }
}
