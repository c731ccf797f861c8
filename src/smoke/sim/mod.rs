//! The smoke time loop, thesis §3.5–3.7, over any [`Model`] (2D or 3D lattice). One
//! substep, in the order of Table 3.3's columns:
//!
//! 1. coverage (§3.6): recompute the active set ([`coverage`]); bases switched off lose
//!    their coefficients;
//! 2. emission of new particles ([`crate::smoke::sim::particles::emit`]);
//! 3. buoyancy ("buoy."): a [`ForceSample`] f = buoyancy·ŷ + wind + the user fields
//!    ([`crate::smoke::sim::fields`]; w = 1) at every particle
//!    plus the source impulses, ⟨b_i, f⟩ by [`Model::rhs`], projected by [`Model::project`]
//!    warm-started from the previous force coefficients, then c += Δt·f̃;
//! 4. "stretch" (basis deformation, §3.6.1): done once, when the simulation is set up, for
//!    the static obstacles ([`deform_bases`]): bases whose support reaches into one are
//!    squashed and stretched out of it ([`crate::smoke::model::warp::deform`]) or, with the centre closer
//!    than a quarter support, switched off for the whole run; the column holds that set-up
//!    time in the first frame. "boundary" (moving-obstacle coupling, Eq. 3.29, §3.6.2):
//!    every substep the normal flow of each moving obstacle between t and t + Δt is sampled
//!    in its σ band ([`crate::smoke::sim::coupling::band_samples`]) and projected onto the active bases
//!    into [`Sim::c_boundary`], which is added to c when particles are advected. Departures:
//!    the projection uses the active set (the thesis: only bases within σ, including those
//!    inside the obstacle — here the right-hand side is non-zero only there, but
//!    Gauss–Seidel spreads the solution to their neighbours), and c_boundary does not take
//!    part in transport and cascade (no secondary motion from obstacles);
//! 5. transport ("basis adv.", Eqs. 3.21–3.24) and 6. cascade ("energy", Eqs. 3.25–3.27);
//! 7. particle advection ("particle adv.") in u = Σ (c + c_boundary)_i b_i, removal of
//!    particles outside the domain, push-out of particles inside obstacles.
//!
//! Phase 3 of `iterfx smoke`, this folder: the [`scene`] description, the time loop (here),
//! the [`coverage`] strategies, [`particles`], the user force [`fields`], moving-obstacle
//! [`coupling`], the [`diagnostics`] reported against the physics (divergence and energy
//! spectrum of the reconstructed velocity) and the voxel [`volume`] of `--vdb`.
//! Everything is deterministic at any thread count (element-wise parallel loops, sums in
//! index order).

use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;

pub mod coupling;
pub mod coverage;
pub mod diagnostics;
pub mod fields;
pub mod particles;
pub mod scene;
pub mod volume;

pub use coverage::coverage;
pub use diagnostics::{divergence, spectrum, Divergence, Spectrum};

use crate::geom::{PlacedShape, V3};
use crate::io::checkpoint::Checkpoint;
use crate::math::Real;
use crate::smoke::model::{ForceSample, Model, ModelError};
use crate::smoke::sim::particles::{advect, emit, obstacles_at, push_out, Emitter, Particles};
use crate::smoke::sim::scene::{v3, Scene, SceneObstacle};

/// Seconds per Table 3.3 stage (summed over the substeps of a frame), plus the rest.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct StageTimes {
    pub coverage: f64,
    pub emit: f64,
    pub buoyancy: f64,
    pub stretch: f64,
    pub boundary: f64,
    pub basis_advection: f64,
    pub energy: f64,
    pub particle_advection: f64,
}

/// What a frame did.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct FrameStats {
    pub frame: u64,
    pub time: Real,
    pub particles: usize,
    pub emitted: u64,
    /// Particles removed for leaving the domain.
    pub removed: usize,
    pub active_bases: usize,
    pub total_bases: usize,
    /// Gauss–Seidel sweeps summed over the substeps, and the last projection's final
    /// relative residual.
    pub gs_sweeps: usize,
    pub gs_final_residual: Real,
    /// Projections that stopped at the sweep limit above a positive tolerance.
    pub gs_not_converged: usize,
    /// Mean over substeps of the fraction of particles found inside an obstacle after
    /// advection (they are pushed out).
    pub inside_obstacle_fraction: Real,
    /// Bases deformed around static obstacles, and switched off because their centre is
    /// too close to one (§3.6.1; set up once, reported every frame).
    pub warped_bases: usize,
    pub dropped_bases: usize,
    /// Quadrature samples of the moving-obstacle normal flow (Eq. 3.29) this frame.
    pub boundary_samples: usize,
    /// Σ |c| after the frame.
    pub boundary_l1: Real,
    /// Σ |coefficient| that transport moved out of the lattice.
    pub transport_lost: Real,
    /// Σ |c| after the frame.
    pub coefficient_l1: Real,
    pub times: StageTimes,
}

/// Failures of a step (a model operation).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    #[error("{stage}: {err}")]
    Model {
        stage: &'static str,
        err: ModelError,
    },
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    #[error("{0}")]
    Setup(String),
}

/// The simulation state and its settings.
pub struct Sim {
    pub scene: Scene,
    pub model: Box<dyn Model>,
    pub obstacles: Vec<SceneObstacle>,
    pub emitters: Vec<Emitter>,
    /// Basis coefficients of the fluid.
    pub c: Vec<Real>,
    /// Projected force coefficients of the last substep (Gauss–Seidel warm start).
    pub c_force: Vec<Real>,
    /// Moving-obstacle coupling coefficients (§3.6.2), added to c for particle advection
    /// (hook: zero until the coupling is wired).
    pub c_boundary: Vec<Real>,
    pub particles: Particles,
    pub next_id: u64,
    /// Substeps done.
    pub substep: u64,
    /// Frames done.
    pub frame: u64,
    /// Bases switched off for the whole run by the deformation of §3.6.1.
    pub blocked: Vec<bool>,
    pub warped: usize,
    /// Seconds the deformation took (reported in the first frame's "stretch").
    stretch_s: f64,
}

/// c + c_boundary, borrowing c when the coupling is zero.
fn coupled<'a>(c: &'a [Real], boundary: &[Real]) -> std::borrow::Cow<'a, [Real]> {
    if boundary.iter().all(|&b| b == 0.0) {
        std::borrow::Cow::Borrowed(c)
    } else {
        std::borrow::Cow::Owned(c.iter().zip(boundary).map(|(a, b)| a + b).collect())
    }
}

/// §3.6.1 for the static obstacles: every basis whose support box reaches into one is
/// deformed against the fluid domain (the box minus the static obstacles); warped bases get
/// their [`crate::smoke::model::Warp`], dropped ones are returned as blocked. Returns (blocked,
/// number warped).
pub fn deform_bases(
    model: &mut dyn Model,
    scene: &Scene,
    obstacles: &[SceneObstacle],
) -> Result<(Vec<bool>, usize), SimError> {
    use crate::geom::sdf::{FluidDomain, Sdf};
    use crate::geom::shape::Walls;
    use crate::smoke::model::warp::{deform, Deformation};
    use std::sync::Arc;
    let n = model.len();
    let statics: Vec<Arc<dyn Sdf>> = obstacles
        .iter()
        .filter(|o| o.is_static())
        .map(|o| Arc::new(o.at(0.0)) as Arc<dyn Sdf>)
        .collect();
    if statics.is_empty() {
        return Ok((vec![false; n], 0));
    }
    let (lo, hi) = scene.bounds();
    let dim = scene.dimension;
    let (wlo, whi) = if dim == 2 {
        (
            V3::new(lo.0[0], lo.0[1], -1.0),
            V3::new(hi.0[0], hi.0[1], 1.0),
        )
    } else {
        (lo, hi)
    };
    let walls = Walls::new(wlo, whi).map_err(SimError::Setup)?;
    let union = crate::geom::sdf::Union::new(statics.clone());
    let fluid = FluidDomain::new(Some(walls), statics, dim);
    let results: Vec<Deformation> = (0..n)
        .into_par_iter()
        .map(|i| {
            let c = model.centre(i);
            let h = model.support_half(i);
            let reach = (0..dim).map(|a| h.0[a] * h.0[a]).sum::<Real>().sqrt();
            if union.distance(c) >= reach {
                Deformation::Undeformed
            } else {
                deform(c, h, &fluid)
            }
        })
        .collect();
    let mut blocked = vec![false; n];
    let mut warped = 0;
    for (i, d) in results.into_iter().enumerate() {
        match d {
            Deformation::Undeformed => {}
            Deformation::Warped(w) => {
                model.set_warp(i, Some(Arc::new(*w)));
                warped += 1;
            }
            Deformation::Dropped(_) => blocked[i] = true,
        }
    }
    Ok((blocked, warped))
}

impl Sim {
    /// A simulation at t = 0 with no particles. The scene must be valid
    /// ([`Scene::problems`] empty) and the model built from it.
    pub fn new(
        scene: &Scene,
        model: Box<dyn Model>,
        obstacles: Vec<SceneObstacle>,
    ) -> Result<Sim, SimError> {
        if model.dim() != scene.dimension {
            return Err(SimError::Setup(format!(
                "the model is {}D but the scene is {}D",
                model.dim(),
                scene.dimension
            )));
        }
        let mut model = model;
        let clock = Instant::now();
        let (blocked, warped) = deform_bases(model.as_mut(), scene, &obstacles)?;
        let stretch_s = clock.elapsed().as_secs_f64();
        let n = model.len();
        Ok(Sim {
            blocked,
            warped,
            stretch_s,
            emitters: Emitter::from_scene(scene),
            scene: scene.clone(),
            model,
            obstacles,
            c: vec![0.0; n],
            c_force: vec![0.0; n],
            c_boundary: vec![0.0; n],
            particles: Particles::default(),
            next_id: 0,
            substep: 0,
            frame: 0,
        })
    }

    /// Simulated time.
    pub fn time(&self) -> Real {
        self.substep as Real * self.scene.substep_dt()
    }

    /// The placed obstacles at the current time.
    pub fn obstacles_now(&self) -> Vec<PlacedShape> {
        obstacles_at(&self.obstacles, self.time())
    }

    /// The coefficients particles move in: fluid plus obstacle coupling (borrowed when
    /// there is no coupling). Build once, then evaluate many points with [`Model::velocity`].
    pub fn coupled(&self) -> std::borrow::Cow<'_, [Real]> {
        coupled(&self.c, &self.c_boundary)
    }

    /// Velocity of the fluid plus the obstacle coupling at x (one point; for many, use
    /// [`Sim::coupled`] once).
    pub fn velocity(&self, x: V3) -> V3 {
        self.model.velocity(&self.coupled(), x)
    }

    /// Runs one frame (`substeps` substeps).
    pub fn step(&mut self) -> Result<FrameStats, SimError> {
        let mut st = FrameStats::default();
        // Mesh sequences: the files of the frame this one starts from and reaches (an open
        // mesh warned at load, for the sequence's first file, and is not warned again).
        let frames = [self.frame as i64, self.frame as i64 + 1];
        for (k, o) in self.obstacles.iter_mut().enumerate() {
            if let Some(seq) = &mut o.sequence {
                seq.load(&frames, &mut Vec::new())
                    .map_err(|e| SimError::Setup(format!("obstacles[{k}]: {e}")))?;
            }
        }
        let mut inside = 0.0;
        for _ in 0..self.scene.substeps {
            inside += self.substep(&mut st)?;
        }
        self.frame += 1;
        st.frame = self.frame;
        st.time = self.time();
        st.particles = self.particles.len();
        st.active_bases = self.model.active().iter().filter(|&&a| a).count();
        st.total_bases = self.model.len();
        st.inside_obstacle_fraction = inside / self.scene.substeps as Real;
        st.warped_bases = self.warped;
        st.dropped_bases = self.blocked.iter().filter(|&&b| b).count();
        st.boundary_l1 = self.c_boundary.iter().map(|v| v.abs()).sum();
        if self.frame == 1 {
            st.times.stretch += self.stretch_s;
        }
        st.coefficient_l1 = self.c.iter().map(|v| v.abs()).sum();
        Ok(st)
    }

    /// §3.6.2: project the normal flow of every moving obstacle between t0 and t1 onto the
    /// active bases (warm start from the last substep) into `c_boundary`; zero when no
    /// obstacle moves.
    fn couple(
        &mut self,
        t0: Real,
        t1: Real,
        dt: Real,
        st: &mut FrameStats,
    ) -> Result<(), SimError> {
        use crate::smoke::sim::coupling::{band_mask, band_samples, NormalFlow};
        let moving: Vec<&SceneObstacle> =
            self.obstacles.iter().filter(|o| !o.is_static()).collect();
        if moving.is_empty() {
            return Ok(());
        }
        let dim = self.scene.dimension;
        let sigma = self.scene.sigma;
        // Quadrature spacing: an eighth of the finest support, at most σ/4.
        let kmax = self.model.layer_k(self.model.layers().saturating_sub(1));
        let finest = 0.5 / kmax[..dim].iter().copied().max().unwrap_or(1).max(1) as Real;
        let h = (finest / 4.0).min(sigma / 4.0);
        let mut samples = Vec::new();
        let n = self.model.len();
        let mut band = vec![false; n];
        let half = |i: usize| {
            let h = self.model.support_half(i);
            if dim == 2 {
                V3::new(h[0], h[1], 0.0)
            } else {
                h
            }
        };
        for o in moving {
            if o.at_rest(t0, t1) {
                continue;
            }
            let (prev, cur) = (o.sdf_at(t0), o.sdf_at(t1));
            let flow = NormalFlow::new(&prev, &cur, dt, sigma)
                .map_err(|e| SimError::Setup(e.to_string()))?;
            let region = cur.aabb().expanded(sigma);
            samples.extend(
                band_samples(&flow, region, h, dim).map_err(|e| SimError::Setup(e.to_string()))?,
            );
            // §3.6.2: "we then project this normal flow onto only the bases that fall
            // within a neighborhood band of width σ around the boundary, including bases
            // that intersect the interior of the obstacle".
            // Only supports that meet the band's bounding box can meet the band: the
            // subdivision test runs on those alone, not on every basis each substep.
            let near: Vec<usize> = (0..n)
                .filter(|&i| {
                    let (c, h) = (self.model.centre(i), half(i));
                    (0..dim).all(|a| c[a] + h[a] >= region.min[a] && c[a] - h[a] <= region.max[a])
                })
                .collect();
            let (centres, halves): (Vec<V3>, Vec<V3>) = near
                .iter()
                .map(|&i| (self.model.centre(i), half(i)))
                .unzip();
            for (&i, m) in near.iter().zip(band_mask(&centres, &halves, &cur, sigma)) {
                band[i] |= m;
            }
        }
        st.boundary_samples += samples.len();
        let active = self.model.active().to_vec();
        for (b, &a) in band.iter_mut().zip(&active) {
            *b &= a;
        }
        for (cb, &b) in self.c_boundary.iter_mut().zip(&band) {
            if !b {
                *cb = 0.0;
            }
        }
        if samples.is_empty() || !band.contains(&true) {
            self.c_boundary.iter_mut().for_each(|v| *v = 0.0);
            return Ok(());
        }
        let model_err = |err| SimError::Model {
            stage: "boundary",
            err,
        };
        // Project on the band alone, then restore the coverage.
        self.model.set_active(band).map_err(model_err)?;
        let rhs = self.model.rhs(&samples);
        let gs = self.scene.gauss_seidel.params();
        self.model.project(&rhs, &mut self.c_boundary, gs);
        self.model.set_active(active).map_err(model_err)?;
        Ok(())
    }

    /// One substep; returns the fraction of particles found inside an obstacle.
    pub fn substep(&mut self, st: &mut FrameStats) -> Result<Real, SimError> {
        let dt = self.scene.substep_dt();
        let t0 = self.time();
        let t1 = (self.substep + 1) as Real * dt;
        let dim = self.scene.dimension;
        let obstacles = self.obstacles_now();

        // 1. emission
        let clock = Instant::now();
        let first_new = self.particles.len();
        let counts = emit(
            &self.emitters,
            self.scene.seed,
            t0,
            t1,
            &mut self.next_id,
            &mut self.particles,
        );
        st.emitted += counts.iter().sum::<u64>();
        st.times.emit += clock.elapsed().as_secs_f64();

        // 2. coverage, after emission so "around particles" covers the new ones
        let clock = Instant::now();
        let mut active = coverage(
            self.model.as_ref(),
            &self.scene,
            &self.particles.pos,
            &obstacles,
        );
        for (a, &b) in active.iter_mut().zip(&self.blocked) {
            *a &= !b;
        }
        for (i, &a) in active.iter().enumerate() {
            if !a {
                self.c[i] = 0.0;
                self.c_force[i] = 0.0;
                self.c_boundary[i] = 0.0;
            }
        }
        self.model
            .set_active(active)
            .map_err(|err| SimError::Model {
                stage: "coverage",
                err,
            })?;
        st.times.coverage += clock.elapsed().as_secs_f64();

        // 3. buoyancy (+ wind, + source impulses)
        let clock = Instant::now();
        let up = V3::new(0.0, self.scene.forces.buoyancy, 0.0);
        let wind = v3(&self.scene.forces.wind, "wind").unwrap_or(V3::ZERO);
        let f = up + wind;
        let fields: Vec<_> = (self.scene.forces.fields.iter())
            .filter_map(|field| field.ready(dim))
            .collect();
        let mut samples: Vec<ForceSample> = if !fields.is_empty() {
            // Forces per particle vary: evaluate every field at every particle, keep the
            // non-zero ones (the order of the particles, so the same bits at any thread count).
            self.particles
                .pos
                .par_iter()
                .map(|&x| {
                    let g = fields.iter().fold(f, |g, field| g + field.at(x, t0));
                    ForceSample { x, f: g, w: 1.0 }
                })
                .filter(|s| s.f != V3::ZERO)
                .collect()
        } else if f == V3::ZERO {
            Vec::new()
        } else {
            self.particles
                .pos
                .iter()
                .map(|&x| ForceSample { x, f, w: 1.0 })
                .collect()
        };
        let mut at = first_new;
        for (em, &n) in self.emitters.iter().zip(&counts) {
            let n = n as usize;
            if n > 0 && em.velocity != V3::ZERO {
                let w = em.volume() / n as Real;
                for &x in &self.particles.pos[at..at + n] {
                    samples.push(ForceSample {
                        x,
                        f: em.velocity / dt,
                        w,
                    });
                }
            }
            at += n;
        }
        if !samples.is_empty() {
            let rhs = self.model.rhs(&samples);
            let gs = self.scene.gauss_seidel.params();
            let rep = self.model.project(&rhs, &mut self.c_force, gs);
            st.gs_sweeps += rep.sweeps;
            st.gs_final_residual = rep.residuals.last().copied().unwrap_or(0.0);
            if rep.stop == crate::smoke::model::projection::Stop::MaxSweeps && gs.tol > 0.0 {
                st.gs_not_converged += 1;
            }
            for (c, f) in self.c.iter_mut().zip(&self.c_force) {
                *c += dt * f;
            }
        }
        st.times.buoyancy += clock.elapsed().as_secs_f64();

        // 4. moving-obstacle coupling (Eq. 3.29); the deformation ("stretch") was set up once.
        let clock = Instant::now();
        self.couple(t0, t1, dt, st)?;
        st.times.boundary += clock.elapsed().as_secs_f64();

        // 5. transport, in the flow of fluid + boundary coefficients (§3.6.2: "we also add
        // the boundary flow coefficients to the original coefficients when computing the
        // fluid interactions"), so a moving obstacle carries smoke motion along.
        let clock = Instant::now();
        let by = coupled(&self.c, &self.c_boundary);
        let moved = self.model.transport_by(&self.c, &by, dt);
        drop(by);
        let (c, rep) = moved.map_err(|err| SimError::Model {
            stage: "transport",
            err,
        })?;
        st.transport_lost += rep.moved.lost;
        self.c = c;
        st.times.basis_advection += clock.elapsed().as_secs_f64();

        // 6. cascade
        let clock = Instant::now();
        self.c = self.model.cascade(&self.c).map_err(|err| SimError::Model {
            stage: "cascade",
            err,
        })?;
        st.times.energy += clock.elapsed().as_secs_f64();

        // 7. particle advection
        let clock = Instant::now();
        let method = self.scene.advection.method;
        {
            let c = coupled(&self.c, &self.c_boundary);
            let model = self.model.as_ref();
            let u = |x: V3| model.velocity(&c, x);
            advect(&mut self.particles.pos, dt, method, &u);
        }
        for a in &mut self.particles.age {
            *a += dt;
        }
        // The emission ages already count the part of this substep after emission.
        for a in &mut self.particles.age[first_new..] {
            *a -= dt;
        }
        self.substep += 1;
        let keep: Vec<bool> = self
            .particles
            .pos
            .iter()
            .map(|&x| self.scene.contains(x))
            .collect();
        let before = self.particles.len();
        self.particles.retain(&keep);
        st.removed += before - self.particles.len();
        let obstacles_t1 = self.obstacles_now();
        let inside = push_out(&mut self.particles.pos, &obstacles_t1, dim);
        st.times.particle_advection += clock.elapsed().as_secs_f64();
        Ok(if self.particles.is_empty() {
            0.0
        } else {
            inside as Real / self.particles.len() as Real
        })
    }

    /// The state as a checkpoint (bit-exact floats).
    pub fn to_checkpoint(&self) -> Checkpoint {
        let mut ck = Checkpoint::default();
        ck.floats.insert("c".into(), self.c.clone());
        ck.floats.insert("c_force".into(), self.c_force.clone());
        ck.floats
            .insert("c_boundary".into(), self.c_boundary.clone());
        ck.floats.insert(
            "pos".into(),
            self.particles.pos.iter().flat_map(|p| p.0).collect(),
        );
        ck.floats.insert("age".into(), self.particles.age.clone());
        ck.ints.insert("id".into(), self.particles.id.clone());
        ck.ints.insert(
            "active".into(),
            self.model.active().iter().map(|&a| a as u64).collect(),
        );
        ck.ints.insert(
            "counters".into(),
            vec![self.next_id, self.substep, self.frame],
        );
        ck
    }

    /// Restores a state written by [`Sim::to_checkpoint`] for the same scene and model.
    pub fn restore(&mut self, ck: &Checkpoint) -> Result<(), SimError> {
        let e = SimError::Checkpoint;
        let n = self.model.len();
        let get = |name: &str, len: Option<usize>| -> Result<Vec<Real>, SimError> {
            let v = ck.f64s(name).map_err(e)?;
            if len.is_some_and(|l| l != v.len()) {
                return Err(e(format!("{name} has {} values, the model {}", v.len(), n)));
            }
            Ok(v.to_vec())
        };
        let c = get("c", Some(n))?;
        let cf = get("c_force", Some(n))?;
        let cb = get("c_boundary", Some(n))?;
        let pos = get("pos", None)?;
        let age = get("age", None)?;
        let id = ck.u64s("id").map_err(e)?.to_vec();
        let active: Vec<bool> = ck
            .u64s("active")
            .map_err(e)?
            .iter()
            .map(|&a| a != 0)
            .collect();
        let counters = ck.u64s("counters").map_err(e)?;
        if pos.len() != 3 * age.len()
            || id.len() != age.len()
            || counters.len() != 3
            || active.len() != n
        {
            return Err(e("inconsistent particle arrays".into()));
        }
        self.model
            .set_active(active)
            .map_err(|err| SimError::Model {
                stage: "restore",
                err,
            })?;
        self.c = c;
        self.c_force = cf;
        self.c_boundary = cb;
        self.particles = Particles {
            pos: pos
                .chunks_exact(3)
                .map(|p| V3::new(p[0], p[1], p[2]))
                .collect(),
            id,
            age,
        };
        self.next_id = counters[0];
        self.substep = counters[1];
        self.frame = counters[2];
        Ok(())
    }
}

/// A test-only model: compactly supported divergence-free "bases" u_i = curl(ψ_i ẑ) with
/// ψ_i(x) = Π_a (1 − s_a²)² (s = (x − centre)/half), on power-of-two layers tiled at φ/k,
/// plus an optional solid rotation. Projection is the identity (c = rhs), transport and
/// cascade are the identity and a 1 % decay.
#[cfg(test)]
pub mod mock {
    use super::*;
    use crate::smoke::model::projection::{GsReport, Stop};
    use crate::smoke::model::{TransportReport, Warp};
    use std::sync::Arc;

    pub struct Mock {
        pub dim: usize,
        pub centres: Vec<V3>,
        pub half: Vec<Real>,
        pub layer: Vec<usize>,
        pub ks: Vec<u32>,
        pub active: Vec<bool>,
        /// Solid rotation (centre, ω) added to the velocity.
        pub rotation: Option<(V3, Real)>,
    }

    impl Mock {
        /// Layers k = 1, 2, …, 2^(levels−1) over [lo, hi] with spacing φ/k, supports 1/k,
        /// only supports inside the box.
        pub fn lattice(dim: usize, lo: V3, hi: V3, levels: u32, phi: Real) -> Mock {
            let mut m = Mock {
                dim,
                centres: Vec::new(),
                half: Vec::new(),
                layer: Vec::new(),
                ks: Vec::new(),
                active: Vec::new(),
                rotation: None,
            };
            for l in 0..levels as usize {
                let k = 1u32 << l;
                let half = 0.5 / k as Real;
                let sp = phi / k as Real;
                m.ks.push(k);
                let count = |a: usize| ((hi[a] - lo[a] - 2.0 * half) / sp + 1e-9).floor() as i64;
                let (nx, ny) = (count(0), count(1));
                let nz = if dim == 3 { count(2) } else { 0 };
                for kz in 0..=nz {
                    for j in 0..=ny {
                        for i in 0..=nx {
                            let z = if dim == 3 {
                                lo[2] + half + kz as Real * sp
                            } else {
                                0.0
                            };
                            m.centres.push(V3::new(
                                lo[0] + half + i as Real * sp,
                                lo[1] + half + j as Real * sp,
                                z,
                            ));
                            m.half.push(half);
                            m.layer.push(l);
                        }
                    }
                }
            }
            m.active = vec![true; m.centres.len()];
            m
        }

        pub fn basis(&self, i: usize, x: V3) -> V3 {
            let h = self.half[i];
            let s = (x - self.centres[i]) / h;
            let axes = if self.dim == 3 { 3 } else { 2 };
            if (0..axes).any(|a| s[a].abs() >= 1.0) {
                return V3::ZERO;
            }
            let g = |t: Real| (1.0 - t * t).powi(2);
            let dg = |t: Real| -4.0 * t * (1.0 - t * t) / h;
            let gz = if self.dim == 3 { g(s[2]) } else { 1.0 };
            // u = (∂ψ/∂y, −∂ψ/∂x, 0)
            V3::new(g(s[0]) * dg(s[1]) * gz, -dg(s[0]) * g(s[1]) * gz, 0.0)
        }
    }

    impl Model for Mock {
        fn dim(&self) -> usize {
            self.dim
        }
        fn len(&self) -> usize {
            self.centres.len()
        }
        fn layers(&self) -> usize {
            self.ks.len()
        }
        fn layer_k(&self, l: usize) -> [u32; 3] {
            let k = self.ks[l];
            [k, k, if self.dim == 3 { k } else { 0 }]
        }
        fn layer_of(&self, i: usize) -> usize {
            self.layer[i]
        }
        fn centre(&self, i: usize) -> V3 {
            self.centres[i]
        }
        fn support_half(&self, i: usize) -> V3 {
            let h = self.half[i];
            V3::new(h, h, if self.dim == 3 { h } else { 0.0 })
        }
        fn active(&self) -> &[bool] {
            &self.active
        }
        fn set_active(&mut self, active: Vec<bool>) -> Result<(), ModelError> {
            if active.len() != self.len() {
                return Err(ModelError("active length".into()));
            }
            self.active = active;
            Ok(())
        }
        fn set_warp(&mut self, _: usize, _: Option<Arc<dyn Warp>>) {}
        fn velocity(&self, c: &[Real], x: V3) -> V3 {
            let mut u = V3::ZERO;
            for i in 0..self.len() {
                if self.active[i] && c[i] != 0.0 {
                    u += self.basis(i, x) * c[i];
                }
            }
            if let Some((o, w)) = self.rotation {
                u += V3::new(-(x[1] - o[1]), x[0] - o[0], 0.0) * w;
            }
            u
        }
        fn rhs(&self, samples: &[ForceSample]) -> Vec<Real> {
            (0..self.len())
                .into_par_iter()
                .map(|i| {
                    if !self.active[i] {
                        return 0.0;
                    }
                    samples
                        .iter()
                        .map(|s| s.w * self.basis(i, s.x).dot(s.f))
                        .sum()
                })
                .collect()
        }
        fn project(
            &self,
            rhs: &[Real],
            c: &mut [Real],
            _gs: crate::smoke::model::projection::GsParams,
        ) -> GsReport {
            c.copy_from_slice(rhs);
            GsReport {
                residuals: vec![1.0, 0.0],
                sweeps: 1,
                stop: Stop::Converged,
            }
        }
        fn transport_by(
            &self,
            c: &[Real],
            _by: &[Real],
            _dt: Real,
        ) -> Result<(Vec<Real>, TransportReport), ModelError> {
            Ok((c.to_vec(), TransportReport::default()))
        }
        fn cascade(&self, c: &[Real]) -> Result<Vec<Real>, ModelError> {
            Ok(c.iter()
                .zip(&self.active)
                .map(|(v, &a)| if a { v * 0.99 } else { 0.0 })
                .collect())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::mock::Mock;
    use super::*;
    use crate::geom::{Shape, Transform};

    /// A 2D test scene; `extra` (a JSON object, may be empty) replaces top-level keys.
    fn scene_2d(extra: &str) -> Scene {
        let mut v: serde_json::Value = serde_json::from_str(
            r#"{"dimension": 2, "domain": {"min": [0, 0], "max": [2, 2]}, "dt": 0.05, "substeps": 2,
                 "layers": {"levels": 2}, "coverage": {"strategy": "regular"}, "forces": {"buoyancy": 0.01},
                 "sources": [{"shape": "sphere", "center": [1, 0.4], "radius": 0.15, "rate": 400}]}"#,
        )
        .unwrap();
        if !extra.is_empty() {
            let e: serde_json::Value = serde_json::from_str(extra).unwrap();
            for (k, x) in e.as_object().unwrap() {
                v[k] = x.clone();
            }
        }
        let s = Scene::parse(&v.to_string(), "test").unwrap();
        assert!(s.problems().is_empty(), "{:?}", s.problems());
        s
    }

    /// `transport` picks the 2D transporter: `linear` is the default (the same bits), and
    /// `accurate` gives another, nearby field; 3D scenes refuse anything but `linear`.
    #[test]
    fn the_transport_key_chooses_the_method_and_linear_is_the_default() {
        let run_real = |extra: &str| {
            let s = scene_2d(extra);
            let model = crate::smoke::model::factory::build_model(&s).unwrap();
            let mut sim = Sim::new(&s, model, Vec::new()).unwrap();
            for _ in 0..3 {
                sim.step().unwrap();
            }
            sim.c.clone()
        };
        let default = run_real("");
        let linear = run_real(r#"{"transport": "linear"}"#);
        let accurate = run_real(r#"{"transport": "accurate"}"#);
        let bits = |c: &[Real]| c.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&default), bits(&linear));
        let norm = |c: &[Real]| c.iter().map(|v| v * v).sum::<Real>().sqrt();
        let diff: Vec<Real> = accurate.iter().zip(&linear).map(|(a, b)| a - b).collect();
        let rel = norm(&diff) / norm(&linear);
        assert!(rel > 1e-6 && rel < 0.5, "accurate vs linear: {rel}");
        let s3 = Scene::parse(r#"{"transport": "accurate"}"#, "t").unwrap();
        assert!(
            s3.problems().iter().any(|p| p.contains("2D scenes only")),
            "{:?}",
            s3.problems()
        );
        assert!(Scene::parse(r#"{"transport": "cubic"}"#, "t").is_err());
    }

    /// A 2D scene at rest filled with particles on a grid of spacing `h` (ρ = 1/h² per unit
    /// area) and no sources, with the real model; `extra` as for [`scene_2d`].
    fn filled_2d(extra: &str, h: Real) -> Sim {
        let s = scene_2d(extra);
        let mut sim = real_sim(&s);
        let (lo, hi) = s.bounds();
        let n = ((hi[0] - lo[0]) / h).round() as usize;
        for j in 0..n {
            for i in 0..n {
                let x = V3::new(
                    lo[0] + (i as Real + 0.5) * h,
                    lo[1] + (j as Real + 0.5) * h,
                    0.0,
                );
                sim.particles.pos.push(x);
                sim.particles.id.push((j * n + i) as u64);
                sim.particles.age.push(0.0);
            }
        }
        sim
    }

    /// Circulation ∮ u·dl of the field with coefficients `c` around the circle (centre,
    /// radius), counter-clockwise.
    fn circulation(sim: &Sim, c: &[Real], centre: V3, radius: Real) -> Real {
        let n = 720;
        (0..n)
            .map(|k| {
                let a = (k as Real + 0.5) / n as Real * std::f64::consts::TAU;
                let (sa, ca) = a.sin_cos();
                let t = V3::new(-sa, ca, 0.0);
                sim.model
                    .velocity(c, centre + V3::new(ca, sa, 0.0) * radius)
                    .dot(t)
            })
            .sum::<Real>()
            * std::f64::consts::TAU
            * radius
            / n as Real
    }

    const CONVERGED: &str = r#""gauss_seidel": {"solver": "cg", "sweeps": 2000, "tol": 1e-10}"#;

    /// A vortex field alone, on smoke at rest filling the domain: its projection has the
    /// circulation of the force density ρ·f (counter-clockwise for a positive strength, of
    /// magnitude 2πr·S·ρ·q·e^{(1−q²)/2} on the circle of radius r = qR; measured within 1.6 %), the fluid
    /// turns the same way after one substep (Δt times that), and a negative strength turns
    /// it the other way with the same magnitude.
    #[test]
    fn a_vortex_field_gives_the_expected_circulation() {
        let centre = V3::new(1.0, 1.0, 0.0);
        let (h, strength, radius) = (0.02, 0.001, 0.35);
        let scene = |s: Real| {
            format!(
                r#"{{"forces": {{"buoyancy": 0, "fields": [{{"type": "vortex", "center": [1, 1],
                     "strength": {s}, "radius": {radius}}}]}}, "sources": [], "layers": {{"levels": 3}},
                     "energy": {{"lambda": 0}}, {CONVERGED}}}"#
            )
        };
        let mut results = Vec::new();
        for s in [strength, -strength] {
            let mut sim = filled_2d(&scene(s), h);
            let mut st = FrameStats::default();
            sim.substep(&mut st).unwrap();
            let rho = 1.0 / (h * h);
            for r in [0.5 * radius, radius] {
                let q: Real = r / radius;
                let want = std::f64::consts::TAU * r * s * rho * q * (0.5 * (1.0 - q * q)).exp();
                let got = circulation(&sim, &sim.c_force, centre, r);
                eprintln!(
                    "vortex S = {s}, r = {r}: projected circulation {got:.5}, expected {want:.5}"
                );
                assert!((got / want - 1.0).abs() < 0.05, "r = {r}: {got} vs {want}");
                let moved = circulation(&sim, &sim.c, centre, r);
                let dt = sim.scene.substep_dt();
                eprintln!(
                    "  after one substep {moved:.6}, Δt × expected {:.6}",
                    dt * want
                );
                assert!(
                    (moved / (dt * want) - 1.0).abs() < 0.05,
                    "after a substep {moved} vs {}",
                    dt * want
                );
            }
            results.push(circulation(&sim, &sim.c_force, centre, radius));
        }
        assert!((results[0] + results[1]).abs() < 1e-9 * results[0].abs());
    }

    /// An attractor pulls an off-centre blob of smoke towards its centre, a repeller
    /// (negative strength) pushes it away; the noise field stirs smoke at rest (kinetic energy
    /// grows from zero) and its seed changes the flow.
    #[test]
    fn attractors_pull_repellers_push_and_noise_stirs() {
        let blob = |extra: &str| {
            let s = scene_2d(extra);
            let mut sim = real_sim(&s);
            let mut g = crate::math::SplitMix64::new(5);
            for k in 0..400 {
                let x = V3::new(0.6 + 0.2 * g.uniform(), 0.9 + 0.2 * g.uniform(), 0.0);
                sim.particles.pos.push(x);
                sim.particles.id.push(k);
                sim.particles.age.push(0.0);
            }
            sim
        };
        let mean_x = |sim: &Sim| {
            sim.particles.pos.iter().map(|p| p[0]).sum::<Real>() / sim.particles.len() as Real
        };
        let field = |s: Real| {
            format!(
                r#"{{"forces": {{"buoyancy": 0, "fields": [{{"type": "attractor", "center": [1.2, 1.0],
                     "strength": {s}, "radius": 0.8}}]}}, "sources": []}}"#
            )
        };
        let mut shift = Vec::new();
        for s in [0.002, -0.002] {
            let mut sim = blob(&field(s));
            let before = mean_x(&sim);
            for _ in 0..4 {
                sim.step().unwrap();
            }
            shift.push(mean_x(&sim) - before);
        }
        eprintln!(
            "attractor: mean x moved {:.4}, repeller {:.4}",
            shift[0], shift[1]
        );
        assert!(shift[0] > 1e-3, "attractor moved the blob by {}", shift[0]);
        assert!(shift[1] < -1e-3, "repeller moved the blob by {}", shift[1]);

        let noise = |seed: u64| {
            let mut sim = filled_2d(
                &format!(
                    r#"{{"forces": {{"buoyancy": 0, "fields": [{{"type": "noise", "amplitude": 0.001,
                         "scale": 0.5, "seed": {seed}}}]}}, "sources": []}}"#
                ),
                0.05,
            );
            sim.step().unwrap();
            sim.c.clone()
        };
        let (a, b) = (noise(1), noise(2));
        let norm = |c: &[Real]| c.iter().map(|v| v * v).sum::<Real>().sqrt();
        assert!(norm(&a) > 0.0);
        let d: Vec<Real> = a.iter().zip(&b).map(|(x, y)| x - y).collect();
        assert!(
            norm(&d) > 0.1 * norm(&a),
            "seeds 1 and 2 give nearly the same flow"
        );
    }

    /// Fields with zero strength or amplitude leave the simulation bit-identical to a scene
    /// without them (also with buoyancy on), and a bad field is refused by name.
    #[test]
    fn zero_strength_fields_change_no_bit_and_bad_fields_are_named() {
        let run_real = |extra: &str| {
            let s = scene_2d(extra);
            let mut sim = real_sim(&s);
            for _ in 0..3 {
                sim.step().unwrap();
            }
            bits(&sim)
        };
        let none = run_real("");
        let zero = run_real(
            r#"{"forces": {"buoyancy": 0.01, "fields": [
                 {"type": "vortex", "center": [1, 1], "strength": 0, "radius": 0.3},
                 {"type": "attractor", "center": [1, 1], "strength": 0, "radius": 0.3},
                 {"type": "noise", "amplitude": 0, "scale": 0.3}]}}"#,
        );
        assert_eq!(none, zero);
        let some = run_real(
            r#"{"forces": {"buoyancy": 0.01, "fields": [{"type": "vortex", "center": [1, 1], "strength": 0.01, "radius": 0.3}]}}"#,
        );
        assert_ne!(none, some);

        // JSON has no NaN or infinity: an out-of-range number is refused by the parser with
        // its key path, and values that are not finite otherwise (set by code) by problems().
        let e = Scene::parse(
            r#"{"forces": {"fields": [{"type": "vortex", "center": [1, 1], "strength": 1e999, "radius": 0.3}]}}"#,
            "s.json",
        )
        .unwrap_err();
        assert!(e.contains("forces.fields[0].strength"), "{e}");
        let mut bad = Scene::parse(
            r#"{"dimension": 2, "domain": {"min": [0, 0], "max": [2, 2]},
                "forces": {"fields": [{"type": "vortex", "center": [1, 1], "strength": 1, "radius": 0.3},
                                      {"type": "attractor", "center": [1], "strength": 1, "radius": -1}]}}"#,
            "s.json",
        )
        .unwrap();
        if let crate::smoke::sim::fields::Field::Vortex { strength, .. } = &mut bad.forces.fields[0]
        {
            *strength = Real::NAN;
        }
        let p = bad.problems().join("; ");
        for want in [
            "forces.fields[0].strength must be finite",
            "forces.fields[1].center: expected 2 or 3 numbers",
            "forces.fields[1].radius must be positive",
        ] {
            assert!(p.contains(want), "{want:?} not in {p}");
        }
        for (json, want) in [
            (
                r#"{"forces": {"fields": [{"type": "vortex", "center": [1, 1], "strenght": 1, "radius": 1}]}}"#,
                "strenght",
            ),
            (r#"{"forces": {"fields": [{"type": "swirl"}]}}"#, "swirl"),
        ] {
            let e = Scene::parse(json, "s.json").unwrap_err();
            assert!(e.contains(want) && e.contains("forces.fields"), "{e}");
        }
    }

    fn mock_for(s: &Scene) -> Box<dyn Model> {
        let (lo, hi) = s.bounds();
        Box::new(Mock::lattice(s.dimension, lo, hi, s.layers.levels, s.phi))
    }

    fn run(s: &Scene, frames: usize) -> Sim {
        let mut sim = Sim::new(s, mock_for(s), Vec::new()).unwrap();
        for _ in 0..frames {
            sim.step().unwrap();
        }
        sim
    }

    fn bits(sim: &Sim) -> (Vec<u64>, Vec<u64>, Vec<u64>) {
        (
            sim.c.iter().map(|v| v.to_bits()).collect(),
            sim.particles
                .pos
                .iter()
                .flat_map(|p| p.0)
                .map(|v| v.to_bits())
                .collect(),
            sim.particles.id.clone(),
        )
    }

    #[test]
    fn buoyancy_lifts_the_plume_and_the_emitter_rate_is_kept() {
        let s = scene_2d("");
        let mut sim = Sim::new(&s, mock_for(&s), Vec::new()).unwrap();
        let mut emitted = 0;
        for _ in 0..6 {
            emitted += sim.step().unwrap().emitted;
        }
        // 400/s over 6 frames of 0.05 s.
        assert_eq!(emitted, 120);
        assert!(sim.c.iter().any(|&c| c != 0.0));
        let u: Real = sim.particles.pos.iter().map(|&x| sim.velocity(x)[1]).sum();
        assert!(u > 0.0, "mean upward velocity at the particles {u}");
    }

    #[test]
    fn checkpoint_then_resume_is_bitwise_identical() {
        let s = scene_2d("");
        let full = run(&s, 8);
        let half = run(&s, 3);
        let bytes = half.to_checkpoint().to_bytes();
        let mut resumed = Sim::new(&s, mock_for(&s), Vec::new()).unwrap();
        resumed
            .restore(&Checkpoint::from_bytes(&bytes).unwrap())
            .unwrap();
        for _ in 3..8 {
            resumed.step().unwrap();
        }
        assert_eq!(bits(&full), bits(&resumed));
        assert_eq!(full.particles.age, resumed.particles.age);
    }

    #[test]
    fn one_and_two_threads_give_the_same_bits() {
        let s = scene_2d(r#"{"coverage": {"strategy": "particles"}}"#);
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let two = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let a = one.install(|| bits(&run(&s, 6)));
        let b = two.install(|| bits(&run(&s, 6)));
        assert_eq!(a, b);
    }

    #[test]
    fn particles_entering_a_static_sphere_are_pushed_out() {
        let s = scene_2d(
            r#"{"forces": {"buoyancy": 0}, "obstacles": [{"type": "sphere", "center": [1.0, 1.0], "radius": 0.3}]}"#,
        );
        let (lo, hi) = s.bounds();
        let mut m = Mock::lattice(2, lo, hi, 1, 0.5);
        // Flow straight up through the sphere: a rotation about a far centre.
        m.rotation = Some((V3::new(-20.0, 0.4, 0.0), 0.05));
        let mut scene = s.clone();
        scene.sources[0].rate = 0.0;
        let obst = crate::smoke::sim::scene::load_obstacles(
            &scene,
            std::path::Path::new("."),
            &mut Vec::new(),
        )
        .unwrap();
        let mut sim = Sim::new(&scene, Box::new(m), obst).unwrap();
        sim.particles = Particles {
            pos: vec![V3::new(1.0, 0.6, 0.0), V3::new(1.05, 0.65, 0.0)],
            id: vec![0, 1],
            age: vec![0.0, 0.0],
        };
        sim.next_id = 2;
        let sphere = PlacedShape::new(
            Shape::sphere(V3::new(1.0, 1.0, 0.0), 0.3).unwrap(),
            Transform::IDENTITY,
        );
        let mut seen_inside = 0.0;
        for _ in 0..10 {
            let st = sim.step().unwrap();
            seen_inside += st.inside_obstacle_fraction;
            for &x in &sim.particles.pos {
                assert!(
                    sphere.sdf(x) >= -1e-12,
                    "particle {x:?} inside at frame end"
                );
            }
        }
        assert!(
            seen_inside > 0.0,
            "the test flow must carry particles into the sphere"
        );
        assert_eq!(sim.particles.len(), 2);
    }

    #[test]
    fn coverage_strategies_select_the_expected_bases() {
        let base = r#"{"dimension": 2, "domain": {"min": [0, 0], "max": [2, 2]}, "layers": {"levels": 2}, "phi": 0.5"#;
        let mk = |cov: &str| Scene::parse(&format!("{base}, \"coverage\": {cov}}}"), "s").unwrap();
        let s = mk(r#"{"strategy": "regular"}"#);
        let (lo, hi) = s.bounds();
        let m = Mock::lattice(2, lo, hi, 2, 0.5);
        // Layer 0: centres 0.5, 1, 1.5 → 3×3; layer 1: 0.25…1.75 step 0.25 → 7×7.
        assert_eq!(m.len(), 9 + 49);
        assert!(coverage(&m, &s, &[], &[]).iter().all(|&a| a));

        let s = mk(r#"{"strategy": "boundaries", "boundary_distance": 0.3}"#);
        let a = coverage(&m, &s, &[], &[]);
        for i in 0..m.len() {
            let c = m.centre(i);
            let d = c[0].min(c[1]).min(2.0 - c[0]).min(2.0 - c[1]);
            assert_eq!(a[i], m.layer[i] == 0 || d <= 0.3, "basis {i} at {c:?}");
        }
        // Only the outer ring of layer 1 (24 of 49) is on.
        assert_eq!(a.iter().filter(|&&x| x).count(), 9 + 24);
        // An obstacle adds the fine bases around it.
        let ob = PlacedShape::new(
            Shape::sphere(V3::new(1.0, 1.0, 0.0), 0.2).unwrap(),
            Transform::IDENTITY,
        );
        let b = coverage(&m, &s, &[], &[ob]);
        let centre_fine = (0..m.len())
            .find(|&i| m.layer[i] == 1 && m.centre(i) == V3::new(1.0, 1.0, 0.0))
            .unwrap();
        assert!(!a[centre_fine] && b[centre_fine]);

        let s = mk(r#"{"strategy": "particles", "particle_margin": 0.0}"#);
        let p = [V3::new(0.3, 0.3, 0.0)];
        let a = coverage(&m, &s, &p, &[]);
        for i in 0..m.len() {
            let c = m.centre(i);
            let h = m.half[i];
            let want = (p[0][0] - c[0]).abs() <= h && (p[0][1] - c[1]).abs() <= h;
            assert_eq!(a[i], want, "basis {i} at {c:?}");
        }
        // Layer 0 supports are [c−0.5, c+0.5]: only the one at 0.5 contains 0.3 per axis;
        // layer 1 (half 0.25): centres 0.25 and 0.5 per axis.
        assert_eq!(a.iter().filter(|&&x| x).count(), 1 + 4);
        let s = mk(r#"{"strategy": "particles", "particle_margin": 0.3}"#);
        assert_eq!(
            coverage(&m, &s, &p, &[]).iter().filter(|&&x| x).count(),
            4 + 9
        );

        let s = mk(r#"{"strategy": "view", "camera": [0, 0, 0], "view_distance": [0.8]}"#);
        let a = coverage(&m, &s, &[], &[]);
        for i in 0..m.len() {
            let c = m.centre(i);
            assert_eq!(a[i], m.layer[i] == 0 || c.norm() <= 0.8, "basis {i}");
        }
        assert_eq!(a.iter().filter(|&&x| x).count(), 9 + 6);
    }

    #[test]
    fn coverage_switch_off_zeroes_coefficients() {
        let s = scene_2d(r#"{"coverage": {"strategy": "particles"}, "forces": {"buoyancy": 2}}"#);
        let mut sim = run(&s, 4);
        let active = sim.model.active().to_vec();
        assert!(active.iter().any(|&a| !a) && active.iter().any(|&a| a));
        for (i, &a) in active.iter().enumerate() {
            if !a {
                assert_eq!(sim.c[i], 0.0);
            }
        }
        sim.particles = Particles::default();
        sim.emitters.clear();
        sim.step().unwrap();
        assert!(sim.c.iter().all(|&c| c == 0.0));
    }

    #[test]
    fn divergence_is_zero_for_the_mock_bases_and_one_for_x() {
        let s = scene_2d("");
        let (lo, hi) = s.bounds();
        let m = Mock::lattice(2, lo, hi, 2, 0.5);
        let c: Vec<Real> = (0..m.len()).map(|i| ((i * 7 % 5) as Real) - 2.0).collect();
        let u = |x: V3| m.velocity(&c, x);
        let d = divergence(&u, lo, hi, 40, 2, 1e-5);
        assert!(d.u_rms > 1.0);
        assert!(d.relative_max < 1e-6, "{d:?}");
        let ux = |x: V3| V3::new(x[0], 0.0, 0.0);
        let d = divergence(&ux, V3::ZERO, V3::new(1.0, 1.0, 1.0), 10, 3, 1e-3);
        assert!(
            (d.max_abs - 1.0).abs() < 1e-9 && (d.rms - 1.0).abs() < 1e-9,
            "{d:?}"
        );
    }

    #[test]
    fn spectrum_of_one_fourier_mode_peaks_at_its_wavenumber() {
        for dim in [2, 3] {
            let l = 2.0;
            let u = |x: V3| {
                V3::new(
                    0.0,
                    (2.0 * std::f64::consts::PI * 3.0 * x[0] / l).sin(),
                    0.0,
                )
            };
            let sp = spectrum(&u, V3::ZERO, V3::new(l, l, l), 16, dim);
            let peak = (0..sp.e.len())
                .max_by(|&a, &b| sp.e[a].total_cmp(&sp.e[b]))
                .unwrap();
            assert_eq!(peak + 1, 3, "dim {dim}: {:?}", sp.e);
            assert!((sp.k[peak] - 2.0 * std::f64::consts::PI * 3.0 / l).abs() < 1e-12);
            // Parseval: ½⟨u²⟩ = ¼ all in that shell.
            assert!((sp.e[peak] - 0.25).abs() < 1e-9, "{}", sp.e[peak]);
            let rest: Real = sp.e.iter().sum::<Real>() - sp.e[peak];
            assert!(rest < 1e-20);
        }
        // A k^-5/3 energy spectrum built from modes fits its slope.
        let u = |x: V3| {
            let mut v = 0.0;
            for m in 1..8 {
                let a = (m as Real).powf(-5.0 / 6.0);
                v += a * (2.0 * std::f64::consts::PI * m as Real * x[0]).sin();
            }
            V3::new(0.0, v, 0.0)
        };
        let sp = spectrum(&u, V3::ZERO, V3::new(1.0, 1.0, 1.0), 16, 2);
        assert!((sp.slope + 5.0 / 3.0).abs() < 1e-6, "{}", sp.slope);
    }

    fn real_sim(s: &Scene) -> Sim {
        let obst =
            crate::smoke::sim::scene::load_obstacles(s, std::path::Path::new("."), &mut Vec::new())
                .unwrap();
        let model = crate::smoke::model::factory::build_model(s).unwrap();
        Sim::new(s, model, obst).unwrap()
    }

    /// §3.6.1 with the real 2D model: bases reaching into a static sphere are warped out of
    /// it or switched off; no active basis keeps its centre inside; a plume rising into the
    /// sphere keeps only a small fraction of its particles inside it (they are pushed out
    /// after each substep; the fraction is measured before that).
    #[test]
    fn smoke_sim_static_sphere_deforms_bases_and_keeps_smoke_out() {
        let s = scene_2d(
            r#"{"obstacles": [{"type": "sphere", "center": [1.0, 1.0], "radius": 0.3}], "forces": {"buoyancy": 0.05}}"#,
        );
        let mut sim = real_sim(&s);
        assert!(sim.warped > 0, "no basis was deformed");
        assert!(sim.blocked.iter().any(|&b| b), "no basis was dropped");
        let sphere = PlacedShape::new(
            Shape::sphere(V3::new(1.0, 1.0, 0.0), 0.3).unwrap(),
            Transform::IDENTITY,
        );
        let mut worst: Real = 0.0;
        for _ in 0..30 {
            let st = sim.step().unwrap();
            worst = worst.max(st.inside_obstacle_fraction);
            for (i, &a) in sim.model.active().iter().enumerate() {
                if a {
                    assert!(
                        sphere.sdf(sim.model.centre(i)) > 0.0,
                        "active basis {i} inside"
                    );
                }
            }
        }
        let above = sim.particles.pos.iter().filter(|p| p.0[1] > 0.7).count();
        eprintln!(
            "static sphere: {} warped, {} dropped, worst inside fraction {worst:.4}, {above} of {} particles above y = 0.7",
            sim.warped,
            sim.blocked.iter().filter(|&&b| b).count(),
            sim.particles.len()
        );
        assert!(above > 0, "the plume did not reach the sphere");
        assert!(worst < 0.05, "inside fraction {worst}");
        for p in &sim.particles.pos {
            assert!(sphere.sdf(*p) >= -1e-9);
        }
    }

    /// Eq. 3.29 with rotation keys, real 2D model: a paddle turning counter-clockwise
    /// about its centre gives the coupled flow a positive circulation around it and an
    /// upward velocity above its right half (where its surface rises) and downward above its
    /// left; turned the other way, both change sign; a paddle whose angle is held couples
    /// nothing.
    #[test]
    fn a_rotating_paddle_imparts_tangential_velocity_of_its_sense() {
        let paddle = |deg: Real| {
            let s = scene_2d(&format!(
                r#"{{"forces": {{"buoyancy": 0}}, "sources": [], "sigma": 0.15, {CONVERGED},
                    "obstacles": [{{"type": "box", "min": [0.6, 0.95], "max": [1.4, 1.05],
                                   "path": [{{"t": 0, "rotation_deg": [0, 0, 0]}},
                                            {{"t": 1, "rotation_deg": [0, 0, {deg}]}}]}}]}}"#
            ));
            let mut sim = real_sim(&s);
            let mut st = FrameStats::default();
            sim.substep(&mut st).unwrap();
            let gamma = circulation(&sim, &sim.c_boundary, V3::new(1.0, 1.0, 0.0), 0.5);
            let above_right = sim
                .model
                .velocity(&sim.c_boundary, V3::new(1.25, 1.12, 0.0));
            let above_left = sim
                .model
                .velocity(&sim.c_boundary, V3::new(0.75, 1.12, 0.0));
            (gamma, above_right, above_left)
        };
        let (g, r, l) = paddle(90.0);
        eprintln!("paddle ω = +π/2: circulation {g:.4}, v above right {r:?}, above left {l:?}");
        assert!(g > 0.0 && r[1] > 0.0 && l[1] < 0.0, "{g} {r:?} {l:?}");
        let (g2, r2, _) = paddle(-90.0);
        eprintln!("paddle ω = −π/2: circulation {g2:.4}, v above right {r2:?}");
        assert!(g2 < 0.0 && r2[1] < 0.0, "{g2} {r2:?}");
        // Opposite senses are mirror images, but the lattice (its layer offsets, Eq. 3.28)
        // is not mirror-symmetric about the paddle: measured 8.4 % apart with converged CG.
        assert!((g + g2).abs() < 0.15 * g.abs(), "{g} vs {g2}");
        let (g0, r0, _) = paddle(0.0);
        assert_eq!((g0, r0), (0.0, V3::ZERO));
    }

    /// An OBJ box [lo, hi] with outward faces.
    fn box_obj(lo: V3, hi: V3) -> String {
        let mut t = String::new();
        for k in 0..8 {
            let c = |a: usize| if k >> a & 1 == 1 { hi[a] } else { lo[a] };
            t += &format!("v {} {} {}\n", c(0), c(1), c(2));
        }
        // Vertex k has bits (x, y, z), as the cube of the mesh reader's tests; OBJ counts from 1.
        for q in crate::io::mesh::tests::QUADS {
            let f = q.map(|i| i + 1);
            t += &format!(
                "f {} {} {}\nf {} {} {}\n",
                f[0], f[1], f[2], f[0], f[2], f[3]
            );
        }
        t
    }

    /// A per-frame mesh sequence (`file` with a frame pattern) couples like the keyframed
    /// path it samples: a box moving +x by 0.02 per frame, written as rock_0000..0004.obj,
    /// gives nearly the coupled flow of the same box on a linear path (the blend of two
    /// frames' distances is the moved distance wherever one face is closest; measured 2.2 %
    /// apart in the coupling coefficients), pushes the
    /// smoke ahead of it along +x, and a missing frame file stops the run naming it.
    #[test]
    fn a_mesh_sequence_couples_like_the_path_it_samples() {
        let dir = tempfile::tempdir().unwrap();
        let (lo, hi) = (V3::new(0.4, 0.7, -1.0), V3::new(1.0, 1.3, 1.0));
        for f in 0..5 {
            let off = V3::new(0.02 * f as Real, 0.0, 0.0);
            std::fs::write(
                dir.path().join(format!("rock_{f:04}.obj")),
                box_obj(lo + off, hi + off),
            )
            .unwrap();
        }
        let dt = 0.05;
        let obstacle = |o: &str| {
            let s = scene_2d(&format!(
                r#"{{"forces": {{"buoyancy": 0}}, "sources": [], "sigma": 0.1, "obstacles": [{o}]}}"#
            ));
            let obst =
                crate::smoke::sim::scene::load_obstacles(&s, dir.path(), &mut Vec::new()).unwrap();
            Sim::new(
                &s,
                crate::smoke::model::factory::build_model(&s).unwrap(),
                obst,
            )
            .unwrap()
        };
        let mut seq = obstacle(r#"{"type": "mesh", "file": "rock_{:04}.obj"}"#);
        let mut path = obstacle(&format!(
            r#"{{"type": "mesh", "file": "rock_0000.obj", "path": [{{"t": 0, "translation": [0, 0]}}, {{"t": {}, "translation": [0.08, 0]}}]}}"#,
            4.0 * dt
        ));
        assert!(!seq.obstacles[0].is_static());
        for _ in 0..2 {
            seq.step().unwrap();
            path.step().unwrap();
        }
        let norm = |c: &[Real]| c.iter().map(|v| v * v).sum::<Real>().sqrt();
        let d: Vec<Real> = seq
            .c_boundary
            .iter()
            .zip(&path.c_boundary)
            .map(|(a, b)| a - b)
            .collect();
        let rel = norm(&d) / norm(&path.c_boundary);
        let ahead = seq
            .model
            .velocity(&seq.c_boundary, V3::new(1.04 + 0.04, 1.0, 0.0));
        eprintln!("mesh sequence vs path: relative coupling difference {rel:.4}, velocity ahead {ahead:?}");
        assert!(norm(&path.c_boundary) > 0.0);
        assert!(rel < 0.05, "{rel}");
        assert!(ahead[0] > 0.0, "{ahead:?}");
        // Frame 3 → 4 needs rock_0004.obj; without it frame 4 fails, naming the file.
        std::fs::remove_file(dir.path().join("rock_0004.obj")).unwrap();
        seq.step().unwrap();
        let e = seq.step().unwrap_err().to_string();
        assert!(
            e.contains("obstacles[0]") && e.contains("frame 4") && e.contains("rock_0004.obj"),
            "{e}"
        );
    }

    /// §3.6.2 with the real 2D model: a sphere moving along +x through resting smoke
    /// pushes the particles in front of it along +x (Figure 3.13).
    #[test]
    fn smoke_sim_moving_obstacle_pushes_smoke_in_its_direction_of_motion() {
        let s = scene_2d(
            r#"{"forces": {"buoyancy": 0}, "sources": [], "sigma": 0.2,
                "obstacles": [{"type": "sphere", "center": [0.6, 1.0], "radius": 0.2,
                               "path": [{"t": 0, "translation": [0, 0]}, {"t": 10, "translation": [5, 0]}]}]}"#,
        );
        let mut sim = real_sim(&s);
        // Particles in a patch just ahead of the sphere.
        let mut pos = Vec::new();
        for j in 0..9 {
            for i in 0..9 {
                pos.push(V3::new(
                    0.85 + 0.02 * i as Real,
                    0.92 + 0.02 * j as Real,
                    0.0,
                ));
            }
        }
        let n = pos.len();
        sim.particles = Particles {
            pos: pos.clone(),
            id: (0..n as u64).collect(),
            age: vec![0.0; n],
        };
        sim.next_id = n as u64;
        let st = sim.step().unwrap();
        assert!(st.boundary_samples > 0 && st.boundary_l1 > 0.0);
        let (mut dx, mut dy) = (0.0, 0.0);
        for (a, b) in pos.iter().zip(&sim.particles.pos) {
            dx += b.0[0] - a.0[0];
            dy += (b.0[1] - a.0[1]).abs();
        }
        dx /= n as Real;
        dy /= n as Real;
        eprintln!("moving sphere (0.5 units/s): mean particle dx {dx:.2e}, mean |dy| {dy:.2e} over one frame");
        assert!(dx > 0.0, "smoke was not pushed forward: dx {dx}");
        assert!(
            dx > dy,
            "push is not along the motion: dx {dx} vs |dy| {dy}"
        );
        // §3.6.2: the boundary flow lives on the bases within σ of the obstacle only (the
        // sphere is at x = 0.6 + 0.5 t now), while active bases exist beyond that band.
        let centre = V3::new(0.6 + 0.5 * sim.time(), 1.0, 0.0);
        let reach = |i: usize| {
            let (c, h) = (sim.model.centre(i), sim.model.support_half(i));
            let dx = ((c[0] - centre[0]).abs() - h[0]).max(0.0);
            let dy = ((c[1] - centre[1]).abs() - h[1]).max(0.0);
            (dx * dx + dy * dy).sqrt()
        };
        let (r, sigma) = (0.2, 0.2);
        let n_b = sim.model.len();
        let in_band = (0..n_b).filter(|&i| sim.c_boundary[i] != 0.0).count();
        assert!(in_band > 0);
        for i in (0..n_b).filter(|&i| sim.c_boundary[i] != 0.0) {
            assert!(
                reach(i) < r + sigma + 1e-9,
                "basis {i} outside the σ band carries boundary flow"
            );
        }
        let far_active = (0..n_b)
            .filter(|&i| sim.model.active()[i] && reach(i) > r + sigma)
            .count();
        assert!(
            far_active > 0,
            "the test needs active bases outside the band"
        );
        // The boundary flow enters the fluid interactions: transporting a lone fluid basis
        // ahead of the sphere by fluid + boundary coefficients moves it forward (+x), while
        // a zero interaction field leaves it in place.
        // The basis centred nearest the sphere's leading point.
        let front = centre + V3::new(r, 0.0, 0.0);
        let ahead = (0..n_b)
            .filter(|&i| sim.c_boundary[i] != 0.0)
            .min_by(|&a, &b| {
                let d = |i: usize| (sim.model.centre(i) - front).norm();
                d(a).total_cmp(&d(b))
            })
            .unwrap();
        let mut lone = vec![0.0; n_b];
        lone[ahead] = 1.0;
        let dt = 0.1;
        let (still, _) = sim.model.transport_by(&lone, &vec![0.0; n_b], dt).unwrap();
        assert_eq!(still, lone, "no interaction field, no motion");
        let by: Vec<Real> = sim.c_boundary.iter().map(|b| b * 50.0).collect();
        let (moved, _) = sim.model.transport_by(&lone, &by, dt).unwrap();
        let mean_x = |c: &[Real]| {
            let w: Real = c.iter().map(|v| v.abs()).sum();
            (0..n_b)
                .map(|i| c[i].abs() * sim.model.centre(i)[0])
                .sum::<Real>()
                / w
        };
        assert!(
            mean_x(&moved) > mean_x(&lone) + 1e-6,
            "boundary flow did not carry basis {ahead} at {:?} forward: {} -> {}",
            sim.model.centre(ahead),
            mean_x(&lone),
            mean_x(&moved)
        );
    }

    /// Extremes with the real 2D model: a lattice of exactly one basis, an obstacle that
    /// covers the emitter, and 2000 frames of a forced plume without blow-up.
    #[test]
    fn smoke_sim_extremes_one_basis_covered_emitter_and_2000_frames() {
        // One basis: the unit square holds exactly one k = 1 support at φ = 1/2.
        let s = scene_2d(
            r#"{"domain": {"min": [0, 0], "max": [1, 1]}, "phi": 0.5, "layers": {"levels": 1},
                "sources": [{"shape": "sphere", "center": [0.5, 0.3], "radius": 0.1, "rate": 400}]}"#,
        );
        let mut sim = real_sim(&s);
        assert_eq!(sim.model.len(), 1);
        for _ in 0..20 {
            let st = sim.step().unwrap();
            assert!(st.coefficient_l1.is_finite());
        }
        assert!(sim.c[0] != 0.0, "buoyancy did not reach the single basis");
        // The emitter lies inside an obstacle: particles are pushed out, none stays inside.
        let s =
            scene_2d(r#"{"obstacles": [{"type": "sphere", "center": [1.0, 0.4], "radius": 0.3}]}"#);
        let mut sim = real_sim(&s);
        let sphere = PlacedShape::new(
            Shape::sphere(V3::new(1.0, 0.4, 0.0), 0.3).unwrap(),
            Transform::IDENTITY,
        );
        for _ in 0..10 {
            sim.step().unwrap();
        }
        assert!(!sim.particles.is_empty());
        assert!(sim.particles.pos.iter().all(|p| sphere.sdf(*p) >= -1e-9));
        // 2000 frames: the source stops after 2 s, so the forcing (buoyancy per particle)
        // becomes constant; energy leaves through the finest layer of the cascade. A linear
        // system with constant forcing and dissipation settles; an instability would grow
        // without bound.
        let s = scene_2d(
            r#"{"domain": {"min": [0, 0], "max": [1, 1]}, "layers": {"levels": 2}, "substeps": 1,
                "energy": {"lambda": 0.2},
                "sources": [{"shape": "sphere", "center": [0.5, 0.2], "radius": 0.08, "rate": 100, "end": 2.0}]}"#,
        );
        let mut sim = real_sim(&s);
        let mut l1 = Vec::new();
        for _ in 0..2000 {
            let st = sim.step().unwrap();
            assert!(st.coefficient_l1.is_finite());
            l1.push(st.coefficient_l1);
        }
        let peak_early = l1[..1000].iter().cloned().fold(0.0, Real::max);
        let peak_late = l1[1000..].iter().cloned().fold(0.0, Real::max);
        eprintln!(
            "2000 frames: peak Σ|c| {peak_early:.3} (frames 1-1000), {peak_late:.3} (1001-2000), {} particles",
            sim.particles.len()
        );
        assert!(peak_early > 0.0);
        assert!(peak_late < 2.0 * peak_early, "{peak_late} vs {peak_early}");
    }
}
