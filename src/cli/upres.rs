//! `iterfx upres`: flags, and the frame loop that reads coarse particle frames, runs
//! [`crate::upres::sim::Upres`] and writes surfaces, displaced points, previews, the report
//! and checkpoints.

use super::config;
use super::progress;
use crate::geom::V3;
use crate::geom::{PlacedShape, Shape, Transform};
use crate::io::mesh::read_mesh;
use crate::io::particles::{read_particles, ParticleFrame};
use crate::io::ply_out::{write_points, Column};
use crate::math::Real;
use crate::pipeline::{usage, FramePattern, FrameRange, Report};
use crate::spatial::Grid;
use crate::upres::ghost::{Mirror, Walls};
use crate::upres::laplacian::LaplacianKind;
use crate::upres::params::{ObstacleSpec, Params};
use crate::upres::preview::{render, View};
use crate::upres::sim::Upres;
use anyhow::{anyhow, Context, Result};
use serde::Serialize;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;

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

    /// Coarse particle frames, a pattern like 'sim/frame_{:04}.ply' (.ply, .xyz/.txt, .vtk).
    #[arg(long, value_name = "PATTERN")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub input: Option<String>,
    /// Inclusive frame range: A-B or A-B:STEP.
    #[arg(long, value_name = "A-B[:S]")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frames: Option<String>,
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
    /// Skip frames whose input file is missing (warning in the report).
    #[arg(long)]
    #[serde(skip_serializing_if = "is_false")]
    pub skip_missing: bool,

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
    /// Seed of the initial sampling [default: 1].
    #[arg(long, value_name = "N", help_heading = "Surface")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,

    /// Laplacian of the wave equation [default: affine].
    #[arg(long, value_enum, help_heading = "Waves")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub laplacian: Option<LaplacianKind>,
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

    // wrinkles (§2.C, issue 5) -----------------------------------------------------------
    /// Displacement model: surface waves (§2.4) or viscous wrinkles (§2.C) [default: waves].
    #[arg(long, value_enum, help_heading = "Wrinkles")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model: Option<crate::upres::wrinkle::Model>,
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
    /// Write preview_NNNN.png (displaced points shaded by wave height) and preview_coarse_NNNN.png (input particles).
    #[arg(long, help_heading = "Output")]
    #[serde(skip_serializing_if = "is_false")]
    pub preview: bool,
    /// Preview size in pixels [default: 512].
    #[arg(long, value_name = "PX", help_heading = "Output")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub preview_size: Option<usize>,
    /// Continue a killed run from DIR/checkpoint.bin (identical output).
    #[arg(long, help_heading = "Output")]
    #[serde(skip_serializing_if = "is_false")]
    pub resume: bool,
    /// Write the run report (JSON) here [default: DIR/report.json].
    #[arg(long, value_name = "FILE", help_heading = "Output")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub report: Option<String>,
}

/// Resolve parameters and report every problem at once.
pub fn resolve(args: &Args) -> Result<Params> {
    let mut p: Params = config::resolve(args.config.as_deref(), args)?;
    if let Some(w) = &args.walls {
        if w.len() != 6 {
            return Err(usage(format!(
                "--walls: expected 6 numbers xmin,ymin,zmin,xmax,ymax,zmax, got {}",
                w.len()
            )));
        }
        p.walls = Some([w[0], w[1], w[2], w[3], w[4], w[5]]);
    }
    let problems = p.problems();
    if !problems.is_empty() {
        return Err(usage(problems.join("; ")));
    }
    Ok(p)
}

pub fn run(args: &Args) -> Result<()> {
    let p = resolve(args)?;
    if args.print_config {
        println!(
            "{}",
            serde_json::to_string_pretty(&p).expect("params serialise")
        );
        return Ok(());
    }
    run_params(&p).map(|_| ())
}

enum Source {
    Pattern(FramePattern),
    Embedded,
}

fn load(src: &Source, frame: i64) -> Result<ParticleFrame> {
    match src {
        Source::Pattern(pat) => {
            let path = pat.path(frame);
            read_particles(&path).map_err(|e| anyhow!("frame {frame}: {e}"))
        }
        Source::Embedded => {
            let bytes = embedded_frame(frame)
                .ok_or_else(|| usage(format!("the embedded scene has frames 4-11, not {frame}")))?;
            let dir = std::env::temp_dir().join(format!("iterfx-embedded-{}", std::process::id()));
            std::fs::create_dir_all(&dir)?;
            let path = dir.join(format!("frame_{frame:04}.ply"));
            std::fs::write(&path, bytes)?;
            let f = read_particles(&path).map_err(|e| anyhow!("frame {frame}: {e}"));
            let _ = std::fs::remove_file(&path);
            f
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

/// FNV-1a of the parameters that change results (a resumed run must use the same ones).
fn fingerprint(p: &Params, lambda_c: Real) -> u64 {
    let mut q = p.clone();
    q.resume = false;
    q.report = None;
    q.preview = false;
    q.frames = None;
    let s = format!(
        "{}|{}",
        serde_json::to_string(&q).expect("params"),
        lambda_c.to_bits()
    );
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in s.bytes() {
        h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// Bytes per surface point at these lengths (state, the output thread's copy of it,
/// neighbour rows of the λc and 2λf neighbourhoods, scratch), for the memory estimate of a
/// refusal.
fn bytes_per_point(u: &Upres, p: &Params) -> Real {
    let l = &u.lengths;
    let area = 3f64.sqrt() * 0.5 * l.lambda_f * l.lambda_f;
    let k_c = std::f64::consts::PI * (p.normal_radius * l.lambda_c).powi(2) / area;
    let k_l = std::f64::consts::PI * (p.laplacian_radius * l.lambda_f).powi(2) / area;
    600.0 + 24.0 * (k_c + k_l)
}

/// Run with resolved parameters; returns the report.
pub fn run_params(p: &Params) -> Result<Report> {
    let t_run = Instant::now();
    let (src, frames) = match &p.input {
        Some(s) => {
            let pat = FramePattern::parse(s).map_err(usage)?;
            let frames = match (&p.frames, pat.is_sequence()) {
                (Some(f), _) => FrameRange::parse(f).map_err(usage)?.frames(),
                (None, false) => vec![0],
                (None, true) => {
                    return Err(usage(
                        "--frames A-B is required when --input is a frame pattern",
                    ))
                }
            };
            (Source::Pattern(pat), frames)
        }
        None => {
            let frames = match &p.frames {
                Some(f) => FrameRange::parse(f).map_err(usage)?.frames(),
                None => EMBEDDED_FRAMES.collect(),
            };
            (Source::Embedded, frames)
        }
    };
    let embedded = matches!(src, Source::Embedded);
    let out = PathBuf::from(
        p.output
            .clone()
            .unwrap_or_else(|| DEFAULT_OUTPUT.to_string()),
    );
    let report_path = p
        .report
        .as_ref()
        .map(PathBuf::from)
        .unwrap_or_else(|| out.join("report.json"));
    let mut report = Report::new(
        "iterfx upres",
        serde_json::to_value(p).expect("params"),
        Some(report_path),
    );
    let walls = p
        .walls
        .map(|w| Walls {
            min: [w[0], w[1], w[2]],
            max: [w[3], w[4], w[5]],
        })
        .or(if embedded {
            Some(Walls {
                min: [0.0625; 3],
                max: [0.9375; 3],
            })
        } else {
            None
        });
    let mut meshes = MeshCache::default();

    let first = *frames
        .first()
        .ok_or_else(|| usage("--frames selects no frame"))?;
    let first_frame = load(&src, first)?;
    let lambda_c = match (p.lambda_c, embedded) {
        (Some(l), _) => l,
        (None, true) => 1.0 / 32.0,
        (None, false) => {
            let l = infer_lambda_c(&first_frame).ok_or_else(|| {
                usage(format!("frame {first}: cannot infer --lambda-c from fewer than 2 particles; pass --lambda-c"))
            })?;
            report.warn(format!(
                "--lambda-c not given: inferred {l:.6} from the particle spacing of frame {first} (2 × mean nearest-neighbour distance); pass --lambda-c to set it"
            ));
            l
        }
    };
    let mut sim = Upres::new(p, lambda_c);
    report.params["resolved_lengths"] = json!(sim.lengths);
    report.params["wave"] = json!({
        "speed": sim.wave_params.speed, "c_min": sim.wave_params.c_min, "c_max": sim.wave_params.c_max,
        "substeps_per_frame": sim.substeps(),
    });
    let fp = fingerprint(p, lambda_c);
    let ck_path = out.join("checkpoint.bin");
    let mut start = 0usize;
    if p.resume && ck_path.is_file() {
        let (ck, done) = super::config::resume_checkpoint(&ck_path, fp)?;
        let done = done as i64;
        sim.restore(&ck)
            .map_err(|e| anyhow!("{}: {e}", ck_path.display()))?;
        start = frames
            .iter()
            .position(|&f| f > done)
            .unwrap_or(frames.len());
        log::info!("resuming after frame {done} from {}", ck_path.display());
    }

    let bar = progress::frame_bar((frames.len() - start) as u64, "upres");
    // Frame outputs, the checkpoint and the report are written on a separate thread, in
    // order, while the next frame is computed; the next input frame is read while the
    // current one is computed. Neither changes any result (the writer gets its own copy
    // of the state), only what overlaps.
    // A rendezvous channel: at most one copy of the state is being written while the
    // next frame is computed (the writer needs a few ms of the ~50 ms of a frame).
    let (tx, rx) = std::sync::mpsc::sync_channel::<Out>(0);
    let ctx = OutContext {
        out: out.clone(),
        ck_path: ck_path.clone(),
        fingerprint: fp,
        params: p.clone(),
        walls,
        t_run,
    };
    let writer = std::thread::Builder::new()
        .name("upres-out".into())
        .spawn(move || output_thread(rx, report, ctx))
        .context("start the output thread")?;
    let result: Result<()> = std::thread::scope(|scope| {
        let mut next: Option<std::thread::ScopedJoinHandle<(Result<ParticleFrame>, Real)>> = None;
        for (k, &frame) in frames.iter().enumerate().skip(start) {
            let t0 = Instant::now();
            let (loaded, mut t_io) = match next.take() {
                Some(h) => h.join().expect("reader thread"),
                None if k == 0 => (Ok(first_frame.clone()), 0.0),
                None => {
                    let t = Instant::now();
                    (load(&src, frame), t.elapsed().as_secs_f64())
                }
            };
            let t_wait = t0.elapsed().as_secs_f64();
            if let Some(&f) = frames.get(k + 1) {
                let src = &src;
                next = Some(scope.spawn(move || {
                    let t = Instant::now();
                    let r = load(src, f);
                    (r, t.elapsed().as_secs_f64())
                }));
            }
            let coarse = match loaded {
                Ok(f) => f,
                Err(e) if p.skip_missing && is_missing(&e) => {
                    let msg = format!(
                        "frame {frame}: skipped, input missing: {}",
                        super::one_line(&e)
                    );
                    if tx.send(Out::Warn(msg)).is_err() {
                        break;
                    }
                    bar.inc(1);
                    continue;
                }
                Err(e) => return Err(e),
            };
            // Reading overlapped the previous frame; what was still left of it is `t_wait`.
            t_io = t_io.max(t_wait);
            if sim.surface.is_empty() && !coarse.is_empty() {
                // (Re-)initialisation: refuse before allocating a surface that is too large.
                let est = estimate_points(&coarse, &sim);
                if est > p.max_points as Real {
                    let gib = est * bytes_per_point(&sim, p) / (1u64 << 30) as Real;
                    return Err(usage(format!(
                        "frame {frame}: λf = {:.4} (λf/λc = {:.3}) would give about {:.2e} surface points (≈ {gib:.1} GiB), more than --max-points {}; raise --max-points or λf",
                        sim.lengths.lambda_f, sim.lengths.lambda_f / lambda_c, est, p.max_points
                    )));
                }
            }
            let path_in = match &src {
                Source::Pattern(pat) => pat.path(frame).display().to_string(),
                Source::Embedded => format!("embedded frame {frame}"),
            };
            let mut warnings = Vec::new();
            let obstacles = obstacles_at(&p.obstacles, frame, &mut meshes, &mut warnings)?;
            for w in warnings {
                if tx.send(Out::Warn(w)).is_err() {
                    break;
                }
            }
            let mut bounds: Vec<&dyn Mirror> = walls.iter().map(|w| w as &dyn Mirror).collect();
            bounds.extend(obstacles.iter().map(|o| o as &dyn Mirror));
            let st = sim
                .step(&coarse, &bounds)
                .map_err(|e| anyhow!("frame {frame} ({path_in}): {e}"))?;
            let job = FrameJob {
                frame,
                sim: sim.clone(),
                coarse,
                entry: json!({
                    "frame": frame,
                    "input": path_in,
                    "stats": st,
                }),
                read_s: t_io,
                compute_s: t0.elapsed().as_secs_f64(),
            };
            if tx.send(Out::Frame(Box::new(job))).is_err() {
                break; // the output thread stopped on an error: reported below
            }
            bar.inc(1);
        }
        if let Some(h) = next {
            let _ = h.join();
        }
        Ok(())
    });
    drop(tx);
    let (mut report, written) = writer.join().expect("output thread");
    progress::finish(&bar);
    report.total_s = t_run.elapsed().as_secs_f64();
    report.save()?;
    result?;
    written?;
    Ok(report)
}

/// What the output thread is asked to do, in order.
enum Out {
    Frame(Box<FrameJob>),
    Warn(String),
}

/// One finished frame: a copy of the state to write from, and its report entry.
struct FrameJob {
    frame: i64,
    sim: Upres,
    coarse: ParticleFrame,
    entry: serde_json::Value,
    read_s: Real,
    compute_s: Real,
}

/// What the output thread needs besides the jobs.
struct OutContext {
    out: PathBuf,
    ck_path: PathBuf,
    fingerprint: u64,
    params: Params,
    walls: Option<Walls>,
    t_run: Instant,
}

/// Writes each frame's outputs, then its checkpoint, then the report, so a checkpoint never
/// names a frame whose files are not all in place. Stops at the first error and returns it
/// with the report as far as it got.
fn output_thread(
    rx: std::sync::mpsc::Receiver<Out>,
    mut report: Report,
    c: OutContext,
) -> (Report, Result<()>) {
    let p = &c.params;
    for msg in rx {
        let job = match msg {
            Out::Warn(w) => {
                report.warn(w);
                continue;
            }
            Out::Frame(job) => job,
        };
        let t_w = Instant::now();
        let written = (|| -> Result<()> {
            write_frame(&c.out, job.frame, &job.sim, p)?;
            if p.preview {
                write_preview(
                    &c.out,
                    job.frame,
                    &job.sim,
                    &job.coarse,
                    p,
                    c.walls.as_ref(),
                )?;
            }
            Ok(())
        })();
        if let Err(e) = written {
            return (report, Err(e));
        }
        let t_out = t_w.elapsed().as_secs_f64();
        if p.checkpoint {
            let mut ck = job.sim.to_checkpoint();
            ck.ints.insert("fingerprint".into(), vec![c.fingerprint]);
            ck.ints.insert("frame".into(), vec![job.frame as u64]);
            if let Err(e) = ck.write(&c.ck_path) {
                return (report, Err(e.into()));
            }
        }
        let mut entry = job.entry;
        entry["disk_io_s"] = json!(job.read_s + t_out);
        entry["total_s"] = json!(job.compute_s + t_out);
        report.frames.push(entry);
        report.total_s = c.t_run.elapsed().as_secs_f64();
        if let Err(e) = report.save() {
            return (report, Err(e.into()));
        }
    }
    (report, Ok(()))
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
fn estimate_points(coarse: &ParticleFrame, sim: &Upres) -> Real {
    let pts: Vec<V3> = coarse.positions.iter().map(|&p| V3(p)).collect();
    let r = sim.lengths.outer;
    let pilot = r * 0.5;
    let grid = Grid::build(&pts, r);
    let kept = crate::upres::init::initial_points(&grid, r, pilot, 1).len() as Real;
    kept * (pilot / sim.lengths.lambda_f).powi(2) / 5.0
}

fn is_missing(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        matches!(
            c.downcast_ref::<crate::io::IoError>(),
            Some(crate::io::IoError::NotFound { .. })
        )
    })
}

fn write_frame(out: &Path, frame: i64, sim: &Upres, p: &Params) -> Result<()> {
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
        Column {
            name: "x",
            values: &x,
        },
        Column {
            name: "y",
            values: &y,
        },
        Column {
            name: "z",
            values: &z,
        },
        Column {
            name: "nx",
            values: &nx,
        },
        Column {
            name: "ny",
            values: &ny,
        },
        Column {
            name: "nz",
            values: &nz,
        },
        Column {
            name: "wave",
            values: &wave,
        },
    ];
    let seed = sim.waves.s.clone();
    if p.extras {
        cols.push(Column {
            name: "seed",
            values: &seed,
        });
        cols.push(Column {
            name: "curvature",
            values: &sim.out.curvature,
        });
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
            Column {
                name: "x",
                values: &dx,
            },
            Column {
                name: "y",
                values: &dy,
            },
            Column {
                name: "z",
                values: &dz,
            },
        ],
        p.ascii,
        &comment,
    )?;
    Ok(())
}

fn write_preview(
    out: &Path,
    frame: i64,
    sim: &Upres,
    coarse: &ParticleFrame,
    p: &Params,
    walls: Option<&Walls>,
) -> Result<()> {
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
        &s.normal,
        sim.wave(),
        sim.wave_params.max_amplitude,
        0.6 * sim.lengths.lambda_f,
        &view,
    );
    let coarse_pts: Vec<V3> = coarse.positions.iter().map(|&q| V3(q)).collect();
    let coarse_img = render(
        &coarse_pts,
        &[],
        &[],
        1.0,
        0.35 * sim.lengths.lambda_c,
        &view,
    );
    crate::io::image::write_png8(
        &out.join(format!("preview_coarse_{frame:04}.png")),
        &coarse_img,
    )
    .with_context(|| format!("frame {frame}: preview"))?;
    crate::io::image::write_png8(&out.join(format!("preview_{frame:04}.png")), &img)
        .with_context(|| format!("frame {frame}: preview"))?;
    Ok(())
}
