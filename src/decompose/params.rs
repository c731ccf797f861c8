//! Resolved parameters of `iterfx decompose` (JSON config keys = flag names).
//!
//! Lengths: pupil in millimetres, eye offsets in millimetres, distances in diopters,
//! field of view in degrees (horizontal; square pixels). See `iterfx decompose --help`.

use super::solve::{ConvChoice, SolveParams, SolverKind};
use crate::decompose::geometry::MAX_FOCAL_SLICES;
use crate::io::stack::{ColorSpace, DepthUnit};
use crate::math::Real;
use serde::{Deserialize, Serialize};

/// `--focal-slices`: a count spread uniformly over the display range, or explicit diopters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum FocalSlices {
    Count(usize),
    List(Vec<Real>),
}

impl std::str::FromStr for FocalSlices {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if !s.contains(',') {
            if let Ok(n) = s.trim().parse::<usize>() {
                return Ok(FocalSlices::Count(n));
            }
        }
        s.split(',')
            .map(|v| {
                v.trim()
                    .parse::<Real>()
                    .map_err(|_| format!("{s:?}: expected N or a list of diopters"))
            })
            .collect::<Result<Vec<_>, _>>()
            .map(FocalSlices::List)
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OutputFormat {
    Png,
    Exr,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Params {
    pub depth_unit: DepthUnit,
    pub depth_scale: Real,
    pub displays: Vec<Real>,
    pub focal_slices: Option<FocalSlices>,
    pub pupil_mm: Option<Real>,
    pub fov_deg: Option<Real>,
    pub color_space: Option<ColorSpace>,
    pub solver: SolverKind,
    pub iterations: usize,
    pub alpha: Option<Real>,
    pub alpha_rel_hat: Real,
    pub blur_gradient_steps: usize,
    pub beta: Real,
    pub force: bool,
    pub conv: ConvChoice,
    pub tolerance: Real,
    pub admm_rho: Real,
    pub admm_relaxation: Real,
    pub admm_accelerate: bool,
    pub warm_start: bool,
    pub eye_offset_mm: Option<Vec<Real>>,
    pub gaze: Option<Vec<Real>>,
    pub gaze_track: Option<String>,
    pub max_layers: usize,
    pub max_memory_gb: Real,
}

pub const DEFAULT_PUPIL_MM: Real = 4.0;
pub const DEFAULT_FOV_DEG: Real = 20.0;
pub const DEFAULT_FOCAL_SLICES: usize = 12;

impl Default for Params {
    fn default() -> Self {
        let s = SolveParams::default();
        Params {
            depth_unit: DepthUnit::Metres,
            depth_scale: 0.001,
            displays: vec![0.6, 1.2, 1.8],
            focal_slices: None,
            pupil_mm: None,
            fov_deg: None,
            color_space: None,
            solver: s.solver,
            iterations: s.iterations,
            alpha: s.alpha,
            alpha_rel_hat: s.alpha_rel_hat,
            blur_gradient_steps: s.blur_gradient_steps,
            beta: s.beta,
            force: s.force,
            conv: s.conv,
            tolerance: s.tolerance,
            admm_rho: s.admm_rho,
            admm_relaxation: s.admm_relaxation,
            admm_accelerate: s.admm_accelerate,
            warm_start: false,
            eye_offset_mm: None,
            gaze: None,
            gaze_track: None,
            max_layers: 32,
            max_memory_gb: s.max_memory_gb,
        }
    }
}

impl Params {
    pub fn solve_params(&self) -> SolveParams {
        SolveParams {
            solver: self.solver,
            iterations: self.iterations,
            alpha: self.alpha,
            alpha_rel_hat: self.alpha_rel_hat,
            blur_gradient_steps: self.blur_gradient_steps,
            beta: self.beta,
            force: self.force,
            conv: self.conv,
            tolerance: self.tolerance,
            admm_rho: self.admm_rho,
            admm_relaxation: self.admm_relaxation,
            admm_accelerate: self.admm_accelerate,
            max_memory_gb: self.max_memory_gb,
        }
    }

    /// Every problem with the parameters themselves (before any file is read).
    pub fn problems(&self) -> Vec<String> {
        let mut p = Vec::new();
        if self.displays.is_empty() {
            p.push("--displays needs at least one plane".into());
        }
        if self.displays.iter().any(|d| !d.is_finite() || *d < 0.0) {
            p.push(format!(
                "--displays must be finite diopters ≥ 0, got {:?}",
                self.displays
            ));
        }
        if self.displays.windows(2).any(|w| w[1] <= w[0]) {
            p.push(format!(
                "--displays must be strictly increasing (diopters), got {:?}",
                self.displays
            ));
        }
        match &self.focal_slices {
            Some(FocalSlices::Count(0)) => p.push("--focal-slices must be at least 1".into()),
            Some(FocalSlices::Count(n)) if *n > MAX_FOCAL_SLICES => p.push(format!(
                "--focal-slices {n} is more than the limit of {MAX_FOCAL_SLICES} slices"
            )),
            Some(FocalSlices::List(l)) if l.len() > MAX_FOCAL_SLICES => p.push(format!(
                "--focal-slices lists {} slices, more than the limit of {MAX_FOCAL_SLICES}",
                l.len()
            )),
            Some(FocalSlices::List(l)) if l.is_empty() || l.iter().any(|v| !v.is_finite()) => p
                .push(format!(
                    "--focal-slices list must be finite diopters, got {l:?}"
                )),
            _ => {}
        }
        if let Some(v) = self.pupil_mm {
            if !(v.is_finite() && v > 0.0) {
                p.push(format!("--pupil-mm must be > 0, got {v}"));
            }
        }
        if let Some(v) = self.fov_deg {
            if !(v.is_finite() && v > 0.0 && v < 180.0) {
                p.push(format!("--fov-deg must be in (0, 180), got {v}"));
            }
        }
        if let Some(a) = self.alpha {
            if !(a.is_finite() && a > 0.0) {
                p.push(format!("--alpha must be > 0, got {a}"));
            }
        }
        if !(self.alpha_rel_hat.is_finite() && self.alpha_rel_hat > 0.0) {
            p.push(format!(
                "--alpha-rel-hat must be > 0, got {}",
                self.alpha_rel_hat
            ));
        }
        if !(self.beta.is_finite() && self.beta >= 0.0) {
            p.push(format!("--beta must be ≥ 0, got {}", self.beta));
        }
        if !(self.tolerance.is_finite() && self.tolerance >= 0.0) {
            p.push(format!("--tolerance must be ≥ 0, got {}", self.tolerance));
        }
        if !(self.admm_rho.is_finite() && self.admm_rho > 0.0) {
            p.push(format!("--admm-rho must be > 0, got {}", self.admm_rho));
        }
        if !(self.admm_relaxation > 0.0 && self.admm_relaxation < 2.0) {
            p.push(format!(
                "--admm-relaxation must be in (0, 2), got {}",
                self.admm_relaxation
            ));
        }
        if !(self.depth_scale.is_finite() && self.depth_scale > 0.0) {
            p.push(format!(
                "--depth-scale must be > 0, got {}",
                self.depth_scale
            ));
        }
        for (name, v) in [
            ("--eye-offset-mm", &self.eye_offset_mm),
            ("--gaze", &self.gaze),
        ] {
            if let Some(v) = v {
                if v.len() != 3 || v.iter().any(|x| !x.is_finite()) {
                    p.push(format!(
                        "{name} needs three finite numbers x,y,z, got {v:?}"
                    ));
                }
            }
        }
        if self.gaze_track.is_some() && (self.eye_offset_mm.is_some() || self.gaze.is_some()) {
            p.push("give either --gaze-track or --eye-offset-mm/--gaze, not both".into());
        }
        if self.max_layers == 0 || self.max_layers > 1024 {
            p.push(format!(
                "--max-layers must be in 1..=1024, got {}",
                self.max_layers
            ));
        }
        p
    }
}
