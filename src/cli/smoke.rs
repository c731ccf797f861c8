//! `iterfx smoke`: model-reduced smoke with local bases (thesis ch. 3). `smoke basis`
//! derives a basis template from its constraints (§3.4), tabulates it and prints the
//! weights and the measured properties (see `crate::smoke::basis::measure`); `smoke` itself runs a
//! scene: the frame loop, outputs, report and checkpoints around [`crate::smoke::sim::Sim`].

use super::run_flags::{RunFields, RunFlags};
use crate::math::Real;
use crate::pipeline::{self, usage, FrameContext, FrameRange, RunConfig, Stepped, Stepping};
use crate::smoke::basis::analytic::{Axis, Basis2, Ratio};
use crate::smoke::basis::constraints::{Solution, FREE, HARMONICS};
use crate::smoke::basis::measure::{
    measure_2d, measure_3d, LatticeOverlaps, Properties2, Properties3,
};
use crate::smoke::basis::tabulated::{Template2, Template3, DEFAULT_CELLS, MAX_CELLS};
use anyhow::{Context, Result};
use serde_json::{json, Map, Value};
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::PathBuf;

/// Model-reduced smoke with local divergence-free bases (thesis ch. 3).
///
/// Simulates the scene of --scene FILE (JSON, see docs/smoke.md) and writes per frame
/// particles_NNNN.ply (x, y, z, id, age), optionally velocity_NNNN.vtk, volume_NNNN.vdb
/// and preview_NNNN.png, plus report.json and checkpoint.bin. Without --scene it runs the
/// embedded 3D plume (configs/smoke-plume.json) into iterfx-out/smoke. `smoke basis`
/// derives and checks the basis templates.
#[derive(clap::Args, Debug)]
#[command(args_conflicts_with_subcommands = true)]
pub struct Args {
    #[command(subcommand)]
    pub command: Option<SmokeCommand>,
    #[command(flatten)]
    pub sim: Box<SimArgs>,
}

/// Flags of the simulation (`iterfx smoke` without a subcommand).
#[derive(clap::Args, Debug, Default, Clone)]
pub struct SimArgs {
    /// Scene JSON (every key and default: docs/smoke.md; mesh files are relative to it)
    /// [default: the embedded plume, configs/smoke-plume.json].
    #[arg(long, visible_alias = "config", value_name = "FILE")]
    pub scene: Option<PathBuf>,
    /// Override one scene key: a dotted path and a JSON value, e.g.
    /// --set coverage.strategy='"regular"' --set frames=10 (repeatable; after the file).
    #[arg(long, value_name = "KEY=JSON")]
    pub set: Vec<String>,
    /// Print the fully resolved scene (JSON, every default filled in) and exit.
    #[arg(long)]
    pub print_config: bool,
    /// Keep the interaction dictionary (§3.5.4: the BᵀB, transport and rotation
    /// coefficients by relative scale and offset) in FILE: load it if it exists, compute
    /// what this scene needs that it lacks, and (re)write it atomically. A file built for
    /// another φ, offset setting or dimension is an error naming the parameter (delete it
    /// or pass another path). Results are bit-identical with or without it.
    #[arg(long, value_name = "FILE")]
    pub dictionary: Option<PathBuf>,
    /// Threads [default: all cores; results are the same for any count].
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,

    /// Output directory [default: iterfx-out/smoke].
    #[arg(short, long, value_name = "DIR", help_heading = "Output")]
    pub output: Option<PathBuf>,
    /// Write ASCII PLY instead of binary little-endian.
    #[arg(long, help_heading = "Output")]
    pub ascii: bool,
    /// Also write velocity_NNNN.vtk: the velocity sampled at N points per scene unit over
    /// the domain (legacy VTK STRUCTURED_POINTS, binary). Cost and size grow as N^dim.
    #[arg(long, value_name = "N", help_heading = "Output")]
    pub velocity_grid: Option<usize>,
    /// Also write volume_NNNN.vdb (OpenVDB, for Blender, Houdini, OpenVDB tools): a float
    /// grid `density` (the particles splatted with cloud-in-cell weights onto voxels of edge
    /// VOXEL scene units: expected particles per voxel) and a vec3 grid `v` (the velocity at
    /// the same voxels' centres). VOXEL defaults to half the finest basis spacing; a 2D
    /// scene gives a slab one voxel thick.
    #[arg(long, value_name = "VOXEL", help_heading = "Output")]
    pub vdb: Option<Option<Real>>,
    /// Also write preview_NNNN.png: particle density seen along −z.
    #[arg(long, help_heading = "Output")]
    pub preview: bool,
    /// Preview size in pixels on the long side [default: 512].
    #[arg(long, value_name = "PX", help_heading = "Output")]
    pub preview_size: Option<usize>,

    /// Frames to write (A-B or A-B:STEP within 1..=frames), resume and hand-over.
    #[command(flatten)]
    pub run: RunFlags,
}

#[derive(clap::Subcommand, Debug)]
pub enum SmokeCommand {
    /// Derive a basis template from its constraints (§3.4: Eqs. 3.8, 3.11, 3.12; all 8
    /// roots, min-norm real one), tabulate it, and print its weights and measured
    /// properties (divergence, boundary values, norm, overlaps at φ = 1/2 and 1/4).
    Basis(BasisArgs),
}

/// Flags of `iterfx smoke basis`.
#[derive(clap::Args, Debug)]
pub struct BasisArgs {
    /// Anisotropy ratio of Table 3.1, read as the support aspect x:y (the reverse of the
    /// k_x:k_y of §3.4.5): 1:1 is k = (1,1), 2:1 is k = (1,2), 4:1 is k = (1,4). Any X:Y
    /// with sides up to 64 is accepted.
    #[arg(long, default_value = "1:1", value_name = "X:Y")]
    pub ratio: Ratio,
    /// 2: the 2D template. 3: also the x-, y- and z-aligned triplet at k = (k_x, k_y, 1),
    /// extruded with the corrected Eq. 3.16 prefactor √(8k/3).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u8).range(2..=3))]
    pub dim: u8,
    /// Cells per axis of the tabulated template grid (a multiple of 4, 8..=512). The
    /// tabulation error falls as cells⁻⁵ (≈ 1e-9 relative at the default); memory grows
    /// as cells² (≈ 10 MB at the default, 170 MB at 512).
    #[arg(long, default_value_t = DEFAULT_CELLS, value_name = "N")]
    pub grid: usize,
    /// Print JSON on stdout instead of a table.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> Result<()> {
    match args.command {
        Some(SmokeCommand::Basis(a)) => basis(&a),
        None => simulate(&args.sim),
    }
}

/// Interior samples per axis for the measured divergence (2D and 3D).
const SAMPLES_2D: usize = 101;
const SAMPLES_3D: usize = 21;

fn basis(a: &BasisArgs) -> Result<()> {
    if !(8..=MAX_CELLS).contains(&a.grid) || !a.grid.is_multiple_of(4) {
        return Err(usage(format!(
            "--grid must be a multiple of 4 in 8..={MAX_CELLS}, got {}",
            a.grid
        )));
    }
    let k = a.ratio.k_hat();
    let (b, sols) = Basis2::derive_all(k)
        .with_context(|| format!("deriving the ({}) basis template", a.ratio))?;
    let table = Template2::new(b.clone(), a.grid).context("tabulating the template")?;
    let props = measure_2d(&table, SAMPLES_2D);
    let triplet: Vec<Properties3> = if a.dim == 3 {
        Axis::ALL
            .iter()
            .map(|&axis| {
                Template3::derive(axis, [k[0], k[1], 1], a.grid)
                    .map(|t| measure_3d(&t, SAMPLES_3D))
                    .with_context(|| format!("the {}-aligned 3D template", axis.name()))
            })
            .collect::<Result<_>>()?
    } else {
        Vec::new()
    };
    let text = if a.json {
        let v = to_json(a, &b, &sols, &props, &triplet)?;
        serde_json::to_string_pretty(&v)? + "\n"
    } else {
        table_text(a, &b, &sols, &props, &triplet)
    };
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        // A closed pipe (`… | head`) is the reader's choice, not a failure.
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e).context("writing to stdout"),
        _ => Ok(()),
    }
}

fn to_json(
    a: &BasisArgs,
    b: &Basis2,
    sols: &[Solution],
    props: &Properties2,
    triplet: &[Properties3],
) -> Result<Value> {
    let mut weights = Map::new();
    for ((ax, ay), w) in b.weights().entries() {
        weights.insert(format!("{ax},{ay}"), json!(w));
    }
    let free_names = FREE.map(|i| format!("{},{}", HARMONICS[i / 3], HARMONICS[i % 3]));
    let solutions: Vec<Value> = sols
        .iter()
        .map(|s| {
            let mut free = Map::new();
            for (n, name) in free_names.iter().enumerate() {
                free.insert(name.clone(), json!([s.free[n].re, s.free[n].im]));
            }
            json!({
                "real": s.real.is_some(),
                "norm_h": s.real.map(|r| r.1),
                "free_weights": free,
                "residual": s.residual,
            })
        })
        .collect();
    let mut v = json!({
        "ratio": a.ratio.to_string(),
        "dim": a.dim,
        "k": b.k(),
        "weights": weights,
        "norm_h": b.norm_h(),
        "solutions": solutions,
        "real_solutions": sols.iter().filter(|s| s.real.is_some()).count(),
        "tabulated": serde_json::to_value(props)?,
    });
    if !triplet.is_empty() {
        v["triplet"] = serde_json::to_value(triplet)?;
    }
    Ok(v)
}

fn lattice_line(o: &LatticeOverlaps) -> String {
    let min = o
        .min_abs_non_orthogonal
        .map_or_else(|| "-".to_string(), |v| format!("{v:.3e}"));
    format!(
        "φ = {}: {} neighbours overlap, {} orthogonal (max |⟨b₀,b_c⟩| same colour {:.1e}), \
         smallest non-zero {min}; {} colour group(s){}{}",
        o.phi,
        o.neighbours,
        o.orthogonal,
        o.max_abs_same_colour,
        o.colours,
        if o.colours_sufficient {
            ", sufficient"
        } else {
            ", NOT sufficient"
        },
        if o.colours_necessary {
            ", necessary"
        } else {
            ", not necessary"
        },
    )
}

fn table_text(
    a: &BasisArgs,
    b: &Basis2,
    sols: &[Solution],
    p: &Properties2,
    triplet: &[Properties3],
) -> String {
    let mut text = String::new();
    // Writing to a String cannot fail.
    macro_rules! line {
        ($($t:tt)*) => { let _ = writeln!(text, $($t)*); };
    }
    let k = b.k();
    let nreal = sols.iter().filter(|s| s.real.is_some()).count();
    line!(
        "basis ({}), k = ({}, {}): min-norm real root of {} ({} real)",
        a.ratio,
        k[0],
        k[1],
        sols.len(),
        nreal
    );
    for ((ax, ay), w) in b.weights().entries() {
        line!("  w({ax},{ay}) = {w:+.12}");
    }
    line!("  ‖h‖  = {:.12}", b.norm_h());
    let norms: Vec<String> = sols
        .iter()
        .filter_map(|s| s.real.map(|r| format!("{:.6}", r.1)))
        .collect();
    line!("  ‖h‖ of the real roots: {}", norms.join(", "));
    line!("tabulated on {0} × {0} cells:", p.cells);
    line!(
        "  ‖b‖ = {:.12}; max |div b| {:.1e} (finite differences {:.1e}, of max |∇b| {:.1})",
        p.norm,
        p.max_divergence,
        p.max_divergence_fd,
        p.max_gradient
    );
    line!(
        "  on ∂S: max |b| {:.1e}, max |∇b| {:.1e}; max tabulation error {:.1e}",
        p.boundary_max,
        p.boundary_max_gradient,
        p.max_tabulation_error
    );
    line!("  {}", lattice_line(&p.overlaps_phi_half));
    line!("  {}", lattice_line(&p.overlaps_phi_quarter));
    for t in triplet {
        line!(
            "{}-aligned 3D, k = ({}, {}, {}), prefactor √(8k/3) = {:.6}, ‖h₃D‖ = {:.8}: ‖b‖ = {:.12}, \
             max |div b| {:.1e} (FD {:.1e} of {:.1}), max |b| on faces {:.1e}",
            t.axis,
            t.k[0],
            t.k[1],
            t.k[2],
            t.prefactor,
            t.norm_h3d,
            t.norm,
            t.max_divergence,
            t.max_divergence_fd,
            t.max_gradient,
            t.boundary_max
        );
    }
    text
}

// ---------------------------------------------------------------------------------------
// The simulation as a pipeline job: scene loading, the frame step, outputs.

/// Default output directory of `iterfx smoke`.
pub const DEFAULT_OUTPUT: &str = "iterfx-out/smoke";

/// The embedded default scene (a 3D plume).
pub const EMBEDDED_SCENE: &str = include_str!("../../configs/smoke-plume.json");

/// Largest velocity grid (points) written per frame.
pub const MAX_GRID_POINTS: usize = 1 << 26;

/// What is written per frame (not what is simulated).
#[derive(Clone, Debug, serde::Serialize)]
pub struct Outputs {
    pub dir: PathBuf,
    pub ascii: bool,
    pub velocity_grid: Option<usize>,
    /// Voxel size of volume_NNNN.vdb.
    pub vdb: Option<Real>,
    pub preview: Option<usize>,
}

/// The scene of the flags: the file (or the embedded plume), `--set` overrides, then
/// validation of every value. Returns the scene and the folder its mesh paths are relative to.
pub fn load_scene(a: &SimArgs) -> Result<(crate::smoke::sim::scene::Scene, PathBuf)> {
    use crate::smoke::sim::scene::Scene;
    let (text, name, base) = match &a.scene {
        Some(p) => {
            let text = std::fs::read_to_string(p).map_err(|e| match e.kind() {
                std::io::ErrorKind::NotFound => {
                    usage(format!("{}: scene file not found", p.display()))
                }
                _ => usage(format!("{}: cannot read scene: {e}", p.display())),
            })?;
            let base = p.parent().map(PathBuf::from).unwrap_or_default();
            (text, p.display().to_string(), base)
        }
        None => (
            EMBEDDED_SCENE.to_string(),
            "embedded scene configs/smoke-plume.json".to_string(),
            PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/configs")),
        ),
    };
    let mut scene = Scene::parse(&text, &name).map_err(usage)?;
    if !a.set.is_empty() {
        let mut v = serde_json::to_value(&scene).expect("scene serialises");
        for s in &a.set {
            let (key, val) = s
                .split_once('=')
                .ok_or_else(|| usage(format!("--set {s:?}: expected KEY=JSON")))?;
            let val: Value = serde_json::from_str(val)
                .or_else(|_| serde_json::from_str(&format!("\"{val}\"")))
                .map_err(|e| usage(format!("--set {key}: invalid JSON value: {e}")))?;
            let mut at = &mut v;
            let parts: Vec<&str> = key.split('.').collect();
            for (k, part) in parts.iter().enumerate() {
                let obj = at
                    .as_object_mut()
                    .ok_or_else(|| usage(format!("--set {key}: {part} is not inside an object")))?;
                if k + 1 == parts.len() {
                    obj.insert(part.to_string(), val.clone());
                    break;
                }
                at = obj.entry(part.to_string()).or_insert_with(|| json!({}));
            }
        }
        scene = crate::io::json::from_value(v).map_err(|e| usage(format!("{name}: --set: {e}")))?;
    }
    let problems = scene.problems();
    if !problems.is_empty() {
        return Err(usage(format!("{name}: {}", problems.join("; "))));
    }
    Ok((scene, base))
}

/// The outputs and run settings of the flags for `scene`, validated (usage errors).
pub fn outputs(
    a: &SimArgs,
    scene: &crate::smoke::sim::scene::Scene,
) -> Result<(Outputs, RunConfig)> {
    let dir = a
        .output
        .clone()
        .unwrap_or_else(|| PathBuf::from(DEFAULT_OUTPUT));
    let all = FrameRange {
        start: 1,
        end: scene.frames as i64,
        step: 1,
    };
    let r = &a.run;
    if r.skip_missing {
        return Err(usage("--skip-missing: smoke reads no input frames"));
    }
    if r.sequence_start.is_some_and(|s| s != 1) {
        return Err(usage(
            "--sequence-start: a smoke scene always starts at frame 1",
        ));
    }
    let fields = RunFields {
        frames: r.frames.clone(),
        skip_missing: false,
        resume: r.resume,
        start_from: r.start_from.clone(),
        simulate_prefix: r.simulate_prefix,
        sequence_start: Some(1),
        checkpoint_every: r.checkpoint_every.unwrap_or(1),
        report: r.report.clone(),
    };
    let cfg = fields.config(Some(all), &dir, Some(dir.join("report.json")))?;
    if cfg.frames.start < 1 || cfg.frames.end > scene.frames as i64 {
        return Err(usage(format!(
            "--frames {}: the scene has frames 1-{}",
            r.frames.as_deref().unwrap_or(""),
            scene.frames
        )));
    }
    if let Some(n) = a.velocity_grid {
        if n == 0 {
            return Err(usage("--velocity-grid must be at least 1 point per unit"));
        }
        let pts = grid_dims(scene, n)
            .iter()
            .map(|&d| d as Real)
            .product::<Real>();
        if pts > MAX_GRID_POINTS as Real {
            return Err(usage(format!(
                "--velocity-grid {n}: {pts:.3e} points per frame (≈ {:.1} GiB) exceeds {MAX_GRID_POINTS}; lower N",
                pts * 12.0 / (1u64 << 30) as Real
            )));
        }
    }
    let vdb = a.vdb.map(|v| vdb_voxel(scene, v)).transpose()?;
    let preview = match (a.preview, a.preview_size) {
        (_, Some(s)) if !(16..=8192).contains(&s) => {
            return Err(usage(format!(
                "--preview-size must be in 16..=8192, got {s}"
            )))
        }
        (true, s) => Some(s.unwrap_or(512)),
        (false, _) => None,
    };
    if a.threads == Some(0) {
        return Err(usage("--threads must be at least 1"));
    }
    Ok((
        Outputs {
            dir,
            ascii: a.ascii,
            velocity_grid: a.velocity_grid,
            vdb,
            preview,
        },
        cfg,
    ))
}

/// The voxel size of `--vdb [VOXEL]` (default: half the finest basis spacing), refused
/// when not positive and finite or when the domain holds more than [`MAX_GRID_POINTS`]
/// voxels of that size.
fn vdb_voxel(scene: &crate::smoke::sim::scene::Scene, v: Option<Real>) -> Result<Real> {
    use crate::smoke::sim::volume::Voxels;
    let h = v.unwrap_or_else(|| scene.finest_basis_spacing() / 2.0);
    if !(h.is_finite() && h > 0.0) {
        return Err(usage(format!(
            "--vdb: the voxel size must be positive and finite, got {h}"
        )));
    }
    let n = Voxels::max_count(scene, h);
    if n > MAX_GRID_POINTS as Real {
        return Err(usage(format!(
            "--vdb {h}: up to {n:.3e} voxels per frame over the domain exceeds {MAX_GRID_POINTS}; use a larger VOXEL"
        )));
    }
    Ok(h)
}

/// `iterfx smoke`: load and check everything, build the model, run.
pub fn simulate(a: &SimArgs) -> Result<()> {
    let (scene, base) = load_scene(a)?;
    if a.print_config {
        println!(
            "{}",
            serde_json::to_string_pretty(&scene).expect("scene serialises")
        );
        return Ok(());
    }
    let (out, cfg) = outputs(a, &scene)?;
    let go = || -> Result<()> {
        let mut warnings = Vec::new();
        let name = a
            .scene
            .as_ref()
            .map_or("embedded scene".to_string(), |p| p.display().to_string());
        let obstacles = crate::smoke::sim::scene::load_obstacles(&scene, &base, &mut warnings)
            .map_err(|e| usage(format!("{name}: {e}")))?;
        let model = match &a.dictionary {
            None => crate::smoke::model::factory::build_model(&scene).map_err(usage)?,
            Some(p) => cached_model(&scene, p)?,
        };
        let report = run_sim(&scene, model, obstacles, &out, &cfg, warnings)?;
        log::info!(
            "smoke: wrote {} frame(s) to {} (report {})",
            report
                .frames
                .iter()
                .filter(|f| f["written"] == true)
                .count(),
            out.dir.display(),
            report
                .path
                .as_ref()
                .map_or(String::new(), |p| p.display().to_string())
        );
        Ok(())
    };
    match a.threads {
        Some(n) => rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .map_err(|e| anyhow::anyhow!("thread pool: {e}"))?
            .install(go),
        None => go(), // already on a pool worker (cli::main)
    }
}

/// The model with its interaction dictionary kept in `path`; logs what happened.
fn cached_model(
    scene: &crate::smoke::sim::scene::Scene,
    path: &std::path::Path,
) -> Result<Box<dyn crate::smoke::model::Model>> {
    use crate::smoke::model::factory::{build_model_cached, CachedBuildError, DictionaryAction};
    let (model, r) = build_model_cached(scene, path).map_err(|e| match e {
        CachedBuildError::Model(m) | CachedBuildError::File(m) => usage(m),
        CachedBuildError::Write(m) => anyhow::anyhow!("{m}"),
    })?;
    let p = path.display();
    match r.action {
        DictionaryAction::Loaded => log::info!(
            "dictionary: loaded {p} ({} entries, {:.3} s; model {:.3} s)",
            r.entries,
            r.load_s,
            r.build_s
        ),
        DictionaryAction::Built => log::info!(
            "dictionary: {p} not found; computed {} entries ({:.3} s) and wrote it",
            r.computed,
            r.build_s
        ),
        DictionaryAction::Extended => log::info!(
            "dictionary: loaded {p} ({:.3} s), computed {} missing entries ({:.3} s) and rewrote it ({} entries)",
            r.load_s,
            r.computed,
            r.build_s,
            r.entries
        ),
    }
    Ok(model)
}

/// Smoke reads no frames: its input is the scene, whose mesh files are its identity.
struct NoInput {
    meshes: Vec<u64>,
}

impl pipeline::Read for NoInput {
    type Input = ();
    fn read(&self, _frame: i64) -> Result<()> {
        Ok(())
    }
    fn identity(&self, _frame: i64) -> Result<Value> {
        let h: Vec<String> = self.meshes.iter().map(|h| format!("{h:016x}")).collect();
        Ok(json!({ "mesh_fnv1a": h }))
    }
    fn sequence_start(&self) -> Option<i64> {
        Some(1)
    }
}

/// The smoke simulation and its frame step.
struct Job {
    sim: crate::smoke::sim::Sim,
    record: Value,
    out: Outputs,
    /// Frames whose projections stopped at the sweep cap: count, largest final residual,
    /// first frame (one warning for the run, not one per frame).
    gs_capped: (usize, Real, Option<u64>),
}

/// One written frame, computed on the simulation thread (the velocity samples in
/// parallel) and written on the output thread.
struct FrameOut {
    particles: crate::smoke::sim::particles::Particles,
    time: Real,
    velocity: Option<(usize, Vec<crate::geom::V3>)>,
    volume: Option<Volume>,
    preview: Option<crate::raster::Image>,
}

/// One frame's volume_NNNN.vdb: the voxel lattice, the active voxels, their density and
/// velocity.
struct Volume {
    voxels: crate::smoke::sim::volume::Voxels,
    coords: Vec<[i32; 3]>,
    density: Vec<f32>,
    velocity: Vec<[f32; 3]>,
}

impl pipeline::Job for Job {
    type Input = ();
    type Output = Box<FrameOut>;

    fn kind(&self) -> &'static str {
        "smoke"
    }
    fn params(&self) -> Value {
        self.record.clone()
    }
    fn stepping(&self) -> Stepping {
        Stepping::EveryFrame
    }

    fn step(&mut self, ctx: FrameContext, _: ()) -> Result<Stepped<Self::Output>> {
        use std::time::Instant;
        let sim = &mut self.sim;
        if sim.frame as i64 + 1 != ctx.frame {
            return Err(anyhow::anyhow!(
                "frame {}: the simulation is at frame {}",
                ctx.frame,
                sim.frame
            ));
        }
        let t0 = Instant::now();
        let st = sim
            .step()
            .map_err(|e| anyhow::anyhow!("frame {}: {e}", ctx.frame))?;
        let frame = st.frame;
        let t_sim = t0.elapsed().as_secs_f64();
        if st.gs_not_converged > 0 {
            self.gs_capped.0 += 1;
            self.gs_capped.1 = self.gs_capped.1.max(st.gs_final_residual);
            self.gs_capped.2.get_or_insert(frame);
        }
        let mut v = serde_json::to_value(&st).expect("stats serialise");
        if ctx.last {
            v["measures"] = measures(sim);
        }
        v["simulate_s"] = json!(t_sim);
        let volume = match self.out.vdb.filter(|_| ctx.write) {
            Some(h) => {
                let t = Instant::now();
                let vol = volume(sim, h).map_err(|e| anyhow::anyhow!("frame {frame}: {e}"))?;
                v["vdb"] = json!({"active_voxels": vol.coords.len(), "voxel_size": h,
                                  "sample_s": t.elapsed().as_secs_f64()});
                Some(vol)
            }
            None => None,
        };
        let output = ctx.write.then(|| {
            Box::new(FrameOut {
                particles: sim.particles.clone(),
                time: sim.time(),
                velocity: self
                    .out
                    .velocity_grid
                    .map(|n| (n, velocity_samples(sim, n))),
                volume,
                preview: self.out.preview.map(|s| preview(sim, s)),
            })
        });
        Ok(Stepped {
            output,
            entry: v,
            warnings: Vec::new(),
        })
    }

    fn save(&self) -> crate::io::checkpoint::Checkpoint {
        self.sim.to_checkpoint()
    }
    fn restore(&mut self, ck: &crate::io::checkpoint::Checkpoint) -> Result<(), String> {
        self.sim.restore(ck).map_err(|e| e.to_string())
    }
    fn finish(&mut self) -> Vec<String> {
        use crate::smoke::model::projection::Solver;
        let gs = &self.sim.scene.gauss_seidel;
        // The cap in the solver's own unit: `sweeps` counts CG iterations for the CG solvers.
        let unit = match gs.solver {
            Solver::GaussSeidel => "Gauss–Seidel sweeps",
            Solver::Cg => "`cg` iterations",
            Solver::CgJacobi => "`cg-jacobi` iterations",
        };
        match self.gs_capped {
            (n, r, Some(first)) => vec![format!(
                "{n} frame(s) from frame {first} on: force projections stopped at {} {unit} above tol {:.1e} (largest final residual {r:.2e}; per-frame values in the report)",
                gs.sweeps, gs.tol
            )],
            _ => Vec::new(),
        }
    }
}

/// Writes particles_NNNN.ply, velocity_NNNN.vtk, volume_NNNN.vdb and preview_NNNN.png.
struct Writer {
    out: Outputs,
    scene: crate::smoke::sim::scene::Scene,
}

impl pipeline::Write for Writer {
    type Output = Box<FrameOut>;

    fn write(&mut self, frame: i64, f: Self::Output) -> Result<Vec<PathBuf>> {
        let dir = &self.out.dir;
        let mut files = vec![dir.join(format!("particles_{frame:04}.ply"))];
        write_particles(
            &files[0],
            &f.particles,
            self.out.ascii,
            &format!(
                "iterfx {} smoke frame {frame} t={}",
                crate::pipeline::report::VERSION,
                f.time
            ),
        )
        .with_context(|| format!("frame {frame}"))?;
        if let Some((n, vel)) = &f.velocity {
            let p = dir.join(format!("velocity_{frame:04}.vtk"));
            write_velocity_vtk(&p, &self.scene, *n, vel, frame, f.time)
                .with_context(|| format!("frame {frame}"))?;
            files.push(p);
        }
        if let Some(vol) = &f.volume {
            let p = dir.join(format!("volume_{frame:04}.vdb"));
            write_volume(&p, vol, frame, f.time).with_context(|| format!("frame {frame}"))?;
            files.push(p);
        }
        if let Some(img) = &f.preview {
            let p = dir.join(format!("preview_{frame:04}.png"));
            crate::io::image::write_png8(&p, img).with_context(|| format!("frame {frame}"))?;
            files.push(p);
        }
        Ok(files)
    }
    fn frame_dir(&self, _frame: i64) -> PathBuf {
        self.out.dir.clone()
    }
    fn is_output_of(&self, name: &str, frame: i64) -> bool {
        [
            format!("particles_{frame:04}.ply"),
            format!("velocity_{frame:04}.vtk"),
            format!("volume_{frame:04}.vdb"),
            format!("preview_{frame:04}.png"),
        ]
        .iter()
        .any(|n| n == name)
    }
}

/// Runs a scene with a built model and writes the outputs; returns the report (also saved).
pub fn run_sim(
    scene: &crate::smoke::sim::scene::Scene,
    model: Box<dyn crate::smoke::model::Model>,
    obstacles: Vec<crate::smoke::sim::scene::SceneObstacle>,
    out: &Outputs,
    cfg: &RunConfig,
    warnings: Vec<String>,
) -> Result<crate::pipeline::Report> {
    use crate::smoke::sim::Sim;
    let reader = NoInput {
        meshes: obstacles.iter().map(|o| o.file_hash).collect(),
    };
    let record = json!({
        "scene": scene,
        "total_bases": model.len(),
        "layers": (0..model.layers()).map(|l| model.layer_k(l)).collect::<Vec<_>>(),
        "outputs": {"ascii": out.ascii},
    });
    let sim = Sim::new(scene, model, obstacles).map_err(|e| usage(e.to_string()))?;
    let job = Job {
        sim,
        record,
        out: out.clone(),
        gs_capped: (0, 0.0, None),
    };
    let writer = Writer {
        out: out.clone(),
        scene: scene.clone(),
    };
    let bar = super::progress::Bar::new();
    let mut report = pipeline::run(cfg, "smoke", &reader, job, writer, &bar)?;
    if !warnings.is_empty() {
        for w in warnings {
            report.warn(w)?;
        }
        report.save()?;
    }
    Ok(report)
}

/// §3.7 physical checks of the final frame's velocity (fluid + obstacle coupling): the
/// sampled divergence (central differences at the cell centres of a 32² / 16³ grid over the
/// domain; deformed bases are affine maps of divergence-free ones, so the figure holds near
/// static obstacles too) and the kinetic energy spectrum (64² / 32³ samples) with its fitted
/// log–log slope, to compare with Kolmogorov's −5/3.
fn measures(sim: &crate::smoke::sim::Sim) -> Value {
    use crate::smoke::sim::{divergence, spectrum};
    let dim = sim.scene.dimension;
    let (lo, hi) = sim.scene.bounds();
    let side = (0..dim)
        .map(|a| hi[a] - lo[a])
        .fold(Real::INFINITY, Real::min);
    let c = sim.coupled();
    let u = |x: crate::geom::V3| sim.model.velocity(&c, x);
    let (nd, ns) = if dim == 2 { (32, 64) } else { (16, 32) };
    let d = divergence(&u, lo, hi, nd, dim, 1e-5 * side);
    let sp = spectrum(&u, lo, hi, ns, dim);
    json!({
        "divergence": {"samples_per_axis": nd, "max_abs": d.max_abs, "rms": d.rms, "u_rms": d.u_rms,
                       "relative_max": d.relative_max, "relative_rms": d.relative_rms},
        "spectrum": {"samples_per_axis": ns, "k": sp.k, "e": sp.e, "slope": sp.slope, "kolmogorov_slope": -5.0 / 3.0},
    })
}

/// Points per axis of the velocity grid at `n` per unit (1 along z in 2D).
pub fn grid_dims(scene: &crate::smoke::sim::scene::Scene, n: usize) -> [usize; 3] {
    let (lo, hi) = scene.bounds();
    std::array::from_fn(|a| {
        if a >= scene.dimension {
            1
        } else {
            ((hi[a] - lo[a]) * n as Real + 1e-9).floor() as usize + 1
        }
    })
}

/// Writes the particles as PLY: `float x, y, z`, `uint id`, `float age` (atomically), with
/// `comment` on one line.
pub fn write_particles(
    path: &std::path::Path,
    p: &crate::smoke::sim::particles::Particles,
    ascii: bool,
    comment: &str,
) -> Result<(), crate::io::IoError> {
    use crate::io::ply_out::{write_points, Column};
    let axis = |a: usize| -> Vec<Real> { p.pos.iter().map(|x| x[a]).collect() };
    let (x, y, z) = (axis(0), axis(1), axis(2));
    // Ids beyond u32 wrap (4 billion particles per run are not expected).
    let id: Vec<u32> = p.id.iter().map(|&i| i as u32).collect();
    let columns = [
        Column::float("x", &x),
        Column::float("y", &y),
        Column::float("z", &z),
        Column::uint("id", &id),
        Column::float("age", &p.age),
    ];
    write_points(path, &columns, ascii, &comment.replace(['\n', '\r'], " "))
}

/// The velocity (fluid + obstacle coupling) on the grid of [`grid_dims`], x fastest.
fn velocity_samples(sim: &crate::smoke::sim::Sim, n: usize) -> Vec<crate::geom::V3> {
    use rayon::prelude::*;
    let d = grid_dims(&sim.scene, n);
    let (lo, _) = sim.scene.bounds();
    let h = 1.0 / n as Real;
    let z0 = if sim.scene.dimension == 2 { 0.0 } else { lo[2] };
    let total = d[0] * d[1] * d[2];
    let c = sim.coupled();
    (0..total)
        .into_par_iter()
        .map(|i| {
            let (x, y, z) = (i % d[0], (i / d[0]) % d[1], i / (d[0] * d[1]));
            let p = crate::geom::V3::new(
                lo[0] + x as Real * h,
                lo[1] + y as Real * h,
                z0 + z as Real * h,
            );
            sim.model.velocity(&c, p)
        })
        .collect()
}

/// The frame's volume at voxel size `h`: the density splat of the particles
/// ([`crate::smoke::sim::volume`]) and the velocity (fluid + obstacle coupling, as
/// [`velocity_samples`]) at the centres of its active voxels, in parallel.
fn volume(sim: &crate::smoke::sim::Sim, h: Real) -> Result<Volume, String> {
    use rayon::prelude::*;
    let voxels = crate::smoke::sim::volume::Voxels::new(&sim.scene, h);
    let d = voxels.splat(&sim.particles.pos)?;
    let c = sim.coupled();
    let velocity = d
        .coords
        .par_iter()
        .map(|&ijk| {
            let u = sim.model.velocity(&c, voxels.centre(ijk));
            [u[0] as f32, u[1] as f32, u[2] as f32]
        })
        .collect();
    Ok(Volume {
        voxels,
        density: d.density.iter().map(|&v| v as f32).collect(),
        coords: d.coords,
        velocity,
    })
}

/// Writes a frame's volume as OpenVDB (`density`: fog volume, `v`), atomically.
fn write_volume(path: &std::path::Path, vol: &Volume, frame: i64, time: Real) -> Result<()> {
    use crate::io::vdb::{write_vdb, Grid, GridClass, Transform, Values};
    let t0 = std::time::Instant::now();
    let o = vol.voxels.origin;
    let transform = Transform {
        voxel_size: vol.voxels.h,
        origin: [o[0], o[1], o[2]],
    };
    let grid = |name, class, values| Grid {
        name,
        class,
        transform,
        coords: &vol.coords,
        values,
    };
    let grids = [
        grid("density", GridClass::FogVolume, Values::Float(&vol.density)),
        grid("v", GridClass::Unknown, Values::Vec3(&vol.velocity)),
    ];
    let creator = format!(
        "iterfx {} smoke frame {frame} t={time}",
        crate::pipeline::report::VERSION
    );
    write_vdb(path, &grids, &creator)?;
    log::debug!(
        "{}: {} active voxels written in {:.3} s",
        path.display(),
        vol.coords.len(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

/// Writes velocity samples on the grid of [`grid_dims`] as legacy VTK STRUCTURED_POINTS
/// (binary: big-endian float32 vectors "velocity", x fastest), atomically.
fn write_velocity_vtk(
    path: &std::path::Path,
    scene: &crate::smoke::sim::scene::Scene,
    n: usize,
    vel: &[crate::geom::V3],
    frame: i64,
    time: Real,
) -> Result<()> {
    let d = grid_dims(scene, n);
    let (lo, _) = scene.bounds();
    let h = 1.0 / n as Real;
    let z0 = if scene.dimension == 2 { 0.0 } else { lo[2] };
    let total = d[0] * d[1] * d[2];
    crate::io::atomic::write_atomic(path, |w| {
        write!(
            w,
            "# vtk DataFile Version 3.0\niterfx smoke velocity frame {frame} t={}\nBINARY\nDATASET STRUCTURED_POINTS\nDIMENSIONS {} {} {}\nORIGIN {} {} {}\nSPACING {h} {h} {h}\nPOINT_DATA {total}\nVECTORS velocity float\n",
            time, d[0], d[1], d[2], lo[0], lo[1], z0
        )?;
        let mut buf = Vec::with_capacity(12 * total.min(1 << 16));
        for v in vel {
            for a in 0..3 {
                buf.extend_from_slice(&(v[a] as f32).to_be_bytes());
            }
            if buf.len() >= 1 << 20 {
                w.write_all(&buf)?;
                buf.clear();
            }
        }
        w.write_all(&buf)?;
        w.write_all(b"\n")
    })?;
    Ok(())
}

/// Particle density seen along −z (orthographic, x right, y up), bilinear splats,
/// `size` pixels on the long side; gray = 1 − exp(−density / mean occupied density).
pub fn preview(sim: &crate::smoke::sim::Sim, size: usize) -> crate::raster::Image {
    use crate::raster::{Image, Plane};
    let (lo, hi) = sim.scene.bounds();
    let (ex, ey) = (hi[0] - lo[0], hi[1] - lo[1]);
    let s = size as Real / ex.max(ey);
    let w = ((ex * s).round() as usize).max(1);
    let h = ((ey * s).round() as usize).max(1);
    let mut pl = Plane::zeros(w, h);
    for x in &sim.particles.pos {
        let px = (x[0] - lo[0]) * s - 0.5;
        let py = (hi[1] - x[1]) * s - 0.5;
        let (i0, j0) = (px.floor(), py.floor());
        let (fx, fy) = (px - i0, py - j0);
        for (di, wx) in [(0, 1.0 - fx), (1, fx)] {
            for (dj, wy) in [(0, 1.0 - fy), (1, fy)] {
                let (i, j) = (i0 as i64 + di, j0 as i64 + dj);
                if i >= 0 && j >= 0 && (i as usize) < w && (j as usize) < h {
                    *pl.at_mut(i as usize, j as usize) += wx * wy;
                }
            }
        }
    }
    // Soft falloff: each particle becomes a Gaussian of σ = 1/256 of the image (at least a
    // pixel), so sparse smoke reads as a volume and not as dots. The tone map below is
    // scale-free, so the blur's normalisation does not matter.
    let ones = Plane {
        width: w,
        height: h,
        data: vec![1.0; w * h],
    };
    let mut pl = crate::raster::weighted_blur(&pl, &ones, (size as Real / 256.0).max(1.0));
    let peak = pl.data.iter().copied().fold(0.0, Real::max);
    let occupied: Vec<Real> = pl
        .data
        .iter()
        .copied()
        .filter(|&v| v > 0.01 * peak)
        .collect();
    let scale = if occupied.is_empty() {
        1.0
    } else {
        occupied.iter().sum::<Real>() / occupied.len() as Real
    };
    for v in &mut pl.data {
        *v = 1.0 - (-*v / scale).exp();
    }
    Image::gray(pl)
}

#[cfg(test)]
mod sim_tests {
    use super::*;
    use crate::smoke::sim::mock::Mock;
    use crate::smoke::sim::scene::Scene;

    fn scene() -> Scene {
        let s = Scene::parse(
            r#"{"dimension": 2, "domain": {"min": [0, 0], "max": [2, 2]}, "dt": 0.05, "frames": 6,
                "layers": {"levels": 2}, "coverage": {"strategy": "particles"}, "forces": {"buoyancy": 0.01},
                "sources": [{"shape": "box", "min": [0.8, 0.2], "max": [1.2, 0.4], "rate": 300}]}"#,
            "t",
        )
        .unwrap();
        assert!(s.problems().is_empty());
        s
    }

    fn model(s: &Scene) -> Box<dyn crate::smoke::model::Model> {
        let (lo, hi) = s.bounds();
        Box::new(Mock::lattice(2, lo, hi, 2, 0.25))
    }

    /// The preview splats each particle with a soft falloff: one particle gives a round
    /// blob wider than the bilinear footprint, brightest at the particle and falling off
    /// monotonically along both axes; the empty scene is black.
    #[test]
    fn the_preview_splats_a_particle_as_a_soft_round_blob() {
        let s = scene();
        let mut sim = crate::smoke::sim::Sim::new(&s, model(&s), Vec::new()).unwrap();
        let empty = preview(&sim, 512);
        assert!(empty.channels[0].data.iter().all(|&v| v == 0.0));
        sim.particles.pos.push(crate::geom::V3::new(
            1.0 + 0.25 / 256.0,
            1.0 + 0.25 / 256.0,
            0.0,
        ));
        sim.particles.id.push(0);
        sim.particles.age.push(0.0);
        let img = preview(&sim, 512);
        let p = &img.channels[0];
        let lit = p.data.iter().filter(|&&v| v > 0.05).count();
        assert!(lit > 12, "{lit} pixels lit");
        let (cx, cy) = (256, 255);
        let peak = p.at(cx, cy);
        assert_eq!(peak, p.data.iter().copied().fold(0.0, Real::max));
        for d in 0..5 {
            assert!(p.at(cx + d, cy) >= p.at(cx + d + 1, cy));
            assert!(p.at(cx, cy - d) >= p.at(cx, cy - d - 1));
        }
        // Round: the same value a distance r away along x and along y, within the bilinear
        // sub-pixel offset.
        assert!((p.at(cx + 3, cy) - p.at(cx, cy - 3)).abs() < 0.1 * peak);
    }

    fn outs(dir: &std::path::Path, args: &[&str]) -> (Outputs, RunConfig) {
        let mut a = SimArgs {
            output: Some(dir.to_path_buf()),
            ..Default::default()
        };
        for w in args.windows(2) {
            match w[0] {
                "--frames" => a.run.frames = Some(w[1].to_string()),
                "--checkpoint-every" => a.run.checkpoint_every = Some(w[1].parse().unwrap()),
                "--velocity-grid" => a.velocity_grid = Some(w[1].parse().unwrap()),
                "--vdb" => a.vdb = Some(Some(w[1].parse().unwrap())),
                _ => {}
            }
        }
        a.run.resume = args.contains(&"--resume");
        a.preview = args.contains(&"--preview");
        outputs(&a, &scene()).unwrap()
    }

    fn sim(dir: &std::path::Path, args: &[&str]) -> crate::pipeline::Report {
        let s = scene();
        let (o, c) = outs(dir, args);
        run_sim(&s, model(&s), vec![], &o, &c, vec![]).unwrap()
    }

    fn files(dir: &std::path::Path) -> Vec<(String, Vec<u8>)> {
        let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| {
                let n = p.file_name().unwrap().to_string_lossy().to_string();
                n.starts_with("particles_")
                    || n.starts_with("velocity_")
                    || n.starts_with("volume_")
                    || n.starts_with("preview_")
            })
            .map(|p| {
                (
                    p.file_name().unwrap().to_string_lossy().to_string(),
                    std::fs::read(&p).unwrap(),
                )
            })
            .collect();
        v.sort();
        v
    }

    #[test]
    fn resume_from_a_checkpoint_writes_the_same_bytes_and_outputs_are_well_formed() {
        let full = tempfile::tempdir().unwrap();
        let rep = sim(
            full.path(),
            &["--velocity-grid", "4", "--preview", "--vdb", "0.125"],
        );
        assert_eq!(rep.frames.len(), 6);
        let f_full = files(full.path());
        assert_eq!(f_full.len(), 24);

        // A run killed after frame 3 (checkpoint every 3), then resumed.
        let part = tempfile::tempdir().unwrap();
        sim(
            part.path(),
            &[
                "--frames",
                "1-3",
                "--checkpoint-every",
                "3",
                "--velocity-grid",
                "4",
                "--preview",
                "--vdb",
                "0.125",
            ],
        );
        let rep = sim(
            part.path(),
            &[
                "--resume",
                "--velocity-grid",
                "4",
                "--preview",
                "--vdb",
                "0.125",
            ],
        );
        // Resumed after frame 3: frames 4-6 simulated, 1-3 kept in the report.
        assert_eq!(rep.frames.len(), 6);
        assert_eq!(rep.run["started_after_frame"], 3);
        assert_eq!(files(part.path()), f_full);

        // PLY header and body size: 20 bytes per particle.
        let (name, ply) = &f_full[5];
        assert_eq!(name, "particles_0006.ply");
        let end = ply.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
        let head = std::str::from_utf8(&ply[..end]).unwrap();
        assert!(
            head.contains("property uint id\nproperty float age\n"),
            "{head}"
        );
        let n: usize = head
            .lines()
            .find_map(|l| l.strip_prefix("element vertex "))
            .unwrap()
            .parse()
            .unwrap();
        assert_eq!(n, 90);
        assert_eq!(ply.len() - end, 20 * n);
        // VTK: 9×9×1 points at 4 per unit over [0, 2]².
        let (_, vtk) = &f_full[17];
        let text = String::from_utf8_lossy(vtk);
        assert!(text.contains("DIMENSIONS 9 9 1\n") && text.contains("VECTORS velocity float\n"));
        let r: serde_json::Value =
            serde_json::from_slice(&std::fs::read(full.path().join("report.json")).unwrap())
                .unwrap();
        let f0 = &r["frames"][0];
        for k in [
            "buoyancy",
            "stretch",
            "boundary",
            "basis_advection",
            "energy",
            "particle_advection",
        ] {
            assert!(f0["times"][k].is_number(), "{k}");
        }
        assert!(f0["active_bases"].as_u64().unwrap() > 0);
        assert_eq!(f0["particles"], 15);
        // VDB: the two grids; a 2D slab touches at most 4 voxels per particle.
        let (name, vdb) = &f_full[23];
        assert_eq!(name, "volume_0006.vdb");
        assert_eq!(&vdb[..8], &0x5644_4220i64.to_le_bytes());
        let has = |s: &[u8]| vdb.windows(s.len()).any(|w| w == s);
        assert!(has(b"Tree_float_5_4_3") && has(b"Tree_vec3s_5_4_3") && has(b"fog volume"));
        let f5 = &r["frames"][5];
        let active = f5["vdb"]["active_voxels"].as_u64().unwrap();
        assert!(active > 0 && active <= 4 * 90, "{active}");
        assert_eq!(f5["vdb"]["voxel_size"], 0.125);
    }

    #[test]
    fn one_and_two_threads_write_the_same_frames() {
        let d1 = tempfile::tempdir().unwrap();
        let d2 = tempfile::tempdir().unwrap();
        for (d, t) in [(&d1, 1), (&d2, 2)] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap();
            pool.install(|| sim(d.path(), &["--velocity-grid", "4", "--vdb", "0.1"]));
        }
        assert_eq!(files(d1.path()), files(d2.path()));
    }
}
