//! `iterfx upres`: flags, and the frame loop that reads coarse particle frames, runs
//! [`crate::upres::sim::Upres`] and writes surfaces, displaced points, previews, the report
//! and checkpoints.

use super::config;
use super::progress;
use super::run_flags::{RunFields, RunFlags};
use crate::geom::V3;
use crate::geom::{PlacedShape, Shape, Transform};
use crate::io::hash::hash_file;
use crate::io::mesh::read_mesh;
use crate::io::particles::{read_particles, ParticleFrame};
use crate::io::ply_out::{write_points, Column};
use crate::math::Real;
use crate::pipeline::{
    self, usage, FrameContext, FramePattern, FrameRange, Report, Stepped, Stepping,
};
use crate::spatial::Grid;
use crate::upres::ghost::{Mirror, Walls};
use crate::upres::params::{ObstacleSpec, Params};
use crate::upres::preview::{render, render_spheres, View};
use crate::upres::sim::Upres;
use anyhow::{anyhow, Context, Result};
use serde::Serialize;
use serde_json::json;
use std::path::{Path, PathBuf};

fn is_false(b: &bool) -> bool {
    !*b
}

/// Default output directory.
pub const DEFAULT_OUTPUT: &str = "iterfx-out/upres";

/// The embedded default scene: frames 4–11 of double_drop (mantaflow FLIP, 20321 particles,
/// λc = 1/32, walls at [1/16, 15/16]³), the first impact of a drop on the pool.
pub const EMBEDDED_FRAMES: std::ops::RangeInclusive<i64> = 4..=11;

fn embedded_frame(frame: i64) -> Option<&'static [u8]> {
    macro_rules! f {
        ($n:literal) => {
            include_bytes!(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/tests/fixtures/upres/double_drop/frame_00",
                $n,
                ".ply"
            ))
        };
    }
    Some(match frame {
        4 => f!("04"),
        5 => f!("05"),
        6 => f!("06"),
        7 => f!("07"),
        8 => f!("08"),
        9 => f!("09"),
        10 => f!("10"),
        11 => f!("11"),
        _ => return None,
    })
}

/// Add fine surface waves to a coarse particle liquid simulation (thesis ch. 2).
///
/// Reads one particle file per frame (PLY, XYZ or legacy VTK), keeps a dense surface point
/// set in a smooth band around the particles and simulates waves on it. Without --input it
/// runs the embedded default (8 frames of the double_drop FLIP sequence). Lengths are in the
/// input's units; relative radii say what they multiply. Every flag is also a key of the
/// JSON --config file (same name, snake_case); flags override the config.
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

    /// Coarse particle frames, a pattern like 'sim/frame_{:04}.ply' (.ply, .xyz/.txt, .vtk, .vtu/.vtp, .bgeo/.bgeo.gz).
    #[arg(long, value_name = "PATTERN")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub input: Option<String>,
    /// Coarse length λc (e.g. the FLIP cell size) in input units [default: inferred from
    /// the particle spacing of the first frame, with a warning].
    #[arg(long, value_name = "L")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lambda_c: Option<Real>,
    /// Time units per frame, for velocities vx,vy,vz in the files (displacement = v·this) [default: 1].
    #[arg(long, value_name = "T")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frame_time: Option<Real>,
    /// Domain walls (liquid inside): ghost points mirror the surface there.
    #[arg(
        long,
        value_name = "X0,Y0,Z0,X1,Y1,Z1",
        value_delimiter = ',',
        allow_hyphen_values = true
    )]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub walls: Option<Vec<Real>>,

    /// Fine point spacing λf [default: π(R + r)/density].
    #[arg(long, value_name = "L", help_heading = "Surface")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lambda_f: Option<Real>,
    /// Surface density: points per π(R + r) [default: 20; the reference example uses 12].
    #[arg(long, value_name = "N", help_heading = "Surface")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub density: Option<Real>,
    /// Maintenance iterations per frame after the first [default: 5; paper 3–10].
    #[arg(long, value_name = "N", help_heading = "Surface")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub iterations: Option<usize>,
    /// Stop a frame's maintenance iterations early once one moved no point farther than this × λf and inserted and deleted none: a speed–accuracy knob for calm sequences (0: always run --iterations, as the paper and the reference) [default: 0].
    #[arg(long, value_name = "F", help_heading = "Surface")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub converge: Option<Real>,
    /// Maintenance iterations on the first frame [default: 30].
    #[arg(long, value_name = "N", help_heading = "Surface")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub init_iterations: Option<usize>,
    /// Outer band radius R, × λc [default: 1].
    #[arg(long, value_name = "F", help_heading = "Surface")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub outer_radius: Option<Real>,
    /// Inner band radius r, × R [default: 0.5].
    #[arg(long, value_name = "F", help_heading = "Surface")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub inner_radius: Option<Real>,
    /// Metaball density ψ in the band function (Eq. 2.5); false = the reference's ψ = 1 [default: true].
    #[arg(long, value_name = "BOOL", help_heading = "Surface")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub band_psi: Option<bool>,
    /// Truncation radius of the band sums, × R [default: 2; reference 1.5].
    #[arg(long, value_name = "F", help_heading = "Surface")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub band_radius: Option<Real>,
    /// Advection kernel radius, × λc [default: 2].
    #[arg(long, value_name = "F", help_heading = "Surface")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub advect_radius: Option<Real>,
    /// Density-normalised advection weights (Eqs. 2.2–2.4); false = the reference's plain triangular weights [default: true].
    #[arg(long, value_name = "BOOL", help_heading = "Surface")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub advect_density: Option<bool>,
    /// Largest coarse displacement per advection sub-step, × λc: points near faster particles are carried through the frame in sub-steps (0: one step, as the paper and the reference) [default: 0.75].
    #[arg(long, value_name = "F", help_heading = "Surface")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub advect_step: Option<Real>,
    /// Normal and normal-regularisation radius, × λc [default: 1; reference 0.75].
    #[arg(long, value_name = "F", help_heading = "Surface")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub normal_radius: Option<Real>,
    /// Tangent regularisation radius, × λf [default: 1; reference 2.1].
    #[arg(long, value_name = "F", help_heading = "Surface")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tangent_radius: Option<Real>,
    /// Deletion distance, × λf [default: 0.75; reference 0.67].
    #[arg(long, value_name = "F", help_heading = "Surface")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub delete_distance: Option<Real>,
    /// Factor on the normal regularisation step (Eq. 2.11) [default: 1; reference 0.75].
    #[arg(long, value_name = "F", help_heading = "Surface")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub normal_factor: Option<Real>,
    /// Tangent step (Eq. 2.12), × λf [default: 0.5; reference 0.25].
    #[arg(long, value_name = "F", help_heading = "Surface")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tangent_factor: Option<Real>,
    /// Points with band level below this are deleted [default: -0.2].
    #[arg(
        long,
        value_name = "L",
        allow_hyphen_values = true,
        help_heading = "Surface"
    )]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub level_min: Option<Real>,
    /// Points with band level above this are deleted [default: 1.2].
    #[arg(long, value_name = "L", help_heading = "Surface")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub level_max: Option<Real>,
    /// Use at most this many neighbours (a representative subset) in λc neighbourhoods [default: all].
    #[arg(long, value_name = "N", help_heading = "Surface")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_neighbours: Option<usize>,
    /// Refuse runs whose surface would exceed this many points [default: 20000000].
    #[arg(long, value_name = "N", help_heading = "Surface")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_points: Option<usize>,
    /// Refuse runs whose surface would need more than this many GB [default: 8].
    #[arg(long, value_name = "GB", help_heading = "Surface")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_memory_gb: Option<Real>,
    /// Seed of the initial sampling [default: 1].
    #[arg(long, value_name = "N", help_heading = "Surface")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,

    /// Laplacian of the wave equation [default: affine].
    #[arg(long, value_enum, help_heading = "Waves")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub laplacian: Option<super::enums::Laplacian>,
    /// Laplacian neighbourhood radius, × λf [default: 2; reference 2.1].
    #[arg(long, value_name = "F", help_heading = "Waves")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub laplacian_radius: Option<Real>,
    /// Curvature radius, × λc [default: 1]; the thresholds are recomputed for it.
    #[arg(long, value_name = "F", help_heading = "Waves")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub curvature_radius: Option<Real>,
    /// Wave speed c, input units per frame [default: 2λf].
    #[arg(long, value_name = "C", help_heading = "Waves")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub wave_speed: Option<Real>,
    /// Wave damping γ per frame, free modes decay like e^(−γt); keep γ ≳ 0.002·c/λf for stability on irregular points [default: 0.05].
    #[arg(long, value_name = "D", help_heading = "Waves")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub damping: Option<Real>,
    /// Base seeding frequency f_b, radians per input unit (wavelength 2π/f_b) [default: 1/λf].
    #[arg(long, value_name = "F", help_heading = "Waves")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seed_frequency: Option<Real>,
    /// Seeding octaves f_o [default: 1].
    #[arg(long, value_name = "N", help_heading = "Waves")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub octaves: Option<usize>,
    /// Maximum wave amplitude W, input units [default: λf].
    #[arg(long, value_name = "W", help_heading = "Waves")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_amplitude: Option<Real>,
    /// Maximum wave frequency F (wave velocity clamp W·F), radians per frame [default: 4c/λf].
    #[arg(long, value_name = "F", help_heading = "Waves")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_frequency: Option<Real>,
    /// Oscillator amplitude step Δa per frame, input units [default: A/20].
    #[arg(long, value_name = "A", help_heading = "Waves")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seed_step: Option<Real>,
    /// Maximum oscillator amplitude A, input units [default: W/2].
    #[arg(long, value_name = "A", help_heading = "Waves")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seed_max: Option<Real>,
    /// Curvature threshold c_min, input units [default: Appendix 2.7 thin sheet, 0.0771λc at radius λc].
    #[arg(long, value_name = "C", help_heading = "Waves")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub curvature_min: Option<Real>,
    /// Curvature threshold c_max, input units [default: Appendix 2.7 drop, 0.15λc at radius λc].
    #[arg(long, value_name = "C", help_heading = "Waves")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub curvature_max: Option<Real>,

    // wrinkles (§2.C) -----------------------------------------------------------
    /// Displacement model: surface waves (§2.4) or viscous wrinkles (§2.C) [default: waves].
    #[arg(long, value_enum, help_heading = "Wrinkles")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model: Option<super::enums::Model>,
    /// Elastic coefficient α_h: fraction of the height pulled back to rest per iteration, in [0, 1); higher gives shorter, lower wrinkles and a higher compression threshold [default: 0.02].
    #[arg(
        long,
        value_name = "A",
        allow_hyphen_values = true,
        help_heading = "Wrinkles"
    )]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub alpha_h: Option<Real>,
    /// Bending coefficient α_Δ on the Laplacian (Eq. 2.15), × λf² per iteration, in [0, 0.35]; higher gives longer, smoother wrinkles and needs more compression to start [default: 0.1].
    #[arg(
        long,
        value_name = "A",
        allow_hyphen_values = true,
        help_heading = "Wrinkles"
    )]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub alpha_laplacian: Option<Real>,
    /// Stop a frame's iteration when no height's residual (its change per iteration at relaxation 1) exceeds this, × λf; lower is closer to the balance and slower [default: 1e-4].
    #[arg(long, value_name = "T", help_heading = "Wrinkles")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub wrinkle_tolerance: Option<Real>,
    /// Iteration cap per frame; the demo reaches the default tolerance in 150–350 [default: 1000].
    #[arg(long, value_name = "N", help_heading = "Wrinkles")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub wrinkle_max_iterations: Option<usize>,
    /// Seed of the random gradients that start wrinkles on a flat membrane (footnote 1) [default: 1].
    #[arg(long, value_name = "N", help_heading = "Wrinkles")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub wrinkle_seed: Option<u64>,
    /// Under-relaxation ω of the wrinkle iteration, in (0, 1]: each iteration moves the heights ω of the way to the update; lower damps the oscillations some irregular points fall into at 1, but needs about 1/ω times the iterations (the balance itself does not depend on ω) [default: 0.8].
    #[arg(long, value_name = "W", help_heading = "Wrinkles")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub wrinkle_relaxation: Option<Real>,

    /// Output directory (surface_NNNN.ply, displaced_NNNN.ply, …) [default: iterfx-out/upres].
    #[arg(short, long, value_name = "DIR", help_heading = "Output")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub output: Option<String>,
    /// Write ASCII PLY instead of binary little-endian.
    #[arg(long, help_heading = "Output")]
    #[serde(skip_serializing_if = "is_false")]
    pub ascii: bool,
    /// Add `seed` and `curvature` columns to surface_NNNN.ply.
    #[arg(long, help_heading = "Output")]
    #[serde(skip_serializing_if = "is_false")]
    pub extras: bool,
    /// Write preview_NNNN.png (displaced points shaded by wave height) and preview_coarse_NNNN.png (input particles as lit spheres).
    #[arg(long, help_heading = "Output")]
    #[serde(skip_serializing_if = "is_false")]
    pub preview: bool,
    /// Preview size in pixels [default: 512].
    #[arg(long, value_name = "PX", help_heading = "Output")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub preview_size: Option<usize>,

    #[command(flatten)]
    #[serde(flatten)]
    pub run: RunFlags,
}

/// What `upres` reads and writes (the solver never sees these).
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Outputs {
    pub input: Option<String>,
    pub output: Option<String>,
    pub ascii: bool,
    pub extras: bool,
    pub preview: bool,
    pub preview_size: usize,
}

impl Default for Outputs {
    fn default() -> Self {
        Outputs {
            input: None,
            output: None,
            ascii: false,
            extras: false,
            preview: false,
            preview_size: 512,
        }
    }
}

/// Everything a run of `upres` is given, resolved.
#[derive(Clone, Debug)]
pub struct Resolved {
    pub params: Params,
    pub outputs: Outputs,
    pub run: RunFields,
}

impl Resolved {
    /// Parameters as `--print-config` prints them (one object, keys = flag names).
    pub fn to_json(&self) -> serde_json::Value {
        super::run_flags::merged(&self.params, &self.outputs, &self.run)
    }

    /// The embedded default with these solver parameters.
    pub fn embedded(params: Params) -> Self {
        Resolved {
            params,
            outputs: Outputs::default(),
            run: RunFields::default(),
        }
    }
}

/// Resolve parameters and report every problem at once.
pub fn resolve(args: &Args) -> Result<Resolved> {
    let (mut params, outputs, run): (Params, Outputs, RunFields) =
        config::resolve_split(args.config.as_deref(), args)?;
    if let Some(w) = &args.walls {
        if w.len() != 6 {
            return Err(usage(format!(
                "--walls: expected 6 numbers xmin,ymin,zmin,xmax,ymax,zmax, got {}",
                w.len()
            )));
        }
        params.walls = Some([w[0], w[1], w[2], w[3], w[4], w[5]]);
    }
    let mut problems = params.problems();
    if !(16..=8192).contains(&outputs.preview_size) {
        problems.push(format!(
            "preview_size must be in 16..=8192 (got {})",
            outputs.preview_size
        ));
    }
    if !problems.is_empty() {
        return Err(usage(problems.join("; ")));
    }
    Ok(Resolved {
        params,
        outputs,
        run,
    })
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

/// Where coarse frames come from.
enum Source {
    Pattern(FramePattern),
    Embedded,
}

/// Reads coarse particle frames (the pipeline reads the next one while a frame is computed).
struct Reader {
    src: Source,
}

impl Reader {
    fn describe(&self, frame: i64) -> String {
        match &self.src {
            Source::Pattern(pat) => pat.path(frame).display().to_string(),
            Source::Embedded => format!("embedded frame {frame}"),
        }
    }
}

impl pipeline::Read for Reader {
    type Input = (ParticleFrame, String);

    fn read(&self, frame: i64) -> Result<Self::Input> {
        let f = match &self.src {
            Source::Pattern(pat) => {
                let path = pat.path(frame);
                read_particles(&path)
                    .map_err(|e| anyhow::Error::new(e).context(format!("frame {frame}")))?
            }
            Source::Embedded => {
                let bytes = embedded_frame(frame).ok_or_else(|| {
                    usage(format!("the embedded scene has frames 4-11, not {frame}"))
                })?;
                let dir =
                    std::env::temp_dir().join(format!("iterfx-embedded-{}", std::process::id()));
                std::fs::create_dir_all(&dir)?;
                let path = dir.join(format!("frame_{frame:04}.ply"));
                std::fs::write(&path, bytes)?;
                let f = read_particles(&path).map_err(|e| anyhow!("frame {frame}: {e}"));
                let _ = std::fs::remove_file(&path);
                f?
            }
        };
        Ok((f, self.describe(frame)))
    }

    fn identity(&self, frame: i64) -> Result<serde_json::Value> {
        Ok(match &self.src {
            Source::Pattern(pat) => {
                let path = pat.path(frame);
                let (size, hash) = hash_file(&path).map_err(|e| anyhow!("frame {frame}: {e}"))?;
                json!({"frame": frame, "size": size, "fnv1a": format!("{hash:016x}")})
            }
            Source::Embedded => json!({"embedded": "double_drop", "frame": frame}),
        })
    }

    fn sequence_start(&self) -> Option<i64> {
        match &self.src {
            Source::Pattern(pat) => pat.first_on_disk(),
            Source::Embedded => Some(*EMBEDDED_FRAMES.start()),
        }
    }
}

/// λc from the particle spacing: twice the mean nearest-neighbour distance (a FLIP solver
/// seeds 2×2×2 jittered particles per cell, whose nearest neighbours sit about half a cell
/// apart; on double_drop this gives 0.031 for the true 1/32).
pub fn infer_lambda_c(frame: &ParticleFrame) -> Option<Real> {
    let pts: Vec<V3> = frame.positions.iter().map(|&p| V3(p)).collect();
    if pts.len() < 2 {
        return None;
    }
    let mut lo = pts[0];
    let mut hi = pts[0];
    for &p in &pts {
        lo = lo.min(p);
        hi = hi.max(p);
    }
    let ext = (hi - lo).norm().max(1e-300);
    let guess = ext / (pts.len() as Real).cbrt();
    let grid = Grid::build(&pts, guess);
    let step = (pts.len() / 5000).max(1);
    let d: Vec<Real> = (0..pts.len())
        .step_by(step)
        .filter_map(|i| grid.nearest(pts[i], Some(i), ext).map(|x| x.1))
        .filter(|&d| d > 0.0)
        .collect();
    if d.is_empty() {
        return None;
    }
    Some(2.0 * d.iter().sum::<Real>() / d.len() as Real)
}

/// Bytes per surface point at these lengths (state, the output thread's copy of it,
/// neighbour rows of the λc and 2λf neighbourhoods, scratch), for the memory estimate of a
/// refusal.
fn bytes_per_point(u: &Upres, p: &Params) -> Real {
    let l = &u.lengths;
    let area = 3f64.sqrt() * 0.5 * l.lambda_f * l.lambda_f;
    let mut k_c = std::f64::consts::PI * (p.normal_radius * l.lambda_c).powi(2) / area;
    if let Some(n) = p.max_neighbours {
        k_c = k_c.min(n as Real);
    }
    let k_l = std::f64::consts::PI * (p.laplacian_radius * l.lambda_f).powi(2) / area;
    600.0 + 24.0 * (k_c + k_l)
}

/// The upres state and its frame step.
struct Job {
    sim: Upres,
    params: Params,
    /// What the fingerprint and the report record: the solver parameters, the resolved
    /// lengths and wave parameters, and the output options that change file bytes.
    record: serde_json::Value,
    /// What the report records: every resolved parameter (as --print-config prints them),
    /// and the derived lengths and wave parameters.
    report_params: serde_json::Value,
    walls: Option<Walls>,
    meshes: MeshCache,
}

/// One finished frame: a copy of the state to write from, and the coarse input (previews).
struct FrameOut {
    sim: Upres,
    coarse: ParticleFrame,
}

impl pipeline::Job for Job {
    type Input = (ParticleFrame, String);
    type Output = Box<FrameOut>;

    fn kind(&self) -> &'static str {
        "upres"
    }
    fn params(&self) -> serde_json::Value {
        self.record.clone()
    }
    fn report_params(&self) -> serde_json::Value {
        self.report_params.clone()
    }
    fn stepping(&self) -> Stepping {
        Stepping::Stateful
    }

    fn step(
        &mut self,
        ctx: FrameContext,
        (coarse, path_in): Self::Input,
    ) -> Result<Stepped<Self::Output>> {
        let (frame, p) = (ctx.frame, &self.params);
        let sim = &mut self.sim;
        let mut warnings = Vec::new();
        if coarse.is_empty() {
            warnings.push(format!(
                "frame {frame}: {path_in} has no particles: its surface is empty, and the next frame with particles seeds a new one"
            ));
        }
        if sim.surface.is_empty() && !coarse.is_empty() {
            // (Re-)initialisation: refuse before allocating a surface that is too large.
            check_initial_surface(&coarse, sim, p, frame, &mut warnings)?;
        }
        let obstacles = obstacles_at(&p.obstacles, frame, &mut self.meshes, &mut warnings)?;
        let mut bounds: Vec<&dyn Mirror> = self.walls.iter().map(|w| w as &dyn Mirror).collect();
        bounds.extend(obstacles.iter().map(|o| o as &dyn Mirror));
        // Velocities carry particles over the real gap between the frames read.
        let gap = ctx.previous.map_or(1, |q| frame - q) as Real;
        let st = sim
            .step_over(&coarse, &bounds, gap)
            .map_err(|e| anyhow!("frame {frame} ({path_in}): {e}"))?;
        let output = ctx.write.then(|| {
            Box::new(FrameOut {
                sim: sim.clone(),
                coarse,
            })
        });
        Ok(Stepped {
            output,
            entry: json!({"input": path_in, "stats": st}),
            warnings,
        })
    }

    fn save(&self) -> crate::io::checkpoint::Checkpoint {
        self.sim.to_checkpoint()
    }
    fn restore(&mut self, ck: &crate::io::checkpoint::Checkpoint) -> Result<(), String> {
        self.sim.restore(ck)
    }
}

/// Writes surface_NNNN.ply, displaced_NNNN.ply and the previews.
struct Writer {
    out: PathBuf,
    outputs: Outputs,
    walls: Option<Walls>,
}

/// The per-frame file names of upres.
const FILES: [&str; 4] = ["surface_", "displaced_", "preview_", "preview_coarse_"];

impl pipeline::Write for Writer {
    type Output = Box<FrameOut>;

    fn write(&mut self, frame: i64, f: Self::Output) -> Result<Vec<PathBuf>> {
        let mut files = write_frame(&self.out, frame, &f.sim, &self.outputs)?;
        if self.outputs.preview {
            files.extend(write_preview(
                &self.out,
                frame,
                &f.sim,
                &f.coarse,
                &self.outputs,
                self.walls.as_ref(),
            )?);
        }
        Ok(files)
    }
    fn frame_dir(&self, _frame: i64) -> PathBuf {
        self.out.clone()
    }
    fn is_output_of(&self, name: &str, frame: i64) -> bool {
        FILES
            .iter()
            .any(|p| name == format!("{p}{frame:04}.ply") || name == format!("{p}{frame:04}.png"))
    }
}

/// Run with resolved parameters; returns the report.
pub fn run_resolved(r: &Resolved) -> Result<Report> {
    let (p, o) = (&r.params, &r.outputs);
    let (src, default_frames) = match &o.input {
        Some(s) => {
            let pat = FramePattern::parse(s).map_err(usage)?;
            let d = (!pat.is_sequence()).then(|| FrameRange::parse("0").expect("static"));
            (Source::Pattern(pat), d)
        }
        None => (
            Source::Embedded,
            Some(FrameRange {
                start: *EMBEDDED_FRAMES.start(),
                end: *EMBEDDED_FRAMES.end(),
                step: 1,
            }),
        ),
    };
    let embedded = matches!(src, Source::Embedded);
    let out = PathBuf::from(
        o.output
            .clone()
            .unwrap_or_else(|| DEFAULT_OUTPUT.to_string()),
    );
    let mut cfg = r
        .run
        .config(default_frames, &out, Some(out.join("report.json")))?;
    if let (Some(input), Source::Pattern(pat)) = (&o.input, &src) {
        if !pat.is_sequence() {
            cfg.single_input = Some(("--input".into(), input.clone()));
        }
    }
    let reader = Reader { src };
    let walls = p
        .walls
        .map(|w| Walls {
            min: [w[0], w[1], w[2]],
            max: [w[3], w[4], w[5]],
        })
        .or(embedded.then_some(Walls {
            min: [0.0625; 3],
            max: [0.9375; 3],
        }));

    // λc is inferred from the sequence's first frame, so every chunk of it infers the same.
    let seq = cfg.sequence_start(&reader);
    let mut warnings = Vec::new();
    let lambda_c = match (p.lambda_c, embedded) {
        (Some(l), _) => l,
        (None, true) => 1.0 / 32.0,
        (None, false) => {
            let (first, _) = pipeline::Read::read(&reader, seq)?;
            let l = infer_lambda_c(&first).ok_or_else(|| {
                usage(format!("frame {seq}: cannot infer --lambda-c from fewer than 2 particles; pass --lambda-c"))
            })?;
            warnings.push(format!(
                "--lambda-c not given: inferred {l:.6} from the particle spacing of frame {seq} (2 × mean nearest-neighbour distance); pass --lambda-c to set it"
            ));
            l
        }
    };
    let lengths = p.lengths(lambda_c);
    if lengths.lambda_f >= lengths.lambda_c || lengths.lambda_f.is_nan() {
        let from = match p.lambda_f {
            Some(_) => "--lambda-f".to_string(),
            None => format!("π(R + r)/density with --density {}", p.density),
        };
        return Err(usage(format!(
            "λf = {:.4} ({from}) must be smaller than λc = {lambda_c:.4} (the waves are meant to be finer than the coarse particles)",
            lengths.lambda_f
        )));
    }
    let sim = Upres::new(p, lambda_c);
    let mut record = serde_json::to_value(p).expect("params");
    // Resource limits are not part of what a run computes: raising one resumes.
    for k in ["max_points", "max_memory_gb"] {
        record.as_object_mut().expect("object").remove(k);
    }
    record["lambda_c"] = json!(lambda_c);
    record["resolved_lengths"] = json!(sim.lengths);
    record["wave"] = json!({
        "speed": sim.wave_params.speed, "c_min": sim.wave_params.c_min, "c_max": sim.wave_params.c_max,
        "substeps_per_frame": sim.substeps(),
    });
    record["outputs"] = json!({"ascii": o.ascii, "extras": o.extras});
    let mut report_params = r.to_json();
    for k in ["resolved_lengths", "wave"] {
        report_params[k] = record[k].clone();
    }
    let job = Job {
        sim,
        params: p.clone(),
        record,
        report_params,
        walls,
        meshes: MeshCache::default(),
    };
    let writer = Writer {
        out: out.clone(),
        outputs: o.clone(),
        walls,
    };
    let bar = progress::Bar::new();
    let mut report = pipeline::run(&cfg, "upres", &reader, job, writer, &bar)?;
    if !warnings.is_empty() {
        for w in warnings {
            report.warn(w)?;
        }
        report.save()?;
    }
    Ok(report)
}
/// Meshes read so far, by path (a static mesh is read once).
#[derive(Default)]
struct MeshCache(std::collections::HashMap<PathBuf, std::sync::Arc<crate::geom::TriMesh>>);

/// The obstacles of `frame`: spheres and boxes moved along their `path` (keyed by frame
/// number; frames without an entry keep the shape's own position), meshes read from a file
/// or a per-frame pattern. An unreadable mesh is an error naming file and frame; an open
/// mesh is used with a warning (its inside is only locally defined).
fn obstacles_at(
    specs: &[ObstacleSpec],
    frame: i64,
    cache: &mut MeshCache,
    warnings: &mut Vec<String>,
) -> Result<Vec<PlacedShape>> {
    let mut out = Vec::new();
    for (k, spec) in specs.iter().enumerate() {
        let moved = |path: &Option<std::collections::BTreeMap<String, [Real; 3]>>| {
            path.as_ref()
                .and_then(|m| m.get(&frame.to_string()))
                .copied()
        };
        let shape = match spec {
            ObstacleSpec::Sphere {
                center,
                radius,
                path,
            } => {
                let c = moved(path).unwrap_or(*center);
                Shape::sphere(V3(c), *radius)
                    .map_err(|e| usage(format!("obstacles[{k}] (sphere): {e}")))?
            }
            ObstacleSpec::Box { min, max, path } => {
                let (lo, hi) = (V3(*min), V3(*max));
                let off = moved(path)
                    .map(|c| V3(c) - (lo + hi) * 0.5)
                    .unwrap_or(V3::ZERO);
                Shape::cuboid(lo + off, hi + off)
                    .map_err(|e| usage(format!("obstacles[{k}] (box): {e}")))?
            }
            ObstacleSpec::Mesh { file } => {
                let pat = FramePattern::parse(file).map_err(usage)?;
                let path = pat.path(frame);
                let mesh = match cache.0.get(&path) {
                    Some(m) => m.clone(),
                    None => {
                        let m = read_mesh(&path)
                            .map_err(|e| anyhow!("frame {frame}: obstacle mesh: {e}"))?;
                        if !m.is_closed() {
                            warnings.push(format!(
                                "frame {frame}: obstacle mesh {} is not closed: inside/outside is only defined near its surface",
                                path.display()
                            ));
                        }
                        let m = std::sync::Arc::new(m);
                        if !pat.is_sequence() {
                            cache.0.insert(path.clone(), m.clone());
                        }
                        m
                    }
                };
                Shape::Mesh(mesh)
            }
        };
        out.push(PlacedShape::new(shape, Transform::IDENTITY));
    }
    Ok(out)
}

/// Rough surface point count before initialisation: kept sphere samples at a pilot spacing,
/// scaled to λf (the smooth surface has about 1/5 of the sphere-union area).
/// Smallest λc accepted, as a fraction of the λc inferred from the particles' spacing.
const MIN_LAMBDA_C_RATIO: Real = 0.25;

/// The checks made before a surface is seeded on `coarse`: its initial point count and
/// memory, estimated from the particles in O(particles) time and memory
/// ([`crate::upres::init::estimated_initial_points`]), against --max-points and
/// --max-memory-gb; and a warning when λc is far from the particles' spacing.
fn check_initial_surface(
    coarse: &ParticleFrame,
    sim: &Upres,
    p: &Params,
    frame: i64,
    warnings: &mut Vec<String>,
) -> Result<()> {
    let l = &sim.lengths;
    // λc is the particles' radius. The inferred λc is twice the mean nearest-neighbour
    // distance, so below a quarter of it the spheres do not touch and the "surface" is one
    // droplet per particle (refused); off by 2× below or 4× above it is likely a typo.
    if let Some(s) = infer_lambda_c(coarse) {
        let ratio = l.lambda_c / s;
        let what = format!(
            "frame {frame}: λc = {:.4} is {ratio:.2}× the λc of the particles' spacing ({s:.4}, what --lambda-c not given infers)",
            l.lambda_c
        );
        if ratio < MIN_LAMBDA_C_RATIO {
            return Err(usage(format!(
                "{what}: below {MIN_LAMBDA_C_RATIO}× the spheres around the particles do not touch and every particle would become its own droplet"
            )));
        }
        if !(0.5..=4.0).contains(&ratio) {
            warnings.push(what);
        }
    }
    let pts: Vec<V3> = coarse.positions.iter().map(|&p| V3(p)).collect();
    let grid = Grid::build(&pts, l.outer);
    let est = crate::upres::init::estimated_initial_points(&grid, l.outer, l.lambda_f, p.seed);
    let gb = est * bytes_per_point(sim, p) / 1e9;
    if est > p.max_points as Real || gb > p.max_memory_gb {
        return Err(usage(format!(
            "frame {frame}: λc = {:.4}, λf = {:.4} would seed about {est:.2e} surface points needing about {gb:.1} GB, more than --max-points {} or --max-memory-gb {}; raise them, or λf",
            l.lambda_c, l.lambda_f, p.max_points, p.max_memory_gb
        )));
    }
    Ok(())
}

fn write_frame(out: &Path, frame: i64, sim: &Upres, p: &Outputs) -> Result<Vec<PathBuf>> {
    let s = &sim.surface;
    let n = s.len();
    let comp = |a: usize, v: &[V3]| v.iter().map(|x| x[a]).collect::<Vec<Real>>();
    let (x, y, z) = (comp(0, &s.pos), comp(1, &s.pos), comp(2, &s.pos));
    let (nx, ny, nz) = (comp(0, &s.normal), comp(1, &s.normal), comp(2, &s.normal));
    let wave = sim.wave().to_vec();
    debug_assert_eq!(wave.len(), n);
    let comment = format!(
        "iterfx {} upres frame {frame}",
        crate::pipeline::report::VERSION
    );
    let mut cols = vec![
        Column::float("x", &x),
        Column::float("y", &y),
        Column::float("z", &z),
        Column::float("nx", &nx),
        Column::float("ny", &ny),
        Column::float("nz", &nz),
        Column::float("wave", &wave),
    ];
    let seed = sim.waves.s.clone();
    if p.extras {
        cols.push(Column::float("seed", &seed));
        cols.push(Column::float("curvature", &sim.out.curvature));
    }
    write_points(
        &out.join(format!("surface_{frame:04}.ply")),
        &cols,
        p.ascii,
        &comment,
    )?;
    let disp: Vec<V3> = s
        .pos
        .iter()
        .zip(&s.normal)
        .zip(&wave)
        .map(|((x, n), w)| *x + *n * *w)
        .collect();
    let (dx, dy, dz) = (comp(0, &disp), comp(1, &disp), comp(2, &disp));
    write_points(
        &out.join(format!("displaced_{frame:04}.ply")),
        &[
            Column::float("x", &dx),
            Column::float("y", &dy),
            Column::float("z", &dz),
        ],
        p.ascii,
        &comment,
    )?;
    Ok(vec![
        out.join(format!("surface_{frame:04}.ply")),
        out.join(format!("displaced_{frame:04}.ply")),
    ])
}

fn write_preview(
    out: &Path,
    frame: i64,
    sim: &Upres,
    coarse: &ParticleFrame,
    p: &Outputs,
    walls: Option<&Walls>,
) -> Result<Vec<PathBuf>> {
    let (lo, hi) = match walls {
        Some(w) => (V3(w.min), V3(w.max)),
        None => {
            let mut lo = V3::new(Real::MAX, Real::MAX, Real::MAX);
            let mut hi = -lo;
            for &q in &coarse.positions {
                lo = lo.min(V3(q));
                hi = hi.max(V3(q));
            }
            (lo, hi)
        }
    };
    let view = View {
        lo,
        hi,
        size: p.preview_size,
    };
    let s = &sim.surface;
    let disp: Vec<V3> = s
        .pos
        .iter()
        .zip(&s.normal)
        .zip(sim.wave())
        .map(|((x, n), w)| *x + *n * *w)
        .collect();
    let img = render(
        &disp,
        sim.wave(),
        sim.wave_params.max_amplitude,
        0.6 * sim.lengths.lambda_f,
        &view,
    );
    let coarse_pts: Vec<V3> = coarse.positions.iter().map(|&q| V3(q)).collect();
    let coarse_img = render_spheres(&coarse_pts, 0.35 * sim.lengths.lambda_c, &view);
    crate::io::image::write_png8(
        &out.join(format!("preview_coarse_{frame:04}.png")),
        &coarse_img,
    )
    .with_context(|| format!("frame {frame}: preview"))?;
    crate::io::image::write_png8(&out.join(format!("preview_{frame:04}.png")), &img)
        .with_context(|| format!("frame {frame}: preview"))?;
    Ok(vec![
        out.join(format!("preview_coarse_{frame:04}.png")),
        out.join(format!("preview_{frame:04}.png")),
    ])
}
