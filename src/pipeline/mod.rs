//! Frame sequences, the run report, and the frame loop with `--resume` (SPEC §1).
//! Formats live in `io`; solvers never see this module.

pub mod frames;
pub mod report;

pub use frames::{FramePattern, FrameRange};
pub use report::Report;

/// An error in what the user asked for (flags, config, parameters): exit code 2.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

/// Shorthand for a usage error as an `anyhow::Error`.
pub fn usage(msg: impl Into<String>) -> anyhow::Error {
    anyhow::Error::new(UsageError(msg.into()))
}
