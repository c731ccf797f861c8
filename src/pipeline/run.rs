//! The one frame loop of every subcommand: frame range, read-ahead of the next
//! input, the ordered output thread, `--skip-missing`, `--resume`, `--checkpoint-every`,
//! hand-over between chunks (`--start-from`), progress and the report.
//!
//! Rules, the same for every subcommand:
//! - A run's **fingerprint** is the job's resolved parameters, the input's identity and the
//!   iterfx version (never the output path). A checkpoint or frame stamp written under
//!   another fingerprint is refused (exit 2) naming the first differing key, `old → new`.
//! - **Stateful** jobs (state carried from frame to frame) checkpoint to `DIR/checkpoint.bin`
//!   every N frames and after the last. `--resume` continues from it when its state is the
//!   frame just before the range or a frame inside it; `--start-from CK` (a file, or a
//!   directory holding `checkpoint.bin`) hands over the state of another chunk, which must
//!   be the frame just before the range. A range that starts after the sequence's first
//!   frame with neither is refused (exit 1) naming the checkpoint it needs, unless
//!   `--simulate-prefix` asks to simulate the frames before it first (not written).
//! - **Stateless** frames get a stamp (`.iterfx-frame-N.json` beside their outputs: the
//!   fingerprint and the files) after their outputs; `--resume` skips a frame whose stamp
//!   matches and whose files all exist, and refuses one made with other parameters.
//! - The output thread writes, in order, a frame's files, its stamp, its report line and
//!   the checkpoint (so a checkpoint never names a frame whose files are not all in place,
//!   nor one missing from the report).
//! - Each run claims its range in `DIR/.iterfx/chunk_FIRST.json`; a range that overlaps a
//!   chunk with another first frame in the same directory is refused before anything is
//!   written.

use super::job::{FrameContext, Job, Read, Stepping, Write};
use super::{usage, Fingerprint, FrameRange, Report};
use crate::io::atomic::write_atomic_bytes;
use crate::io::checkpoint::Checkpoint;
use anyhow::{anyhow, Context, Result};
use serde::Serialize;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The run settings every subcommand shares (what is run, not how the solver solves).
#[derive(Clone, Debug, Serialize)]
pub struct RunConfig {
    pub frames: FrameRange,
    /// The run directory: the checkpoint and the chunk claims live here.
    pub dir: PathBuf,
    pub report: Option<PathBuf>,
    pub resume: bool,
    pub skip_missing: bool,
    /// Checkpoint every N frames and after the last (0: never); stateful jobs only.
    pub checkpoint_every: usize,
    pub start_from: Option<PathBuf>,
    pub simulate_prefix: bool,
    /// The sequence's first frame [default: what the reader finds, else the range's first].
    pub sequence_start: Option<i64>,
    /// The input flag and value when it names one file or directory (no `{:04}`): a range
    /// of several frames then reads it for each, which the report warns about.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub single_input: Option<(String, String)>,
}

impl RunConfig {
    pub fn new(frames: FrameRange, dir: PathBuf) -> Self {
        RunConfig {
            frames,
            dir,
            report: None,
            resume: false,
            skip_missing: false,
            checkpoint_every: 1,
            start_from: None,
            simulate_prefix: false,
            sequence_start: None,
            single_input: None,
        }
    }

    pub fn checkpoint_path(&self) -> PathBuf {
        self.dir.join(CHECKPOINT)
    }

    /// The first frame of the sequence the range belongs to.
    pub fn sequence_start(&self, reader: &impl Read) -> i64 {
        let first = self.frames.start;
        self.sequence_start
            .or_else(|| reader.sequence_start())
            .map_or(first, |s| s.min(first))
    }
}

/// The checkpoint's file name in the run directory.
pub const CHECKPOINT: &str = "checkpoint.bin";

/// Progress display (the CLI draws bars; tests and benches pass [`NoProgress`]).
pub trait Progress {
    fn start(&self, _frames: u64, _what: &str) {}
    fn frame_done(&self) {}
    fn finish(&self) {}
}

pub struct NoProgress;
impl Progress for NoProgress {}

/// Whether an error is a missing input file (what `--skip-missing` skips).
pub fn is_missing(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        matches!(
            c.downcast_ref::<crate::io::IoError>(),
            Some(crate::io::IoError::NotFound { .. })
        )
    })
}

/// A checkpoint with the runner's envelope: kind, fingerprint, frame counters.
struct State {
    frame: i64,
    previous: Option<i64>,
    ck: Checkpoint,
}

fn seal(
    mut ck: Checkpoint,
    kind: &str,
    fp: &Fingerprint,
    frame: i64,
    prev: Option<i64>,
) -> Checkpoint {
    ck.strings.insert("run.kind".into(), kind.into());
    ck.strings.insert("run.fingerprint".into(), fp.to_text());
    ck.strings.insert("run.frame".into(), frame.to_string());
    if let Some(p) = prev {
        ck.strings.insert("run.previous".into(), p.to_string());
    }
    ck
}

fn open_state(path: &Path, kind: &str, fp: &Fingerprint) -> Result<State> {
    let ck = Checkpoint::read(path)?;
    let bad = |m: String| {
        anyhow!(crate::io::IoError::Corrupt {
            path: path.to_path_buf(),
            format: "checkpoint",
            detail: m,
        })
    };
    let their = ck.text("run.kind").map_err(bad)?;
    if their != kind {
        return Err(usage(format!(
            "{}: a checkpoint of iterfx {their}, not of iterfx {kind}",
            path.display()
        )));
    }
    let old = Fingerprint::from_text(ck.text("run.fingerprint").map_err(bad)?).map_err(bad)?;
    if let Some(d) = old.first_difference(fp) {
        return Err(usage(format!(
            "{}: written with other parameters or input ({d}); remove it, or run without --resume/--start-from",
            path.display()
        )));
    }
    let int = |k: &str| -> Result<Option<i64>> {
        match ck.strings.get(k) {
            None => Ok(None),
            Some(s) => s
                .parse::<i64>()
                .map(Some)
                .map_err(|_| bad(format!("{k} {s:?} is not a frame number"))),
        }
    };
    let frame = int("run.frame")?.ok_or_else(|| bad("checkpoint lacks run.frame".into()))?;
    let previous = int("run.previous")?;
    if previous.is_some_and(|p| p > frame) {
        return Err(bad(format!(
            "frame counters disagree (state of frame {} after frame {frame})",
            previous.unwrap_or(0)
        )));
    }
    Ok(State {
        frame,
        previous,
        ck,
    })
}

/// A frame's stamp (stateless jobs): the fingerprint it was made under and its files.
fn stamp_path(dir: &Path, frame: i64) -> PathBuf {
    dir.join(format!(".iterfx-frame-{frame}.json"))
}

/// Checks this run's range against the chunk claims of its run directory; returns the
/// claim to write (by the output thread, before the first frame's files, so that a run
/// refused or failed before writing anything leaves no claim).
fn claim(cfg: &RunConfig, kind: &str, first: i64, last: i64) -> Result<(PathBuf, Vec<u8>)> {
    let dir = cfg.dir.join(".iterfx");
    let mine = dir.join(format!("chunk_{first}.json"));
    let mut claims: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map(|es| es.flatten().map(|e| e.path()).collect())
        .unwrap_or_default();
    claims.sort_by_key(|p| {
        let n = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
        (
            n.trim_start_matches("chunk_")
                .trim_end_matches(".json")
                .parse::<i64>()
                .unwrap_or(i64::MAX),
            p.clone(),
        )
    });
    {
        for path in claims {
            if path == mine {
                continue;
            }
            let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
                continue;
            };
            if !(name.starts_with("chunk_") && name.ends_with(".json")) {
                continue;
            }
            let Ok(v) = std::fs::read(&path)
                .map_err(|_| ())
                .and_then(|b| serde_json::from_slice::<Value>(&b).map_err(|_| ()))
            else {
                continue;
            };
            let (a, b) = (v["first"].as_i64(), v["last"].as_i64());
            if let (Some(a), Some(b)) = (a, b) {
                if a <= last && first <= b {
                    return Err(usage(format!(
                        "{}: frames {a}-{b} of {} belong to another chunk; this run's frames {first}-{last} overlap them (one directory per overlapping run, or remove that file to reassign the frames)",
                        path.display(),
                        cfg.dir.display()
                    )));
                }
            }
        }
    }
    let text = serde_json::to_vec_pretty(&json!({
        "kind": kind, "first": first, "last": last, "step": cfg.frames.step,
    }))
    .expect("claim serialises");
    Ok((mine, text))
}

/// What the frame loop sends to the output thread, in order.
enum Msg<O> {
    Frame {
        frame: i64,
        output: Option<O>,
        entry: Value,
        stamp: Option<String>,
        checkpoint: Option<Checkpoint>,
        compute_s: f64,
    },
    Warn(String),
}

/// Runs `job` over the frames of `cfg`, reading with `reader` and writing with `writer`;
/// returns the report (also saved to `cfg.report`).
pub fn run<R, J, W>(
    cfg: &RunConfig,
    tool: &str,
    reader: &R,
    mut job: J,
    writer: W,
    progress: &dyn Progress,
) -> Result<Report>
where
    R: Read,
    J: Job<Input = R::Input>,
    W: Write<Output = J::Output>,
{
    let t_run = Instant::now();
    let kind = job.kind();
    let stepping = job.stepping();
    let stateful = stepping != Stepping::Stateless;
    let requested = cfg.frames.frames();
    let (first, last, step) = (
        cfg.frames.start,
        *requested.last().expect("a range has frames"),
        cfg.frames.step,
    );
    let seq = cfg.sequence_start(reader);
    let params = job.params();
    let identity_at = |frame: i64| -> Result<Value> {
        match reader.identity(frame) {
            Err(e) if cfg.skip_missing && is_missing(&e) => Ok(Value::Null),
            r => r,
        }
    };

    // Overlap with another chunk's frames in this directory, then the starting state
    // (stateful) or the frames already done (stateless): all checked before anything is
    // written.
    if !stateful && (cfg.start_from.is_some() || cfg.simulate_prefix) {
        return Err(usage(format!(
            "--start-from/--simulate-prefix: frames of this {kind} run are independent (no state to hand over)"
        )));
    }
    let claim = claim(cfg, kind, first, last)?;
    // This chunk finished before (its claim says so): a resume whose checkpoint has moved on
    // (later chunks in the same directory) has nothing left to do.
    let finished_before = std::fs::read(&claim.0)
        .ok()
        .and_then(|b| serde_json::from_slice::<Value>(&b).ok())
        .is_some_and(|v| {
            v["done"] == true && v["first"] == first && v["last"] == last && v["step"] == step
        });
    let mut all_done = false;
    let mut fp_run = None;
    let mut state: Option<State> = None;
    let mut done: std::collections::BTreeSet<i64> = Default::default();
    let mut prefix = false;
    if stateful {
        let fp = Fingerprint::new(kind, &params, &identity_at(seq)?);
        let own = cfg.checkpoint_path();
        let (path, resume) = if cfg.resume && own.is_file() {
            (Some(own), true)
        } else {
            if cfg.resume {
                log::info!("{kind}: no {} yet: nothing to resume", own.display());
            }
            let from = cfg.start_from.as_ref().map(|p| {
                if p.is_dir() {
                    p.join(CHECKPOINT)
                } else {
                    p.clone()
                }
            });
            (from, false)
        };
        if let Some(path) = path {
            let st = open_state(&path, kind, &fp)?;
            let f = st.frame;
            let before = match stepping {
                Stepping::EveryFrame => (first - step..first).contains(&f),
                _ => f == first - step,
            };
            let inside = match stepping {
                Stepping::EveryFrame => (first..=last).contains(&f),
                _ => requested.binary_search(&f).is_ok(),
            };
            if resume && !(before || inside) && f > last && finished_before {
                log::info!(
                    "{kind}: frames {first}-{last} were finished by this run before (the checkpoint has moved on to frame {f}): nothing to do"
                );
                all_done = true;
            } else if !(before || (resume && inside)) {
                return Err(usage(format!(
                    "{}: holds the state after frame {f}, but frames {first}-{last} need the state after frame {}{}",
                    path.display(),
                    first - step,
                    if resume { " (or after one of their own frames)" } else { "" }
                )));
            }
            if !all_done {
                job.restore(&st.ck)
                    .map_err(|e| anyhow!("{}: {e}", path.display()))?;
                log::info!("{kind}: continuing after frame {f} from {}", path.display());
                state = Some(st);
            }
        } else if first > seq {
            if !cfg.simulate_prefix {
                return Err(anyhow!(
                    "frames {first}-{last} continue a sequence that starts at frame {seq}: pass --start-from with the checkpoint written after frame {} (DIR/{CHECKPOINT} of the chunk that ends there), or --simulate-prefix to simulate frames {seq}-{} first",
                    first - step,
                    first - 1
                ));
            }
            prefix = true;
        }
        fp_run = Some(fp);
    } else if cfg.resume {
        for &f in &requested {
            let sp = stamp_path(&writer.frame_dir(f), f);
            let Ok(bytes) = std::fs::read(&sp) else {
                continue;
            };
            let v: Value = serde_json::from_slice(&bytes).unwrap_or(Value::Null);
            let old = v["fingerprint"]
                .as_str()
                .and_then(|t| Fingerprint::from_text(t).ok());
            let files: Option<Vec<PathBuf>> = v["files"].as_array().map(|a| {
                a.iter()
                    .filter_map(|x| x.as_str().map(PathBuf::from))
                    .collect()
            });
            let (Some(old), Some(files)) = (old, files) else {
                continue; // an unreadable stamp: the frame is recomputed
            };
            let fp = Fingerprint::new(kind, &params, &identity_at(f)?);
            if let Some(d) = old.first_difference(&fp) {
                return Err(usage(format!(
                    "{}: frame {f} was written with other parameters or input ({d}); remove its outputs, or run without --resume",
                    sp.display()
                )));
            }
            if files.iter().all(|p| p.is_file()) {
                done.insert(f);
            }
        }
    }

    // The frames to step through, and whether each is written.
    let after = state.as_ref().map(|s| s.frame);
    let plan: Vec<(i64, bool)> = match stepping {
        _ if all_done => Vec::new(),
        Stepping::EveryFrame => {
            let from = after.map_or(if prefix { seq } else { first }, |f| f + 1);
            (from..=last)
                .map(|f| (f, f >= first && (f - first) % step == 0))
                .collect()
        }
        Stepping::Stateful => {
            let pre: Vec<(i64, bool)> = if prefix {
                (seq..first)
                    .step_by(step as usize)
                    .map(|f| (f, false))
                    .collect()
            } else {
                Vec::new()
            };
            pre.into_iter()
                .chain(
                    requested
                        .iter()
                        .filter(|&&f| after.is_none_or(|a| f > a))
                        .map(|&f| (f, true)),
                )
                .collect()
        }
        Stepping::Stateless => requested
            .iter()
            .filter(|f| !done.contains(f))
            .map(|&f| (f, true))
            .collect(),
    };

    // Stale temporary files of this run's outputs (a kill mid-write) go on resume.
    if cfg.resume {
        let frames = &requested;
        let mut dirs: Vec<PathBuf> = frames.iter().map(|&f| writer.frame_dir(f)).collect();
        dirs.push(cfg.dir.clone());
        dirs.sort();
        dirs.dedup();
        for d in dirs {
            remove_stale_temps(&d, &|name| {
                name == CHECKPOINT || frames.iter().any(|&f| writer.is_output_of(name, f))
            });
        }
    }

    let mut report = Report::new(
        &format!("iterfx {tool}"),
        job.report_params(),
        cfg.report.clone(),
    );
    report.run = json!({
        "config": cfg, "sequence_start": seq, "kind": kind,
        "started_after_frame": after, "simulated_prefix": prefix,
        "fingerprint": fp_run.as_ref().map(|f| format!("{:016x}", f.hash())),
    });
    let recomputed: std::collections::BTreeSet<i64> = plan.iter().map(|p| p.0).collect();
    report.open(Some(&|f| !recomputed.contains(&f)))?;
    if let (Some((flag, input)), true) = (&cfg.single_input, requested.len() > 1) {
        report.warn(format!(
            "{flag} {input:?} has no {{:04}} placeholder: all {} frames read the same input",
            requested.len()
        ))?;
    }
    // Frames a stateless resume skips keep their earlier entry, or get one saying so.
    for &f in &done {
        if !report.frames.iter().any(|e| e["frame"] == f) {
            let dir = writer.frame_dir(f);
            report.push_frame(json!({"frame": f, "skipped": "resume: outputs and stamp match", "output_dir": dir}))?;
        }
    }
    if plan.is_empty() {
        log::info!("{kind}: frames {first}-{last} are all done already");
    }

    progress.start(plan.iter().filter(|p| p.1).count() as u64, kind);
    let every = cfg.checkpoint_every as i64;
    let due = |frame: i64, k: usize| {
        stateful && every > 0 && (frame.rem_euclid(every) == 0 || k + 1 == plan.len())
    };
    let (tx, rx) = std::sync::mpsc::sync_channel::<Msg<J::Output>>(0);
    let ck_path = cfg.checkpoint_path();
    let claim_out = claim.clone();
    let (report, result, written) = std::thread::scope(|s| {
        let out =
            s.spawn(move || output_thread(rx, writer, report, ck_path, Some(claim_out), t_run));
        let mut previous = state.as_ref().and_then(|s| s.previous);
        // The job's state after `frame` (the last input stepped: `prev`), sealed with the
        // run's kind and fingerprint.
        let sealed = |job: &J, frame: i64, prev: Option<i64>| {
            seal(
                job.save(),
                kind,
                fp_run.as_ref().expect("stateful"),
                frame,
                prev,
            )
        };
        let result: Result<()> = (|| {
            let mut next: Option<std::thread::ScopedJoinHandle<(Result<R::Input>, f64)>> = None;
            for (k, &(frame, write)) in plan.iter().enumerate() {
                let t0 = Instant::now();
                let (loaded, t_read) = match next.take() {
                    Some(h) => h.join().expect("reader thread"),
                    None => {
                        let t = Instant::now();
                        (reader.read(frame), t.elapsed().as_secs_f64())
                    }
                };
                let t_wait = t0.elapsed().as_secs_f64();
                if let Some(&(f2, _)) = plan.get(k + 1) {
                    next = Some(s.spawn(move || {
                        let t = Instant::now();
                        let r = reader.read(f2);
                        (r, t.elapsed().as_secs_f64())
                    }));
                }
                let input = match loaded {
                    Ok(i) => i,
                    Err(e) if cfg.skip_missing && is_missing(&e) => {
                        let msg =
                            format!("frame {frame}: skipped, input missing: {}", one_line(&e));
                        if tx.send(Msg::Warn(msg)).is_err() {
                            break;
                        }
                        let checkpoint = due(frame, k).then(|| sealed(&job, frame, previous));
                        let entry = json!({"frame": frame, "skipped": "input missing"});
                        let m = Msg::Frame {
                            frame,
                            output: None,
                            entry,
                            stamp: None,
                            checkpoint,
                            compute_s: 0.0,
                        };
                        if tx.send(m).is_err() {
                            break;
                        }
                        if write {
                            progress.frame_done();
                        }
                        continue;
                    }
                    Err(e) => return Err(e),
                };
                let t_step = Instant::now();
                let fctx = FrameContext {
                    frame,
                    previous,
                    write,
                    last: k + 1 == plan.len(),
                };
                let st = job.step(fctx, input)?;
                previous = Some(frame);
                for w in st.warnings {
                    if tx.send(Msg::Warn(w)).is_err() {
                        break;
                    }
                }
                let checkpoint = due(frame, k).then(|| sealed(&job, frame, previous));
                let stamp = if stateful || st.output.is_none() {
                    None
                } else {
                    Some(Fingerprint::new(kind, &params, &identity_at(frame)?).to_text())
                };
                let mut entry = st.entry;
                if !entry.is_object() {
                    entry = json!({});
                }
                entry["frame"] = json!(frame);
                entry["written"] = json!(write && st.output.is_some());
                entry["read_s"] = json!(t_read.max(t_wait));
                entry["compute_s"] = json!(t_step.elapsed().as_secs_f64());
                let compute_s = t0.elapsed().as_secs_f64();
                let m = Msg::Frame {
                    frame,
                    output: st.output,
                    entry,
                    stamp,
                    checkpoint,
                    compute_s,
                };
                if tx.send(m).is_err() {
                    break; // the output thread stopped on an error: reported below
                }
                if write {
                    progress.frame_done();
                }
            }
            if let Some(h) = next {
                let _ = h.join();
            }
            for w in job.finish() {
                if tx.send(Msg::Warn(w)).is_err() {
                    break;
                }
            }
            Ok(())
        })();
        drop(tx);
        let (report, written) = out.join().expect("output thread");
        (report, result, written)
    });
    progress.finish();
    let mut report = report;
    let failure = result.as_ref().err().or(written.as_ref().err());
    report.error = failure.map(one_line);
    report.complete = true;
    report
        .frames
        .sort_by_key(|e| e["frame"].as_i64().unwrap_or(i64::MAX));
    report.total_s = t_run.elapsed().as_secs_f64();
    report.save()?;
    result?;
    written?;
    // The chunk is complete: a later resume of it (a resubmitted chain) is a no-op.
    if !plan.is_empty() {
        let mut v: Value = serde_json::from_slice(&claim.1).expect("claim is JSON");
        v["done"] = json!(true);
        write_atomic_bytes(&claim.0, &serde_json::to_vec_pretty(&v).expect("JSON"))?;
    }
    Ok(report)
}

/// An error chain on one line, its causes joined with `: ` (the CLI prints errors so too).
pub fn one_line(e: &anyhow::Error) -> String {
    e.chain()
        .map(|c| c.to_string().replace(['\n', '\r'], " "))
        .collect::<Vec<_>>()
        .join(": ")
}

/// Writes each frame's files, then its stamp, then its report line, then the checkpoint.
/// Stops at the first error and returns it with the report as far as it got.
fn output_thread<W: Write>(
    rx: std::sync::mpsc::Receiver<Msg<W::Output>>,
    mut writer: W,
    mut report: Report,
    ck_path: PathBuf,
    mut claim: Option<(PathBuf, Vec<u8>)>,
    t_run: Instant,
) -> (Report, Result<()>) {
    for msg in rx {
        if let (Msg::Frame { .. }, Some((path, bytes))) = (&msg, &claim) {
            if let Err(e) = write_atomic_bytes(path, bytes) {
                return (report, Err(e.into()));
            }
            claim = None;
        }
        let r = (|| -> Result<()> {
            match msg {
                Msg::Warn(w) => report.warn(w)?,
                Msg::Frame {
                    frame,
                    output,
                    mut entry,
                    stamp,
                    checkpoint,
                    compute_s,
                } => {
                    let t = Instant::now();
                    if let Some(o) = output {
                        let files = writer.write(frame, o).map_err(|e| in_frame(e, frame))?;
                        if let Some(fp) = stamp {
                            let dir = writer.frame_dir(frame);
                            let text = serde_json::to_vec_pretty(
                                &json!({"frame": frame, "fingerprint": fp, "files": files}),
                            )
                            .expect("stamp serialises");
                            write_atomic_bytes(&stamp_path(&dir, frame), &text)
                                .with_context(|| format!("frame {frame}"))?;
                        }
                        entry["outputs"] = json!(files);
                    }
                    let write_s = t.elapsed().as_secs_f64();
                    let read_s = entry["read_s"].as_f64().unwrap_or(0.0);
                    entry["write_s"] = json!(write_s);
                    entry["disk_io_s"] = json!(read_s + write_s);
                    entry["total_s"] = json!(compute_s + write_s);
                    // Seconds since the run started when the entry was logged: the
                    // differences between frames are the whole per-frame cost.
                    entry["elapsed_s"] = json!(t_run.elapsed().as_secs_f64());
                    entry["checkpoint"] = json!(checkpoint.is_some());
                    report.total_s = t_run.elapsed().as_secs_f64();
                    // The report line before the checkpoint: a kill between the two leaves
                    // a line for a frame the resumed run recomputes (and re-logs), never a
                    // checkpointed frame without a line.
                    report
                        .push_frame(entry)
                        .with_context(|| format!("frame {frame}"))?;
                    if let Some(ck) = checkpoint {
                        ck.write(&ck_path)
                            .with_context(|| format!("frame {frame}"))?;
                    }
                }
            }
            Ok(())
        })();
        if let Err(e) = r {
            return (report, Err(e));
        }
    }
    (report, Ok(()))
}

/// `e` with the frame named, unless its message already names it.
fn in_frame(e: anyhow::Error, frame: i64) -> anyhow::Error {
    if one_line(&e).contains(&format!("frame {frame}")) {
        e
    } else {
        e.context(format!("frame {frame}"))
    }
}

/// Removes `.NAME.PID.N.tmp` files (what an atomic write killed midway leaves) whose `NAME`
/// passes `ours`.
fn remove_stale_temps(dir: &Path, ours: &dyn Fn(&str) -> bool) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let n = e.file_name();
        let Some(n) = n.to_str() else { continue };
        let Some(inner) = n.strip_prefix('.').and_then(|r| r.strip_suffix(".tmp")) else {
            continue;
        };
        // NAME.PID.N
        let mut parts = inner.rsplitn(3, '.');
        let (Some(c), Some(pid), Some(name)) = (parts.next(), parts.next(), parts.next()) else {
            continue;
        };
        let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
        if digits(c) && digits(pid) && ours(name) && std::fs::remove_file(e.path()).is_ok() {
            log::info!("removed stale temporary file {}", e.path().display());
        }
    }
}
