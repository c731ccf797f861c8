//! Frame sequences, the run report, and the one frame loop of every subcommand:
//! a subcommand implements [`job::Read`], [`job::Job`] and [`job::Write`]; [`run::run`]
//! owns the range, read-ahead, the ordered output thread, `--skip-missing`, `--resume`,
//! checkpoints, hand-over between chunks, progress and the report. Formats live in `io`;
//! solvers never see this module.

pub mod fingerprint;
pub mod frames;
pub mod job;
pub mod report;
pub mod run;
#[cfg(test)]
mod tests;

pub use fingerprint::Fingerprint;
pub use frames::{FramePattern, FrameRange};
pub use job::{FrameContext, Job, Read, Stepped, Stepping, Write};
pub use report::Report;
pub use run::{run, NoProgress, Progress, RunConfig};

/// An error in what the user asked for (flags, config, parameters): exit code 2.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

/// Shorthand for a usage error as an `anyhow::Error`.
pub fn usage(msg: impl Into<String>) -> anyhow::Error {
    anyhow::Error::new(UsageError(msg.into()))
}
