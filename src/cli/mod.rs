//! Command line: clap definitions per subcommand, logging/progress setup, and the one
//! exit-code policy: 0 success, 1 runtime failure, 2 usage/config error. Every error
//! prints as one line, its causes joined with `: `. `iterfx diff` follows `cmp`/`diff`
//! instead: 0 same, 1 different, 2 trouble (usage, or a missing or unreadable file).

pub mod config;
pub mod decompose;
pub mod demo;
pub mod diff;
pub mod enums;
pub mod farm;
pub mod focal_stack;
pub mod progress;
pub mod run_flags;
pub mod smoke;
pub mod upres;

use crate::pipeline::UsageError;
use clap::{FromArgMatches, Parser, Subcommand};
use std::ffi::OsString;
use std::process::ExitCode;

/// The version and commit `iterfx --version` prints (also `iterfx-bench --version`).
pub const VERSION: &str = concat!(
    env!("CARGO_PKG_VERSION"),
    " (",
    env!("ITERFX_GIT_HASH"),
    ")"
);

#[derive(Parser, Debug)]
#[command(
    name = "iterfx",
    version = VERSION,
    about = "Iterative solvers for physics-based effects and multifocal displays",
    long_about = "Iterative solvers for physics-based effects and multifocal displays \
                  (O. Mercier, 2018), as batch processors of frame directories.\n\n\
                  Run a subcommand without inputs to process its embedded default scene."
)]
pub struct Cli {
    /// No progress bars or info messages (errors and warnings still print).
    #[arg(short, long, global = true)]
    pub quiet: bool,
    /// More messages (-v: debug).
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Split a focal stack (or RGB-D) onto the planes of a multifocal display (thesis ch. 4).
    Decompose(Box<decompose::Args>),
    /// Add fine surface waves to a coarse particle liquid simulation (thesis ch. 2).
    Upres(Box<upres::Args>),
    /// Model-reduced smoke with local divergence-free bases (thesis ch. 3), 2D and 3D.
    Smoke(smoke::Args),
    /// Synthesise a focal stack from RGB + depth with thin-lens defocus (ground truths).
    FocalStack(focal_stack::Args),
    /// Run every subcommand on its embedded default scene and print where outputs went.
    Demo(demo::Args),
    /// Run a command on a render farm: Slurm job arrays and chains of chunks (docs/farm.md).
    Farm(farm::Args),
    /// Compare two outputs within tolerances (regression checks; docs/diff.md).
    Diff(diff::Args),
}

/// The command line: [`Cli`] with negative numbers accepted as values everywhere, so that
/// `--lambda-c -1` reaches the parameter checks and is refused there by name.
pub fn command() -> clap::Command {
    fn negatives(c: clap::Command) -> clap::Command {
        c.allow_negative_numbers(true).mut_subcommands(negatives)
    }
    negatives(<Cli as clap::CommandFactory>::command())
}

/// Keeps freed heap memory in the process instead of returning it to the kernel after
/// every large free (glibc's defaults trim the heap top beyond 128 KiB and map blocks of
/// 128 KiB or more separately). The solvers allocate and free per-iteration buffers of a
/// few hundred KiB thousands of times; with the defaults each one came back as fresh,
/// zero-filled pages (page faults were most of upres's system time). Only the allocator's
/// policy changes, never a result. Public for `iterfx-bench`, whose timings must see the
/// same allocator policy as `iterfx`.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator tuning parameters; called before any thread
    // other than the main one exists.
    unsafe {
        libc::mallopt(libc::M_TRIM_THRESHOLD, 256 << 20);
        libc::mallopt(libc::M_MMAP_THRESHOLD, 64 << 20);
    }
}

/// Parse, run, and map the result to an exit code.
pub fn main<I, T>(args: I) -> ExitCode
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    let cli = match command()
        .try_get_matches_from(args)
        .and_then(|m| Cli::from_arg_matches(&m))
    {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    progress::init_logging(cli.quiet, cli.verbose);
    keep_freed_memory();
    log::debug!(
        "iterfx {} ({})",
        env!("CARGO_PKG_VERSION"),
        env!("ITERFX_GIT_HASH")
    );
    let done = |r: anyhow::Result<()>| r.map(|()| ExitCode::SUCCESS);
    let dispatch = move || match cli.command {
        Command::Decompose(a) => done(decompose::run(&a)),
        Command::Upres(a) => done(upres::run(&a)),
        Command::Smoke(a) => done(smoke::run(a)),
        Command::FocalStack(a) => done(focal_stack::run(&a)),
        Command::Demo(a) => done(demo::run(&a)),
        Command::Farm(a) => done(farm::run(&a)),
        // Its own exit codes (0 same, 1 different, 2 trouble), as cmp and diff.
        Command::Diff(a) => Ok(diff::run(&a)),
    };
    // Every command runs on a pool worker (RAYON_NUM_THREADS or all cores): parallel loops
    // called from the main thread would each be injected into the pool while the main
    // thread sleeps, two context switches per loop — hundreds per upres frame, 28k context
    // switches and +45 % wall time on a 1-thread double_drop run. Output is the same.
    let result = match rayon::ThreadPoolBuilder::new().build() {
        Ok(pool) => pool.install(dispatch),
        Err(e) => Err(anyhow::anyhow!("thread pool: {e}")),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {}", one_line(&e));
            ExitCode::from(exit_code(&e))
        }
    }
}

/// The error chain on one line.
pub use crate::pipeline::run::one_line;

/// 2 for usage/config errors anywhere in the chain, else 1.
pub fn exit_code(e: &anyhow::Error) -> u8 {
    let usage = e.chain().any(|c| {
        c.downcast_ref::<UsageError>().is_some()
            || c.downcast_ref::<crate::decompose::solve::SolveError>()
                .is_some()
    });
    if usage {
        2
    } else {
        1
    }
}
