//! The machine-readable run report (`--report FILE`): parameters, per-frame timings by
//! stage, counts, solver logs, warnings.
//!
//! Written incrementally at a constant cost per frame: each frame's entry (and each warning)
//! is appended as one line to `FILE`'s JSON Lines log (`report.json` → `report.jsonl`), and
//! `FILE` itself — one JSON document with every frame — is written atomically when the run
//! starts (`"complete": false`, no frames yet) and when it ends. A killed run therefore
//! leaves a valid `FILE` and a log whose complete lines are every frame it finished; a
//! resumed run keeps the log's earlier frames.

use crate::io::atomic::write_atomic_bytes;
use crate::io::IoError;
use serde::Serialize;
use serde_json::{json, Value};
use std::io::Write as _;
use std::path::{Path, PathBuf};

#[derive(Debug, Serialize)]
pub struct Report {
    pub tool: String,
    pub version: String,
    pub git: String,
    pub command_line: Vec<String>,
    pub threads: usize,
    pub params: Value,
    /// Frame range, resume and hand-over settings of the run (see `pipeline::RunConfig`).
    pub run: Value,
    pub frames: Vec<Value>,
    pub warnings: Vec<String>,
    pub total_s: f64,
    /// False until the run has ended (successfully or not).
    pub complete: bool,
    /// The error that ended the run, if one did.
    pub error: Option<String>,
    #[serde(skip)]
    pub path: Option<PathBuf>,
    #[serde(skip)]
    log: Option<std::fs::File>,
}

pub const VERSION: &str = env!("CARGO_PKG_VERSION");
pub const GIT_HASH: &str = match option_env!("ITERFX_GIT_HASH") {
    Some(h) => h,
    None => "unknown",
};

/// The JSON Lines log beside a report file.
pub fn log_path(report: &Path) -> PathBuf {
    match report.extension() {
        Some(e) if e == "json" => report.with_extension("jsonl"),
        _ => {
            let mut s = report.as_os_str().to_os_string();
            s.push(".jsonl");
            PathBuf::from(s)
        }
    }
}

impl Report {
    pub fn new(tool: &str, params: Value, path: Option<PathBuf>) -> Self {
        Report {
            tool: tool.to_string(),
            version: VERSION.to_string(),
            git: GIT_HASH.to_string(),
            command_line: std::env::args().collect(),
            threads: rayon::current_num_threads(),
            params,
            run: Value::Null,
            frames: Vec::new(),
            warnings: Vec::new(),
            total_s: 0.0,
            complete: false,
            error: None,
            path,
            log: None,
        }
    }

    /// Opens the log. With `keep`, an earlier run's log is rewritten with its warnings and
    /// the frame entries for which `keep(frame)` is true (frames of earlier chunks, frames a
    /// resumed run does not recompute); a torn line (a kill mid-write) is dropped. Without,
    /// the log starts empty.
    pub fn open(&mut self, keep: Option<&dyn Fn(i64) -> bool>) -> Result<(), IoError> {
        let Some(path) = &self.path else {
            return Ok(());
        };
        let log = log_path(path);
        let mut kept = String::new();
        if let (Some(keep), Ok(text)) = (keep, std::fs::read_to_string(&log)) {
            for line in text.lines() {
                let Ok(v) = serde_json::from_str::<Value>(line) else {
                    continue;
                };
                if let Some(w) = v.get("warning").and_then(Value::as_str) {
                    self.warnings.push(w.to_string());
                } else {
                    match v.get("frame").and_then(Value::as_i64) {
                        Some(f) if keep(f) => self.frames.push(v),
                        _ => continue,
                    }
                }
                kept.push_str(line);
                kept.push('\n');
            }
        }
        write_atomic_bytes(&log, kept.as_bytes())?;
        let f = std::fs::OpenOptions::new()
            .append(true)
            .open(&log)
            .map_err(|e| IoError::write(&log, "open for appending", e))?;
        self.log = Some(f);
        self.save()
    }

    fn append(&mut self, v: &Value) -> Result<(), IoError> {
        if let (Some(f), Some(p)) = (&mut self.log, &self.path) {
            let mut line = v.to_string();
            line.push('\n');
            f.write_all(line.as_bytes())
                .map_err(|e| IoError::write(&log_path(p), "append", e))?;
        }
        Ok(())
    }

    /// Adds a warning (logged, kept in the report and appended to the log; one the report
    /// already holds, e.g. from the run a resume continues, is only logged).
    pub fn warn(&mut self, msg: String) -> Result<(), IoError> {
        log::warn!("{msg}");
        if self.warnings.contains(&msg) {
            return Ok(());
        }
        self.append(&json!({ "warning": msg }))?;
        self.warnings.push(msg);
        Ok(())
    }

    /// Adds one frame's entry (appended to the log: constant cost per frame).
    pub fn push_frame(&mut self, entry: Value) -> Result<(), IoError> {
        self.append(&entry)?;
        self.frames.push(entry);
        Ok(())
    }

    /// Writes the whole report to its file (if a path was given).
    pub fn save(&self) -> Result<(), IoError> {
        if let Some(p) = &self.path {
            write_json(p, self)?;
        }
        Ok(())
    }
}

pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), IoError> {
    let mut bytes = serde_json::to_vec_pretty(value).expect("reports serialise");
    bytes.push(b'\n');
    write_atomic_bytes(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_log_keeps_earlier_frames_and_drops_a_torn_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("report.json");
        assert_eq!(log_path(&path), dir.path().join("report.jsonl"));
        assert_eq!(log_path(Path::new("r.txt")), PathBuf::from("r.txt.jsonl"));
        let mut r = Report::new("t", json!({}), Some(path.clone()));
        r.open(None).unwrap();
        for f in 0..4 {
            r.push_frame(json!({"frame": f})).unwrap();
        }
        r.warn("w".into()).unwrap();
        drop(r);
        // A kill mid-line leaves a torn line at the end.
        let mut t = std::fs::read_to_string(log_path(&path)).unwrap();
        t.push_str("{\"frame\": 4, \"x\"");
        std::fs::write(log_path(&path), t).unwrap();
        // The report file itself is valid JSON, not yet complete.
        let v: Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        assert_eq!(v["complete"], false);

        let mut r = Report::new("t", json!({}), Some(path.clone()));
        r.open(Some(&|f| f != 1 && f != 3)).unwrap();
        assert_eq!(r.frames.len(), 2);
        assert_eq!(r.warnings, ["w"]);
        r.push_frame(json!({"frame": 1})).unwrap();
        r.push_frame(json!({"frame": 3})).unwrap();
        r.complete = true;
        r.save().unwrap();
        let lines = std::fs::read_to_string(log_path(&path)).unwrap();
        assert_eq!(lines.lines().count(), 5, "{lines}");
        let v: Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        assert_eq!(v["frames"].as_array().unwrap().len(), 4);
        assert_eq!(v["complete"], true);
    }
}
