//! One `upres` run in memory: the whole of Figure 2.2 per frame, on owned state.
//!
//! [`Upres::step`] takes the next coarse frame and produces the surface of that frame:
//! first frame (or after the liquid vanished): initialisation (§2.3.2) and
//! `init_iterations` maintenance iterations; later frames: advection (Eq. 2.4) and
//! `iterations` maintenance iterations; then normals, curvature (Eq. 2.13) and the waves
//! (Algorithm 2.2, Eqs. 2.14–2.15) with automatic sub-stepping. The state is
//! checkpointable bit-exactly ([`Upres::to_checkpoint`]).

use std::time::Instant;

use serde::Serialize;

use super::band::Band;
use super::correspondence::{displacements, MatchError, Matching};
use super::curvature::curvature;
use super::ghost::{Extended, Mirror};
use super::kernel::surface_weights_first;
use super::laplacian::laplacian;
use super::params::{Lengths, Params};
use super::surface::{Surface, SurfaceParams};
use super::wave::{self, WaveParams, WaveState};
// wrinkles (§2.C)
use super::wrinkle::{self, Deformation, Model, WrinkleState, WrinkleStats};
use crate::geom::V3;
use crate::io::checkpoint::Checkpoint;
use crate::io::particles::ParticleFrame;
use crate::math::Real;
use crate::spatial::Grid;

/// Per-frame numbers for the run report (the columns of Table 2.1 and more).
#[derive(Clone, Debug, Default, Serialize)]
pub struct FrameStats {
    pub coarse_particles: usize,
    pub surface_points: usize,
    pub ghosts: usize,
    pub inserted: usize,
    pub deleted: usize,
    /// Of `deleted`: outside the band or excluded by a boundary / the newer of a close pair.
    pub deleted_band: usize,
    pub deleted_close: usize,
    pub iterations: usize,
    pub initialised: bool,
    pub matching: Option<Matching>,
    pub wave_substeps: usize,
    pub advection_s: Real,
    pub regularisation_s: Real,
    pub curvature_s: Real,
    pub laplacian_s: Real,
    pub wave_s: Real,
    /// Sub-stages of regularisation: band, normals, normal step, tangent step, deletion, insertion.
    pub regularisation_stages_s: [Real; 6],
    /// `--model wrinkles` only: iterations, final change, convergence (§2.C).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub wrinkles: Option<WrinkleStats>,
}

/// Per-point outputs of the last frame.
#[derive(Clone, Debug, Default)]
pub struct Outputs {
    pub normals: Vec<V3>,
    pub curvature: Vec<Real>,
}

/// The run state.
#[derive(Clone, Debug)]
pub struct Upres {
    pub lengths: Lengths,
    pub surface_params: SurfaceParams,
    pub wave_params: WaveParams,
    params: Params,
    pub surface: Surface,
    pub waves: WaveState,
    /// Wrinkle heights (`--model wrinkles`, §2.C).
    pub wrinkles: WrinkleState,
    /// Wave time (frames).
    pub time: Real,
    pub prev: Option<ParticleFrame>,
    pub out: Outputs,
}

fn v3s(p: &[[Real; 3]]) -> Vec<V3> {
    p.iter().map(|&a| V3(a)).collect()
}

impl Upres {
    /// A run with resolved parameters and λc.
    pub fn new(params: &Params, lambda_c: Real) -> Self {
        let lengths = params.lengths(lambda_c);
        let sp = params.surface(&lengths);
        let lf = lengths.lambda_f;
        let base = WaveParams::for_scales(lf, lambda_c, params.curvature_radius);
        let speed = params.wave_speed.unwrap_or(2.0 * lf);
        let max_amplitude = params.max_amplitude.unwrap_or(base.max_amplitude);
        let seed_max = params.seed_max.unwrap_or(0.5 * max_amplitude);
        let wp = WaveParams {
            speed,
            damping: params.damping,
            seed_freq: params.seed_frequency.unwrap_or(base.seed_freq),
            octaves: params.octaves,
            max_amplitude,
            max_freq: params.max_frequency.unwrap_or(4.0 * speed / lf),
            seed_step: params.seed_step.unwrap_or(seed_max / 20.0),
            seed_max,
            c_min: params.curvature_min.unwrap_or(base.c_min),
            c_max: params.curvature_max.unwrap_or(base.c_max),
        };
        Upres {
            lengths,
            surface_params: sp,
            wave_params: wp,
            params: params.clone(),
            surface: Surface::default(),
            waves: WaveState::default(),
            wrinkles: WrinkleState::default(),
            time: 0.0,
            prev: None,
            out: Outputs::default(),
        }
    }

    /// Wave sub-steps per frame (CFL-type bound c·Δt ≲ λf).
    pub fn substeps(&self) -> usize {
        wave::substeps(1.0, self.wave_params.speed, self.lengths.lambda_f)
    }

    /// Processes the next coarse frame (one frame after the previous one).
    pub fn step(
        &mut self,
        coarse: &ParticleFrame,
        bounds: &[&dyn Mirror],
    ) -> Result<FrameStats, MatchError> {
        self.step_over(coarse, bounds, 1.0)
    }

    /// Processes the next coarse frame, `frames` frames after the previous one read (the
    /// gap of a stepped or skipping sequence: velocities in the files carry particles over
    /// `frames · frame_time`).
    pub fn step_over(
        &mut self,
        coarse: &ParticleFrame,
        bounds: &[&dyn Mirror],
        frames: Real,
    ) -> Result<FrameStats, MatchError> {
        let mut st = FrameStats {
            coarse_particles: coarse.len(),
            ..Default::default()
        };
        let cur = v3s(&coarse.positions);
        let band = Band::new(&cur, self.params.band(&self.lengths));
        let t0 = Instant::now();
        if coarse.is_empty() {
            // The liquid vanished: the surface empties and re-initialises when it returns.
            self.surface = Surface::default();
            self.waves = WaveState::default();
            self.wrinkles = WrinkleState::default();
            self.prev = Some(coarse.clone());
            self.out = Outputs::default();
            return Ok(st);
        }
        // wrinkles: the previous frame's surface, to measure its deformation by advection.
        let wrinkles = self.params.model == Model::Wrinkles;
        let mut deform: Vec<Option<Deformation>> = Vec::new();
        let old_serial = self.surface.next_serial;
        let (ancestry, ms) = match (&self.prev, self.surface.is_empty()) {
            (Some(prev), false) => {
                let d = displacements(prev, coarse, self.params.frame_time * frames)?;
                st.matching = Some(d.matching);
                let disp: Vec<Option<V3>> = d.of_previous.iter().map(|o| o.map(V3)).collect();
                let before = wrinkles.then(|| self.surface.pos.clone());
                self.surface
                    .advect(&v3s(&prev.positions), &disp, &self.surface_params);
                if let Some(before) = before {
                    deform = wrinkle::deformations(
                        &before,
                        &self.surface.normal,
                        &self.surface.pos,
                        self.params.laplacian_radius * self.lengths.lambda_f,
                    );
                }
                st.advection_s = t0.elapsed().as_secs_f64();
                self.surface
                    .maintain(&band, bounds, &self.surface_params, self.params.iterations)
            }
            _ => {
                st.initialised = true;
                self.surface = Surface::seeded(&band, &self.surface_params);
                self.waves = WaveState::default();
                self.wrinkles = WrinkleState::default();
                self.surface.maintain(
                    &band,
                    bounds,
                    &self.surface_params,
                    self.params.init_iterations,
                )
            }
        };
        self.waves = if self.waves.is_empty() {
            WaveState::new(ancestry.len())
        } else {
            let src: Vec<Option<usize>> = ancestry.iter().map(|&a| Some(a as usize)).collect();
            self.waves.remap(&src)
        };
        // wrinkles: heights follow the points; new points have no previous area (c = 0).
        if wrinkles {
            self.wrinkles = if self.wrinkles.is_empty() {
                WrinkleState::new(ancestry.len())
            } else {
                self.wrinkles.remap(&ancestry)
            };
            deform = (0..ancestry.len())
                .map(|k| {
                    let old = self.surface.serial[k] < old_serial;
                    deform
                        .get(ancestry[k] as usize)
                        .copied()
                        .flatten()
                        .filter(|_| old)
                })
                .collect();
        }
        st.iterations = ms.iterations;
        st.inserted = ms.inserted;
        st.deleted = ms.deleted;
        st.deleted_band = ms.deleted_band;
        st.deleted_close = ms.deleted_close;
        st.regularisation_s = ms.seconds;
        st.regularisation_stages_s = ms.stage_seconds;
        self.prev = Some(coarse.clone());

        // Normals at the final positions and curvature (Eq. 2.13).
        let t1 = Instant::now();
        let sp = self.surface_params;
        let (frame, nb_n) = self.surface.compute_normals(&band, bounds, &sp);
        self.surface.normal = frame.normals[..self.surface.len()].to_vec();
        st.ghosts = frame.ext.pos.len() - frame.ext.n_real;
        let rc = self.params.curvature_radius * self.lengths.lambda_c;
        // Same radius as the normals (the reference's 0.75λc for both): reuse their rows.
        let nb_c = if rc == sp.normal_radius && sp.max_neighbours.is_none() {
            nb_n
        } else {
            let grid = Grid::build(&frame.ext.pos, rc);
            surface_weights_first(&grid, rc, frame.ext.n_real)
        };
        let curv = curvature(&frame.ext.pos, &frame.normals, &nb_c);
        st.curvature_s = t1.elapsed().as_secs_f64();

        // Waves (Algorithm 2.2) with the Laplacian of Eq. 2.15 (or a variant).
        let t2 = Instant::now();
        if wrinkles {
            // wrinkles (§2.C) instead of waves: rows for reals and ghosts.
            let rl = self.params.laplacian_radius * self.lengths.lambda_f;
            let ext = Extended::build(&self.surface.pos, bounds, rl);
            let normals = ext.directions(&self.surface.normal);
            let grid = Grid::build(&ext.pos, rl);
            let nb = surface_weights_first(&grid, rl, ext.pos.len());
            let lf2 = self.lengths.lambda_f * self.lengths.lambda_f;
            let wp = wrinkle::WrinkleParams {
                alpha_h: self.params.alpha_h,
                alpha_laplacian: self.params.alpha_laplacian * lf2,
                tolerance: self.params.wrinkle_tolerance * self.lengths.lambda_f,
                max_iterations: self.params.wrinkle_max_iterations,
                seed: self.params.wrinkle_seed,
                relaxation: self.params.wrinkle_relaxation,
                max_height: self.wave_params.max_amplitude,
            };
            let salt = self.time.to_bits();
            st.wrinkles = Some(wrinkle::step(
                &mut self.wrinkles,
                &ext.pos,
                &normals,
                &ext.src,
                &nb,
                &deform,
                &self.surface.serial,
                salt,
                &wp,
            ));
            self.time += 1.0;
            st.wave_s = t2.elapsed().as_secs_f64();
            st.surface_points = self.surface.len();
            self.out = Outputs {
                normals: self.surface.normal.clone(),
                curvature: curv,
            };
            return Ok(st);
        }
        let rl = self.params.laplacian_radius * self.lengths.lambda_f;
        let ext = Extended::build(&self.surface.pos, bounds, rl);
        let normals = ext.directions(&self.surface.normal);
        let grid = Grid::build(&ext.pos, rl);
        let nb_l = surface_weights_first(&grid, rl, ext.n_real);
        let n = self.substeps();
        let dt = 1.0 / n as Real;
        let mut lap = vec![0.0; ext.n_real];
        for k in 0..n {
            // Δa is a per-frame step (Algorithm 2.2 line 3): the oscillator amplitudes move
            // once per frame, the oscillators themselves are evaluated every sub-step.
            if k == 0 {
                wave::seed(&mut self.waves, &curv, self.time, &self.wave_params);
            } else {
                wave::seed_oscillators(&mut self.waves, self.time, &self.wave_params);
            }
            let tl = Instant::now();
            let h = ext.scalars(&self.waves.h);
            laplacian(
                self.params.laplacian,
                &ext.pos,
                &normals,
                &h,
                &nb_l,
                &mut lap,
            );
            st.laplacian_s += tl.elapsed().as_secs_f64();
            wave::step(&mut self.waves, &lap, dt, &self.wave_params);
            self.time += dt;
        }
        st.wave_s = t2.elapsed().as_secs_f64() - st.laplacian_s;
        st.wave_substeps = n;
        st.surface_points = self.surface.len();
        self.out = Outputs {
            normals: self.surface.normal.clone(),
            curvature: curv,
        };
        Ok(st)
    }

    /// The displayed wave height per point.
    pub fn wave(&self) -> &[Real] {
        if self.params.model == Model::Wrinkles {
            return &self.wrinkles.h; // wrinkles
        }
        &self.waves.d
    }

    /// Everything needed to continue the run bit-exactly.
    pub fn to_checkpoint(&self) -> Checkpoint {
        let mut c = Checkpoint::default();
        let flat = |v: &[V3]| v.iter().flat_map(|p| p.0).collect::<Vec<_>>();
        c.floats.insert("pos".into(), flat(&self.surface.pos));
        c.floats.insert("normal".into(), flat(&self.surface.normal));
        c.floats.insert("time".into(), vec![self.time]);
        let w = &self.waves;
        for (k, v) in [
            ("h", &w.h),
            ("v", &w.v),
            ("d", &w.d),
            ("a", &w.a),
            ("s", &w.s),
        ] {
            c.floats.insert(format!("wave.{k}"), v.clone());
        }
        c.floats
            .insert("curvature".into(), self.out.curvature.clone());
        // wrinkles
        if !self.wrinkles.is_empty() {
            c.floats.insert("wrinkle.h".into(), self.wrinkles.h.clone());
            c.floats.insert(
                "wrinkle.slope_area".into(),
                self.wrinkles.slope_area.clone(),
            );
        }
        c.ints.insert("serial".into(), self.surface.serial.clone());
        c.ints
            .insert("next_serial".into(), vec![self.surface.next_serial]);
        if let Some(p) = &self.prev {
            c.floats.insert(
                "prev.pos".into(),
                p.positions.iter().flatten().copied().collect(),
            );
            if let Some(v) = &p.velocities {
                c.floats
                    .insert("prev.vel".into(), v.iter().flatten().copied().collect());
            }
            if let Some(ids) = &p.ids {
                c.ints.insert("prev.ids".into(), ids.clone());
            }
        }
        c
    }

    /// Restores the state written by [`Upres::to_checkpoint`] into a run built with the
    /// same parameters.
    pub fn restore(&mut self, c: &Checkpoint) -> Result<(), String> {
        let v3 = |f: &[f64]| -> Vec<V3> {
            f.chunks_exact(3)
                .map(|c| V3::new(c[0], c[1], c[2]))
                .collect()
        };
        let tri = |f: &[f64]| -> Vec<[Real; 3]> {
            f.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
        };
        self.surface.pos = v3(c.f64s("pos")?);
        self.surface.normal = v3(c.f64s("normal")?);
        self.surface.serial = c.u64s("serial")?.to_vec();
        self.surface.next_serial = *c.u64s("next_serial")?.first().ok_or("empty next_serial")?;
        self.time = *c.f64s("time")?.first().ok_or("empty time")?;
        let n = self.surface.pos.len();
        let get = |k: &str| c.f64s(&format!("wave.{k}")).map(<[f64]>::to_vec);
        let w = WaveState {
            h: get("h")?,
            v: get("v")?,
            d: get("d")?,
            a: get("a")?,
            s: get("s")?,
        };
        if [&w.h, &w.v, &w.a, &w.s]
            .iter()
            .any(|x| x.len() != w.d.len())
        {
            return Err("inconsistent wave arrays".into());
        }
        if w.len() != n || self.surface.normal.len() != n || self.surface.serial.len() != n {
            return Err("inconsistent array lengths".into());
        }
        self.waves = w;
        // wrinkles
        self.wrinkles = match (
            c.floats.get("wrinkle.h"),
            c.floats.get("wrinkle.slope_area"),
        ) {
            (Some(h), Some(s)) if h.len() == n && s.len() == n => WrinkleState {
                h: h.clone(),
                slope_area: s.clone(),
            },
            (None, None) => WrinkleState::default(),
            _ => return Err("inconsistent wrinkle arrays".into()),
        };
        self.out = Outputs {
            normals: self.surface.normal.clone(),
            curvature: c.f64s("curvature")?.to_vec(),
        };
        self.prev = c.floats.get("prev.pos").map(|p| ParticleFrame {
            positions: tri(p),
            velocities: c.floats.get("prev.vel").map(|v| tri(v)),
            ids: c.ints.get("prev.ids").cloned(),
            ages: None,
        });
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::upres::band::Band;
    use crate::upres::ghost::Walls;
    use crate::upres::params::Params;
    use crate::upres::testpts::Jitter;

    /// Particles on a jittered lattice of spacing λc/2 inside a ball.
    fn blob(center: V3, radius: Real, lc: Real) -> Vec<[Real; 3]> {
        let h = 0.5 * lc;
        let n = (radius / h).ceil() as i64;
        let mut out = Vec::new();
        for i in -n..=n {
            for j in -n..=n {
                for k in -n..=n {
                    let jit = ((i * 31 + j * 17 + k * 7) as Real).sin() * 0.1 * h;
                    let p = V3::new(i as Real * h + jit, j as Real * h - jit, k as Real * h);
                    if p.norm() <= radius {
                        out.push((p + center).0);
                    }
                }
            }
        }
        out
    }

    fn frame(p: Vec<[Real; 3]>) -> ParticleFrame {
        ParticleFrame {
            positions: p,
            velocities: None,
            ids: None,
            ages: None,
        }
    }

    fn spacing_cv(s: &Surface, lf: Real) -> (Real, Real) {
        let g = Grid::build(&s.pos, lf);
        let d: Vec<Real> = (0..s.len())
            .filter_map(|i| g.nearest(s.pos[i], Some(i), 4.0 * lf).map(|x| x.1))
            .collect();
        let m = d.iter().sum::<Real>() / d.len() as Real;
        let sd = (d.iter().map(|x| (x - m).powi(2)).sum::<Real>() / d.len() as Real).sqrt();
        (m / lf, sd / m)
    }

    #[test]
    fn maintained_surface_sits_in_the_band_with_uniform_spacing_and_smooth_counts() {
        let lc = 0.1;
        let params = Params {
            density: 12.0,
            iterations: 4,
            ..Params::default()
        };
        let mut sim = Upres::new(&params, lc);
        let lf = sim.lengths.lambda_f;
        let base = blob(V3::ZERO, 0.3, lc);
        let mut counts = Vec::new();
        for f in 0..8 {
            // A slow rigid drift: the surface must follow without churning its count.
            let shift = V3::new(0.01 * f as Real, 0.0, 0.0);
            let pts: Vec<[Real; 3]> = base.iter().map(|&p| (V3(p) + shift).0).collect();
            let st = sim.step(&frame(pts.clone()), &[]).unwrap();
            counts.push(st.surface_points);
            let band = Band::new(
                &pts.iter().map(|&p| V3(p)).collect::<Vec<_>>(),
                params.band(&sim.lengths),
            );
            let levels: Vec<Real> = sim.surface.pos.iter().map(|&x| band.level(x)).collect();
            assert!(
                levels.iter().all(|l| (-0.2..=1.2).contains(l)),
                "frame {f}: level out of range"
            );
            let inside = levels
                .iter()
                .filter(|l| (-0.02..=1.02).contains(*l))
                .count() as Real
                / levels.len() as Real;
            assert!(
                inside > 0.95,
                "frame {f}: {inside} of the points in the band"
            );
            let (mean, cv) = spacing_cv(&sim.surface, lf);
            // Maintenance keeps neighbours between the deletion distance (0.75λf) and the
            // insertion sphere (λf): mean near λf, coefficient of variation small.
            assert!(
                mean > 0.75 && mean < 1.25 && cv < 0.2,
                "frame {f}: spacing mean {mean} λf, CV {cv}"
            );
            // Normals are unit and point outward.
            for (x, n) in sim.surface.pos.iter().zip(&sim.surface.normal) {
                assert!((n.norm() - 1.0).abs() < 1e-9);
                assert!(n.dot(*x - shift) > 0.0);
            }
        }
        // After the first frame (30 initial iterations, then 4 per frame) the count changes
        // by at most a few percent per frame.
        for w in counts[1..].windows(2) {
            let change = (w[1] as Real - w[0] as Real).abs() / (w[0] as Real);
            assert!(change < 0.03, "counts {counts:?}");
        }
    }

    #[test]
    fn converged_maintenance_stops_early_and_keeps_the_surface() {
        // A ball at rest: after the first frame's 30 iterations there is nothing left to do,
        // so with `converge` the frames stop after an iteration or two and hold the surface
        // that all six iterations hold. (The reference implementation's regularisation: with
        // the paper's tangent step the points of so small a ball never settle.)
        let lc = 0.1;
        let run = |converge: Real| {
            let params = Params {
                density: 12.0,
                iterations: 6,
                converge,
                normal_radius: 0.75,
                tangent_radius: 2.1,
                delete_distance: 0.67,
                normal_factor: 0.75,
                tangent_factor: 0.25,
                ..Params::default()
            };
            let mut sim = Upres::new(&params, lc);
            let pts = blob(V3::ZERO, 0.3, lc);
            let its: Vec<usize> = (0..6)
                .map(|_| sim.step(&frame(pts.clone()), &[]).unwrap().iterations)
                .collect();
            (its, sim.surface.pos.clone(), sim.lengths.lambda_f)
        };
        let (full, a, lf) = run(0.0);
        let (early, b, _) = run(0.05);
        assert_eq!(full, [30, 6, 6, 6, 6, 6]);
        // The first frame's iterations stop too once the seeded points have settled.
        assert!((6..30).contains(&early[0]), "{early:?}");
        assert!(early[1..].iter().all(|&n| n <= 2), "{early:?}");
        // Same points to within half a spacing, on the same sphere (mean and spread of the
        // radius), and the same count within 2 %.
        let c = crate::upres::compare::compare(&b, &a, 0.5 * lf, lc, lf);
        assert!(c.coverage > 0.99 && c.precision > 0.99, "{c:?}");
        assert!((b.len() as Real / a.len() as Real - 1.0).abs() < 0.02);
        let radius = |s: &[V3]| {
            let r: Vec<Real> = s.iter().map(|x| x.norm()).collect();
            let m = r.iter().sum::<Real>() / r.len() as Real;
            let sd = (r.iter().map(|x| (x - m).powi(2)).sum::<Real>() / r.len() as Real).sqrt();
            (m, sd)
        };
        let ((ma, sa), (mb, sb)) = (radius(&a), radius(&b));
        assert!((ma - mb).abs() < 0.05 * lf, "mean radius {ma} vs {mb}");
        assert!((sa - sb).abs() < 0.05 * lf, "radius spread {sa} vs {sb}");
    }

    #[test]
    fn very_fast_motion_is_followed() {
        // Three coarse lengths per frame: much faster than the band is thick.
        let lc = 0.1;
        let params = Params {
            density: 10.0,
            iterations: 4,
            ..Params::default()
        };
        let mut sim = Upres::new(&params, lc);
        let base = blob(V3::ZERO, 0.25, lc);
        let mut first = 0;
        let mut c0 = V3::ZERO;
        for f in 0..6 {
            let shift = V3::new(0.3 * f as Real, -0.1 * f as Real, 0.0);
            let pts: Vec<[Real; 3]> = base.iter().map(|&p| (V3(p) + shift).0).collect();
            let st = sim.step(&frame(pts.clone()), &[]).unwrap();
            if f == 0 {
                first = st.surface_points;
            }
            assert!(!st.initialised || f == 0, "frame {f}: the surface was lost");
            let n = st.surface_points as Real;
            assert!(
                (n / first as Real - 1.0).abs() < 0.15,
                "frame {f}: {n} points vs {first}"
            );
            let c = sim.surface.pos.iter().fold(V3::ZERO, |a, &x| a + x) * (1.0 / n);
            if f == 0 {
                c0 = c;
            }
            // Eq. 2.4 reproduces a rigid translation exactly; only maintenance (insertion and
            // deletion redistributing points) can move the centroid, by less than a spacing.
            let off = (c - c0 - shift).norm();
            assert!(
                off < sim.lengths.lambda_f,
                "frame {f}: the surface lags by {off}"
            );
        }
    }

    /// A one-particle-thick sheet of spacing λc/2 running along the floor (y = F) into the
    /// wall x = XW and up it at `v` per frame, the wall_splash run-up in its simplest form,
    /// with FLIP-like jitter (0.1 of the spacing, fresh every frame).
    fn run_up(f: usize, v: Real, lc: Real) -> Vec<[Real; 3]> {
        let (h, xw, floor, corner) = (0.5 * lc, 0.9375, 0.0625, 0.75);
        let mut rng = crate::math::SplitMix64::new(7 + f as u64);
        let mut out = Vec::new();
        for i in 0..38 {
            for k in 0..26 {
                let s = (i as Real + 0.5) * h + v * f as Real;
                let off = 0.5 * h;
                let (x, y) = if s < corner - off {
                    (xw - (corner - s), floor + off)
                } else {
                    (xw - off, floor + off + (s - (corner - off)))
                };
                let z = 0.3 + (k as Real + 0.5) * h;
                let j = 0.1 * h;
                out.push([
                    (x + rng.sym(j)).min(xw - 0.1 * h),
                    (y + rng.sym(j)).max(floor + 0.1 * h),
                    z + rng.sym(j),
                ]);
            }
        }
        out
    }

    /// Fraction of the sheet's particles on the wall (above 2λc, below the previous frame's
    /// tip, away from the side edges) that have a surface point on the room side, within
    /// 0.5λc along the wall and 1.5λc in front of the particle.
    fn wall_coverage(sheet: &[[Real; 3]], prev_tip: Real, surface: &[V3], lc: Real) -> Real {
        let on_wall: Vec<&[Real; 3]> = sheet
            .iter()
            .filter(|p| p[1] > 0.0625 + 2.0 * lc && p[1] < prev_tip)
            .filter(|p| p[2] > 0.3 + lc && p[2] < 0.7 - lc)
            .collect();
        assert!(on_wall.len() > 50, "the case needs a sheet on the wall");
        let covered = on_wall
            .iter()
            .filter(|p| {
                surface.iter().any(|s| {
                    let (dy, dz) = (s.y() - p[1], s.z() - p[2]);
                    let dx = p[0] - s.x();
                    dy * dy + dz * dz <= 0.25 * lc * lc && dx > 0.0 && dx < 1.5 * lc
                })
            })
            .count();
        covered as Real / on_wall.len() as Real
    }

    #[test]
    fn a_sheet_running_up_a_wall_is_covered_within_a_frame() {
        // At the reference's settings the surface lagged behind wall_splash's run-up. Two
        // causes, two checks. (a) Inserted points (placed λf along the tangent plane, off the
        // band where the sheet turns) and regularised points were culled at their level
        // before Eq. 2.9 could bring them back: with one advection step and the reference's
        // settings the sheet's wall part was bare (0–3 % covered at 3λc/frame); candidates
        // placed by the projection and culling on the level after projection cover 81–97 %
        // of it (this scene, the same run-up with other jitter; ≥ 75 % asserted). (b) One advection step
        // averages the displacements found where a point was, cutting the corner where the
        // sheet turns up the wall (78–89 % with the paper defaults); sub-steps follow the
        // turn and cover all of it, at 3 and 5λc per frame.
        let lc = 1.0 / 32.0;
        let walls = Walls {
            min: [0.0625; 3],
            max: [0.9375; 3],
        };
        let mantaflow: Params =
            serde_json::from_str(include_str!("../../configs/upres-mantaflow.json")).unwrap();
        assert_eq!(
            mantaflow.advect_step, 0.0,
            "the reference advects in one step"
        );
        let paper = Params::default();
        assert!(paper.advect_step > 0.0);
        let substepped = Params {
            advect_step: paper.advect_step,
            ..mantaflow.clone()
        };
        for (name, params, v, want) in [
            ("reference settings", &mantaflow, 3.0, 0.75),
            ("reference settings + sub-steps", &substepped, 3.0, 0.99),
            ("reference settings + sub-steps", &substepped, 5.0, 0.99),
            ("paper defaults", &paper, 3.0, 0.99),
            ("paper defaults", &paper, 5.0, 0.99),
        ] {
            let mut sim = Upres::new(params, lc);
            let mut prev_tip = Real::NEG_INFINITY;
            for f in 0..6 {
                let sheet = run_up(f, v * lc, lc);
                sim.step(&frame(sheet.clone()), &[&walls]).unwrap();
                let tip = sheet
                    .iter()
                    .map(|p| p[1])
                    .fold(Real::NEG_INFINITY, Real::max);
                // While the sheet still runs from the floor (its trailing edge, once it has
                // left the floor, is an edge like the tip and the sides).
                let attached = sheet.iter().any(|p| p[1] < 0.0625 + lc);
                if prev_tip > 0.0625 + 3.0 * lc && attached {
                    let c = wall_coverage(&sheet, prev_tip, &sim.surface.pos, lc);
                    assert!(
                        c >= want,
                        "{name}, {v}λc/frame, frame {f}: {:.1} % of the wall sheet covered",
                        100.0 * c
                    );
                }
                prev_tip = tip;
            }
        }
    }

    #[test]
    fn lambda_f_from_half_to_a_twentieth_of_lambda_c() {
        let lc = 0.1;
        let mut counts = Vec::new();
        for ratio in [0.5, 0.2, 0.1, 0.05] {
            let params = Params {
                lambda_f: Some(ratio * lc),
                init_iterations: 30,
                ..Params::default()
            };
            let mut sim = Upres::new(&params, lc);
            let st = sim.step(&frame(vec![[0.0; 3]]), &[]).unwrap();
            let n = st.surface_points;
            let r = sim.surface.pos.iter().map(|p| p.norm()).sum::<Real>() / n as Real;
            // A lone particle: points on the band between r = λc/2 and R = λc.
            assert!(
                r > 0.5 * lc && r < 1.05 * lc,
                "λf/λc = {ratio}: mean radius {r}"
            );
            assert!(sim.wave().iter().all(|w| w.is_finite()));
            counts.push(n as Real);
        }
        // Points on a fixed surface scale as 1/λf² once λf is small against its curvature
        // radius: halving λf (1/10 → 1/20) must give ≈ 4× the points.
        assert!(counts.windows(2).all(|w| w[1] > w[0]), "{counts:?}");
        let q = counts[3] / counts[2];
        assert!(
            (q / 4.0 - 1.0).abs() < 0.2,
            "1/10 → 1/20: ×{q} points ({counts:?})"
        );
    }

    #[test]
    fn two_thousand_frames_of_waves_on_a_static_pool_stay_bounded() {
        let lc = 0.1;
        // A flat pool slab (10×2×10 particles): a curved rim seeds waves, the flat top carries them.
        let mut pts = Vec::new();
        for i in 0..6 {
            for j in 0..2 {
                for k in 0..6 {
                    pts.push([i as Real * 0.05, j as Real * 0.05, k as Real * 0.05]);
                }
            }
        }
        let params = Params {
            density: 6.0,
            iterations: 1,
            init_iterations: 10,
            ..Params::default()
        };
        let mut sim = Upres::new(&params, lc);
        let w_max = sim.wave_params.max_amplitude;
        let f = frame(pts);
        let mut peak: Real = 0.0;
        let mut n0 = 0;
        let mut counts = Vec::new();
        for k in 0..2000 {
            let st = sim.step(&f, &[]).unwrap();
            if k == 0 {
                n0 = st.surface_points;
            }
            assert!(sim
                .wave()
                .iter()
                .all(|d| d.is_finite() && d.abs() <= w_max * (1.0 + 1e-12)));
            assert!(sim.waves.v.iter().all(|v| v.is_finite()));
            peak = peak.max(sim.wave().iter().fold(0.0, |a: Real, d| a.max(d.abs())));
            counts.push(st.surface_points as Real);
        }
        assert!(n0 > 0 && peak > 0.0, "waves were seeded");
        // Settled after the first frames: on a static pool the count does not drift (the
        // means of frames 1000–1499 and 1500–1999 agree within 3 %) and stays near its mean
        // (within 25 % on every frame). At this coarse λf (0.79λc, a rim radius of about λc)
        // insertion and deletion trade a few points at the rim every frame (±15 % of about
        // 63); the surface is covered: its ≈ 0.85 area units at λf ≈ 0.079 need about 60
        // points. (Culling candidates before projecting them held a still count of 28
        // points, the top half bare.)
        let mean = |s: &[Real]| s.iter().sum::<Real>() / s.len() as Real;
        let (a, b) = (mean(&counts[1000..1500]), mean(&counts[1500..]));
        assert!((a / b - 1.0).abs() < 0.03, "drift: mean {a} then {b}");
        let m = mean(&counts[1000..]);
        assert!(m > 50.0, "mean count {m}");
        for (k, &n) in counts.iter().enumerate().skip(1000) {
            assert!(
                (n / m - 1.0).abs() < 0.25,
                "frame {k}: {n} points, mean {m}"
            );
        }
    }
}
