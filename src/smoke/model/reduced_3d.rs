//! The 3D reduced velocity model (thesis §3.4.6, §3.5): [`Model3`] implements
//! [`Model`] on a [`Lattice3`] of collocated x-, y-, z-aligned triplets with interaction
//! stencils ([`Stencils`]) instead of per-pair storage.
//!
//! * velocity (Eq. 3.3): factored per-layer evaluation ([`Lattice3::for_each_at`]); bases
//!   with a [`Warp`] are skipped there and evaluated as J_M(u) b(u), u = M⁻¹(x), from a
//!   uniform bucket grid of warped bases.
//! * rhs: Σ_p w_p b_i(x_p) · f_p, sequential over samples (deterministic).
//! * project (§3.5.1): multicolour Gauss–Seidel on the active bases. Colour groups
//!   ([`Lattice3::colour_of`]): per layer and alignment, in-plane index parity × axial
//!   index mod 4 (48 groups per layer at φ = 1/4, 6 at φ = 1/2); same-colour Gram entries
//!   are structural zeros, so the parallel update equals the sequential one bit for bit.
//! * transport: Eq. 3.21 displacement Δt Σ_j c_j t_ij, 8-corner trilinear weights (corrected
//!   Eq. 3.23) and Eq. 3.24 rotation ω_i = Δt Σ_j c_j r_ij: the axis e_a is rotated by ω
//!   (Rodrigues) and the coefficient goes to the three collocated bases of every corner in
//!   proportion to the rotated axis' components; the products are L¹-normalised (signed)
//!   over the active targets that exist.
//! * cascade (Eqs. 3.25–3.27, isotropic, q = 1): layer l gives τ(k_l) c_i to layer l + 1
//!   with v_ij = (BᵀB)_ij / Σ_l |(BᵀB)_il| over active targets; the finest layer dissipates.
//!
//! Every parallel loop writes per-index results that are reduced in index order, so all
//! results are identical at any thread count.

use crate::geom::vec3::V3;
use crate::math::Real;
use crate::smoke::basis::analytic::Axis;
use crate::smoke::model::cascade::CascadeParams;
use crate::smoke::model::interactions_3d::{Dictionary3, Stencils};
use crate::smoke::model::lattice_3d::{Lattice3, Lattice3Spec};
use crate::smoke::model::projection::{GsParams, GsReport, Line, Lines, BAND};
use crate::smoke::model::transport::MoveReport;
use crate::smoke::model::{ForceSample, Model, ModelError, TransportReport, Warp};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::sync::Arc;

const SNAP: Real = 1e-9;
/// Cells per axis of the warped-basis bucket grid.
const WARP_GRID: usize = 16;

/// Warped bases and a uniform bucket grid over the domain box.
#[derive(Clone, Debug, Default)]
struct Warps {
    map: BTreeMap<usize, Arc<dyn Warp>>,
    flag: Vec<bool>,
    lo: [Real; 3],
    cell: [Real; 3],
    buckets: Vec<Vec<usize>>,
}

impl Warps {
    fn new(n: usize, lo: [Real; 3], hi: [Real; 3]) -> Warps {
        Warps {
            map: BTreeMap::new(),
            flag: vec![false; n],
            lo,
            cell: [0, 1, 2].map(|a| (hi[a] - lo[a]) / WARP_GRID as Real),
            buckets: vec![Vec::new(); WARP_GRID * WARP_GRID * WARP_GRID],
        }
    }
    fn cell_of(&self, x: Real, a: usize) -> usize {
        let v = ((x - self.lo[a]) / self.cell[a]).floor();
        if v.is_nan() || v < 0.0 {
            0
        } else {
            (v as usize).min(WARP_GRID - 1)
        }
    }
    fn cells(&self, w: &dyn Warp) -> Vec<usize> {
        let (lo, hi) = w.bounds();
        let mut r = [(0usize, WARP_GRID - 1); 3];
        for (a, ra) in r.iter_mut().enumerate() {
            if lo[a].is_finite() && hi[a].is_finite() && lo[a] <= hi[a] {
                *ra = (self.cell_of(lo[a], a), self.cell_of(hi[a], a));
            }
        }
        let mut out = Vec::new();
        for z in r[2].0..=r[2].1 {
            for y in r[1].0..=r[1].1 {
                for x in r[0].0..=r[0].1 {
                    out.push((z * WARP_GRID + y) * WARP_GRID + x);
                }
            }
        }
        out
    }
    fn set(&mut self, i: usize, w: Option<Arc<dyn Warp>>) {
        if i >= self.flag.len() {
            return;
        }
        if let Some(old) = self.map.remove(&i) {
            for c in self.cells(old.as_ref()) {
                self.buckets[c].retain(|&j| j != i);
            }
        }
        self.flag[i] = w.is_some();
        if let Some(w) = w {
            for c in self.cells(w.as_ref()) {
                let b = &mut self.buckets[c];
                if let Err(p) = b.binary_search(&i) {
                    b.insert(p, i);
                }
            }
            self.map.insert(i, w);
        }
    }
    fn bucket(&self, x: [Real; 3]) -> &[usize] {
        let c = [0, 1, 2].map(|a| self.cell_of(x[a], a));
        &self.buckets[(c[2] * WARP_GRID + c[1]) * WARP_GRID + c[0]]
    }
}

/// The 3D model-reduced velocity field and its dynamics.
#[derive(Clone, Debug)]
pub struct Model3 {
    lat: Lattice3,
    st: Stencils,
    params: CascadeParams,
    tau: Vec<Real>,
    active: Vec<bool>,
    groups: Vec<Vec<usize>>,
    /// G between two bases of one layer and alignment `d` = 0..=BAND steps apart along
    /// their axis, per layer and axis (translation invariant: the lattice is regular).
    band: Vec<[[Real; BAND + 1]; 3]>,
    /// The active bases in line blocks (`gauss_seidel.blocks: "line"`).
    lines: Lines,
    warps: Warps,
    /// Memory of the projection's assembled rows, kept from solve to solve.
    rows: RowScratch,
    /// Changes of the active set so far: rows copied for one generation are used again.
    generation: u64,
}

/// The projection's assembled rows, reused by every solve of one model (a clone starts
/// empty).
#[derive(Debug, Default)]
struct RowScratch(std::sync::Mutex<crate::smoke::model::projection::Assembled>);

impl Clone for RowScratch {
    fn clone(&self) -> Self {
        RowScratch::default()
    }
}

/// The line blocks of the `active` bases: per layer and alignment, the active bases on
/// each lattice line along that axis, grouped by in-plane index modulo the support in
/// lattice steps (4 at φ = 1/4, 2 at φ = 1/2) so that lines of a group do not overlap.
/// A line whose block is not positive definite in working precision (not expected: its
/// bases are independent) is factored with its diagonal doubled, a damped block update,
/// or failing that updated by that doubled diagonal alone.
fn line_blocks(lat: &Lattice3, band: &[[[Real; BAND + 1]; 3]], active: &[bool]) -> Lines {
    let reach: i64 = match lat.tiling() {
        crate::smoke::basis::analytic::Tiling::Quarter => 4,
        crate::smoke::basis::analytic::Tiling::Half => 2,
    };
    let mut groups = Vec::new();
    for (l, layer) in lat.layers().iter().enumerate() {
        for (a, axis) in Axis::ALL.iter().enumerate() {
            let [p0, p1] = axis.plane();
            let mut by_colour: Vec<Vec<Line>> = vec![Vec::new(); (reach * reach) as usize];
            for i1 in 0..layer.n[p1] {
                for i0 in 0..layer.n[p0] {
                    let mut bases = Vec::new();
                    let mut pos = Vec::new();
                    for t in 0..layer.n[a] {
                        let mut r = [0usize; 3];
                        r[p0] = i0;
                        r[p1] = i1;
                        r[a] = t;
                        let flat =
                            layer.first + 3 * ((r[2] * layer.n[1] + r[1]) * layer.n[0] + r[0]) + a;
                        if active[flat] {
                            bases.push(flat);
                            pos.push(t as i64);
                        }
                    }
                    if bases.is_empty() {
                        continue;
                    }
                    let colour = (layer.lo[p0] + i0 as i64).rem_euclid(reach)
                        + reach * (layer.lo[p1] + i1 as i64).rem_euclid(reach);
                    let g = band[l][a];
                    let mut damped = g;
                    damped[0] *= 2.0;
                    let line = (Line::new(&bases, &pos, &g))
                        .or_else(|| Line::new(&bases, &pos, &damped))
                        .unwrap_or_else(|| Line::diagonal(&bases, damped[0]));
                    by_colour[colour as usize].push(line);
                }
            }
            groups.extend(by_colour.into_iter().filter(|g| !g.is_empty()));
        }
    }
    Lines { groups }
}

/// Where one basis' coefficient goes: targets and weights, moved, off-axis weight.
type Target = (Vec<(usize, Real)>, bool, Real);

/// Snap a lattice coordinate onto a node when within [`SNAP`]: (floor, fraction).
fn split(u: Real) -> (i64, Real) {
    let r = u.round();
    if (u - r).abs() < SNAP {
        return (r as i64, 0.0);
    }
    let f = u.floor();
    (f as i64, u - f)
}

/// The unit axis e_a rotated by the rotation vector ω (angle ‖ω‖, Rodrigues); exactly
/// e_a when ω = 0.
pub fn rotate_axis(a: usize, w: [Real; 3]) -> [Real; 3] {
    let mut e = [0.0; 3];
    e[a] = 1.0;
    let th = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
    if th == 0.0 || !th.is_finite() {
        return e;
    }
    let k = w.map(|v| v / th);
    let (s, c) = th.sin_cos();
    let kxe = [
        k[1] * e[2] - k[2] * e[1],
        k[2] * e[0] - k[0] * e[2],
        k[0] * e[1] - k[1] * e[0],
    ];
    let kde = k[a];
    [0, 1, 2].map(|i| e[i] * c + kxe[i] * s + k[i] * kde * (1.0 - c))
}

/// τ(k) = λ‖k‖^ε per layer (‖k‖ = √3 k), refusing τ ≥ 1 with the layer named.
fn rates(lat: &Lattice3, cascade: CascadeParams) -> Result<Vec<Real>, ModelError> {
    if !(cascade.lambda.is_finite() && cascade.lambda >= 0.0) {
        return Err(ModelError(format!(
            "cascade lambda must be finite and ≥ 0, got {}",
            cascade.lambda
        )));
    }
    if !cascade.epsilon.is_finite() {
        return Err(ModelError(format!(
            "cascade epsilon must be finite, got {}",
            cascade.epsilon
        )));
    }
    let mut tau = Vec::new();
    for l in lat.layers() {
        let norm = (3.0 as Real).sqrt() * l.k as Real;
        let t = cascade.lambda * norm.powf(cascade.epsilon);
        if t.is_nan() || t >= 1.0 {
            return Err(ModelError(format!(
                "τ(k) = λ‖k‖^ε = {t} ≥ 1 on layer k = [{k}, {k}, {k}]: lower λ (or ε) so every layer transfers less than all its energy per step",
                k = l.k
            )));
        }
        tau.push(t);
    }
    Ok(tau)
}

impl Model3 {
    /// Build the lattice and its stencils; refuses τ(k) = λ‖k‖^ε ≥ 1 (‖k‖ = √3 k),
    /// naming the layer.
    pub fn new(spec: Lattice3Spec, cascade: CascadeParams) -> Result<Model3, ModelError> {
        let lat = Lattice3::new(spec).map_err(|e| ModelError(e.to_string()))?;
        let mut dict = Dictionary3::for_lattice(&lat);
        Model3::from_lattice(lat, cascade, &mut dict)
    }

    /// [`Model3::new`] on a built lattice with the interaction values of `dict` (§3.5.4):
    /// missing layer differences are computed and added to it (`stencils().computed` counts
    /// them), so a loaded dictionary gives the same model as a fresh one, bit for bit.
    pub fn from_lattice(
        lat: Lattice3,
        cascade: CascadeParams,
        dict: &mut Dictionary3,
    ) -> Result<Model3, ModelError> {
        let tau = rates(&lat, cascade)?;
        let computed = dict.fill(&lat).map_err(|e| ModelError(e.to_string()))?;
        let mut st =
            Stencils::from_dictionary(&lat, dict).map_err(|e| ModelError(e.to_string()))?;
        st.computed = computed;
        let n = lat.len();
        let groups = lat.colour_groups(|_| true);
        let warps = Warps::new(n, lat.spec().lo, lat.spec().hi);
        let mut m = Model3 {
            lat,
            st,
            params: cascade,
            tau,
            active: vec![true; n],
            groups,
            band: Vec::new(),
            lines: Lines::default(),
            warps,
            rows: RowScratch::default(),
            generation: 0,
        };
        m.band = m.line_band();
        m.lines = line_blocks(&m.lat, &m.band, &m.active);
        Ok(m)
    }

    /// The within-line Gram entries per layer and axis, read off the stencils at the
    /// layer's first node (0 where the layer has too few nodes along the axis).
    fn line_band(&self) -> Vec<[[Real; BAND + 1]; 3]> {
        (self.lat.layers().iter())
            .map(|layer| {
                [0, 1, 2].map(|a| {
                    let first = layer.first + a;
                    let step = 3 * layer.lin([0, 1, 2].map(|b| (b == a) as i64)) as usize;
                    [0, 1, 2, 3].map(|d| {
                        if d < layer.n[a] {
                            self.gram(first, first + d * step)
                        } else {
                            0.0
                        }
                    })
                })
            })
            .collect()
    }

    /// The same model with other cascade parameters (stencils reused).
    pub fn with_cascade(&self, cascade: CascadeParams) -> Result<Model3, ModelError> {
        let tau = rates(&self.lat, cascade)?;
        Ok(Model3 {
            params: cascade,
            tau,
            ..self.clone()
        })
    }

    pub fn lattice(&self) -> &Lattice3 {
        &self.lat
    }
    pub fn stencils(&self) -> &Stencils {
        &self.st
    }
    pub fn cascade_params(&self) -> CascadeParams {
        self.params
    }
    /// τ per layer.
    pub fn tau(&self) -> &[Real] {
        &self.tau
    }
    /// Colour groups of the active bases, in sweep order.
    pub fn groups(&self) -> &[Vec<usize>] {
        &self.groups
    }

    /// (BᵀB c)_i over the stored entries of active columns, summed in the lanes of
    /// [`crate::smoke::model::projection::sum4`] (the bits of the assembled rows).
    #[inline(always)]
    pub fn gram_dot(&self, i: usize, c: &[Real]) -> Real {
        let lanes = crate::smoke::model::projection::Lanes::default();
        (self.st)
            .gram_fold(
                &self.lat,
                self.lat.locate(i),
                0..self.st.layers,
                lanes,
                |mut s, j, g| {
                    if self.active[j] {
                        s.add(g * c[j])
                    }
                    s
                },
            )
            .sum()
    }
    /// G_ij from the stencils (0 when not overlapping or structurally zero).
    pub fn gram(&self, i: usize, j: usize) -> Real {
        let (li, idx, ai) = self.lat.locate(i);
        let mut out = 0.0;
        self.st
            .gram_row(&self.lat, li, idx, ai, 0..self.st.layers, |k, g| {
                if k == j {
                    out = g
                }
            });
        out
    }
    /// (t_ij, r_ij) from the stencils.
    pub fn t_r(&self, i: usize, j: usize) -> ([Real; 3], [Real; 3]) {
        let (li, idx, _) = self.lat.locate(i);
        let mut out = ([0.0; 3], [0.0; 3]);
        self.st.tr_row(&self.lat, li, idx, |k, t, r| {
            if k == j {
                out = (*t, *r)
            }
        });
        out
    }
    /// BᵀB c on the active bases (0 elsewhere).
    pub fn gram_apply(&self, c: &[Real]) -> Vec<Real> {
        (0..self.lat.len())
            .into_par_iter()
            .map(|i| {
                if self.active[i] {
                    self.gram_dot(i, c)
                } else {
                    0.0
                }
            })
            .collect()
    }

    /// Eq. 3.21 and 3.24: (Δt Σ_j c_j t_ij, Δt Σ_j c_j r_ij) for basis i (active j only).
    pub fn motion(&self, i: usize, c: &[Real], dt: Real) -> ([Real; 3], [Real; 3]) {
        let (li, idx, _) = self.lat.locate(i);
        // The sums are threaded through the visit, not captured ([`visit_fold`]).
        let [d0, d1, d2, w0, w1, w2] =
            self.st
                .tr_fold(&self.lat, li, idx, [0.0; 6], |mut s: [Real; 6], j, t, r| {
                    let cj = c[j];
                    if cj != 0.0 && self.active[j] {
                        s[0] += cj * t[0];
                        s[1] += cj * t[1];
                        s[2] += cj * t[2];
                        s[3] += cj * r[0];
                        s[4] += cj * r[1];
                        s[5] += cj * r[2];
                    }
                    s
                });
        ([d0, d1, d2].map(|v| v * dt), [w0, w1, w2].map(|v| v * dt))
    }

    /// Targets of basis i moved by `d` and rotated by `w`: trilinear corner weights
    /// (corrected Eq. 3.23) × rotated-axis components, L¹-normalised over the active
    /// targets that exist.
    pub fn targets(&self, i: usize, d: [Real; 3], w: [Real; 3]) -> Target {
        let (li, idx, ai) = self.lat.locate(i);
        let layer = &self.lat.layers()[li];
        let mut base = [0i64; 3];
        let mut frac = [0.0; 3];
        for a in 0..3 {
            let (b, f) = split(idx[a] as Real + d[a] / layer.spacing);
            base[a] = b;
            frac[a] = f;
        }
        let moved = base != idx || frac != [0.0; 3];
        let rho = rotate_axis(ai, w);
        let mut out = Vec::with_capacity(24);
        for ez in 0..2 {
            for ey in 0..2 {
                for ex in 0..2 {
                    let e = [ex, ey, ez];
                    let mut wq = 1.0;
                    for a in 0..3 {
                        wq *= if e[a] == 0 { 1.0 - frac[a] } else { frac[a] };
                    }
                    if wq == 0.0 {
                        continue;
                    }
                    let node = [0, 1, 2].map(|a| base[a] + e[a] as i64);
                    let Some(nf) = layer.node_flat(node) else {
                        continue;
                    };
                    for (b, &rb) in rho.iter().enumerate() {
                        if rb != 0.0 && self.active[nf + b] {
                            out.push((nf + b, wq * rb));
                        }
                    }
                }
            }
        }
        let s: Real = out.iter().map(|(_, w)| w.abs()).sum();
        let mut off = 0.0;
        if s > 0.0 {
            for (j, w) in out.iter_mut() {
                *w /= s;
                if *j % 3 != ai {
                    off += w.abs();
                }
            }
        }
        (out, moved, off)
    }

    /// Redistribute coefficients for given per-basis displacements and rotation vectors
    /// (targets in parallel, scattered in basis order).
    pub fn redistribute(
        &self,
        c: &[Real],
        disp: &[[Real; 3]],
        rot: &[[Real; 3]],
    ) -> Result<(Vec<Real>, TransportReport), ModelError> {
        let n = self.lat.len();
        if c.len() != n || disp.len() != n || rot.len() != n {
            return Err(ModelError(format!(
                "expected {n} coefficients, displacements and rotations, got {}, {}, {}",
                c.len(),
                disp.len(),
                rot.len()
            )));
        }
        for i in 0..n {
            if !(disp[i].iter().chain(&rot[i]).all(|v| v.is_finite()) && c[i].is_finite()) {
                return Err(ModelError(format!(
                    "basis {i}: non-finite coefficient, displacement {:?} or rotation {:?}",
                    disp[i], rot[i]
                )));
            }
        }
        let targets: Vec<Option<Target>> = (0..n)
            .into_par_iter()
            .map(|i| {
                if c[i] == 0.0 || !self.active[i] {
                    return None;
                }
                Some(self.targets(i, disp[i], rot[i]))
            })
            .collect();
        let mut out = vec![0.0; n];
        let mut rep = TransportReport {
            moved: MoveReport::default(),
            rotated: 0.0,
        };
        for (i, t) in targets.into_iter().enumerate() {
            let Some((w, moved, off)) = t else { continue };
            rep.moved.moved += moved as usize;
            if w.is_empty() {
                rep.moved.lost += c[i].abs();
            }
            rep.rotated += c[i].abs() * off;
            for (j, w) in w {
                out[j] += c[i] * w;
            }
        }
        Ok((out, rep))
    }

    /// Eq. 3.25 on layer totals with constant forcing: ζ ← ζ(1 − τ) + τ_{l−1} ζ_{l−1} + f.
    pub fn step_layers(&self, zeta: &mut [Real], forcing: &[Real]) {
        let old = zeta.to_vec();
        for l in 0..zeta.len().min(self.tau.len()) {
            let mut v = old[l] * (1.0 - self.tau[l]) + forcing.get(l).copied().unwrap_or(0.0);
            if l > 0 {
                v += self.tau[l - 1] * old[l - 1];
            }
            zeta[l] = v;
        }
    }

    /// Σ c_i per layer.
    pub fn layer_totals(&self, c: &[Real]) -> Vec<Real> {
        self.lat
            .layers()
            .iter()
            .map(|l| {
                c.get(l.first..l.first + l.len())
                    .map_or(0.0, |s| s.iter().sum())
            })
            .collect()
    }
}

impl crate::smoke::model::projection::ActiveGram for Model3 {
    fn bases(&self) -> usize {
        self.lat.len()
    }
    fn is_active(&self, i: usize) -> bool {
        self.active[i]
    }
    #[inline]
    fn diag(&self, i: usize) -> Real {
        let (li, _, ai) = self.lat.locate(i);
        self.st.diag[li][ai]
    }
    #[inline]
    fn row_dot(&self, i: usize, c: &[Real]) -> Real {
        self.gram_dot(i, c)
    }
    fn row_entries(&self, i: usize, f: impl FnMut(usize, Real)) {
        let (li, idx, ai) = self.lat.locate(i);
        self.st
            .gram_row(&self.lat, li, idx, ai, 0..self.st.layers, f);
    }
    fn rows_are_computed(&self) -> bool {
        true
    }
    fn row_len_bound(&self, i: usize) -> usize {
        let (li, idx, ai) = self.lat.locate(i);
        self.st.gram_row_len(li, idx, ai)
    }
    fn groups(&self) -> &[Vec<usize>] {
        &self.groups
    }
    fn lines(&self) -> Option<&Lines> {
        Some(&self.lines)
    }
}

impl Model for Model3 {
    fn dim(&self) -> usize {
        3
    }
    fn len(&self) -> usize {
        self.lat.len()
    }
    fn layers(&self) -> usize {
        self.lat.layers().len()
    }
    fn layer_k(&self, l: usize) -> [u32; 3] {
        self.lat.layers().get(l).map_or([0; 3], |l| [l.k; 3])
    }
    fn layer_of(&self, i: usize) -> usize {
        self.lat.layer_of(i).min(self.lat.layers().len() - 1)
    }
    fn centre(&self, i: usize) -> V3 {
        if i >= self.lat.len() {
            return V3::ZERO;
        }
        V3(self.lat.centre(i))
    }
    fn support_half(&self, i: usize) -> V3 {
        let h = self.lat.layers()[self.layer_of(i)].half;
        V3([h; 3])
    }
    fn active(&self) -> &[bool] {
        &self.active
    }
    fn set_active(&mut self, active: Vec<bool>) -> Result<(), ModelError> {
        if active.len() != self.lat.len() {
            return Err(ModelError(format!(
                "active set has {} entries, the model has {} bases",
                active.len(),
                self.lat.len()
            )));
        }
        if active == self.active {
            return Ok(());
        }
        self.active = active;
        self.generation += 1;
        let a = &self.active;
        self.groups = self.lat.colour_groups(|i| a[i]);
        self.lines = line_blocks(&self.lat, &self.band, &self.active);
        Ok(())
    }
    fn set_warp(&mut self, i: usize, warp: Option<Arc<dyn Warp>>) {
        self.warps.set(i, warp);
    }

    fn velocity(&self, c: &[Real], x: V3) -> V3 {
        let x = x.0;
        if !x.iter().all(|v| v.is_finite()) {
            return V3::ZERO;
        }
        let warped = !self.warps.map.is_empty();
        let mut u = [0.0; 3];
        self.lat.for_each_at(x, |i, b| {
            if !self.active[i] || (warped && self.warps.flag[i]) {
                return;
            }
            let ci = c.get(i).copied().unwrap_or(0.0);
            u[0] += ci * b[0];
            u[1] += ci * b[1];
            u[2] += ci * b[2];
        });
        if warped {
            for &i in self.warps.bucket(x) {
                let ci = c.get(i).copied().unwrap_or(0.0);
                if ci == 0.0 || !self.active[i] {
                    continue;
                }
                let Some((p, j)) = self.warps.map.get(&i).and_then(|w| w.pull(V3(x))) else {
                    continue;
                };
                let b = self.lat.basis_velocity(i, p.0);
                for r in 0..3 {
                    u[r] += ci * (j[r][0] * b[0] + j[r][1] * b[1] + j[r][2] * b[2]);
                }
            }
        }
        V3(u)
    }

    fn rhs(&self, samples: &[ForceSample]) -> Vec<Real> {
        let mut rhs = vec![0.0; self.lat.len()];
        for s in samples {
            if !(s.x.is_finite() && s.f.is_finite() && s.w.is_finite()) {
                continue;
            }
            let f = s.f.0;
            self.lat.for_each_at(s.x.0, |i, b| {
                if self.active[i] {
                    rhs[i] += s.w * (b[0] * f[0] + b[1] * f[1] + b[2] * f[2]);
                }
            });
        }
        rhs
    }

    fn project(&self, rhs: &[Real], c: &mut [Real], gs: GsParams) -> GsReport {
        let mut rows = self.rows.0.lock().unwrap_or_else(|e| e.into_inner());
        let generation = Some(self.generation);
        crate::smoke::model::projection::solve_in(self, rhs, c, gs, &mut rows, generation)
    }
    fn forget_rows(&self) {
        self.rows
            .0
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .forget();
    }

    fn transport_by(
        &self,
        c: &[Real],
        by: &[Real],
        dt: Real,
    ) -> Result<(Vec<Real>, TransportReport), ModelError> {
        let n = self.lat.len();
        for (what, v) in [("coefficients", c), ("interaction coefficients", by)] {
            if v.len() != n {
                return Err(ModelError(format!("expected {n} {what}, got {}", v.len())));
            }
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(ModelError(format!("{what}: basis {i} is not finite")));
            }
        }
        if !dt.is_finite() {
            return Err(ModelError(format!("time step must be finite, got {dt}")));
        }
        let (disp, rot): (Vec<[Real; 3]>, Vec<[Real; 3]>) = (0..n)
            .into_par_iter()
            .map(|i| {
                if c[i] == 0.0 || !self.active[i] {
                    ([0.0; 3], [0.0; 3])
                } else {
                    self.motion(i, by, dt)
                }
            })
            .unzip();
        self.redistribute(c, &disp, &rot)
    }

    fn cascade(&self, c: &[Real]) -> Result<Vec<Real>, ModelError> {
        let n = self.lat.len();
        if c.len() != n {
            return Err(ModelError(format!(
                "expected {n} coefficients, got {}",
                c.len()
            )));
        }
        if let Some(i) = c.iter().position(|v| !v.is_finite()) {
            return Err(ModelError(format!(
                "coefficient of basis {i} is not finite"
            )));
        }
        let nl = self.lat.layers().len();
        // Σ_l |(BᵀB)_il| over the active bases l of the next layer (Eq. 3.27).
        let denom: Vec<Real> = (0..n)
            .into_par_iter()
            .map(|i| {
                let (li, idx, ai) = self.lat.locate(i);
                if li + 1 >= nl || !self.active[i] || c[i] == 0.0 {
                    return 0.0;
                }
                (self.st).gram_fold(&self.lat, (li, idx, ai), li + 1..li + 2, 0.0, |s, j, g| {
                    if self.active[j] {
                        s + g.abs()
                    } else {
                        s
                    }
                })
            })
            .collect();
        Ok((0..n)
            .into_par_iter()
            .map(|j| {
                if !self.active[j] {
                    return 0.0;
                }
                let (lj, idx, aj) = self.lat.locate(j);
                let v = c[j] * (1.0 - self.tau[lj]);
                if lj == 0 {
                    return v;
                }
                let t = self.tau[lj - 1];
                (self.st).gram_fold(&self.lat, (lj, idx, aj), lj - 1..lj, v, |v, i, g| {
                    if denom[i] > 0.0 {
                        v + c[i] * t * g / denom[i]
                    } else {
                        v
                    }
                })
            })
            .collect())
    }
}

/// The alignment axis of basis `i` (0 = x, 1 = y, 2 = z).
pub fn axis_of(m: &Model3, i: usize) -> Axis {
    Axis::ALL[m.lattice().locate(i).2]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::smoke::basis::analytic::Tiling;
    use crate::smoke::basis::tabulated::gauss_legendre;
    use crate::smoke::model::interactions_3d::{pair_values, same_colour, ALPHA_R, ALPHA_T};
    use crate::smoke::model::projection::Stop;

    /// Two layers k = 1, 2 on [0, 1.5]³, φ = 1/4 (81 + 1536 bases), built once.
    fn fixture() -> &'static Model3 {
        static F: std::sync::OnceLock<Model3> = std::sync::OnceLock::new();
        F.get_or_init(|| {
            Model3::new(
                Lattice3Spec {
                    hi: [1.5; 3],
                    ..Lattice3Spec::default()
                },
                CascadeParams::default(),
            )
            .expect("fixture")
        })
    }

    fn coeffs(n: usize) -> Vec<Real> {
        (0..n)
            .map(|i| (i * 7919 % 23) as Real / 11.0 - 1.0)
            .collect()
    }

    fn pool<T: Send>(t: usize, f: impl FnOnce() -> T + Send) -> T {
        rayon::ThreadPoolBuilder::new()
            .num_threads(t)
            .build()
            .unwrap()
            .install(f)
    }

    /// ∫ f over the box [lo, hi] by Gauss–Legendre (12 points) on `pieces`³ sub-boxes.
    fn brute(lo: [Real; 3], hi: [Real; 3], pieces: usize, f: impl Fn([Real; 3]) -> Real) -> Real {
        let g = gauss_legendre(12);
        let ax: Vec<Vec<(Real, Real)>> = (0..3)
            .map(|a| {
                let h = (hi[a] - lo[a]) / pieces as Real;
                (0..pieces)
                    .flat_map(|p| {
                        let s = lo[a] + p as Real * h;
                        g.iter()
                            .map(move |&(x, w)| (s + 0.5 * h * (x + 1.0), 0.5 * h * w))
                    })
                    .collect()
            })
            .collect();
        let mut s = 0.0;
        for &(z, wz) in &ax[2] {
            for &(y, wy) in &ax[1] {
                for &(x, wx) in &ax[0] {
                    s += wx * wy * wz * f([x, y, z]);
                }
            }
        }
        s
    }

    /// ⟨b_i, b_j⟩ by brute quadrature of the analytic bases over the support intersection.
    fn brute_gram(m: &Model3, i: usize, j: usize) -> Real {
        let lat = m.lattice();
        let (ci, cj) = (lat.centre(i), lat.centre(j));
        let (hi_, hj) = (
            lat.layers()[lat.layer_of(i)].half,
            lat.layers()[lat.layer_of(j)].half,
        );
        let lo = [0, 1, 2].map(|a| (ci[a] - hi_).max(cj[a] - hj));
        let hi = [0, 1, 2].map(|a| (ci[a] + hi_).min(cj[a] + hj));
        if (0..3).any(|a| hi[a] <= lo[a]) {
            return 0.0;
        }
        brute(lo, hi, 8, |x| {
            let (u, v) = (lat.basis_velocity(i, x), lat.basis_velocity(j, x));
            u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
        })
    }

    #[test]
    fn smoke3_fast_velocity_matches_naive_and_tabulated() {
        let m = fixture();
        let lat = m.lattice();
        let c = coeffs(m.len());
        let (mut err, mut terr, mut vmax) = (0.0f64, 0.0f64, 0.0f64);
        for p in 0..200 {
            let f = |a: Real| 1.5 * (p as Real * a).sin().abs();
            let x = [f(0.618), f(0.377), f(0.913)];
            let fast = m.velocity(&c, V3(x)).0;
            let mut slow = [0.0; 3];
            let mut tab = [0.0; 3];
            for (i, ci) in c.iter().enumerate() {
                let b = lat.basis_velocity(i, x);
                let t = lat.basis_velocity_tabulated(i, x);
                for a in 0..3 {
                    slow[a] += ci * b[a];
                    tab[a] += ci * t[a];
                }
            }
            for a in 0..3 {
                vmax = vmax.max(slow[a].abs());
                err = err.max((fast[a] - slow[a]).abs());
                terr = terr.max((fast[a] - tab[a]).abs());
            }
        }
        eprintln!("fast vs naive analytic: {err:.2e}; vs tabulated (32 cells): {terr:.2e}; max |u| {vmax:.2}");
        assert!(vmax > 1.0);
        assert!(err < 1e-12 * vmax.max(1.0), "{err:e}");
        assert!(terr < 5e-6 * vmax, "{terr:e}");
        // Outside the domain and non-finite points give zero.
        assert_eq!(m.velocity(&c, V3::new(-0.5, 0.2, 0.2)), V3::ZERO);
        assert_eq!(m.velocity(&c, V3::new(Real::NAN, 0.2, 0.2)), V3::ZERO);
    }

    #[test]
    fn smoke3_velocity_is_divergence_free() {
        let m = fixture();
        let c = coeffs(m.len());
        let h = 1e-5;
        let (mut div, mut scale) = (0.0f64, 0.0f64);
        for p in 0..300 {
            let f = |a: Real| 0.05 + 1.4 * (p as Real * a).sin().abs();
            let x = [f(0.618), f(0.377), f(0.913)];
            let mut d = 0.0;
            for a in 0..3 {
                let (mut xp, mut xm) = (x, x);
                xp[a] += h;
                xm[a] -= h;
                let g = (m.velocity(&c, V3(xp)).0[a] - m.velocity(&c, V3(xm)).0[a]) / (2.0 * h);
                scale = scale.max(g.abs());
                d += g;
            }
            div = div.max(d.abs());
        }
        eprintln!("central-difference max |div u| {div:.2e} vs max |∂u_a/∂x_a| {scale:.2e}");
        assert!(scale > 10.0);
        assert!(div < 1e-6 * scale, "{div:e}");
    }

    #[test]
    fn smoke3_gram_unit_diagonal_symmetric_and_matches_brute_quadrature() {
        let m = fixture();
        let lat = m.lattice();
        for d in &m.stencils().diag {
            for v in d {
                assert!((v - 1.0).abs() < 1e-12, "diag {v}");
            }
        }
        // Symmetry over every overlapping pair of a handful of rows (both layers).
        let mut worst = 0.0f64;
        let mut count = 0;
        for i in [0usize, 40, 80, 81, 700, 1616] {
            let (li, idx, ai) = lat.locate(i);
            m.stencils().gram_row(lat, li, idx, ai, 0..2, |j, g| {
                worst = worst.max((g - m.gram(j, i)).abs());
                count += 1;
            });
        }
        eprintln!("Gram symmetry over {count} entries: max |G_ij − G_ji| {worst:.2e}");
        assert!(worst < 1e-13);
        // Independent brute quadrature of the analytic bases: same layer, same and cross
        // alignment, and coarse–fine.
        let l1 = &lat.layers()[1];
        let f = |idx: [i64; 3], a: usize| l1.node_flat(idx).unwrap() + a;
        let i = f([4, 4, 4], 2);
        let coarse = lat.layers()[0].node_flat([2, 2, 2]).unwrap() + 2;
        for (a, b) in [
            (i, i),
            (i, f([5, 4, 4], 2)),
            (i, f([5, 5, 5], 0)),
            (i, f([4, 5, 6], 1)),
            (coarse, i),
            (coarse + 1, f([5, 3, 4], 0)),
        ] {
            let (s, q) = (m.gram(a, b), brute_gram(m, a, b));
            eprintln!("G({a},{b}) stencil {s:+.12} brute {q:+.12}");
            assert!((s - q).abs() < 1e-9, "{s} vs {q}");
        }
    }

    #[test]
    fn smoke3_colour_groups_are_exactly_orthogonal_and_necessary() {
        let m = fixture();
        let lat = m.lattice();
        let ex = lat.expansion();
        let phi = 0.25;
        // Every same-colour same-layer offset within reach, all alignments.
        let mut worst = 0.0f64;
        let mut n = 0;
        for a in 0..3 {
            for dz in -3..=3i64 {
                for dy in -3..=3i64 {
                    for dx in -3..=3i64 {
                        let d = [dx, dy, dz];
                        if same_colour(Tiling::Quarter, a, d) {
                            let v = pair_values(ex, 1.0, 1.0, d.map(|v| v as Real * phi));
                            worst = worst.max(v.gram[a][a].abs());
                            n += 1;
                        }
                    }
                }
            }
        }
        eprintln!("{n} same-colour offsets: max |G| {worst:.2e}");
        assert!(n > 0 && worst < 1e-9);
        // Within the fixture: every pair inside one colour group, by the stencils and (for
        // a few) by brute quadrature of the analytic bases.
        let l1 = &lat.layers()[1];
        let mut checked = 0;
        for g in m
            .groups()
            .iter()
            .filter(|g| lat.layer_of(g[0]) == 1)
            .take(6)
        {
            for (p, &i) in g.iter().enumerate().take(12) {
                for &j in &g[p + 1..] {
                    assert_eq!(m.gram(i, j), 0.0);
                    let (ci, cj) = (lat.centre(i), lat.centre(j));
                    let close = (0..3).all(|a| (ci[a] - cj[a]).abs() < 2.0 * l1.half);
                    if close && checked < 4 {
                        let q = brute_gram(m, i, j);
                        eprintln!("same colour ({i},{j}) brute {q:.2e}");
                        assert!(q.abs() < 1e-9);
                        checked += 1;
                    }
                }
            }
        }
        assert!(checked > 0);
        // Fewer colours would not do: the 16 same-alignment offsets of one colour block are
        // pairwise non-orthogonal (in-plane parity × axial offset 0..3)...
        let mut smallest = Real::INFINITY;
        for d in [
            [1, 0, 0],
            [0, 1, 0],
            [1, 1, 0],
            [0, 0, 1],
            [0, 0, 2],
            [0, 0, 3],
            [1, 0, 2],
            [1, 1, 3],
        ] {
            let v = pair_values(ex, 1.0, 1.0, d.map(|v: i64| v as Real * phi)).gram[2][2];
            smallest = smallest.min(v.abs());
        }
        eprintln!("smallest |G| between z-aligned bases of different colours: {smallest:.2e}");
        assert!(smallest > 1e-4);
        // ... and other alignments are not orthogonal in general, though they are when they
        // share the coordinate of either of their axes (symmetry of the templates).
        let g = pair_values(ex, 1.0, 1.0, [0.25, 0.25, 0.25]).gram;
        let z = pair_values(ex, 1.0, 1.0, [0.0, 0.25, 0.5]).gram;
        eprintln!(
            "z–x Gram at (1,1,1)φ: {:.3e}; at (0,1,2)φ: {:.1e}",
            g[2][0], z[2][0]
        );
        assert!(g[2][0].abs() > 1e-4 && z[2][0].abs() < 1e-14);
    }

    #[test]
    fn smoke3_table_3_2_rescaling() {
        // Layers k = 2, 4 (m = 2 for both the same-layer and the cross-layer pairs).
        let m = Model3::new(
            Lattice3Spec {
                hi: [1.0; 3],
                coarsest: 1,
                ..Lattice3Spec::default()
            },
            CascadeParams::default(),
        )
        .unwrap();
        let lat = m.lattice();
        let ex = lat.expansion();
        let (l0, l1) = (&lat.layers()[0], &lat.layers()[1]);
        let i = l0.node_flat([3, 3, 3]).unwrap() + 2;
        let pairs = [
            (i, l0.node_flat([4, 3, 2]).unwrap()),
            (i, l0.node_flat([3, 4, 3]).unwrap() + 2),
            (i, l1.node_flat([6, 7, 5]).unwrap() + 1),
            (l1.node_flat([6, 7, 5]).unwrap() + 1, i),
        ];
        for (i, j) in pairs {
            let (ki, kj) = (
                lat.layers()[lat.layer_of(i)].k as Real,
                lat.layers()[lat.layer_of(j)].k as Real,
            );
            let (ci, cj) = (lat.centre(i), lat.centre(j));
            let delta = [0, 1, 2].map(|a| cj[a] - ci[a]);
            let (ai, aj) = (lat.locate(i).2, lat.locate(j).2);
            // Computed directly at the pair's own scale ...
            let direct = pair_values(ex, ki, kj, delta);
            // ... equals the normalised value × m^α (Table 3.2, 3D).
            let mm = ki.min(kj);
            let norm = pair_values(ex, ki / mm, kj / mm, delta.map(|v| v * mm));
            let (g, (t, r)) = (m.gram(i, j), m.t_r(i, j));
            eprintln!(
                "k {ki}/{kj}: G {:+.3e} t {:.4?} r {:.4?}",
                direct.gram[ai][aj], direct.t[aj], direct.r[aj]
            );
            let close = |a: Real, b: Real| (a - b).abs() <= 1e-11 * (1.0 + a.abs().max(b.abs()));
            assert!(close(direct.gram[ai][aj], g) && close(norm.gram[ai][aj], g));
            for c in 0..3 {
                assert!(
                    close(direct.t[aj][c], t[c]) && close(norm.t[aj][c] * mm.powf(ALPHA_T), t[c])
                );
                assert!(
                    close(direct.r[aj][c], r[c]) && close(norm.r[aj][c] * mm.powf(ALPHA_R), r[c])
                );
            }
            assert!(t.iter().chain(&r).any(|v| v.abs() > 1e-6));
        }
        // t against brute quadrature of the analytic basis: ∫_{S_i} b_j / |S_i|.
        let (i, j) = pairs[2];
        let (ci, h) = (lat.centre(i), l0.half);
        let t = m.t_r(i, j).0;
        for (c, tc) in t.iter().enumerate() {
            let q = brute(ci.map(|v| v - h), ci.map(|v| v + h), 8, |x| {
                lat.basis_velocity(j, x)[c]
            }) / (2.0 * h).powi(3);
            assert!((q - tc).abs() < 1e-8 * (1.0 + tc.abs()), "{q} vs {tc}");
        }
    }

    #[test]
    fn smoke3_gauss_seidel_recovers_combination_and_is_deterministic() {
        let m = fixture();
        let want = coeffs(m.len());
        let rhs = m.gram_apply(&want);
        let params = GsParams {
            solver: crate::smoke::model::projection::Solver::GaussSeidel,
            blocks: crate::smoke::model::projection::Blocks::Point,
            assemble_mb: 4096,
            max_sweeps: 400,
            tol: 1e-12,
            parallel: true,
            residual_every: 1,
            relaxation: 1.0,
        };
        let mut c_par = vec![0.0; m.len()];
        let rep = m.project(&rhs, &mut c_par, params);
        let mut c_seq = vec![0.0; m.len()];
        let rep_seq = m.project(
            &rhs,
            &mut c_seq,
            GsParams {
                parallel: false,
                residual_every: 1,
                ..params
            },
        );
        let err = want
            .iter()
            .zip(&c_par)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, Real::max);
        eprintln!(
            "GS: residuals {:?} … {:.2e} after {} sweeps ({:?}); max coeff error {err:.2e}",
            rep.residuals[..11]
                .iter()
                .map(|v| format!("{v:.2e}"))
                .collect::<Vec<_>>(),
            rep.residuals.last().unwrap(),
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
        // At φ = 1/4 the 3D lattice is nearly dependent even within one layer: the four
        // quarter-shifted cos² profiles of an axial stack span only {1, cos 2πz, sin 2πz},
        // so the alternating stack Σ (−1)^j b_z,j vanishes wherever four windows overlap
        // (checked below) and only the domain ends pin it down. Plain Gauss–Seidel is
        // therefore slow there; at φ = 1/2 (no such dependence) it converges to round-off.
        assert!(rep.residuals[10] < 0.05);
        {
            let lat = m.lattice();
            let l1 = &lat.layers()[1];
            let mut alt = vec![0.0; m.len()];
            for iz in l1.lo[2]..l1.lo[2] + l1.n[2] as i64 {
                let f = l1.node_flat([5, 5, iz]).unwrap() + 2;
                alt[f] = if iz % 2 == 0 { 1.0 } else { -1.0 };
            }
            let c5 = l1.centre([5, 5, 5]);
            let inner = m
                .velocity(&alt, V3::new(c5[0] + 0.05, c5[1] - 0.03, 0.75))
                .0;
            let end = m.velocity(&alt, V3::new(c5[0] + 0.05, c5[1] - 0.03, 0.2)).0;
            eprintln!("alternating z-stack: |u| inside {inner:.1?}, near the end {end:.2?}");
            assert!(inner.iter().all(|v| v.abs() < 1e-12));
            assert!(end.iter().any(|v| v.abs() > 0.1));
        }
        let one = Model3::new(
            Lattice3Spec {
                hi: [1.5; 3],
                coarsest: 1,
                levels: 1,
                tiling: Tiling::Half,
                ..Lattice3Spec::default()
            },
            CascadeParams::default(),
        )
        .unwrap();
        let want1 = coeffs(one.len());
        let rhs1 = one.gram_apply(&want1);
        let mut c1 = vec![0.0; one.len()];
        let rep1 = one.project(&rhs1, &mut c1, params);
        let err1 = want1
            .iter()
            .zip(&c1)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, Real::max);
        eprintln!(
            "one layer φ = 1/2 ({} bases): residuals {:?}, {} sweeps ({:?}), max coeff error {err1:.2e}",
            one.len(),
            rep1.residuals.iter().take(8).map(|v| format!("{v:.2e}")).collect::<Vec<_>>(),
            rep1.sweeps,
            rep1.stop
        );
        assert!(rep1
            .residuals
            .windows(2)
            .all(|w| w[1] <= w[0] * (1.0 + 1e-9)));
        assert!(*rep1.residuals.last().unwrap() < 1e-8 && err1 < 1e-7);
        let run = |t: usize| {
            pool(t, || {
                let mut c = vec![0.0; m.len()];
                let r = m.project(&rhs, &mut c, GsParams::default());
                (c, r.residuals)
            })
        };
        assert!(run(1) == run(2));
        // Malformed input.
        let mut short = vec![0.0; 3];
        assert_eq!(m.project(&rhs, &mut short, params).stop, Stop::NotFinite);
        let mut z = vec![1.0; m.len()];
        assert_eq!(
            m.project(&vec![0.0; m.len()], &mut z, params).stop,
            Stop::ZeroRhs
        );
        assert!(z.iter().all(|v| *v == 0.0));
    }

    /// Line blocks (`gauss_seidel.blocks: "line"`): every active basis in exactly one line,
    /// lines of one group free of Gram entries between them, each line's factors solving
    /// the block of the stencils; the line sweep is the same in parallel, sequentially and
    /// on 1 or 2 threads, reaches the combination it was given, and gains on the point
    /// sweep where φ = 1/4 makes the point sweep crawl; the line preconditioners are
    /// symmetric, so CG stays CG.
    #[test]
    fn smoke3_line_blocks_partition_the_active_set_and_outrun_point_sweeps() {
        use crate::smoke::model::projection::{ActiveGram, Blocks, Solver};
        let mut m = fixture().clone();
        let n = m.len();
        // A partial active set: a ball, so that lines have ends and gaps inside the box.
        let active: Vec<bool> = (0..n)
            .map(|i| {
                let c = m.lattice().centre(i);
                let r2: Real = c.iter().map(|v| (v - 0.75) * (v - 0.75)).sum();
                r2 < 0.45 * 0.45 || (i % 7 == 0 && r2 < 0.6 * 0.6)
            })
            .collect();
        m.set_active(active.clone()).unwrap();
        let lines = m.lines().unwrap();
        let mut seen = vec![0usize; n];
        for g in &lines.groups {
            for (k, a) in g.iter().enumerate() {
                for &i in a.bases() {
                    seen[i] += 1;
                }
                for b in &g[k + 1..] {
                    for &i in a.bases() {
                        for &j in b.bases() {
                            assert_eq!(m.gram(i, j), 0.0, "lines of one group overlap: {i}, {j}");
                        }
                    }
                }
            }
        }
        assert!((0..n).all(|i| seen[i] == active[i] as usize));
        let longest = lines
            .groups
            .iter()
            .flatten()
            .max_by_key(|l| l.bases().len())
            .unwrap();
        assert!(longest.bases().len() >= 4);
        let b = longest.bases();
        let want: Vec<Real> = (0..b.len()).map(|s| (s as Real).cos()).collect();
        let mut r: Vec<Real> = (0..b.len())
            .map(|s| (0..b.len()).map(|t| m.gram(b[s], b[t]) * want[t]).sum())
            .collect();
        longest.solve(&mut r);
        assert!(r.iter().zip(&want).all(|(x, y)| (x - y).abs() < 1e-10));

        let mut want = coeffs(n);
        for (w, &a) in want.iter_mut().zip(&active) {
            if !a {
                *w = 0.0;
            }
        }
        let rhs = m.gram_apply(&want);
        let gs = |blocks, sweeps, parallel| {
            let mut c = vec![0.0; n];
            let p = GsParams {
                solver: Solver::GaussSeidel,
                blocks,
                assemble_mb: 4096,
                max_sweeps: sweeps,
                tol: 0.0,
                parallel,
                residual_every: 1,
                relaxation: 1.0,
            };
            let rep = m.project(&rhs, &mut c, p);
            (c, rep.residuals)
        };
        let (line, line_res) = gs(Blocks::Line, 10, true);
        assert!(gs(Blocks::Line, 10, false) == (line.clone(), line_res.clone()));
        assert!(pool(1, || gs(Blocks::Line, 10, true)) == pool(2, || gs(Blocks::Line, 10, true)));
        let (point, point_res) = gs(Blocks::Point, 10, true);
        let energy = |c: &[Real]| {
            let e: Vec<Real> = c.iter().zip(&want).map(|(a, b)| a - b).collect();
            let ae = m.gram_apply(&e);
            e.iter().zip(&ae).map(|(a, b)| a * b).sum::<Real>().sqrt()
        };
        eprintln!(
            "10 sweeps: residual point {:.2e} line {:.2e}; velocity error point {:.3e} line {:.3e}",
            point_res[10],
            line_res[10],
            energy(&point),
            energy(&line)
        );
        assert!(line_res[10] < 0.5 * point_res[10]);
        assert!(energy(&line) < 0.5 * energy(&point));
        // Where the point sweep stalls, the line sweep goes on to the combination.
        let (far, far_res) = gs(Blocks::Line, 300, true);
        let (_, point_far) = gs(Blocks::Point, 300, true);
        let err = (far.iter().zip(&want))
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, Real::max);
        eprintln!(
            "300 sweeps: residual point {:.2e}, line {:.2e} (max coefficient error {err:.2e})",
            point_far[300], far_res[300]
        );
        assert!(far_res[300] < 1e-8 && err < 1e-6);
        assert!(point_far[300] > 100.0 * far_res[300]);

        // Symmetric preconditioners, and CG with them converges in fewer iterations.
        let u: Vec<Real> = (0..n)
            .map(|i| {
                if active[i] {
                    ((i * 37 % 11) as Real - 5.0) / 5.0
                } else {
                    0.0
                }
            })
            .collect();
        let v: Vec<Real> = (0..n)
            .map(|i| {
                if active[i] {
                    ((i * 53 % 13) as Real - 6.0) / 6.0
                } else {
                    0.0
                }
            })
            .collect();
        let dot = |a: &[Real], b: &[Real]| a.iter().zip(b).map(|(x, y)| x * y).sum::<Real>();
        let cg = |solver, blocks| {
            let mut c = vec![0.0; n];
            let p = GsParams {
                solver,
                blocks,
                assemble_mb: 4096,
                max_sweeps: 500,
                tol: 1e-8,
                parallel: true,
                residual_every: 1,
                relaxation: 1.0,
            };
            m.project(&rhs, &mut c, p).sweeps
        };
        for solver in [Solver::Cg, Solver::CgJacobi] {
            let p = GsParams {
                solver,
                blocks: Blocks::Line,
                assemble_mb: 4096,
                ..GsParams::default()
            };
            let (mu, mv) = (
                crate::smoke::model::projection::precondition_for_test(&m, p, &u),
                crate::smoke::model::projection::precondition_for_test(&m, p, &v),
            );
            let (x, y) = (dot(&mu, &v), dot(&u, &mv));
            assert!(
                (x - y).abs() <= 1e-10 * x.abs().max(1.0),
                "{solver:?}: {x} vs {y}"
            );
            assert!(dot(&mu, &u) > 0.0);
            let (pt, ln) = (cg(solver, Blocks::Point), cg(solver, Blocks::Line));
            eprintln!("{solver:?} to 1e-8: {pt} iterations with points, {ln} with lines");
            assert!(ln < pt);
        }
    }

    /// Assembled rows (`gauss_seidel.assemble_mb`) hold exactly the active entries of the
    /// stencils and give the solves of the stencils bit for bit, for Gauss–Seidel and
    /// `cg-jacobi` and both block kinds (`cg` reads split rows); a budget too small for
    /// them falls back to the stencils.
    #[test]
    fn smoke3_assembled_rows_give_the_stencils_bits() {
        use crate::smoke::model::projection::{ActiveGram, Assembled, Blocks, Solver};
        let mut m = fixture().clone();
        let n = m.len();
        let active: Vec<bool> = (0..n).map(|i| i % 5 != 1 && i % 11 != 3).collect();
        m.set_active(active.clone()).unwrap();
        let rows = Assembled::build(&m, usize::MAX).unwrap();
        let mut stored = 0;
        for i in (0..n).filter(|&i| active[i]) {
            m.row_entries(i, |j, _| stored += active[j] as usize);
        }
        assert_eq!(rows.entries(), stored);
        assert!(Assembled::build(&m, stored - 1).is_none());
        // A refill that does not fit empties the rows: no stale row is read afterwards.
        let mut refused = rows.clone();
        assert!(!refused.fill(&m, None, stored - 1));
        assert_eq!(refused.entries(), 0);
        let first = (0..n).find(|&i| active[i]).unwrap();
        assert_eq!(refused.row_dot(first, &vec![1.0; n]), 0.0);
        // Stored in sweep order: colour group by colour group, or line by line.
        let groups: Vec<usize> = m.groups().iter().flatten().copied().collect();
        assert_eq!(rows.stored_order(), groups);
        // Values are kept once per distinct row of a chunk of CHUNK stored rows (the
        // fixture's rows are all distinct: the fill gives up looking, and keeps them all).
        let distinct_values = |m: &Model3, order: &[usize]| -> usize {
            let chunk = crate::smoke::model::projection::CHUNK;
            (order.chunks(chunk))
                .map(|ch| {
                    let mut seen = std::collections::HashSet::new();
                    for &i in ch {
                        let mut bits = Vec::new();
                        m.row_entries(i, |j, g| {
                            if m.is_active(j) {
                                bits.push(g.to_bits())
                            }
                        });
                        seen.insert(bits);
                    }
                    seen.iter().map(Vec::len).sum::<usize>()
                })
                .sum()
        };
        assert_eq!(rows.values(), distinct_values(&m, &groups));
        // A box with whole neighbourhoods inside (the fixture's rows are all cut by its
        // walls, so none repeats).
        let whole = &Model3::new(
            Lattice3Spec {
                hi: [3.0; 3],
                ..Lattice3Spec::default()
            },
            CascadeParams::default(),
        )
        .unwrap();
        assert!(whole.active().iter().all(|&a| a));
        let every: Vec<usize> = whole.groups().iter().flatten().copied().collect();
        let full = Assembled::build(whole, usize::MAX).unwrap();
        // Past a run of distinct rows the fill stops looking: at least the distinct values
        // are kept, and most rows still share theirs.
        let shared = distinct_values(whole, &every);
        assert!(full.values() >= shared);
        assert!(
            2 * full.values() < full.entries(),
            "{} of {}",
            full.values(),
            full.entries()
        );
        let mut by_line = Assembled::default();
        assert!(by_line.fill(&m, m.lines(), usize::MAX));
        let lines = m.lines().unwrap().groups.iter().flatten();
        let line_order: Vec<usize> = lines.flat_map(|l| l.bases().to_vec()).collect();
        assert_eq!(by_line.stored_order(), line_order);
        assert_ne!(line_order, groups);
        let c = coeffs(n);
        let masked: Vec<Real> = (0..n).map(|i| if active[i] { c[i] } else { 0.0 }).collect();
        let (mut q, mut q_line, mut q_model) = (vec![1.0; n], vec![1.0; n], vec![1.0; n]);
        rows.apply(&masked, &mut q);
        by_line.apply(&masked, &mut q_line);
        m.apply_rows(&masked, &mut q_model);
        for i in 0..n {
            assert_eq!((q[i], q_line[i]), (q_model[i], q_model[i]));
            let model = if active[i] {
                m.row_dot(i, &masked)
            } else {
                0.0
            };
            assert_eq!(rows.row_dot(i, &masked), model);
            assert_eq!(by_line.row_dot(i, &masked), model);
        }
        let rhs: Vec<Real> = m.gram_apply(&masked).iter().map(|v| v + 0.01).collect();
        for solver in [Solver::GaussSeidel, Solver::Cg, Solver::CgJacobi] {
            for blocks in [Blocks::Point, Blocks::Line] {
                let solve = |assemble_mb| {
                    let mut c = vec![0.0; n];
                    let p = GsParams {
                        solver,
                        blocks,
                        assemble_mb,
                        max_sweeps: 12,
                        tol: 0.0,
                        parallel: true,
                        residual_every: 1,
                        relaxation: 1.0,
                    };
                    let rep = m.project(&rhs, &mut c, p);
                    (c, rep.residuals)
                };
                let stencils = solve(0);
                assert_eq!(
                    m.rows.0.lock().unwrap().entries(),
                    0,
                    "0: no rows assembled"
                );
                let assembled = solve(64);
                let kept = m.rows.0.lock().unwrap();
                if solver == Solver::Cg {
                    // `cg` reads its split rows instead (same iterates up to rounding:
                    // `smoke3_split_cg_…`); zeros between bases of one group are dropped.
                    assert_eq!(kept.entries(), kept.split_entries());
                    assert!(kept.split_entries() > stored / 2 && kept.split_entries() <= stored);
                } else {
                    // The 64 MiB solve did read assembled rows (the model keeps them).
                    assert_eq!((kept.entries(), kept.split_entries()), (stored, 0));
                    assert!(stencils == assembled, "{solver:?} {blocks:?}");
                }
            }
        }
    }

    /// `cg` on split rows (Eisenstat's form, one product per iteration) follows the
    /// explicit symmetric-sweep CG of the stencil rows iterate by iterate, with point and
    /// line blocks, cold and warm; it reports the true residual, gives the same bits on 1
    /// and 2 threads, converges, and refuses a budget too small for its rows.
    #[test]
    fn smoke3_split_cg_is_the_symmetric_sweep_cg() {
        use crate::smoke::model::projection::{Blocks, Solver};
        let mut m = fixture().clone();
        let n = m.len();
        let active: Vec<bool> = (0..n)
            .map(|i| {
                let c = m.lattice().centre(i);
                let r2: Real = c.iter().map(|v| (v - 0.75) * (v - 0.75)).sum();
                r2 < 0.5 * 0.5 || i % 9 == 0
            })
            .collect();
        m.set_active(active.clone()).unwrap();
        let on = |v: Vec<Real>| -> Vec<Real> {
            v.iter()
                .zip(&active)
                .map(|(x, &a)| if a { *x } else { 0.0 })
                .collect()
        };
        let want = on(coeffs(n));
        let rhs = on(m.gram_apply(&want));
        let warm = on((0..n)
            .map(|i| want[i] * 0.8 + ((i % 5) as Real - 2.0) * 0.05)
            .collect());
        let energy = |c: &[Real], d: &[Real]| {
            let e: Vec<Real> = c.iter().zip(d).map(|(a, b)| a - b).collect();
            let ae = m.gram_apply(&e);
            e.iter().zip(&ae).map(|(a, b)| a * b).sum::<Real>().sqrt()
        };
        let run_w = |blocks, start: &[Real], its, assemble_mb, tol, omega| {
            let mut c = start.to_vec();
            let p = GsParams {
                solver: Solver::Cg,
                blocks,
                assemble_mb,
                max_sweeps: its,
                tol,
                parallel: true,
                residual_every: 1,
                relaxation: omega,
            };
            let rep = m.project(&rhs, &mut c, p);
            (c, rep)
        };
        let run = |blocks, start: &[Real], its, assemble_mb, tol| {
            run_w(blocks, start, its, assemble_mb, tol, 1.0)
        };
        let norm = rhs.iter().map(|v| v * v).sum::<Real>().sqrt();
        // ω = 1: symmetric Gauss–Seidel; 0.7 (under-relaxed, the line blocks' better
        // preconditioner) and 1.4: SSOR(ω), explicit as two SOR passes.
        let cases = [
            (Blocks::Point, 1.0),
            (Blocks::Line, 1.0),
            (Blocks::Line, 0.7),
            (Blocks::Point, 1.4),
        ];
        for (blocks, omega) in cases {
            for start in [vec![0.0; n], warm.clone()] {
                for its in [1, 4, 15] {
                    let (explicit, er) = run_w(blocks, &start, its, 0, 0.0, omega);
                    let (split, sr) = run_w(blocks, &start, its, 64, 0.0, omega);
                    assert!(m.rows.0.lock().unwrap().split_entries() > 0);
                    assert_eq!((er.sweeps, sr.sweeps), (its, its));
                    // The same iterate: the difference is rounding, far below the error.
                    let diff = energy(&split, &explicit);
                    let err = energy(&explicit, &want);
                    assert!(
                        diff <= 1e-9 * err,
                        "{blocks:?} ω {omega} {its}: {diff:e} vs {err:e}"
                    );
                    for (a, b) in er.residuals.iter().zip(&sr.residuals) {
                        assert!((a - b).abs() <= 1e-7 * a, "{blocks:?} {its}: {a} vs {b}");
                    }
                    // The reported residual is the true one.
                    let ac = m.gram_apply(&split);
                    let res = (0..n)
                        .filter(|&i| active[i])
                        .map(|i| (rhs[i] - ac[i]).powi(2))
                        .sum::<Real>()
                        .sqrt()
                        / norm;
                    let last = *sr.residuals.last().unwrap();
                    assert!((res - last).abs() <= 1e-8 * res, "{res} vs {last}");
                }
            }
            let one = pool(1, || run_w(blocks, &warm, 15, 64, 0.0, omega));
            let two = pool(2, || run_w(blocks, &warm, 15, 64, 0.0, omega));
            assert!(
                one == two,
                "{blocks:?} ω {omega}: thread count changed the bits"
            );
            let (c, rep) = run_w(blocks, &warm, 400, 64, 1e-9, omega);
            assert_eq!(rep.stop, crate::smoke::model::projection::Stop::Converged);
            assert!(energy(&c, &want) < 1e-6 * energy(&vec![0.0; n], &want));
        }
        // Too small a budget: the explicit form on the stencils, no split rows kept.
        let (tight, _) = run(Blocks::Point, &warm, 4, 1, 0.0);
        let (explicit, _) = run(Blocks::Point, &warm, 4, 0, 0.0);
        assert_eq!(m.rows.0.lock().unwrap().split_entries(), 0);
        assert!(tight == explicit);
    }

    /// Rows copied for one active set are used again while it is unchanged (same bits as
    /// copying them afresh, for the split rows of `cg` and the model-order rows of
    /// Gauss–Seidel), and copied again after a change of the active set, so a solve never
    /// reads the rows of another active set.
    #[test]
    fn smoke3_kept_rows_follow_the_active_set() {
        use crate::smoke::model::projection::{Blocks, Solver};
        let mut m = fixture().clone();
        let n = m.len();
        let a1: Vec<bool> = (0..n).map(|i| i % 3 != 0).collect();
        let a2: Vec<bool> = (0..n).map(|i| i % 3 != 0 && i % 7 != 2).collect();
        let rhs: Vec<Real> = coeffs(n).iter().map(|v| v + 0.2).collect();
        let solve = |m: &Model3, solver| {
            let mut c = vec![0.0; n];
            let p = GsParams {
                solver,
                blocks: Blocks::Line,
                max_sweeps: 6,
                tol: 0.0,
                ..GsParams::default()
            };
            let rep = m.project(&rhs, &mut c, p);
            (c, rep)
        };
        for solver in [Solver::Cg, Solver::GaussSeidel] {
            m.set_active(a1.clone()).unwrap();
            let first = solve(&m, solver);
            let generation = m.generation;
            m.set_active(a1.clone()).unwrap();
            assert_eq!(m.generation, generation, "an unchanged set is no change");
            let kept = || m.rows.0.lock().unwrap().kept_generation();
            assert_eq!(
                kept(),
                Some(generation),
                "{solver:?}: rows kept for the set"
            );
            assert!(solve(&m, solver) == first, "{solver:?}: kept rows");
            m.forget_rows();
            assert_eq!(kept(), None);
            assert!(solve(&m, solver) == first, "{solver:?}: rows copied again");
            m.set_active(a2.clone()).unwrap();
            assert_eq!(m.generation, generation + 1);
            let second = solve(&m, solver);
            assert_eq!(
                m.rows.0.lock().unwrap().kept_generation(),
                Some(generation + 1)
            );
            let mut fresh = fixture().clone();
            fresh.set_active(a2.clone()).unwrap();
            assert!(
                second == solve(&fresh, solver),
                "{solver:?}: stale rows after a change"
            );
            assert!((0..n).filter(|&i| !a2[i]).all(|i| second.0[i] == 0.0));
        }
    }

    #[test]
    fn smoke3_transport_round_trip_restores_coefficient() {
        let m = fixture();
        let lat = m.lattice();
        let n = m.len();
        let l1 = &lat.layers()[1];
        for (node, d) in [
            ([5i64, 5, 5], [0.3, -0.45, 0.7]),
            // Next to the wall: some corners do not exist.
            ([2, 5, 9], [0.4, 0.2, 0.6]),
        ] {
            let i = l1.node_flat(node).unwrap() + 1;
            let mut c = vec![0.0; n];
            c[i] = 1.3;
            let mut disp = vec![[0.0; 3]; n];
            disp[i] = d.map(|v| v * l1.spacing);
            let rot = vec![[0.0; 3]; n];
            let (out, rep) = m.redistribute(&c, &disp, &rot).unwrap();
            let corners: Vec<usize> = (0..n).filter(|&j| out[j] != 0.0).collect();
            let total: Real = out.iter().sum();
            eprintln!("moved to {} corners, Σ = {total}", corners.len());
            assert!(corners.len() <= 8 && corners.len() >= 2);
            assert!(corners
                .iter()
                .all(|&j| lat.locate(j).2 == 1 && out[j] > 0.0));
            assert!((total - 1.3).abs() < 1e-15);
            assert_eq!(rep.moved.moved, 1);
            // Every corner back to the start restores the coefficient exactly.
            let ci = lat.centre(i);
            let mut back = vec![[0.0; 3]; n];
            for &j in &corners {
                let cj = lat.centre(j);
                back[j] = [0, 1, 2].map(|a| ci[a] - cj[a]);
            }
            let (ret, _) = m.redistribute(&out, &back, &rot).unwrap();
            assert!((ret[i] - 1.3).abs() < 1e-15, "{}", ret[i]);
            assert!(ret.iter().enumerate().all(|(j, v)| j == i || *v == 0.0));
        }
    }

    #[test]
    fn smoke3_rotation_identity_l1_and_sign() {
        let m = fixture();
        let lat = m.lattice();
        let n = m.len();
        for a in 0..3 {
            let mut e = [0.0; 3];
            e[a] = 1.0;
            assert_eq!(rotate_axis(a, [0.0; 3]), e);
        }
        // dt = 0 is the identity, bit for bit.
        let c = coeffs(n);
        let (same, rep) = m.transport(&c, 0.0).unwrap();
        assert!(same == c && rep.rotated == 0.0 && rep.moved.moved == 0);
        // Pure rotation of a lone basis: L¹ conserved, only its collocated triplet receives.
        let l1 = &lat.layers()[1];
        let i = l1.node_flat([4, 4, 4]).unwrap() + 2;
        let mut c1 = vec![0.0; n];
        c1[i] = -0.7;
        let mut rot = vec![[0.0; 3]; n];
        rot[i] = [0.2, -0.1, 0.3];
        let (out, rep) = m.redistribute(&c1, &vec![[0.0; 3]; n], &rot).unwrap();
        let l1sum: Real = out.iter().map(|v| v.abs()).sum();
        assert!((l1sum - 0.7).abs() < 1e-15);
        assert!(out
            .iter()
            .enumerate()
            .all(|(j, v)| *v == 0.0 || (i - 2..=i).contains(&j)));
        assert!(rep.rotated > 0.0 && rep.rotated < 0.7);
        // A rigid rotation about +y, projected onto the basis: the z-aligned basis at the
        // centre feels ω ∥ +y (Eq. 3.24 gives ≈ 2/3 of the rigid rate) and gives coefficient
        // to its x-aligned sibling with the same sign (ω × e_z = ω_y e_x).
        let x0 = [0.75; 3];
        let w0 = [0.0, 1.0, 0.0];
        let mut samples = Vec::new();
        let s = 48;
        let h = 1.5 / s as Real;
        for iz in 0..s {
            for iy in 0..s {
                for ix in 0..s {
                    let x = [ix, iy, iz].map(|v| (v as Real + 0.5) * h);
                    let d = [0, 1, 2].map(|a| x[a] - x0[a]);
                    let f = [
                        w0[1] * d[2] - w0[2] * d[1],
                        w0[2] * d[0] - w0[0] * d[2],
                        w0[0] * d[1] - w0[1] * d[0],
                    ];
                    samples.push(ForceSample {
                        x: V3(x),
                        f: V3(f),
                        w: h * h * h,
                    });
                }
            }
        }
        let rhs = m.rhs(&samples);
        let mut cr = vec![0.0; n];
        m.project(
            &rhs,
            &mut cr,
            GsParams {
                max_sweeps: 40,
                ..GsParams::default()
            },
        );
        let uc = m.velocity(&cr, V3::new(0.75, 0.75, 0.9)).0;
        eprintln!("projected rigid rotation at (0.75, 0.75, 0.9): {uc:.3?} (exact [0.15, 0, 0])");
        let iz = lat.layers()[0].node_flat([3, 3, 3]).unwrap() + 2;
        assert_eq!(lat.centre(iz), x0);
        let (_, w) = m.motion(iz, &cr, 1.0);
        eprintln!("ω at the centre z-aligned basis: {w:.4?}");
        assert!(w[1] > 0.3 && w[1] > 10.0 * w[0].abs() && w[1] > 10.0 * w[2].abs());
        let (t, _, _) = m.targets(iz, [0.0; 3], w.map(|v| v * 0.1));
        eprintln!("targets {t:?}");
        let to_x = t.iter().find(|(j, _)| *j == iz - 2).map(|p| p.1).unwrap();
        let to_z = t.iter().find(|(j, _)| *j == iz).map(|p| p.1).unwrap();
        eprintln!("rotation weights: x {to_x:+.4}, z {to_z:+.4}");
        assert!(to_x > 0.0 && to_z > to_x);
    }

    #[test]
    fn smoke3_cascade_steady_state_and_lambda_rate() {
        let m1 = fixture();
        let p1 = CascadeParams::default();
        let m2 = m1
            .with_cascade(CascadeParams {
                lambda: 2.0 * p1.lambda,
                ..p1
            })
            .unwrap();
        let norm = |z: &[Real]| z.iter().map(|v| v / z[0]).collect::<Vec<_>>();
        // Design ‖k‖^−ε relative to the coarsest layer.
        let design: Vec<Real> = (0..2)
            .map(|l| (2.0 as Real).powi(l).powf(-p1.epsilon))
            .collect();
        // Layer totals (Eq. 3.25): steady state F/τ, ∝ ‖k‖^−ε, λ only sets the rate.
        let layer_run = |m: &Model3| {
            let mut z = vec![0.0; 2];
            let mut reached = 0;
            for s in 0..5000 {
                m.step_layers(&mut z, &[1.0, 0.0]);
                let ok = z
                    .iter()
                    .zip(m.tau())
                    .all(|(v, t)| (v - 1.0 / t).abs() <= 1e-6 / t);
                if ok && reached == 0 {
                    reached = s + 1;
                }
            }
            (z, reached)
        };
        let ((z1, n1), (z2, n2)) = (layer_run(m1), layer_run(&m2));
        eprintln!(
            "layer model: design {design:.6?}, λ {:.6?}, 2λ {:.6?}, steps {n1} vs {n2}",
            norm(&z1),
            norm(&z2)
        );
        for l in 0..2 {
            assert!(
                (norm(&z1)[l] - design[l]).abs() < 1e-9 && (norm(&z2)[l] - design[l]).abs() < 1e-9
            );
        }
        let ratio = n1 as Real / n2 as Real;
        assert!((1.7..2.3).contains(&ratio), "{ratio}");
        // Per-basis transfer (Eq. 3.27) with a constant force on the coarsest layer.
        let l0 = m1.lattice().layers()[0].clone();
        let basis_run = |m: &Model3, steps: usize| {
            let mut u = vec![0.0; m.len()];
            for _ in 0..steps {
                u = m.cascade(&u).unwrap();
                for v in &mut u[l0.first..l0.first + l0.len()] {
                    *v += 1.0;
                }
            }
            m.layer_totals(&u)
        };
        let (b1, b2) = (basis_run(m1, 1000), basis_run(&m2, 500));
        eprintln!(
            "basis level: totals/coarsest λ {:.6?}, 2λ {:.6?}, design {design:.6?}",
            norm(&b1),
            norm(&b2)
        );
        let (n1, n2) = (norm(&b1), norm(&b2));
        for l in 0..2 {
            assert!(
                (n1[l] - n2[l]).abs() < 1e-8,
                "λ must not change the steady state"
            );
        }
        // The fine layer's total is the design ratio times the transfer efficiency of the
        // signed weights, η = Σ_ij c_i v_ij / Σ_i c_i (< 1: Eq. 3.27 is signed).
        let u0 = {
            let mut u = vec![0.0; m1.len()];
            for v in &mut u[l0.first..l0.first + l0.len()] {
                *v = 1.0;
            }
            u
        };
        let moved = m1
            .with_cascade(CascadeParams { lambda: 1e-3, ..p1 })
            .unwrap()
            .cascade(&u0)
            .unwrap();
        let eta = m1.layer_totals(&moved)[1]
            / (1e-3 * (3.0 as Real).sqrt().powf(p1.epsilon) * l0.len() as Real);
        eprintln!(
            "transfer efficiency η = {eta:.6}; design × η = {:.6}",
            design[1] * eta
        );
        assert!((n1[1] - design[1] * eta).abs() < 1e-6);
        // The coarse layer's steady state is F/τ per basis exactly (no incoming transfer).
        assert!((b1[0] / l0.len() as Real - 1.0 / m1.tau()[0]).abs() < 1e-9);
        // Thread-count independence.
        let c = coeffs(m1.len());
        assert!(pool(1, || m1.cascade(&c).unwrap()) == pool(2, || m1.cascade(&c).unwrap()));
        // τ ≥ 1 is refused, naming the layer.
        let err = m1
            .with_cascade(CascadeParams {
                lambda: 0.4,
                epsilon: 5.0 / 6.0,
            })
            .unwrap_err();
        eprintln!("{err}");
        assert!(err.0.contains("[2, 2, 2]"));
        assert!(m1
            .with_cascade(CascadeParams {
                lambda: Real::NAN,
                epsilon: 1.0
            })
            .is_err());
        assert!(m1.cascade(&[1.0]).is_err());
    }

    #[test]
    fn smoke3_active_set_threads_and_errors() {
        let mut m = fixture().clone();
        let n = m.len();
        let active: Vec<bool> = (0..n).map(|i| i % 5 != 0).collect();
        m.set_active(active.clone()).unwrap();
        assert!(m.set_active(vec![true; 3]).is_err());
        let c: Vec<Real> = coeffs(n)
            .iter()
            .zip(&active)
            .map(|(v, &a)| if a { *v } else { 0.0 })
            .collect();
        let rhs = m.gram_apply(&c);
        let mut got = vec![1.0; n];
        m.project(&rhs, &mut got, GsParams::default());
        let (moved, _) = m.transport(&c, 0.05).unwrap();
        let cas = m.cascade(&c).unwrap();
        let samples = [ForceSample {
            x: V3::new(0.7, 0.8, 0.75),
            f: V3::new(0.0, 1.0, 0.0),
            w: 0.01,
        }];
        let r = m.rhs(&samples);
        for i in (0..n).filter(|&i| !active[i]) {
            assert_eq!((got[i], moved[i], cas[i], r[i]), (0.0, 0.0, 0.0, 0.0));
        }
        assert!(r.iter().any(|v| *v != 0.0));
        // Same bits on 1 and 2 threads.
        let t = |k: usize| pool(k, || m.transport(&c, 0.05).unwrap());
        assert!(t(1) == t(2));
        assert!(m.transport(&c[..3], 0.1).is_err());
        assert!(m.transport(&c, Real::NAN).is_err());
        let mut bad = c.clone();
        bad[7] = Real::INFINITY;
        assert!(m.transport(&bad, 0.1).is_err() && m.cascade(&bad).is_err());
    }

    #[derive(Debug)]
    struct Shift {
        s: [Real; 3],
        lo: [Real; 3],
        hi: [Real; 3],
    }
    impl Warp for Shift {
        fn bounds(&self) -> (V3, V3) {
            (V3(self.lo), V3(self.hi))
        }
        fn pull(&self, x: V3) -> Option<(V3, [[Real; 3]; 3])> {
            let inside = (0..3).all(|a| x.0[a] > self.lo[a] && x.0[a] < self.hi[a]);
            inside.then(|| {
                (
                    V3([0, 1, 2].map(|a| x.0[a] - self.s[a])),
                    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                )
            })
        }
    }

    #[test]
    fn smoke3_warped_bases_use_the_pull_back() {
        let mut m = fixture().clone();
        let lat = m.lattice().clone();
        let c = coeffs(m.len());
        let i = lat.layers()[1].node_flat([5, 5, 5]).unwrap() + 2;
        let ci = lat.centre(i);
        let h = lat.layers()[1].half;
        let s = [0.05, -0.02, 0.01];
        m.set_warp(
            i,
            Some(Arc::new(Shift {
                s,
                lo: [0, 1, 2].map(|a| ci[a] + s[a] - h),
                hi: [0, 1, 2].map(|a| ci[a] + s[a] + h),
            })),
        );
        let base = fixture();
        for p in 0..50 {
            let x = [0, 1, 2].map(|a| ci[a] + 0.9 * h * ((p * (a + 2)) as Real).sin());
            let (u, u0) = (m.velocity(&c, V3(x)).0, base.velocity(&c, V3(x)).0);
            let bi = lat.basis_velocity(i, x);
            let inside = (0..3).all(|a| (x[a] - ci[a] - s[a]).abs() < h);
            let bw = if inside {
                lat.basis_velocity(i, [0, 1, 2].map(|a| x[a] - s[a]))
            } else {
                [0.0; 3]
            };
            for a in 0..3 {
                let want = u0[a] - c[i] * bi[a] + c[i] * bw[a];
                assert!((u[a] - want).abs() < 1e-12, "{} vs {want}", u[a]);
            }
        }
        m.set_warp(i, None);
        let x = V3(ci);
        assert!((m.velocity(&c, x).0[0] - base.velocity(&c, x).0[0]).abs() < 1e-15);
    }
}
