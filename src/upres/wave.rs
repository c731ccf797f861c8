//! Wave seeding and evolution, thesis §2.4.2–2.4.3: Algorithm 2.2 and the wave equation
//! `∂²h/∂t² = c²·Δh` (Eq. 2.14), integrated by symplectic Euler with a Laplacian from
//! [`super::laplacian`] (Eq. 2.15 by default).
//!
//! Each point carries the internal wave height `h` (what the wave equation evolves), its
//! velocity `v`, the displayed height `d` (the output), the oscillator amplitude `a` and the
//! seed value `s`, with `h = d + s` between calls. Seeding (lines 1–7) ramps `a` up where
//! the curvature of Eq. 2.13 is high and down where it is low, and sets `s = a·osc(t)`, a sum
//! of cosine octaves that is the same at every point: an oscillating region shows no wave
//! in `d` itself; only the waves that propagate out of it do.
//!
//! Per frame the caller does: `n = substeps(frame_dt, p.speed, lambda_f)`, `dt = frame_dt/n`;
//! [`seed`] once with the frame's curvature (this is where `a` steps by `Δa`); then for each
//! substep k: [`seed_oscillators`] at `t0 + k·dt` (k > 0; it only refreshes `s`), the
//! Laplacian of `state.h` into `lap`, then [`step`].
//!
//! Units: lengths in the input's units, times in seconds (the caller converts frames with
//! its frame rate). Readings of the pseudocode: line 6 adds `a·cos(t·c·f)` with the halved
//! amplitude `a` of line 4 (the printed `a_i` would make the halving dead code); `f` is a
//! spatial angular frequency (rad per length unit), so `c·f` is the oscillator's angular
//! frequency and the waves it launches have wavelength `2π/f`.
//!
//! Damping (the thesis's "small amount of diffusion") enters as an implicit decay of the
//! free wave: after the velocity update `v ← v/(1 + γ·dt)`, and the displayed height
//! `d ← d/(1 + γ·dt)`, so every mode (the constant one included) decays like `e^{−γt}`, for
//! any `γ ≥ 0` and without changing the stability bound. The oscillators `s` are prescribed
//! and not damped. The thesis says damping is not needed for stability; on a static
//! irregular point set we measure a slow undamped growth instead (Eq. 2.15 is not
//! symmetric there), which a small γ removes — see [`WaveParams::damping`].

use rayon::prelude::*;

use crate::math::Real;
use crate::upres::curvature;

/// Courant number κ of the bound `c·Δt ≤ κ·λf` that [`substeps`] enforces.
///
/// Symplectic Euler on `h'' = c²Δh` is stable while `c²Δt²·|λ| < 4` for every eigenvalue λ
/// of the discrete Laplacian, i.e. `c·Δt/λf < 2/√(|λ|_max·λf²)`. For Eq. 2.15 with radius
/// 2λf, `|λ|_max·λf²` is 5.05 for the checkerboard of a square lattice of spacing λf
/// (limit 0.89). Measured by running random initial data on periodic jittered hex patches
/// (±0.1λf jitter, closest pairs 0.77λf apart; and ±0.15λf as a stress case, closest pairs
/// 0.65λf apart, below the 0.67–0.75λf deletion distance), the energy explodes for
/// `c·Δt/λf` above ≈ 0.85 and ≈ 0.8 respectively. κ = 0.5 keeps a margin of 1.6 below the
/// stress case (the reference implementation's defaults run at 0.34).
pub const CFL_KAPPA: Real = 0.5;

/// Wave parameters of Algorithm 2.2 and Eq. 2.14. Lengths are in the input's units, times
/// in seconds. [`WaveParams::for_scales`] gives defaults relative to λf and λc.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WaveParams {
    /// Wave speed c (length/s). Default 8·λf/s: at 24 frames/s a crest moves λf/3 per frame,
    /// the per-frame travel of the reference implementation. Set it from the distance a
    /// wave should cover between two frames (§2.4.3); larger speeds need more substeps.
    pub speed: Real,
    /// Damping rate γ (1/s): free waves decay like `e^{−γt}`. Default 0.1/s (a wave keeps
    /// 90% of its height after a second); the paper adds "a small amount", the reference
    /// uses 0. Raising it shortens the waves' life. Keep `γ ≳ 0.002·c/λf` (the default
    /// is 0.0125·c/λf): on irregular points Eq. 2.15 is not symmetric and, undamped, some
    /// modes grow slowly (measured amplitude rates 2.5e-4…1.5e-3·c/λf for ±0.1…±0.15λf
    /// jitter), which the clamps then hide.
    pub damping: Real,
    /// Base seeding frequency f_b (rad per length unit): the seeded waves have wavelength
    /// `2π/f_b` and the oscillators angular frequency `c·f_b`. Default 1/λf (wavelength
    /// ≈ 6.3λf; the reference's 4 per λc gives 6.7λf). Wavelengths under ~3λf are poorly
    /// resolved by the surface points.
    pub seed_freq: Real,
    /// Number of seeding octaves f_o (the loop count of line 5): octave k has frequency
    /// `2^k·f_b` and amplitude `2^{−k}·a`. Default 1 (the base frequency only, like the
    /// reference); 0 disables seeding.
    pub octaves: usize,
    /// Largest displayed wave height W (length), clamped each step (line 10). Default λf
    /// (the reference's 0.25λc ≈ 1.06λf). `INFINITY` disables the clamp.
    pub max_amplitude: Real,
    /// Largest wave frequency F (rad/s): the velocity is clamped to `W·F` (line 10), which
    /// only catches runaway points. Default `4c/λf`, above the highest frequency the points
    /// resolve (`c·π/λf`). `INFINITY` disables the clamp.
    pub max_freq: Real,
    /// Oscillator amplitude step Δa (length per call of [`seed`], i.e. per frame): how fast
    /// seeding ramps up or down. Default `A/20` (the reference: full amplitude after 20
    /// frames); higher values seed faster and more violently.
    pub seed_step: Real,
    /// Largest oscillator amplitude A (length). Default `W/2` (the reference).
    pub seed_max: Real,
    /// Curvature (Eq. 2.13, length) at and below which seeding decays at the full rate: a
    /// thin sheet. Default [`curvature::thresholds`]·λc (0.0771λc for a curvature radius λc).
    pub c_min: Real,
    /// Curvature at and above which seeding grows at the full rate: a single drop. Default
    /// [`curvature::thresholds`]·λc (0.15λc for a curvature radius λc). Between the two,
    /// `2·smoothstep − 1` goes from −1 to 1 (no change at the midpoint).
    pub c_max: Real,
}

impl WaveParams {
    /// Defaults for fine spacing `lambda_f`, coarse length `lambda_c` and a curvature kernel
    /// of radius `curvature_radius_over_lambda_c·λc` (1 in the paper), as documented on
    /// each field.
    pub fn for_scales(
        lambda_f: Real,
        lambda_c: Real,
        curvature_radius_over_lambda_c: Real,
    ) -> Self {
        let speed = 8.0 * lambda_f;
        let w = lambda_f;
        let seed_max = 0.5 * w;
        let (c_min, c_max) = curvature::thresholds(curvature_radius_over_lambda_c);
        WaveParams {
            speed,
            damping: 0.1,
            seed_freq: 1.0 / lambda_f,
            octaves: 1,
            max_amplitude: w,
            max_freq: 4.0 * speed / lambda_f,
            seed_step: seed_max / 20.0,
            seed_max,
            c_min: c_min * lambda_c,
            c_max: c_max * lambda_c,
        }
    }

    /// Every problem with the parameters, one message each (empty when usable).
    pub fn problems(&self) -> Vec<String> {
        let mut out = Vec::new();
        let mut nonneg = |name: &str, v: Real, inf_ok: bool| {
            if v.is_nan() || v < 0.0 || (!inf_ok && v.is_infinite()) {
                out.push(format!("{name} must be a non-negative number, got {v}"));
            }
        };
        nonneg("speed", self.speed, false);
        nonneg("damping", self.damping, false);
        nonneg("seed_freq", self.seed_freq, false);
        nonneg("max_amplitude", self.max_amplitude, true);
        nonneg("max_freq", self.max_freq, true);
        nonneg("seed_step", self.seed_step, false);
        nonneg("seed_max", self.seed_max, false);
        nonneg("c_min", self.c_min, false);
        nonneg("c_max", self.c_max, false);
        if self.c_min > self.c_max {
            out.push(format!(
                "c_min ({}) must not exceed c_max ({})",
                self.c_min, self.c_max
            ));
        }
        if self.octaves > 16 {
            out.push(format!("octaves must be at most 16, got {}", self.octaves));
        }
        out
    }
}

/// Per-point wave state (Algorithm 2.2's data): one entry per surface point, in the
/// surface's point order. New points start at zero.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WaveState {
    /// Internal wave height h (length), `d + s`; the Laplacian is taken of it.
    pub h: Vec<Real>,
    /// Wave velocity v = ∂h/∂t (length/s).
    pub v: Vec<Real>,
    /// Displayed wave height d (length): the output, along the normal.
    pub d: Vec<Real>,
    /// Oscillator amplitude a (length), in [0, A].
    pub a: Vec<Real>,
    /// Seed value s (length), `a·osc(t)`.
    pub s: Vec<Real>,
}

impl WaveState {
    /// `n` points at rest.
    pub fn new(n: usize) -> Self {
        let z = vec![0.0; n];
        WaveState {
            h: z.clone(),
            v: z.clone(),
            d: z.clone(),
            a: z.clone(),
            s: z,
        }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.h.len()
    }

    /// Whether there are no points.
    pub fn is_empty(&self) -> bool {
        self.h.is_empty()
    }

    /// Appends `n` points at rest (inserted surface points).
    pub fn extend(&mut self, n: usize) {
        let len = self.len() + n;
        for f in self.fields_mut() {
            f.resize(len, 0.0);
        }
    }

    /// Keeps the points whose `keep` entry is true, in order (deleted surface points).
    pub fn retain(&mut self, keep: &[bool]) {
        assert_eq!(keep.len(), self.len(), "one flag per point");
        for f in self.fields_mut() {
            let mut k = keep.iter();
            f.retain(|_| *k.next().unwrap_or(&false));
        }
    }

    /// The state of a new point set whose point `k` is old point `src[k]`, or a point at
    /// rest for `None` (any mix of deletion, insertion and reordering).
    pub fn remap(&self, src: &[Option<usize>]) -> WaveState {
        let pick =
            |f: &Vec<Real>| -> Vec<Real> { src.iter().map(|s| s.map_or(0.0, |j| f[j])).collect() };
        WaveState {
            h: pick(&self.h),
            v: pick(&self.v),
            d: pick(&self.d),
            a: pick(&self.a),
            s: pick(&self.s),
        }
    }

    fn fields_mut(&mut self) -> [&mut Vec<Real>; 5] {
        [
            &mut self.h,
            &mut self.v,
            &mut self.d,
            &mut self.a,
            &mut self.s,
        ]
    }
}

/// Hermite smoothstep of `x` between `e0` and `e1` (a step at `e1` when `e1 ≤ e0`).
pub fn smoothstep(x: Real, e0: Real, e1: Real) -> Real {
    if e1 <= e0 {
        return if x >= e1 { 1.0 } else { 0.0 };
    }
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// The oscillator sum of lines 4–6 per unit amplitude at time `t`:
/// `Σ_{k<f_o} 2^{−k}·cos(t·c·f_b·2^k)`.
pub fn oscillator(t: Real, p: &WaveParams) -> Real {
    let mut f = p.seed_freq;
    let mut a = 1.0;
    let mut s = 0.0;
    for _ in 0..p.octaves {
        s += a * (t * p.speed * f).cos();
        f *= 2.0;
        a *= 0.5;
    }
    s
}

/// Algorithm 2.2 lines 1–7 at time `t` (s): ramps each oscillator amplitude by
/// `(2·smoothstep(|c_i|, c_min, c_max) − 1)·Δa` within [0, A], sets `s = a·osc(t)` and
/// `h = d + s`. Call once per frame (Δa is per call); `curvature` is Eq. 2.13 per point.
pub fn seed(state: &mut WaveState, curvature: &[Real], t: Real, p: &WaveParams) {
    assert_eq!(curvature.len(), state.len(), "one curvature per point");
    let osc = oscillator(t, p);
    let (step, amax) = (p.seed_step, p.seed_max);
    state
        .a
        .par_iter_mut()
        .zip(&mut state.s)
        .zip(&mut state.h)
        .zip(&state.d)
        .zip(curvature)
        .for_each(|((((a, s), h), d), c)| {
            let ramp = 2.0 * smoothstep(c.abs(), p.c_min, p.c_max) - 1.0;
            *a = (*a + ramp * step).min(amax).max(0.0);
            *s = *a * osc;
            *h = *d + *s;
        });
}

/// Lines 4–7 only, at time `t`: refreshes `s = a·osc(t)` and `h = d + s` with the current
/// amplitudes (for the substeps of a frame after the first).
pub fn seed_oscillators(state: &mut WaveState, t: Real, p: &WaveParams) {
    let osc = oscillator(t, p);
    state
        .a
        .par_iter()
        .zip(&mut state.s)
        .zip(&mut state.h)
        .zip(&state.d)
        .for_each(|(((a, s), h), d)| {
            *s = *a * osc;
            *h = *d + *s;
        });
}

/// Algorithm 2.2 lines 8–10, one symplectic Euler step of `dt` seconds with `lap_h` the
/// Laplacian of `state.h`: `v ← (v + c²·dt·Δh)/(1 + γ·dt)`, `h ← h + dt·v`,
/// `d ← (h − s)/(1 + γ·dt)` clamped to ±W, `v` clamped to ±W·F, then `h = d + s`.
pub fn step(state: &mut WaveState, lap_h: &[Real], dt: Real, p: &WaveParams) {
    assert_eq!(lap_h.len(), state.len(), "one Laplacian per point");
    let c2dt = p.speed * p.speed * dt;
    let q = 1.0 / (1.0 + p.damping * dt);
    let w = p.max_amplitude;
    let vmax = {
        let m = p.max_amplitude * p.max_freq;
        if m.is_nan() {
            Real::INFINITY
        } else {
            m
        }
    };
    state
        .v
        .par_iter_mut()
        .zip(&mut state.h)
        .zip(&mut state.d)
        .zip(&state.s)
        .zip(lap_h)
        .for_each(|((((v, h), d), s), l)| {
            let vn = (*v + c2dt * l) * q;
            let hn = *h + dt * vn;
            *d = ((hn - s) * q).min(w).max(-w);
            *v = vn.min(vmax).max(-vmax);
            *h = *d + s;
        });
}

/// Number of equal substeps that keeps `c·Δt ≤ κ·λf` ([`CFL_KAPPA`]) over a frame of
/// `frame_dt` seconds; at least 1. Non-finite or non-positive ratios give 1, an infinite
/// one `usize::MAX`: the caller validates the parameters and bounds the work.
pub fn substeps(frame_dt: Real, speed: Real, lambda_f: Real) -> usize {
    let r = speed.abs() * frame_dt.abs() / (CFL_KAPPA * lambda_f);
    if r > 1.0 {
        r.ceil() as usize
    } else {
        1
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::V3;
    use crate::math::SplitMix64;
    use crate::spatial::Grid;
    use crate::upres::kernel::surface_weights;
    use crate::upres::laplacian::{laplacian, LaplacianKind};
    use crate::upres::testpts::{
        fibonacci_sphere, hex_patch, hex_row, max_abs, rms, square_patch, Jitter, Periodic,
    };

    /// Free waves: no seeding, no clamps, no damping.
    fn free(speed: Real) -> WaveParams {
        WaveParams {
            speed,
            damping: 0.0,
            seed_freq: 1.0,
            octaves: 0,
            max_amplitude: Real::INFINITY,
            max_freq: Real::INFINITY,
            seed_step: 0.0,
            seed_max: 0.0,
            c_min: 0.0,
            c_max: 1.0,
        }
    }

    /// Discrete wave energy proxy: mean d² plus mean v² (c = λf = 1 in the tests that use it).
    fn energy(st: &WaveState) -> Real {
        rms(&st.d).powi(2) + rms(&st.v).powi(2)
    }

    /// One substep on a periodic patch.
    fn substep(
        per: &Periodic,
        kind: LaplacianKind,
        st: &mut WaveState,
        dt: Real,
        p: &WaveParams,
        ht: &mut Vec<Real>,
        lap: &mut [Real],
    ) {
        per.tile(&st.h, ht);
        laplacian(kind, &per.pos, &per.normals, ht, &per.nbrs, lap);
        step(st, lap, dt, p);
    }

    /// `steps` free steps; the energy after each block of `every` steps (stops at overflow).
    fn run(
        per: &Periodic,
        kind: LaplacianKind,
        st: &mut WaveState,
        steps: usize,
        dt: Real,
        p: &WaveParams,
        every: usize,
    ) -> Vec<Real> {
        let (mut ht, mut lap) = (Vec::new(), vec![0.0; per.n]);
        let mut hist = Vec::new();
        for k in 0..steps {
            substep(per, kind, st, dt, p, &mut ht, &mut lap);
            if (k + 1) % every == 0 {
                hist.push(energy(st));
            }
            if max_abs(&st.h) >= 1e100 {
                hist.push(Real::INFINITY);
                break;
            }
        }
        hist
    }

    fn random_state(n: usize, seed: u64) -> WaveState {
        let mut rng = SplitMix64::new(seed);
        let mut st = WaveState::new(n);
        for x in &mut st.h {
            *x = rng.sym(1.0);
        }
        st.d = st.h.clone();
        st
    }

    #[test]
    fn a_profile_wave_travels_at_speed_c() {
        // Periodic jittered hex patch (λf = 1, jitter ±0.1), 64λf long and 8 rows wide,
        // radius 2λf, c = 1, dt = 0.4 (κ·λf/c). A right-moving Gaussian profile
        // h = exp(−(x − x0)²/2σ²), v = −c·∂h/∂x, σ = 4λf, is followed for 50 time units
        // (125 steps) and its crest located by the centroid of h² in a ±4σ window,
        // sampled every 25 steps; the speed is the least-squares slope. Expected error:
        // the dispersion of Eq. 2.15 for the profile's wavenumbers (kλf ≲ 1/σ = 0.25) is
        // O((kλf)²/12) ≈ 0.5% on the group velocity, symplectic Euler's is
        // O((c·k·dt)²/24) < 0.1%, and the jitter adds noise to the centroid. Measured:
        // see the assertion message; tolerance 2%.
        let (nx, ny) = (64, 8);
        let pts = hex_patch(nx, ny, 1.0, 0.1, 21);
        let (px, py) = (nx as Real, ny as Real * hex_row(1.0));
        let per = Periodic::new(&pts, px, py, 2.0);
        let (sigma, x0, c, dt) = (4.0, 16.0, 1.0, 0.4);
        let mut st = WaveState::new(per.n);
        for (i, p) in pts.iter().enumerate() {
            let u = p.x() - x0;
            let g = (-u * u / (2.0 * sigma * sigma)).exp();
            st.h[i] = g;
            st.d[i] = g;
            st.v[i] = c * u / (sigma * sigma) * g;
        }
        let p = free(c);
        let (mut ht, mut lap) = (Vec::new(), vec![0.0; per.n]);
        let (mut ts, mut xs) = (vec![], vec![]);
        for k in 0..=125 {
            if k % 25 == 0 {
                let t = k as Real * dt;
                let guess = x0 + c * t;
                let (mut num, mut den) = (0.0, 0.0);
                for (i, q) in pts.iter().enumerate() {
                    // Periodic offset from the expected crest, in (−px/2, px/2].
                    let mut u = q.x() - guess;
                    u -= px * (u / px).round();
                    if u.abs() < 4.0 * sigma {
                        num += st.h[i] * st.h[i] * u;
                        den += st.h[i] * st.h[i];
                    }
                }
                ts.push(t);
                xs.push(guess + num / den);
            }
            substep(
                &per,
                LaplacianKind::Affine,
                &mut st,
                dt,
                &p,
                &mut ht,
                &mut lap,
            );
        }
        let m = ts.len() as Real;
        let (tm, xm) = (ts.iter().sum::<Real>() / m, xs.iter().sum::<Real>() / m);
        let slope = ts
            .iter()
            .zip(&xs)
            .map(|(t, x)| (t - tm) * (x - xm))
            .sum::<Real>()
            / ts.iter().map(|t| (t - tm) * (t - tm)).sum::<Real>();
        let err = slope / c - 1.0;
        assert!(
            err.abs() < 0.02,
            "measured speed {slope} (relative error {err:+.4}), crests {xs:?}"
        );
        println!("wave speed relative error {err:+.5}");
    }

    #[test]
    fn nyquist_mode_is_stable_with_eq_2_15_and_blows_up_with_the_quadric_fit() {
        // Checkerboard h = ±0.01 on a periodic square lattice (λf = 1, jitter ±0.05),
        // radius 2λf, c·dt = 0.4λf, no damping, no clamps, 1000 steps (Figure 2.7). On the
        // perfect lattice the quadric fit over the 8 neighbours (without h_i) interpolates
        // the checkerboard by a bowl, 2h20 + 2h02 = +8/λf² (a positive eigenvalue), and the
        // mode grows by ≈ 2.3× per step; Eq. 2.15's eigenvalue is −5.05/λf².
        let n = 24;
        let pts = square_patch(n, n, 1.0, 0.05, 1);
        let per = Periodic::new(&pts, n as Real, n as Real, 2.0);
        let checker = |st: &mut WaveState| {
            for j in 0..n {
                for i in 0..n {
                    st.h[j * n + i] = if (i + j) % 2 == 0 { 0.01 } else { -0.01 };
                }
            }
            st.d = st.h.clone();
        };
        let p = free(1.0);
        let mut report = String::new();
        let (mut ht, mut lap) = (Vec::new(), vec![0.0; per.n]);
        for kind in [
            LaplacianKind::Affine,
            LaplacianKind::LaplaceBeltrami,
            LaplacianKind::Quadratic,
        ] {
            let mut st = WaveState::new(per.n);
            checker(&mut st);
            let mut worst: Real = 0.0;
            let mut steps = 0;
            while steps < 1000 && worst < 1e6 {
                substep(&per, kind, &mut st, 0.4, &p, &mut ht, &mut lap);
                worst = worst.max(max_abs(&st.d) / 0.01);
                steps += 1;
            }
            report += &format!("{kind:?}: max |d|/|d0| {worst:.3e} within {steps} steps; ");
            if kind == LaplacianKind::Quadratic {
                assert!(worst >= 1e6, "{report}");
            } else {
                // Measured 2.1: the mode is not an exact eigenvector of the jittered
                // lattice, so its energy moves into neighbouring modes and focuses.
                assert!(worst < 4.0, "{report}");
            }
        }
        println!("{report}");
    }

    #[test]
    fn cfl_bound_holds_with_margin_on_a_stressed_distribution() {
        // Jittered hex patch (±0.15λf: closest pairs ≈ 0.65λf, below the 0.67–0.75λf
        // deletion distance), random initial heights, 2000 steps at c·dt = κ·λf with a
        // little damping (γ = 0.01·c/λf, against the slow growth documented on
        // `WaveParams::damping`): bounded. The explosive limit measured on this patch is
        // c·dt ≈ 0.8λf (0.85λf at ±0.1 jitter); at 1.0λf it overflows within 400 steps.
        let pts = hex_patch(24, 24, 1.0, 0.15, 5);
        let per = Periodic::new(&pts, 24.0, 24.0 * hex_row(1.0), 2.0);
        let mut p = free(1.0);
        p.damping = 0.01;
        let mut st = random_state(per.n, 9);
        let e0 = energy(&st);
        let hist = run(
            &per,
            LaplacianKind::Affine,
            &mut st,
            2000,
            CFL_KAPPA,
            &p,
            500,
        );
        assert!(hist.iter().all(|e| *e < 3.0 * e0), "at κ: {hist:?}");
        let mut st = random_state(per.n, 9);
        let hist = run(&per, LaplacianKind::Affine, &mut st, 400, 1.0, &p, 400);
        assert!(hist.last().unwrap() > &1e6, "beyond the limit: {hist:?}");
    }

    #[test]
    fn undamped_growth_on_irregular_points_is_slow_and_damping_removes_it() {
        // Eq. 2.15 is not symmetric on irregular points: its affine-gradient term gives
        // complex eigenvalues, and symplectic Euler (whose two roots per mode multiply to 1)
        // then grows one of them. Measured energy growth, jitter ±0.1λf, c·dt = 0.4λf:
        // ×4.3, ×6.1, ×9.4, ×18, ×56 after 4000…20000 steps (±0.15λf: ×7e6); without the
        // gradient term the operator is similar to a symmetric one and stays bounded.
        // Here: 4000 steps, jitter ±0.15λf, undamped grows; γ = 0.01·c/λf decays.
        let pts = hex_patch(24, 24, 1.0, 0.15, 3);
        let per = Periodic::new(&pts, 24.0, 24.0 * hex_row(1.0), 2.0);
        let mut p = free(1.0);
        let mut st = random_state(per.n, 7);
        let e0 = energy(&st);
        let undamped = run(&per, LaplacianKind::Affine, &mut st, 4000, 0.4, &p, 4000)[0] / e0;
        p.damping = 0.01;
        let mut st = random_state(per.n, 7);
        let damped = run(&per, LaplacianKind::Affine, &mut st, 4000, 0.4, &p, 4000)[0] / e0;
        assert!(
            undamped > 5.0 && damped < 0.01,
            "undamped ×{undamped}, damped ×{damped}"
        );
        println!("energy ratio after 4000 steps: undamped {undamped:.3}, damped {damped:.3e}");
    }

    /// Frames of seeded waves on a static periodic patch with a high-curvature disc.
    fn seeded_run(p: &WaveParams, frames: usize) -> (Vec<Real>, Vec<Real>, WaveState, Vec<bool>) {
        let lf = 1.0;
        let (nx, ny) = (32, 32);
        let pts = hex_patch(nx, ny, lf, 0.1, 13);
        let per = Periodic::new(&pts, nx as Real, ny as Real * hex_row(lf), 2.0 * lf);
        let centre = V3::new(16.0, 14.0, 0.0);
        let inside: Vec<bool> = pts.iter().map(|q| (*q - centre).norm() < 5.0).collect();
        let curv: Vec<Real> = inside
            .iter()
            .map(|&b| if b { 1.2 * p.c_max } else { 0.0 })
            .collect();
        let frame_dt = 1.0 / 24.0;
        let n = substeps(frame_dt, p.speed, lf);
        let dt = frame_dt / n as Real;
        let mut st = WaveState::new(per.n);
        let (mut ht, mut lap) = (Vec::new(), vec![0.0; per.n]);
        let (mut e, mut dmax) = (Vec::new(), Vec::new());
        for f in 0..frames {
            let t0 = f as Real * frame_dt;
            seed(&mut st, &curv, t0, p);
            for k in 0..n {
                if k > 0 {
                    seed_oscillators(&mut st, t0 + k as Real * dt, p);
                }
                substep(
                    &per,
                    LaplacianKind::Affine,
                    &mut st,
                    dt,
                    p,
                    &mut ht,
                    &mut lap,
                );
            }
            e.push(rms(&st.d).powi(2) + rms(&st.v).powi(2) / (p.speed * p.seed_freq).powi(2));
            dmax.push(max_abs(&st.d));
        }
        (e, dmax, st, inside)
    }

    #[test]
    fn seeded_waves_stay_bounded_for_2000_frames() {
        // λf = 1, λc = λf/0.2356 (density 20), defaults: c = 8λf/s, 24 frames/s (one
        // substep), W = λf, A = W/2, γ = 0.1/s. A disc of curvature 1.2·c_max seeds; waves
        // leave its edge.
        let p = WaveParams::for_scales(1.0, 1.0 / 0.2356, 1.0);
        assert!(p.problems().is_empty());
        let (_, dmax, st, inside) = seeded_run(&p, 2000);
        assert!(dmax.iter().all(|&d| d <= p.max_amplitude), "clamp");
        let outside = (0..st.len())
            .filter(|&i| !inside[i])
            .fold(0.0, |m: Real, i| m.max(st.d[i].abs()));
        assert!(
            outside > 0.01 * p.max_amplitude,
            "waves propagated out: {outside}"
        );
        assert!(st.a.iter().zip(&inside).all(|(a, &b)| if b {
            *a == p.seed_max
        } else {
            *a == 0.0
        }));
        // Without the clamps, the damped affine operator reaches a steady state: the
        // energy of the last 500 frames does not exceed that of frames 1000–1500 by more
        // than 10% (measured ratio in the message).
        let mut q = p.clone();
        q.max_amplitude = Real::INFINITY;
        q.max_freq = Real::INFINITY;
        let (e, _, _, _) = seeded_run(&q, 2000);
        let peak = |r: std::ops::Range<usize>| e[r].iter().fold(0.0, |m: Real, &x| m.max(x));
        let ratio = peak(1500..2000) / peak(1000..1500);
        assert!(
            ratio < 1.1 && e.iter().all(|x| x.is_finite()),
            "ratio {ratio}"
        );
        println!(
            "seeded energy ratio late/mid {ratio:.4}, peak d {:.4}",
            peak(0..2000).sqrt()
        );
    }

    #[test]
    fn seeding_follows_the_curvature_thresholds() {
        let mut p = WaveParams::for_scales(1.0, 4.0, 1.0);
        p.octaves = 3;
        let (lo, hi) = (p.c_min, p.c_max);
        let mid = 0.5 * (lo + hi);
        let curv = [
            0.0,
            0.5 * lo,
            lo,
            mid - 0.01 * (hi - lo),
            mid,
            mid + 0.01 * (hi - lo),
            hi,
            2.0 * hi,
            -2.0 * hi,
            -0.5 * lo,
        ];
        let n = curv.len();
        // From rest: no seeding at or below c_min (nor anywhere below the midpoint).
        let mut st = WaveState::new(n);
        seed(&mut st, &curv, 0.3, &p);
        for i in 0..n {
            let ramp = 2.0 * smoothstep(curv[i].abs(), lo, hi) - 1.0;
            assert_eq!(st.a[i], (ramp * p.seed_step).max(0.0), "point {i}");
        }
        assert!(st.a[..5].iter().all(|&a| a == 0.0) && st.s[..3].iter().all(|&s| s == 0.0));
        assert!(st.a[5] > 0.0 && st.a[7] == p.seed_step && st.a[8] == p.seed_step);
        // From half amplitude: decay below the midpoint, growth above, none at it, by
        // exactly Δa beyond the thresholds.
        let mut st = WaveState::new(n);
        st.a.iter_mut().for_each(|a| *a = 0.5 * p.seed_max);
        st.d.iter_mut().for_each(|d| *d = 0.1);
        let t = 0.7;
        seed(&mut st, &curv, t, &p);
        let a0 = 0.5 * p.seed_max;
        assert_eq!(st.a[0], a0 - p.seed_step);
        assert_eq!(st.a[2], a0 - p.seed_step);
        assert!(st.a[3] < a0 && st.a[5] > a0);
        assert!((st.a[4] - a0).abs() < 1e-15);
        assert_eq!(st.a[6], a0 + p.seed_step);
        assert_eq!(st.a[8], a0 + p.seed_step);
        let w = p.speed * p.seed_freq * t;
        let osc = w.cos() + 0.5 * (2.0 * w).cos() + 0.25 * (4.0 * w).cos();
        assert!((oscillator(t, &p) - osc).abs() < 1e-15);
        for i in 0..n {
            assert!(
                (st.s[i] - st.a[i] * osc).abs() < 1e-15 && (st.h[i] - 0.1 - st.s[i]).abs() < 1e-15
            );
        }
        // Long run: amplitudes settle at 0 below the midpoint and A above it (next to the
        // midpoint the ramp is only ±0.03·Δa per call).
        for _ in 0..2000 {
            seed(&mut st, &curv, t, &p);
        }
        for i in 0..n {
            let want = match i {
                4 => a0,
                5..=8 => p.seed_max,
                _ => 0.0,
            };
            assert!((st.a[i] - want).abs() < 1e-12, "point {i}: {}", st.a[i]);
        }
    }

    #[test]
    fn laplace_beltrami_and_flat_waves_agree_on_a_sphere() {
        // Unit sphere, N = 3000 Fibonacci points (λf ≈ 0.067), radius 2λf, a Gaussian bump
        // (σ = 0.15) at rest, c = 1, c·dt = 0.4λf, 1000 steps, no damping (Figure 2.6; the
        // thesis reports a 1.4% maximum height difference). With exact normals the metric
        // term vanishes up to the fit noise of the slopes f10, f01. With normals tilted at
        // random (each tangent component uniform in ±τ, the misalignment of computed
        // normals) the flat operator errs to first order in the tilt and the metric term
        // is meant to remove that error: both are compared with the run on exact normals.
        // Measured values in the message; bounds: LB vs flat < 5% at τ = 1°, and LB closer
        // to the exact-normal run than flat at τ = 1° and 3°.
        let n = 3000;
        let pts = fibonacci_sphere(n, 1.0);
        let lf = (4.0 * std::f64::consts::PI / n as Real / 0.866).sqrt();
        let nb = surface_weights(&Grid::build(&pts, 2.0 * lf), 2.0 * lf);
        let exact: Vec<V3> = pts.iter().map(|q| q.normalized()).collect();
        let tilted = |deg: Real| -> Vec<V3> {
            let mut rng = SplitMix64::new(17);
            let tau = deg.to_radians();
            exact
                .iter()
                .map(|&m| {
                    let (t1, t2) = m.tangent_frame();
                    (m + t1 * rng.sym(tau) + t2 * rng.sym(tau)).normalized()
                })
                .collect()
        };
        let top = V3::new(0.3, 0.2, 0.93).normalized();
        let dt = 0.4 * lf;
        let p = free(1.0);
        let wave = |kind: LaplacianKind, normals: &[V3]| -> Vec<Real> {
            let mut st = WaveState::new(n);
            for (i, q) in pts.iter().enumerate() {
                st.h[i] = (-(*q - top).norm2() / (2.0 * 0.15 * 0.15)).exp();
            }
            st.d = st.h.clone();
            let mut lap = vec![0.0; n];
            for _ in 0..1000 {
                laplacian(kind, &pts, normals, &st.h, &nb, &mut lap);
                step(&mut st, &lap, dt, &p);
            }
            st.d
        };
        let rel = |a: &[Real], b: &[Real]| {
            (0..n).fold(0.0, |m: Real, i| m.max((a[i] - b[i]).abs())) / max_abs(b)
        };
        let reference = wave(LaplacianKind::Affine, &exact);
        let lb_exact = wave(LaplacianKind::LaplaceBeltrami, &exact);
        let mut report = format!(
            "exact normals: LB vs flat {:.2e}; ",
            rel(&lb_exact, &reference)
        );
        assert!(rel(&lb_exact, &reference) < 0.01, "{report}");
        for deg in [1.0, 3.0] {
            let nt = tilted(deg);
            let flat = wave(LaplacianKind::Affine, &nt);
            let lb = wave(LaplacianKind::LaplaceBeltrami, &nt);
            let (d, ef, el) = (
                rel(&lb, &flat),
                rel(&flat, &reference),
                rel(&lb, &reference),
            );
            report += &format!(
                "tilt {deg}°: LB vs flat {d:.4}, flat vs exact-normal run {ef:.4}, LB vs it {el:.4}; "
            );
            assert!(el < ef, "{report}");
            if deg == 1.0 {
                assert!(d < 0.05, "{report}");
            }
        }
        println!("{report}");
    }

    #[test]
    fn state_follows_point_insertion_and_deletion() {
        let mut st = WaveState::new(3);
        for (k, f) in st.fields_mut().into_iter().enumerate() {
            for (i, x) in f.iter_mut().enumerate() {
                *x = (10 * k + i) as Real;
            }
        }
        let orig = st.clone();
        st.retain(&[true, false, true]);
        assert_eq!(st.h, vec![0.0, 2.0]);
        assert_eq!(st.s, vec![40.0, 42.0]);
        st.extend(2);
        assert_eq!(st.len(), 4);
        assert_eq!(st.v, vec![10.0, 12.0, 0.0, 0.0]);
        let r = orig.remap(&[Some(2), None, Some(0)]);
        assert_eq!(r.d, vec![22.0, 0.0, 20.0]);
        assert_eq!(r.a, vec![32.0, 0.0, 30.0]);
        assert!(WaveState::new(0).is_empty());
    }

    #[test]
    fn substeps_respect_the_cfl_bound() {
        assert_eq!(substeps(1.0 / 24.0, 8.0, 1.0), 1);
        assert_eq!(substeps(1.0 / 24.0, 40.0, 1.0), 4);
        for (dt, c, lf) in [(0.1, 3.0, 0.05), (1.0 / 30.0, 1.0, 0.01)] {
            let n = substeps(dt, c, lf);
            assert!(c * dt / n as Real <= CFL_KAPPA * lf * (1.0 + 1e-12));
            assert!(c * dt / (n - 1).max(1) as Real > CFL_KAPPA * lf || n == 1);
        }
        assert_eq!(substeps(1.0, 0.0, 1.0), 1);
        assert_eq!(substeps(1.0, Real::NAN, 1.0), 1);
        assert_eq!(substeps(1.0, 1.0, 0.0), usize::MAX);
    }

    #[test]
    fn parameter_problems_are_listed() {
        let mut p = WaveParams::for_scales(0.1, 0.4, 1.0);
        assert!(p.problems().is_empty(), "{:?}", p.problems());
        assert!((p.c_max - 0.06).abs() < 1e-12 && (p.c_min - 0.4 * 0.0771413).abs() < 1e-7);
        p.speed = -1.0;
        p.c_min = 1.0;
        p.damping = Real::NAN;
        assert_eq!(p.problems().len(), 3);
    }
}
