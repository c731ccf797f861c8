//! The smoke scene description (JSON), thesis §3.5–3.7: domain box, dimension, frequency
//! layers and tiling (§3.4.1, Eq. 3.28), coverage strategy (§3.6), time stepping, particle
//! sources, forces (buoyancy, wind), obstacles (§3.6.1–3.6.2: spheres, boxes, OBJ/PLY
//! meshes, keyframed paths), energy transfer τ(k) = λ‖k‖^ε (§3.5.3), Gauss–Seidel settings
//! (§3.5.1), particle advection and the seed of every random draw.
//!
//! Parsing rejects unknown keys (naming them) and malformed JSON (with line and column);
//! [`Scene::problems`] lists every impossible value at once. Values that only the model can
//! judge (τ(k) < 1 on every layer, lattice size) are checked when the model is built.
//! Every key and default is documented in `docs/smoke.md`.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use crate::geom::{PlacedShape, Shape, Transform, V3};
use crate::math::Real;

/// The whole scene. Every key has a default ([`Scene::default`] is the 3D plume of
/// `configs/smoke-plume.json` without its source), so a scene file lists only what differs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Scene {
    /// 2 or 3 (default 3).
    pub dimension: usize,
    /// Simulation box, scene units (the k = 1 basis support is one unit).
    pub domain: Domain,
    /// Power-of-two frequency layers.
    pub layers: Layers,
    /// Tiling density φ: 0.5 or 0.25 (default 0.25, the thesis' choice).
    pub phi: Real,
    /// Offset layers by Eq. 3.28 (default true).
    pub offset: bool,
    /// Which bases are active (§3.6).
    pub coverage: Coverage,
    /// Time per frame, seconds (default 1/24).
    pub dt: Real,
    /// Number of frames simulated (default 48); frames are numbered 1..=frames.
    pub frames: usize,
    /// Substeps per frame (default 2): the dynamics step is dt / substeps.
    pub substeps: usize,
    /// Particle emitters.
    pub sources: Vec<Source>,
    /// External forces.
    pub forces: Forces,
    /// Solid obstacles.
    pub obstacles: Vec<Obstacle>,
    /// Energy cascade τ(k) = λ‖k‖^ε.
    pub energy: Energy,
    /// Force projection sweeps.
    pub gauss_seidel: GaussSeidel,
    /// Particle advection.
    pub advection: Advection,
    /// How transported coefficients go back onto the lattice (§3.5.2; 2D scenes choose,
    /// 3D uses `linear`).
    pub transport: Transport,
    /// Seed of every random draw (emission positions) (default 1).
    pub seed: u64,
    /// Obstacle coupling band σ of Eq. 3.29, scene units (default 0.1).
    pub sigma: Real,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Domain {
    /// Lower corner, 2 or 3 numbers (z ignored in 2D).
    pub min: Vec<Real>,
    /// Upper corner.
    pub max: Vec<Real>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Layers {
    /// Exponent of the coarsest frequency, k = 2^coarsest (default 0).
    pub coarsest: u32,
    /// Number of octaves (default 2: k = 1, 2).
    pub levels: u32,
    /// Largest |log2 kx − log2 ky| of a 2D layer (0 = isotropic; default 0).
    pub anisotropy: u32,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Strategy {
    /// Every basis of every layer.
    Regular,
    /// Finer layers only near the domain walls and obstacles.
    Boundaries,
    /// Only bases whose support (dilated by a margin) contains a particle.
    Particles,
    /// Finer layers only near the camera.
    View,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Coverage {
    /// regular | boundaries | particles | view (default particles, as the thesis' plume).
    pub strategy: Strategy,
    /// `boundaries`: a finer basis is active when its centre is within this distance of a
    /// wall or obstacle surface, scene units (default 0.25).
    pub boundary_distance: Real,
    /// `particles`: margin added to each support half-extent, scene units (default 0.05).
    pub particle_margin: Real,
    /// `view`: camera position (default [0.5, 0.5, 3]).
    pub camera: Vec<Real>,
    /// `view`: for finer layer l ≥ 1, the largest distance from the camera of an active
    /// basis centre is view_distance[l − 1] (the last entry repeats; default [2.5, 1.5]).
    pub view_distance: Vec<Real>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SourceShape {
    Sphere,
    Box,
}

/// A particle emitter.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Source {
    /// sphere | box.
    pub shape: SourceShape,
    /// Sphere centre.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub center: Option<Vec<Real>>,
    /// Sphere radius.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius: Option<Real>,
    /// Box lower corner.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min: Option<Vec<Real>>,
    /// Box upper corner.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max: Option<Vec<Real>>,
    /// Particles per second.
    pub rate: Real,
    /// Initial velocity of the smoke, scene units/s: projected onto the bases as an impulse
    /// over the source volume in every substep that emits (default 0).
    #[serde(default = "zero3")]
    pub velocity: Vec<Real>,
    /// Emission start time, s (default 0).
    #[serde(default)]
    pub start: Real,
    /// Emission end time, s (default: never).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end: Option<Real>,
}

fn zero3() -> Vec<Real> {
    vec![0.0, 0.0, 0.0]
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Forces {
    /// Buoyancy force per particle along +y (default 0.002; the total scales with the particle count).
    pub buoyancy: Real,
    /// A constant force per particle added to buoyancy (default 0).
    pub wind: Vec<Real>,
    /// User force fields (noise, vortex, attractor; [`crate::smoke::sim::fields`]), forces per
    /// particle added to buoyancy and wind (default none).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub fields: Vec<crate::smoke::sim::fields::Field>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ObstacleShape {
    Sphere,
    Box,
    Mesh,
}

/// One keyframe of an obstacle path.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Keyframe {
    /// Time, s.
    pub t: Real,
    /// Translation added to the obstacle's transform at time t (default 0).
    #[serde(default = "zero3")]
    pub translation: Vec<Real>,
    /// Rotation about the obstacle's `pivot` at time t, XYZ Euler angles in degrees, applied
    /// after the obstacle's own `rotation_deg` and before the translation (default 0). The
    /// angles are interpolated linearly per axis, so keys 0 and 720 turn twice.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rotation_deg: Option<Vec<Real>>,
}

/// A solid obstacle.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Obstacle {
    /// sphere | box | mesh.
    #[serde(rename = "type")]
    pub kind: ObstacleShape,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub center: Option<Vec<Real>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius: Option<Real>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min: Option<Vec<Real>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max: Option<Vec<Real>>,
    /// Mesh file (.obj or .ply), relative to the scene file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub file: Option<String>,
    /// Rotation, XYZ Euler angles in degrees (default 0).
    #[serde(default = "zero3")]
    pub rotation_deg: Vec<Real>,
    /// Translation (default 0).
    #[serde(default = "zero3")]
    pub translation: Vec<Real>,
    /// Keyframed path: translations and rotations added over time, linearly interpolated,
    /// held constant before the first and after the last key (default: static).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub path: Vec<Keyframe>,
    /// The point the path's rotations turn about, in world coordinates of the rest pose
    /// (default: the centre of the obstacle's bounding box at rest).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pivot: Option<Vec<Real>>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Energy {
    /// λ of τ(k) = λ‖k‖^ε (default 0.05).
    pub lambda: Real,
    /// ε (default 5/6).
    pub epsilon: Real,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GaussSeidel {
    /// The projection's solver: `gauss-seidel` (default, the thesis), `cg` (conjugate
    /// gradients preconditioned by a symmetric Gauss–Seidel sweep) or `cg-jacobi`.
    pub solver: crate::smoke::model::projection::Solver,
    /// What one update solves for: `point` (default, the thesis: one coefficient) or
    /// `line` (3D only: every active basis on one lattice line along its own axis, an
    /// exact banded solve; the Gauss–Seidel sweeps, the `cg` preconditioner's sweeps and
    /// the `cg-jacobi` diagonal all become line blocks).
    pub blocks: crate::smoke::model::projection::Blocks,
    /// Most memory in MiB for the projection's copied rows (default 4096, 0: never, 12
    /// bytes per entry): in 3D each solve copies the active block once and its products
    /// then read stored rows instead of recomputing them from stencils (same results, ≈ 4×
    /// faster products on the 3D bench plume); `cg` (2D and 3D) reads a sweep-ordered copy
    /// in Eisenstat's form instead (one product per iteration instead of three, the same
    /// iterates up to rounding).
    pub assemble_mb: usize,
    /// Most sweeps (CG: iterations) per projection (default 10).
    pub sweeps: usize,
    /// Relative residual to stop at (default 0: always run `sweeps` sweeps, as the thesis
    /// does; a positive value also warns when it is not reached).
    pub tol: Real,
    /// Sweeps between residual checks (default 0: only after the last sweep). A check costs
    /// about one sweep; `tol` can stop the sweeps only at a check.
    pub residual_every: usize,
    /// ω in (0, 2) (default 1: plain Gauss–Seidel, the thesis): each update adds ω times
    /// its correction (SOR), and `cg`'s symmetric sweep becomes SSOR(ω). With line blocks
    /// ω = 0.7 reaches 1 % velocity error in ≈ 3 fewer `cg` iterations on the 3D bench
    /// (docs/BENCHMARKS.md); `cg-jacobi` does not sweep and refuses ω ≠ 1.
    pub relaxation: Real,
}

/// The scene key `transport`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Transport {
    /// Eq. 3.23 with corrected bilinear weights (the thesis; default).
    Linear,
    /// Eq. 3.22 with corrected trigonometric weights.
    Trig,
    /// The L² projection of the moved basis onto every overlapping same-layer basis
    /// (beyond the thesis; 13–30 % lower transport error, docs/BENCHMARKS.md).
    Accurate,
}

impl Transport {
    /// The transporter's method.
    pub fn method(self) -> crate::smoke::model::transport::Method {
        use crate::smoke::model::transport::Method;
        match self {
            Transport::Linear => Method::Linear,
            Transport::Trig => Method::Trig,
            Transport::Accurate => Method::Accurate,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Midpoint, 2nd order.
    Rk2,
    /// Kutta, 3rd order.
    Rk3,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Advection {
    /// rk2 | rk3 (default rk3).
    pub method: Method,
}

impl Default for Scene {
    fn default() -> Self {
        Scene {
            dimension: 3,
            domain: Domain::default(),
            layers: Layers::default(),
            phi: 0.25,
            offset: true,
            coverage: Coverage::default(),
            dt: 1.0 / 24.0,
            frames: 48,
            substeps: 2,
            sources: Vec::new(),
            forces: Forces::default(),
            obstacles: Vec::new(),
            energy: Energy::default(),
            gauss_seidel: GaussSeidel::default(),
            advection: Advection::default(),
            transport: Transport::Linear,
            seed: 1,
            sigma: 0.1,
        }
    }
}

impl Default for Domain {
    fn default() -> Self {
        Domain {
            min: vec![0.0, 0.0, 0.0],
            max: vec![1.0, 2.0, 1.0],
        }
    }
}

impl Default for Layers {
    fn default() -> Self {
        Layers {
            coarsest: 0,
            levels: 2,
            anisotropy: 0,
        }
    }
}

impl Default for Coverage {
    fn default() -> Self {
        Coverage {
            strategy: Strategy::Particles,
            boundary_distance: 0.25,
            particle_margin: 0.05,
            camera: vec![0.5, 0.5, 3.0],
            view_distance: vec![2.5, 1.5],
        }
    }
}

impl Default for Forces {
    fn default() -> Self {
        Forces {
            buoyancy: 0.002,
            wind: zero3(),
            fields: Vec::new(),
        }
    }
}

impl Default for Energy {
    fn default() -> Self {
        Energy {
            lambda: 0.05,
            epsilon: 5.0 / 6.0,
        }
    }
}

impl GaussSeidel {
    /// The solver parameters of these keys (updates in parallel).
    pub fn params(&self) -> crate::smoke::model::projection::GsParams {
        crate::smoke::model::projection::GsParams {
            solver: self.solver,
            blocks: self.blocks,
            assemble_mb: self.assemble_mb,
            max_sweeps: self.sweeps,
            tol: self.tol,
            parallel: true,
            residual_every: self.residual_every,
            relaxation: self.relaxation,
        }
    }
}

impl Default for GaussSeidel {
    fn default() -> Self {
        GaussSeidel {
            solver: crate::smoke::model::projection::Solver::GaussSeidel,
            blocks: crate::smoke::model::projection::Blocks::Point,
            assemble_mb: 4096,
            sweeps: 10,
            tol: 0.0,
            residual_every: 0,
            relaxation: 1.0,
        }
    }
}

impl Default for Advection {
    fn default() -> Self {
        Advection {
            method: Method::Rk3,
        }
    }
}

/// A 2- or 3-vector of the scene as a [`V3`] (z = 0 when missing), or a message.
pub fn v3(v: &[Real], what: &str) -> Result<V3, String> {
    match v {
        [x, y] => Ok(V3::new(*x, *y, 0.0)),
        [x, y, z] => Ok(V3::new(*x, *y, *z)),
        _ => Err(format!("{what}: expected 2 or 3 numbers, got {}", v.len())),
    }
    .and_then(|p| {
        if p.is_finite() {
            Ok(p)
        } else {
            Err(format!("{what}: not finite"))
        }
    })
}

impl Scene {
    /// Parses scene JSON; `name` (the file) prefixes every message. Unknown keys are named,
    /// a value of the wrong type names its key path, malformed JSON gives line and column
    /// (serde_json's "at line L column C").
    pub fn parse(text: &str, name: &str) -> Result<Scene, String> {
        crate::io::json::from_str::<Scene>(text).map_err(|(category, e)| {
            let what = match category {
                serde_json::error::Category::Syntax | serde_json::error::Category::Eof => {
                    "malformed JSON"
                }
                _ => "invalid scene",
            };
            format!("{name}: {what}: {e}")
        })
    }

    /// Domain corners (z = 0..0 is widened to ±0.5 in 2D so 3D code sees a slab).
    pub fn bounds(&self) -> (V3, V3) {
        let lo = v3(&self.domain.min, "domain.min").unwrap_or(V3::ZERO);
        let hi = v3(&self.domain.max, "domain.max").unwrap_or(V3::ZERO);
        if self.dimension == 2 {
            (V3::new(lo[0], lo[1], -0.5), V3::new(hi[0], hi[1], 0.5))
        } else {
            (lo, hi)
        }
    }

    /// Lattice spacing φ/k of the finest layer, k = 2^(coarsest + levels − 1) (the
    /// largest per-axis frequency, also of anisotropic 2D layers).
    pub fn finest_basis_spacing(&self) -> Real {
        let l = self.layers.coarsest + self.layers.levels.max(1) - 1;
        self.phi / (1u64 << l.min(62)) as Real
    }

    /// Whether `p` is inside the domain (first `dimension` axes, closed box).
    pub fn contains(&self, p: V3) -> bool {
        let (lo, hi) = self.bounds();
        (0..self.dimension.min(3)).all(|a| p[a] >= lo[a] && p[a] <= hi[a])
    }

    /// Substep length dt / substeps.
    pub fn substep_dt(&self) -> Real {
        self.dt / self.substeps.max(1) as Real
    }

    /// Every impossible value, one message each (empty when the scene is usable).
    pub fn problems(&self) -> Vec<String> {
        let mut p = Vec::new();
        let dim = self.dimension;
        if dim != 2 && dim != 3 {
            p.push(format!("dimension must be 2 or 3, got {dim}"));
        }
        if dim == 3 && self.transport != Transport::Linear {
            p.push(format!(
                "transport {:?} is built for 2D scenes only; 3D scenes use \"linear\"",
                format!("{:?}", self.transport).to_lowercase()
            ));
        }
        let pos = |v: Real| v > 0.0 && v.is_finite();
        let nonneg = |v: Real| v >= 0.0 && v.is_finite();
        let lo = v3(&self.domain.min, "domain.min")
            .map_err(|e| p.push(e))
            .ok();
        let hi = v3(&self.domain.max, "domain.max")
            .map_err(|e| p.push(e))
            .ok();
        if let (Some(lo), Some(hi)) = (lo, hi) {
            for a in 0..dim.min(3) {
                if hi[a] - lo[a] <= 0.0 {
                    p.push(format!(
                        "domain size along {} must be positive, got {} (min {:?}, max {:?})",
                        ["x", "y", "z"][a],
                        hi[a] - lo[a],
                        self.domain.min,
                        self.domain.max
                    ));
                }
            }
        }
        if self.layers.levels == 0 || self.layers.levels > 12 {
            p.push(format!(
                "layers.levels must be in 1..=12, got {}",
                self.layers.levels
            ));
        }
        if self.layers.coarsest + self.layers.levels > 12 {
            p.push(format!(
                "layers.coarsest + layers.levels must be at most 12, got {}",
                self.layers.coarsest + self.layers.levels
            ));
        }
        if self.layers.anisotropy > 2 || (dim == 3 && self.layers.anisotropy != 0) {
            p.push(format!(
                "layers.anisotropy must be 0, 1 or 2 (0 in 3D), got {}",
                self.layers.anisotropy
            ));
        }
        if self.phi != 0.5 && self.phi != 0.25 {
            p.push(format!("phi must be 0.5 or 0.25, got {}", self.phi));
        }
        let c = &self.coverage;
        if !nonneg(c.boundary_distance) {
            p.push(format!(
                "coverage.boundary_distance must be ≥ 0, got {}",
                c.boundary_distance
            ));
        }
        if !nonneg(c.particle_margin) {
            p.push(format!(
                "coverage.particle_margin must be ≥ 0, got {}",
                c.particle_margin
            ));
        }
        if let Err(e) = v3(&c.camera, "coverage.camera") {
            p.push(e);
        }
        if let Some(d) = c.view_distance.iter().find(|d| !nonneg(**d)) {
            p.push(format!("coverage.view_distance must be ≥ 0, got {d}"));
        }
        if !pos(self.dt) {
            p.push(format!("dt must be positive, got {}", self.dt));
        }
        if self.frames == 0 || self.frames > crate::pipeline::frames::MAX_FRAMES {
            p.push(format!(
                "frames must be in 1..=10000000, got {}",
                self.frames
            ));
        }
        if self.substeps == 0 || self.substeps > 10_000 {
            p.push(format!(
                "substeps must be in 1..=10000, got {}",
                self.substeps
            ));
        }
        for (k, s) in self.sources.iter().enumerate() {
            if let Err(e) = self.source_problem(s) {
                p.push(format!("sources[{k}]: {e}"));
            }
        }
        if !self.forces.buoyancy.is_finite() {
            p.push("forces.buoyancy must be finite".into());
        }
        if let Err(e) = v3(&self.forces.wind, "forces.wind") {
            p.push(e);
        }
        for (k, f) in self.forces.fields.iter().enumerate() {
            for e in f.problems(self.dimension) {
                p.push(format!("forces.fields[{k}].{e}"));
            }
        }
        for (k, o) in self.obstacles.iter().enumerate() {
            if let Err(e) = obstacle_problem(o) {
                p.push(format!("obstacles[{k}]: {e}"));
            }
        }
        if !nonneg(self.energy.lambda) {
            p.push(format!(
                "energy.lambda must be ≥ 0, got {}",
                self.energy.lambda
            ));
        }
        if !nonneg(self.energy.epsilon) {
            p.push(format!(
                "energy.epsilon must be ≥ 0, got {}",
                self.energy.epsilon
            ));
        }
        if self.gauss_seidel.sweeps == 0 || self.gauss_seidel.sweeps > 10_000 {
            p.push(format!(
                "gauss_seidel.sweeps must be in 1..=10000, got {}",
                self.gauss_seidel.sweeps
            ));
        }
        if self.dimension == 2
            && self.gauss_seidel.blocks == crate::smoke::model::projection::Blocks::Line
        {
            p.push("gauss_seidel.blocks \"line\" needs a 3D scene (2D bases have no line blocks); use \"point\"".into());
        }
        let omega = self.gauss_seidel.relaxation;
        if !(omega > 0.0 && omega < 2.0) {
            p.push(format!(
                "gauss_seidel.relaxation must be in (0, 2) (SOR diverges outside), got {omega}"
            ));
        } else if omega != 1.0
            && self.gauss_seidel.solver == crate::smoke::model::projection::Solver::CgJacobi
        {
            p.push(format!(
                "gauss_seidel.relaxation {omega} has no effect with solver \"cg-jacobi\" (it does not sweep); use \"cg\" or \"gauss-seidel\", or leave it at 1"
            ));
        }
        if !nonneg(self.gauss_seidel.tol) {
            p.push(format!(
                "gauss_seidel.tol must be ≥ 0, got {}",
                self.gauss_seidel.tol
            ));
        }
        if !pos(self.sigma) {
            p.push(format!("sigma must be positive, got {}", self.sigma));
        }
        p
    }

    fn source_problem(&self, s: &Source) -> Result<(), String> {
        if !(s.rate >= 0.0 && s.rate.is_finite()) {
            return Err(format!("rate must be ≥ 0 particles/s, got {}", s.rate));
        }
        if s.rate > 1e8 {
            return Err(format!("rate {} particles/s is absurd (max 1e8)", s.rate));
        }
        v3(&s.velocity, "velocity")?;
        if !s.start.is_finite() || s.end.is_some_and(|e| !(e >= s.start && e.is_finite())) {
            return Err(format!(
                "start {} / end {:?} must be finite with end ≥ start",
                s.start, s.end
            ));
        }
        let (lo, hi) = match s.shape {
            SourceShape::Sphere => {
                let (Some(c), Some(r)) = (&s.center, s.radius) else {
                    return Err("a sphere source needs center and radius".into());
                };
                if s.min.is_some() || s.max.is_some() {
                    return Err("a sphere source takes center and radius, not min/max".into());
                }
                let c = v3(c, "center")?;
                if !(r > 0.0 && r.is_finite()) {
                    return Err(format!("radius must be positive, got {r}"));
                }
                (c - V3::new(r, r, r), c + V3::new(r, r, r))
            }
            SourceShape::Box => {
                let (Some(lo), Some(hi)) = (&s.min, &s.max) else {
                    return Err("a box source needs min and max".into());
                };
                if s.center.is_some() || s.radius.is_some() {
                    return Err("a box source takes min and max, not center/radius".into());
                }
                let (lo, hi) = (v3(lo, "min")?, v3(hi, "max")?);
                if let Some(a) = (0..self.dimension.min(3)).find(|&a| hi[a] <= lo[a]) {
                    return Err(format!(
                        "box size along {} must be positive, got {}",
                        ["x", "y", "z"][a],
                        hi[a] - lo[a]
                    ));
                }
                (lo, hi)
            }
        };
        if !(self.contains(lo) && self.contains(hi)) {
            return Err(format!(
                "emitter bounds {:?}..{:?} lie outside the domain {:?}..{:?}",
                &lo.0[..self.dimension.min(3)],
                &hi.0[..self.dimension.min(3)],
                self.domain.min,
                self.domain.max
            ));
        }
        Ok(())
    }
}

fn obstacle_problem(o: &Obstacle) -> Result<(), String> {
    let has = |b: bool, what: &str| if b { Err(what.to_string()) } else { Ok(()) };
    match o.kind {
        ObstacleShape::Sphere => {
            let (Some(c), Some(r)) = (&o.center, o.radius) else {
                return Err("a sphere needs center and radius".into());
            };
            has(
                o.min.is_some() || o.max.is_some() || o.file.is_some(),
                "a sphere takes center and radius only",
            )?;
            v3(c, "center")?;
            if !(r > 0.0 && r.is_finite()) {
                return Err(format!("radius must be positive, got {r}"));
            }
        }
        ObstacleShape::Box => {
            let (Some(lo), Some(hi)) = (&o.min, &o.max) else {
                return Err("a box needs min and max".into());
            };
            has(
                o.center.is_some() || o.radius.is_some() || o.file.is_some(),
                "a box takes min and max only",
            )?;
            let axes = if lo.len() == 3 && hi.len() == 3 { 3 } else { 2 };
            let (lo, hi) = (v3(lo, "min")?, v3(hi, "max")?);
            if let Some(a) = (0..axes).find(|&a| hi[a] <= lo[a]) {
                return Err(format!(
                    "box size along {} must be positive, got {}",
                    ["x", "y", "z"][a],
                    hi[a] - lo[a]
                ));
            }
        }
        ObstacleShape::Mesh => {
            if o.file.as_deref().is_none_or(str::is_empty) {
                return Err("a mesh needs file".into());
            }
            has(
                o.center.is_some() || o.radius.is_some() || o.min.is_some() || o.max.is_some(),
                "a mesh takes file (and a transform) only",
            )?;
        }
    }
    v3(&o.rotation_deg, "rotation_deg")?;
    v3(&o.translation, "translation")?;
    for (k, key) in o.path.iter().enumerate() {
        if !key.t.is_finite() {
            return Err(format!("path[{k}].t is not finite"));
        }
        if k > 0 && key.t <= o.path[k - 1].t {
            return Err(format!("path[{k}].t must increase, got {}", key.t));
        }
        v3(&key.translation, &format!("path[{k}].translation"))?;
        if let Some(r) = &key.rotation_deg {
            v3(r, &format!("path[{k}].rotation_deg"))?;
        }
    }
    if let Some(p) = &o.pivot {
        v3(p, "pivot")?;
    }
    Ok(())
}

/// One key of an obstacle path: time, translation and XYZ Euler angles (radians).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PathKey {
    pub t: Real,
    pub translation: V3,
    pub rotation: V3,
}

/// An obstacle ready for queries: its shape in its own frame, the base pose, the path and
/// the pivot of the path's rotations.
#[derive(Clone, Debug)]
pub struct SceneObstacle {
    pub shape: Shape,
    pub pose: Transform,
    /// Keys by increasing time; empty = static.
    pub path: Vec<PathKey>,
    /// World point the path's rotations turn about.
    pub pivot: V3,
    /// A per-frame mesh sequence (`file` with a frame pattern), else `None`.
    pub sequence: Option<MeshSequence>,
    /// FNV-1a of the mesh file bytes (0 for analytic shapes), for checkpoint fingerprints.
    pub file_hash: u64,
}

/// The meshes of a per-frame sequence `rock_{:04}.obj`: frame f's file is the obstacle at
/// t = f·dt (the state the simulation's frame f reaches), the first file on disk holds for
/// earlier times, and between two frames the signed distance is interpolated linearly, so
/// the coupling of Eq. 3.29 sees the surface move at a constant speed over the frame.
#[derive(Clone, Debug)]
pub struct MeshSequence {
    pub pattern: crate::pipeline::frames::FramePattern,
    /// The first frame on disk.
    pub first: i64,
    pub frame_dt: Real,
    /// The meshes loaded (the frames the current frame's substeps need), by frame.
    pub loaded: Vec<(i64, std::sync::Arc<crate::geom::TriMesh>)>,
}

impl MeshSequence {
    /// The file frame shown at time t: `ceil` or `floor` of t/dt, clamped to the first.
    fn frame_at(&self, t: Real, up: bool) -> i64 {
        let f = t / self.frame_dt;
        // Substep times are sums of dt/substeps: a frame time is hit within rounding.
        let f = if up {
            (f - 1e-9).ceil()
        } else {
            (f + 1e-9).floor()
        };
        (f as i64).max(self.first)
    }

    fn mesh(&self, frame: i64) -> Option<Shape> {
        let f = frame.max(self.first);
        (self.loaded.iter())
            .find(|(g, _)| *g == f)
            .map(|(_, m)| Shape::Mesh(m.clone()))
    }

    /// Loads the meshes of `frames` (kept if already loaded) and drops the others; an
    /// unreadable file is an error naming it and its frame.
    pub fn load(&mut self, frames: &[i64], warnings: &mut Vec<String>) -> Result<(), String> {
        let want: Vec<i64> = frames.iter().map(|&f| f.max(self.first)).collect();
        self.loaded.retain(|(f, _)| want.contains(f));
        for &f in &want {
            if self.loaded.iter().any(|(g, _)| *g == f) {
                continue;
            }
            let path = self.pattern.path(f);
            let m = crate::io::mesh::read_mesh(&path).map_err(|e| {
                format!("frame {f}: {}", crate::io::error::one_line(&e.to_string()))
            })?;
            if !m.is_closed() {
                warnings.push(format!(
                    "frame {f}: mesh {} is not closed: inside/outside is only defined near its surface",
                    path.display()
                ));
            }
            self.loaded.push((f, std::sync::Arc::new(m)));
        }
        Ok(())
    }
}

/// The signed distance of an obstacle at one time: a placed shape, or between two frames
/// of a mesh sequence the linear blend (1 − s)·a + s·b of two.
#[derive(Clone, Debug)]
pub enum ObstacleSdf {
    Placed(PlacedShape),
    Blend(PlacedShape, PlacedShape, Real),
}

impl ObstacleSdf {
    /// A box holding the surface.
    pub fn aabb(&self) -> crate::geom::shape::Aabb {
        match self {
            ObstacleSdf::Placed(p) => p.aabb(),
            ObstacleSdf::Blend(a, b, _) => a.aabb().union(&b.aabb()),
        }
    }
}

impl crate::geom::sdf::Sdf for ObstacleSdf {
    fn distance(&self, p: V3) -> Real {
        match self {
            ObstacleSdf::Placed(a) => a.sdf(p),
            ObstacleSdf::Blend(a, b, s) => (1.0 - s) * a.sdf(p) + s * b.sdf(p),
        }
    }
}

impl SceneObstacle {
    /// Whether the obstacle moves.
    pub fn is_static(&self) -> bool {
        self.path.is_empty() && self.sequence.is_none()
    }

    /// Whether the obstacle is at rest between t0 and t1 (same pose, no mesh sequence).
    pub fn at_rest(&self, t0: Real, t1: Real) -> bool {
        self.sequence.is_none() && self.pose_at(t0) == self.pose_at(t1)
    }

    /// The signed distance at time t for the coupling: a mesh sequence blends the two frames
    /// around t.
    pub fn sdf_at(&self, t: Real) -> ObstacleSdf {
        let pose = self.pose_at(t);
        let Some(seq) = &self.sequence else {
            return ObstacleSdf::Placed(PlacedShape::new(self.shape.clone(), pose));
        };
        let (f0, f1) = (seq.frame_at(t, false), seq.frame_at(t, true));
        let placed = |f: i64| PlacedShape::new(seq.mesh(f).unwrap_or(self.shape.clone()), pose);
        let s = (t / seq.frame_dt - f0 as Real).clamp(0.0, 1.0);
        if f0 == f1 || s <= 1e-9 {
            ObstacleSdf::Placed(placed(f0))
        } else {
            ObstacleSdf::Blend(placed(f0), placed(f1), s)
        }
    }

    /// The path's (translation, Euler angles) at time t: linear between keys, clamped at
    /// the ends.
    pub fn key_at(&self, t: Real) -> (V3, V3) {
        let p = &self.path;
        match p.len() {
            0 => (V3::ZERO, V3::ZERO),
            _ if t <= p[0].t => (p[0].translation, p[0].rotation),
            n if t >= p[n - 1].t => (p[n - 1].translation, p[n - 1].rotation),
            _ => {
                let k = p.iter().position(|q| q.t > t).unwrap_or(1).max(1);
                let (a, b) = (p[k - 1], p[k]);
                let s = (t - a.t) / (b.t - a.t);
                (
                    a.translation + (b.translation - a.translation) * s,
                    a.rotation + (b.rotation - a.rotation) * s,
                )
            }
        }
    }

    /// The obstacle's transform at time t: its own pose, then the path's rotation about the
    /// pivot, then the path's translation.
    pub fn pose_at(&self, t: Real) -> Transform {
        let (off, angles) = self.key_at(t);
        if angles == V3::ZERO {
            return Transform {
                rotation: self.pose.rotation,
                translation: self.pose.translation + off,
            };
        }
        let turn = Transform::from_euler_xyz(angles.0, V3::ZERO).unwrap_or(Transform::IDENTITY);
        let about = Transform::from_translation(-self.pivot)
            .then(&turn)
            .then(&Transform::from_translation(self.pivot + off));
        self.pose.then(&about)
    }

    /// The placed shape at time t (a mesh sequence: the frame t runs towards).
    pub fn at(&self, t: Real) -> PlacedShape {
        let shape = match &self.sequence {
            Some(seq) => seq
                .mesh(seq.frame_at(t, true))
                .unwrap_or(self.shape.clone()),
            None => self.shape.clone(),
        };
        PlacedShape::new(shape, self.pose_at(t))
    }
}

pub use crate::io::hash::fnv1a;

/// Builds the obstacles; meshes are read relative to `base` (the scene file's folder). An
/// unreadable mesh is an error naming the file; an open mesh adds a warning to `warnings`.
pub fn load_obstacles(
    scene: &Scene,
    base: &Path,
    warnings: &mut Vec<String>,
) -> Result<Vec<SceneObstacle>, String> {
    let mut out = Vec::new();
    for (k, o) in scene.obstacles.iter().enumerate() {
        // One line even when the mesh's file name (from the scene) holds a line break.
        let e = |m: String| format!("obstacles[{k}]: {}", crate::io::error::one_line(&m));
        let vec = |v: &Option<Vec<Real>>, w: &str| v3(v.as_deref().unwrap_or(&[]), w).map_err(e);
        let mut file_hash = 0;
        let mut sequence = None;
        let shape = match o.kind {
            ObstacleShape::Sphere => {
                Shape::sphere(vec(&o.center, "center")?, o.radius.unwrap_or(0.0)).map_err(e)?
            }
            ObstacleShape::Box => {
                let (mut lo, mut hi) = (vec(&o.min, "min")?, vec(&o.max, "max")?);
                let flat = o.min.as_ref().is_some_and(|v| v.len() == 2)
                    || o.max.as_ref().is_some_and(|v| v.len() == 2);
                if scene.dimension == 2 || flat {
                    // A 2D box: a slab through every z.
                    lo.0[2] = -1e6;
                    hi.0[2] = 1e6;
                }
                Shape::cuboid(lo, hi).map_err(e)?
            }
            ObstacleShape::Mesh
                if crate::pipeline::frames::FramePattern::parse(
                    o.file.as_deref().unwrap_or(""),
                )
                .is_ok_and(|p| p.is_sequence()) =>
            {
                let rel = o.file.clone().unwrap_or_default();
                let joined = base.join(&rel).to_string_lossy().into_owned();
                let pattern = crate::pipeline::frames::FramePattern::parse(&joined).map_err(e)?;
                let first = pattern.first_on_disk().ok_or_else(|| {
                    e(format!(
                        "mesh sequence {joined}: no file of the sequence exists"
                    ))
                })?;
                let mut seq = MeshSequence {
                    pattern,
                    first,
                    frame_dt: scene.dt,
                    loaded: Vec::new(),
                };
                seq.load(&[first], warnings).map_err(e)?;
                // Fingerprint: the pattern (the frames are read as the run reaches them).
                file_hash = fnv1a(joined.as_bytes());
                let shape = seq.mesh(first).expect("loaded above");
                sequence = Some(seq);
                shape
            }
            ObstacleShape::Mesh => {
                let rel = o.file.clone().unwrap_or_default();
                let path: PathBuf = base.join(&rel);
                let bytes = std::fs::read(&path)
                    .map_err(|err| e(format!("{}: cannot read mesh: {err}", path.display())))?;
                file_hash = fnv1a(&bytes);
                let m = crate::io::mesh::read_mesh(&path).map_err(|err| e(err.to_string()))?;
                if !m.is_closed() {
                    warnings.push(format!(
                        "obstacles[{k}]: mesh {} is not closed: inside/outside is only defined near its surface",
                        path.display()
                    ));
                }
                Shape::Mesh(std::sync::Arc::new(m))
            }
        };
        let rot = v3(&o.rotation_deg, "rotation_deg").map_err(e)?;
        let tr = v3(&o.translation, "translation").map_err(e)?;
        let d2r = std::f64::consts::PI / 180.0;
        let pose =
            Transform::from_euler_xyz([rot[0] * d2r, rot[1] * d2r, rot[2] * d2r], tr).map_err(e)?;
        let path = o
            .path
            .iter()
            .map(|q| {
                let r = match &q.rotation_deg {
                    Some(r) => v3(r, "path rotation_deg").map_err(e)? * d2r,
                    None => V3::ZERO,
                };
                Ok(PathKey {
                    t: q.t,
                    translation: v3(&q.translation, "path translation").map_err(e)?,
                    rotation: r,
                })
            })
            .collect::<Result<Vec<_>, String>>()?;
        let pivot = match &o.pivot {
            Some(p) => v3(p, "pivot").map_err(e)?,
            None => PlacedShape::new(shape.clone(), pose).aabb().center(),
        };
        out.push(SceneObstacle {
            shape,
            pose,
            path,
            pivot,
            sequence,
            file_hash,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Found by the mutation tests (smoke_scene): a mesh file name with an escaped line
    /// break, and unknown keys spelled with escapes, gave multi-line messages.
    #[test]
    fn messages_quoting_the_scene_stay_on_one_line() {
        let dir = tempfile::tempdir().unwrap();
        let s = Scene::parse(
            r#"{"obstacles": [{"type": "mesh", "file": "cube\u2028.obj"}, {"type": "mesh", "file": "a\nb.obj"}]}"#,
            "s.json",
        )
        .unwrap();
        for k in 0..2 {
            let one = Scene {
                obstacles: vec![s.obstacles[k].clone()],
                ..s.clone()
            };
            let e = load_obstacles(&one, dir.path(), &mut Vec::new()).unwrap_err();
            assert!(
                e.starts_with("obstacles[0]: ") && e.contains("cannot read mesh"),
                "{e}"
            );
            assert!(
                !e.contains(|c: char| c.is_control() || c == '\u{2028}'),
                "{e:?}"
            );
        }
        let e = Scene::parse(r#"{"coverage": {"bound\ry_distance": 0.3}}"#, "s.json").unwrap_err();
        assert!(
            e.starts_with("s.json: invalid scene: coverage.bound y_distance: unknown field"),
            "{e}"
        );
    }

    #[test]
    fn unknown_key_is_named_and_malformed_json_gives_line_and_column() {
        let e = Scene::parse("{\n  \"dimension\": 2,\n  \"bouyancy\": 1\n}", "s.json").unwrap_err();
        assert!(e.contains("s.json") && e.contains("`bouyancy`"), "{e}");
        let e = Scene::parse("{\"forces\": {\"wnd\": [0,0,0]}}", "s.json").unwrap_err();
        assert!(e.contains("`wnd`"), "{e}");
        let e = Scene::parse("{\n  \"dimension\": 2,\n  \"dt\": ,\n}", "s.json").unwrap_err();
        assert!(
            e.contains("malformed JSON") && e.contains("line 3 column"),
            "{e}"
        );
        assert!(!e.contains('\n'));
        // A value of the wrong type names its key, not only the position.
        let e = Scene::parse(
            "{\n  \"obstacles\": [{\"type\": \"sphere\", \"center\": [0.5, 0.5, 0.5], \"radius\": \"big\"}]\n}",
            "s.json",
        )
        .unwrap_err();
        assert!(
            e.contains("invalid scene: obstacles[0].radius: invalid type") && e.contains("line 2"),
            "{e}"
        );
    }

    #[test]
    fn line_blocks_are_3d_only_and_a_wrong_value_names_its_key() {
        let s = Scene::parse(
            r#"{"gauss_seidel": {"blocks": "line", "solver": "cg"}}"#,
            "s",
        )
        .unwrap();
        assert!(s.problems().is_empty(), "{:?}", s.problems());
        assert_eq!(
            s.gauss_seidel.params().blocks,
            crate::smoke::model::projection::Blocks::Line
        );
        let s = Scene::parse(
            r#"{"dimension": 2, "gauss_seidel": {"blocks": "line"}}"#,
            "s",
        )
        .unwrap();
        let p = s.problems();
        assert!(
            p.iter()
                .any(|m| m.contains("gauss_seidel.blocks") && m.contains("3D")),
            "{p:?}"
        );
        let e = Scene::parse(r#"{"gauss_seidel": {"blocks": "lines"}}"#, "s.json").unwrap_err();
        assert!(
            e.contains("gauss_seidel.blocks") && e.contains("expected `point` or `line`"),
            "{e}"
        );
    }

    #[test]
    fn relaxation_is_checked_and_reaches_the_solver() {
        let s = Scene::parse(
            r#"{"gauss_seidel": {"solver": "cg", "blocks": "line", "relaxation": 0.7}}"#,
            "s",
        )
        .unwrap();
        assert!(s.problems().is_empty(), "{:?}", s.problems());
        assert_eq!(s.gauss_seidel.params().relaxation, 0.7);
        assert_eq!(Scene::default().gauss_seidel.params().relaxation, 1.0);
        for bad in ["0", "2", "-0.5", "2.5"] {
            let text = format!(r#"{{"gauss_seidel": {{"relaxation": {bad}}}}}"#);
            let p = Scene::parse(&text, "s").unwrap().problems();
            assert!(
                p.iter()
                    .any(|m| m.contains("gauss_seidel.relaxation") && m.contains("(0, 2)")),
                "{bad}: {p:?}"
            );
        }
        let p = Scene::parse(
            r#"{"gauss_seidel": {"solver": "cg-jacobi", "relaxation": 0.7}}"#,
            "s",
        )
        .unwrap()
        .problems();
        assert!(
            p.iter()
                .any(|m| m.contains("gauss_seidel.relaxation") && m.contains("cg-jacobi")),
            "{p:?}"
        );
        let e = Scene::parse(r#"{"gauss_seidel": {"relaxation": "0.7"}}"#, "s.json").unwrap_err();
        assert!(e.contains("gauss_seidel.relaxation"), "{e}");
    }

    #[test]
    fn defaults_round_trip_and_are_valid() {
        let s = Scene::default();
        assert!(s.problems().is_empty(), "{:?}", s.problems());
        let text = serde_json::to_string(&s).unwrap();
        assert_eq!(Scene::parse(&text, "x").unwrap(), s);
        let shipped = include_str!("../../../configs/smoke-plume.json");
        let plume = Scene::parse(shipped, "smoke-plume.json").unwrap();
        assert!(plume.problems().is_empty(), "{:?}", plume.problems());
        let obst = include_str!("../../../configs/smoke-2d-obstacle.json");
        let o = Scene::parse(obst, "smoke-2d-obstacle.json").unwrap();
        assert!(o.problems().is_empty(), "{:?}", o.problems());
    }

    #[test]
    fn negative_size_and_emitter_outside_are_refused() {
        let s = Scene::parse(
            r#"{"dimension": 2, "domain": {"min": [0, 0], "max": [-1, 1]}}"#,
            "s",
        )
        .unwrap();
        let p = s.problems();
        assert!(p.iter().any(|m| m.contains("domain size along x")), "{p:?}");
        let s = Scene::parse(
            r#"{"dimension": 2, "domain": {"min": [0, 0], "max": [1, 1]},
                "sources": [{"shape": "sphere", "center": [0.95, 0.5], "radius": 0.1, "rate": 10}]}"#,
            "s",
        )
        .unwrap();
        let p = s.problems();
        assert!(
            p.iter()
                .any(|m| m.contains("sources[0]") && m.contains("outside the domain")),
            "{p:?}"
        );
        let s = Scene::parse(
            r#"{"sources": [{"shape": "sphere", "center": [0.5, 0.5, 0.5], "radius": -0.1, "rate": 10}],
                "obstacles": [{"type": "sphere", "center": [0.5, 1, 0.5], "radius": 0}], "dt": 0}"#,
            "s",
        )
        .unwrap();
        let p = s.problems();
        assert!(p.iter().any(|m| m.contains("sources[0]: radius")), "{p:?}");
        assert!(
            p.iter().any(|m| m.contains("obstacles[0]: radius")),
            "{p:?}"
        );
        assert!(p.iter().any(|m| m.contains("dt must be positive")), "{p:?}");
        assert!(p.iter().all(|m| !m.contains('\n')));
    }

    #[test]
    fn keyframed_path_interpolates_linearly_and_clamps() {
        let o = SceneObstacle {
            shape: Shape::sphere(V3::ZERO, 0.1).unwrap(),
            pose: Transform::IDENTITY,
            path: vec![
                key(1.0, [0.0; 3], [0.0; 3]),
                key(3.0, [2.0, 0.0, 0.0], [0.0; 3]),
            ],
            pivot: V3::ZERO,
            sequence: None,
            file_hash: 0,
        };
        assert_eq!(o.key_at(0.0).0, V3::ZERO);
        assert_eq!(o.key_at(2.0).0, V3::new(1.0, 0.0, 0.0));
        assert_eq!(o.key_at(5.0).0, V3::new(2.0, 0.0, 0.0));
        assert!((o.at(2.5).sdf(V3::new(1.5, 0.0, 0.0)) + 0.1).abs() < 1e-12);
    }

    fn key(t: Real, tr: [Real; 3], rot: [Real; 3]) -> PathKey {
        PathKey {
            t,
            translation: V3(tr),
            rotation: V3(rot),
        }
    }

    /// Rotation keys turn the obstacle about its pivot (by default the centre of its rest
    /// bounding box), interpolated per Euler angle (a half turn between keys 0 and 360°),
    /// composed with its own rotation and the path translation.
    #[test]
    fn rotation_keys_turn_about_the_pivot_and_interpolate() {
        let s = Scene::parse(
            r#"{"dimension": 2, "domain": {"min": [0, 0], "max": [2, 2]}, "obstacles": [
                {"type": "box", "min": [0.5, 0.9], "max": [1.5, 1.1],
                 "path": [{"t": 0, "rotation_deg": [0, 0, 0]},
                          {"t": 2, "translation": [0.2, 0], "rotation_deg": [0, 0, 360]}]},
                {"type": "box", "min": [0.5, 0.9], "max": [1.5, 1.1], "pivot": [0.5, 1.0],
                 "path": [{"t": 0}, {"t": 1, "rotation_deg": [0, 0, 90]}]}]}"#,
            "t",
        )
        .unwrap();
        assert!(s.problems().is_empty(), "{:?}", s.problems());
        let o = load_obstacles(&s, Path::new("."), &mut Vec::new()).unwrap();
        assert!((o[0].pivot - V3::new(1.0, 1.0, 0.0)).norm() < 1e-12);
        // t = 0.5: a quarter turn about (1, 1) plus 0.05 along x: the paddle stands upright.
        let p = o[0].at(0.5);
        assert!(p.sdf(V3::new(1.05, 1.45, 0.0)) < 0.0);
        assert!(p.sdf(V3::new(1.45, 1.0, 0.0)) > 0.0);
        // t = 1: half a turn (the key angles, not the poses, are interpolated).
        let half = o[0].pose_at(1.0);
        assert!((half.apply(V3::new(1.5, 1.0, 0.0)) - V3::new(0.6, 1.0, 0.0)).norm() < 1e-12);
        // About the left end: a quarter turn puts the right end above the pivot.
        let q = o[1].pose_at(1.0);
        assert!((q.apply(V3::new(1.5, 1.0, 0.0)) - V3::new(0.5, 2.0, 0.0)).norm() < 1e-12);
        // No rotation keys: the old translation-only pose, bit for bit.
        let t = o[1].pose_at(0.0);
        assert_eq!(t, o[1].pose);
        let bad = Scene::parse(
            r#"{"obstacles": [{"type": "sphere", "center": [0.5, 0.5, 0.5], "radius": 0.1,
                "path": [{"t": 0, "rotation_deg": [0, 0]}, {"t": 1, "rotation_deg": [1, 2, 3, 4]}]}]}"#,
            "t",
        )
        .unwrap();
        assert!(
            bad.problems()
                .iter()
                .any(|p| p.contains("obstacles[0]: path[1].rotation_deg: expected 2 or 3 numbers")),
            "{:?}",
            bad.problems()
        );
    }
}
