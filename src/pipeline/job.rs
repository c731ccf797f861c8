//! What a subcommand implements to run in the frame loop of [`super::run`]: a [`Read`]er of
//! frame inputs (called on a read-ahead thread), a [`Job`] that steps through frames and
//! owns the solver state, and a [`Write`]r of frame outputs (called on the output thread).

use crate::io::checkpoint::Checkpoint;
use anyhow::Result;
use serde_json::Value;
use std::path::PathBuf;

/// Reads frame inputs. Shared with the read-ahead thread, so `&self` only.
pub trait Read: Sync {
    type Input: Send;
    /// One frame's input; errors name the frame and the file.
    fn read(&self, frame: i64) -> Result<Self::Input>;
    /// The identity of the input as a whole (what a checkpoint or stamp is valid for): for
    /// files, their sizes and content hashes at `frame` — never a path as typed.
    fn identity(&self, frame: i64) -> Result<Value>;
    /// The first frame of the input sequence when it can be told (the lowest frame on
    /// disk, the scene's first frame); `None` when it cannot.
    fn sequence_start(&self) -> Option<i64>;
}

/// How a job moves through frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stepping {
    /// Frames are independent: a frame can be computed alone, in any order.
    Stateless,
    /// Each frame continues from the state after the frame before it in the range (the
    /// range's step is the gap between frames read).
    Stateful,
    /// Stateful, and every frame is simulated whatever the range's step; the range says
    /// which frames are written (smoke).
    EveryFrame,
}

/// What stepping one frame gives.
pub struct Stepped<F> {
    /// What the writer writes for this frame (`None`: nothing, e.g. a frame simulated to
    /// reach the range but not written).
    pub output: Option<F>,
    /// The frame's report entry (an object; the runner adds its timings).
    pub entry: Value,
    /// Warnings of this frame, each naming it.
    pub warnings: Vec<String>,
}

/// Where the frame is in the run.
#[derive(Clone, Copy, Debug)]
pub struct FrameContext {
    pub frame: i64,
    /// The frame whose state this step continues from (`None` on the first frame of a
    /// sequence, or after the state was lost).
    pub previous: Option<i64>,
    /// Whether this frame's outputs are written.
    pub write: bool,
    /// Whether this is the last frame of the run.
    pub last: bool,
}

/// A subcommand's solver state and frame step.
pub trait Job {
    type Input: Send;
    type Output: Send;
    /// `"upres"`, `"smoke"`, `"decompose"`: checkpoints of one kind are refused by another.
    fn kind(&self) -> &'static str;
    /// The resolved solver parameters (the fingerprint and the report record them).
    fn params(&self) -> Value;
    /// What the report records as `params` [default: [`Job::params`]] — e.g. every
    /// resolved setting, as `--print-config` prints them.
    fn report_params(&self) -> Value {
        self.params()
    }
    fn stepping(&self) -> Stepping;
    fn step(&mut self, ctx: FrameContext, input: Self::Input) -> Result<Stepped<Self::Output>>;
    /// Everything needed to continue bit-exactly (stateful jobs).
    fn save(&self) -> Checkpoint {
        Checkpoint::default()
    }
    /// Restores what [`Job::save`] wrote into a job built with the same parameters.
    fn restore(&mut self, _ck: &Checkpoint) -> Result<(), String> {
        Ok(())
    }
    /// End of the run: warnings that summarise it (e.g. solver caps hit on many frames).
    fn finish(&mut self) -> Vec<String> {
        Vec::new()
    }
}

/// Writes frame outputs; moved to the output thread.
pub trait Write: Send {
    type Output: Send;
    /// Writes one frame's files (atomically) and returns their paths.
    fn write(&mut self, frame: i64, output: Self::Output) -> Result<Vec<PathBuf>>;
    /// The directory that holds `frame`'s outputs (stamps of stateless frames go there,
    /// and stale temporary files of the frame's outputs are removed from it on resume).
    fn frame_dir(&self, frame: i64) -> PathBuf;
    /// Whether a file name in [`Write::frame_dir`] is one of `frame`'s outputs.
    fn is_output_of(&self, name: &str, frame: i64) -> bool;
}
