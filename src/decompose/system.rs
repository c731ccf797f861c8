//! The normal equations in image form, §4.3.1–4.3.2, Eqs. 4.3–4.7
//! (and the blur-gradient system of Eq. 4.15, built from the same machinery).
//!
//! A system is a list of *rows*: each row is one focal slice (or one blur-gradient
//! difference) with a kernel per display, a weight and a target image `b`. Then
//! `C̄_ij = Σ_rows w·K_i ∗ K_j` and `r̄_i = Σ_rows w·K_i ∗ b` (the normal-equation
//! right-hand side Kᵀb; the extracted Eq. 4.6 garbles it). Two domains:
//!
//! * `Padded` (the paper's §4.3.2 model): `x` lives on the `w × h` image and is zero
//!   outside; targets are given on the image plus a black band of `pad ≥` every
//!   kernel radius. The objective `½‖Kx − b‖²` is then an exact *linear* convolution
//!   problem, evaluated directly or on a torus of size `≥ w + 2·pad` (no wrap-around).
//! * `Periodic` (the Narain et al. baseline and ADMM): `x` lives on the whole torus.

use super::conv::conv_accumulate;
use super::kernels::Kernel;
use crate::fft2::{good_size, Fft2, OperatorWork, C64};
use crate::math::{det_sum, Real};
use crate::raster::Plane;
use rayon::prelude::*;
use std::sync::Arc;

/// How convolutions by `C̄` are evaluated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    Direct,
    Fft,
}

/// One row block of `K` (Eq. 4.1): a kernel per display, a weight, a target.
pub struct Row<'a> {
    pub weight: Real,
    pub kernels: Vec<Kernel>,
    pub target: &'a Plane,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Domain {
    /// `x` on `width × height`, zero outside; targets on the padded grid with `pad`.
    Padded { pad: usize },
    /// `x` on the whole torus (`width × height` is the torus); targets torus-sized.
    Periodic,
}

struct FftData {
    plan: Arc<Fft2>,
    /// `−Ĉ_ij(ω)` (real: kernels are symmetric), packed per frequency:
    /// `neg_c[k·d² + i·d + j]`.
    neg_c: Arc<Vec<Real>>,
    /// Effective kernel spectra per input image and display, for right-hand sides.
    in_spec: Arc<Vec<Vec<Vec<Real>>>>,
    r_spec: Vec<Vec<C64>>,
}

/// Precomputed `C̄`, `r̄`, `λ` for one geometry and one set of targets.
pub struct NormalSystem {
    pub displays: usize,
    pub width: usize,
    pub height: usize,
    pub domain: Domain,
    pub backend: Backend,
    /// `λ_d`: the centre value of `C̄_dd` (§4.3.3).
    pub lambda: Vec<Real>,
    /// Sum of row weights times the squared kernel masses, `M_ij = Σ w‖K_i‖₁‖K_j‖₁`,
    /// which bounds `|Ĉ_ij(ω)|` at every frequency (equal at ω = 0 for non-negative kernels).
    pub mass: Vec<Real>,
    /// `r̄_d` on the x-domain.
    pub r: Vec<Plane>,
    /// `½ Σ w‖b‖²`, so that the objective is `½xᵀC̄x − xᵀr̄ + half_bb`.
    pub half_bb: Real,
    /// Spatial `C̄_ij` (direct backend only).
    c_direct: Arc<Vec<Kernel>>,
    /// How each row's target is made from the input images: `(input, coefficient)`.
    map: Arc<Vec<Vec<(usize, Real)>>>,
    row_weights: Vec<Real>,
    /// Effective kernels per input image and display: `Σ_rows w·coef·K_row,d`, so that
    /// `r̄_d = Σ_inputs K^in_{i,d} ∗ input_i` needs one transform per input.
    input_kernels: Arc<Vec<Vec<Kernel>>>,
    fft: Option<FftData>,
}

/// `(plan, −Ĉ packed per frequency, r̂_d)` of an FFT-backed system.
pub type Spectra<'a> = (&'a Fft2, &'a [Real], &'a [Vec<C64>]);

/// Reusable buffers for [`NormalSystem::residual`].
#[derive(Default)]
pub struct Workspace {
    op: OperatorWork,
}

/// A periodic system on an `mw × mh` torus with one row per focal slice of `geom`,
/// the targets made torus-sized by `extend` (the Narain baseline and ADMM).
pub fn periodic_focal_system(
    geom: &super::geometry::Geometry,
    stack: &[Plane],
    mw: usize,
    mh: usize,
    extend: impl Fn(&Plane, usize, usize) -> Plane,
) -> NormalSystem {
    let targets: Vec<Plane> = stack.iter().map(|b| extend(b, mw, mh)).collect();
    let rows: Vec<Row> = geom
        .focal
        .iter()
        .zip(&targets)
        .map(|(&f, t)| Row {
            weight: 1.0,
            kernels: geom.kernels_at(f),
            target: t,
        })
        .collect();
    NormalSystem::new(&rows, mw, mh, Domain::Periodic, Backend::Fft)
}

/// Retarget a periodic system to a new stack, extending it the same way.
pub fn retarget_periodic(
    sys: &NormalSystem,
    stack: &[Plane],
    extend: impl Fn(&Plane, usize, usize) -> Plane,
) -> NormalSystem {
    let targets: Vec<Plane> = stack
        .iter()
        .map(|b| extend(b, sys.width, sys.height))
        .collect();
    let refs: Vec<&Plane> = targets.iter().collect();
    sys.retarget(&refs)
}

/// Torus size for a padded problem: big enough that neither `C̄ ⋆ x` nor `K ⋆ b` wraps
/// onto the image.
pub fn torus_size(width: usize, height: usize, pad: usize) -> (usize, usize) {
    (good_size(width + 2 * pad), good_size(height + 2 * pad))
}

/// Estimated cost (arbitrary units ≈ multiply-adds) of one `C̄x` by each backend.
pub fn cost_estimate(
    displays: usize,
    width: usize,
    height: usize,
    c_radius: usize,
    pad: usize,
) -> (f64, f64) {
    let taps = ((2 * c_radius + 1) * (2 * c_radius + 1)) as f64;
    // Disks fill π/4 of their square; C̄ kernels are smooth and fully populated.
    let direct = (displays * displays) as f64 * (width * height) as f64 * taps;
    let (mw, mh) = torus_size(width, height, pad);
    let n = (mw * mh) as f64;
    let fft = 2.0 * displays as f64 * 2.5 * n * n.log2() + (displays * displays) as f64 * n;
    (direct, fft)
}

impl NormalSystem {
    /// Build the system. `rows` must all have one kernel per display.
    pub fn new(
        rows: &[Row<'_>],
        width: usize,
        height: usize,
        domain: Domain,
        backend: Backend,
    ) -> Self {
        let map = (0..rows.len()).map(|i| vec![(i, 1.0)]).collect();
        let targets: Vec<&Plane> = rows.iter().map(|r| r.target).collect();
        let rows: Vec<(Real, Vec<Kernel>)> =
            rows.iter().map(|r| (r.weight, r.kernels.clone())).collect();
        Self::new_mapped(&rows, map, &targets, width, height, domain, backend)
    }

    /// Build a system whose row targets are linear combinations of input images:
    /// row `k`'s target is `Σ_(i, c) ∈ map[k] c·inputs[i]` (e.g. the blur-gradient rows
    /// `b_{f+1} − b_f` of Eq. 4.14). Right-hand sides then cost one transform per input.
    pub fn new_mapped(
        rows: &[(Real, Vec<Kernel>)],
        map: Vec<Vec<(usize, Real)>>,
        inputs: &[&Plane],
        width: usize,
        height: usize,
        domain: Domain,
        backend: Backend,
    ) -> Self {
        assert_eq!(rows.len(), map.len());
        let d = rows[0].1.len();
        let rows: Vec<Row<'_>> = rows
            .iter()
            .map(|(w, k)| Row {
                weight: *w,
                kernels: k.clone(),
                target: inputs[0],
            })
            .collect();
        let rows = &rows[..];
        let mut input_kernels: Vec<Vec<Kernel>> = (0..inputs.len())
            .map(|_| {
                (0..d)
                    .map(|_| Kernel {
                        radius: 0,
                        data: vec![0.0],
                    })
                    .collect()
            })
            .collect();
        for (row, m) in rows.iter().zip(&map) {
            for &(i, c) in m {
                for dd in 0..d {
                    input_kernels[i][dd] =
                        input_kernels[i][dd].combine(1.0, &row.kernels[dd], row.weight * c);
                }
            }
        }
        let mut lambda = vec![0.0; d];
        let mut mass = vec![0.0; d * d];
        for row in rows {
            debug_assert_eq!(row.kernels.len(), d);
            for i in 0..d {
                lambda[i] += row.weight * row.kernels[i].energy();
                let mi: Real = row.kernels[i].data.iter().map(|v| v.abs()).sum();
                for j in 0..d {
                    let mj: Real = row.kernels[j].data.iter().map(|v| v.abs()).sum();
                    mass[i * d + j] += row.weight * mi * mj;
                }
            }
        }
        let mut sys = NormalSystem {
            displays: d,
            width,
            height,
            domain,
            backend,
            lambda,
            mass,
            r: Vec::new(),
            half_bb: 0.0,
            c_direct: Arc::new(Vec::new()),
            map: Arc::new(map),
            row_weights: rows.iter().map(|r| r.weight).collect(),
            input_kernels: Arc::new(input_kernels),
            fft: None,
        };
        match backend {
            Backend::Direct => {
                assert!(
                    matches!(domain, Domain::Padded { .. }),
                    "periodic systems need the FFT backend"
                );
                let mut c: Vec<Kernel> = Vec::with_capacity(d * d);
                for i in 0..d {
                    for j in 0..d {
                        if j < i {
                            let k = c[j * d + i].clone();
                            c.push(k);
                            continue;
                        }
                        let mut acc = Kernel {
                            radius: 0,
                            data: vec![0.0],
                        };
                        for row in rows {
                            let kk = row.kernels[i].convolve(&row.kernels[j]);
                            acc = acc.combine(1.0, &kk, row.weight);
                        }
                        c.push(acc);
                    }
                }
                sys.c_direct = Arc::new(c);
            }
            Backend::Fft => {
                let (mw, mh) = match domain {
                    Domain::Padded { pad } => torus_size(width, height, pad),
                    Domain::Periodic => (width, height),
                };
                let plan = Fft2::new(mw, mh);
                let n = plan.spectrum_len();
                let k_spec: Vec<Vec<Vec<Real>>> = rows
                    .iter()
                    .map(|row| {
                        row.kernels
                            .iter()
                            .map(|k| plan.kernel_spectrum(k))
                            .collect()
                    })
                    .collect();
                let mut neg_c = vec![0.0; n * d * d];
                let weights: Vec<Real> = rows.iter().map(|r| r.weight).collect();
                neg_c.par_chunks_mut(d * d).enumerate().for_each(|(k, m)| {
                    for i in 0..d {
                        for j in i..d {
                            let mut acc = 0.0;
                            for (w, ks) in weights.iter().zip(&k_spec) {
                                acc += w * ks[i][k] * ks[j][k];
                            }
                            m[i * d + j] = -acc;
                            m[j * d + i] = -acc;
                        }
                    }
                });
                let in_spec: Vec<Vec<Vec<Real>>> = sys
                    .input_kernels
                    .iter()
                    .map(|ks| ks.iter().map(|k| plan.kernel_spectrum(k)).collect())
                    .collect();
                sys.fft = Some(FftData {
                    plan: Arc::new(plan),
                    neg_c: Arc::new(neg_c),
                    in_spec: Arc::new(in_spec),
                    r_spec: Vec::new(),
                });
            }
        }
        sys.set_targets(inputs);
        sys
    }

    /// The same operator `C̄` with new input images (one per row for [`new`](Self::new),
    /// the inputs of the map for [`new_mapped`](Self::new_mapped)): only `r̄` and
    /// `½‖b‖²` are recomputed. Used per colour channel.
    pub fn retarget(&self, targets: &[&Plane]) -> NormalSystem {
        self.retarget_with(targets, None)
    }

    /// Spectra of input images on this system's torus (FFT backend), to share between
    /// systems with the same torus and inputs (the plain and blur-gradient systems).
    pub fn input_spectra(&self, inputs: &[&Plane]) -> Option<Vec<Vec<C64>>> {
        let (tx, ty) = match self.domain {
            Domain::Padded { pad } => (pad, pad),
            Domain::Periodic => (0, 0),
        };
        self.fft.as_ref().map(|f| {
            inputs
                .iter()
                .map(|t| {
                    let mut spec = f.plan.zero_spectrum();
                    f.plan.forward(t, tx as isize, ty as isize, &mut spec);
                    spec
                })
                .collect()
        })
    }

    /// [`retarget`](Self::retarget) with the inputs' spectra already computed
    /// (from [`input_spectra`](Self::input_spectra) of a system on the same torus).
    pub fn retarget_with(&self, targets: &[&Plane], spectra: Option<&[Vec<C64>]>) -> NormalSystem {
        let mut sys = NormalSystem {
            displays: self.displays,
            width: self.width,
            height: self.height,
            domain: self.domain,
            backend: self.backend,
            lambda: self.lambda.clone(),
            mass: self.mass.clone(),
            r: Vec::new(),
            half_bb: 0.0,
            c_direct: self.c_direct.clone(),
            map: self.map.clone(),
            row_weights: self.row_weights.clone(),
            input_kernels: self.input_kernels.clone(),
            fft: self.fft.as_ref().map(|f| FftData {
                plan: f.plan.clone(),
                neg_c: f.neg_c.clone(),
                in_spec: f.in_spec.clone(),
                r_spec: Vec::new(),
            }),
        };
        sys.set_targets_with(targets, spectra);
        sys
    }

    fn set_targets(&mut self, inputs: &[&Plane]) {
        self.set_targets_with(inputs, None)
    }

    fn set_targets_with(&mut self, inputs: &[&Plane], spectra: Option<&[Vec<C64>]>) {
        assert_eq!(inputs.len(), self.input_kernels.len());
        let d = self.displays;
        let (width, height) = (self.width, self.height);
        let (tx, ty) = match self.domain {
            Domain::Padded { pad } => (pad, pad),
            Domain::Periodic => (0, 0),
        };
        // ½ Σ_rows w‖target‖², each target formed from its inputs.
        self.half_bb = self
            .map
            .iter()
            .zip(&self.row_weights)
            .map(|(m, w)| {
                let n = inputs[0].len();
                0.5 * w
                    * det_sum(n, |k| {
                        let v: Real = m.iter().map(|&(i, c)| c * inputs[i].data[k]).sum();
                        v * v
                    })
            })
            .sum();
        match &mut self.fft {
            None => {
                let ik = &self.input_kernels;
                self.r = (0..d)
                    .map(|dd| {
                        let mut out = Plane::zeros(width, height);
                        for (t, ks) in inputs.iter().zip(ik.iter()) {
                            conv_accumulate(t, tx, ty, &ks[dd], 1.0, &mut out);
                        }
                        out
                    })
                    .collect();
            }
            Some(f) => {
                let plan = &f.plan;
                let mut r_spec = vec![plan.zero_spectrum(); d];
                let mut b_spec = plan.zero_spectrum();
                for (i, (t, ks)) in inputs.iter().zip(f.in_spec.iter()).enumerate() {
                    let b_spec: &[C64] = match spectra {
                        Some(s) => &s[i],
                        None => {
                            plan.forward(t, tx as isize, ty as isize, &mut b_spec);
                            &b_spec
                        }
                    };
                    r_spec.par_iter_mut().enumerate().for_each(|(dd, rs)| {
                        for ((a, b), k) in rs.iter_mut().zip(b_spec.iter()).zip(ks[dd].iter()) {
                            *a += b * k;
                        }
                    });
                }
                // r̄ on the domain (for the objective). The torus spectrum is used as is:
                // residuals are only read on the domain, where it is exact.
                self.r = r_spec
                    .iter()
                    .map(|s| {
                        let mut tmp = s.clone();
                        let mut out = Plane::zeros(width, height);
                        plan.inverse(&mut tmp, &mut out, 0, 0);
                        out
                    })
                    .collect();
                f.r_spec = r_spec;
            }
        }
    }

    /// `ρ(Λ⁻¹M)`: an upper bound on the spectral radius of `Λ⁻¹C̄` (Appendix 4.8).
    /// For non-negative, unit-sum kernels it equals `Σ_d F/λ_d` exactly.
    pub fn rho_bound(&self) -> Real {
        self.perron_root(|i| 1.0 / self.lambda[i])
    }

    /// Largest eigenvalue bound of `C̄` itself (Lipschitz constant of the gradient).
    pub fn lipschitz_bound(&self) -> Real {
        self.perron_root(|_| 1.0)
    }

    /// Perron root of the non-negative matrix `diag(s)·M` by power iteration.
    fn perron_root(&self, s: impl Fn(usize) -> Real) -> Real {
        let d = self.displays;
        let mut v = vec![1.0; d];
        let mut root = 0.0;
        for _ in 0..200 {
            let w: Vec<Real> = (0..d)
                .map(|i| s(i) * (0..d).map(|j| self.mass[i * d + j] * v[j]).sum::<Real>())
                .collect();
            root = w.iter().cloned().fold(0.0, Real::max);
            v = w.iter().map(|x| x / root).collect();
        }
        root
    }

    /// The FFT plan, `−Ĉ(ω)` packed per frequency (`d²` reals each) and `r̂_d`
    /// (FFT backend only), for spectral solvers.
    pub fn spectra(&self) -> Option<Spectra<'_>> {
        self.fft
            .as_ref()
            .map(|f| (&*f.plan, f.neg_c.as_slice(), f.r_spec.as_slice()))
    }

    pub fn torus(&self) -> Option<(usize, usize)> {
        self.fft.as_ref().map(|f| (f.plan.mw, f.plan.mh))
    }

    /// `out = r̄ − C̄x` (the negative gradient of the objective).
    pub fn residual(&self, x: &[Plane], out: &mut [Plane], ws: &mut Workspace) {
        let d = self.displays;
        match &self.fft {
            None => {
                for i in 0..d {
                    out[i].data.copy_from_slice(&self.r[i].data);
                    for j in 0..d {
                        conv_accumulate(&x[j], 0, 0, &self.c_direct[i * d + j], -1.0, &mut out[i]);
                    }
                }
            }
            Some(f) => {
                let xr: Vec<&Plane> = x.iter().collect();
                f.plan
                    .apply_operator(&xr, &f.neg_c, Some(&f.r_spec), out, &mut ws.op);
            }
        }
    }

    /// `C̄x` (for tests and diagnostics).
    pub fn apply(&self, x: &[Plane]) -> Vec<Plane> {
        let zero: Vec<Plane> = x.iter().map(|p| Plane::zeros(p.width, p.height)).collect();
        let mut g = zero.clone();
        let mut ws = Workspace::default();
        self.residual(x, &mut g, &mut ws);
        g.iter()
            .zip(&self.r)
            .map(|(g, r)| Plane {
                data: r.data.iter().zip(&g.data).map(|(a, b)| a - b).collect(),
                ..g.clone()
            })
            .collect()
    }

    /// `½‖Kx − b‖²` from `x` and `g = r̄ − C̄x`: `½xᵀC̄x − xᵀr̄ + ½‖b‖² = −½xᵀr̄ − ½xᵀg + ½‖b‖²`.
    pub fn objective(&self, x: &[Plane], g: &[Plane]) -> Real {
        let mut s = self.half_bb;
        for i in 0..self.displays {
            let (xi, ri, gi) = (&x[i].data, &self.r[i].data, &g[i].data);
            s -= 0.5 * det_sum(xi.len(), |k| xi[k] * (ri[k] + gi[k]));
        }
        s
    }
}
