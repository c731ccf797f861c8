//! The model factory: the reduced velocity model that a [`Scene`] asks for, behind the
//! [`Model`] trait — the 2D lattice of §3.4–3.5 ([`Model2`]) or the 3D lattice of
//! collocated triplets of §3.4.6 ([`Model3`]) — optionally with the interaction dictionary
//! of §3.5.4 kept in a file ([`build_model_cached`], `iterfx smoke --dictionary`).

use crate::smoke::basis::analytic::Tiling;
use crate::smoke::model::cascade::CascadeParams;
use crate::smoke::model::interactions_2d::Dictionary;
use crate::smoke::model::interactions_3d::Dictionary3;
use crate::smoke::model::lattice_2d::LatticeSpec;
use crate::smoke::model::lattice_3d::{Lattice3, Lattice3Spec};
use crate::smoke::model::reduced_2d::Model2;
use crate::smoke::model::reduced_3d::Model3;
use crate::smoke::model::Model;
use crate::smoke::sim::scene::Scene;
use std::fs::File;
use std::io::BufReader;
use std::path::Path;
use std::time::Instant;

/// Tabulation cells per axis of the templates the simulation uses.
pub const SIM_CELLS: usize = 32;

fn tiling(scene: &Scene) -> Tiling {
    if scene.phi == 0.5 {
        Tiling::Half
    } else {
        Tiling::Quarter
    }
}

fn cascade(scene: &Scene) -> CascadeParams {
    CascadeParams {
        lambda: scene.energy.lambda,
        epsilon: scene.energy.epsilon,
    }
}

fn spec2(scene: &Scene) -> LatticeSpec {
    let (lo, hi) = scene.bounds();
    LatticeSpec {
        lo: [lo.0[0], lo.0[1]],
        hi: [hi.0[0], hi.0[1]],
        tiling: tiling(scene),
        coarsest: scene.layers.coarsest,
        levels: scene.layers.levels,
        max_aniso_log2: scene.layers.anisotropy,
        offset: scene.offset,
        cells: SIM_CELLS,
    }
}

fn spec3(scene: &Scene) -> Result<Lattice3Spec, String> {
    if scene.layers.anisotropy != 0 {
        return Err("layers.anisotropy must be 0 in 3D (the thesis uses isotropic 3D layers with φ = 1/4 and offsets, §3.6)".into());
    }
    let (lo, hi) = scene.bounds();
    Ok(Lattice3Spec {
        lo: lo.0,
        hi: hi.0,
        tiling: tiling(scene),
        coarsest: scene.layers.coarsest,
        levels: scene.layers.levels,
        offset: scene.offset,
        cells: SIM_CELLS,
    })
}

/// Builds the model of `scene` (valid per [`Scene::problems`]): layers from
/// `layers.coarsest`/`levels`/`anisotropy`, tiling `phi`, `offset`, over `domain`, with the
/// cascade of `energy` (τ(k) < 1 is the model's check). Errors are one-line messages.
pub fn build_model(scene: &Scene) -> Result<Box<dyn Model>, String> {
    match scene.dimension {
        2 => Model2::build(spec2(scene), cascade(scene), scene.transport.method())
            .map(|m| Box::new(m) as Box<dyn Model>)
            .map_err(|e| e.to_string()),
        3 => Model3::new(spec3(scene)?, cascade(scene))
            .map(|m| Box::new(m) as Box<dyn Model>)
            .map_err(|e| e.to_string()),
        d => Err(format!("dimension must be 2 or 3, got {d}")),
    }
}

/// What [`build_model_cached`] did with the dictionary file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DictionaryAction {
    /// The file answered every lookup; it was not rewritten.
    Loaded,
    /// There was no file: every value was computed and the file written.
    Built,
    /// The file lacked values this scene needs: they were computed and the file rewritten
    /// with the old and the new ones.
    Extended,
}

/// The outcome of [`build_model_cached`].
#[derive(Clone, Debug)]
pub struct DictionaryReport {
    pub action: DictionaryAction,
    /// Values (2D keys, 3D positions) in the dictionary after the build.
    pub entries: usize,
    /// Values computed by this build.
    pub computed: usize,
    /// Seconds reading the file (0 without one).
    pub load_s: f64,
    /// Seconds building the model (including computing missing values).
    pub build_s: f64,
}

/// Problems of [`build_model_cached`]: the model itself (as [`build_model`]), an unusable
/// dictionary file, or writing it (the messages name the file).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CachedBuildError {
    #[error("{0}")]
    Model(String),
    #[error("{0}")]
    File(String),
    #[error("{0}")]
    Write(String),
}

fn file_error(path: &Path, e: &dyn std::fmt::Display) -> CachedBuildError {
    CachedBuildError::File(format!(
        "{}: {e}; delete the file to rebuild it, or pass another --dictionary path",
        path.display()
    ))
}

fn open(path: &Path) -> Result<Option<BufReader<File>>, CachedBuildError> {
    match File::open(path) {
        Ok(f) if f.metadata().is_ok_and(|m| m.is_dir()) => Err(CachedBuildError::File(format!(
            "{}: is a directory, not a dictionary file",
            path.display()
        ))),
        Ok(f) => Ok(Some(BufReader::new(f))),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(CachedBuildError::File(format!(
            "{}: cannot read the dictionary: {e}",
            path.display()
        ))),
    }
}

/// [`build_model`] with the interaction dictionary of §3.5.4 kept in `path`: an existing
/// file is loaded (it must have been built for the same parameters — φ and offsets in 3D,
/// template cells in 2D, the same quadrature and basis — else the error names the
/// differing parameter and the file, which is left alone); values the scene needs that it
/// lacks are computed, and the file is (re)written atomically whenever something was
/// computed. The model is bit-identical to the one of [`build_model`].
pub fn build_model_cached(
    scene: &Scene,
    path: &Path,
) -> Result<(Box<dyn Model>, DictionaryReport), CachedBuildError> {
    let model_err = |e: &dyn std::fmt::Display| CachedBuildError::Model(e.to_string());
    let t0 = Instant::now();
    let file = open(path)?;
    let existed = file.is_some();
    let (model, bytes, entries, computed, load_s, build_s): (Box<dyn Model>, _, _, _, _, _) =
        match scene.dimension {
            2 => {
                let mut dict = match file {
                    Some(mut r) => {
                        Dictionary::load(&mut r, SIM_CELLS).map_err(|e| file_error(path, &e))?
                    }
                    None => Dictionary::new(SIM_CELLS),
                };
                let load_s = t0.elapsed().as_secs_f64();
                let t1 = Instant::now();
                let before = dict.misses;
                let m = Model2::new(
                    spec2(scene),
                    cascade(scene),
                    scene.transport.method(),
                    &mut dict,
                )
                .map_err(|e| model_err(&e))?;
                let build_s = t1.elapsed().as_secs_f64();
                let computed = dict.misses - before;
                let mut bytes = Vec::new();
                if computed > 0 || !existed {
                    dict.save(&mut bytes).map_err(|e| file_error(path, &e))?;
                }
                (Box::new(m), bytes, dict.len(), computed, load_s, build_s)
            }
            3 => {
                let lat = Lattice3::new(spec3(scene).map_err(|e| model_err(&e))?)
                    .map_err(|e| model_err(&e))?;
                let mut dict = match file {
                    Some(mut r) => {
                        Dictionary3::load(&mut r, &lat).map_err(|e| file_error(path, &e))?
                    }
                    None => Dictionary3::for_lattice(&lat),
                };
                let load_s = t0.elapsed().as_secs_f64();
                let t1 = Instant::now();
                let m = Model3::from_lattice(lat, cascade(scene), &mut dict)
                    .map_err(|e| model_err(&e))?;
                let build_s = t1.elapsed().as_secs_f64();
                let computed = m.stencils().computed;
                let mut bytes = Vec::new();
                if computed > 0 || !existed {
                    dict.save(&mut bytes).map_err(|e| file_error(path, &e))?;
                }
                (Box::new(m), bytes, dict.len(), computed, load_s, build_s)
            }
            d => return Err(model_err(&format!("dimension must be 2 or 3, got {d}"))),
        };
    let action = match (existed, computed > 0) {
        (false, _) => DictionaryAction::Built,
        (true, true) => DictionaryAction::Extended,
        (true, false) => DictionaryAction::Loaded,
    };
    if action != DictionaryAction::Loaded {
        crate::io::atomic::write_atomic_bytes(path, &bytes)
            .map_err(|e| CachedBuildError::Write(e.to_string()))?;
    }
    Ok((
        model,
        DictionaryReport {
            action,
            entries,
            computed,
            load_s,
            build_s,
        },
    ))
}
