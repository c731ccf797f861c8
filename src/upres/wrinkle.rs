//! Viscous wrinkles, thesis §2.C (Figure 2.14, Eqs. 2.27–2.28, footnote 1): a membrane on a
//! thick viscous layer over the (static, per frame) surface, displaced along the normals by
//! heights `h_i` and only advected with the surface (no wave propagation).
//!
//! One frame ([`step`]) iterates `h ← h + ω·(S(F(h)) − h)`, until the largest residual
//! `|S(F(h)) − h|` is below the tolerance or the iteration cap is reached, where `F` is:
//! 1. fit a plane `h ≈ p_i + ∇h_i·(x − x_i)` through the neighbours' heights (weighted least
//!    squares in the tangent plane, the `W^{2λf}` rows of [`super::kernel`]);
//! 2. the local stretching coefficient of Eq. 2.27, `A^{(t−1)} = (1 + c_i)·A^{(t)}`, with
//!    the membrane area of a neighbourhood = underlying area × `√(1 + |∇h_i|²)`:
//!    `1 + c_i = J_i·S_i^{(t−1)}/S_i`, `J_i` the area ratio previous/current of the surface
//!    itself between the two frames, `S = √(1 + |∇h|²)` now and at the end of the previous
//!    frame; then `c_i` is averaged over the neighbourhood (½ self + ½ `Σ_j W_ij c_j`);
//! 3. where the slope is zero (and `c̄_i ≠ 0`), `∇h_i` is a random unit direction
//!    (footnote 1) from `SplitMix64::keyed(seed ⊕ salt, serial_i)`, of length [`SEED_SLOPE`];
//! 4. the stretching step (Eq. 2.28): every point `j` moves to the average over its
//!    neighbours `i` of their stretched planes, `h_j ← Σ_i W_ji (p_i + ∇'h_i·(x_j − x_i))`;
//! 5. the elastic and bending forces: `h ← h − α_h·h + α_Δ·Δh` with the affine Laplacian of
//!    Eq. 2.15 ([`super::laplacian`]), one unit step per iteration;
//!
//! `S` saturates smoothly to `±max_height` ([`saturate`]) and ω ∈ (0, 1] under-relaxes.
//!
//! Convergence. On the viscous-pour demo the plain iteration (ω = 1, hard clamp,
//! a fresh random gradient every iteration) reached the tolerance on 3 of 16 frames with
//! the cap of 100. Three separate causes, each measured by switching it alone:
//! * the footnote-1 gradients were redrawn every iteration, so `F` was a random map with
//!   no fixed point (at ω = 0.7 and 3000 iterations 11 of 16 frames still stalled at
//!   4e-4…1e-2λf); they are now drawn
//!   once per point and frame;
//! * a few irregular points (few or lopsided neighbours) sit in a period-2 cycle: an
//!   eigenvalue of the linearised update below −1 (demo frame 7: one point swinging
//!   between +0.45λf and −0.63λf for 3000 iterations, 17–20 points flipping sign each
//!   iteration). Under-relaxation maps an eigenvalue λ to `1 + ω(λ − 1)`, so `λ = −1 − ε`
//!   becomes contractive for `ω < 2/(2 + ε)` (0.85 sufficed on the demo, 1 did not) while
//!   the growing (wrinkling) modes keep growing and the fixed points `S(F(h)) = h` are
//!   unchanged; it costs about `1/ω` times the iterations, since the slowest mode contracts
//!   like `1 − ω·α_h` per iteration;
//! * with a hard clamp at `±max_height` about 30 points of frame 12 wandered in a slow
//!   cycle of hundreds of iterations at large heights (not cured by any ω, nor by a C¹
//!   knee that is the identity below 0.5 or 0.7·max_height); `max_height·tanh(h/max_height)`
//!   removes it — it acts as an extra restoring force `≈ h³/(3·max_height²)`, so it also
//!   lowers the heights (RMS over the demo 0.19λf instead of 0.35λf before).
//!
//! The residual, not `ω·r`, is compared with the tolerance, so a smaller ω cannot stop a
//! frame early while wrinkles are still starting to grow from tiny heights.
//!
//! Interpretations of the text (it gives no pseudocode):
//! * `J_i` (the "change of local area between frames measured in λf neighbourhoods") is the
//!   determinant of the least-squares 2D deformation gradient that maps each previous-frame
//!   neighbourhood onto its advected positions (Eq. 2.4), so tangential regularisation
//!   moves do not count as stretching, and rigid motion gives `J = 1` exactly (up to
//!   rounding, below [`C_EPS`]). Points created since the previous frame have no previous
//!   area: `c = 0` for them before the averaging.
//! * The stretched plane is scaled about its own value `p_i` and only in slope
//!   (Eq. 2.28 prints `(1 + c_i)√(1 + |∇h_i|²)((∇h_i)(x_j − x_i) + h_i)`): scaling the offset
//!   `h_i` makes the uniform mode grow fastest and without bound, and the factor
//!   `√(1 + |∇h_i|²)` keeps steepening planes when the area has been recovered (`c = 0`),
//!   so the iteration has no fixed point there. Without them, `c = 0` leaves a quadratic
//!   height field unchanged (the plane average of step 4 is exact for it), `c > 0` acts as
//!   a negative surface tension `≈ c·⟨d²⟩` and `c < 0` as a positive one.
//! * The slope is stretched along the compression: with the principal length ratios
//!   `μ_1 ≥ μ_2` (previous/current) and their directions `e_k`, `∇'h = ∇h + c̄·Σ_k a_k(∇h·e_k)e_k`,
//!   `a_k = 2·max(μ_k − 1, 0)/Σ max(μ − 1, 0)` (isotropic, `a = 1`, when nothing is
//!   compressed or the point has no previous area). A scalar `c` alone grows a labyrinth
//!   whatever the direction of compression; this makes crests run perpendicular to it.
//! * "Slope zero" is `|∇h| < 1e-9`, and the random gradient has length [`SEED_SLOPE`],
//!   not 1: a unit slope would replace the model's pattern by the seed's white noise.
//! * Safeguards for irregular, curved point sets (the rope of the demo blew up without
//!   them): fitted slopes are clamped to [`MAX_SLOPE`], the fitted plane value to the
//!   range of the neighbours' heights, `c̄` to [`C_RANGE`], and the explicit bending step
//!   per point to `α_Δ ≤ 1/(2·Σ_j W_ij·4/d_ij²)` (close pairs, e.g. a point and its ghost
//!   near a wall, would otherwise make it unstable). `α_Δ` is per iteration in length²
//!   (the caller gives `alpha_laplacian·λf²`; ≤ 0.35λf² on regular points). Over a
//!   sequence the heights also accumulate (each frame compresses what the last left), so
//!   they saturate at `±max_height` (the `upres` run uses `--max-amplitude`, λf).
//!
//! Heights are bounded by the area balance (step 2): once the membrane has recovered its
//! previous area, `c̄ ≤ 0` and the stretching flattens. Rows are independent and summed in
//! neighbour order, the random numbers are keyed by serial, so results are identical for
//! any thread count.

use rayon::prelude::*;

use super::laplacian::{laplacian, LaplacianKind};
use super::normals::solve3;
use crate::geom::V3;
use crate::math::{Real, SplitMix64};
use crate::spatial::{Grid, Neighbours};

/// Which displacement model `upres` runs on the surface.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Model {
    /// Surface waves (§2.4, Algorithm 2.2).
    #[default]
    Waves,
    /// Viscous wrinkles (§2.C, Eqs. 2.27–2.28), advected with the surface.
    Wrinkles,
}

/// Length of the random gradient of footnote 1 (a slope, dimensionless).
pub const SEED_SLOPE: Real = 0.01;
/// Slopes below this count as zero (footnote 1).
pub const SLOPE_EPS: Real = 1e-9;
/// `|c̄|` below this counts as zero (no seeding; rigid motion gives ~1e-15).
pub const C_EPS: Real = 1e-9;
/// Fitted slopes are clamped to this length: a nearly degenerate fit (few or almost
/// collinear neighbours on a thin, curved surface) must not launch the iteration.
pub const MAX_SLOPE: Real = 1.0;
/// Range of the averaged stretching coefficient `c̄`.
pub const C_RANGE: (Real, Real) = (-0.5, 1.0);

/// Parameters of one frame of the wrinkle iteration (lengths in the input's units).
#[derive(Clone, Debug, PartialEq)]
pub struct WrinkleParams {
    /// Elastic coefficient α_h (fraction of `h` removed per iteration, in [0, 1)).
    pub alpha_h: Real,
    /// Bending coefficient α_Δ (length² per iteration).
    pub alpha_laplacian: Real,
    /// Stop when the largest residual `|S(F(h)) − h|` of an iteration (the change of `h`
    /// at ω = 1) is below this (length).
    pub tolerance: Real,
    /// Iteration cap per frame.
    pub max_iterations: usize,
    /// Seed of the random gradients (footnote 1).
    pub seed: u64,
    /// Heights saturate smoothly to `±max_height` ([`saturate`]; length, `INFINITY`: none).
    pub max_height: Real,
    /// Under-relaxation ω in (0, 1]: `h ← h + ω·(S(F(h)) − h)`.
    pub relaxation: Real,
}

/// Problems with user values (`alpha_laplacian` × λf², `tolerance` × λf).
pub fn problems(
    alpha_h: Real,
    alpha_laplacian: Real,
    tolerance: Real,
    max_iter: usize,
    relaxation: Real,
) -> Vec<String> {
    let mut p = Vec::new();
    if !(0.0..1.0).contains(&alpha_h) {
        p.push(format!("alpha_h must be in [0, 1) (got {alpha_h})"));
    }
    if !(0.0..=0.35).contains(&alpha_laplacian) {
        p.push(format!(
            "alpha_laplacian must be in [0, 0.35] (× λf² per iteration; larger is unstable) (got {alpha_laplacian})"
        ));
    }
    if !(tolerance > 0.0 && tolerance.is_finite()) {
        p.push(format!(
            "wrinkle_tolerance must be positive (got {tolerance})"
        ));
    }
    if !(relaxation > 0.0 && relaxation <= 1.0) {
        p.push(format!(
            "wrinkle_relaxation must be in (0, 1] (got {relaxation})"
        ));
    }
    if max_iter == 0 {
        p.push("wrinkle_max_iterations must be at least 1".into());
    }
    p
}

/// Per-point wrinkle state carried between frames.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct WrinkleState {
    /// Membrane height along the normal.
    pub h: Vec<Real>,
    /// `S = √(1 + |∇h|²)` at the end of the last frame (membrane area per underlying area).
    pub slope_area: Vec<Real>,
}

impl WrinkleState {
    /// A flat membrane on `n` points.
    pub fn new(n: usize) -> Self {
        WrinkleState {
            h: vec![0.0; n],
            slope_area: vec![1.0; n],
        }
    }

    pub fn len(&self) -> usize {
        self.h.len()
    }

    pub fn is_empty(&self) -> bool {
        self.h.is_empty()
    }

    /// Follows an ancestry map (inserted points copy their parent).
    pub fn remap(&self, ancestry: &[u32]) -> Self {
        WrinkleState {
            h: ancestry.iter().map(|&a| self.h[a as usize]).collect(),
            slope_area: ancestry
                .iter()
                .map(|&a| self.slope_area[a as usize])
                .collect(),
        }
    }
}

/// Local deformation of the surface between two frames at one point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Deformation {
    /// `J = A_prev/A_now` (> 1: compressed).
    pub area_ratio: Real,
    /// Principal directions (current positions), most compressed first.
    pub axes: [V3; 2],
    /// Stretch weights `a_k` (sum 2).
    pub weights: [Real; 2],
}

impl Deformation {
    /// `Σ_k a_k (g·e_k) e_k`.
    fn apply(&self, g: V3) -> V3 {
        self.axes[0] * (self.weights[0] * g.dot(self.axes[0]))
            + self.axes[1] * (self.weights[1] * g.dot(self.axes[1]))
    }
}

/// What one frame of the iteration did.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct WrinkleStats {
    pub iterations: usize,
    /// Largest residual `|S(F(h)) − h|` of the last iteration (length): the change of `h`
    /// in that iteration divided by the relaxation ω.
    pub final_change: Real,
    /// Root-mean-square residual of the last iteration (length).
    pub rms_change: Real,
    /// Whether the tolerance was reached (else the cap stopped it).
    pub converged: bool,
    /// Mean `c` over the points at the first iteration (before averaging).
    pub c_mean_initial: Real,
    /// Largest `|h|` after the frame.
    pub max_abs_height: Real,
}

/// The deformation of every previous-frame point: `prev` positions with `prev_normals`,
/// `now` their advected positions (same indices), neighbourhoods of radius `radius`. A
/// point with fewer than 3 usable neighbours (or a degenerate fit) gets `None`.
pub fn deformations(
    prev: &[V3],
    prev_normals: &[V3],
    now: &[V3],
    radius: Real,
) -> Vec<Option<Deformation>> {
    assert_eq!(prev.len(), now.len());
    let grid = Grid::build(prev, radius);
    let nb = super::kernel::surface_weights(&grid, radius);
    (0..prev.len())
        .into_par_iter()
        .map(|i| {
            let (t1, t2) = prev_normals[i].tangent_frame();
            // G (3×2): now offsets ≈ G·(u, v); normal equations M = Σ w u uᵀ, B = Σ w q uᵀ.
            let mut m = [[0.0; 2]; 2];
            let mut b = [[0.0; 2]; 3];
            let mut count = 0;
            for (j, w) in nb.row(i) {
                let d = prev[j] - prev[i];
                let q = now[j] - now[i];
                let u = [d.dot(t1), d.dot(t2)];
                for r in 0..2 {
                    for s in 0..2 {
                        m[r][s] += w * u[r] * u[s];
                    }
                }
                for a in 0..3 {
                    for s in 0..2 {
                        b[a][s] += w * q[a] * u[s];
                    }
                }
                count += 1;
            }
            let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
            let scale = m[0][0] + m[1][1];
            if count < 3 || det.is_nan() || det <= 1e-12 * scale * scale {
                return None;
            }
            let inv = [
                [m[1][1] / det, -m[0][1] / det],
                [-m[1][0] / det, m[0][0] / det],
            ];
            let col = |s: usize| {
                V3::new(
                    b[0][0] * inv[0][s] + b[0][1] * inv[1][s],
                    b[1][0] * inv[0][s] + b[1][1] * inv[1][s],
                    b[2][0] * inv[0][s] + b[2][1] * inv[1][s],
                )
            };
            let (g1, g2) = (col(0), col(1));
            // C = GᵀG (now/prev squared lengths), eigen-decomposed in 2D.
            let (a, bb, cc) = (g1.dot(g1), g1.dot(g2), g2.dot(g2));
            let dc = a * cc - bb * bb;
            if !(dc > 0.0 && dc.is_finite()) {
                return None;
            }
            let mean = 0.5 * (a + cc);
            let rad = (0.25 * (a - cc) * (a - cc) + bb * bb).sqrt();
            let (nu_lo, nu_hi) = (mean - rad, mean + rad);
            // Eigenvector of the smaller eigenvalue (most compressed) in (u, v).
            let w_lo = if bb.abs() > 1e-14 * mean {
                [nu_lo - cc, bb]
            } else if a <= cc {
                [1.0, 0.0]
            } else {
                [0.0, 1.0]
            };
            let e0 = (g1 * w_lo[0] + g2 * w_lo[1]).normalized();
            let e1 = (g1 * (-w_lo[1]) + g2 * w_lo[0]).normalized();
            let mu = [1.0 / nu_lo.max(1e-300).sqrt(), 1.0 / nu_hi.sqrt()];
            let ex = [(mu[0] - 1.0).max(0.0), (mu[1] - 1.0).max(0.0)];
            let sum = ex[0] + ex[1];
            let weights = if sum > 1e-12 {
                [2.0 * ex[0] / sum, 2.0 * ex[1] / sum]
            } else {
                [1.0, 1.0]
            };
            Some(Deformation {
                area_ratio: 1.0 / dc.sqrt(),
                axes: [e0, e1],
                weights,
            })
        })
        .collect()
}

/// Smooth saturation `hm·tanh(x/hm)` (identity for `hm = ∞`). Unlike a hard clamp it
/// has no kink at the bound and acts as a restoring force that stiffens with the height
/// (`x − hm·tanh(x/hm) ≈ x³/(3hm²)`), which damps the slow cycles a few points of the
/// demo fell into at large heights.
pub fn saturate(x: Real, hm: Real) -> Real {
    if hm.is_finite() {
        hm * (x / hm).tanh()
    } else {
        x
    }
}

/// Affine fit at row `i`: (plane value at x_i, 3D tangent gradient).
fn plane(i: usize, pos: &[V3], normals: &[V3], h: &[Real], nbrs: &Neighbours) -> (Real, V3) {
    let (t1, t2) = normals[i].tangent_frame();
    let mut m = [[0.0; 3]; 3];
    let mut b = [0.0; 3];
    let mut wsum = 0.0;
    let mut hsum = 0.0;
    let (mut lo, mut hi) = (Real::INFINITY, Real::NEG_INFINITY);
    for (j, w) in nbrs.row(i) {
        lo = lo.min(h[j]);
        hi = hi.max(h[j]);
        let d = pos[j] - pos[i];
        let u = [1.0, d.dot(t1), d.dot(t2)];
        for r in 0..3 {
            for s in 0..3 {
                m[r][s] += w * u[r] * u[s];
            }
            b[r] += w * u[r] * h[j];
        }
        wsum += w;
        hsum += w * h[j];
    }
    if wsum <= 0.0 {
        return (h[i], V3::ZERO);
    }
    match solve3(m, b) {
        Some(x) if x.iter().all(|v| v.is_finite()) => {
            let g = t1 * x[1] + t2 * x[2];
            let m = g.norm();
            let g = if m > MAX_SLOPE {
                g * (MAX_SLOPE / m)
            } else {
                g
            };
            (x[0].clamp(lo, hi), g)
        }
        _ => (hsum / wsum, V3::ZERO),
    }
}

/// One frame of the wrinkle iteration. `pos`, `normals` are the extended set (reals then
/// ghosts, `src[k]` = the real point entry `k` copies), `nbrs` has one `W^{2λf}` row per
/// entry of the extended set (self excluded); `deform`, `serial` are per real point
/// (`deform[i] = None`: no previous area). `salt` varies the random gradients per frame.
#[allow(clippy::too_many_arguments)]
pub fn step(
    state: &mut WrinkleState,
    pos: &[V3],
    normals: &[V3],
    src: &[u32],
    nbrs: &Neighbours,
    deform: &[Option<Deformation>],
    serial: &[u64],
    salt: u64,
    p: &WrinkleParams,
) -> WrinkleStats {
    let n = state.len();
    let ne = pos.len();
    assert!(nbrs.len() == ne && src.len() == ne && normals.len() == ne);
    assert!(deform.len() == n && serial.len() == n && n <= ne);
    let ext = |v: &[Real]| -> Vec<Real> { src.iter().map(|&s| v[s as usize]).collect() };
    let mut st = WrinkleStats::default();
    let mut lap = vec![0.0; ne];
    // Local step limit of the explicit bending step: α_Δ·Σ_j W_ij·4/d_ij² ≤ 1/2.
    let limit: Vec<Real> = (0..n)
        .into_par_iter()
        .map(|i| {
            let diag: Real = nbrs
                .row(i)
                .map(|(j, w)| {
                    let d2 = (pos[j] - pos[i]).dot(pos[j] - pos[i]);
                    if d2 > 0.0 {
                        4.0 * w / d2
                    } else {
                        0.0
                    }
                })
                .sum();
            if diag > 0.0 {
                0.5 / diag
            } else {
                Real::INFINITY
            }
        })
        .collect();
    for it in 0..p.max_iterations {
        let he = ext(&state.h);
        // 1. Planes of every entry.
        let fits: Vec<(Real, V3)> = (0..ne)
            .into_par_iter()
            .map(|i| plane(i, pos, normals, &he, nbrs))
            .collect();
        // 2. Stretching coefficients (Eq. 2.27), then their neighbourhood average.
        let c: Vec<Real> = (0..n)
            .into_par_iter()
            .map(|i| match deform[i] {
                Some(d) => {
                    let s = (1.0 + fits[i].1.dot(fits[i].1)).sqrt();
                    d.area_ratio * state.slope_area[i] / s - 1.0
                }
                None => 0.0,
            })
            .collect();
        if it == 0 && n > 0 {
            st.c_mean_initial = c.iter().sum::<Real>() / n as Real;
        }
        let cbar: Vec<Real> = (0..ne)
            .into_par_iter()
            .map(|i| {
                let avg: Real = nbrs.row(i).map(|(j, w)| w * c[src[j] as usize]).sum();
                let v = 0.5 * c[src[i] as usize] + 0.5 * avg;
                if v.abs() < C_EPS {
                    0.0
                } else {
                    v.clamp(C_RANGE.0, C_RANGE.1)
                }
            })
            .collect();
        // 3. Stretched slopes (random where flat, footnote 1). Ghosts reflect their source's
        // random direction implicitly by drawing with the source's serial in their own frame.
        // One direction per point and frame (not per iteration): a fresh draw every
        // iteration makes the update a random map with no fixed point to converge to.
        let key = p.seed ^ salt.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        let grads: Vec<V3> = (0..ne)
            .into_par_iter()
            .map(|i| {
                let r = src[i] as usize;
                let cb = cbar[i];
                let mut g = fits[i].1;
                if cb == 0.0 {
                    return g;
                }
                if g.norm() < SLOPE_EPS {
                    let mut rng = SplitMix64::keyed(key, serial[r]);
                    let a = std::f64::consts::TAU * rng.uniform();
                    let (t1, t2) = normals[i].tangent_frame();
                    g = (t1 * a.cos() + t2 * a.sin()) * SEED_SLOPE;
                }
                let q = match deform[r] {
                    Some(d) if i < n => d.apply(g),
                    _ => g,
                };
                g + q * cb
            })
            .collect();
        // 4. Stretching step (Eq. 2.28): average of the neighbours' stretched planes.
        let t: Vec<Real> = (0..n)
            .into_par_iter()
            .map(|j| {
                let mut sw = 0.0;
                let mut acc = 0.0;
                for (i, w) in nbrs.row(j) {
                    acc += w * (fits[i].0 + grads[i].dot(pos[j] - pos[i]));
                    sw += w;
                }
                if sw > 0.0 {
                    acc / sw
                } else {
                    state.h[j]
                }
            })
            .collect();
        // 5. Elastic −α_h h and bending α_Δ Δh (Eq. 2.15).
        let te = ext(&t);
        laplacian(LaplacianKind::Affine, pos, normals, &te, nbrs, &mut lap);
        // Residual r = S(F(h)) − h of the unrelaxed update (S: smooth saturation to
        // ±max_height); the heights move ω·r, so the fixed points do not depend on ω.
        let res: Vec<Real> = (0..n)
            .into_par_iter()
            .map(|i| {
                let v = t[i] - p.alpha_h * t[i] + p.alpha_laplacian.min(limit[i]) * lap[i];
                saturate(v, p.max_height) - state.h[i]
            })
            .collect();
        let new: Vec<Real> = state
            .h
            .iter()
            .zip(&res)
            .map(|(h, r)| h + p.relaxation * r)
            .collect();
        let (change, sq) = res.iter().fold((0.0, 0.0), |(m, s): (Real, Real), r| {
            (m.max(r.abs()), s + r * r)
        });
        let rms = if n > 0 { (sq / n as Real).sqrt() } else { 0.0 };
        state.h = new;
        st.iterations = it + 1;
        st.final_change = change;
        st.rms_change = rms;
        if change < p.tolerance {
            st.converged = true;
            break;
        }
    }
    let he = ext(&state.h);
    state.slope_area = (0..n)
        .into_par_iter()
        .map(|i| {
            let g = plane(i, pos, normals, &he, nbrs).1;
            (1.0 + g.dot(g)).sqrt()
        })
        .collect();
    st.max_abs_height = state.h.iter().fold(0.0, |m: Real, v| m.max(v.abs()));
    st
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::upres::kernel::surface_weights;

    /// A periodic jittered square lattice (spacing 1) on `[0, lx) × [0, ly)` in the plane
    /// z = 0, with periodic copies within 2.5 of the edges as ghosts.
    struct Sheet {
        pos: Vec<V3>,
        src: Vec<u32>,
        n: usize,
        nbrs: Neighbours,
    }

    fn sheet(lx: usize, ly: usize) -> Sheet {
        let mut pos = Vec::new();
        for j in 0..ly {
            for i in 0..lx {
                let k = (i * 7 + j * 13) as Real;
                pos.push(V3::new(
                    i as Real + 0.1 * (k * 0.91).sin(),
                    j as Real + 0.1 * (k * 1.37).cos(),
                    0.0,
                ));
            }
        }
        let n = pos.len();
        let mut src: Vec<u32> = (0..n as u32).collect();
        let (wx, wy) = (lx as Real, ly as Real);
        for sx in [-1.0, 0.0, 1.0] {
            for sy in [-1.0, 0.0, 1.0] {
                if sx == 0.0 && sy == 0.0 {
                    continue;
                }
                for k in 0..n {
                    let q = pos[k] + V3::new(sx * wx, sy * wy, 0.0);
                    if q[0] > -2.5 && q[0] < wx + 2.5 && q[1] > -2.5 && q[1] < wy + 2.5 {
                        pos.push(q);
                        src.push(k as u32);
                    }
                }
            }
        }
        let grid = Grid::build(&pos, 2.0);
        let nbrs = surface_weights(&grid, 2.0);
        Sheet { pos, src, n, nbrs }
    }

    fn params(alpha_h: Real, alpha_lap: Real, iters: usize) -> WrinkleParams {
        WrinkleParams {
            alpha_h,
            alpha_laplacian: alpha_lap,
            tolerance: 1e-12,
            max_iterations: iters,
            seed: 7,
            max_height: Real::INFINITY,
            relaxation: 0.8,
        }
    }

    /// Runs one frame on the sheet, compressed from a previous width `s·lx` along x.
    fn run(s: &Sheet, squeeze: Real, p: &WrinkleParams) -> (WrinkleState, WrinkleStats) {
        let real = &s.pos[..s.n];
        let prev: Vec<V3> = real
            .iter()
            .map(|x| V3::new(x[0] * squeeze, x[1], 0.0))
            .collect();
        let up = vec![V3::new(0.0, 0.0, 1.0); s.n];
        let d = deformations(&prev, &up, real, 2.0);
        let normals = vec![V3::new(0.0, 0.0, 1.0); s.pos.len()];
        let serial: Vec<u64> = (0..s.n as u64).map(|k| 1000 + k).collect();
        let mut st = WrinkleState::new(s.n);
        let stats = step(
            &mut st, &s.pos, &normals, &s.src, &s.nbrs, &d, &serial, 3, p,
        );
        (st, stats)
    }

    /// Power of `h` at wave number `2π(mx/lx, my/ly)`.
    fn power(s: &Sheet, h: &[Real], k: (Real, Real)) -> Real {
        let (mut re, mut im) = (0.0, 0.0);
        for i in 0..s.n {
            let ph = k.0 * s.pos[i][0] + k.1 * s.pos[i][1];
            re += h[i] * ph.cos();
            im -= h[i] * ph.sin();
        }
        (re * re + im * im) / (s.n * s.n) as Real
    }

    /// 1D spectrum along x (modes constant in y): (dominant wavelength, centroid wavelength,
    /// power along x, power along y).
    fn spectrum(s: &Sheet, h: &[Real], lx: usize, ly: usize) -> (Real, Real, Real, Real) {
        let tau = std::f64::consts::TAU;
        let px: Vec<Real> = (1..=lx / 2)
            .map(|m| power(s, h, (tau * m as Real / lx as Real, 0.0)))
            .collect();
        let py: Real = (1..=ly / 2)
            .map(|m| power(s, h, (0.0, tau * m as Real / ly as Real)))
            .sum();
        let best = (0..px.len())
            .max_by(|&a, &b| px[a].total_cmp(&px[b]))
            .unwrap();
        let tot: Real = px.iter().sum();
        let kc: Real = px
            .iter()
            .enumerate()
            .map(|(m, p)| (m + 1) as Real * p)
            .sum::<Real>()
            / tot;
        (lx as Real / (best + 1) as Real, lx as Real / kc, tot, py)
    }

    #[test]
    fn flat_sheet_under_translation_or_rotation_stays_flat() {
        let s = sheet(24, 12);
        let real = &s.pos[..s.n];
        let up = vec![V3::new(0.0, 0.0, 1.0); s.n];
        let normals = vec![V3::new(0.0, 0.0, 1.0); s.pos.len()];
        let serial: Vec<u64> = (0..s.n as u64).collect();
        let (ca, sa) = (0.3f64.cos(), 0.3f64.sin());
        // Previous frames: translated, rotated about z, rotated about x (out of plane).
        let moves: [Box<dyn Fn(V3) -> V3>; 3] = [
            Box::new(|x: V3| x + V3::new(3.0, -1.0, 2.0)),
            Box::new(move |x: V3| V3::new(ca * x[0] - sa * x[1], sa * x[0] + ca * x[1], x[2])),
            Box::new(move |x: V3| V3::new(x[0], ca * x[1] - sa * x[2], sa * x[1] + ca * x[2])),
        ];
        let prev_normals = [
            V3::new(0.0, 0.0, 1.0),
            V3::new(0.0, 0.0, 1.0),
            V3::new(0.0, -sa, ca),
        ];
        for (mv, pn) in moves.iter().zip(prev_normals) {
            let prev: Vec<V3> = real.iter().map(|&x| mv(x)).collect();
            let d = deformations(&prev, &vec![pn; s.n], real, 2.0);
            for x in d.iter().flatten() {
                assert!((x.area_ratio - 1.0).abs() < 1e-12, "{}", x.area_ratio);
            }
            let _ = &up;
            let mut st = WrinkleState::new(s.n);
            let stats = step(
                &mut st,
                &s.pos,
                &normals,
                &s.src,
                &s.nbrs,
                &d,
                &serial,
                1,
                &params(0.02, 0.05, 50),
            );
            assert!(st.h.iter().all(|&h| h == 0.0));
            assert!(stats.converged && stats.iterations == 1);
        }
    }

    #[test]
    fn compression_grows_crests_perpendicular_to_it_with_wavelength_set_by_alpha_ratio() {
        let (lx, ly) = (64, 12);
        let s = sheet(lx, ly);
        let mut rows = Vec::new();
        for (alpha_h, alpha_lap) in [(0.02, 0.05), (0.02, 0.1), (0.02, 0.15), (0.005, 0.15)] {
            // 500 iterations at the default ω = 0.8: the 400 unit steps of the table in
            // docs/wrinkles.md.
            let (st, stats) = run(&s, 1.25, &params(alpha_h, alpha_lap, 500));
            let (dom, cen, ex, ey) = spectrum(&s, &st.h, lx, ly);
            eprintln!(
                "α_h/α_Δ = {:.2}: dominant λ = {dom:.2}, centroid λ = {cen:.2}, x/y power {:.1e}, max|h| = {:.3}, c0 = {:.3}",
                alpha_h / alpha_lap,
                ex / ey.max(1e-300),
                stats.max_abs_height,
                stats.c_mean_initial
            );
            assert!(stats.max_abs_height > 0.05, "wrinkles grew");
            assert!(ex > 100.0 * ey, "crests perpendicular to the compression");
            rows.push((alpha_h / alpha_lap, dom, cen));
        }
        // Decreasing ratio → longer waves (Figure 2.16).
        for w in rows.windows(2) {
            assert!(w[1].2 > w[0].2, "{rows:?}");
            assert!(w[1].1 >= w[0].1, "{rows:?}");
        }
        assert!(rows[rows.len() - 1].1 > rows[0].1, "{rows:?}");
    }

    #[test]
    fn heights_stay_bounded_over_1000_iterations() {
        let s = sheet(32, 8);
        let (st, stats) = run(&s, 1.5, &params(0.01, 0.02, 1000));
        eprintln!("{stats:?}");
        assert_eq!(stats.iterations, 1000);
        assert!(stats.max_abs_height < 3.0, "{stats:?}");
        assert!(st.h.iter().all(|h| h.is_finite()));
    }

    #[test]
    fn same_seed_gives_identical_heights_at_1_and_3_threads() {
        let s = sheet(32, 8);
        let go = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| run(&s, 1.25, &params(0.02, 0.05, 60)).0)
        };
        let a = go(1);
        let b = go(3);
        assert!(a
            .h
            .iter()
            .zip(&b.h)
            .all(|(x, y)| x.to_bits() == y.to_bits()));
        assert!(a.h.iter().any(|&h| h != 0.0));
    }

    #[test]
    fn saturation_is_smooth_odd_and_bounded() {
        assert_eq!(saturate(3.0, Real::INFINITY), 3.0);
        for x in [-50.0, -1.0, -0.3, 0.0, 0.2, 0.9, 7.0] {
            let y = saturate(x, 1.0);
            assert!(
                y.abs() <= 1.0 && y.abs() <= x.abs() && y * x >= 0.0,
                "{x} → {y}"
            );
            assert_eq!(saturate(-x, 1.0), -y);
        }
        // Slope 1 at 0 (small heights follow the model), no kink anywhere.
        assert!((saturate(1e-6, 1.0) / 1e-6 - 1.0).abs() < 1e-9);
    }

    /// The demo's conditions on the sheet: heights saturating at λf (= 1 here), the default
    /// tolerance, relaxation and forces. The residual must fall geometrically to the
    /// tolerance within the cap, after wrinkles have grown.
    #[test]
    fn compressed_sheet_reaches_the_tolerance_with_a_geometrically_falling_residual() {
        let s = sheet(32, 8);
        let p = |iters| WrinkleParams {
            tolerance: 1e-4,
            max_height: 1.0,
            ..params(0.02, 0.1, iters)
        };
        let (st, stats) = run(&s, 1.25, &p(2000));
        eprintln!("{stats:?}");
        assert!(stats.converged, "{stats:?}");
        assert!(stats.iterations < 1000, "{stats:?}");
        assert!(stats.final_change < 1e-4 && stats.rms_change <= stats.final_change);
        assert!(
            stats.max_abs_height > 0.1 && stats.max_abs_height < 1.0,
            "{stats:?}"
        );
        assert!(st.h.iter().all(|h| h.abs() < 1.0));
        // The same trajectory stopped earlier (the iteration is deterministic): the
        // residual falls at a steady rate < 1 per iteration over the second half.
        let k = stats.iterations;
        let r: Vec<Real> = [k / 2, 3 * k / 4, k]
            .iter()
            .map(|&m| run(&s, 1.25, &p(m)).1.final_change)
            .collect();
        eprintln!("residual at {}, {}, {k}: {r:?}", k / 2, 3 * k / 4);
        let rate = |a: Real, b: Real| (b / a).powf(4.0 / k as Real);
        let (q1, q2) = (rate(r[0], r[1]), rate(r[1], r[2]));
        assert!(q1 < 1.0 && q2 < 1.0, "{r:?}");
        assert!(
            (q1.ln() / q2.ln() - 1.0).abs() < 0.5,
            "not geometric: {q1} {q2}"
        );
    }

    /// At ω = 1 the same frame keeps a point in a period-2 cycle (the demo's frame 7 did:
    /// ±0.5λf for 3000 iterations); ω < 1 maps such an eigenvalue −1 − ε of the update to
    /// 1 − ω(2 + ε) and converges. Here: the relaxed iteration converges, slower for the
    /// smaller ω, to the same balance for ω ∈ {0.8, 0.6} (to the distance the tolerance
    /// allows; another pattern would differ by the wrinkle amplitude, ~0.37).
    #[test]
    fn relaxation_changes_the_path_not_the_balance() {
        let s = sheet(32, 8);
        let go = |omega| {
            run(
                &s,
                1.25,
                &WrinkleParams {
                    tolerance: 1e-5,
                    max_height: 1.0,
                    relaxation: omega,
                    ..params(0.02, 0.1, 4000)
                },
            )
        };
        let (a, sa) = go(0.8);
        let (b, sb) = go(0.6);
        eprintln!("{sa:?}\n{sb:?}");
        assert!(sa.converged && sb.converged);
        assert!(sb.iterations > sa.iterations);
        // Both are fixed points of the same map S(F(h)) = h (to the tolerance).
        let d =
            a.h.iter()
                .zip(&b.h)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, Real::max);
        eprintln!("max difference {d}");
        // Distance to the fixed point ≲ tolerance/(1 − rate) ≈ 1e-5/0.015 (measured 5e-6).
        assert!(d < 1e-3, "{d}");
    }
}
