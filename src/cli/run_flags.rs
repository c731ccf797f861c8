//! The run flags every subcommand shares (frame range, resume, hand-over between chunks,
//! checkpoints, report), and their mapping onto [`crate::pipeline::RunConfig`]. They are
//! config-file keys like every flag; [`split_config`] separates them from the solver's.

use crate::pipeline::{usage, FrameRange, RunConfig};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::path::{Path, PathBuf};

fn is_false(b: &bool) -> bool {
    !*b
}

/// Flags as typed (`None`: not given).
#[derive(clap::Args, Debug, Default, Clone, Serialize)]
pub struct RunFlags {
    /// Inclusive frame range: A-B or A-B:STEP.
    #[arg(long, value_name = "A-B[:S]", help_heading = "Frames and farm")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frames: Option<String>,
    /// Skip (with a warning in the report) frames whose input file is missing instead of failing.
    #[arg(long, help_heading = "Frames and farm")]
    #[serde(skip_serializing_if = "is_false")]
    pub skip_missing: bool,
    /// Continue an interrupted run in the same directory: stateful runs from DIR/checkpoint.bin, others skip the frames whose outputs and stamp match. Refused (exit 2) if it was made with other parameters or input.
    #[arg(long, help_heading = "Frames and farm")]
    #[serde(skip_serializing_if = "is_false")]
    pub resume: bool,
    /// Start a chunk from the state another chunk left: a checkpoint file, or a directory holding checkpoint.bin; its state must be of the frame just before --frames.
    #[arg(long, value_name = "CHECKPOINT|DIR", help_heading = "Frames and farm")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub start_from: Option<String>,
    /// A range that starts after the sequence's first frame without --start-from: simulate the frames before it (not written) instead of refusing.
    #[arg(long, help_heading = "Frames and farm")]
    #[serde(skip_serializing_if = "is_false")]
    pub simulate_prefix: bool,
    /// First frame of the sequence, where stateful runs start from nothing [default: the lowest frame on disk; smoke: 1].
    #[arg(
        long,
        value_name = "N",
        allow_hyphen_values = true,
        help_heading = "Frames and farm"
    )]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sequence_start: Option<i64>,
    /// Stateful runs: write DIR/checkpoint.bin every N frames and after the last (0: never) [default: 1].
    #[arg(long, value_name = "N", help_heading = "Frames and farm")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub checkpoint_every: Option<usize>,
    /// Write the run report (JSON, plus its per-frame JSON Lines log FILE.jsonl) here [default: DIR/report.json].
    #[arg(long, value_name = "FILE", help_heading = "Frames and farm")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub report: Option<String>,
}

/// The run flags resolved (defaults, then the config file, then the flags).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunFields {
    pub frames: Option<String>,
    pub skip_missing: bool,
    pub resume: bool,
    pub start_from: Option<String>,
    pub simulate_prefix: bool,
    pub sequence_start: Option<i64>,
    pub checkpoint_every: usize,
    pub report: Option<String>,
}

impl Default for RunFields {
    fn default() -> Self {
        RunFields {
            frames: None,
            skip_missing: false,
            resume: false,
            start_from: None,
            simulate_prefix: false,
            sequence_start: None,
            checkpoint_every: 1,
            report: None,
        }
    }
}

impl RunFields {
    /// The pipeline's run settings: `frames` is the range to use when none was given
    /// (`None`: a range is required), `dir` the run directory, `report` the default report.
    pub fn config(
        &self,
        default_frames: Option<FrameRange>,
        dir: &Path,
        default_report: Option<PathBuf>,
    ) -> anyhow::Result<RunConfig> {
        let frames = match (&self.frames, default_frames) {
            (Some(f), _) => FrameRange::parse(f).map_err(usage)?,
            (None, Some(r)) => r,
            (None, None) => {
                return Err(usage(
                    "--frames A-B is required when an input is a frame pattern",
                ))
            }
        };
        let mut c = RunConfig::new(frames, dir.to_path_buf());
        c.report = self.report.as_ref().map(PathBuf::from).or(default_report);
        c.resume = self.resume;
        c.skip_missing = self.skip_missing;
        c.checkpoint_every = self.checkpoint_every;
        c.start_from = self.start_from.as_ref().map(PathBuf::from);
        c.simulate_prefix = self.simulate_prefix;
        c.sequence_start = self.sequence_start;
        Ok(c)
    }
}

/// The keys of a struct's default serialisation.
fn keys_of<T: Serialize + Default>() -> Vec<String> {
    match serde_json::to_value(T::default()).expect("serialises") {
        Value::Object(m) => m.keys().cloned().collect(),
        _ => Vec::new(),
    }
}

/// Splits one merged parameter object into the run fields, the subcommand's output fields
/// `O` and the solver's parameters `P` (which gets every other key, so an unknown key is
/// reported by its `deny_unknown_fields`).
pub fn split_config<P, O>(merged: Value) -> anyhow::Result<(P, O, RunFields)>
where
    P: DeserializeOwned,
    O: DeserializeOwned + Serialize + Default,
{
    let Value::Object(mut all) = merged else {
        return Err(usage("parameters: not an object"));
    };
    let mut take = |keys: Vec<String>| -> Value {
        Value::Object(
            keys.iter()
                .filter_map(|k| all.remove(k).map(|v| (k.clone(), v)))
                .collect(),
        )
    };
    let run = take(keys_of::<RunFields>());
    let out = take(keys_of::<O>());
    fn de<T: DeserializeOwned>(v: Value) -> anyhow::Result<T> {
        crate::io::json::from_value(v).map_err(|e| usage(format!("parameters: {e}")))
    }
    Ok((de(Value::Object(all))?, de(out)?, de(run)?))
}

/// The defaults of solver `P`, output fields `O` and the run fields as one object.
pub fn merged_defaults<P: Serialize + Default, O: Serialize + Default>() -> Value {
    merged(&P::default(), &O::default(), &RunFields::default())
}

/// Solver parameters, output fields and run fields as one object (what `--print-config`
/// prints and the report records; keys = flag names).
pub fn merged(params: &impl Serialize, outputs: &impl Serialize, run: &RunFields) -> Value {
    let mut v = serde_json::to_value(params).expect("serialises");
    for extra in [
        serde_json::to_value(outputs).expect("serialises"),
        serde_json::to_value(run).expect("serialises"),
    ] {
        if let (Value::Object(a), Value::Object(b)) = (&mut v, extra) {
            a.extend(b);
        }
    }
    v
}
