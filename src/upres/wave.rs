//! Wave seeding and evolution, thesis §2.4.2–2.4.3, Algorithm 2.2 and Eq. 2.14.
//! (Interim version; the full module with its tests replaces it.)

use crate::math::Real;

/// Wave parameters (lengths in input units, time in frames).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct WaveParams {
    pub speed: Real,
    pub damping: Real,
    pub seed_freq: Real,
    pub octaves: usize,
    pub max_amplitude: Real,
    pub max_freq: Real,
    pub seed_step: Real,
    pub seed_max: Real,
    pub c_min: Real,
    pub c_max: Real,
}

/// Per-point wave state.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct WaveState {
    pub h: Vec<Real>,
    pub v: Vec<Real>,
    pub d: Vec<Real>,
    pub a: Vec<Real>,
    pub s: Vec<Real>,
}

fn smoothstep(x: Real, e0: Real, e1: Real) -> Real {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

impl WaveState {
    pub const FIELD_NAMES: [&'static str; 5] = ["h", "v", "d", "a", "s"];

    pub fn len(&self) -> usize {
        self.d.len()
    }

    pub fn is_empty(&self) -> bool {
        self.d.is_empty()
    }

    pub fn fields(&self) -> [(&'static str, &[Real]); 5] {
        [
            ("h", &self.h),
            ("v", &self.v),
            ("d", &self.d),
            ("a", &self.a),
            ("s", &self.s),
        ]
    }

    pub fn set_field(&mut self, k: &str, v: Vec<Real>) {
        match k {
            "h" => self.h = v,
            "v" => self.v = v,
            "d" => self.d = v,
            "a" => self.a = v,
            _ => self.s = v,
        }
    }

    /// State after maintenance: `ancestry[k]` is the old point new point k descends from.
    /// An empty state (first frame) becomes zeros.
    pub fn remapped(&self, ancestry: &[u32]) -> Self {
        let m = |v: &[Real]| -> Vec<Real> {
            if v.is_empty() {
                vec![0.0; ancestry.len()]
            } else {
                ancestry.iter().map(|&i| v[i as usize]).collect()
            }
        };
        WaveState {
            h: m(&self.h),
            v: m(&self.v),
            d: m(&self.d),
            a: m(&self.a),
            s: m(&self.s),
        }
    }
}

/// Lines 1–7 of Algorithm 2.2.
pub fn seed(w: &mut WaveState, curvature: &[Real], t: Real, p: &WaveParams) {
    for i in 0..w.len() {
        let a_tmp = 2.0 * smoothstep(curvature[i].abs(), p.c_min, p.c_max) - 1.0;
        w.a[i] = (w.a[i] + a_tmp * p.seed_step).clamp(0.0, p.seed_max);
        let mut s = 0.0;
        let mut f = p.seed_freq;
        let mut a = w.a[i];
        for _ in 0..p.octaves.max(1) {
            s += a * (t * p.speed * f).cos();
            f *= 2.0;
            a *= 0.5;
        }
        w.s[i] = s;
        w.h[i] = w.d[i] + s;
    }
}

/// Lines 8–10 of Algorithm 2.2 (symplectic Euler), with damping `v ← v(1 − damping·dt)`.
pub fn step(w: &mut WaveState, lap_h: &[Real], dt: Real, p: &WaveParams) {
    let c2 = p.speed * p.speed;
    let vmax = p.max_amplitude * p.max_freq;
    for i in 0..w.len() {
        w.v[i] = (w.v[i] + c2 * dt * lap_h[i]) * (1.0 - p.damping * dt);
        w.h[i] += dt * w.v[i];
        w.d[i] = (w.h[i] - w.s[i]).clamp(-p.max_amplitude, p.max_amplitude);
        w.v[i] = w.v[i].clamp(-vmax, vmax);
    }
}

/// Sub-steps per frame so that c·Δt ≤ 0.5·λf.
pub fn substeps(frame_dt: Real, speed: Real, lambda_f: Real) -> usize {
    ((speed * frame_dt) / (0.5 * lambda_f)).ceil().max(1.0) as usize
}
