//! `iterfx-bench upres`: speed and accuracy of the surface-turbulence pipeline (thesis ch. 2,
//! Table 2.1, §2.5) on the double_drop FLIP sequence.
//!
//! Everything runs [`Upres`] in memory (no file output; the frames are read once, before any
//! timing). Three measurements:
//!
//! 1. **Stages.** Seconds per frame by stage (means over the frames after the first) for the
//!    reference implementation's settings (`configs/upres-mantaflow.json`) and the paper
//!    defaults (density 20, 5 iterations), in rayon pools of 1 and 2 threads, with the surface
//!    point counts. Each configuration runs `repeats` times (interleaved); the fastest repeat
//!    (noise only adds time) and the median over repeats are reported.
//! 2. **Speed–accuracy.** One setting varied at a time around the paper defaults —
//!    maintenance iterations, Laplacian variant, density (λf) and the §2.5 representative
//!    neighbour subset (`max_neighbours`) — each against a reference run of the same density
//!    (and Laplacian) with 30 maintenance iterations per frame. The metrics need no point
//!    correspondence (see [`FrameMetrics`]).
//! 3. **Uniform grid vs kd-tree** ([`Grid`] vs [`KdTree`]) on real surface point sets: build
//!    and query time of the fixed-radius rows a frame needs (λc, λf, 2λf, deletion), and from
//!    them the neighbour-search time per frame with either structure. `Surface::maintain` is
//!    hard-wired to the grid, so the whole frame is not rerun on the kd-tree; the per-frame
//!    figure is the sum of the measured queries, not a measured frame.

use crate::common::pool;
use crate::common::{load_average, median, repo_path, MachineInfo};
use crate::plot::{LinePlot, Marker, Series, PALETTE};
pub use crate::upres_reference::ReferenceOptions;
use crate::upres_reference::{self, ReferenceReport};
use anyhow::{anyhow, Context};
use iterfx::geom::V3;
use iterfx::io::particles::{read_particles, ParticleFrame};
use iterfx::math::Real;
use iterfx::spatial::{Grid, KdTree};
use iterfx::upres::band::Band;
use iterfx::upres::ghost::{Mirror, Walls};
use iterfx::upres::laplacian::LaplacianKind;
use iterfx::upres::params::Params;
use iterfx::upres::sim::{FrameStats, Upres};
use rayon::prelude::*;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// λc of double_drop (the FLIP cell size, 1/32 of the unit box).
pub const LAMBDA_C: Real = 1.0 / 32.0;

/// The reference implementation's example settings (`configs/upres-mantaflow.json`).
const MANTAFLOW_JSON: &str = include_str!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../configs/upres-mantaflow.json"
));

/// The walls of double_drop and wall_splash (two solid cell layers of the 32³ grid).
const WALLS: [Real; 6] = [0.0625, 0.0625, 0.0625, 0.9375, 0.9375, 0.9375];

/// The reference implementation's settings (`configs/upres-mantaflow.json`), walls included.
pub(crate) fn mantaflow_params() -> anyhow::Result<Params> {
    let mut p: Params =
        serde_json::from_str(MANTAFLOW_JSON).context("configs/upres-mantaflow.json")?;
    p.walls.get_or_insert(WALLS);
    Ok(p)
}

/// The double_drop frames 4–11 in the repository (`tests/fixtures/upres/double_drop`, the
/// embedded default scene of `iterfx upres`); the full sequence (frames 0–…) is the shared
/// data set, passed with `--data`.
pub fn default_data_dir() -> PathBuf {
    repo_path("tests/fixtures/upres/double_drop")
}

/// The frames of [`default_data_dir`].
pub const DEFAULT_FRAMES: (i64, i64) = (4, 11);

/// Options of `iterfx-bench upres`.
#[derive(Clone, Debug)]
pub struct BenchOptions {
    /// Directory with `frame_0000.ply …` of double_drop.
    pub data_dir: PathBuf,
    /// Directory receiving the CSV, JSON and PNG files (created if missing).
    pub out_dir: PathBuf,
    /// Inclusive frame range of the speed–accuracy sweep and the neighbour test.
    pub frames: (i64, i64),
    /// Inclusive frame range of the stage table.
    pub stage_frames: (i64, i64),
    /// A seconds-long run for tests: frames 0–3, density 8 everywhere, short references.
    pub quick: bool,
    /// Repeats of each stage-table configuration and of each neighbour query.
    pub repeats: usize,
    /// The equal-quality comparison with the reference implementation's output.
    pub reference: ReferenceOptions,
}

impl Default for BenchOptions {
    fn default() -> Self {
        BenchOptions {
            data_dir: default_data_dir(),
            out_dir: PathBuf::from("bench_out"),
            frames: DEFAULT_FRAMES,
            stage_frames: DEFAULT_FRAMES,
            quick: false,
            repeats: 3,
            reference: ReferenceOptions::default(),
        }
    }
}

/// Everything the benchmark measured (also written as `upres_summary.json`).
#[derive(Clone, Debug, Serialize)]
pub struct BenchReport {
    pub machine: MachineInfo,
    pub config: BenchConfig,
    /// `/proc/loadavg` (1, 5, 15 minutes) at the start and the end: on a shared machine,
    /// a load above the core count means the timings include waiting for other processes.
    pub load_average_start: Option<[Real; 3]>,
    pub load_average_end: Option<[Real; 3]>,
    /// Reading the frames (before any timing).
    pub load_s: Real,
    pub stages: Vec<StageRow>,
    pub sweep: Vec<SweepRow>,
    pub neighbours: Vec<NeighbourRow>,
    /// Estimated neighbour-search seconds per frame with either structure.
    pub neighbour_frame: Vec<NeighbourFrame>,
    /// The reference settings against the reference implementation's surfaces.
    pub reference: ReferenceReport,
    pub observations: Vec<String>,
    pub files: Vec<PathBuf>,
    pub total_s: Real,
}

#[derive(Clone, Debug, Serialize)]
pub struct BenchConfig {
    pub data_dir: PathBuf,
    pub quick: bool,
    pub repeats: usize,
    pub frames: (i64, i64),
    pub stage_frames: (i64, i64),
    pub lambda_c: Real,
    pub walls: [Real; 6],
    /// Maintenance iterations per frame of the reference runs.
    pub reference_iterations: usize,
    /// The sweep's base setting (the paper defaults, or density 8 with `quick`).
    pub base: Params,
    pub mantaflow: Params,
    pub sweep_threads: usize,
}

/// Stage means of one configuration (one repeat).
#[derive(Clone, Debug, Serialize)]
pub struct StageRow {
    /// `mantaflow` or `paper`.
    pub setting: String,
    pub threads: usize,
    pub repeat: usize,
    pub density: Real,
    pub iterations: usize,
    /// Means over the frames after the first (seconds per frame).
    pub advection_s: Real,
    pub regularisation_s: Real,
    /// Band eval + projection, normals, normal step, tangent step, deletion, insertion.
    pub regularisation_stages_s: [Real; 6],
    pub curvature_s: Real,
    pub laplacian_s: Real,
    pub wave_s: Real,
    /// Wall time of `Upres::step` minus the stages above.
    pub other_s: Real,
    /// Mean wall time of `Upres::step`.
    pub total_s: Real,
    /// Median over the frames of that wall time.
    pub total_median_s: Real,
    /// Process CPU seconds (all threads) per frame over the same frames: less sensitive
    /// to other processes on a shared machine than the wall time (10 ms resolution over the
    /// whole run; snapshots are off in stage runs, so this is the solver's work).
    pub cpu_s: Real,
    /// The first frame (initialisation + `init_iterations` maintenance iterations).
    pub init_s: Real,
    pub points_min: usize,
    pub points_max: usize,
    pub points_mean: Real,
    pub wave_substeps: usize,
}

/// Accuracy of one run against its reference, means over the frames after the first.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct FrameMetrics {
    /// Symmetric point-to-plane distance (run → reference and reference → run pooled): the
    /// distance from a point to the tangent plane of the nearest point of the other surface,
    /// in units of λf; mean and 95th percentile.
    pub dist_mean_lf: Real,
    pub dist_p95_lf: Real,
    /// Plain nearest-point distance run → reference (includes the sampling offset, ≈ 0.3λf
    /// even for the same surface sampled differently), mean, in λf.
    pub point_dist_mean_lf: Real,
    /// Symmetric point-to-plane distance to the finest reference (highest density, same
    /// iterations as the references), mean, in units of λc: the absolute surface error.
    pub finest_dist_mean_lc: Real,
    /// Band level φ of the points (Eqs. 2.5–2.7): mean and RMS of 1 − φ (0 at the outer
    /// sphere R = λc, 1 at the inner sphere).
    pub level_mean: Real,
    pub level_rms_from_1: Real,
    /// Nearest-neighbour spacing: mean (in λf) and coefficient of variation (std / mean).
    pub spacing_mean_lf: Real,
    pub spacing_cv: Real,
    /// RMS of the displayed wave height (|displaced − undisplaced|) over all points of the
    /// frames after the first, in λf; and the reference's.
    pub wave_rms_lf: Real,
    pub wave_rms_ref_lf: Real,
    /// `wave_rms_lf / wave_rms_ref_lf`.
    pub wave_rms_ratio: Real,
    /// RMS of (wave − wave of the nearest reference point), pooled like the above, in λf,
    /// and over the reference's RMS.
    pub wave_diff_rms_lf: Real,
    pub wave_diff_rel: Real,
    /// Point count over the reference's.
    pub points_ratio: Real,
}

#[derive(Clone, Debug, Serialize)]
pub struct SweepRow {
    /// `reference`, `iterations`, `laplacian`, `density` or `max_neighbours`.
    pub axis: String,
    pub label: String,
    pub iterations: usize,
    pub laplacian: LaplacianKind,
    pub density: Real,
    pub lambda_f: Real,
    pub max_neighbours: Option<usize>,
    /// Mean wall seconds of `Upres::step` over the frames after the first.
    pub seconds_per_frame: Real,
    pub seconds_median: Real,
    pub maintenance_s: Real,
    pub laplacian_s: Real,
    pub points_mean: Real,
    pub metrics: FrameMetrics,
    /// The same wave metrics against the affine reference (Laplacian rows; otherwise equal
    /// to `metrics`).
    pub wave_diff_rel_vs_affine: Real,
    pub wave_rms_ratio_vs_affine: Real,
}

/// One fixed-radius query workload on one structure.
#[derive(Clone, Debug, Serialize)]
pub struct NeighbourRow {
    /// Which surface (`paper` density 20 or `mantaflow` density 12, last sweep frame).
    pub surface: String,
    pub points: usize,
    /// Query name (`normals λc`, `laplacian 2λf`, …) and radius.
    pub query: String,
    pub radius: Real,
    pub radius_rel_lambda_f: Real,
    /// `grid` or `kdtree`.
    pub structure: String,
    pub threads: usize,
    /// Fastest and median build times.
    pub build_s: Real,
    pub build_median_s: Real,
    /// Fastest and median times of all rows (every point, sorted by index, self excluded).
    pub query_s: Real,
    pub query_median_s: Real,
    pub neighbours_per_point: Real,
    /// Grid rows and tree rows are identical (checked on every run).
    pub identical: bool,
}

/// Neighbour-search time of one frame, estimated from the rows above.
#[derive(Clone, Debug, Serialize)]
pub struct NeighbourFrame {
    pub surface: String,
    pub threads: usize,
    pub iterations: usize,
    pub grid_s: Real,
    pub kdtree_s: Real,
    /// The measured mean frame time of that setting (stage table), for scale.
    pub frame_s: Option<Real>,
}

/// A surface at the end of one frame.
#[derive(Clone, Debug, Default)]
pub(crate) struct Snap {
    pub(crate) pos: Vec<V3>,
    normal: Vec<V3>,
    wave: Vec<Real>,
}

/// A run: per-frame statistics, wall times and surfaces.
pub(crate) struct Run {
    pub(crate) stats: Vec<FrameStats>,
    pub(crate) wall: Vec<Real>,
    pub(crate) snaps: Vec<Snap>,
    /// Process CPU seconds (all threads) over the frames after the first.
    pub(crate) cpu_later: Option<Real>,
}

/// CPU seconds (user + system, all threads) of this process so far, from
/// `/proc/self/stat` (Linux; 100 ticks per second).
pub fn process_cpu_s() -> Option<Real> {
    let s = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    Some(ticks as Real / 100.0)
}

fn walls_of(p: &Params) -> Walls {
    let w = p.walls.unwrap_or(WALLS);
    Walls {
        min: [w[0], w[1], w[2]],
        max: [w[3], w[4], w[5]],
    }
}

pub(crate) fn run_sequence(
    p: &Params,
    frames: &[ParticleFrame],
    keep: bool,
) -> anyhow::Result<Run> {
    let walls = walls_of(p);
    let bounds: Vec<&dyn Mirror> = vec![&walls];
    let mut sim = Upres::new(p, LAMBDA_C);
    let mut run = Run {
        stats: Vec::new(),
        wall: Vec::new(),
        snaps: Vec::new(),
        cpu_later: None,
    };
    let mut cpu0 = None;
    for (k, f) in frames.iter().enumerate() {
        if k == 1 {
            cpu0 = process_cpu_s();
        }
        let t = Instant::now();
        let st = sim
            .step(f, &bounds)
            .map_err(|e| anyhow!("frame {k} of the run: {e}"))?;
        run.wall.push(t.elapsed().as_secs_f64());
        run.stats.push(st);
        if keep {
            run.snaps.push(Snap {
                pos: sim.surface.pos.clone(),
                normal: sim.surface.normal.clone(),
                wave: sim.wave().to_vec(),
            });
        }
    }
    if let (Some(a), Some(b)) = (cpu0, process_cpu_s()) {
        run.cpu_later = Some(b - a);
    }
    Ok(run)
}

fn mean(v: &[Real]) -> Real {
    let v: Vec<Real> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        Real::NAN
    } else {
        v.iter().sum::<Real>() / v.len() as Real
    }
}

fn rms(v: &[Real]) -> Real {
    if v.is_empty() {
        return Real::NAN;
    }
    (v.iter().map(|x| x * x).sum::<Real>() / v.len() as Real).sqrt()
}

fn percentile(v: &[Real], q: Real) -> Real {
    if v.is_empty() {
        return Real::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    let k = ((q * s.len() as Real).ceil() as usize).clamp(1, s.len()) - 1;
    s[k]
}

fn stage_row(setting: &str, threads: usize, repeat: usize, p: &Params, run: &Run) -> StageRow {
    let later = &run.stats[1.min(run.stats.len())..];
    let m = |f: &dyn Fn(&FrameStats) -> Real| mean(&later.iter().map(f).collect::<Vec<_>>());
    let mut sub = [0.0; 6];
    for (k, s) in sub.iter_mut().enumerate() {
        *s = m(&|st| st.regularisation_stages_s[k]);
    }
    let wall_later = &run.wall[1.min(run.wall.len())..];
    let total = mean(wall_later);
    let advection_s = m(&|s| s.advection_s);
    let regularisation_s = m(&|s| s.regularisation_s);
    let curvature_s = m(&|s| s.curvature_s);
    let laplacian_s = m(&|s| s.laplacian_s);
    let wave_s = m(&|s| s.wave_s);
    let pts: Vec<usize> = run.stats.iter().map(|s| s.surface_points).collect();
    StageRow {
        setting: setting.to_string(),
        threads,
        repeat,
        density: p.density,
        iterations: p.iterations,
        advection_s,
        regularisation_s,
        regularisation_stages_s: sub,
        curvature_s,
        laplacian_s,
        wave_s,
        other_s: total - advection_s - regularisation_s - curvature_s - laplacian_s - wave_s,
        total_s: total,
        total_median_s: median(wall_later),
        cpu_s: run
            .cpu_later
            .map_or(Real::NAN, |c| c / wall_later.len().max(1) as Real),
        init_s: run.wall.first().copied().unwrap_or(Real::NAN),
        points_min: pts.iter().copied().min().unwrap_or(0),
        points_max: pts.iter().copied().max().unwrap_or(0),
        points_mean: pts.iter().sum::<usize>() as Real / pts.len().max(1) as Real,
        wave_substeps: run.stats.last().map_or(0, |s| s.wave_substeps),
    }
}

/// A reference surface with a grid for nearest-point queries.
struct Indexed<'a> {
    snap: &'a Snap,
    grid: Grid,
}

impl<'a> Indexed<'a> {
    fn new(snap: &'a Snap, cell: Real) -> Self {
        Indexed {
            grid: Grid::build(&snap.pos, cell),
            snap,
        }
    }
}

/// Point-to-plane distances from every point of `a` to the surface `b`, and the plain
/// nearest-point distances; points with nothing within `r_max` count as `r_max`.
fn to_surface(a: &[V3], b: &Indexed, r_max: Real) -> (Vec<Real>, Vec<Real>, Vec<Option<usize>>) {
    let res: Vec<(Real, Real, Option<usize>)> = a
        .par_iter()
        .map(|&x| match b.grid.nearest(x, None, r_max) {
            Some((j, d)) => (
                (x - b.snap.pos[j]).dot(b.snap.normal[j]).abs().min(d),
                d,
                Some(j),
            ),
            None => (r_max, r_max, None),
        })
        .collect();
    let plane = res.iter().map(|r| r.0).collect();
    let point = res.iter().map(|r| r.1).collect();
    let near = res.iter().map(|r| r.2).collect();
    (plane, point, near)
}

/// Symmetric point-to-plane distances between two surfaces (pooled).
fn symmetric(a: &Indexed, b: &Indexed, r_max: Real) -> Vec<Real> {
    let (mut ab, _, _) = to_surface(&a.snap.pos, b, r_max);
    let (ba, _, _) = to_surface(&b.snap.pos, a, r_max);
    ab.extend(ba);
    ab
}

/// Per-frame accuracy of `run` against `reference` (and wave metrics against `waves_ref`).
struct Compare<'a> {
    band: &'a Band,
    lambda_f: Real,
    lambda_c: Real,
}

#[derive(Default)]
struct PerFrame {
    dist_mean: Real,
    dist_p95: Real,
    point_dist: Real,
    finest: Real,
    level_mean: Real,
    level_rms: Real,
    spacing_mean: Real,
    spacing_cv: Real,
    waves: WaveSums,
    points_ratio: Real,
}

/// Sums of squares of the wave heights (pooled over frames, then turned into RMS values).
#[derive(Clone, Copy, Default)]
struct WaveSums {
    run: (Real, usize),
    reference: (Real, usize),
    diff: (Real, usize),
}

impl WaveSums {
    fn add(&mut self, o: WaveSums) {
        for (a, b) in [
            (&mut self.run, o.run),
            (&mut self.reference, o.reference),
            (&mut self.diff, o.diff),
        ] {
            a.0 += b.0;
            a.1 += b.1;
        }
    }

    fn rms(s: (Real, usize)) -> Real {
        if s.1 == 0 {
            Real::NAN
        } else {
            (s.0 / s.1 as Real).sqrt()
        }
    }

    /// (run RMS, reference RMS, difference RMS).
    fn values(&self) -> (Real, Real, Real) {
        (
            Self::rms(self.run),
            Self::rms(self.reference),
            Self::rms(self.diff),
        )
    }
}

impl Compare<'_> {
    fn frame(&self, run: &Snap, reference: &Indexed, finest: &Indexed) -> PerFrame {
        let lf = self.lambda_f;
        let r_max = 2.0 * self.lambda_c;
        let own = Indexed::new(run, lf);
        let sym = symmetric(&own, reference, r_max);
        let (_, point, _) = to_surface(&run.pos, reference, r_max);
        let fin = symmetric(&own, finest, r_max);
        let levels: Vec<Real> = run.pos.par_iter().map(|&x| self.band.level(x)).collect();
        let spacing: Vec<Real> = (0..run.pos.len())
            .into_par_iter()
            .filter_map(|i| own.grid.nearest(run.pos[i], Some(i), 4.0 * lf).map(|x| x.1))
            .collect();
        let sp_mean = mean(&spacing);
        let sp_std = (spacing
            .iter()
            .map(|d| (d - sp_mean) * (d - sp_mean))
            .sum::<Real>()
            / spacing.len().max(1) as Real)
            .sqrt();
        let waves = self.waves(run, reference);
        PerFrame {
            dist_mean: mean(&sym) / lf,
            dist_p95: percentile(&sym, 0.95) / lf,
            point_dist: mean(&point) / lf,
            finest: mean(&fin) / self.lambda_c,
            level_mean: mean(&levels),
            level_rms: rms(&levels.iter().map(|l| 1.0 - l).collect::<Vec<_>>()),
            spacing_mean: sp_mean / lf,
            spacing_cv: sp_std / sp_mean,
            waves,
            points_ratio: run.pos.len() as Real / reference.snap.pos.len().max(1) as Real,
        }
    }

    /// Sums of squares of the run's and the reference's waves and of the nearest-point
    /// wave difference.
    fn waves(&self, run: &Snap, reference: &Indexed) -> WaveSums {
        let (_, _, near) = to_surface(&run.pos, reference, 2.0 * self.lambda_c);
        let diff: Vec<Real> = near
            .iter()
            .zip(&run.wave)
            .filter_map(|(j, w)| j.map(|j| w - reference.snap.wave[j]))
            .collect();
        let sq = |v: &[Real]| (v.iter().map(|x| x * x).sum::<Real>(), v.len());
        WaveSums {
            run: sq(&run.wave),
            reference: sq(&reference.snap.wave),
            diff: sq(&diff),
        }
    }
}

fn average(frames: &[PerFrame], lambda_f: Real) -> FrameMetrics {
    let m = |f: &dyn Fn(&PerFrame) -> Real| mean(&frames.iter().map(f).collect::<Vec<_>>());
    let mut w = WaveSums::default();
    for f in frames {
        w.add(f.waves);
    }
    let (run, reference, diff) = w.values();
    FrameMetrics {
        dist_mean_lf: m(&|f| f.dist_mean),
        dist_p95_lf: m(&|f| f.dist_p95),
        point_dist_mean_lf: m(&|f| f.point_dist),
        finest_dist_mean_lc: m(&|f| f.finest),
        level_mean: m(&|f| f.level_mean),
        level_rms_from_1: m(&|f| f.level_rms),
        spacing_mean_lf: m(&|f| f.spacing_mean),
        spacing_cv: m(&|f| f.spacing_cv),
        wave_rms_lf: run / lambda_f,
        wave_rms_ref_lf: reference / lambda_f,
        wave_rms_ratio: run / reference,
        wave_diff_rms_lf: diff / lambda_f,
        wave_diff_rel: diff / reference,
        points_ratio: m(&|f| f.points_ratio),
    }
}

/// Bands of every frame of the sweep (for the level metric).
fn bands(p: &Params, frames: &[ParticleFrame]) -> Vec<Band> {
    let l = p.lengths(LAMBDA_C);
    frames
        .iter()
        .map(|f| {
            let pts: Vec<V3> = f.positions.iter().map(|&q| V3(q)).collect();
            Band::new(&pts, p.band(&l))
        })
        .collect()
}

struct Variant {
    axis: &'static str,
    label: String,
    params: Params,
}

/// Metrics of `run` against `reference` (and the waves against `affine`), frames ≥ 1.
fn evaluate(
    p: &Params,
    run: &Run,
    reference: &Run,
    affine: &Run,
    finest: &Run,
    bands: &[Band],
) -> (FrameMetrics, Real, Real) {
    let l = p.lengths(LAMBDA_C);
    let cmp = Compare {
        band: &bands[0],
        lambda_f: l.lambda_f,
        lambda_c: LAMBDA_C,
    };
    let mut per = Vec::new();
    let mut vs_affine = WaveSums::default();
    for k in 1..run.snaps.len() {
        let cmp = Compare {
            band: &bands[k],
            ..cmp
        };
        let r = Indexed::new(&reference.snaps[k], l.lambda_f);
        let fin = Indexed::new(&finest.snaps[k], l.lambda_f);
        per.push(cmp.frame(&run.snaps[k], &r, &fin));
        let a = Indexed::new(&affine.snaps[k], l.lambda_f);
        vs_affine.add(cmp.waves(&run.snaps[k], &a));
    }
    let (w_run, w_ref, w_diff) = vs_affine.values();
    (average(&per, l.lambda_f), w_run / w_ref, w_diff / w_ref)
}

fn sweep_row(v: &Variant, run: &Run, metrics: FrameMetrics, affine: (Real, Real)) -> SweepRow {
    let later = 1.min(run.wall.len());
    let l = v.params.lengths(LAMBDA_C);
    let pts: Vec<Real> = run.stats[later..]
        .iter()
        .map(|s| s.surface_points as Real)
        .collect();
    SweepRow {
        axis: v.axis.to_string(),
        label: v.label.clone(),
        iterations: v.params.iterations,
        laplacian: v.params.laplacian,
        density: v.params.density,
        lambda_f: l.lambda_f,
        max_neighbours: v.params.max_neighbours,
        seconds_per_frame: mean(&run.wall[later..]),
        seconds_median: median(&run.wall[later..]),
        maintenance_s: mean(
            &run.stats[later..]
                .iter()
                .map(|s| s.advection_s + s.regularisation_s)
                .collect::<Vec<_>>(),
        ),
        laplacian_s: mean(
            &run.stats[later..]
                .iter()
                .map(|s| s.laplacian_s)
                .collect::<Vec<_>>(),
        ),
        points_mean: mean(&pts),
        metrics,
        wave_rms_ratio_vs_affine: affine.0,
        wave_diff_rel_vs_affine: affine.1,
    }
}

fn laplacian_name(k: LaplacianKind) -> &'static str {
    match k {
        LaplacianKind::Affine => "affine",
        LaplacianKind::Quadratic => "quadratic",
        LaplacianKind::LaplaceBeltrami => "laplace-beltrami",
    }
}

/// Times `f` `repeats` times: (fastest, median).
fn time_it<T>(repeats: usize, mut f: impl FnMut() -> T) -> (Real, Real, T) {
    let mut t = Vec::new();
    let mut last = None;
    for _ in 0..repeats.max(1) {
        let t0 = Instant::now();
        let v = f();
        t.push(t0.elapsed().as_secs_f64());
        last = Some(v);
    }
    let fastest = t.iter().copied().fold(Real::INFINITY, Real::min);
    (fastest, median(&t), last.expect("one repeat"))
}

/// Rows of every point (self excluded, sorted by index) as `(index, d²)` lists.
type Rows = Vec<Vec<(u32, Real)>>;

fn grid_rows(g: &Grid, r: Real) -> Rows {
    g.points()
        .par_iter()
        .enumerate()
        .map(|(i, &p)| {
            let mut row = Vec::new();
            g.for_each_within(p, r, |j, d2| {
                if j != i {
                    row.push((j as u32, d2));
                }
            });
            row.sort_unstable_by_key(|e| e.0);
            row
        })
        .collect()
}

fn tree_rows(t: &KdTree, r: Real) -> Rows {
    t.points()
        .par_iter()
        .enumerate()
        .map_init(Vec::new, |scratch, (i, &p)| {
            let mut row = Vec::new();
            t.for_each_within_sorted(p, r, scratch, |j, d2| {
                if j != i {
                    row.push((j as u32, d2));
                }
            });
            row
        })
        .collect()
}

/// The fixed-radius queries of one frame (radius, name, count per maintenance iteration,
/// count per frame outside the iterations).
fn frame_queries(p: &Params) -> Vec<(String, Real, usize, usize)> {
    let l = p.lengths(LAMBDA_C);
    vec![
        (
            format!("normals {}λc", p.normal_radius),
            p.normal_radius * LAMBDA_C,
            1,
            2, // the final normals and the curvature rows (radius λc) after the iterations
        ),
        (
            format!("tangent {}λf", p.tangent_radius),
            p.tangent_radius * l.lambda_f,
            1,
            0,
        ),
        (
            format!("deletion {}λf", p.delete_distance),
            p.delete_distance * l.lambda_f,
            1,
            0,
        ),
        ("insertion 1λf".to_string(), l.lambda_f, 1, 0),
        (
            format!("laplacian {}λf", p.laplacian_radius),
            p.laplacian_radius * l.lambda_f,
            0,
            1,
        ),
    ]
}

fn neighbour_bench(
    name: &str,
    p: &Params,
    pts: &[V3],
    pools: &[(usize, rayon::ThreadPool)],
    repeats: usize,
    out: &mut Vec<NeighbourRow>,
    frame: &mut Vec<NeighbourFrame>,
) {
    let l = p.lengths(LAMBDA_C);
    let queries = frame_queries(p);
    for (threads, pool) in pools {
        let mut est = (0.0, 0.0);
        for (q, r, per_it, per_frame) in &queries {
            let (gb, gbm, grid) = pool.install(|| time_it(repeats, || Grid::build(pts, *r)));
            let (gq, gqm, g_rows) = pool.install(|| time_it(repeats, || grid_rows(&grid, *r)));
            let (tb, tbm, tree) = pool.install(|| time_it(repeats, || KdTree::build(pts)));
            let (tq, tqm, t_rows) = pool.install(|| time_it(repeats, || tree_rows(&tree, *r)));
            let identical = g_rows == t_rows;
            let nb = g_rows.iter().map(Vec::len).sum::<usize>() as Real / pts.len().max(1) as Real;
            let n = (per_it * p.iterations + per_frame) as Real;
            est.0 += n * (gb + gq);
            est.1 += n * (tb + tq);
            for (structure, b, bm, qt, qm) in
                [("grid", gb, gbm, gq, gqm), ("kdtree", tb, tbm, tq, tqm)]
            {
                out.push(NeighbourRow {
                    surface: name.to_string(),
                    points: pts.len(),
                    query: q.clone(),
                    radius: *r,
                    radius_rel_lambda_f: r / l.lambda_f,
                    structure: structure.to_string(),
                    threads: *threads,
                    build_s: b,
                    build_median_s: bm,
                    query_s: qt,
                    query_median_s: qm,
                    neighbours_per_point: nb,
                    identical,
                });
            }
        }
        frame.push(NeighbourFrame {
            surface: name.to_string(),
            threads: *threads,
            iterations: p.iterations,
            grid_s: est.0,
            kdtree_s: est.1,
            frame_s: None,
        });
    }
}

pub(crate) fn load_frames(dir: &Path, range: (i64, i64)) -> anyhow::Result<Vec<ParticleFrame>> {
    if !dir.is_dir() {
        return Err(anyhow!(
            "particle frames not found at {} (frame_0000.ply …); pass --data DIR",
            dir.display()
        ));
    }
    (range.0..=range.1)
        .map(|f| {
            let path = dir.join(format!("frame_{f:04}.ply"));
            read_particles(&path).map_err(|e| anyhow!("frame {f} ({}): {e}", path.display()))
        })
        .collect()
}

/// Runs the benchmark and writes `upres_*.csv`, `upres_summary.json` and the plots.
pub fn run(opts: &BenchOptions) -> anyhow::Result<BenchReport> {
    let t_start = Instant::now();
    let machine = MachineInfo::collect();
    let load_average_start = load_average();
    let quick = opts.quick;
    let (frames_sweep, frames_stage) = if quick {
        let f0 = opts.frames.0;
        ((f0, f0 + 3), (f0, f0 + 2))
    } else {
        (opts.frames, opts.stage_frames)
    };
    let repeats = if quick { 1 } else { opts.repeats.max(1) };
    let ref_iterations = if quick { 8 } else { 30 };
    if frames_sweep.1 - frames_sweep.0 < 1 || frames_stage.1 - frames_stage.0 < 1 {
        return Err(anyhow!(
            "frame ranges need at least two frames (the first is initialisation)"
        ));
    }
    let lo = frames_sweep.0.min(frames_stage.0);
    let hi = frames_sweep.1.max(frames_stage.1);
    let t_load = Instant::now();
    let all = load_frames(&opts.data_dir, (lo, hi))?;
    let load_s = t_load.elapsed().as_secs_f64();
    let slice = |r: (i64, i64)| &all[(r.0 - lo) as usize..=(r.1 - lo) as usize];
    let sweep_frames = slice(frames_sweep);
    let stage_frames = slice(frames_stage);

    let walls = WALLS;
    let mut mantaflow = mantaflow_params()?;
    let mut paper = Params {
        walls: Some(walls),
        ..Params::default()
    };
    if quick {
        for p in [&mut mantaflow, &mut paper] {
            p.density = 8.0;
            p.init_iterations = 5;
        }
    }
    let avail = std::thread::available_parallelism().map_or(2, |n| n.get());
    let mut pools = vec![(1usize, pool(1)?)];
    if avail >= 2 {
        pools.push((2, pool(2)?));
    }
    let sweep_threads = pools.last().expect("a pool").0;

    // 1. Stage table, repeats interleaved so that slow phases of the machine spread out.
    let mut stages = Vec::new();
    for rep in 0..repeats {
        for (name, p) in [("mantaflow", &mantaflow), ("paper", &paper)] {
            for (threads, pool) in pools.iter().rev() {
                let run = pool.install(|| run_sequence(p, stage_frames, false))?;
                let row = stage_row(name, *threads, rep, p, &run);
                log::info!(
                    "stages {name} {threads} thread(s) repeat {rep}: {:.3} s/frame, {:.0} points",
                    row.total_s,
                    row.points_mean
                );
                stages.push(row);
            }
        }
    }

    // 2. Equal quality against the reference implementation, and the speed there.
    let sweep_pool = &pools.last().expect("a pool").1;
    let reference = upres_reference::run(&opts.reference, repeats, sweep_pool)?;
    log::info!(
        "against the reference: equal quality {}, {:.4} s/frame",
        reference.equal_quality,
        reference.median_s
    );

    // 3. Speed–accuracy sweep around the paper defaults.
    let (iterations, densities, caps): (Vec<usize>, Vec<Real>, Vec<usize>) = if quick {
        (vec![1, 3], vec![6.0, 8.0], vec![8])
    } else {
        (
            vec![1, 2, 3, 5, 7, 10],
            vec![8.0, 12.0, 16.0, 20.0],
            vec![32, 16, 8],
        )
    };
    let base = paper.clone();
    let kinds = [
        LaplacianKind::Affine,
        LaplacianKind::Quadratic,
        LaplacianKind::LaplaceBeltrami,
    ];
    let finest_density = densities.iter().copied().fold(base.density, Real::max);
    let reference_of = |p: &Params| Params {
        iterations: ref_iterations,
        max_neighbours: None,
        ..p.clone()
    };
    // References: every density (affine) and every Laplacian at the base density.
    let mut refs: Vec<(Params, Run)> = Vec::new();
    let mut ref_params: Vec<Params> = densities
        .iter()
        .map(|&d| {
            reference_of(&Params {
                density: d,
                ..base.clone()
            })
        })
        .collect();
    if !densities.contains(&base.density) {
        ref_params.push(reference_of(&base));
    }
    for &k in &kinds[1..] {
        ref_params.push(reference_of(&Params {
            laplacian: k,
            ..base.clone()
        }));
    }
    for p in ref_params {
        let t = Instant::now();
        let run = sweep_pool.install(|| run_sequence(&p, sweep_frames, true))?;
        log::info!(
            "reference density {} {}: {:.1} s",
            p.density,
            laplacian_name(p.laplacian),
            t.elapsed().as_secs_f64()
        );
        refs.push((p, run));
    }
    let find_ref = |density: Real, k: LaplacianKind| -> &Run {
        &refs
            .iter()
            .find(|(p, _)| p.density == density && p.laplacian == k)
            .expect("reference run")
            .1
    };
    let finest = find_ref(finest_density, LaplacianKind::Affine);
    let mut variants = Vec::new();
    for &n in &iterations {
        variants.push(Variant {
            axis: "iterations",
            label: format!("{n} it."),
            params: Params {
                iterations: n,
                ..base.clone()
            },
        });
    }
    for &k in &kinds {
        variants.push(Variant {
            axis: "laplacian",
            label: laplacian_name(k).to_string(),
            params: Params {
                laplacian: k,
                ..base.clone()
            },
        });
    }
    for &d in &densities {
        variants.push(Variant {
            axis: "density",
            label: format!("density {d}"),
            params: Params {
                density: d,
                ..base.clone()
            },
        });
    }
    for &c in &caps {
        variants.push(Variant {
            axis: "max_neighbours",
            label: format!("max {c} neighbours"),
            params: Params {
                max_neighbours: Some(c),
                ..base.clone()
            },
        });
    }
    // Runs shared between axes (the base setting appears on several) are run once. The
    // band depends on λc and the band parameters only, the same for every variant.
    let band_of_frames = bands(&base, sweep_frames);
    let mut cache: Vec<(Params, Run)> = Vec::new();
    let mut sweep = Vec::new();
    for v in &variants {
        let idx = match cache.iter().position(|(p, _)| *p == v.params) {
            Some(i) => i,
            None => {
                let t = Instant::now();
                let run = sweep_pool.install(|| run_sequence(&v.params, sweep_frames, true))?;
                log::info!(
                    "sweep {} {}: {:.1} s",
                    v.axis,
                    v.label,
                    t.elapsed().as_secs_f64()
                );
                cache.push((v.params.clone(), run));
                cache.len() - 1
            }
        };
        let run = &cache[idx].1;
        let reference = find_ref(v.params.density, v.params.laplacian);
        let affine = find_ref(v.params.density, LaplacianKind::Affine);
        let (m, ra, da) = sweep_pool
            .install(|| evaluate(&v.params, run, reference, affine, finest, &band_of_frames));
        sweep.push(sweep_row(v, run, m, (ra, da)));
    }
    // The references themselves (their time, and their distance to the finest one).
    for (p, run) in &refs {
        let affine = find_ref(p.density, LaplacianKind::Affine);
        let (m, ra, da) =
            sweep_pool.install(|| evaluate(p, run, run, affine, finest, &band_of_frames));
        let v = Variant {
            axis: "reference",
            label: format!(
                "reference {} it., density {}, {}",
                p.iterations,
                p.density,
                laplacian_name(p.laplacian)
            ),
            params: p.clone(),
        };
        sweep.push(sweep_row(&v, run, m, (ra, da)));
    }

    // 4. Grid vs kd-tree on the last sweep frame's surfaces.
    let mut neighbours = Vec::new();
    let mut neighbour_frame = Vec::new();
    let base_run = &cache.iter().find(|(p, _)| *p == base).expect("base run").1;
    let last = base_run
        .snaps
        .last()
        .map(|s| s.pos.clone())
        .unwrap_or_default();
    neighbour_bench(
        "paper",
        &base,
        &last,
        &pools,
        repeats.max(3),
        &mut neighbours,
        &mut neighbour_frame,
    );
    let manta_run = sweep_pool.install(|| run_sequence(&mantaflow, sweep_frames, true))?;
    let last = manta_run
        .snaps
        .last()
        .map(|s| s.pos.clone())
        .unwrap_or_default();
    neighbour_bench(
        "mantaflow",
        &mantaflow,
        &last,
        &pools,
        repeats.max(3),
        &mut neighbours,
        &mut neighbour_frame,
    );
    for nf in &mut neighbour_frame {
        nf.frame_s = fastest_stage(&stages, &nf.surface, nf.threads).map(|r| r.total_s);
    }

    let config = BenchConfig {
        data_dir: opts.data_dir.clone(),
        quick,
        repeats,
        frames: frames_sweep,
        stage_frames: frames_stage,
        lambda_c: LAMBDA_C,
        walls,
        reference_iterations: ref_iterations,
        base,
        mantaflow,
        sweep_threads,
    };
    let mut report = BenchReport {
        machine,
        config,
        load_average_start,
        load_average_end: load_average(),
        load_s,
        stages,
        sweep,
        neighbours,
        neighbour_frame,
        reference,
        observations: Vec::new(),
        files: Vec::new(),
        total_s: 0.0,
    };
    report.observations = observations(&report);
    write_files(&mut report, &opts.out_dir, t_start)?;
    Ok(report)
}

/// The fastest repeat (smallest mean frame time) of a stage configuration.
pub fn fastest_stage<'r>(
    stages: &'r [StageRow],
    setting: &str,
    threads: usize,
) -> Option<&'r StageRow> {
    stages
        .iter()
        .filter(|s| s.setting == setting && s.threads == threads)
        .min_by(|a, b| a.total_s.total_cmp(&b.total_s))
}

fn median_total(stages: &[StageRow], setting: &str, threads: usize) -> Real {
    median(
        &stages
            .iter()
            .filter(|s| s.setting == setting && s.threads == threads)
            .map(|s| s.total_s)
            .collect::<Vec<_>>(),
    )
}

fn observations(r: &BenchReport) -> Vec<String> {
    let mut o = Vec::new();
    for setting in ["mantaflow", "paper"] {
        if let (Some(a), Some(b)) = (
            fastest_stage(&r.stages, setting, 1),
            fastest_stage(&r.stages, setting, 2),
        ) {
            o.push(format!(
                "{setting}: parallel scaling 1→2 threads {:.2}× (fastest repeats; medians {:.2}×); {:.0} µs of core time per surface point per frame on 2 threads",
                a.total_s / b.total_s,
                median_total(&r.stages, setting, 1) / median_total(&r.stages, setting, 2),
                2.0 * b.total_s / b.points_mean * 1e6
            ));
        }
    }
    let it: Vec<&SweepRow> = r.sweep.iter().filter(|s| s.axis == "iterations").collect();
    if let (Some(first), Some(last)) = (it.first(), it.last()) {
        o.push(format!(
            "iterations {}→{}: surface distance to the {}-iteration reference {:.3}→{:.3} λf, time {:.3}→{:.3} s/frame",
            first.iterations,
            last.iterations,
            r.config.reference_iterations,
            first.metrics.dist_mean_lf,
            last.metrics.dist_mean_lf,
            first.seconds_per_frame,
            last.seconds_per_frame
        ));
    }
    for nf in &r.neighbour_frame {
        o.push(format!(
            "{} surface, {} thread(s): neighbour search ≈ {:.3} s/frame with the grid, {:.3} s with the kd-tree ({:.2}×){}",
            nf.surface,
            nf.threads,
            nf.grid_s,
            nf.kdtree_s,
            nf.kdtree_s / nf.grid_s,
            nf.frame_s
                .map(|f| format!(" — the measured frame takes {f:.3} s"))
                .unwrap_or_default()
        ));
    }
    if r.neighbours.iter().any(|n| !n.identical) {
        o.push("WARNING: grid and kd-tree rows differ".into());
    }
    o
}

fn write_files(report: &mut BenchReport, dir: &Path, t_start: Instant) -> anyhow::Result<()> {
    let mut out = crate::common::OutFiles::new(dir)?;
    let mut put = |name: &str, bytes: &[u8]| out.put(name, bytes);
    let mut csv = String::from(STAGES_HEADER);
    csv.push('\n');
    for s in &report.stages {
        let r = &s.regularisation_stages_s;
        writeln!(
            csv,
            "{},{},{},{},{},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{},{},{:.1}",
            s.setting, s.threads, s.repeat, s.density, s.iterations, s.advection_s,
            s.regularisation_s, r[0], r[1], r[2], r[3], r[4], r[5], s.curvature_s,
            s.laplacian_s, s.wave_s, s.other_s, s.total_s, s.total_median_s, s.cpu_s, s.init_s,
            s.points_min, s.points_max, s.points_mean
        )?;
    }
    put("upres_stages.csv", csv.as_bytes())?;

    let mut csv = String::from(SWEEP_HEADER);
    csv.push('\n');
    for s in &report.sweep {
        let m = &s.metrics;
        writeln!(
            csv,
            "{},{},{},{},{},{:.6e},{},{:.6e},{:.6e},{:.6e},{:.6e},{:.1},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e}",
            s.axis, s.label, s.iterations, laplacian_name(s.laplacian), s.density, s.lambda_f,
            s.max_neighbours.map_or(String::new(), |c| c.to_string()),
            s.seconds_per_frame, s.seconds_median, s.maintenance_s, s.laplacian_s, s.points_mean,
            m.dist_mean_lf, m.dist_p95_lf, m.point_dist_mean_lf, m.finest_dist_mean_lc,
            m.level_mean, m.level_rms_from_1, m.spacing_mean_lf, m.spacing_cv,
            m.wave_rms_lf, m.wave_rms_ref_lf, m.wave_rms_ratio, m.wave_diff_rms_lf,
            m.wave_diff_rel, m.points_ratio, s.wave_rms_ratio_vs_affine,
            s.wave_diff_rel_vs_affine
        )?;
    }
    put("upres_speed_accuracy.csv", csv.as_bytes())?;

    let mut csv = String::from(NEIGHBOURS_HEADER);
    csv.push('\n');
    for n in &report.neighbours {
        writeln!(
            csv,
            "{},{},{},{:.6e},{:.4},{},{},{:.6e},{:.6e},{:.6e},{:.6e},{:.2},{}",
            n.surface,
            n.points,
            n.query,
            n.radius,
            n.radius_rel_lambda_f,
            n.structure,
            n.threads,
            n.build_s,
            n.build_median_s,
            n.query_s,
            n.query_median_s,
            n.neighbours_per_point,
            n.identical
        )?;
    }
    put("upres_neighbours.csv", csv.as_bytes())?;
    put(
        "upres_reference.csv",
        upres_reference::csv(&report.reference).as_bytes(),
    )?;

    let (surface, waves) = error_plots(report);
    out.plot("upres_error_vs_time.png", &surface)?;
    out.plot("upres_wave_error_vs_time.png", &waves)?;
    out.summary("upres_summary.json", report, |r, files| {
        r.files = files;
        r.total_s = t_start.elapsed().as_secs_f64();
    })
}

/// Columns of `upres_stages.csv`.
pub const STAGES_HEADER: &str = "setting,threads,repeat,density,iterations,advection_s,regularisation_s,band_s,normals_s,normal_step_s,tangent_step_s,deletion_s,insertion_s,curvature_s,laplacian_s,wave_s,other_s,total_s,total_median_s,cpu_s,init_s,points_min,points_max,points_mean";
/// Columns of `upres_speed_accuracy.csv`.
pub const SWEEP_HEADER: &str = "axis,label,iterations,laplacian,density,lambda_f,max_neighbours,seconds_per_frame,seconds_median,maintenance_s,laplacian_s,points_mean,dist_mean_lf,dist_p95_lf,point_dist_mean_lf,finest_dist_mean_lc,level_mean,level_rms_from_1,spacing_mean_lf,spacing_cv,wave_rms_lf,wave_rms_ref_lf,wave_rms_ratio,wave_diff_rms_lf,wave_diff_rel,points_ratio,wave_rms_ratio_vs_affine,wave_diff_rel_vs_affine";
/// Columns of `upres_neighbours.csv`.
pub const NEIGHBOURS_HEADER: &str = "surface,points,query,radius,radius_rel_lambda_f,structure,threads,build_s,build_median_s,query_s,query_median_s,neighbours_per_point,identical";

/// Surface error (mean symmetric point-to-plane distance to the reference, λf) and wave
/// error (nearest-point wave difference over the reference's RMS) against seconds per frame.
pub fn error_plots(r: &BenchReport) -> (LinePlot, LinePlot) {
    let threads = r.config.sweep_threads;
    let mut surf = LinePlot::new(
        &format!(
            "upres on double_drop, frames {}-{}: surface error vs time ({threads} threads)",
            r.config.frames.0, r.config.frames.1
        ),
        "seconds per frame (mean over the frames after the first)",
        &format!(
            "mean point-to-plane distance to the {}-iteration reference (lf)",
            r.config.reference_iterations
        ),
    );
    surf.log_x = true;
    surf.log_y = true;
    let mut wave = LinePlot::new(
        &format!(
            "upres on double_drop, frames {}-{}: wave error vs time ({threads} threads)",
            r.config.frames.0, r.config.frames.1
        ),
        "seconds per frame (mean over the frames after the first)",
        "RMS wave difference to the reference / reference wave RMS",
    );
    wave.log_x = true;
    let axes: [(&str, &str, usize, Marker); 4] = [
        (
            "iterations",
            "maintenance iterations 1-10",
            0,
            Marker::Circle,
        ),
        ("density", "density (lf), own reference", 1, Marker::Square),
        (
            "max_neighbours",
            "max neighbours in lc rows (none, 32, 16, 8)",
            2,
            Marker::Triangle,
        ),
        ("laplacian", "laplacian variant", 3, Marker::Diamond),
    ];
    for (axis, name, color, marker) in axes {
        let mut rows: Vec<&SweepRow> = r.sweep.iter().filter(|s| s.axis == axis).collect();
        if axis == "max_neighbours" {
            if let Some(b) = r
                .sweep
                .iter()
                .find(|s| s.axis == "iterations" && s.iterations == r.config.base.iterations)
            {
                rows.insert(0, b);
            }
        }
        let pts = |f: &dyn Fn(&SweepRow) -> Real| -> Vec<(Real, Real)> {
            rows.iter().map(|s| (s.seconds_per_frame, f(s))).collect()
        };
        if axis != "laplacian" {
            surf.series.push(
                Series::new(name, PALETTE[color], pts(&|s| s.metrics.dist_mean_lf)).marker(marker),
            );
        }
        if axis == "iterations" || axis == "laplacian" {
            wave.series.push(
                Series::new(name, PALETTE[color], pts(&|s| s.metrics.wave_diff_rel))
                    .marker(marker)
                    .dashed(axis == "laplacian"),
            );
        }
    }
    (surf, wave)
}

fn f3(v: Real) -> String {
    if v.is_finite() {
        format!("{v:.3}")
    } else {
        "–".into()
    }
}

fn ms(s: Real) -> String {
    if !s.is_finite() {
        "–".into()
    } else if s >= 1.0 {
        format!("{s:.2} s")
    } else if s >= 0.01 {
        format!("{:.1} ms", s * 1e3)
    } else {
        format!("{:.2} ms", s * 1e3)
    }
}

/// Markdown tables of a report, for `docs/BENCHMARKS.md`.
pub fn markdown(r: &BenchReport) -> String {
    let mut s = String::new();
    let c = &r.config;
    crate::common::markdown_title(&mut s, "iterfx-bench upres", c.quick, &r.machine);
    let load = crate::common::load_text;
    let _ = writeln!(
        s,
        "Load average (1 / 5 / 15 min) at the start {}, at the end {} (on {} cores: above that, timings include waiting for other processes).\n",
        load(r.load_average_start),
        load(r.load_average_end),
        r.machine
            .available_parallelism
            .map_or("?".to_string(), |n| n.to_string())
    );
    let _ = writeln!(
        s,
        "Data: double_drop (20321 FLIP particles, λc = 1/32, walls [1/16, 15/16]³), read in {:.2} s before any timing; everything runs in memory (no output files). \
         Stage table: frames {}–{}, means over frames {}–{} (the first is initialisation), {} repeats interleaved, fastest repeat shown. \
         Sweep: frames {}–{} on {} threads, one run per setting, references with {} maintenance iterations per frame. Total benchmark time {:.0} s.\n",
        r.load_s,
        c.stage_frames.0,
        c.stage_frames.1,
        c.stage_frames.0 + 1,
        c.stage_frames.1,
        c.repeats,
        c.frames.0,
        c.frames.1,
        c.sweep_threads,
        c.reference_iterations,
        r.total_s
    );
    // Stage table.
    let cols: Vec<(&str, usize, Option<&StageRow>)> = [
        ("mantaflow", 2),
        ("mantaflow", 1),
        ("paper", 2),
        ("paper", 1),
    ]
    .iter()
    .map(|&(n, t)| (n, t, fastest_stage(&r.stages, n, t)))
    .filter(|x| x.2.is_some())
    .collect();
    let _ = write!(s, "| stage (s/frame) |");
    for (n, t, row) in &cols {
        let row = row.expect("filtered");
        let _ = write!(
            s,
            " {} (density {}, {} it.), {t} thr. |",
            if *n == "mantaflow" {
                "reference settings"
            } else {
                "paper defaults"
            },
            row.density,
            row.iterations
        );
    }
    let _ = write!(s, "\n|---|");
    for _ in &cols {
        let _ = write!(s, "---:|");
    }
    s.push('\n');
    let names = [
        "band eval + projection",
        "normals (λc rows)",
        "normal step",
        "tangent step",
        "deletion",
        "insertion",
    ];
    type Get = Box<dyn Fn(&StageRow) -> Real>;
    let mut lines: Vec<(String, Get)> = vec![
        (
            "advection (Eq. 2.4)".into(),
            Box::new(|r: &StageRow| r.advection_s),
        ),
        (
            "regularisation".into(),
            Box::new(|r: &StageRow| r.regularisation_s),
        ),
    ];
    for (k, n) in names.iter().enumerate() {
        lines.push((
            format!("— {n}"),
            Box::new(move |r: &StageRow| r.regularisation_stages_s[k]),
        ));
    }
    lines.push((
        "curvature (+ final normals)".into(),
        Box::new(|r: &StageRow| r.curvature_s),
    ));
    lines.push(("Laplacian".into(), Box::new(|r: &StageRow| r.laplacian_s)));
    lines.push((
        "wave (+ Laplacian rows, ghosts)".into(),
        Box::new(|r: &StageRow| r.wave_s),
    ));
    lines.push((
        "other (band grid, matching, copies)".into(),
        Box::new(|r: &StageRow| r.other_s),
    ));
    for (name, get) in &lines {
        let _ = write!(s, "| {name} |");
        for (_, _, row) in &cols {
            let _ = write!(s, " {} |", f3(get(row.expect("filtered"))));
        }
        s.push('\n');
    }
    let _ = write!(s, "| **total**, fastest repeat (median over frames) |");
    for (_, _, row) in &cols {
        let row = row.expect("filtered");
        let _ = write!(s, " **{}** ({}) |", f3(row.total_s), f3(row.total_median_s));
    }
    let _ = write!(s, "\n| CPU s per frame (all threads), fastest repeat |");
    for (_, _, row) in &cols {
        let _ = write!(s, " {} |", f3(row.expect("filtered").cpu_s));
    }
    let _ = write!(s, "\n| total, median over repeats |");
    for (n, t, _) in &cols {
        let _ = write!(s, " {} |", f3(median_total(&r.stages, n, *t)));
    }
    let _ = write!(
        s,
        "\n| first frame (init + {} it.) |",
        c.base.init_iterations
    );
    for (_, _, row) in &cols {
        let _ = write!(s, " {} |", f3(row.expect("filtered").init_s));
    }
    let _ = write!(s, "\n| surface points min–max (mean) |");
    for (_, _, row) in &cols {
        let row = row.expect("filtered");
        let _ = write!(
            s,
            " {}–{} ({:.0}) |",
            row.points_min, row.points_max, row.points_mean
        );
    }
    let _ = write!(s, "\n| µs of core time per point per frame |");
    for (_, t, row) in &cols {
        let row = row.expect("filtered");
        let _ = write!(
            s,
            " {:.0} |",
            *t as Real * row.total_s / row.points_mean * 1e6
        );
    }
    s.push_str("\n\n");

    // Sweep table.
    let _ = writeln!(
        s,
        "#### Speed–accuracy (frames {}–{}, {} threads; metrics are means over frames {}–{})\n",
        c.frames.0,
        c.frames.1,
        c.sweep_threads,
        c.frames.0 + 1,
        c.frames.1
    );
    let _ = writeln!(
        s,
        "| axis | setting | λf/λc | s/frame (median) | maintenance s | Laplacian s | points | dist mean / p95 (λf) | nearest-point (λf) | vs finest (λc) | level mean, RMS(1−φ) | spacing mean (λf), CV | wave RMS, ref's (λf) | wave diff RMS (λf), / ref RMS | points / ref |"
    );
    let _ = writeln!(
        s,
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    );
    for row in &r.sweep {
        let m = &row.metrics;
        let mut wave = format!("{}, {}", f3(m.wave_diff_rms_lf), f3(m.wave_diff_rel));
        if row.axis == "laplacian" && row.laplacian != LaplacianKind::Affine {
            let _ = write!(
                wave,
                " (vs affine ref: / ref RMS {})",
                f3(row.wave_diff_rel_vs_affine)
            );
        }
        let _ = writeln!(
            s,
            "| {} | {} | {:.3} | {} ({}) | {} | {} | {:.0} | {} / {} | {} | {} | {}, {} | {}, {} | {}, {} | {} | {} |",
            row.axis,
            row.label,
            row.lambda_f / LAMBDA_C,
            f3(row.seconds_per_frame),
            f3(row.seconds_median),
            f3(row.maintenance_s),
            f3(row.laplacian_s),
            row.points_mean,
            f3(m.dist_mean_lf),
            f3(m.dist_p95_lf),
            f3(m.point_dist_mean_lf),
            f3(m.finest_dist_mean_lc),
            f3(m.level_mean),
            f3(m.level_rms_from_1),
            f3(m.spacing_mean_lf),
            f3(m.spacing_cv),
            f3(m.wave_rms_lf),
            f3(m.wave_rms_ref_lf),
            wave,
            f3(m.points_ratio)
        );
    }
    s.push('\n');

    // Neighbour table.
    let _ = writeln!(
        s,
        "#### Uniform grid vs kd-tree (kiddo `ImmutableKdTree`), surface of frame {} (fastest of {}, median in parentheses)\n",
        c.frames.1,
        c.repeats.max(3)
    );
    let _ = writeln!(
        s,
        "| surface | points | query | thr. | neighbours/pt | grid build | tree build | grid rows | tree rows | tree / grid (build + rows) | identical |"
    );
    let _ = writeln!(s, "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---|");
    let mut k = 0;
    while k + 1 < r.neighbours.len() {
        let (g, t) = (&r.neighbours[k], &r.neighbours[k + 1]);
        let _ = writeln!(
            s,
            "| {} | {} | {} ({:.4}) | {} | {:.1} | {} ({}) | {} ({}) | {} ({}) | {} ({}) | {:.2} | {} |",
            g.surface,
            g.points,
            g.query,
            g.radius,
            g.threads,
            g.neighbours_per_point,
            ms(g.build_s),
            ms(g.build_median_s),
            ms(t.build_s),
            ms(t.build_median_s),
            ms(g.query_s),
            ms(g.query_median_s),
            ms(t.query_s),
            ms(t.query_median_s),
            (t.build_s + t.query_s) / (g.build_s + g.query_s),
            if g.identical { "yes" } else { "NO" }
        );
        k += 2;
    }
    s.push('\n');
    s.push_str(&upres_reference::markdown(&r.reference));
    let _ = writeln!(s, "#### Observations\n");
    for o in &r.observations {
        let _ = writeln!(s, "- {o}");
    }
    let _ = writeln!(
        s,
        "\n![upres error vs time](bench/upres_error_vs_time.png)\n\n![upres wave error vs time](bench/upres_wave_error_vs_time.png)"
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_of_identical_and_shifted_planes() {
        // A jittered square lattice in the plane z = 0.5 against itself and shifted by 0.1λf.
        let lf = 0.01;
        let mut pos = Vec::new();
        let mut s = 1u64;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as Real) / ((1u64 << 53) as Real) - 0.5
        };
        for i in 0..40 {
            for j in 0..40 {
                pos.push(V3::new(
                    0.3 + i as Real * lf + 0.1 * lf * rnd(),
                    0.3 + j as Real * lf + 0.1 * lf * rnd(),
                    0.5,
                ));
            }
        }
        let n = pos.len();
        let a = Snap {
            pos: pos.clone(),
            normal: vec![V3::new(0.0, 0.0, 1.0); n],
            wave: vec![0.001; n],
        };
        let b = Snap {
            pos: pos
                .iter()
                .map(|&p| p + V3::new(0.0, 0.0, 0.1 * lf))
                .collect(),
            ..a.clone()
        };
        let band = Band::new(
            &[V3::new(0.5, 0.5, 0.5 - LAMBDA_C)],
            iterfx::upres::band::BandParams::paper(LAMBDA_C),
        );
        let cmp = Compare {
            band: &band,
            lambda_f: lf,
            lambda_c: LAMBDA_C,
        };
        let ia = Indexed::new(&a, lf);
        let ib = Indexed::new(&b, lf);
        let same = cmp.frame(&a, &ia, &ia);
        assert!(same.dist_mean < 1e-12 && same.dist_p95 < 1e-12);
        let (w_run, w_ref, w_diff) = same.waves.values();
        assert!((w_run - 0.001).abs() < 1e-15 && (w_ref - 0.001).abs() < 1e-15);
        assert!(w_diff < 1e-15);
        assert!(same.spacing_cv > 0.0 && same.spacing_cv < 0.2);
        assert!(
            (same.spacing_mean - 1.0).abs() < 0.15,
            "{}",
            same.spacing_mean
        );
        let shifted = cmp.frame(&a, &ib, &ib);
        assert!(
            (shifted.dist_mean - 0.1).abs() < 1e-9,
            "{}",
            shifted.dist_mean
        );
        assert!((shifted.point_dist - 0.1).abs() < 1e-9);
        // Percentile and RMS helpers.
        assert_eq!(percentile(&[3.0, 1.0, 2.0, 4.0], 0.95), 4.0);
        assert_eq!(percentile(&[3.0, 1.0, 2.0, 4.0], 0.5), 2.0);
        assert!((rms(&[3.0, 4.0]) - (12.5 as Real).sqrt()).abs() < 1e-15);
    }

    #[test]
    fn the_mantaflow_config_parses() {
        let p: Params = serde_json::from_str(MANTAFLOW_JSON).unwrap();
        assert_eq!(p.density, 12.0);
        assert_eq!(p.iterations, 6);
        assert!(p.problems().is_empty());
    }
}
