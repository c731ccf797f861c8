//! Display and eye geometry of §4.3.1–4.3.2: display planes and focal slices in
//! diopters, pupil diameter, field of view, image size (tangent-angle pixels).

use super::kernels::{blur_radius_px, disk_kernel, disk_support, Kernel};
use crate::math::Real;

#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Geometry {
    /// Display planes, diopters, strictly increasing.
    pub displays: Vec<Real>,
    /// Focal slices, diopters, increasing.
    pub focal: Vec<Real>,
    /// Pupil diameter φ in metres.
    pub pupil_m: Real,
    /// Horizontal field of view in degrees (vertical follows from square pixels).
    pub fov_x_deg: Real,
    pub width: usize,
    pub height: usize,
}

impl Geometry {
    /// Every problem with the numbers, one message each.
    pub fn problems(&self) -> Vec<String> {
        let mut p = Vec::new();
        if self.displays.is_empty() {
            p.push("at least one display plane is required".to_string());
        }
        if self.displays.iter().any(|d| !d.is_finite() || *d < 0.0) {
            p.push(format!(
                "display distances must be finite diopters ≥ 0, got {:?}",
                self.displays
            ));
        }
        if self.displays.windows(2).any(|w| w[1] <= w[0]) {
            p.push(format!(
                "display distances must be strictly increasing (diopters), got {:?}",
                self.displays
            ));
        }
        if self.focal.is_empty() {
            p.push("at least one focal slice is required".to_string());
        }
        if self.focal.iter().any(|f| !f.is_finite()) {
            p.push(format!(
                "focal slice distances must be finite, got {:?}",
                self.focal
            ));
        }
        if !(self.pupil_m.is_finite() && self.pupil_m > 0.0) {
            p.push(format!(
                "pupil diameter must be > 0, got {} mm",
                self.pupil_m * 1e3
            ));
        }
        if !(self.fov_x_deg.is_finite() && self.fov_x_deg > 0.0 && self.fov_x_deg < 180.0) {
            p.push(format!(
                "field of view must be in (0, 180) degrees, got {}",
                self.fov_x_deg
            ));
        }
        if self.width == 0 || self.height == 0 {
            p.push("images must be at least 1×1".to_string());
        }
        if p.is_empty() {
            // A blur wider than the image leaves nothing of it to decompose (and would size
            // kernels and tori without bound).
            let r = self.max_radius_px(&self.focal);
            let side = self.width.max(self.height) as Real;
            if r > side || r.is_nan() {
                p.push(format!(
                    "the largest blur radius, {r:.3e} px, exceeds the image ({}×{}): lower the pupil or the display and focal range",
                    self.width, self.height
                ));
            }
        }
        p
    }

    /// Pixel pitch in tangent units: `2·tan(fov_x/2) / width`.
    pub fn pitch(&self) -> Real {
        2.0 * (0.5 * self.fov_x_deg.to_radians()).tan() / self.width as Real
    }

    /// `[tan(fov_x/2), tan(fov_y/2)]` with square pixels.
    pub fn tan_half_fov(&self) -> [Real; 2] {
        let tx = (0.5 * self.fov_x_deg.to_radians()).tan();
        [tx, tx * self.height as Real / self.width as Real]
    }

    pub fn radius_px(&self, display: Real, focus: Real) -> Real {
        blur_radius_px(display, focus, self.pupil_m, self.pitch())
    }

    /// Kernels `K̄(f, d)` for every display at focus `f` (Eq. 4.5).
    pub fn kernels_at(&self, focus: Real) -> Vec<Kernel> {
        self.displays
            .iter()
            .map(|&d| disk_kernel(self.radius_px(d, focus)))
            .collect()
    }

    /// Largest blur radius in pixels over the displays and the given foci.
    pub fn max_radius_px(&self, foci: &[Real]) -> Real {
        let mut m: Real = 0.0;
        for &f in foci {
            for &d in &self.displays {
                m = m.max(self.radius_px(d, f));
            }
        }
        m
    }

    /// The black band of §4.3.2: the largest integer kernel support radius.
    pub fn pad(&self) -> usize {
        self.focal
            .iter()
            .flat_map(|&f| self.displays.iter().map(move |&d| (d, f)))
            .map(|(d, f)| disk_support(self.radius_px(d, f)))
            .max()
            .unwrap_or(0)
    }
}

/// Most focal slices a stack may have (`--focal-slices`, `focal-stack --slices`, a
/// stack.json): far more than any multifocal display uses (the thesis: 3–16).
pub const MAX_FOCAL_SLICES: usize = 1024;

/// `n` focal distances spread uniformly over the display range (inclusive);
/// one slice sits at the middle of the range.
pub fn uniform_slices(first: Real, last: Real, n: usize) -> Vec<Real> {
    match n {
        0 => Vec::new(),
        1 => vec![0.5 * (first + last)],
        _ => (0..n)
            .map(|i| first + (last - first) * i as Real / (n - 1) as Real)
            .collect(),
    }
}
