//! `iterfx decompose`: flags, and the frame loop that loads inputs, runs the solver of
//! `crate::decompose`, warps for gaze, evaluates against a ground truth and writes.

use super::config;
use super::run_flags::{RunFields, RunFlags};
use crate::decompose::gaze::{display_to_decomposed, warp_display, EyePose};
use crate::decompose::geometry::{uniform_slices, Geometry};
use crate::decompose::metrics::rmse;
use crate::decompose::params::{
    FocalSlices, OutputFormat, Params, DEFAULT_FOCAL_SLICES, DEFAULT_FOV_DEG, DEFAULT_PUPIL_MM,
};
use crate::decompose::scene;
use crate::decompose::solve::{memory_need_gb, reconstruct, Decomposer, SolveError};
use crate::decompose::synth;
use crate::io::image::{
    linear_to_srgb, read_image_info, read_image_with_format, write_exr, write_png16,
};
use crate::io::stack::{
    read_depth, read_focal_stack, read_focal_stack_from, stack_info, ColorSpace, DepthUnit,
};
use crate::math::Real;
use crate::pipeline::{
    self, usage, FrameContext, FramePattern, FrameRange, Report, Stepped, Stepping,
};
use crate::raster::{Image, Plane};
use anyhow::{Context, Result};
use serde::Serialize;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;

fn is_false(b: &bool) -> bool {
    !*b
}

/// Decompose a focal stack (or RGB + depth) onto D display planes (thesis ch. 4).
///
/// Without --focal-stack or --rgbd it runs the embedded layered RGB-D scene.
/// Every flag is also a key of the JSON --config file (same name, snake_case);
/// flags override the config. Distances are diopters (1/metres).
#[derive(clap::Args, Debug, Default, Serialize)]
#[command(next_help_heading = "Input")]
pub struct Args {
    /// JSON file of parameters (keys = flag names); flags override it.
    #[arg(long, value_name = "FILE")]
    #[serde(skip)]
    pub config: Option<PathBuf>,
    /// Print the fully resolved parameters as JSON and exit.
    #[arg(long)]
    #[serde(skip)]
    pub print_config: bool,

    /// Focal stack directory (images + stack.json sidecar), or a pattern like 'stack/{:04}/'.
    #[arg(long, value_name = "DIR")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub focal_stack: Option<String>,
    /// All-in-focus colour image and depth map (patterns allowed); the focal stack is
    /// synthesised with occlusion-aware thin-lens defocus.
    #[arg(long, num_args = 2, value_names = ["COLOR", "DEPTH"])]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rgbd: Option<Vec<String>>,
    /// Unit of --rgbd depth values [default: metres].
    #[arg(long, value_enum)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub depth_unit: Option<DepthUnit>,
    /// 16-bit PNG depth: stored value × this = depth in --depth-unit [default: 0.001, i.e. mm].
    #[arg(long, value_name = "S")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub depth_scale: Option<Real>,
    /// Colour space of input images; outputs are written in the same space. Solving is
    /// always in linear light [default: stack.json's, else srgb for PNG, linear for EXR].
    #[arg(long, value_enum)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub color_space: Option<ColorSpace>,

    /// Display planes in diopters, strictly increasing [default: 0.6,1.2,1.8].
    #[arg(
        long,
        value_delimiter = ',',
        value_name = "D1,D2,..",
        allow_hyphen_values = true,
        help_heading = "Display and eye"
    )]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub displays: Option<Vec<Real>>,
    /// Focal slices: N spread uniformly over the display range, or a list of diopters.
    /// With --focal-stack, selects those slices from the stack [default: all of a
    /// stack's slices; 12 for --rgbd].
    #[arg(
        long,
        value_name = "N|F1,F2,..",
        allow_hyphen_values = true,
        help_heading = "Display and eye"
    )]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub focal_slices: Option<FocalSlices>,
    /// Pupil diameter in millimetres (sets the blur radius (φ/2)|d−f|) [default: stack.json's, else 4].
    #[arg(long, value_name = "MM", help_heading = "Display and eye")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pupil_mm: Option<Real>,
    /// Horizontal field of view in degrees (square pixels) [default: stack.json's, else 20].
    #[arg(long, value_name = "DEG", help_heading = "Display and eye")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fov_deg: Option<Real>,
    /// Tracked eye offset from the nominal eye, millimetres (x right, y up, z toward the displays).
    #[arg(
        long,
        value_delimiter = ',',
        value_name = "X,Y,Z",
        allow_hyphen_values = true,
        help_heading = "Display and eye"
    )]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eye_offset_mm: Option<Vec<Real>>,
    /// Tracked gaze direction (normalised; nominal 0,0,1).
    #[arg(
        long,
        value_delimiter = ',',
        value_name = "X,Y,Z",
        allow_hyphen_values = true,
        help_heading = "Display and eye"
    )]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gaze: Option<Vec<Real>>,
    /// Per-frame eye track: JSON list of {"frame": N, "eye_offset_mm": [x,y,z], "gaze": [x,y,z]}.
    #[arg(long, value_name = "FILE", help_heading = "Display and eye")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gaze_track: Option<String>,

    /// Solver [default: jacobi].
    #[arg(long, value_enum, help_heading = "Solver")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub solver: Option<super::enums::Solver>,
    /// Iterations, blur-gradient steps included (more: closer to the optimum, linear in time) [default: 8].
    #[arg(long, value_name = "N", help_heading = "Solver")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub iterations: Option<usize>,
    /// Jacobi relaxation α of Eq. 4.8, absolute. Must be below the proven bound
    /// 2/Σ_d(F/λ_d) unless --force [default: alpha_rel_hat·α̂, α̂ = 1/Σ_d(F/λ_d) of Eq. 4.9].
    #[arg(long, value_name = "A", help_heading = "Solver")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub alpha: Option<Real>,
    /// α as a fraction of α̂ (the paper: 0.75; up to 2 converges, above diverges) [default: 0.75].
    #[arg(long, value_name = "R", help_heading = "Solver")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub alpha_rel_hat: Option<Real>,
    /// Jacobi steps on the blur-gradient system (Eq. 4.15) before the plain steps [default: 1].
    #[arg(long, value_name = "N", help_heading = "Solver")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub blur_gradient_steps: Option<usize>,
    /// Weight β of the blur-gradient term (Eq. 4.12) [default: 250].
    #[arg(long, value_name = "B", help_heading = "Solver")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub beta: Option<Real>,
    /// Run an α beyond the convergence bound (divergence is then detected and reported).
    #[arg(long, help_heading = "Solver")]
    #[serde(skip_serializing_if = "is_false")]
    pub force: bool,
    /// Convolution evaluation: direct sums, FFT, or auto by kernel size [default: auto].
    #[arg(long, value_enum, help_heading = "Solver")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub conv: Option<super::enums::Conv>,
    /// Stop early when the RMS change of the displays per iteration falls below this [default: 0].
    #[arg(long, value_name = "T", help_heading = "Solver")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tolerance: Option<Real>,
    /// ADMM penalty ρ as a multiple of F (smaller: closer to unconstrained least squares
    /// per step; larger: stronger pull to the box) [default: 0.03, tuned in BENCHMARKS.md].
    #[arg(long, value_name = "R", help_heading = "Solver")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub admm_rho: Option<Real>,
    /// ADMM over-relaxation in (0, 2) [default: 1.0].
    #[arg(long, value_name = "A", help_heading = "Solver")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub admm_relaxation: Option<Real>,
    /// ADMM with Nesterov momentum and restarts (fast ADMM, Goldstein et al. 2014).
    #[arg(long, help_heading = "Solver")]
    #[serde(skip_serializing_if = "is_false")]
    pub admm_accelerate: bool,
    /// Start each frame from the previous frame's displays (sequences; fewer iterations needed).
    #[arg(long, help_heading = "Solver")]
    #[serde(skip_serializing_if = "is_false")]
    pub warm_start: bool,
    /// Depth layers used to synthesise focal stacks from RGB-D [default: 32].
    #[arg(long, value_name = "N", help_heading = "Solver")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_layers: Option<usize>,
    /// Refuse problems whose estimated memory exceeds this many GB [default: 16].
    #[arg(long, value_name = "GB", help_heading = "Solver")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_memory_gb: Option<Real>,

    /// Output directory, or a pattern like 'out/{:04}/' (sequences without a pattern
    /// write DIR/NNNN/) [default: iterfx-out/decompose].
    #[arg(short, long, value_name = "DIR", help_heading = "Output")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub output: Option<String>,
    /// display_<i> image format: 16-bit PNG or 32-bit float EXR [default: png].
    #[arg(long, value_enum, help_heading = "Output")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub format: Option<super::enums::Format>,
    /// Also write recon_<j>: the image seen focusing at each focal slice.
    #[arg(long, help_heading = "Output")]
    #[serde(skip_serializing_if = "is_false")]
    pub write_reconstruction: bool,
    /// Ground-truth focal stack (directory + stack.json, pattern allowed), typically at
    /// 2F−1 depths: the report gets per-slice and mean RMSE.
    #[arg(long, value_name = "DIR", help_heading = "Output")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ground_truth: Option<String>,
    /// Border band (pixels) left out of the RMSE [default: largest blur radius + 1].
    #[arg(long, value_name = "PX", help_heading = "Output")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eval_border: Option<usize>,

    #[command(flatten)]
    #[serde(flatten)]
    pub run: RunFlags,
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct TrackEntry {
    frame: i64,
    #[serde(default)]
    eye_offset_mm: Option<[Real; 3]>,
    #[serde(default)]
    gaze: Option<[Real; 3]>,
}

fn pose_from(offset_mm: Option<[Real; 3]>, gaze: Option<[Real; 3]>) -> EyePose {
    let o = offset_mm.unwrap_or([0.0; 3]);
    EyePose {
        offset_m: [o[0] * 1e-3, o[1] * 1e-3, o[2] * 1e-3],
        gaze: gaze.unwrap_or([0.0, 0.0, 1.0]),
    }
}

fn load_track(path: &str) -> Result<std::collections::BTreeMap<i64, EyePose>> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| usage(format!("{path}: cannot read gaze track: {e}")))?;
    let entries: Vec<TrackEntry> =
        crate::io::json::from_str(&text).map_err(|(_, e)| usage(format!("{path}: {e}")))?;
    let mut map = std::collections::BTreeMap::new();
    for e in entries {
        let pose = pose_from(e.eye_offset_mm, e.gaze);
        pose.validate()
            .map_err(|m| usage(format!("{path}: frame {}: {m}", e.frame)))?;
        map.insert(e.frame, pose);
    }
    Ok(map)
}

/// One frame's inputs, in linear light.
struct FrameData {
    /// `[slice][channel]`, sorted by `foci`.
    slices: Vec<Vec<Plane>>,
    foci: Vec<Real>,
    /// All-in-focus colour and depth (diopters), for linear blending.
    linear: Option<(Vec<Plane>, Plane)>,
    /// Ground truth `(depths, [slice][channel])`.
    truth: Option<(Vec<Real>, Vec<Vec<Plane>>)>,
    width: usize,
    height: usize,
    fov_deg: Real,
    pupil_mm: Real,
    space: ColorSpace,
    inputs: Vec<String>,
}

fn requested_foci(p: &Params, default_n: usize) -> Vec<Real> {
    let (lo, hi) = (
        p.displays[0],
        *p.displays.last().expect("checked non-empty"),
    );
    match &p.focal_slices {
        Some(FocalSlices::List(l)) => {
            let mut l = l.clone();
            l.sort_by(|a, b| a.partial_cmp(b).expect("finite"));
            l
        }
        Some(FocalSlices::Count(n)) => uniform_slices(lo, hi, *n),
        None => uniform_slices(lo, hi, default_n),
    }
}

fn channels(img: Image) -> Vec<Plane> {
    img.channels
}

enum Source {
    Stack(FramePattern),
    Rgbd(FramePattern, FramePattern),
    Embedded,
}

fn check_positive(v: Real, what: &str, file: &Path) -> Result<Real> {
    if !(v.is_finite() && v > 0.0) {
        return Err(usage(format!(
            "{}: {what} must be > 0, got {v}",
            file.display()
        )));
    }
    Ok(v)
}

/// Refuses a frame whose geometry is invalid or whose decomposition would need more than
/// --max-memory-gb, from the input's headers alone: the solver's memory for `geom`
/// ([`memory_need_gb`]) and `planes` decoded input planes of its size.
fn check_memory(p: &Params, geom: &Geometry, planes: usize, input: &Path) -> Result<()> {
    let problems = geom.problems();
    if !problems.is_empty() {
        return Err(
            anyhow::Error::new(SolveError::Geometry(problems.join("; ")))
                .context(input.display().to_string()),
        );
    }
    let (solver_gb, what) = memory_need_gb(geom);
    let input_gb = (geom.width * geom.height) as Real * planes as Real * 8.0 / 1e9;
    let need_gb = solver_gb + input_gb;
    if need_gb > p.max_memory_gb {
        return Err(anyhow::Error::new(SolveError::Memory {
            need_gb,
            limit_gb: p.max_memory_gb,
            what: format!("{what}, {planes} input planes"),
        })
        .context(input.display().to_string()));
    }
    Ok(())
}

fn load_frame(p: &Params, src: &Source, frame: i64) -> Result<FrameData> {
    match src {
        Source::Stack(pat) => {
            let dir = pat.path(frame);
            let sc = dir.join(crate::io::stack::SIDECAR);
            let info = stack_info(&dir)?;
            {
                let s = &info.sidecar;
                let mut foci: Vec<Real> = s.focal_slices.iter().map(|e| e.diopters).collect();
                if p.focal_slices.is_some() {
                    foci = requested_foci(p, foci.len());
                }
                let geom = Geometry {
                    displays: p.displays.clone(),
                    focal: foci,
                    pupil_m: p.pupil_mm.or(s.pupil_mm).unwrap_or(DEFAULT_PUPIL_MM) * 1e-3,
                    fov_x_deg: p.fov_deg.or(s.fov_deg).unwrap_or(DEFAULT_FOV_DEG),
                    width: info.image.width,
                    height: info.image.height,
                };
                // An invalid fov or pupil in stack.json is refused below, naming it.
                if geom.problems().is_empty() {
                    check_memory(p, &geom, info.images * info.image.planes, &dir)?;
                }
            }
            let st = read_focal_stack_from(&dir, info, p.color_space)?;
            let fov = match p.fov_deg {
                Some(v) => v,
                None => {
                    let v = check_positive(
                        st.sidecar.fov_deg.unwrap_or(DEFAULT_FOV_DEG),
                        "fov_deg",
                        &sc,
                    )?;
                    if v >= 180.0 {
                        return Err(usage(format!(
                            "{}: fov_deg must be in (0, 180) degrees, got {v}",
                            sc.display()
                        )));
                    }
                    v
                }
            };
            let pupil = match p.pupil_mm {
                Some(v) => v,
                None => check_positive(
                    st.sidecar.pupil_mm.unwrap_or(DEFAULT_PUPIL_MM),
                    "pupil_mm",
                    &sc,
                )?,
            };
            let space = p
                .color_space
                .or(st.sidecar.color_space)
                .unwrap_or(ColorSpace::Linear);
            let (w, h) = (st.slices[0].width, st.slices[0].height);
            let mut index: Vec<usize> = (0..st.diopters.len()).collect();
            if p.focal_slices.is_some() {
                index = requested_foci(p, st.diopters.len())
                    .iter()
                    .map(|&f| {
                        st.diopters.iter().position(|&d| (d - f).abs() < 1e-6).ok_or_else(|| {
                            usage(format!(
                                "{}: --focal-slices asks for {f} D, but the stack has slices at {:?} D",
                                sc.display(),
                                st.diopters
                            ))
                        })
                    })
                    .collect::<Result<_>>()?;
            }
            let linear = match (&st.depth, &st.all_in_focus) {
                (Some(depth), Some(aif)) => Some((aif.channels.clone(), depth.clone())),
                (Some(depth), None) => {
                    // Compose an all-in-focus image: each pixel from the slice focused nearest its depth.
                    let nc = st.slices[0].num_channels();
                    let mut aif: Vec<Plane> = (0..nc).map(|_| Plane::zeros(w, h)).collect();
                    for k in 0..w * h {
                        let z = depth.data[k];
                        let (best, _) = st.diopters.iter().enumerate().fold(
                            (0, Real::INFINITY),
                            |b, (i, &d)| {
                                if (d - z).abs() < b.1 {
                                    (i, (d - z).abs())
                                } else {
                                    b
                                }
                            },
                        );
                        for c in 0..nc {
                            aif[c].data[k] = st.slices[best].channels[c].data[k];
                        }
                    }
                    Some((aif, depth.clone()))
                }
                _ => None,
            };
            Ok(FrameData {
                slices: index
                    .iter()
                    .map(|&i| st.slices[i].channels.clone())
                    .collect(),
                foci: index.iter().map(|&i| st.diopters[i]).collect(),
                linear,
                truth: None,
                width: w,
                height: h,
                fov_deg: fov,
                pupil_mm: pupil,
                space,
                inputs: st.files.iter().map(|f| f.display().to_string()).collect(),
            })
        }
        Source::Rgbd(cp, dp) => {
            let (cpath, dpath) = (cp.path(frame), dp.path(frame));
            let (ci, di) = (read_image_info(&cpath)?, read_image_info(&dpath)?);
            let foci = requested_foci(p, DEFAULT_FOCAL_SLICES);
            let geom = Geometry {
                displays: p.displays.clone(),
                focal: foci.clone(),
                pupil_m: p.pupil_mm.unwrap_or(DEFAULT_PUPIL_MM) * 1e-3,
                fov_x_deg: p.fov_deg.unwrap_or(DEFAULT_FOV_DEG),
                width: ci.width,
                height: ci.height,
            };
            // The colour, the depth and the focal stack rendered from them.
            let planes = ci.planes * (1 + foci.len()) + di.planes;
            check_memory(p, &geom, planes, &cpath)?;
            let (img, fmt) = read_image_with_format(&cpath)?;
            let space = p.color_space.unwrap_or(if fmt.float {
                ColorSpace::Linear
            } else {
                ColorSpace::Srgb
            });
            let mut img = img;
            crate::io::stack::linearise(&mut img, space);
            let depth = read_depth(&dpath, p.depth_unit, p.depth_scale)?;
            if depth.width != img.width || depth.height != img.height {
                return Err(crate::io::IoError::Invalid {
                    path: dpath.clone(),
                    detail: format!(
                        "depth is {}×{} but {} is {}×{}",
                        depth.width,
                        depth.height,
                        cpath.display(),
                        img.width,
                        img.height
                    ),
                }
                .into());
            }
            let fov = p.fov_deg.unwrap_or(DEFAULT_FOV_DEG);
            let pupil = p.pupil_mm.unwrap_or(DEFAULT_PUPIL_MM);
            let (w, h) = (img.width, img.height);
            let pitch = 2.0 * (0.5 * fov.to_radians()).tan() / w as Real;
            let color = channels(img);
            let slices =
                synth::focal_stack(&color, &depth, pupil * 1e-3, pitch, &foci, p.max_layers);
            Ok(FrameData {
                slices,
                foci,
                linear: Some((color, depth)),
                truth: None,
                width: w,
                height: h,
                fov_deg: fov,
                pupil_mm: pupil,
                space,
                inputs: vec![cpath.display().to_string(), dpath.display().to_string()],
            })
        }
        Source::Embedded => {
            let foci = requested_foci(p, DEFAULT_FOCAL_SLICES);
            let fov = p.fov_deg.unwrap_or(DEFAULT_FOV_DEG);
            let pupil = p.pupil_mm.unwrap_or(DEFAULT_PUPIL_MM);
            let geom = Geometry {
                displays: p.displays.clone(),
                focal: foci.clone(),
                pupil_m: pupil * 1e-3,
                fov_x_deg: fov,
                width: 256,
                height: 256,
            };
            // Colour, depth, the focal stack and its 2F − 1 ground-truth slices.
            check_memory(
                p,
                &geom,
                3 * (1 + 3 * foci.len()) + 1,
                Path::new("<embedded layered scene>"),
            )?;
            let (color, depth) = scene::layered(256, 256);
            let pitch = 2.0 * (0.5 * fov.to_radians()).tan() / 256.0;
            let slices =
                synth::focal_stack(&color, &depth, pupil * 1e-3, pitch, &foci, p.max_layers);
            // Ground truth at 2F−1 depths over the same range (§4.6.1).
            let (lo, hi) = (foci[0], *foci.last().expect("non-empty"));
            let gt_depths = uniform_slices(lo, hi, 2 * foci.len() - 1);
            let gt = synth::focal_stack(
                &color,
                &depth,
                pupil * 1e-3,
                pitch,
                &gt_depths,
                p.max_layers,
            );
            Ok(FrameData {
                slices,
                foci,
                linear: Some((color, depth)),
                truth: Some((gt_depths, gt)),
                width: 256,
                height: 256,
                fov_deg: fov,
                pupil_mm: pupil,
                space: ColorSpace::Srgb,
                inputs: vec!["<embedded layered scene>".into()],
            })
        }
    }
}

fn encode(planes: &[Plane], space: ColorSpace, format: OutputFormat) -> Image {
    let mut img = Image::from_planes(planes.to_vec());
    if format == OutputFormat::Png && space == ColorSpace::Srgb {
        crate::io::image::map_image(&mut img, |v| linear_to_srgb(v.clamp(0.0, 1.0)));
    }
    img
}

fn write_image(path: &Path, img: &Image, format: OutputFormat) -> Result<()> {
    match format {
        OutputFormat::Png => write_png16(path, img)?,
        OutputFormat::Exr => write_exr(path, img)?,
    }
    Ok(())
}

fn ext(format: OutputFormat) -> &'static str {
    match format {
        OutputFormat::Png => "png",
        OutputFormat::Exr => "exr",
    }
}

/// Output file names of one frame.
fn output_files(dir: &Path, io: &Io, n_displays: usize, n_foci: usize) -> Vec<PathBuf> {
    let e = ext(io.format);
    let mut v: Vec<PathBuf> = (0..n_displays)
        .map(|i| dir.join(format!("display_{i}.{e}")))
        .collect();
    if io.write_reconstruction {
        v.extend((0..n_foci).map(|j| dir.join(format!("recon_{j:02}.{e}"))));
    }
    v
}

/// The default output location, relative to the working directory.
pub const DEFAULT_OUTPUT: &str = "iterfx-out/decompose";

/// What `decompose` reads and writes (the solver never sees these).
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Io {
    pub focal_stack: Option<String>,
    pub rgbd: Option<Vec<String>>,
    pub ground_truth: Option<String>,
    pub output: Option<String>,
    pub format: OutputFormat,
    pub write_reconstruction: bool,
    pub eval_border: Option<usize>,
}

impl Default for Io {
    fn default() -> Self {
        Io {
            focal_stack: None,
            rgbd: None,
            ground_truth: None,
            output: None,
            format: OutputFormat::Png,
            write_reconstruction: false,
            eval_border: None,
        }
    }
}

impl Io {
    fn problems(&self) -> Vec<String> {
        let mut p = Vec::new();
        if self.focal_stack.is_some() && self.rgbd.is_some() {
            p.push("give either --focal-stack or --rgbd, not both".into());
        }
        if let Some(r) = &self.rgbd {
            if r.len() != 2 {
                p.push(format!(
                    "rgbd needs two paths (COLOR DEPTH), got {}",
                    r.len()
                ));
            }
        }
        p
    }
}

/// Everything a run of `decompose` is given, resolved.
#[derive(Clone, Debug)]
pub struct Resolved {
    pub params: Params,
    pub io: Io,
    pub run: RunFields,
}

impl Resolved {
    /// Parameters as `--print-config` prints them (one object, keys = flag names).
    pub fn to_json(&self) -> serde_json::Value {
        super::run_flags::merged(&self.params, &self.io, &self.run)
    }

    pub fn embedded(params: Params) -> Self {
        Resolved {
            params,
            io: Io::default(),
            run: RunFields::default(),
        }
    }
}

/// Resolve parameters and report every problem at once.
pub fn resolve(args: &Args) -> Result<Resolved> {
    let (params, io, run): (Params, Io, RunFields) =
        config::resolve_split(args.config.as_deref(), args)?;
    let mut problems = io.problems();
    problems.extend(params.problems());
    if !problems.is_empty() {
        return Err(usage(problems.join("; ")));
    }
    Ok(Resolved { params, io, run })
}

pub fn run(args: &Args) -> Result<()> {
    let r = resolve(args)?;
    if args.print_config {
        println!(
            "{}",
            serde_json::to_string_pretty(&r.to_json()).expect("params serialise")
        );
        return Ok(());
    }
    run_resolved(&r).map(|_| ())
}

/// Reads one frame's inputs (focal stack, RGB-D or the embedded scene) and ground truth.
struct Reader {
    p: Params,
    src: Source,
    gt: Option<FramePattern>,
}

/// The regular files of a directory, sorted (a focal stack: images and stack.json).
fn dir_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| anyhow::anyhow!("{}: cannot list: {e}", dir.display()))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_file())
        .filter(|p| {
            !p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with('.'))
        })
        .collect();
    v.sort();
    Ok(v)
}

impl pipeline::Read for Reader {
    type Input = FrameData;

    fn read(&self, frame: i64) -> Result<FrameData> {
        let p = &self.p;
        let mut data =
            load_frame(p, &self.src, frame).map_err(|e| e.context(format!("frame {frame}")))?;
        if let Some(gp) = &self.gt {
            let dir = gp.path(frame);
            let st =
                read_focal_stack(&dir, p.color_space).with_context(|| format!("frame {frame}"))?;
            if st.slices[0].width != data.width || st.slices[0].height != data.height {
                return Err(anyhow::anyhow!(
                    "{}: ground truth is {}×{} but the input is {}×{}",
                    st.files[0].display(),
                    st.slices[0].width,
                    st.slices[0].height,
                    data.width,
                    data.height
                )
                .context(format!("frame {frame}")));
            }
            data.truth = Some((
                st.diopters.clone(),
                st.slices.iter().map(|s| s.channels.clone()).collect(),
            ));
        }
        Ok(data)
    }

    fn identity(&self, frame: i64) -> Result<serde_json::Value> {
        let files = match &self.src {
            Source::Stack(pat) => dir_files(&pat.path(frame))?,
            Source::Rgbd(c, d) => vec![c.path(frame), d.path(frame)],
            Source::Embedded => return Ok(json!({"embedded": "layered"})),
        };
        let mut out = Vec::new();
        for f in files {
            let (size, hash) = crate::io::hash::hash_file(&f)
                .map_err(|e| anyhow::anyhow!("frame {frame}: {e}"))?;
            let name = f.file_name().map(|n| n.to_string_lossy().to_string());
            out.push(json!([name, size, format!("{hash:016x}")]));
        }
        Ok(json!({ "files": out }))
    }

    fn sequence_start(&self) -> Option<i64> {
        match &self.src {
            Source::Stack(pat) | Source::Rgbd(pat, _) => pat.first_on_disk(),
            Source::Embedded => None,
        }
    }
}

/// The decomposition of one frame after another: the precomputed system (rebuilt when the
/// geometry changes) and, with `--warm-start`, the previous frame's displays.
struct Job {
    p: Params,
    io: Io,
    record: serde_json::Value,
    /// Every resolved parameter, as --print-config prints them (the report's `params`).
    report_params: serde_json::Value,
    track: Option<std::collections::BTreeMap<i64, EyePose>>,
    fixed_pose: EyePose,
    cached: Option<Decomposer>,
    /// `[channel][display]` of the previous frame (warm start).
    previous: Option<Vec<Vec<Plane>>>,
    out_dir: Box<dyn Fn(i64) -> PathBuf>,
}

/// One frame's images, encoded, with their paths.
struct FrameOut {
    images: Vec<(PathBuf, Image)>,
    format: OutputFormat,
}

impl pipeline::Job for Job {
    type Input = FrameData;
    type Output = FrameOut;

    fn kind(&self) -> &'static str {
        "decompose"
    }
    fn params(&self) -> serde_json::Value {
        self.record.clone()
    }
    fn report_params(&self) -> serde_json::Value {
        self.report_params.clone()
    }
    fn stepping(&self) -> Stepping {
        if self.p.warm_start {
            Stepping::Stateful
        } else {
            Stepping::Stateless
        }
    }

    fn step(&mut self, ctx: FrameContext, data: FrameData) -> Result<Stepped<FrameOut>> {
        let (p, frame) = (&self.p, ctx.frame);
        let dir = (self.out_dir)(frame);
        let geom = Geometry {
            displays: p.displays.clone(),
            focal: data.foci.clone(),
            pupil_m: data.pupil_mm * 1e-3,
            fov_x_deg: data.fov_deg,
            width: data.width,
            height: data.height,
        };
        let t1 = Instant::now();
        if self.cached.as_ref().map(|d| d.geom != geom).unwrap_or(true) {
            self.cached = Some(
                Decomposer::new(geom.clone(), p.solve_params())
                    .with_context(|| format!("frame {frame}"))?,
            );
        }
        let dec = self.cached.as_ref().expect("built above");
        let t_pre = t1.elapsed().as_secs_f64();
        let nc = data.slices[0].len();
        let t2 = Instant::now();
        let mut logs = Vec::new();
        let mut warnings = Vec::new();
        let mut displays: Vec<Vec<Plane>> = Vec::new(); // [channel][display]
        for c in 0..nc {
            let stack: Vec<Plane> = data.slices.iter().map(|s| s[c].clone()).collect();
            let lin = data.linear.as_ref().map(|(col, d)| (&col[c], d));
            let init = if p.warm_start {
                self.previous
                    .as_ref()
                    .and_then(|prev| prev.get(c))
                    .map(|v| v.as_slice())
            } else {
                None
            };
            let (x, log) = dec
                .solve_channel(&stack, lin, init)
                .with_context(|| format!("frame {frame}"))?;
            if log.stop_reason == crate::decompose::solve_log::StopReason::Diverged {
                warnings.push(format!(
                    "frame {frame}: channel {c}: {} diverged at iteration {}{}",
                    log.solver,
                    log.diverged_at.unwrap_or(0),
                    if log.solver == "jacobi" {
                        " (α beyond the convergence bound)"
                    } else {
                        ""
                    }
                ));
            }
            logs.push(log);
            displays.push(x);
        }
        let t_solve = t2.elapsed().as_secs_f64();
        // Ground-truth evaluation on the unwarped displays (the eye sees the decomposition).
        let t3 = Instant::now();
        let truth_json = data.truth.as_ref().map(|(depths, gt)| {
            let border = self.io.eval_border.unwrap_or_else(|| geom.max_radius_px(depths).ceil() as usize + 1);
            let per: Vec<Real> = depths
                .iter()
                .zip(gt)
                .map(|(&f, g)| {
                    let rec: Vec<Plane> = displays.iter().map(|x| reconstruct(&geom, x, f)).collect();
                    rmse(&rec, g, border)
                })
                .collect();
            let mean = per.iter().sum::<Real>() / per.len() as Real;
            json!({"depths": depths, "rmse_per_slice": per, "rmse_mean": mean, "border": border, "space": "linear"})
        });
        let t_eval = t3.elapsed().as_secs_f64();
        // Gaze correction (Eqs. 4.10–4.11): warp each display to its physical pixels.
        let t4 = Instant::now();
        let pose = self
            .track
            .as_ref()
            .map(|t| t.get(&frame).copied().unwrap_or_else(EyePose::nominal))
            .unwrap_or(self.fixed_pose);
        let warped: Vec<Vec<Plane>> = if pose == EyePose::nominal() {
            displays.clone()
        } else {
            let t = geom.tan_half_fov();
            displays
                .iter()
                .map(|xs| {
                    xs.iter()
                        .zip(&geom.displays)
                        .map(|(x, &d)| warp_display(x, &display_to_decomposed(&pose, d, t)))
                        .collect()
                })
                .collect()
        };
        let t_gaze = t4.elapsed().as_secs_f64();
        let t5 = Instant::now();
        let fmt = self.io.format;
        let files = output_files(&dir, &self.io, geom.displays.len(), geom.focal.len());
        let mut images = Vec::new();
        for (i, f) in files.iter().enumerate().take(geom.displays.len()) {
            let planes: Vec<Plane> = warped.iter().map(|ch| ch[i].clone()).collect();
            images.push((f.clone(), encode(&planes, data.space, fmt)));
        }
        if self.io.write_reconstruction {
            for (j, &f) in geom.focal.iter().enumerate() {
                let rec: Vec<Plane> = displays.iter().map(|x| reconstruct(&geom, x, f)).collect();
                images.push((
                    files[geom.displays.len() + j].clone(),
                    encode(&rec, data.space, fmt),
                ));
            }
        }
        let t_encode = t5.elapsed().as_secs_f64();
        let entry = json!({
            "inputs": data.inputs,
            "output_dir": dir,
            "size": [data.width, data.height],
            "channels": nc,
            "focal_slices": geom.focal,
            "displays": geom.displays,
            "pupil_mm": data.pupil_mm,
            "fov_deg": data.fov_deg,
            "color_space": data.space,
            "eye_pose": pose,
            "setup": dec.setup,
            "timings_s": {"precompute": t_pre, "solve": t_solve, "evaluate": t_eval, "gaze": t_gaze, "encode": t_encode},
            "solver": logs,
            "ground_truth": truth_json,
        });
        if p.warm_start {
            self.previous = Some(displays);
        }
        Ok(Stepped {
            output: Some(FrameOut {
                images,
                format: fmt,
            }),
            entry,
            warnings,
        })
    }

    /// The previous frame's displays, bit-exactly (warm start).
    fn save(&self) -> crate::io::checkpoint::Checkpoint {
        let mut ck = crate::io::checkpoint::Checkpoint::default();
        if let Some(prev) = &self.previous {
            for (c, ds) in prev.iter().enumerate() {
                for (d, x) in ds.iter().enumerate() {
                    ck.floats
                        .insert(format!("previous.{c}.{d}"), x.data.clone());
                    ck.ints.insert(
                        format!("previous.{c}.{d}.size"),
                        vec![x.width as u64, x.height as u64],
                    );
                }
            }
        }
        ck
    }

    fn restore(&mut self, ck: &crate::io::checkpoint::Checkpoint) -> Result<(), String> {
        let mut prev: Vec<Vec<Plane>> = Vec::new();
        for c in 0.. {
            let mut ds = Vec::new();
            for d in 0.. {
                let Some(data) = ck.floats.get(&format!("previous.{c}.{d}")) else {
                    break;
                };
                let size = ck.u64s(&format!("previous.{c}.{d}.size"))?;
                let (w, h) = match size {
                    [w, h] => (*w as usize, *h as usize),
                    _ => return Err(format!("previous.{c}.{d}.size: expected 2 values")),
                };
                if w.checked_mul(h) != Some(data.len()) {
                    return Err(format!(
                        "previous.{c}.{d}: {} values for {w}×{h}",
                        data.len()
                    ));
                }
                let mut x = Plane::zeros(w, h);
                x.data.copy_from_slice(data);
                ds.push(x);
            }
            if ds.is_empty() {
                break;
            }
            if ds.len() != self.p.displays.len() {
                return Err(format!(
                    "previous.{c}: {} displays, the run has {}",
                    ds.len(),
                    self.p.displays.len()
                ));
            }
            prev.push(ds);
        }
        self.previous = (!prev.is_empty()).then_some(prev);
        Ok(())
    }
}

/// Writes the encoded images of a frame.
struct Writer {
    out_dir: Box<dyn Fn(i64) -> PathBuf + Send>,
}

impl pipeline::Write for Writer {
    type Output = FrameOut;

    fn write(&mut self, frame: i64, f: FrameOut) -> Result<Vec<PathBuf>> {
        let mut files = Vec::new();
        for (path, img) in &f.images {
            write_image(path, img, f.format).with_context(|| format!("frame {frame}"))?;
            files.push(path.clone());
        }
        Ok(files)
    }
    fn frame_dir(&self, frame: i64) -> PathBuf {
        (self.out_dir)(frame)
    }
    fn is_output_of(&self, name: &str, _frame: i64) -> bool {
        (name.starts_with("display_") || name.starts_with("recon_"))
            && (name.ends_with(".png") || name.ends_with(".exr"))
    }
}

/// Run with resolved parameters; returns the report (also written with --report).
pub fn run_resolved(r: &Resolved) -> Result<Report> {
    let (p, io) = (&r.params, &r.io);
    let parse = |s: &str| FramePattern::parse(s).map_err(usage);
    let src = match (&io.focal_stack, &io.rgbd) {
        (Some(s), _) => Source::Stack(parse(s)?),
        (None, Some(r)) => Source::Rgbd(parse(&r[0])?, parse(&r[1])?),
        (None, None) => Source::Embedded,
    };
    let gt = io.ground_truth.as_deref().map(parse).transpose()?;
    let pattern = match &src {
        Source::Stack(a) => a.is_sequence(),
        Source::Rgbd(a, b) => a.is_sequence() || b.is_sequence(),
        Source::Embedded => false,
    };
    let default_frames = (!pattern).then(|| FrameRange::parse("0").expect("static"));
    let out = io
        .output
        .clone()
        .unwrap_or_else(|| DEFAULT_OUTPUT.to_string());
    let out_pat = parse(&out)?;
    // The run directory (checkpoint, chunk claims): the output directory, or the part of an
    // output pattern before its placeholder's path component.
    let run_dir = out_pat.root_dir();
    let mut cfg = r.run.config(default_frames, &run_dir, None)?;
    // With a gaze track, frames of one input differ by the eye's pose.
    if !pattern && p.gaze_track.is_none() {
        cfg.single_input = match (&io.focal_stack, &io.rgbd) {
            (Some(s), _) => Some(("--focal-stack".into(), s.clone())),
            (None, Some(r)) => Some(("--rgbd".into(), r[0].clone())),
            (None, None) => None,
        };
    }
    // Several frames from one input (e.g. a static stack under a moving eye) still get a
    // directory each.
    let sequence = pattern || cfg.frames.frames().len() > 1;
    let out_dir = {
        let out_pat = out_pat.clone();
        move |frame: i64| -> PathBuf {
            if out_pat.is_sequence() {
                out_pat.path(frame)
            } else if sequence {
                out_pat.path(0).join(format!("{frame:04}"))
            } else {
                out_pat.path(0)
            }
        }
    };
    let track = p.gaze_track.as_deref().map(load_track).transpose()?;
    let fixed_pose = pose_from(
        p.eye_offset_mm.as_ref().map(|v| [v[0], v[1], v[2]]),
        p.gaze.as_ref().map(|v| [v[0], v[1], v[2]]),
    );
    fixed_pose
        .validate()
        .map_err(|m| usage(format!("--gaze/--eye-offset-mm: {m}")))?;

    let mut record = serde_json::to_value(p).expect("params");
    // The gaze track is input: its content counts, not its path.
    if let Some(t) = &p.gaze_track {
        let (size, hash) = crate::io::hash::hash_file(Path::new(t))?;
        record["gaze_track"] = json!({"size": size, "fnv1a": format!("{hash:016x}")});
    }
    record["outputs"] = json!({"format": io.format, "write_reconstruction": io.write_reconstruction, "eval_border": io.eval_border});
    let reader = Reader {
        p: p.clone(),
        src,
        gt,
    };
    let job = Job {
        p: p.clone(),
        io: io.clone(),
        record,
        report_params: r.to_json(),
        track,
        fixed_pose,
        cached: None,
        previous: None,
        out_dir: Box::new(out_dir.clone()),
    };
    let writer = Writer {
        out_dir: Box::new(out_dir),
    };
    let bar = super::progress::Bar::new();
    let report = pipeline::run(&cfg, "decompose", &reader, job, writer, &bar)?;
    log::info!(
        "decompose: wrote {} frame(s) under {}",
        report
            .frames
            .iter()
            .filter(|f| f["written"] == true)
            .count(),
        out_pat.path(0).display()
    );
    Ok(report)
}
