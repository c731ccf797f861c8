//! Conjugate gradients preconditioned by a symmetric Gauss–Seidel sweep at the cost of one
//! Gram product per iteration (Eisenstat's trick; S. C. Eisenstat, "Efficient
//! implementation of a class of preconditioned conjugate gradient methods", SIAM J. Sci.
//! Stat. Comput. 2, 1981). Not in the thesis.
//!
//! Write the active block in sweep order as A = L + D + Lᵀ: D the diagonal blocks (one
//! basis each, or one line each with [`Blocks::Line`]), L the entries to bases of earlier
//! colour groups. The symmetric sweep of [`Solver::Cg`] is M = (D + L) D⁻¹ (D + Lᵀ), and CG
//! with it is CG on Â = (D + L)⁻¹ A (D + Lᵀ)⁻¹ with the preconditioner D in the variable
//! ŷ = (D + Lᵀ) c. Since A = (D + L) + (D + Lᵀ) − D,
//!
//!   Â v = t + (D + L)⁻¹ (v − D t),  t = (D + Lᵀ)⁻¹ v,
//!
//! one backward and one forward triangular solve, which between them read every entry of
//! the block once: one product per iteration, where the explicit sweep costs a product and
//! two sweeps (three). The iterates are those of the explicit form up to rounding, and
//! c += α t needs no extra solve. The residual b − A c = (D + L) r̂ costs the L entries when
//! it is checked.
//!
//! The rows are copied once per solve into [`Split`]: positions in sweep order (colour
//! group by colour group, the bases of a line contiguous), each row as its L, D and Lᵀ
//! entries, so the triangular solves run through memory in order. Within a colour group
//! blocks are independent (no Gram entry joins two of them), so a group is solved in
//! parallel with the bits of the sequential solve; dot products sum in fixed chunks: the
//! same bits on any thread count.

use crate::math::Real;
// CHUNK: positions per chunk of stored rows (built in parallel), those of `chunk_bounds`.
use crate::smoke::model::projection::{
    cg_loop, chunk_bounds, dot4_from, dot4_lanes, sum_fixed, ActiveGram, Blocks, CgOps, GsParams,
    GsReport, Line, Lines, Rows, BAND, CHUNK,
};
use rayon::prelude::*;

/// Groups with fewer positions are solved sequentially (the same bits; no fork cost).
const PARALLEL_MIN: usize = 256;

/// The active block in sweep order with every row split into its L, D and Lᵀ entries
/// (module docs). Memory is kept from solve to solve.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Split {
    /// The basis at each position.
    basis: Vec<usize>,
    /// Positions of colour group g: `group_start[g]..group_start[g + 1]`.
    group_start: Vec<usize>,
    /// Diagonal blocks of group g: `group_blocks[g]..group_blocks[g + 1]`, indices into
    /// `block_start` (and, with lines, the g-th line group's lines in order).
    group_blocks: Vec<usize>,
    /// Positions of block b: `block_start[b]..block_start[b + 1]`.
    block_start: Vec<usize>,
    /// Whether the blocks are lines (solved by their [`Line`] factors) or single bases.
    lines: bool,
    /// (BᵀB)_pp.
    diag: Vec<Real>,
    chunks: Vec<SplitChunk>,
}

/// The rows of a chunk in three parts ([`Rows`], values shared between rows of one class).
/// The parts live in separate arrays so that a triangular solve, which reads one part,
/// streams through that part alone: with the parts of a row side by side it ran at the speed
/// of a whole product (the prefetcher fetched the part it skipped), 4.1–4.4 ms against
/// 4.0 ms for every entry on the 3D bench.
#[derive(Clone, Debug, Default, PartialEq)]
struct SplitChunk {
    /// L (entries to earlier groups), D (the row's own block, its diagonal included) and
    /// Lᵀ (entries to later groups), each in column order.
    parts: [Rows; 3],
}

const LOWER: usize = 0;
const DIAG: usize = 1;
const UPPER: usize = 2;

/// Which parts of a row a product reads.
#[derive(Clone, Copy)]
enum Part {
    Lower,
    Diag,
    LowerDiag,
    All,
}

impl Split {
    /// Fills `self` with the active block of `a` in the order of `lines` (line blocks) or
    /// of `a`'s colour groups (points). False, and `self` emptied, when the rows could hold
    /// more than `max_entries` entries, when the groups do not hold every active basis
    /// exactly once, or when a line's factors are not exact (the diagonal fallback of
    /// [`Line::diagonal`]: its block is not the one stored in the rows).
    pub fn fill(&mut self, a: &impl ActiveGram, lines: Option<&Lines>, max_entries: usize) -> bool {
        let ok = self.fill_inner(a, lines, max_entries);
        if !ok {
            *self = Split::default();
        }
        ok
    }

    fn fill_inner(
        &mut self,
        a: &impl ActiveGram,
        lines: Option<&Lines>,
        max_entries: usize,
    ) -> bool {
        let n = a.bases();
        if n > u32::MAX as usize {
            return false;
        }
        self.basis.clear();
        self.group_start.clear();
        self.group_blocks.clear();
        self.block_start.clear();
        self.lines = lines.is_some();
        self.group_start.push(0);
        self.group_blocks.push(0);
        self.block_start.push(0);
        match lines {
            Some(l) => {
                for g in &l.groups {
                    for line in g {
                        if !line.is_exact() {
                            return false;
                        }
                        self.basis.extend_from_slice(line.bases());
                        self.block_start.push(self.basis.len());
                    }
                    self.group_start.push(self.basis.len());
                    self.group_blocks.push(self.block_start.len() - 1);
                }
            }
            None => {
                for g in a.groups() {
                    for &i in g {
                        self.basis.push(i);
                        self.block_start.push(self.basis.len());
                    }
                    self.group_start.push(self.basis.len());
                    self.group_blocks.push(self.block_start.len() - 1);
                }
            }
        }
        // Position and group of every basis; every active basis exactly once.
        const NONE: u32 = u32::MAX;
        let mut pos = vec![NONE; n];
        let mut group = vec![0u32; self.basis.len()];
        for g in 0..self.group_start.len() - 1 {
            for p in self.group_start[g]..self.group_start[g + 1] {
                let i = self.basis[p];
                if i >= n || !a.is_active(i) || pos[i] != NONE {
                    return false;
                }
                pos[i] = p as u32;
                group[p] = g as u32;
            }
        }
        if (0..n).filter(|&i| a.is_active(i)).count() != self.basis.len() {
            return false;
        }
        let mut block = vec![0u32; self.basis.len()];
        for b in 0..self.block_start.len() - 1 {
            for p in self.block_start[b]..self.block_start[b + 1] {
                block[p] = b as u32;
            }
        }
        let m = self.basis.len();
        let basis = &self.basis;
        let Some(bounds) = chunk_bounds(m, |p| a.row_len_bound(basis[p]), max_entries) else {
            return false;
        };
        self.diag.clear();
        self.diag.extend(self.basis.iter().map(|&i| a.diag(i)));
        self.chunks.resize_with(bounds.len(), SplitChunk::default);
        let basis = &self.basis;
        let consistent: bool = self
            .chunks
            .par_iter_mut()
            .zip(bounds.par_iter())
            .enumerate()
            .map(|(k, (ch, &b))| {
                // L and U are each reserved for the whole bound: memory is touched only
                // where written, and no part is moved as it grows.
                for part in &mut ch.parts {
                    part.clear();
                }
                // A row's own block is a line: its entries lie within BAND of the diagonal.
                let rows = ((k + 1) * CHUNK).min(m) - k * CHUNK;
                for (part, cap) in [(LOWER, b), (DIAG, b.min(rows * (2 * BAND + 1))), (UPPER, b)] {
                    ch.parts[part].reserve(cap);
                }
                let mut ok = true;
                for p in k * CHUNK..((k + 1) * CHUNK).min(m) {
                    let (gp, bp) = (group[p], block[p]);
                    a.row_entries(basis[p], |j, v| {
                        let q = pos[j];
                        if q == NONE {
                            return;
                        }
                        let gq = group[q as usize];
                        let part = if gq < gp {
                            LOWER
                        } else if gq > gp {
                            UPPER
                        } else if block[q as usize] == bp {
                            DIAG
                        } else {
                            // Two blocks of one group must not interact.
                            ok &= v == 0.0;
                            return;
                        };
                        ch.parts[part].push(q, v);
                    });
                    // Each part in the order the row was visited.
                    for part in &mut ch.parts {
                        part.end_row();
                    }
                }
                for part in &mut ch.parts {
                    part.seal();
                }
                ok
            })
            .reduce(|| true, |x, y| x && y);
        consistent
    }

    /// Active bases.
    pub fn len(&self) -> usize {
        self.basis.len()
    }
    pub fn is_empty(&self) -> bool {
        self.basis.is_empty()
    }
    /// Stored entries.
    pub fn entries(&self) -> usize {
        (self.chunks.iter())
            .flat_map(|c| c.parts.iter())
            .map(Rows::entries)
            .sum()
    }
    /// Values held for the stored entries ([`Rows`]: rows of one class share theirs).
    pub fn values(&self) -> usize {
        (self.chunks.iter())
            .flat_map(|c| c.parts.iter())
            .map(Rows::values)
            .sum()
    }

    /// Σ over the entries of `part` of row p of G_pq v_q. The parts of a row are summed
    /// in one run of lanes (L, D, Lᵀ in order), as if they were stored side by side.
    #[inline]
    fn dot(&self, p: usize, part: Part, v: &[Real]) -> Real {
        let ch = &self.chunks[p / CHUNK];
        let r = p % CHUNK;
        let parts: &[usize] = match part {
            Part::Lower => &[LOWER],
            Part::Diag => &[DIAG],
            Part::LowerDiag => &[LOWER, DIAG],
            Part::All => &[LOWER, DIAG, UPPER],
        };
        let mut s = [0.0; 4];
        let mut lane = 0;
        for &k in parts {
            let (cols, vals) = ch.parts[k].row(r);
            dot4_lanes(cols, vals, v, 0, &mut s, lane);
            lane += cols.len();
        }
        (s[0] + s[1]) + (s[2] + s[3])
    }

    /// out_p = Σ_part G_pq v_q for every position.
    fn product(&self, part: Part, v: &[Real], out: &mut [Real]) {
        out.par_iter_mut()
            .with_min_len(PARALLEL_MIN)
            .enumerate()
            .for_each(|(p, o)| *o = self.dot(p, part, v));
    }

    /// Solves (D/ω + L) y = v (forward) or (D/ω + Lᵀ) y = v (backward) group by group
    /// (ω = `omega`, the relaxation; 1: Gauss–Seidel's D + L).
    fn triangular(
        &self,
        lines: Option<&Lines>,
        v: &[Real],
        y: &mut [Real],
        backward: bool,
        omega: Real,
    ) {
        let groups = self.group_start.len() - 1;
        for k in 0..groups {
            let g = if backward { groups - 1 - k } else { k };
            let (s, e) = (self.group_start[g], self.group_start[g + 1]);
            // Forward solves read earlier groups (positions < s), backward ones later
            // groups (positions ≥ e).
            let (before, rest) = y.split_at_mut(s);
            let (cur, after) = rest.split_at_mut(e - s);
            let known: &[Real] = if backward { after } else { before };
            // Columns index the whole vector: offset the known side back.
            let off = if backward { e } else { 0 };
            let k = if backward { UPPER } else { LOWER };
            let rhs = |p: usize| -> Real {
                let (cols, vals) = self.chunks[p / CHUNK].parts[k].row(p % CHUNK);
                v[p] - dot4_from(cols, vals, known, off)
            };
            let (b0, b1) = (self.group_blocks[g], self.group_blocks[g + 1]);
            match (self.lines, lines) {
                (true, Some(l)) => {
                    let group = &l.groups[g];
                    debug_assert_eq!(group.len(), b1 - b0);
                    let solve_block = |b: usize, out: &mut [Real]| {
                        let p0 = self.block_start[b];
                        for (t, o) in out.iter_mut().enumerate() {
                            *o = rhs(p0 + t);
                        }
                        group[b - b0].solve(out);
                        out.iter_mut().for_each(|o| *o *= omega);
                    };
                    if e - s >= PARALLEL_MIN {
                        let mut slices: Vec<(usize, &mut [Real])> = Vec::with_capacity(b1 - b0);
                        let mut tail = cur;
                        for b in b0..b1 {
                            let len = self.block_start[b + 1] - self.block_start[b];
                            let (head, t) = tail.split_at_mut(len);
                            slices.push((b, head));
                            tail = t;
                        }
                        slices
                            .into_par_iter()
                            .for_each(|(b, out)| solve_block(b, out));
                    } else {
                        let mut tail = cur;
                        for b in b0..b1 {
                            let len = self.block_start[b + 1] - self.block_start[b];
                            let (head, t) = tail.split_at_mut(len);
                            solve_block(b, head);
                            tail = t;
                        }
                    }
                }
                _ => {
                    let point =
                        |t: usize, o: &mut Real| *o = omega * (rhs(s + t) / self.diag[s + t]);
                    if e - s >= PARALLEL_MIN {
                        cur.par_iter_mut()
                            .enumerate()
                            .for_each(|(t, o)| point(t, o));
                    } else {
                        cur.iter_mut().enumerate().for_each(|(t, o)| point(t, o));
                    }
                }
            }
        }
    }
}

impl Line {
    /// Whether the factors are of the line's block itself (not [`Line::diagonal`]'s
    /// fallback for a block that did not factor).
    pub fn is_exact(&self) -> bool {
        self.exact
    }
}

/// Whether `p` asks for the split-row CG (the `cg` solver with memory for its rows).
pub fn applies(p: &GsParams) -> bool {
    p.solver == crate::smoke::model::projection::Solver::Cg && p.assemble_mb > 0
}

/// The CG of [`cg_loop`] on Â = P⁻¹ A P⁻ᵀ with the preconditioner D, P = D/ω + L (ω the
/// relaxation; SSOR(ω), Gauss–Seidel's D + L at ω = 1), in position space: x is the
/// coefficients themselves (moved along t = P⁻ᵀ d), r the transformed residual
/// r̂ = P⁻¹ (b − A x). With K = (2/ω − 1) D, A = P + Pᵀ − K, so Â d = t + P⁻¹ (d − K t).
/// (The middle factor of SSOR is D/ω; CG does not see the constant 1/ω.)
struct Eisenstat<'a> {
    split: &'a Split,
    lines: Option<&'a Lines>,
    norm: Real,
    omega: Real,
    w: Vec<Real>,
}

impl CgOps for Eisenstat<'_> {
    fn apply(&mut self, d: &[Real], q: &mut [Real], t: &mut [Real]) {
        // q = Â d: t = P⁻ᵀ d, w = d − K t, q = t + P⁻¹ w (K = D at ω = 1, exactly).
        let (split, w, omega) = (self.split, &mut self.w, self.omega);
        let k = 2.0 / omega - 1.0;
        split.triangular(self.lines, d, t, true, omega);
        split.product(Part::Diag, t, w);
        w.par_iter_mut()
            .zip(d.par_iter())
            .for_each(|(wi, di)| *wi = di - k * *wi);
        split.triangular(self.lines, w, q, false, omega);
        q.par_iter_mut()
            .zip(t.par_iter())
            .for_each(|(qi, ti)| *qi += ti);
    }
    fn precondition(&mut self, r: &[Real], z: &mut [Real]) {
        self.split.product(Part::Diag, r, z);
    }
    fn residual(&mut self, r: &[Real]) -> Real {
        // b − A x = P r̂ = L r̂ + D r̂ / ω.
        let w = &mut self.w;
        if self.omega == 1.0 {
            self.split.product(Part::LowerDiag, r, w);
        } else {
            let (split, omega) = (self.split, self.omega);
            w.par_iter_mut()
                .with_min_len(PARALLEL_MIN)
                .enumerate()
                .for_each(|(p, o)| {
                    *o = split.dot(p, Part::Lower, r) + split.dot(p, Part::Diag, r) / omega
                });
        }
        sum_fixed(w.len(), |k| w[k] * w[k]).sqrt() / self.norm
    }
}

/// CG with the symmetric sweep of `p` in Eisenstat's form on `split` (filled for `a` and
/// `p`'s blocks), from `c`; `rhs` is zero off the active set, `norm` = ‖rhs‖ > 0.
pub fn solve(
    a: &impl ActiveGram,
    split: &Split,
    rhs: &[Real],
    c: &mut [Real],
    norm: Real,
    p: GsParams,
) -> GsReport {
    let lines = match p.blocks {
        Blocks::Line => a.lines(),
        Blocks::Point => None,
    };
    let m = split.len();
    let mut x: Vec<Real> = split.basis.iter().map(|&i| c[i]).collect();
    // r = b − A x, then r̂ = P⁻¹ r.
    let mut r = vec![0.0; m];
    split.product(Part::All, &x, &mut r);
    (r.par_iter_mut())
        .zip(split.basis.par_iter())
        .for_each(|(ri, &i)| *ri = rhs[i] - *ri);
    let initial = sum_fixed(m, |k| r[k] * r[k]).sqrt() / norm;
    let mut rh = vec![0.0; m];
    split.triangular(lines, &r, &mut rh, false, p.relaxation);
    let mut ops = Eisenstat {
        split,
        lines,
        norm,
        omega: p.relaxation,
        w: r,
    };
    let report = cg_loop(&mut ops, &mut x, &mut rh, initial, p);
    for (&i, &v) in split.basis.iter().zip(&x) {
        c[i] = v;
    }
    report
}
