//! The reference implementation's settings in this tool's units.
//!
//! mantaflow's surface-turbulence plugin (`particleSurfaceTurbulence`, by the thesis's
//! author) measures lengths in grid cells and advances its waves by its own `dt` per call,
//! one call per frame when it is driven by a frame sequence. iterfx measures lengths in the
//! input's units and times in frames (`frame_time` 1). [`PluginSettings::to_params`] is the
//! conversion, key by key (s = length of a cell, `dt` = plugin time per frame):
//!
//! | plugin | iterfx | conversion |
//! |---|---|---|
//! | `surfaceDensity` | `density` | same (λf = π(R + r)/density in both) |
//! | `nbSurfaceMaintenanceIterations` | `iterations`, `init_iterations` | n, 6n (the plugin runs 6n at its first call) |
//! | `outerRadius` (cells) | `outer_radius` (× λc, λc = s) | same; inner R/2 in both |
//! | `waveSpeed` (cells per plugin time) | `wave_speed` (length per frame) | × dt × s |
//! | `waveDamping` (per plugin time) | `damping` (per frame) | × dt (both divide h and ∂h/∂t by 1 + rate·step) |
//! | `waveSeedFrequency` (rad per cell) | `seed_frequency` (rad per length) | / s (the seed phase per frame, dt·c·f, is then equal) |
//! | `waveMaxAmplitude` (cells) | `max_amplitude` | × s |
//! | `waveMaxFrequency` (per plugin time) | `max_frequency` (per frame) | × dt |
//! | `waveMaxSeedingAmplitude` (× max amplitude) | `seed_max` | × `waveMaxAmplitude` × s |
//! | `waveSeedStepSizeRatioOfMax` | `seed_step` | × `seed_max` (a step per call = per frame) |
//! | `waveSeedingCurvatureThresholdRegionCenter` ± `…Radius` (cells) | `curvature_min`, `curvature_max` | (centre ∓ radius) × s |
//! | domain `[2, res − 2]` cells | `walls` | × s |
//!
//! The plugin's fixed choices are set too: band sums over 1.5R without ψ, plain triangular
//! advection weights over 2R in one step, normal and curvature radius (R + r)/2, tangent and
//! Laplacian radius 2.1λf, deletion at 0.67λf, normal and tangent steps 0.75 and 0.25λf.

use super::params::Params;
use crate::math::Real;

/// The plugin's parameters (its Python keyword arguments), in its units.
#[derive(Clone, Debug, PartialEq)]
pub struct PluginSettings {
    pub res: usize,
    pub outer_radius: Real,
    pub surface_density: Real,
    pub maintenance_iterations: usize,
    pub dt: Real,
    pub wave_speed: Real,
    pub wave_damping: Real,
    pub wave_seed_frequency: Real,
    pub wave_max_amplitude: Real,
    pub wave_max_frequency: Real,
    pub wave_max_seeding_amplitude: Real,
    pub curvature_threshold_center: Real,
    pub curvature_threshold_radius: Real,
    pub seed_step_ratio_of_max: Real,
}

impl PluginSettings {
    /// The values of the plugin's shipped example scene (res 32), the settings of
    /// `configs/upres-mantaflow.json`.
    pub fn example() -> Self {
        PluginSettings {
            res: 32,
            outer_radius: 1.0,
            surface_density: 12.0,
            maintenance_iterations: 6,
            dt: 0.005,
            wave_speed: 32.0,
            wave_damping: 0.05,
            wave_seed_frequency: 4.0,
            wave_max_amplitude: 0.5,
            wave_max_frequency: 128.0,
            wave_max_seeding_amplitude: 0.5,
            curvature_threshold_center: 0.025,
            curvature_threshold_radius: 0.01,
            seed_step_ratio_of_max: 0.05,
        }
    }

    /// These settings for a domain of side `domain` (input units) covering `res` cells,
    /// one plugin call per frame.
    pub fn to_params(&self, domain: Real) -> Params {
        let s = domain / self.res as Real;
        let seed_max = self.wave_max_seeding_amplitude * self.wave_max_amplitude * s;
        let (lo, hi) = (2.0 * s, (self.res as Real - 2.0) * s);
        Params {
            density: self.surface_density,
            iterations: self.maintenance_iterations,
            init_iterations: 6 * self.maintenance_iterations,
            outer_radius: self.outer_radius,
            inner_radius: 0.5,
            band_psi: false,
            band_radius: 1.5,
            advect_density: false,
            advect_step: 0.0,
            normal_radius: 0.75,
            curvature_radius: 0.75,
            tangent_radius: 2.1,
            laplacian_radius: 2.1,
            delete_distance: 0.67,
            normal_factor: 0.75,
            tangent_factor: 0.25,
            wave_speed: Some(self.wave_speed * self.dt * s),
            damping: self.wave_damping * self.dt,
            seed_frequency: Some(self.wave_seed_frequency / s),
            max_amplitude: Some(self.wave_max_amplitude * s),
            max_frequency: Some(self.wave_max_frequency * self.dt),
            seed_max: Some(seed_max),
            seed_step: Some(self.seed_step_ratio_of_max * seed_max),
            curvature_min: Some(
                (self.curvature_threshold_center - self.curvature_threshold_radius) * s,
            ),
            curvature_max: Some(
                (self.curvature_threshold_center + self.curvature_threshold_radius) * s,
            ),
            walls: Some([lo, lo, lo, hi, hi, hi]),
            ..Params::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::upres::sim::Upres;

    const CONFIG: &str = include_str!("../../configs/upres-mantaflow.json");

    #[test]
    fn the_shipped_config_is_the_converted_example_scene() {
        // Key by key; numbers to 1e-14 relative (the JSON parser's last bit is not exact).
        let shipped: Params = serde_json::from_str(CONFIG).unwrap();
        let converted = PluginSettings::example().to_params(1.0);
        fn same(a: &serde_json::Value, b: &serde_json::Value) -> bool {
            use serde_json::Value as V;
            match (a, b) {
                (V::Number(x), V::Number(y)) => {
                    let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
                    (x - y).abs() <= 1e-14 * x.abs().max(y.abs())
                }
                (V::Array(x), V::Array(y)) => {
                    x.len() == y.len() && x.iter().zip(y).all(|(a, b)| same(a, b))
                }
                (V::Object(x), V::Object(y)) => {
                    x.len() == y.len()
                        && x.iter().all(|(k, a)| y.get(k).is_some_and(|b| same(a, b)))
                }
                _ => a == b,
            }
        }
        let (a, b) = (
            serde_json::to_value(&shipped).unwrap(),
            serde_json::to_value(&converted).unwrap(),
        );
        assert!(
            same(&a, &b),
            "regenerate configs/upres-mantaflow.json from PluginSettings::example():\n{a}\n{b}"
        );
        // And a key the conversion sets differently would be caught.
        let mut c = converted.clone();
        c.damping = 0.05;
        assert!(!same(&a, &serde_json::to_value(&c).unwrap()));
    }

    #[test]
    fn waves_per_frame_are_the_plugins_per_call() {
        // The plugin's example scene per call (= per frame), in cells, worked out by hand
        // from its parameters (dt 0.005, waveSpeed 32, waveDamping 0.05, waveSeedFrequency
        // 4, waveMaxAmplitude 0.5, waveMaxFrequency 128, seeding 0.5 × max, step 0.05,
        // thresholds 0.025 ± 0.01): a crest travels dt·c = 0.16 cells, the seed phase turns
        // dt·c·f = 0.64 rad, h and ∂h/∂t are divided by 1 + dt·γ = 1.00025, ∂h/∂t is
        // clamped to ±dt·F·W = 0.32 cells, seeding ramps between 0.015 and 0.035.
        let cell = 1.0 / 32.0;
        let params: Params = serde_json::from_str(CONFIG).unwrap();
        let sim = Upres::new(&params, cell);
        let w = &sim.wave_params;
        let close = |a: Real, b: Real| (a - b).abs() <= 1e-12 * b.abs();
        assert!(close(w.speed / cell, 0.16), "{}", w.speed / cell);
        assert!(close(w.speed * w.seed_freq, 0.64));
        // One wave step per frame (c·Δt = 0.41λf is inside the bound), so the per-frame
        // damping factor is 1/(1 + γ).
        assert_eq!(sim.substeps(), 1);
        assert!(close(1.0 / (1.0 + w.damping), 1.0 / 1.00025));
        assert!(close(w.max_freq * w.max_amplitude / cell, 0.32));
        assert!(close(w.max_amplitude / cell, 0.5));
        assert!(close(w.seed_max / cell, 0.25));
        assert!(close(w.seed_step / cell, 0.0125));
        assert!(close(w.c_min / cell, 0.015));
        assert!(close(w.c_max / cell, 0.035));
        assert_eq!(params.init_iterations, 36);
    }
}
