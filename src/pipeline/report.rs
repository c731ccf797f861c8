//! The machine-readable run report (`--report FILE`): parameters, per-frame timings by
//! stage, counts, solver logs, warnings. Written atomically at the end of a run (and
//! after every frame, so a killed run leaves a valid report of what it finished).

use crate::io::atomic::write_atomic_bytes;
use serde::Serialize;
use serde_json::Value;
use std::path::{Path, PathBuf};

#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub tool: String,
    pub version: String,
    pub git: String,
    pub command_line: Vec<String>,
    pub threads: usize,
    pub params: Value,
    pub frames: Vec<Value>,
    pub warnings: Vec<String>,
    pub total_s: f64,
    #[serde(skip)]
    pub path: Option<PathBuf>,
}

pub const VERSION: &str = env!("CARGO_PKG_VERSION");
pub const GIT_HASH: &str = match option_env!("ITERFX_GIT_HASH") {
    Some(h) => h,
    None => "unknown",
};

impl Report {
    pub fn new(tool: &str, params: Value, path: Option<PathBuf>) -> Self {
        Report {
            tool: tool.to_string(),
            version: VERSION.to_string(),
            git: GIT_HASH.to_string(),
            command_line: std::env::args().collect(),
            threads: rayon::current_num_threads(),
            params,
            frames: Vec::new(),
            warnings: Vec::new(),
            total_s: 0.0,
            path,
        }
    }

    pub fn warn(&mut self, msg: String) {
        log::warn!("{msg}");
        self.warnings.push(msg);
    }

    /// Write the report if a path was given.
    pub fn save(&self) -> Result<(), crate::io::IoError> {
        if let Some(p) = &self.path {
            write_json(p, self)?;
        }
        Ok(())
    }
}

pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), crate::io::IoError> {
    let mut bytes = serde_json::to_vec_pretty(value).expect("reports serialise");
    bytes.push(b'\n');
    write_atomic_bytes(path, &bytes)
}
