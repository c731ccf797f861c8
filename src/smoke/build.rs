//! The model factory: the reduced velocity model that a [`Scene`] asks for, behind the
//! [`Model`] trait — the 2D lattice of §3.4–3.5 ([`Model2`]) or the 3D lattice of
//! collocated triplets of §3.4.6 ([`Model3`]).

use super::basis::Tiling;
use super::cascade::CascadeParams;
use super::lattice::LatticeSpec;
use super::lattice3::Lattice3Spec;
use super::model::Model;
use super::model2::Model2;
use super::model3::Model3;
use super::scene::Scene;
use super::transport::Method;

/// Tabulation cells per axis of the templates the simulation uses.
pub const SIM_CELLS: usize = 32;

/// Builds the model of `scene` (valid per [`Scene::problems`]): layers from
/// `layers.coarsest`/`levels`/`anisotropy`, tiling `phi`, `offset`, over `domain`, with the
/// cascade of `energy` (τ(k) < 1 is the model's check). Errors are one-line messages.
pub fn build_model(scene: &Scene) -> Result<Box<dyn Model>, String> {
    let tiling = if scene.phi == 0.5 {
        Tiling::Half
    } else {
        Tiling::Quarter
    };
    let cascade = CascadeParams {
        lambda: scene.energy.lambda,
        epsilon: scene.energy.epsilon,
    };
    let (lo, hi) = scene.bounds();
    match scene.dimension {
        2 => {
            let spec = LatticeSpec {
                lo: [lo.0[0], lo.0[1]],
                hi: [hi.0[0], hi.0[1]],
                tiling,
                coarsest: scene.layers.coarsest,
                levels: scene.layers.levels,
                max_aniso_log2: scene.layers.anisotropy,
                offset: scene.offset,
                cells: SIM_CELLS,
            };
            Model2::build(spec, cascade, Method::Linear)
                .map(|m| Box::new(m) as Box<dyn Model>)
                .map_err(|e| e.to_string())
        }
        3 => {
            if scene.layers.anisotropy != 0 {
                return Err("layers.anisotropy must be 0 in 3D (the thesis uses isotropic 3D layers with φ = 1/4 and offsets, §3.6)".into());
            }
            let spec = Lattice3Spec {
                lo: lo.0,
                hi: hi.0,
                tiling,
                coarsest: scene.layers.coarsest,
                levels: scene.layers.levels,
                offset: scene.offset,
                cells: SIM_CELLS,
            };
            Model3::new(spec, cascade)
                .map(|m| Box::new(m) as Box<dyn Model>)
                .map_err(|e| e.to_string())
        }
        d => Err(format!("dimension must be 2 or 3, got {d}")),
    }
}
