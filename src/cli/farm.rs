//! `iterfx farm slurm`: one iterfx command as a Slurm submission (docs/farm.md).
//!
//! The wrapped command's frames are split into contiguous chunks with the command's step.
//! Stateless work (`decompose` without `--warm-start`, `focal-stack`) becomes ONE job array,
//! a task per chunk. Stateful work (`upres`, `smoke`, `decompose --warm-start`) becomes a
//! CHAIN: chunk k is a one-element array `--array=k` of the same script, `afterok` on the
//! task of chunk k−1 (`afterok:ID_K`), and starts from the checkpoint that chunk k−1 left in the shared output directory
//! (`--start-from OUT`). Every task picks its range from `SLURM_ARRAY_TASK_ID` and runs with
//! `--resume` (where the subcommand has it), so a requeued task continues from its own
//! checkpoint or skips its finished frames. The pipeline (`crate::pipeline::run`) enforces
//! the hand-over rules; this module only writes and submits scripts.

use crate::pipeline::{usage, FramePattern, FrameRange};
use anyhow::{anyhow, Context, Result};
use clap::CommandFactory;
use serde_json::Value;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command as Process, Stdio};

/// Run an iterfx command on a render farm (docs/farm.md).
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    pub engine: Engine,
}

#[derive(clap::Subcommand, Debug)]
pub enum Engine {
    /// Turn one iterfx command into a Slurm submission: a job array for stateless work, a
    /// chain of chunk jobs for stateful work (docs/farm.md).
    ///
    /// Stateless work (decompose without --warm-start, focal-stack) becomes one job array, a
    /// task per chunk. Stateful work (upres, smoke, decompose --warm-start) becomes a chain of
    /// chunk jobs (afterok), each starting from the checkpoint the chunk before left in the
    /// shared output directory OUT. Every task picks its frames from SLURM_ARRAY_TASK_ID and
    /// runs with --resume, so a requeued task continues where it stopped. Reports:
    /// OUT/reports/chunk_FIRST-LAST.json; logs: OUT/slurm/. Without --submit, writes the job
    /// script and submit.sh and prints their paths.
    ///
    /// Example: iterfx farm slurm --chunk-size 25 --submit -- upres --input 'sim/f_{:04}.ply'
    /// --frames 1-100 -o shot
    Slurm(SlurmArgs),
}

/// The flags of `iterfx farm slurm` (see [`Engine::Slurm`]).
#[derive(clap::Args, Debug, Default)]
pub struct SlurmArgs {
    /// Split the frames into N chunks (contiguous, the command's step; sizes differ by at most one).
    #[arg(long, value_name = "N", help_heading = "Splitting")]
    pub chunks: Option<usize>,
    /// Split the frames into chunks of N frames (the last may be shorter).
    #[arg(long, value_name = "N", help_heading = "Splitting")]
    pub chunk_size: Option<usize>,
    /// Job arrays (stateless work): run at most K tasks at once (--array=…%K).
    #[arg(long, value_name = "K", help_heading = "Splitting")]
    pub max_running: Option<usize>,

    /// Submit with sbatch and print one line per job (job id, chunk, frames, dependency)
    /// and the chain; without it, only write the scripts and print their paths.
    #[arg(long, help_heading = "Slurm")]
    pub submit: bool,
    /// Where to write the job script and submit.sh [default: OUT/slurm/].
    #[arg(long, value_name = "DIR", help_heading = "Slurm")]
    pub script_dir: Option<PathBuf>,
    /// One sbatch option for the script, written as an `#SBATCH ARG` line (repeatable),
    /// e.g. --sbatch=--partition=debug --sbatch=--time=01:00:00.
    #[arg(
        long = "sbatch",
        value_name = "ARG",
        allow_hyphen_values = true,
        help_heading = "Slurm"
    )]
    pub sbatch: Vec<String>,
    /// Slurm job name [default: iterfx-SUBCOMMAND].
    #[arg(long, value_name = "NAME", help_heading = "Slurm")]
    pub job_name: Option<String>,
    /// CPUs per task (--cpus-per-task, and RAYON_NUM_THREADS in the task); results do not
    /// depend on it [default: Slurm's default allocation; iterfx uses every core it sees].
    #[arg(long, value_name = "N", help_heading = "Slurm")]
    pub cpus_per_task: Option<usize>,
    /// The iterfx binary the nodes run [default: this executable's absolute path].
    #[arg(long, value_name = "PATH", help_heading = "Slurm")]
    pub iterfx: Option<PathBuf>,

    /// Words before `--` (an error: the command to farm out goes after `--`).
    #[arg(
        hide = true,
        value_name = "STRAY",
        num_args = 0..,
        allow_hyphen_values = true,
        trailing_var_arg = true
    )]
    pub stray: Vec<String>,
    /// After `--`: the iterfx command to farm out (subcommand and flags, with --frames A-B[:S]
    /// for its whole range; smoke defaults to all scene frames).
    #[arg(last = true, value_name = "COMMAND")]
    pub command: Vec<String>,
}

pub fn run(a: &Args) -> Result<()> {
    match &a.engine {
        Engine::Slurm(s) => slurm(s),
    }
}

fn slurm(a: &SlurmArgs) -> Result<()> {
    if !a.stray.is_empty() || a.command.is_empty() {
        return Err(usage(format!(
            "farm slurm: put the iterfx command after `--`, e.g. iterfx farm slurm --chunks 4 -- upres --input 'sim/f_{{:04}}.ply' --frames 1-100 -o shot{}",
            if a.stray.is_empty() {
                String::new()
            } else {
                format!(" (got `{}` before it)", a.stray.join(" "))
            }
        )));
    }
    let exe = std::env::current_exe().context("locating the running iterfx executable")?;
    let exe = exe.canonicalize().unwrap_or(exe);
    let cwd = std::env::current_dir().context("the current directory")?;
    let w = Wrapped::resolve(&a.command, &exe)?;
    let iterfx = match &a.iterfx {
        Some(p) => absolute(&cwd, p),
        None => exe,
    };
    let plan = Plan::new(a, w, &cwd, iterfx)?;
    for n in &plan.notes {
        log::warn!("{n}");
    }
    plan.write_files()?;
    log::info!(
        "farm: {} of `iterfx {}`, frames {}: {}",
        if plan.stateful {
            format!("a chain of {} chunk job(s)", plan.chunks.len())
        } else {
            format!("a job array of {} task(s)", plan.chunks.len())
        },
        plan.sub.name(),
        range_text(&plan.frames),
        plan.chunks
            .iter()
            .map(range_text)
            .collect::<Vec<_>>()
            .join(" ")
    );
    if a.submit {
        submit(&plan)
    } else {
        println!("{}", plan.script_path().display());
        println!("{}", plan.submit_path().display());
        log::info!(
            "farm: wrote the job script and its submission; submit with: bash {}",
            sh_quote(&plan.submit_path().display().to_string())
        );
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------
// The wrapped command

/// The subcommands a farm can split by frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sub {
    Upres,
    Smoke,
    Decompose,
    FocalStack,
}

impl Sub {
    pub fn parse(s: &str) -> Option<Sub> {
        Some(match s {
            "upres" => Sub::Upres,
            "smoke" => Sub::Smoke,
            "decompose" => Sub::Decompose,
            "focal-stack" => Sub::FocalStack,
            _ => return None,
        })
    }

    pub fn name(self) -> &'static str {
        match self {
            Sub::Upres => "upres",
            Sub::Smoke => "smoke",
            Sub::Decompose => "decompose",
            Sub::FocalStack => "focal-stack",
        }
    }
}

/// What the farm needs to know about the wrapped command.
#[derive(Clone, Debug)]
pub struct Wrapped {
    pub sub: Sub,
    /// The words after the subcommand, as typed.
    pub tokens: Vec<String>,
    /// The whole range the farm splits.
    pub frames: FrameRange,
    /// The output directory or pattern (as typed, or the subcommand's default).
    pub output: String,
    pub stateful: bool,
    /// Whether an input is a frame pattern (stateless subcommands; see [`Plan::new`]).
    pub input_is_pattern: bool,
}

/// The first line of a clap error, without its `error: ` prefix.
fn clap_line(e: &clap::Error) -> String {
    let text = e.to_string();
    let line = text.lines().find(|l| !l.trim().is_empty()).unwrap_or("");
    line.trim_start_matches("error: ").trim().to_string()
}

/// Whether `iterfx SUB` has the flag `--long`.
pub fn has_flag(sub: Sub, long: &str) -> bool {
    super::Cli::command()
        .find_subcommand(sub.name())
        .is_some_and(|c| c.get_arguments().any(|a| a.get_long() == Some(long)))
}

/// The matches of `iterfx ARGV…` for subcommand `sub` (a usage error if it does not parse).
fn matches(sub: Sub, argv: &[String], what: &str) -> Result<clap::ArgMatches> {
    let m = super::Cli::command()
        .try_get_matches_from(std::iter::once("iterfx".to_string()).chain(argv.iter().cloned()))
        .map_err(|e| match e.kind() {
            clap::error::ErrorKind::DisplayHelp | clap::error::ErrorKind::DisplayVersion => {
                usage(format!("{what}: asks for --help/--version, not a run"))
            }
            _ => usage(format!("{what}: {}", clap_line(&e))),
        })?;
    m.subcommand_matches(sub.name())
        .cloned()
        .ok_or_else(|| usage(format!("{what}: not an `iterfx {}` command", sub.name())))
}

/// The values of argument `id` as typed (`None`: not given, or no such argument).
fn raw(m: &clap::ArgMatches, id: &str) -> Option<Vec<String>> {
    let v = m.try_get_raw(id).ok().flatten()?;
    Some(v.map(|s| s.to_string_lossy().into_owned()).collect())
}

fn one(m: &clap::ArgMatches, id: &str) -> Option<String> {
    raw(m, id).and_then(|v| v.into_iter().next())
}

/// `iterfx SUB TOKENS --print-config`, run as a child process: the parameters as the
/// subcommand resolves them (config file, then flags).
fn print_config(exe: &Path, sub: Sub, tokens: &[String]) -> Result<Value> {
    let out = Process::new(exe)
        .arg("-q")
        .arg(sub.name())
        .args(tokens)
        .arg("--print-config")
        .stdin(Stdio::null())
        .output()
        .with_context(|| format!("running {} {} --print-config", exe.display(), sub.name()))?;
    if !out.status.success() {
        let stderr = String::from_utf8_lossy(&out.stderr);
        let line = stderr
            .lines()
            .rfind(|l| !l.trim().is_empty())
            .unwrap_or("(no message)")
            .trim_start_matches("error: ")
            .to_string();
        let msg = format!("the wrapped command: {line}");
        return Err(if out.status.code() == Some(2) {
            usage(msg)
        } else {
            anyhow!(msg)
        });
    }
    serde_json::from_slice(&out.stdout).with_context(|| {
        format!(
            "{} {} --print-config printed no JSON",
            exe.display(),
            sub.name()
        )
    })
}

fn is_pattern(s: &str) -> bool {
    FramePattern::parse(s).is_ok_and(|p| p.is_sequence())
}

impl Wrapped {
    /// Parses and resolves the command after `--` (`exe`: the iterfx that resolves its
    /// configuration with `--print-config`).
    pub fn resolve(command: &[String], exe: &Path) -> Result<Wrapped> {
        let cmd = match command.first() {
            Some(t) if t == "iterfx" => &command[1..],
            _ => command,
        };
        let name = cmd.first().map(String::as_str).unwrap_or("");
        let sub = Sub::parse(name).ok_or_else(|| {
            usage(format!(
                "farm slurm: `{name}` is not an iterfx subcommand that runs frames (upres, smoke, decompose, focal-stack)"
            ))
        })?;
        let tokens = cmd[1..].to_vec();
        if sub == Sub::Smoke && tokens.first().is_some_and(|t| t == "basis") {
            return Err(usage("farm slurm: `smoke basis` runs no frames"));
        }
        let m = matches(sub, cmd, "the wrapped command")?;
        if m.try_get_one::<bool>("print_config").ok().flatten() == Some(&true) {
            return Err(usage(
                "farm slurm: the wrapped command has --print-config (it prints and exits; nothing to farm out)",
            ));
        }
        let need_frames = || {
            usage(format!(
                "farm slurm: the wrapped `{}` command needs --frames A-B[:S], its whole range (the farm splits it)",
                sub.name()
            ))
        };
        let (frames, output, stateful, input_is_pattern) = match sub {
            Sub::Upres | Sub::Decompose => {
                let v = print_config(exe, sub, &tokens)?;
                let frames = v["frames"].as_str().map(String::from);
                let default = if sub == Sub::Upres {
                    super::upres::DEFAULT_OUTPUT
                } else {
                    super::decompose::DEFAULT_OUTPUT
                };
                let output = v["output"].as_str().unwrap_or(default).to_string();
                let warm = v["warm_start"].as_bool() == Some(true);
                let pattern = v["focal_stack"].as_str().is_some_and(is_pattern)
                    || v["rgbd"]
                        .as_array()
                        .is_some_and(|a| a.iter().any(|x| x.as_str().is_some_and(is_pattern)));
                (frames, output, sub == Sub::Upres || warm, pattern)
            }
            Sub::Smoke => {
                let frames = match one(&m, "frames") {
                    Some(f) => Some(f),
                    None => {
                        let v = print_config(exe, sub, &tokens)?;
                        let n = v["frames"].as_u64().ok_or_else(|| {
                            anyhow!("smoke --print-config: the scene has no `frames` count")
                        })?;
                        Some(format!("1-{n}"))
                    }
                };
                let output =
                    one(&m, "output").unwrap_or_else(|| super::smoke::DEFAULT_OUTPUT.into());
                (frames, output, true, false)
            }
            Sub::FocalStack => {
                let output = one(&m, "output").ok_or_else(|| usage("focal-stack needs -o"))?;
                let pattern = raw(&m, "rgbd").is_some_and(|v| v.iter().any(|s| is_pattern(s)));
                (one(&m, "frames"), output, false, pattern)
            }
        };
        let frames = FrameRange::parse(&frames.ok_or_else(need_frames)?).map_err(usage)?;
        Ok(Wrapped {
            sub,
            tokens,
            frames,
            output,
            stateful,
            input_is_pattern,
        })
    }
}

// ---------------------------------------------------------------------------------------
// Splitting

/// Splits `frames` into contiguous chunks with its step: `chunks` of them (sizes differ by
/// at most one, longer first) or chunks of `size` frames (the last may be shorter). Their
/// union is exactly `frames`; no chunk is empty.
pub fn split(
    frames: FrameRange,
    chunks: Option<usize>,
    size: Option<usize>,
) -> Result<Vec<FrameRange>> {
    let n = ((frames.end - frames.start) / frames.step + 1) as usize;
    let sizes: Vec<usize> = match (chunks, size) {
        (Some(_), Some(_)) => {
            return Err(usage("farm slurm: give --chunks or --chunk-size, not both"))
        }
        (None, None) => return Err(usage("farm slurm: give --chunks N or --chunk-size N")),
        (Some(0), _) => return Err(usage("farm slurm: --chunks must be at least 1")),
        (_, Some(0)) => return Err(usage("farm slurm: --chunk-size must be at least 1")),
        (Some(c), None) => {
            if c > n {
                return Err(usage(format!(
                    "farm slurm: --chunks {c}: frames {} are only {n} frame(s)",
                    range_text(&frames)
                )));
            }
            (0..c).map(|i| n / c + usize::from(i < n % c)).collect()
        }
        (None, Some(s)) => (0..n.div_ceil(s)).map(|i| s.min(n - i * s)).collect(),
    };
    let mut out = Vec::with_capacity(sizes.len());
    let mut at = 0i64;
    for len in sizes {
        let start = frames.start + at * frames.step;
        let end = start + (len as i64 - 1) * frames.step;
        out.push(FrameRange {
            start,
            end,
            step: frames.step,
        });
        at += len as i64;
    }
    Ok(out)
}

/// `A-B` or `A-B:S`, as `--frames` reads it.
pub fn range_text(r: &FrameRange) -> String {
    if r.step == 1 {
        format!("{}-{}", r.start, r.end)
    } else {
        format!("{}-{}:{}", r.start, r.end, r.step)
    }
}

fn frame_count(r: &FrameRange) -> i64 {
    (r.end - r.start) / r.step + 1
}

/// Removes every `--long VALUE` / `--long=VALUE` (or `--long` for a switch) from `tokens`;
/// returns the kept and the removed words.
fn take_flag(tokens: &[String], long: &str, takes_value: bool) -> (Vec<String>, Vec<String>) {
    let flag = format!("--{long}");
    let with_eq = format!("--{long}=");
    let (mut kept, mut removed) = (Vec::new(), Vec::new());
    let mut i = 0;
    while i < tokens.len() {
        let t = &tokens[i];
        if *t == flag {
            removed.push(t.clone());
            if takes_value && i + 1 < tokens.len() {
                removed.push(tokens[i + 1].clone());
                i += 1;
            }
        } else if takes_value && t.starts_with(&with_eq) {
            removed.push(t.clone());
        } else {
            kept.push(t.clone());
        }
        i += 1;
    }
    (kept, removed)
}

// ---------------------------------------------------------------------------------------
// The plan: chunks, the per-chunk command, the scripts

/// The script's file name in the script directory.
pub const SCRIPT: &str = "iterfx-farm.sbatch";
/// The submission script's file name.
pub const SUBMIT: &str = "submit.sh";

/// Everything the scripts say.
#[derive(Clone, Debug)]
pub struct Plan {
    pub sub: Sub,
    pub stateful: bool,
    /// The wrapped command's words with the farm's own flags (frames, report, resume,
    /// hand-over) taken out.
    pub base: Vec<String>,
    /// The user's hand-over flags (--start-from, --simulate-prefix): chunk 0 only.
    pub first_only: Vec<String>,
    pub frames: FrameRange,
    pub chunks: Vec<FrameRange>,
    /// The run directory (absolute): checkpoint hand-over, reports/, slurm/.
    pub out_dir: PathBuf,
    /// The tasks' working directory (the wrapped command's relative paths resolve here).
    pub workdir: PathBuf,
    pub script_dir: PathBuf,
    pub iterfx: PathBuf,
    pub job_name: String,
    pub sbatch: Vec<String>,
    pub cpus_per_task: Option<usize>,
    pub max_running: Option<usize>,
    /// Whether the subcommand has --resume / --report.
    pub resume: bool,
    pub report: bool,
    /// Warnings for the user.
    pub notes: Vec<String>,
}

/// One sbatch submission.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct JobSpec {
    /// `--array=` value.
    pub array: String,
    /// The index of the job this one waits for: `afterok:ID_TASK`, naming its one task (after
    /// an `scancel` and `scontrol requeue`, Slurm 22.05 keeps an array-wide `afterok:ID` failed
    /// for good, while `scontrol update … Dependency=afterok:ID_TASK` restores the chain).
    pub after: Option<usize>,
    /// What the submission prints about it.
    pub label: String,
}

fn absolute(base: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        base.join(p)
    }
}

/// The directory of an output: the directory itself, or for a pattern the directory that
/// holds the placeholder's path component (`out/{:04}/` → `out`).
fn output_dir(output: &str) -> PathBuf {
    match output.find('{') {
        Some(i) if is_pattern(output) => match output[..i].rfind('/') {
            Some(j) if j > 0 => PathBuf::from(&output[..j]),
            Some(_) => PathBuf::from("/"),
            None => PathBuf::from("."),
        },
        _ => PathBuf::from(output),
    }
}

fn check_text(what: &str, s: &str) -> Result<()> {
    if s.contains(['\n', '\r', '\0']) {
        return Err(usage(format!("farm slurm: {what} {s:?} has a line break")));
    }
    Ok(())
}

impl Plan {
    pub fn new(a: &SlurmArgs, w: Wrapped, workdir: &Path, iterfx: PathBuf) -> Result<Plan> {
        let chunks = split(w.frames, a.chunks, a.chunk_size)?;
        let sub = w.sub;
        if a.cpus_per_task == Some(0) {
            return Err(usage("farm slurm: --cpus-per-task must be at least 1"));
        }
        if a.max_running == Some(0) {
            return Err(usage("farm slurm: --max-running must be at least 1"));
        }
        if w.stateful && a.max_running.is_some() {
            return Err(usage(
                "farm slurm: --max-running is for job arrays; a chain of stateful chunks runs one at a time",
            ));
        }
        for s in &a.sbatch {
            check_text("--sbatch", s)?;
            if !s.starts_with('-') {
                return Err(usage(format!(
                    "farm slurm: --sbatch {s:?}: expected one sbatch option, e.g. --sbatch=--partition=debug"
                )));
            }
            let name = s.split('=').next().unwrap_or("");
            let short = |c: &str| s.starts_with(c) && !s.starts_with("--");
            if ["--array", "--dependency"].contains(&name) || short("-a") || short("-d") {
                return Err(usage(format!(
                    "farm slurm: --sbatch {s:?}: the farm sets --array and --dependency itself"
                )));
            }
        }
        if let Some(n) = &a.job_name {
            check_text("--job-name", n)?;
        }
        let resume = has_flag(sub, "resume");
        let report = has_flag(sub, "report");
        let mut notes = Vec::new();
        let (mut base, _) = take_flag(&w.tokens, "frames", true);
        if report {
            let (b, r) = take_flag(&base, "report", true);
            if !r.is_empty() {
                notes.push(format!(
                    "farm: {} is replaced by one report per chunk in OUT/reports/",
                    r.join(" ")
                ));
            }
            base = b;
        }
        if resume {
            base = take_flag(&base, "resume", false).0;
        }
        let mut first_only = Vec::new();
        if w.stateful {
            let (b, s) = take_flag(&base, "start-from", true);
            let (b, p) = take_flag(&b, "simulate-prefix", false);
            base = b;
            first_only.extend(s);
            first_only.extend(p);
            if chunks.len() > 1 && !has_flag(sub, "start-from") {
                return Err(usage(format!(
                    "farm slurm: chunks of stateful `{}` hand their state over with --start-from, which this iterfx's `{}` lacks; use --chunks 1",
                    sub.name(),
                    sub.name()
                )));
            }
        } else {
            // One frame alone from a non-pattern input is written to DIR itself, a sequence
            // of them to DIR/NNNN/: a 1-frame chunk would land elsewhere than the whole run's.
            let one_frame = chunks.iter().any(|c| frame_count(c) == 1);
            if one_frame
                && frame_count(&w.frames) > 1
                && !w.input_is_pattern
                && !is_pattern(&w.output)
            {
                return Err(usage(format!(
                    "farm slurm: `{}` writes a single frame of a non-pattern input to -o DIR itself but a sequence to DIR/NNNN/; with 1-frame chunks use an output pattern like -o '{}/{{:04}}/'",
                    sub.name(),
                    w.output.trim_end_matches('/')
                )));
            }
        }
        let out_dir = absolute(workdir, &output_dir(&w.output));
        let script_dir = match &a.script_dir {
            Some(d) => absolute(workdir, d),
            None => out_dir.join("slurm"),
        };
        let plan = Plan {
            sub,
            stateful: w.stateful,
            base,
            first_only,
            frames: w.frames,
            chunks,
            out_dir,
            workdir: workdir.to_path_buf(),
            script_dir,
            iterfx,
            job_name: a
                .job_name
                .clone()
                .unwrap_or_else(|| format!("iterfx-{}", sub.name())),
            sbatch: a.sbatch.clone(),
            cpus_per_task: a.cpus_per_task,
            max_running: a.max_running,
            resume,
            report,
            notes,
        };
        // Every chunk's command must parse (first, second and last cover every form).
        let n = plan.chunks.len();
        let mut ks = vec![0, 1.min(n - 1), n - 1];
        ks.dedup();
        for k in ks {
            matches(
                sub,
                &plan.chunk_args(k),
                &format!("farm slurm: chunk {k}'s command"),
            )?;
        }
        Ok(plan)
    }

    pub fn reports_dir(&self) -> PathBuf {
        self.out_dir.join("reports")
    }

    pub fn log_dir(&self) -> PathBuf {
        self.out_dir.join("slurm")
    }

    pub fn script_path(&self) -> PathBuf {
        self.script_dir.join(SCRIPT)
    }

    pub fn submit_path(&self) -> PathBuf {
        self.script_dir.join(SUBMIT)
    }

    /// Chunk k's report (`--report`): OUT/reports/chunk_FIRST-LAST.json.
    pub fn report_path(&self, k: usize) -> PathBuf {
        let c = &self.chunks[k];
        self.reports_dir()
            .join(format!("chunk_{}-{}.json", c.start, c.end))
    }

    /// The words of chunk k's command after the binary (what the script runs for task k).
    pub fn chunk_args(&self, k: usize) -> Vec<String> {
        let mut v = vec![self.sub.name().to_string()];
        v.extend(self.base.iter().cloned());
        v.push(format!("--frames={}", range_text(&self.chunks[k])));
        if self.resume {
            v.push("--resume".into());
        }
        if self.report {
            v.push(format!("--report={}", self.report_path(k).display()));
        }
        if self.stateful {
            if k > 0 {
                v.push("--start-from".into());
                v.push(self.out_dir.display().to_string());
            } else {
                v.extend(self.first_only.iter().cloned());
            }
        }
        v
    }

    /// The submissions: one array, or one job per chunk, each after the one before.
    pub fn jobs(&self) -> Vec<JobSpec> {
        let n = self.chunks.len();
        if self.stateful {
            (0..n)
                .map(|k| JobSpec {
                    array: k.to_string(),
                    after: k.checked_sub(1),
                    label: format!("chunk {k}\tframes {}", range_text(&self.chunks[k])),
                })
                .collect()
        } else {
            let limit = self.max_running.map_or(String::new(), |m| format!("%{m}"));
            vec![JobSpec {
                array: format!("0-{}{limit}", n - 1),
                after: None,
                label: format!(
                    "array 0-{} ({n} task(s))\tframes {}",
                    n - 1,
                    range_text(&self.frames)
                ),
            }]
        }
    }

    /// The job script: `#SBATCH` lines, the chunk table, and the command of the chunk of
    /// `SLURM_ARRAY_TASK_ID` (or of the first argument, run by hand: `bash SCRIPT K`).
    pub fn script(&self) -> String {
        let mut s = String::new();
        let n = self.chunks.len();
        let log = format!(
            "{}/%x_%A_%a.out",
            self.log_dir().display().to_string().replace('%', "%%")
        );
        let _ = writeln!(s, "#!/bin/bash");
        let _ = writeln!(
            s,
            "# Generated by `iterfx farm slurm` (iterfx {}): {} of `iterfx {}`, frames {}.",
            crate::pipeline::report::VERSION,
            if self.stateful {
                format!("a chain of {n} chunk job(s), each --array=K afterok on chunk K-1")
            } else {
                format!("a job array of {n} task(s)")
            },
            self.sub.name(),
            range_text(&self.frames)
        );
        let _ = writeln!(
            s,
            "# Each task runs the chunk of its SLURM_ARRAY_TASK_ID (by hand: bash SCRIPT K). Submit with {}; see docs/farm.md.",
            SUBMIT
        );
        let mut directives = vec![
            format!("--job-name={}", self.job_name),
            format!("--output={log}"),
            "--open-mode=append".to_string(),
            format!("--chdir={}", self.workdir.display()),
            "--requeue".to_string(),
        ];
        if let Some(c) = self.cpus_per_task {
            directives.push(format!("--cpus-per-task={c}"));
        }
        directives.extend(self.sbatch.iter().cloned());
        for d in &directives {
            let _ = writeln!(s, "#SBATCH {}", sbatch_quote(d));
        }
        let _ = writeln!(s, "set -euo pipefail");
        let _ = writeln!(s);
        let ranges: Vec<String> = self
            .chunks
            .iter()
            .map(|c| sh_quote(&range_text(c)))
            .collect();
        let _ = writeln!(s, "ranges=({})", ranges.join(" "));
        let _ = writeln!(s, "k=\"${{SLURM_ARRAY_TASK_ID:-${{1:-}}}}\"");
        let _ = writeln!(
            s,
            "if [[ ! \"$k\" =~ ^[0-9]+$ ]] || (( k >= ${{#ranges[@]}} )); then\n  echo \"iterfx farm: no chunk '$k' (chunks 0-{}): run as a task of the job array or pass the chunk number\" >&2\n  exit 2\nfi",
            n - 1
        );
        let _ = writeln!(s, "range=\"${{ranges[$k]}}\"");
        let _ = writeln!(s, "span=\"${{range%%:*}}\"");
        if let Some(c) = self.cpus_per_task {
            let _ = writeln!(s, "export RAYON_NUM_THREADS={c}");
        }
        let mut cmd = vec![sh_quote(&self.iterfx.display().to_string())];
        cmd.push(sh_quote(self.sub.name()));
        cmd.extend(self.base.iter().map(|t| sh_quote(t)));
        let _ = writeln!(s, "cmd=({})", cmd.join(" "));
        let _ = writeln!(s, "cmd+=(\"--frames=$range\")");
        if self.resume {
            let _ = writeln!(s, "cmd+=(--resume)");
        }
        if self.report {
            let _ = writeln!(
                s,
                "reports={}\nmkdir -p \"$reports\"\ncmd+=(\"--report=$reports/chunk_$span.json\")",
                sh_quote(&self.reports_dir().display().to_string())
            );
        }
        if self.stateful {
            let _ = writeln!(
                s,
                "if (( k > 0 )); then\n  # the state chunk k-1 left in the shared output directory\n  cmd+=(--start-from {})",
                sh_quote(&self.out_dir.display().to_string())
            );
            if !self.first_only.is_empty() {
                let f: Vec<String> = self.first_only.iter().map(|t| sh_quote(t)).collect();
                let _ = writeln!(s, "else\n  cmd+=({})", f.join(" "));
            }
            let _ = writeln!(s, "fi");
        }
        let _ = writeln!(
            s,
            "echo \"iterfx farm: chunk $k of {n}, frames $range, restart ${{SLURM_RESTART_COUNT:-0}}, on $(hostname)\" >&2"
        );
        let _ = writeln!(s, "exec \"${{cmd[@]}}\"");
        s
    }

    /// submit.sh: the sbatch calls of [`Plan::jobs`]; prints a line per job and the chain,
    /// and cancels what it submitted if a submission fails.
    pub fn submit_script(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "#!/bin/bash");
        let _ = writeln!(
            s,
            "# Generated by `iterfx farm slurm`: submits {}; prints one line per job (id, what, frames, dependency).",
            SCRIPT
        );
        let _ = writeln!(s, "set -euo pipefail");
        let _ = writeln!(
            s,
            "script={}",
            sh_quote(&self.script_path().display().to_string())
        );
        let _ = writeln!(
            s,
            "mkdir -p {} {}",
            sh_quote(&self.log_dir().display().to_string()),
            sh_quote(&self.reports_dir().display().to_string())
        );
        let _ = writeln!(s, "ids=()");
        let _ = writeln!(
            s,
            "trap 'if (( ${{#ids[@]}} )); then echo \"submission failed: cancelling ${{ids[*]}}\" >&2; scancel \"${{ids[@]}}\" || true; fi' ERR"
        );
        let _ = writeln!(
            s,
            "submit() {{ local id; id=\"$(sbatch --parsable \"$@\" \"$script\")\"; echo \"${{id%%;*}}\"; }}"
        );
        let jobs = self.jobs();
        for (k, j) in jobs.iter().enumerate() {
            match j.after {
                None => {
                    let _ = writeln!(s, "j{k}=\"$(submit --array={})\"", j.array);
                    let _ = writeln!(s, "ids+=(\"$j{k}\")");
                    let _ = writeln!(s, "printf '%s\\t%s\\n' \"$j{k}\" {}", sh_quote(&j.label));
                }
                Some(p) => {
                    let _ = writeln!(
                        s,
                        "j{k}=\"$(submit --array={} --dependency=afterok:\"$j{p}\"_{} --kill-on-invalid-dep=no)\"",
                        j.array, jobs[p].array
                    );
                    let _ = writeln!(s, "ids+=(\"$j{k}\")");
                    let _ = writeln!(
                        s,
                        "printf '%s\\t%s\\tafterok:%s_%s\\n' \"$j{k}\" {} \"$j{p}\" {}",
                        sh_quote(&j.label),
                        jobs[p].array
                    );
                }
            }
        }
        if self.stateful {
            let chain: Vec<String> = (0..jobs.len()).map(|k| format!("$j{k}")).collect();
            let _ = writeln!(s, "echo \"# chain (afterok): {}\"", chain.join(" -> "));
        }
        s
    }

    /// Writes the script and submit.sh (executable), and makes the log and report directories.
    pub fn write_files(&self) -> Result<()> {
        for d in [&self.script_dir, &self.log_dir(), &self.reports_dir()] {
            std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
        }
        for (path, text) in [
            (self.script_path(), self.script()),
            (self.submit_path(), self.submit_script()),
        ] {
            crate::io::atomic::write_atomic_bytes(&path, text.as_bytes())?;
            #[cfg(unix)]
            {
                use std::os::unix::fs::PermissionsExt;
                std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755))
                    .with_context(|| format!("making {} executable", path.display()))?;
            }
        }
        Ok(())
    }
}

/// Submits the plan's jobs with sbatch (as submit.sh would) and prints a line per job.
fn submit(plan: &Plan) -> Result<()> {
    let mut ids: Vec<String> = Vec::new();
    let cancel = |ids: &[String]| -> String {
        if ids.is_empty() {
            return String::new();
        }
        let ok = Process::new("scancel")
            .args(ids)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        format!(
            " ({} the jobs already submitted: {})",
            if ok { "cancelled" } else { "could not cancel" },
            ids.join(" ")
        )
    };
    let jobs = plan.jobs();
    for j in &jobs {
        let mut args = vec!["--parsable".to_string(), format!("--array={}", j.array)];
        if let Some(p) = j.after {
            args.push(format!("--dependency=afterok:{}_{}", ids[p], jobs[p].array));
            args.push("--kill-on-invalid-dep=no".into());
        }
        args.push(plan.script_path().display().to_string());
        let shown = format!("sbatch {}", args.join(" "));
        let out = match Process::new("sbatch")
            .args(&args)
            .stdin(Stdio::null())
            .output()
        {
            Ok(o) => o,
            Err(e) => {
                let why = if e.kind() == std::io::ErrorKind::NotFound {
                    "not found on PATH (Slurm's client commands)".to_string()
                } else {
                    e.to_string()
                };
                return Err(anyhow!(
                    "{shown}: {why}{}; the scripts are written, submit later with bash {}",
                    cancel(&ids),
                    plan.submit_path().display()
                ));
            }
        };
        let stdout = String::from_utf8_lossy(&out.stdout);
        let id = stdout.trim().split(';').next().unwrap_or("").to_string();
        if !out.status.success() || id.is_empty() || !id.bytes().all(|b| b.is_ascii_digit()) {
            let stderr = String::from_utf8_lossy(&out.stderr);
            let line = stderr.lines().rfind(|l| !l.trim().is_empty()).map_or_else(
                || format!("printed {:?}", stdout.trim()),
                |l| l.trim().to_string(),
            );
            return Err(anyhow!(
                "{shown} failed ({}): {line}{}",
                out.status,
                cancel(&ids)
            ));
        }
        match j.after {
            Some(p) => println!("{id}\t{}\tafterok:{}_{}", j.label, ids[p], jobs[p].array),
            None => println!("{id}\t{}", j.label),
        }
        ids.push(id);
    }
    if plan.stateful {
        println!("# chain (afterok): {}", ids.join(" -> "));
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Quoting

/// `s` as one bash word: as is when it is only safe characters, else single-quoted
/// (`'` written as `'\''`).
pub fn sh_quote(s: &str) -> String {
    let safe = |c: char| c.is_ascii_alphanumeric() || "_@%+=:,./-".contains(c);
    if !s.is_empty() && s.chars().all(safe) {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

/// `s` as one argument of an `#SBATCH` line: sbatch splits those at blanks, ends them at
/// `#`, and reads `"…"` with `\"` and `\\` escapes.
pub fn sbatch_quote(s: &str) -> String {
    if s.chars().any(|c| c.is_whitespace() || "\"\\#'".contains(c)) {
        format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\""))
    } else {
        s.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fr(s: &str) -> FrameRange {
        FrameRange::parse(s).unwrap()
    }

    #[test]
    fn chunks_are_contiguous_keep_the_step_and_cover_exactly_the_frames() {
        for (range, chunks, size) in [
            ("4-11", Some(4), None),
            ("4-11", None, Some(2)),
            ("1-10", Some(3), None),
            ("1-10", None, Some(3)),
            ("1-10", None, Some(100)),
            ("0-20:3", Some(3), None),
            ("0-20:3", None, Some(2)),
            ("-7-5:2", Some(4), None),
            ("5", Some(1), None),
            ("1-8", Some(8), None),
        ] {
            let all = fr(range);
            let parts = split(all, chunks, size).unwrap();
            let joined: Vec<i64> = parts.iter().flat_map(|c| c.frames()).collect();
            assert_eq!(joined, all.frames(), "{range} {chunks:?} {size:?}: union");
            for (i, c) in parts.iter().enumerate() {
                assert_eq!(c.step, all.step);
                assert!(!c.frames().is_empty());
                assert_eq!(c.end, *c.frames().last().unwrap(), "end is a frame");
                // As --frames reads it back.
                assert_eq!(fr(&range_text(c)), *c);
                if i > 0 {
                    assert_eq!(c.start, parts[i - 1].end + all.step, "contiguous");
                }
            }
            if let Some(n) = chunks {
                assert_eq!(parts.len(), n);
                let lens: Vec<usize> = parts.iter().map(|c| c.frames().len()).collect();
                assert!(
                    lens.iter().max().unwrap() - lens.iter().min().unwrap() <= 1,
                    "{lens:?}"
                );
            }
            if let Some(s) = size {
                assert!(parts[..parts.len() - 1]
                    .iter()
                    .all(|c| c.frames().len() == s));
            }
        }
        assert_eq!(
            split(fr("4-11"), Some(4), None)
                .unwrap()
                .iter()
                .map(range_text)
                .collect::<Vec<_>>(),
            ["4-5", "6-7", "8-9", "10-11"]
        );
        assert_eq!(
            split(fr("1-10:2"), None, Some(2))
                .unwrap()
                .iter()
                .map(range_text)
                .collect::<Vec<_>>(),
            ["1-3:2", "5-7:2", "9-9:2"]
        );
        for (c, s, needle) in [
            (Some(9), None, "only 8 frame(s)"),
            (Some(0), None, "at least 1"),
            (None, Some(0), "at least 1"),
            (None, None, "--chunks N or --chunk-size N"),
            (Some(2), Some(2), "not both"),
        ] {
            let e = split(fr("4-11"), c, s).unwrap_err();
            assert_eq!(crate::cli::exit_code(&e), 2);
            assert!(e.to_string().contains(needle), "{e}");
        }
    }

    fn words(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    fn plan(w: Wrapped, a: SlurmArgs) -> Result<Plan> {
        Plan::new(
            &a,
            w,
            Path::new("/work dir"),
            PathBuf::from("/opt/iter fx/iterfx"),
        )
    }

    fn upres_wrapped(tokens: &[&str]) -> Wrapped {
        Wrapped {
            sub: Sub::Upres,
            tokens: words(tokens),
            frames: fr("4-11"),
            output: "shot".into(),
            stateful: true,
            input_is_pattern: true,
        }
    }

    /// Runs the script for chunk `k` with a stand-in binary that prints its arguments, one
    /// per line (bash required).
    fn script_argv(p: &Plan, k: usize) -> Vec<String> {
        let d = tempfile::tempdir().unwrap();
        let fake = d.path().join("fake-iterfx");
        std::fs::write(
            &fake,
            "#!/bin/sh\nfor a in \"$@\"; do printf '%s\\n' \"$a\"; done\n",
        )
        .unwrap();
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).unwrap();
        }
        let mut p = p.clone();
        p.iterfx = fake;
        // Reports go to a directory the test may create.
        p.out_dir = d.path().join("out");
        let script = d.path().join("s.sbatch");
        std::fs::write(&script, p.script()).unwrap();
        let out = Process::new("bash")
            .arg(&script)
            .arg(k.to_string())
            .env_remove("SLURM_ARRAY_TASK_ID")
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let got: Vec<String> = String::from_utf8_lossy(&out.stdout)
            .lines()
            .map(String::from)
            .collect();
        assert_eq!(
            got,
            p.chunk_args(k),
            "chunk {k}: the script runs chunk_args"
        );
        got
    }

    #[test]
    fn a_stateful_chain_script() {
        let w = upres_wrapped(&[
            "--input",
            "sim dir/it's_{:04}.ply",
            "--frames",
            "4-11",
            "--lambda-c=0.03125",
            "-o",
            "shot",
            "--report",
            "mine.json",
            "--start-from",
            "old/checkpoint.bin",
        ]);
        let a = SlurmArgs {
            chunk_size: Some(2),
            sbatch: words(&[
                "--partition=debug",
                "--time=01:00:00",
                "--comment=a \"b\" #c",
            ]),
            cpus_per_task: Some(3),
            ..Default::default()
        };
        let p = plan(w, a).unwrap();
        assert_eq!(p.chunks.len(), 4);
        assert_eq!(p.out_dir, PathBuf::from("/work dir/shot"));
        assert!(p.notes.iter().any(|n| n.contains("--report mine.json")));
        let s = p.script();
        assert!(s.starts_with("#!/bin/bash\n"));
        for line in [
            "#SBATCH --job-name=iterfx-upres",
            "#SBATCH \"--output=/work dir/shot/slurm/%x_%A_%a.out\"",
            "#SBATCH \"--chdir=/work dir\"",
            "#SBATCH --requeue",
            "#SBATCH --cpus-per-task=3",
            "#SBATCH --partition=debug",
            "#SBATCH --time=01:00:00",
            "#SBATCH \"--comment=a \\\"b\\\" #c\"",
            "ranges=(4-5 6-7 8-9 10-11)",
            "export RAYON_NUM_THREADS=3",
        ] {
            assert!(
                s.lines().any(|l| l == line),
                "missing line {line:?} in\n{s}"
            );
        }
        // #SBATCH lines come before the first command (sbatch stops reading them there).
        let first_cmd = s.lines().position(|l| l == "set -euo pipefail").unwrap();
        assert!(s.lines().skip(first_cmd).all(|l| !l.starts_with("#SBATCH")));
        // The argument with a space and a single quote is one word.
        assert!(s.contains("'sim dir/it'\\''s_{:04}.ply'"), "{s}");
        assert!(s.contains("'/opt/iter fx/iterfx' upres"), "{s}");

        let k0 = script_argv(&p, 0);
        assert!(k0.contains(&"sim dir/it's_{:04}.ply".to_string()));
        assert!(k0.contains(&"--frames=4-5".to_string()));
        assert!(k0.contains(&"--resume".to_string()));
        assert_eq!(k0.iter().filter(|t| t.starts_with("--frames")).count(), 1);
        assert!(
            !k0.iter().any(|t| t == "mine.json"),
            "the user's --report is replaced"
        );
        // The user's hand-over goes to chunk 0 only; later chunks start from the output.
        let at = k0.iter().position(|t| t == "--start-from").unwrap();
        assert_eq!(k0[at + 1], "old/checkpoint.bin");
        for k in 1..4 {
            let a = script_argv(&p, k);
            let at = a.iter().position(|t| t == "--start-from").unwrap();
            assert!(a[at + 1].ends_with("/out"), "{a:?}");
            assert_eq!(a.iter().filter(|t| *t == "--start-from").count(), 1);
            assert!(!a.iter().any(|t| t == "old/checkpoint.bin"));
        }
        let k3 = p.chunk_args(3);
        assert!(k3.contains(&"--frames=10-11".to_string()));
        assert!(k3.contains(&"--report=/work dir/shot/reports/chunk_10-11.json".to_string()));
        assert!(k3.contains(&"/work dir/shot".to_string()));
        // The chain: one-element arrays, each afterok on the one before.
        let jobs = p.jobs();
        assert_eq!(jobs.len(), 4);
        assert_eq!((jobs[0].array.as_str(), jobs[0].after), ("0", None));
        assert_eq!((jobs[3].array.as_str(), jobs[3].after), ("3", Some(2)));
        let sub = p.submit_script();
        assert!(sub.contains("j0=\"$(submit --array=0)\""), "{sub}");
        assert!(sub.contains(
            "j2=\"$(submit --array=2 --dependency=afterok:\"$j1\"_1 --kill-on-invalid-dep=no)\""
        ));
        assert!(sub.contains("# chain (afterok): $j0 -> $j1 -> $j2 -> $j3"));
        // A chunk number beyond the table is refused.
        let out = Process::new("bash")
            .arg("-c")
            .arg(p.script().replace("exec ", "echo "))
            .arg("s")
            .arg("4")
            .env_remove("SLURM_ARRAY_TASK_ID")
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2));
    }

    #[test]
    fn a_stateless_array_script() {
        let w = Wrapped {
            sub: Sub::Decompose,
            tokens: words(&[
                "--focal-stack",
                "seq/{:04}/",
                "--frames",
                "1-8",
                "-o",
                "out/{:04}/",
                "--resume",
            ]),
            frames: fr("1-8"),
            output: "out/{:04}/".into(),
            stateful: false,
            input_is_pattern: true,
        };
        let a = SlurmArgs {
            chunks: Some(8),
            max_running: Some(2),
            job_name: Some("my shot".into()),
            ..Default::default()
        };
        let p = plan(w.clone(), a).unwrap();
        assert_eq!(p.out_dir, PathBuf::from("/work dir/out"));
        let s = p.script();
        for line in [
            "#SBATCH \"--job-name=my shot\"",
            "#SBATCH --requeue",
            "ranges=(1-1 2-2 3-3 4-4 5-5 6-6 7-7 8-8)",
        ] {
            assert!(
                s.lines().any(|l| l == line),
                "missing line {line:?} in\n{s}"
            );
        }
        assert!(!s.contains("cpus-per-task") && !s.contains("RAYON_NUM_THREADS"));
        assert!(!s.contains("--start-from"), "no hand-over in an array");
        assert!(s.contains("'seq/{:04}/'"), "braces are quoted: {s}");
        let a5 = script_argv(&p, 5);
        assert_eq!(a5.iter().filter(|t| *t == "--resume").count(), 1);
        assert!(a5.contains(&"--frames=6-6".to_string()));
        assert!(a5.iter().any(|t| t.ends_with("/reports/chunk_6-6.json")));
        let jobs = p.jobs();
        assert_eq!(jobs.len(), 1);
        assert_eq!(jobs[0].array, "0-7%2");
        assert!(p.submit_script().contains("j0=\"$(submit --array=0-7%2)\""));
        assert!(!p.submit_script().contains("--dependency"));

        // 1-frame chunks of a non-pattern input into a plain directory would be written
        // elsewhere than the whole run's frames: refused.
        let mut plain = w.clone();
        plain.output = "out".into();
        plain.input_is_pattern = false;
        let e = plan(
            plain,
            SlurmArgs {
                chunks: Some(8),
                ..Default::default()
            },
        )
        .unwrap_err();
        assert_eq!(crate::cli::exit_code(&e), 2);
        assert!(e.to_string().contains("'out/{:04}/'"), "{e}");
        // --max-running is for arrays.
        let e = plan(
            upres_wrapped(&["--frames", "4-11"]),
            SlurmArgs {
                chunks: Some(2),
                max_running: Some(1),
                ..Default::default()
            },
        )
        .unwrap_err();
        assert!(e.to_string().contains("--max-running"), "{e}");
        // Options the farm sets itself.
        let e = plan(
            upres_wrapped(&["--frames", "4-11"]),
            SlurmArgs {
                chunks: Some(2),
                sbatch: words(&["--array=0-3"]),
                ..Default::default()
            },
        )
        .unwrap_err();
        assert!(e.to_string().contains("--array"), "{e}");
    }

    #[test]
    fn focal_stack_chunks_resume_and_report_per_range() {
        let w = Wrapped {
            sub: Sub::FocalStack,
            tokens: words(&[
                "--rgbd",
                "c_{:04}.png",
                "d_{:04}.exr",
                "-o",
                "st/{:04}/",
                "--frames=1-4",
            ]),
            frames: fr("1-4"),
            output: "st/{:04}/".into(),
            stateful: false,
            input_is_pattern: true,
        };
        let p = plan(
            w,
            SlurmArgs {
                chunk_size: Some(2),
                ..Default::default()
            },
        )
        .unwrap();
        // focal-stack runs on the frame loop: its tasks resume and report like decompose's.
        assert!(p.resume && p.report);
        let args = p.chunk_args(1);
        assert_eq!(
            &args[..6],
            &words(&[
                "focal-stack",
                "--rgbd",
                "c_{:04}.png",
                "d_{:04}.exr",
                "-o",
                "st/{:04}/"
            ])[..]
        );
        assert!(
            args.contains(&"--frames".to_string()) || args.iter().any(|a| a == "--frames=3-4"),
            "{args:?}"
        );
        assert!(
            args.iter().any(|a| a == "3-4" || a == "--frames=3-4"),
            "{args:?}"
        );
        assert!(args.iter().any(|a| a == "--resume"), "{args:?}");
        assert!(!args.iter().any(|a| a == "--start-from"), "{args:?}");
    }

    #[test]
    fn quoting() {
        assert_eq!(sh_quote("--frames=4-11"), "--frames=4-11");
        assert_eq!(sh_quote(""), "''");
        assert_eq!(sh_quote("a b"), "'a b'");
        assert_eq!(sh_quote("it's"), "'it'\\''s'");
        assert_eq!(sh_quote("$HOME"), "'$HOME'");
        assert_eq!(sh_quote("~"), "'~'");
        assert_eq!(sh_quote("{:04}"), "'{:04}'");
        assert_eq!(sbatch_quote("--partition=debug"), "--partition=debug");
        assert_eq!(sbatch_quote("--job-name=a b#c"), "\"--job-name=a b#c\"");
        assert_eq!(sbatch_quote("--comment=x\\\"y"), "\"--comment=x\\\\\\\"y\"");
        // bash reads sh_quote back as the same word.
        let tricky = "a 'b' \"c\" $d `e` \\f\n{g,h} *";
        let out = Process::new("bash")
            .arg("-c")
            .arg(format!("printf '%s' {}", sh_quote(tricky)))
            .output()
            .unwrap();
        assert_eq!(String::from_utf8_lossy(&out.stdout), tricky);
    }

    #[test]
    fn output_dirs_of_patterns() {
        assert_eq!(output_dir("out/{:04}/"), PathBuf::from("out"));
        assert_eq!(output_dir("a/b/frame_{:04}"), PathBuf::from("a/b"));
        assert_eq!(output_dir("{:04}/"), PathBuf::from("."));
        assert_eq!(output_dir("/{:04}/"), PathBuf::from("/"));
        assert_eq!(output_dir("shot"), PathBuf::from("shot"));
    }

    #[test]
    fn the_command_goes_after_the_double_dash() {
        use clap::Parser;
        let ok = crate::cli::Cli::try_parse_from([
            "iterfx",
            "farm",
            "slurm",
            "--chunks",
            "4",
            "--sbatch",
            "--partition=debug",
            "--",
            "upres",
            "--frames",
            "4-11",
            "--chunks",
            "x",
        ])
        .unwrap();
        let crate::cli::Command::Farm(f) = ok.command else {
            panic!("farm")
        };
        let Engine::Slurm(s) = f.engine;
        assert_eq!(s.chunks, Some(4));
        assert_eq!(s.sbatch, ["--partition=debug"]);
        assert!(s.stray.is_empty());
        assert_eq!(s.command, ["upres", "--frames", "4-11", "--chunks", "x"]);
        // Without `--` the words are caught, for a one-line error.
        let no_dash = crate::cli::Cli::try_parse_from([
            "iterfx", "farm", "slurm", "--chunks", "4", "upres", "--frames", "4-11",
        ])
        .unwrap();
        let crate::cli::Command::Farm(f) = no_dash.command else {
            panic!("farm")
        };
        let Engine::Slurm(s) = f.engine;
        assert_eq!(s.stray.first().map(String::as_str), Some("upres"));
        let e = slurm(&s).unwrap_err();
        assert_eq!(crate::cli::exit_code(&e), 2);
        assert!(e.to_string().contains("after `--`"), "{e}");
        // Not a frame subcommand.
        for bad in [
            &["demo"][..],
            &["smoke", "basis"],
            &["upres", "--nope"],
            &["upres", "--print-config"],
        ] {
            let e = Wrapped::resolve(&words(bad), Path::new("/nonexistent")).unwrap_err();
            assert_eq!(crate::cli::exit_code(&e), 2, "{bad:?}: {e}");
        }
    }

    #[test]
    fn a_stateful_chain_needs_start_from_in_the_subcommand() {
        // Every stateful subcommand that chains must accept --start-from and --resume.
        for sub in [Sub::Upres, Sub::Smoke, Sub::Decompose] {
            assert!(
                has_flag(sub, "start-from") && has_flag(sub, "resume") && has_flag(sub, "report")
            );
        }
    }
}
