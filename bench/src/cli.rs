//! Command line of `iterfx-bench`: `iterfx-bench [decompose|upres|smoke|smoke3] [flags]`, with the
//! exit codes of `iterfx` (0 success, 1 runtime failure, 2 usage error) and its one-line
//! errors.

use anyhow::Result;
use clap::Parser;
use iterfx::pipeline::{usage, FrameRange};
use std::ffi::OsString;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    name = "iterfx-bench",
    version = iterfx::cli::VERSION,
    about = "Benchmarks and speed–accuracy curves of iterfx (results for docs/BENCHMARKS.md)"
)]
pub struct Args {
    /// No progress bars or info messages (errors and warnings still print).
    #[arg(short, long, global = true)]
    pub quiet: bool,
    /// More messages (-v: debug).
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
    /// What to benchmark.
    #[arg(value_enum, default_value = "decompose")]
    pub what: What,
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
    /// Frames of the speed–accuracy sweep and the neighbour test (upres) [default: 4-11, the frames in tests/fixtures].
    #[arg(long, value_name = "A-B")]
    pub frames: Option<String>,
    /// Frames of the stage table (upres) [default: 4-11].
    #[arg(long, value_name = "A-B")]
    pub stage_frames: Option<String>,
    /// Directory with the double_drop frames frame_0000.ply … (upres) [default: its frames 4-11 in tests/fixtures/upres/double_drop; the full sequence is in ../shared/data/double_drop].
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
pub enum What {
    /// Multifocal decomposition solvers.
    Decompose,
    /// Surface turbulence on double_drop: stages, speed–accuracy, grid vs kd-tree.
    Upres,
    /// 2D smoke plume: Gauss–Seidel sweeps vs residual, φ and levels vs time and velocity error.
    Smoke,
    /// 3D smoke plume: projection solvers on the plume's state; solver, φ, levels, coverage, substeps and RK order each against time and a reference run.
    Smoke3,
}

/// The command line, with negative numbers accepted as values (as `iterfx` does), so that
/// `--repeats -1` is refused by name rather than taken for a flag.
pub fn command() -> clap::Command {
    <Args as clap::CommandFactory>::command().allow_negative_numbers(true)
}

/// Parses, runs on a rayon pool as `iterfx` does, and maps the result to an exit code.
pub fn main<I, T>(args: I) -> ExitCode
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    let args = match command()
        .try_get_matches_from(args)
        .and_then(|m| <Args as clap::FromArgMatches>::from_arg_matches(&m))
    {
        Ok(a) => a,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    iterfx::cli::progress::init_logging(args.quiet, args.verbose);
    iterfx::cli::keep_freed_memory();
    // As in `iterfx`: the benchmark runs on a pool worker, so that its timings include no
    // injection of parallel loops from the main thread.
    let result = match rayon::ThreadPoolBuilder::new().build() {
        Ok(pool) => pool.install(|| run(&args)),
        Err(e) => Err(anyhow::anyhow!("thread pool: {e}")),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", iterfx::cli::one_line(&e));
            ExitCode::from(iterfx::cli::exit_code(&e))
        }
    }
}

fn range(s: &Option<String>, default: (i64, i64), flag: &str) -> Result<(i64, i64)> {
    let Some(s) = s else { return Ok(default) };
    let r = FrameRange::parse(s).map_err(|e| usage(format!("{flag}: {e}")))?;
    if r.step != 1 || r.end <= r.start {
        return Err(usage(format!(
            "{flag} {s:?}: expected A-B with A < B (every frame; the first is initialisation)"
        )));
    }
    Ok((r.start, r.end))
}

/// Runs the chosen benchmark and prints its Markdown tables.
pub fn run(a: &Args) -> Result<()> {
    match a.what {
        What::Decompose => {
            let opts = crate::decompose::BenchOptions {
                size: a.size,
                out_dir: a.output.clone(),
                quick: a.quick,
                repeats: a.repeats.unwrap_or(5),
            };
            let report = crate::decompose::run(&opts)?;
            println!("{}", crate::decompose::markdown(&report));
        }
        What::Upres => {
            use crate::upres::{self, BenchOptions};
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
        }
        What::Smoke | What::Smoke3 => {
            use crate::{smoke, smoke3};
            let opts = smoke::BenchOptions {
                out_dir: a.output.clone(),
                quick: a.quick,
                repeats: a.repeats.unwrap_or(smoke::BenchOptions::default().repeats),
            };
            if matches!(a.what, What::Smoke) {
                println!("{}", smoke::markdown(&smoke::run(&opts)?));
            } else {
                println!("{}", smoke3::markdown(&smoke3::run(&opts)?));
            }
        }
    }
    println!("wrote {}", a.output.display());
    Ok(())
}
