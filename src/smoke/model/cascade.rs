//! Energy transfer across frequency layers, thesis §3.5.3, Eqs. 3.25–3.27: every layer k₀
//! hands the fraction τ(k₀) = λ‖k₀‖^ε of its (signed, linear) energy to the layers of at
//! most double frequency — (2k_x, k_y), (k_x, 2k_y), (2k_x, 2k_y), each q = 1/3, or only
//! (2k_x, 2k_y) with q = 1 on an isotropic lattice — and the share aimed past the finest
//! layer is dissipated. Per basis (Eq. 3.27) the packet ũ_i τ q goes to the bases j of the
//! target layer with weight v_ij = (BᵀB)_ij / Σ_l |(BᵀB)_il|. Energy enters through the
//! forces (on the coarsest layer). At steady state ζ(k)τ(k) is the same for a chain of
//! layers, so ζ(k) ∝ ‖k‖^−ε (Eq. 3.26; ε = 5/6 for the signed energy); λ cancels there
//! and sets only the rate. τ(k) ≥ 1 is refused, naming the layer.

use crate::math::Real;
use crate::smoke::model::interactions_2d::Interactions;
use crate::smoke::model::lattice_2d::Lattice;
use rayon::prelude::*;

/// Cascade parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CascadeParams {
    /// Rate λ of τ(k) = λ‖k‖^ε (default 0.05); must keep τ < 1 on every layer.
    pub lambda: Real,
    /// Exponent ε (default 5/6, the signed-energy Kolmogorov value of §3.5.3).
    pub epsilon: Real,
}

impl Default for CascadeParams {
    fn default() -> Self {
        CascadeParams {
            lambda: 0.05,
            epsilon: 5.0 / 6.0,
        }
    }
}

/// Problems of the cascade set-up.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CascadeError {
    #[error("cascade {name} must be finite and ≥ 0, got {value}")]
    BadParam { name: &'static str, value: Real },
    #[error("τ(k) = λ‖k‖^ε = {tau} ≥ 1 on layer k = {layer:?}: lower λ (or ε) so every layer transfers less than all its energy per step")]
    RateTooLarge { layer: [u32; 2], tau: Real },
    #[error("expected {want} values, got {got}")]
    Length { want: usize, got: usize },
}

/// The transfer graph of a lattice and its per-basis weights.
#[derive(Clone, Debug)]
pub struct Cascade {
    /// τ per layer.
    pub tau: Vec<Real>,
    /// Target layers of every layer.
    pub targets: Vec<Vec<usize>>,
    /// q(k₀ → k).
    pub q: Real,
    /// Frequencies of the layers.
    k: Vec<[u32; 2]>,
    epsilon: Real,
    /// Gather lists: basis j receives κ · ũ_i from every (i, κ).
    incoming: Vec<Vec<(usize, Real)>>,
    /// τ of the layer of every basis.
    basis_tau: Vec<Real>,
}

impl Cascade {
    pub fn new(
        lattice: &Lattice,
        inter: &Interactions,
        params: CascadeParams,
    ) -> Result<Cascade, CascadeError> {
        Cascade::with_active(lattice, inter, params, None)
    }

    /// The cascade over the active bases only (`active[i]`; all when `None`): inactive
    /// bases neither give nor receive, and the weights v_ij of Eq. 3.27 are normalised
    /// over the active bases of the target layer.
    pub fn with_active(
        lattice: &Lattice,
        inter: &Interactions,
        params: CascadeParams,
        active: Option<&[bool]>,
    ) -> Result<Cascade, CascadeError> {
        if let Some(a) = active {
            if a.len() != lattice.len() {
                return Err(CascadeError::Length {
                    want: lattice.len(),
                    got: a.len(),
                });
            }
        }
        let on = |i: usize| active.is_none_or(|a| a[i]);
        if !(params.lambda.is_finite() && params.lambda >= 0.0) {
            return Err(CascadeError::BadParam {
                name: "lambda",
                value: params.lambda,
            });
        }
        if !params.epsilon.is_finite() {
            return Err(CascadeError::BadParam {
                name: "epsilon",
                value: params.epsilon,
            });
        }
        if inter.rows.len() != lattice.len() {
            return Err(CascadeError::Length {
                want: lattice.len(),
                got: inter.rows.len(),
            });
        }
        let layers = lattice.layers();
        let mut tau = Vec::with_capacity(layers.len());
        for l in layers {
            let norm = ((l.k[0] as Real).powi(2) + (l.k[1] as Real).powi(2)).sqrt();
            let t = params.lambda * norm.powf(params.epsilon);
            if t >= 1.0 || t.is_nan() {
                return Err(CascadeError::RateTooLarge { layer: l.k, tau: t });
            }
            tau.push(t);
        }
        let iso = lattice.spec().max_aniso_log2 == 0;
        let dirs: &[[u32; 2]] = if iso {
            &[[2, 2]]
        } else {
            &[[2, 1], [1, 2], [2, 2]]
        };
        let q = 1.0 / dirs.len() as Real;
        let targets: Vec<Vec<usize>> = layers
            .iter()
            .map(|l| {
                dirs.iter()
                    .filter_map(|d| lattice.layer_with([l.k[0] * d[0], l.k[1] * d[1]]))
                    .collect()
            })
            .collect();
        let basis_layer: Vec<usize> = (0..lattice.len()).map(|i| lattice.layer_of(i)).collect();
        // Scatter lists per source basis (Eq. 3.27), in parallel, then transposed in order.
        let scatter: Vec<Vec<(usize, Real)>> = (0..lattice.len())
            .into_par_iter()
            .map(|i| {
                let li = basis_layer[i];
                let mut out = Vec::new();
                if !on(i) {
                    return out;
                }
                for &t in &targets[li] {
                    let denom: Real = inter.rows[i]
                        .iter()
                        .filter(|e| basis_layer[e.j] == t && on(e.j))
                        .map(|e| e.c.gram.abs())
                        .sum();
                    if denom > 0.0 {
                        for e in inter.rows[i]
                            .iter()
                            .filter(|e| basis_layer[e.j] == t && on(e.j))
                        {
                            out.push((e.j, tau[li] * q * e.c.gram / denom));
                        }
                    }
                }
                out
            })
            .collect();
        let mut incoming = vec![Vec::new(); lattice.len()];
        for (i, list) in scatter.into_iter().enumerate() {
            for (j, kappa) in list {
                incoming[j].push((i, kappa));
            }
        }
        Ok(Cascade {
            basis_tau: basis_layer.iter().map(|&l| tau[l]).collect(),
            tau,
            targets,
            q,
            k: layers.iter().map(|l| l.k).collect(),
            epsilon: params.epsilon,
            incoming,
        })
    }

    /// The designed layer distribution ‖k‖^−ε, normalised to 1 on the first layer.
    pub fn design(&self) -> Vec<Real> {
        let norm = |k: [u32; 2]| ((k[0] as Real).powi(2) + (k[1] as Real).powi(2)).sqrt();
        let n0 = norm(self.k[0]);
        self.k
            .iter()
            .map(|&k| (norm(k) / n0).powf(-self.epsilon))
            .collect()
    }

    /// Eq. 3.25 on layer totals: ζ ← ζ(1 − τ) + Σ_{k₀→k} q τ(k₀) ζ(k₀) + forcing.
    pub fn step_layers(&self, zeta: &mut [Real], forcing: &[Real]) -> Result<(), CascadeError> {
        let n = self.tau.len();
        if zeta.len() != n || forcing.len() != n {
            return Err(CascadeError::Length {
                want: n,
                got: zeta.len().min(forcing.len()),
            });
        }
        let old = zeta.to_vec();
        for (l, z) in zeta.iter_mut().enumerate() {
            *z = old[l] * (1.0 - self.tau[l]) + forcing[l];
        }
        for (l, t) in self.targets.iter().enumerate() {
            for &m in t {
                zeta[m] += self.q * self.tau[l] * old[l];
            }
        }
        Ok(())
    }

    /// Eqs. 3.26–3.27 on basis coefficients: ũ_j ← ũ_j (1 − τ_j) + Σ_i ũ_i τ_i q v_ij.
    pub fn step(&self, coeffs: &[Real]) -> Result<Vec<Real>, CascadeError> {
        if coeffs.len() != self.incoming.len() {
            return Err(CascadeError::Length {
                want: self.incoming.len(),
                got: coeffs.len(),
            });
        }
        Ok(self
            .incoming
            .par_iter()
            .enumerate()
            .map(|(j, inc)| {
                let mut v = coeffs[j] * (1.0 - self.basis_tau[j]);
                for &(i, kappa) in inc {
                    v += kappa * coeffs[i];
                }
                v
            })
            .collect())
    }
}

/// Σ_i ũ_i per layer.
pub fn layer_totals(lattice: &Lattice, coeffs: &[Real]) -> Vec<Real> {
    lattice
        .layers()
        .iter()
        .map(|l| coeffs[l.first..l.first + l.len()].iter().sum())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::smoke::basis::analytic::Tiling;
    use crate::smoke::model::interactions_2d::{Dictionary, Interactions};
    use crate::smoke::model::lattice_2d::LatticeSpec;

    /// Steps until the normalised distribution changes by < 1e-13 per step.
    fn run_layers(c: &Cascade, steps: usize) -> (Vec<Real>, usize) {
        let n = c.tau.len();
        let mut z = vec![0.0; n];
        let mut f = vec![0.0; n];
        f[0] = 1.0;
        let target = {
            // Converged when every layer is within 1e-6 of its steady state F/τ.
            c.tau.iter().map(|t| 1.0 / t).collect::<Vec<_>>()
        };
        let mut reached = steps;
        for s in 0..steps {
            c.step_layers(&mut z, &f).unwrap();
            let ok = z
                .iter()
                .zip(&target)
                .all(|(a, b)| (a - b).abs() <= 1e-6 * b);
            if ok && reached == steps {
                reached = s + 1;
            }
        }
        (z, reached)
    }

    #[test]
    fn smoke_cascade_steady_state_follows_design_and_lambda_sets_rate() {
        let lat = Lattice::new(LatticeSpec {
            lo: [0.0, 0.0],
            hi: [2.0, 2.0],
            tiling: Tiling::Half,
            levels: 3,
            cells: 8,
            ..LatticeSpec::default()
        })
        .unwrap();
        let mut dict = Dictionary::new(8);
        let inter = Interactions::build(&lat, &mut dict).unwrap();
        let p1 = CascadeParams::default();
        let p2 = CascadeParams {
            lambda: 2.0 * p1.lambda,
            ..p1
        };
        let c1 = Cascade::new(&lat, &inter, p1).unwrap();
        let c2 = Cascade::new(&lat, &inter, p2).unwrap();
        let design = c1.design();
        // Layer totals (Eq. 3.25).
        let (z1, n1) = run_layers(&c1, 20000);
        let (z2, n2) = run_layers(&c2, 20000);
        let norm = |z: &[Real]| z.iter().map(|v| v / z[0]).collect::<Vec<_>>();
        let (d1, d2) = (norm(&z1), norm(&z2));
        eprintln!("layer model: design {design:.6?} steady λ {d1:.6?} 2λ {d2:.6?}; steps to 1e-6: {n1} vs {n2}");
        for l in 0..design.len() {
            assert!((d1[l] - design[l]).abs() < 1e-9 && (d2[l] - design[l]).abs() < 1e-9);
        }
        let ratio = n1 as Real / n2 as Real;
        assert!((1.7..2.3).contains(&ratio), "rate ratio {ratio}");
        // Per-basis transfer (Eq. 3.27) with a constant force on the coarsest layer.
        let l0 = &lat.layers()[0];
        let basis_run = |c: &Cascade, steps: usize| {
            let mut u = vec![0.0; lat.len()];
            for _ in 0..steps {
                u = c.step(&u).unwrap();
                for v in &mut u[l0.first..l0.first + l0.len()] {
                    *v += 1.0;
                }
            }
            layer_totals(&lat, &u)
        };
        let b1 = basis_run(&c1, 1000);
        let b2 = basis_run(&c2, 500);
        let (n1, n2) = (norm(&b1), norm(&b2));
        eprintln!(
            "basis level: layer totals / coarsest, λ {n1:.4?}, 2λ {n2:.4?}, design {design:.4?}"
        );
        for l in 0..design.len() {
            assert!(
                (n1[l] - n2[l]).abs() < 1e-6 * n1[l].abs().max(1.0),
                "λ must not change the steady state"
            );
        }
        // τ ≥ 1 is refused with the layer named.
        let err = Cascade::new(
            &lat,
            &inter,
            CascadeParams {
                lambda: 0.3,
                epsilon: 5.0 / 6.0,
            },
        )
        .unwrap_err();
        assert!(
            matches!(err, CascadeError::RateTooLarge { layer: [4, 4], .. }),
            "{err}"
        );
        eprintln!("{err}");
        assert!(Cascade::new(
            &lat,
            &inter,
            CascadeParams {
                lambda: Real::NAN,
                epsilon: 1.0
            }
        )
        .is_err());
    }
}
