//! Resolved parameters of `iterfx upres` (JSON config keys = flag names).
//!
//! Lengths are in the input's units, relative factors say what they multiply (λc, R, λf);
//! time is in frames unless `frame_time` says how many time units a frame lasts (only
//! velocities `vx,vy,vz` in the files use it). Defaults are the paper's (Table 2.1); the
//! reference implementation's values are given where they differ.

use serde::{Deserialize, Serialize};

use super::band::BandParams;
use super::laplacian::LaplacianKind;
use super::surface::SurfaceParams;
use crate::math::Real;

/// One obstacle of the config file (`"obstacles": [...]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "lowercase", deny_unknown_fields)]
pub enum ObstacleSpec {
    /// A sphere; `path` optionally gives its centre per frame as `{"frame": [x, y, z]}`.
    Sphere {
        center: [Real; 3],
        radius: Real,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        path: Option<std::collections::BTreeMap<String, [Real; 3]>>,
    },
    /// An axis-aligned box.
    Box {
        min: [Real; 3],
        max: [Real; 3],
        #[serde(default, skip_serializing_if = "Option::is_none")]
        path: Option<std::collections::BTreeMap<String, [Real; 3]>>,
    },
    /// A closed triangle mesh (OBJ or PLY); `file` may be a frame pattern for a moving mesh.
    Mesh { file: String },
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Params {
    pub lambda_c: Option<Real>,
    pub lambda_f: Option<Real>,
    pub density: Real,
    pub outer_radius: Real,
    pub inner_radius: Real,
    pub band_psi: bool,
    pub band_radius: Real,
    pub advect_radius: Real,
    pub advect_density: bool,
    /// Largest coarse displacement per advection sub-step, × λc; 0 = one step per frame
    /// (the paper and the reference implementation). See [`super::advect::advect`].
    pub advect_step: Real,
    pub normal_radius: Real,
    pub tangent_radius: Real,
    pub laplacian_radius: Real,
    pub curvature_radius: Real,
    pub delete_distance: Real,
    pub normal_factor: Real,
    pub tangent_factor: Real,
    pub level_min: Real,
    pub level_max: Real,
    pub max_neighbours: Option<usize>,
    pub iterations: usize,
    /// Stop a frame's maintenance iterations early once an iteration moved no point more
    /// than this × λf and inserted and deleted none (0: always `iterations`). See
    /// [`super::surface::SurfaceParams::converge`].
    pub converge: Real,
    pub init_iterations: usize,
    pub laplacian: LaplacianKind,
    pub wave_speed: Option<Real>,
    pub damping: Real,
    pub seed_frequency: Option<Real>,
    pub octaves: usize,
    pub max_amplitude: Option<Real>,
    pub max_frequency: Option<Real>,
    pub seed_step: Option<Real>,
    pub seed_max: Option<Real>,
    pub curvature_min: Option<Real>,
    pub curvature_max: Option<Real>,
    pub frame_time: Real,
    pub walls: Option<[Real; 6]>,
    pub obstacles: Vec<ObstacleSpec>,
    pub max_points: usize,
    /// Refuse runs whose surface would need more than this many GB (10⁹ bytes).
    pub max_memory_gb: Real,
    pub seed: u64,
    // wrinkles (§2.C)
    pub model: super::wrinkle::Model,
    pub alpha_h: Real,
    pub alpha_laplacian: Real,
    pub wrinkle_tolerance: Real,
    pub wrinkle_max_iterations: usize,
    pub wrinkle_seed: u64,
    pub wrinkle_relaxation: Real,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            lambda_c: None,
            lambda_f: None,
            density: 20.0,
            outer_radius: 1.0,
            inner_radius: 0.5,
            band_psi: true,
            band_radius: 2.0,
            advect_radius: 2.0,
            advect_density: true,
            advect_step: 0.75,
            normal_radius: 1.0,
            tangent_radius: 1.0,
            laplacian_radius: 2.0,
            curvature_radius: 1.0,
            delete_distance: 0.75,
            normal_factor: 1.0,
            tangent_factor: 0.5,
            level_min: -0.2,
            level_max: 1.2,
            max_neighbours: None,
            iterations: 5,
            converge: 0.0,
            init_iterations: 30,
            laplacian: LaplacianKind::Affine,
            wave_speed: None,
            damping: 0.05,
            seed_frequency: None,
            octaves: 1,
            max_amplitude: None,
            max_frequency: None,
            seed_step: None,
            seed_max: None,
            curvature_min: None,
            curvature_max: None,
            frame_time: 1.0,
            walls: None,
            obstacles: Vec::new(),
            max_points: 20_000_000,
            max_memory_gb: 8.0,
            seed: 1,
            // wrinkles
            model: super::wrinkle::Model::Waves,
            alpha_h: 0.02,
            alpha_laplacian: 0.1,
            wrinkle_tolerance: 1e-4,
            wrinkle_max_iterations: 1000,
            wrinkle_seed: 1,
            wrinkle_relaxation: 0.8,
        }
    }
}

/// Lengths derived from the parameters and λc.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Lengths {
    pub lambda_c: Real,
    pub lambda_f: Real,
    pub outer: Real,
    pub inner: Real,
}

impl Params {
    /// Every problem with the values, for one usage error.
    pub fn problems(&self) -> Vec<String> {
        let mut p = Vec::new();
        let mut pos = |v: Real, name: &str| {
            if !(v > 0.0 && v.is_finite()) {
                p.push(format!("{name} must be positive (got {v})"));
            }
        };
        if let Some(l) = self.lambda_c {
            pos(l, "lambda_c");
        }
        if let Some(l) = self.lambda_f {
            pos(l, "lambda_f");
        }
        pos(self.density, "density");
        pos(self.outer_radius, "outer_radius");
        pos(self.band_radius, "band_radius");
        pos(self.advect_radius, "advect_radius");
        pos(self.normal_radius, "normal_radius");
        pos(self.tangent_radius, "tangent_radius");
        pos(self.laplacian_radius, "laplacian_radius");
        pos(self.curvature_radius, "curvature_radius");
        pos(self.delete_distance, "delete_distance");
        pos(self.frame_time, "frame_time");
        pos(self.max_memory_gb, "max_memory_gb");
        if !(self.advect_step >= 0.0 && self.advect_step.is_finite()) {
            p.push(format!(
                "advect_step must be ≥ 0 (0: one advection step per frame; got {})",
                self.advect_step
            ));
        }
        if !(self.converge >= 0.0 && self.converge.is_finite()) {
            p.push(format!(
                "converge must be ≥ 0 (× λf; 0: always run every iteration; got {})",
                self.converge
            ));
        }
        if let Some(c) = self.wave_speed {
            if !(c >= 0.0 && c.is_finite()) {
                p.push(format!("wave_speed must be ≥ 0 (got {c})"));
            }
        }
        if !(self.inner_radius > 0.0 && self.inner_radius < 0.75) {
            p.push(format!(
                "inner_radius (× R) must be in (0, 0.75) so that Eq. 2.8 has a solution (got {})",
                self.inner_radius
            ));
        }
        if !(self.level_min < 0.0 && self.level_max > 1.0) {
            p.push("level_min must be < 0 and level_max > 1".into());
        }
        if let Some(w) = self.walls {
            if !(0..3).all(|a| w[a] < w[a + 3]) {
                p.push("walls: expected xmin,ymin,zmin,xmax,ymax,zmax with min < max".into());
            }
        }
        // wrinkles
        p.extend(super::wrinkle::problems(
            self.alpha_h,
            self.alpha_laplacian,
            self.wrinkle_tolerance,
            self.wrinkle_max_iterations,
            self.wrinkle_relaxation,
        ));
        p
    }

    /// λf and the radii for a given λc.
    pub fn lengths(&self, lambda_c: Real) -> Lengths {
        let outer = self.outer_radius * lambda_c;
        let inner = self.inner_radius * outer;
        let lambda_f = self
            .lambda_f
            .unwrap_or(std::f64::consts::PI * (outer + inner) / self.density);
        Lengths {
            lambda_c,
            lambda_f,
            outer,
            inner,
        }
    }

    /// The band of §2.3.3 for these lengths.
    pub fn band(&self, l: &Lengths) -> BandParams {
        BandParams {
            lambda_c: l.lambda_c,
            outer: l.outer,
            inner: l.inner,
            mu: 1.5 * l.outer,
            radius: self.band_radius * l.outer,
            psi: self.band_psi,
        }
    }

    /// Surface maintenance parameters for these lengths.
    pub fn surface(&self, l: &Lengths) -> SurfaceParams {
        SurfaceParams {
            lambda_f: l.lambda_f,
            advect_radius: self.advect_radius * l.lambda_c,
            advect_density: self.advect_density,
            advect_step: (self.advect_step > 0.0).then_some(self.advect_step * l.lambda_c),
            converge: (self.converge > 0.0).then_some(self.converge * l.lambda_f),
            normal_radius: self.normal_radius * l.lambda_c,
            tangent_radius: self.tangent_radius * l.lambda_f,
            delete_dist: self.delete_distance * l.lambda_f,
            normal_factor: self.normal_factor,
            tangent_factor: self.tangent_factor,
            level_range: (self.level_min, self.level_max),
            seed: self.seed,
            max_neighbours: self.max_neighbours,
        }
    }
}
