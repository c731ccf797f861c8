//! Equal quality against the reference implementation: `iterfx-bench upres`'s section that
//! runs the reference settings (`configs/upres-mantaflow.json`) on a sequence for which
//! mantaflow's surface-turbulence plugin's own output is at hand, compares the undisplaced
//! iterfx surface with the plugin's points on every frame both have ([`compare`]), and times
//! the same runs. A speed figure against the plugin counts only where every compared frame
//! is at equal quality ([`is_equal_quality`]).
//!
//! The default data is in the repository: wall_splash frames 0–10 and the plugin's surfaces
//! at frames 0, 5 and 10 (`tests/fixtures/upres/wall_splash*`). The whole sequence (frames
//! 0–75, reference every 5th frame) is `--reference-data ../shared/data/wall_splash
//! --reference ../shared/data/wall_splash_surfturb --reference-frames 0-75`.

use crate::common::median;
use crate::upres::{load_frames, mantaflow_params, run_sequence, LAMBDA_C};
use anyhow::anyhow;
use iterfx::geom::V3;
use iterfx::io::particles::read_particles;
use iterfx::math::Real;
use iterfx::upres::compare::{compare, Comparison};
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Equal quality: at least this fraction of the reference's points has one of ours within
/// 0.5λc …
pub const COVERAGE_MIN: Real = 0.98;
/// … and the mean point-to-plane distance is at most this (λc) both ways. The plugin's
/// points carry its waves and its own sampling noise is ≈ 0.03–0.04λc.
pub const DISTANCE_MAX: Real = 0.08;

/// Whether one frame's comparison is at equal quality.
pub fn is_equal_quality(c: &Comparison) -> bool {
    c.coverage >= COVERAGE_MIN && c.to_reference <= DISTANCE_MAX && c.from_reference <= DISTANCE_MAX
}

/// Where the sequence and the reference surfaces are.
#[derive(Clone, Debug, Serialize)]
pub struct ReferenceOptions {
    /// Coarse particles `frame_NNNN.ply`.
    pub data_dir: PathBuf,
    /// The plugin's surfaces `surf_NNNN.ply` (not every frame needs one).
    pub reference_dir: PathBuf,
    /// Inclusive frame range run (the first is initialisation).
    pub frames: (i64, i64),
}

impl Default for ReferenceOptions {
    fn default() -> Self {
        let fixtures = crate::common::repo_path("tests/fixtures/upres");
        ReferenceOptions {
            data_dir: fixtures.join("wall_splash"),
            reference_dir: fixtures.join("wall_splash_surfturb"),
            frames: (0, 10),
        }
    }
}

/// One compared frame.
#[derive(Clone, Debug, Serialize)]
pub struct ReferenceFrame {
    pub frame: i64,
    #[serde(flatten)]
    pub comparison: Comparison,
    pub equal_quality: bool,
}

/// The section's result.
#[derive(Clone, Debug, Serialize)]
pub struct ReferenceReport {
    pub options: ReferenceOptions,
    pub threads: usize,
    pub repeats: usize,
    pub frames: Vec<ReferenceFrame>,
    /// Every compared frame at equal quality (and at least one compared).
    pub equal_quality: bool,
    pub min_coverage: Real,
    /// The larger of the two mean distances, over the compared frames (λc).
    pub max_distance: Real,
    /// Mean wall seconds per frame over the frames after the first, one per repeat.
    pub seconds_per_frame: Vec<Real>,
    pub median_s: Real,
    /// Process CPU seconds per frame divided by the mean point count (µs per point per
    /// frame), from the median repeat; `None` without `/proc`.
    pub cpu_us_per_point: Option<Real>,
    /// Mean surface points per frame over the frames after the first.
    pub points_mean: Real,
    /// The plugin's median wall seconds per frame (frames after the first) from
    /// `surfturb_frames_2threads.csv` next to its surfaces, when present: recorded on
    /// another machine, not side by side.
    pub reference_recorded_s: Option<Real>,
}

/// Runs the reference settings `repeats` times on `pool` and compares the first run.
pub fn run(
    opts: &ReferenceOptions,
    repeats: usize,
    pool: &rayon::ThreadPool,
) -> anyhow::Result<ReferenceReport> {
    if opts.frames.1 <= opts.frames.0 {
        return Err(anyhow!(
            "--reference-frames: at least two frames (the first is initialisation)"
        ));
    }
    let frames = load_frames(&opts.data_dir, opts.frames)?;
    let p = mantaflow_params()?;
    let mut compared = Vec::new();
    let mut seconds = Vec::new();
    let mut cpu = Vec::new();
    let mut points_mean = 0.0;
    for rep in 0..repeats.max(1) {
        let run = pool.install(|| run_sequence(&p, &frames, rep == 0))?;
        let later = &run.wall[1..];
        seconds.push(later.iter().sum::<Real>() / later.len() as Real);
        cpu.push(run.cpu_later.map(|c| c / later.len() as Real));
        if rep > 0 {
            continue;
        }
        let counts = &run.stats[1..];
        points_mean = counts
            .iter()
            .map(|s| s.surface_points as Real)
            .sum::<Real>()
            / counts.len() as Real;
        for (k, snap) in run.snaps.iter().enumerate() {
            let f = opts.frames.0 + k as i64;
            let path = opts.reference_dir.join(format!("surf_{f:04}.ply"));
            if !path.is_file() {
                continue;
            }
            let reference = read_particles(&path).map_err(|e| anyhow!("{e}"))?;
            let reference: Vec<V3> = reference.positions.iter().map(|&x| V3(x)).collect();
            let c =
                pool.install(|| compare(&snap.pos, &reference, 0.5 * LAMBDA_C, LAMBDA_C, LAMBDA_C));
            compared.push(ReferenceFrame {
                frame: f,
                equal_quality: is_equal_quality(&c),
                comparison: c,
            });
        }
    }
    if compared.is_empty() {
        return Err(anyhow!(
            "no surf_NNNN.ply for frames {}-{} in {}",
            opts.frames.0,
            opts.frames.1,
            opts.reference_dir.display()
        ));
    }
    let median_s = median(&seconds);
    // The repeat at the middle of the sorted times (the median one for odd counts).
    let mut order: Vec<usize> = (0..seconds.len()).collect();
    order.sort_by(|&a, &b| seconds[a].total_cmp(&seconds[b]));
    let median_rep = order[order.len() / 2];
    Ok(ReferenceReport {
        options: opts.clone(),
        threads: pool.current_num_threads(),
        repeats: repeats.max(1),
        equal_quality: compared.iter().all(|f| f.equal_quality),
        min_coverage: compared
            .iter()
            .map(|f| f.comparison.coverage)
            .fold(Real::INFINITY, Real::min),
        max_distance: compared
            .iter()
            .map(|f| f.comparison.to_reference.max(f.comparison.from_reference))
            .fold(0.0, Real::max),
        frames: compared,
        median_s,
        cpu_us_per_point: cpu[median_rep].map(|c| 1e6 * c / points_mean),
        seconds_per_frame: seconds,
        points_mean,
        reference_recorded_s: recorded_seconds(&opts.reference_dir, opts.frames),
    })
}

/// The plugin's recorded median `upres_wall_s` over the frames after the first of `frames`.
fn recorded_seconds(dir: &Path, frames: (i64, i64)) -> Option<Real> {
    let text = std::fs::read_to_string(dir.join("surfturb_frames_2threads.csv")).ok()?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next()?.split(',').collect();
    let (fi, ti) = (
        header.iter().position(|&h| h == "frame")?,
        header.iter().position(|&h| h == "upres_wall_s")?,
    );
    let times: Vec<Real> = lines
        .filter_map(|l| {
            let c: Vec<&str> = l.split(',').collect();
            let f: i64 = c.get(fi)?.parse().ok()?;
            (f > frames.0 && f <= frames.1).then(|| c.get(ti)?.parse().ok())?
        })
        .collect();
    (!times.is_empty()).then(|| median(&times))
}

/// Columns of `upres_reference.csv`.
pub const REFERENCE_HEADER: &str =
    "frame,points,reference_points,coverage,precision,to_reference_lc,from_reference_lc,equal_quality";

/// The per-frame CSV.
pub fn csv(r: &ReferenceReport) -> String {
    let mut s = String::from(REFERENCE_HEADER);
    s.push('\n');
    for f in &r.frames {
        let c = &f.comparison;
        let _ = writeln!(
            s,
            "{},{},{},{:.6},{:.6},{:.6},{:.6},{}",
            f.frame,
            c.points,
            c.reference_points,
            c.coverage,
            c.precision,
            c.to_reference,
            c.from_reference,
            f.equal_quality
        );
    }
    s
}

/// The Markdown section.
pub fn markdown(r: &ReferenceReport) -> String {
    let mut s = String::new();
    let o = &r.options;
    let _ = writeln!(
        s,
        "#### Against the reference implementation (equal quality)\n\n\
         `configs/upres-mantaflow.json` on `{}`, frames {}–{}, {} thread(s), compared with the plugin's surfaces in `{}` \
         (coverage: reference points with an iterfx point within 0.5λc; distances: mean point-to-plane, planes fitted within λc, in λc; \
         iterfx's undisplaced surface against the plugin's displaced points). Equal quality: coverage ≥ {:.0} % and both distances ≤ {} λc.\n",
        o.data_dir.display(),
        o.frames.0,
        o.frames.1,
        r.threads,
        o.reference_dir.display(),
        100.0 * COVERAGE_MIN,
        DISTANCE_MAX
    );
    s.push_str("| frame | iterfx points | plugin points | coverage | precision | to plugin (λc) | from plugin (λc) | equal |\n");
    s.push_str("|---:|---:|---:|---:|---:|---:|---:|:---:|\n");
    for f in &r.frames {
        let c = &f.comparison;
        let _ = writeln!(
            s,
            "| {} | {} | {} | {:.1} % | {:.1} % | {:.3} | {:.3} | {} |",
            f.frame,
            c.points,
            c.reference_points,
            100.0 * c.coverage,
            100.0 * c.precision,
            c.to_reference,
            c.from_reference,
            if f.equal_quality { "yes" } else { "**no**" }
        );
    }
    let (lo, hi) = r
        .seconds_per_frame
        .iter()
        .fold((Real::INFINITY, 0.0 as Real), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    let _ = writeln!(
        s,
        "\nEqual quality on every compared frame: **{}** (lowest coverage {:.1} %, largest distance {:.3} λc). \
         Speed at these settings: {:.4} s per frame (median of {} runs, range {:.4}–{:.4}), {:.0} surface points per frame, {}.{}\n",
        if r.equal_quality { "yes" } else { "no" },
        100.0 * r.min_coverage,
        r.max_distance,
        r.median_s,
        r.repeats,
        lo,
        hi,
        r.points_mean,
        r.cpu_us_per_point
            .map_or("CPU time unknown".to_string(), |u| format!("{u:.1} µs of CPU time per point per frame")),
        r.reference_recorded_s.map_or(String::new(), |t| format!(
            " The plugin's recorded time on the same frames: {t:.3} s per frame (2 threads, another machine: not a side-by-side ratio)."
        ))
    );
    s
}
