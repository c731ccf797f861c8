//! The 2D reduced velocity model: the [`Model`] trait over the lattice, interaction cache,
//! multicolour Gauss–Seidel projection, transport and cascade of this module's siblings
//! (thesis §3.4–3.5), with an active set for the coverage strategies of §3.6 and warped
//! bases for curved boundaries (§3.6.1). Positions are (x, y); z is ignored on input and 0
//! on output.

use std::sync::Arc;

use crate::geom::vec3::V3;
use crate::math::Real;
use crate::smoke::model::cascade::{Cascade, CascadeParams};
use crate::smoke::model::interactions_2d::{Dictionary, Interactions};
use crate::smoke::model::lattice_2d::{Lattice, LatticeSpec};
use crate::smoke::model::projection::{self, GsParams, GsReport, Sample};
use crate::smoke::model::transport::{Method, Transporter};
use crate::smoke::model::{ForceSample, Model, ModelError, TransportReport, Warp};

/// The 2D model.
#[derive(Debug)]
pub struct Model2 {
    lattice: Lattice,
    inter: Interactions,
    transporter: Transporter,
    cascade_params: CascadeParams,
    cascade: Cascade,
    active: Vec<bool>,
    warps: Vec<Option<Arc<dyn Warp>>>,
    /// Indices with a warp, ascending.
    warped: Vec<usize>,
}

impl Model2 {
    /// Build the lattice, look up its interactions in `dict` (computing the missing ones)
    /// and set up transport and cascade with every basis active. τ(k) ≥ 1 on any layer is
    /// refused, naming the layer.
    pub fn new(
        spec: LatticeSpec,
        cascade: CascadeParams,
        method: Method,
        dict: &mut Dictionary,
    ) -> Result<Model2, ModelError> {
        let err = |e: &dyn std::fmt::Display| ModelError(e.to_string());
        let lattice = Lattice::new(spec).map_err(|e| err(&e))?;
        let inter = Interactions::build(&lattice, dict).map_err(|e| err(&e))?;
        let casc = Cascade::new(&lattice, &inter, cascade).map_err(|e| err(&e))?;
        let transporter = Transporter::new(&lattice, method);
        let n = lattice.len();
        Ok(Model2 {
            lattice,
            inter,
            transporter,
            cascade_params: cascade,
            cascade: casc,
            active: vec![true; n],
            warps: vec![None; n],
            warped: Vec::new(),
        })
    }

    /// [`Model2::new`] with a fresh dictionary.
    pub fn build(
        spec: LatticeSpec,
        cascade: CascadeParams,
        method: Method,
    ) -> Result<Model2, ModelError> {
        let mut dict = Dictionary::new(spec.cells);
        Model2::new(spec, cascade, method, &mut dict)
    }

    pub fn lattice(&self) -> &Lattice {
        &self.lattice
    }
    pub fn interactions(&self) -> &Interactions {
        &self.inter
    }

    fn check(&self, what: &str, got: usize) -> Result<(), ModelError> {
        if got == self.len() {
            Ok(())
        } else {
            Err(ModelError(format!(
                "expected {} {what}, got {got}",
                self.len()
            )))
        }
    }
}

fn xy(p: V3) -> [Real; 2] {
    [p.0[0], p.0[1]]
}

impl Model for Model2 {
    fn dim(&self) -> usize {
        2
    }
    fn len(&self) -> usize {
        self.lattice.len()
    }
    fn layers(&self) -> usize {
        self.lattice.layers().len()
    }
    fn layer_k(&self, l: usize) -> [u32; 3] {
        let k = self.lattice.layers()[l].k;
        [k[0], k[1], 0]
    }
    fn layer_of(&self, i: usize) -> usize {
        self.lattice.layer_of(i)
    }
    fn centre(&self, i: usize) -> V3 {
        let c = self.lattice.centre(i);
        V3::new(c[0], c[1], 0.0)
    }
    fn support_half(&self, i: usize) -> V3 {
        let h = self.lattice.layers()[self.lattice.layer_of(i)].half;
        V3::new(h[0], h[1], 0.0)
    }
    fn active(&self) -> &[bool] {
        &self.active
    }
    fn set_active(&mut self, active: Vec<bool>) -> Result<(), ModelError> {
        self.check("active flags", active.len())?;
        if active == self.active {
            return Ok(());
        }
        self.cascade = Cascade::with_active(
            &self.lattice,
            &self.inter,
            self.cascade_params,
            Some(&active),
        )
        .map_err(|e| ModelError(e.to_string()))?;
        self.active = active;
        Ok(())
    }
    fn set_warp(&mut self, i: usize, warp: Option<Arc<dyn Warp>>) {
        let Some(slot) = self.warps.get_mut(i) else {
            return;
        };
        let had = slot.is_some();
        let has = warp.is_some();
        *slot = warp;
        match (had, has) {
            (false, true) => {
                let p = self.warped.partition_point(|&j| j < i);
                self.warped.insert(p, i);
            }
            (true, false) => self.warped.retain(|&j| j != i),
            _ => {}
        }
    }
    fn velocity(&self, c: &[Real], x: V3) -> V3 {
        let p = xy(x);
        let mut u = [0.0, 0.0];
        self.lattice.for_each_at(p, |i, b| {
            if self.active[i] && self.warps[i].is_none() {
                let ci = c.get(i).copied().unwrap_or(0.0);
                u[0] += ci * b[0];
                u[1] += ci * b[1];
            }
        });
        for &i in &self.warped {
            let ci = c.get(i).copied().unwrap_or(0.0);
            if ci == 0.0 || !self.active[i] {
                continue;
            }
            let Some(w) = &self.warps[i] else { continue };
            let (lo, hi) = w.bounds();
            if p[0] < lo.0[0] || p[0] > hi.0[0] || p[1] < lo.0[1] || p[1] > hi.0[1] {
                continue;
            }
            if let Some((q, j)) = w.pull(V3::new(p[0], p[1], 0.0)) {
                let b = self.lattice.basis_velocity(i, xy(q));
                u[0] += ci * (j[0][0] * b[0] + j[0][1] * b[1]);
                u[1] += ci * (j[1][0] * b[0] + j[1][1] * b[1]);
            }
        }
        V3::new(u[0], u[1], 0.0)
    }
    fn rhs(&self, samples: &[ForceSample]) -> Vec<Real> {
        let s: Vec<Sample> = samples
            .iter()
            .map(|s| Sample {
                x: xy(s.x),
                f: xy(s.f),
                w: s.w,
            })
            .collect();
        let mut r = projection::rhs_from_samples(&self.lattice, &s);
        for (v, &a) in r.iter_mut().zip(&self.active) {
            if !a {
                *v = 0.0;
            }
        }
        r
    }
    fn project(&self, rhs: &[Real], c: &mut [Real], gs: GsParams) -> GsReport {
        projection::gauss_seidel_active(&self.lattice, &self.inter, rhs, c, gs, Some(&self.active))
    }
    fn transport_by(
        &self,
        c: &[Real],
        by: &[Real],
        dt: Real,
    ) -> Result<(Vec<Real>, TransportReport), ModelError> {
        self.check("coefficients", c.len())?;
        self.check("interaction coefficients", by.len())?;
        let err = |e: &dyn std::fmt::Display| ModelError(e.to_string());
        let d = Transporter::displacements(&self.inter, by, dt).map_err(|e| err(&e))?;
        let (out, moved) = self
            .transporter
            .move_coefficients_active(&self.lattice, c, &d, Some(&self.active))
            .map_err(|e| err(&e))?;
        Ok((
            out,
            TransportReport {
                moved,
                rotated: 0.0,
            },
        ))
    }
    fn cascade(&self, c: &[Real]) -> Result<Vec<Real>, ModelError> {
        self.cascade.step(c).map_err(|e| ModelError(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::smoke::model::cascade::layer_totals;
    use crate::smoke::model::projection::gram_apply;

    fn model(levels: u32) -> Model2 {
        Model2::build(
            LatticeSpec {
                lo: [0.0, 0.0],
                hi: [2.0, 1.5],
                levels,
                cells: 16,
                ..LatticeSpec::default()
            },
            CascadeParams::default(),
            Method::Linear,
        )
        .unwrap()
    }

    fn coeffs(n: usize) -> Vec<Real> {
        (0..n)
            .map(|i| (i * 7919 % 23) as Real / 11.0 - 1.0)
            .collect()
    }

    #[test]
    fn smoke_model2_velocity_is_the_lattice_sum_and_ignores_inactive_bases() {
        let mut m = model(2);
        let c = coeffs(m.len());
        let x = V3::new(0.73, 0.61, 5.0);
        let want = m.lattice().velocity(&c, [0.73, 0.61]);
        let got = m.velocity(&c, x);
        assert_eq!([got.0[0], got.0[1], got.0[2]], [want[0], want[1], 0.0]);
        // Switch off every basis that contributes at x except one.
        let mut contributing = Vec::new();
        m.lattice()
            .for_each_at([0.73, 0.61], |i, _| contributing.push(i));
        assert!(contributing.len() > 4);
        let keep = contributing[2];
        let active: Vec<bool> = (0..m.len()).map(|i| i == keep).collect();
        m.set_active(active).unwrap();
        let b = m.lattice().basis_velocity(keep, [0.73, 0.61]);
        let got = m.velocity(&c, x);
        assert!((got.0[0] - c[keep] * b[0]).abs() < 1e-15);
        assert!((got.0[1] - c[keep] * b[1]).abs() < 1e-15);
    }

    /// An identity warp must give the undeformed field; a pure translation warp moves it.
    #[derive(Debug)]
    struct Shift {
        lo: V3,
        hi: V3,
        d: V3,
    }
    impl Warp for Shift {
        fn bounds(&self) -> (V3, V3) {
            (self.lo + self.d, self.hi + self.d)
        }
        fn pull(&self, x: V3) -> Option<(V3, [[Real; 3]; 3])> {
            let u = x - self.d;
            let inside = (0..2).all(|a| u.0[a] > self.lo.0[a] && u.0[a] < self.hi.0[a]);
            inside.then_some((u, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]))
        }
    }

    #[test]
    fn smoke_model2_warped_basis_is_evaluated_through_the_warp() {
        let mut m = model(1);
        let i = m.len() / 2;
        let c: Vec<Real> = (0..m.len())
            .map(|j| if j == i { 1.5 } else { 0.0 })
            .collect();
        let ctr = m.centre(i);
        let h = m.support_half(i);
        let x = ctr + V3::new(0.3 * h.0[0], -0.2 * h.0[1], 0.0);
        let plain = m.velocity(&c, x);
        let d = V3::new(0.25 * h.0[0], 0.1 * h.0[1], 0.0);
        let lo = ctr - V3::new(h.0[0], h.0[1], 0.0);
        let hi = ctr + V3::new(h.0[0], h.0[1], 0.0);
        m.set_warp(i, Some(Arc::new(Shift { lo, hi, d })));
        let moved = m.velocity(&c, x + d);
        assert!((moved - plain).norm() < 1e-14, "{moved:?} vs {plain:?}");
        m.set_warp(i, None);
        assert_eq!(m.velocity(&c, x), plain);
    }

    #[test]
    fn smoke_model2_projection_on_an_active_subset_recovers_its_coefficients() {
        let mut m = model(2);
        let n = m.len();
        // Keep the coarse layer and every other fine basis.
        let active: Vec<bool> = (0..n).map(|i| m.layer_of(i) == 0 || i % 2 == 0).collect();
        m.set_active(active.clone()).unwrap();
        let want: Vec<Real> = coeffs(n)
            .into_iter()
            .zip(&active)
            .map(|(c, &a)| if a { c } else { 0.0 })
            .collect();
        let rhs = gram_apply(m.interactions(), &want);
        let mut c = vec![1.0; n];
        let rep = m.project(
            &rhs,
            &mut c,
            GsParams {
                solver: crate::smoke::model::projection::Solver::GaussSeidel,
                blocks: crate::smoke::model::projection::Blocks::Point,
                assemble_mb: 4096,
                max_sweeps: 400,
                tol: 1e-12,
                parallel: true,
                residual_every: 1,
                relaxation: 1.0,
            },
        );
        let err = want
            .iter()
            .zip(&c)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, Real::max);
        eprintln!(
            "active-subset projection: {} sweeps, max error {err:.1e}",
            rep.sweeps
        );
        assert!(err < 1e-8);
        assert!(c.iter().zip(&active).all(|(&v, &a)| a || v == 0.0));
    }

    #[test]
    fn smoke_model2_transport_and_cascade_never_feed_inactive_bases() {
        let mut m = model(2);
        let n = m.len();
        let active: Vec<bool> = (0..n).map(|i| i % 3 != 1).collect();
        m.set_active(active.clone()).unwrap();
        let c: Vec<Real> = coeffs(n)
            .into_iter()
            .zip(&active)
            .map(|(c, &a)| if a { 3.0 * c } else { 0.0 })
            .collect();
        let (t, _) = m.transport(&c, 0.05).unwrap();
        let e = m.cascade(&c).unwrap();
        for i in 0..n {
            if !active[i] {
                assert_eq!((t[i], e[i]), (0.0, 0.0), "basis {i}");
            }
        }
        // The cascade conserves the signed total of the coarse-to-fine transfer except for
        // the finest layer's dissipation: coarse layer total shrinks by τ exactly.
        let before = layer_totals(m.lattice(), &c);
        let after = layer_totals(m.lattice(), &e);
        let tau = m.cascade.tau[0];
        assert!((after[0] - before[0] * (1.0 - tau)).abs() < 1e-12 * before[0].abs().max(1.0));
    }
}
