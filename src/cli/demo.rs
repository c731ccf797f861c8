//! `iterfx demo` (every subcommand on its embedded scene) and `iterfx bench`.

use crate::decompose::params::Params;
use anyhow::Result;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Where to write the demo outputs.
    #[arg(short, long, default_value = "iterfx-out", value_name = "DIR")]
    pub output: PathBuf,
}

pub fn run(a: &Args) -> Result<()> {
    let dir = a.output.join("decompose");
    let mut r = super::decompose::Resolved::embedded(Params::default());
    r.io.output = Some(dir.display().to_string());
    r.io.write_reconstruction = true;
    r.run.report = Some(dir.join("report.json").display().to_string());
    let p = &r.params;
    let t = std::time::Instant::now();
    let report = super::decompose::run_resolved(&r)?;
    let rmse = report.frames[0]["ground_truth"]["rmse_mean"]
        .as_f64()
        .unwrap_or(f64::NAN);
    println!(
        "decompose: embedded layered scene, 3 displays (0.6/1.2/1.8 D), 12 focal slices, {} Jacobi iterations: \
         mean RMSE {rmse:.4} against a 23-slice ground truth; {:.1} s",
        p.iterations,
        t.elapsed().as_secs_f64()
    );
    println!("  displays and reconstructions: {}", dir.display());
    println!("  report: {}", dir.join("report.json").display());
    let dir = a.output.join("upres");
    let mut r = super::upres::Resolved::embedded(crate::upres::params::Params::default());
    r.outputs.output = Some(dir.display().to_string());
    r.outputs.preview = true;
    let t = std::time::Instant::now();
    let report = super::upres::run_resolved(&r)?;
    let last = report
        .frames
        .last()
        .map(|f| f["stats"]["surface_points"].clone());
    println!(
        "upres: embedded double_drop frames 4-11 (20321 FLIP particles, λc = 1/32): {} surface points in the last frame; {:.1} s",
        last.unwrap_or_default(),
        t.elapsed().as_secs_f64()
    );
    println!("  surfaces, displaced points, previews: {}", dir.display());
    let dir = a.output.join("smoke");
    let t = std::time::Instant::now();
    super::smoke::run(super::smoke::Args {
        command: None,
        sim: Box::new(super::smoke::SimArgs {
            output: Some(dir.clone()),
            preview: true,
            ..Default::default()
        }),
    })?;
    println!(
        "smoke: embedded 3D plume (configs/smoke-plume.json, 2 layers, φ = 1/4, bases around particles); {:.1} s",
        t.elapsed().as_secs_f64()
    );
    println!("  particle caches, previews: {}", dir.display());
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct BenchArgs {
    /// What to benchmark.
    #[arg(value_enum, default_value = "decompose")]
    pub what: BenchWhat,
    /// Image size (pixels per side; decompose).
    #[arg(long, default_value_t = 512)]
    pub size: usize,
    /// Output directory for CSV, JSON and the plot.
    #[arg(short, long, default_value = "iterfx-out/bench", value_name = "DIR")]
    pub output: PathBuf,
    /// Small and fast (for smoke tests).
    #[arg(long)]
    pub quick: bool,
    /// Timed repeats per measurement (medians are reported) [default: 5 for decompose, 3 for upres and smoke].
    #[arg(long, value_name = "N")]
    pub repeats: Option<usize>,
    /// Frames of the speed–accuracy sweep and the neighbour test (upres) [default: 0-20].
    #[arg(long, value_name = "A-B")]
    pub frames: Option<String>,
    /// Frames of the stage table (upres) [default: 0-30].
    #[arg(long, value_name = "A-B")]
    pub stage_frames: Option<String>,
    /// Directory with the double_drop frames frame_0000.ply … (upres) [default: ../shared/data/double_drop next to the crate].
    #[arg(long, value_name = "DIR")]
    pub data: Option<PathBuf>,
    /// Coarse frames frame_0000.ply … of the equal-quality comparison with the reference implementation (upres) [default: the wall_splash frames 0-10 in tests/fixtures].
    #[arg(long, value_name = "DIR")]
    pub reference_data: Option<PathBuf>,
    /// The reference implementation's surfaces surf_0000.ply … for those frames (upres) [default: the plugin's wall_splash surfaces in tests/fixtures].
    #[arg(long, value_name = "DIR")]
    pub reference: Option<PathBuf>,
    /// Frames of the equal-quality comparison (upres) [default: 0-10].
    #[arg(long, value_name = "A-B")]
    pub reference_frames: Option<String>,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum BenchWhat {
    /// Multifocal decomposition solvers (issue 2).
    Decompose,
    /// Surface turbulence on double_drop: stages, speed–accuracy, grid vs kd-tree (issue 3).
    Upres,
    /// 2D smoke plume: Gauss–Seidel sweeps vs residual, φ and levels vs time and velocity error (issue 4).
    Smoke,
}

fn range(s: &Option<String>, default: (i64, i64), flag: &str) -> Result<(i64, i64)> {
    let Some(s) = s else { return Ok(default) };
    let r = crate::pipeline::FrameRange::parse(s)
        .map_err(|e| crate::pipeline::usage(format!("{flag}: {e}")))?;
    if r.step != 1 || r.end <= r.start {
        return Err(crate::pipeline::usage(format!(
            "{flag} {s:?}: expected A-B with A < B (every frame; the first is initialisation)"
        )));
    }
    Ok((r.start, r.end))
}

pub fn bench(a: &BenchArgs) -> Result<()> {
    match a.what {
        BenchWhat::Decompose => {
            let opts = crate::bench::decompose::BenchOptions {
                size: a.size,
                out_dir: a.output.clone(),
                quick: a.quick,
                repeats: a.repeats.unwrap_or(5),
            };
            let report = crate::bench::decompose::run(&opts)?;
            println!("{}", crate::bench::decompose::markdown(&report));
            println!("wrote {}", a.output.display());
        }
        BenchWhat::Upres => {
            use crate::bench::upres::{self, BenchOptions};
            let d = BenchOptions::default();
            let r = d.reference.clone();
            let reference = upres::ReferenceOptions {
                data_dir: a.reference_data.clone().unwrap_or(r.data_dir),
                reference_dir: a.reference.clone().unwrap_or(r.reference_dir),
                frames: range(&a.reference_frames, r.frames, "--reference-frames")?,
            };
            let opts = BenchOptions {
                data_dir: a.data.clone().unwrap_or(d.data_dir),
                out_dir: a.output.clone(),
                frames: range(&a.frames, d.frames, "--frames")?,
                stage_frames: range(&a.stage_frames, d.stage_frames, "--stage-frames")?,
                quick: a.quick,
                repeats: a.repeats.unwrap_or(d.repeats),
                reference,
            };
            let report = upres::run(&opts)?;
            println!("{}", upres::markdown(&report));
            println!("wrote {}", a.output.display());
        }
        BenchWhat::Smoke => {
            use crate::bench::smoke;
            let opts = smoke::BenchOptions {
                out_dir: a.output.clone(),
                quick: a.quick,
                repeats: a.repeats.unwrap_or(smoke::BenchOptions::default().repeats),
            };
            let report = smoke::run(&opts)?;
            println!("{}", smoke::markdown(&report));
            println!("wrote {}", a.output.display());
        }
    }
    Ok(())
}
