//! The frame loop driven by an in-memory job: a running sum of per-frame inputs (stateful)
//! or a per-frame product (stateless), written as one text file per frame.

use super::*;
use crate::io::IoError;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

struct Src {
    values: BTreeMap<i64, f64>,
}

impl Read for Src {
    type Input = f64;
    fn read(&self, frame: i64) -> anyhow::Result<f64> {
        self.values.get(&frame).copied().ok_or_else(|| {
            anyhow::anyhow!(IoError::NotFound {
                path: PathBuf::from(format!("in_{frame}"))
            })
            .context(format!("frame {frame}"))
        })
    }
    fn identity(&self, _frame: i64) -> anyhow::Result<Value> {
        Ok(json!({ "frames": self.values.len() }))
    }
    fn sequence_start(&self) -> Option<i64> {
        self.values.keys().next().copied()
    }
}

fn src(frames: std::ops::RangeInclusive<i64>) -> Src {
    Src {
        values: frames.map(|f| (f, (f * f) as f64 + 0.5)).collect(),
    }
}

/// What the job saw: (frame, previous frame, written) per step.
type Seen = Arc<Mutex<Vec<(i64, Option<i64>, bool)>>>;

/// Σ gain·input, with the frame gap it saw.
struct Sum {
    gain: f64,
    total: f64,
    stepping: Stepping,
    seen: Seen,
}

impl Job for Sum {
    type Input = f64;
    type Output = String;
    fn kind(&self) -> &'static str {
        "sum"
    }
    fn params(&self) -> Value {
        json!({ "gain": self.gain })
    }
    fn stepping(&self) -> Stepping {
        self.stepping
    }
    fn step(&mut self, ctx: FrameContext, x: f64) -> anyhow::Result<Stepped<String>> {
        self.seen
            .lock()
            .unwrap()
            .push((ctx.frame, ctx.previous, ctx.write));
        let gap = ctx.previous.map_or(1, |p| ctx.frame - p);
        self.total = match self.stepping {
            Stepping::Stateless => self.gain * x,
            _ => self.total + self.gain * x * gap as f64,
        };
        Ok(Stepped {
            output: ctx
                .write
                .then(|| format!("{} {:?}\n", ctx.frame, self.total)),
            entry: json!({ "total": self.total }),
            warnings: Vec::new(),
        })
    }
    fn save(&self) -> crate::io::checkpoint::Checkpoint {
        let mut c = crate::io::checkpoint::Checkpoint::default();
        c.floats.insert("total".into(), vec![self.total]);
        c
    }
    fn restore(&mut self, c: &crate::io::checkpoint::Checkpoint) -> Result<(), String> {
        self.total = c.f64s("total")?[0];
        Ok(())
    }
}

struct Files {
    dir: PathBuf,
}

impl Write for Files {
    type Output = String;
    fn write(&mut self, frame: i64, text: String) -> anyhow::Result<Vec<PathBuf>> {
        let p = self.dir.join(format!("out_{frame:04}.txt"));
        crate::io::atomic::write_atomic_bytes(&p, text.as_bytes())?;
        Ok(vec![p])
    }
    fn frame_dir(&self, _frame: i64) -> PathBuf {
        self.dir.clone()
    }
    fn is_output_of(&self, name: &str, frame: i64) -> bool {
        name == format!("out_{frame:04}.txt")
    }
}

struct Go {
    cfg: RunConfig,
    gain: f64,
    stepping: Stepping,
    src: Src,
    seen: Seen,
}

fn go(dir: &Path, frames: &str) -> Go {
    let mut cfg = RunConfig::new(FrameRange::parse(frames).unwrap(), dir.to_path_buf());
    cfg.report = Some(dir.join("report.json"));
    Go {
        cfg,
        gain: 1.0,
        stepping: Stepping::Stateful,
        src: src(0..=19),
        seen: Default::default(),
    }
}

impl Go {
    fn with(mut self, f: impl FnOnce(&mut RunConfig)) -> Self {
        f(&mut self.cfg);
        self
    }
    fn run(&self) -> anyhow::Result<Report> {
        let job = Sum {
            gain: self.gain,
            total: 0.0,
            stepping: self.stepping,
            seen: self.seen.clone(),
        };
        let w = Files {
            dir: self.cfg.dir.clone(),
        };
        run(&self.cfg, "sum", &self.src, job, w, &NoProgress)
    }
}

/// The output files of a directory, by name.
fn outputs(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("out_"))
        .map(|e| {
            (
                e.file_name().to_string_lossy().to_string(),
                std::fs::read(e.path()).unwrap(),
            )
        })
        .collect()
}

fn is_usage(e: &anyhow::Error) -> bool {
    e.chain().any(|c| c.downcast_ref::<UsageError>().is_some())
}

fn full_run(frames: &str) -> (tempfile::TempDir, BTreeMap<String, Vec<u8>>) {
    let d = tempfile::tempdir().unwrap();
    go(d.path(), frames).run().unwrap();
    let o = outputs(d.path());
    (d, o)
}

#[test]
fn chunks_handing_over_checkpoints_equal_one_run_and_a_chunk_needs_its_checkpoint() {
    let (_full, want) = full_run("0-19");
    assert_eq!(want.len(), 20);
    // Four chunks, each in its own directory, each starting from the one before.
    let dirs: Vec<tempfile::TempDir> = (0..4).map(|_| tempfile::tempdir().unwrap()).collect();
    let mut got = BTreeMap::new();
    for (k, d) in dirs.iter().enumerate() {
        let r = format!("{}-{}", 5 * k, 5 * k + 4);
        let g = go(d.path(), &r).with(|c| {
            if k > 0 {
                c.start_from = Some(dirs[k - 1].path().to_path_buf());
            }
        });
        g.run().unwrap();
        got.extend(outputs(d.path()));
    }
    assert_eq!(got, want);

    // Without a checkpoint a later chunk is refused, naming the frame whose state it needs…
    let d = tempfile::tempdir().unwrap();
    let e = go(d.path(), "5-9").run().unwrap_err();
    let msg = format!("{e:#}");
    assert!(!is_usage(&e), "exit 1");
    assert!(
        msg.contains("starts at frame 0")
            && msg.contains("after frame 4")
            && msg.contains("--start-from"),
        "{msg}"
    );
    assert!(outputs(d.path()).is_empty());
    // … unless asked to simulate the prefix, which writes only the range, identically.
    let g = go(d.path(), "5-9").with(|c| c.simulate_prefix = true);
    g.run().unwrap();
    let o = outputs(d.path());
    assert_eq!(o.len(), 5);
    assert!(o.iter().all(|(k, v)| want[k] == *v));
    assert!(g.seen.lock().unwrap().iter().take(5).all(|s| !s.2));

    // A hand-over whose state is not the frame just before the range: exit 2, both frames.
    let d = tempfile::tempdir().unwrap();
    let e = go(d.path(), "12-14")
        .with(|c| c.start_from = Some(dirs[1].path().join("checkpoint.bin")))
        .run()
        .unwrap_err();
    assert!(is_usage(&e));
    let msg = format!("{e:#}");
    assert!(
        msg.contains("after frame 9") && msg.contains("after frame 11"),
        "{msg}"
    );
    assert!(outputs(d.path()).is_empty());
}

#[test]
fn resume_continues_keeps_the_report_and_refuses_other_parameters_or_frames() {
    let (_full, want) = full_run("0-9");
    let d = tempfile::tempdir().unwrap();
    // "Killed" after frame 3 (a run of 0-3), then resumed over 0-9.
    go(d.path(), "0-3").run().unwrap();
    let g = go(d.path(), "0-9").with(|c| c.resume = true);
    let rep = g.run().unwrap();
    assert_eq!(outputs(d.path()), want);
    assert_eq!(g.seen.lock().unwrap()[0], (4, Some(3), true));
    // Every frame is in the report, once, in order.
    let frames: Vec<i64> = rep
        .frames
        .iter()
        .map(|f| f["frame"].as_i64().unwrap())
        .collect();
    assert_eq!(frames, (0..=9).collect::<Vec<_>>());
    let v: Value =
        serde_json::from_slice(&std::fs::read(d.path().join("report.json")).unwrap()).unwrap();
    assert_eq!(v["frames"].as_array().unwrap().len(), 10);
    assert_eq!(v["complete"], true);

    // Resuming a finished run does nothing and keeps the report.
    let rep = go(d.path(), "0-9").with(|c| c.resume = true).run().unwrap();
    assert_eq!(rep.frames.len(), 10);
    assert_eq!(outputs(d.path()), want);

    // Other parameters: exit 2, naming the parameter, old → new; nothing written.
    let before = outputs(d.path());
    let mut g = go(d.path(), "0-9").with(|c| c.resume = true);
    g.gain = 2.0;
    let e = g.run().unwrap_err();
    assert!(is_usage(&e));
    assert!(format!("{e:#}").contains("gain: 1.0 → 2.0"), "{e:#}");
    // Another input: named too.
    let mut g = go(d.path(), "0-9").with(|c| c.resume = true);
    g.src = src(0..=20);
    let e = g.run().unwrap_err();
    assert!(format!("{e:#}").contains("input.frames: 20 → 21"), "{e:#}");
    assert_eq!(outputs(d.path()), before);

    // A resume whose state is not just before (or inside) the range: both frames named.
    let d = tempfile::tempdir().unwrap();
    go(d.path(), "0-3").run().unwrap();
    let e = go(d.path(), "8-10")
        .with(|c| c.resume = true)
        .run()
        .unwrap_err();
    assert!(is_usage(&e));
    let msg = format!("{e:#}");
    assert!(
        msg.contains("after frame 3") && msg.contains("after frame 7"),
        "{msg}"
    );
    assert_eq!(outputs(d.path()).len(), 4);
}

#[test]
fn corrupt_foreign_or_tampered_checkpoints_are_refused() {
    let d = tempfile::tempdir().unwrap();
    go(d.path(), "0-3").run().unwrap();
    let ck_path = d.path().join("checkpoint.bin");
    let good = std::fs::read(&ck_path).unwrap();
    let resume = || {
        go(d.path(), "0-9")
            .with(|c| c.resume = true)
            .run()
            .unwrap_err()
    };

    // A frame counter of 2^63 + 5 (sealed with a valid checksum): not a frame number.
    let mut ck = crate::io::checkpoint::Checkpoint::from_bytes(&good).unwrap();
    ck.strings
        .insert("run.frame".into(), (1u64 << 63).wrapping_add(5).to_string());
    ck.write(&ck_path).unwrap();
    let msg = format!("{:#}", resume());
    assert!(
        msg.contains("checkpoint.bin") && msg.contains("run.frame"),
        "{msg}"
    );
    // A frame counter before the sequence: refused as not the frame before the range.
    ck.strings.insert("run.frame".into(), "-7".into());
    ck.write(&ck_path).unwrap();
    assert!(format!("{:#}", resume()).contains("after frame -7"));
    // Another subcommand's checkpoint.
    let mut other = crate::io::checkpoint::Checkpoint::from_bytes(&good).unwrap();
    other.strings.insert("run.kind".into(), "smoke".into());
    other.write(&ck_path).unwrap();
    let e = resume();
    assert!(
        is_usage(&e) && format!("{e:#}").contains("iterfx smoke"),
        "{e:#}"
    );
    // Truncated, and one flipped bit.
    std::fs::write(&ck_path, &good[..good.len() - 3]).unwrap();
    assert!(format!("{:#}", resume()).contains("checkpoint.bin"));
    let mut flipped = good.clone();
    flipped[good.len() / 2] ^= 1;
    std::fs::write(&ck_path, &flipped).unwrap();
    assert!(format!("{:#}", resume()).contains("checksum"));
    // None of these touched the frames already written.
    assert_eq!(outputs(d.path()).len(), 4);
}

#[test]
fn overlapping_chunks_in_one_directory_are_refused_before_writing() {
    let d = tempfile::tempdir().unwrap();
    go(d.path(), "0-4").run().unwrap();
    go(d.path(), "5-9")
        .with(|c| c.start_from = Some(d.path().to_path_buf()))
        .run()
        .unwrap();
    let before = outputs(d.path());
    let e = go(d.path(), "3-7")
        .with(|c| c.simulate_prefix = true)
        .run()
        .unwrap_err();
    assert!(is_usage(&e));
    let msg = format!("{e:#}");
    assert!(msg.contains("chunk_0.json") && msg.contains("3-7"), "{msg}");
    assert_eq!(outputs(d.path()), before);
    // The same chunk again (a requeue, or a rerun) is its own claim.
    go(d.path(), "5-9")
        .with(|c| {
            c.resume = true;
            c.start_from = Some(d.path().to_path_buf())
        })
        .run()
        .unwrap();
    // A resubmitted chain: chunk 0 again with --resume finds the checkpoint moved on to
    // frame 9, and its own claim done: nothing to do, nothing rewritten.
    let g = go(d.path(), "0-4").with(|c| c.resume = true);
    g.run().unwrap();
    assert!(g.seen.lock().unwrap().is_empty());
    assert_eq!(outputs(d.path()), before);
    // A chunk that never finished here is still refused.
    let d2 = tempfile::tempdir().unwrap();
    go(d2.path(), "0-9").run().unwrap();
    let e = go(d2.path(), "0-4")
        .with(|c| c.resume = true)
        .run()
        .unwrap_err();
    assert!(is_usage(&e), "{e:#}");
    // The shared report holds both chunks' frames.
    let v: Value =
        serde_json::from_slice(&std::fs::read(d.path().join("report.json")).unwrap()).unwrap();
    assert_eq!(v["frames"].as_array().unwrap().len(), 10);
}

#[test]
fn step_gaps_skipped_inputs_and_checkpoint_every() {
    // The job sees the real gap: with step 3, previous = frame − 3.
    let d = tempfile::tempdir().unwrap();
    let g = go(d.path(), "0-9:3");
    g.run().unwrap();
    let seen = g.seen.lock().unwrap().clone();
    assert_eq!(
        seen,
        vec![
            (0, None, true),
            (3, Some(0), true),
            (6, Some(3), true),
            (9, Some(6), true)
        ]
    );
    // A missing frame is an error naming it, unless skipped; a skipped frame widens the gap.
    let d = tempfile::tempdir().unwrap();
    let mut g = go(d.path(), "0-5");
    g.src.values.remove(&3);
    let e = g.run().unwrap_err();
    assert!(format!("{e:#}").contains("frame 3"), "{e:#}");
    let d = tempfile::tempdir().unwrap();
    let mut g = go(d.path(), "0-5").with(|c| {
        c.skip_missing = true;
        c.checkpoint_every = 2;
    });
    g.src.values.remove(&3);
    let rep = g.run().unwrap();
    assert_eq!(g.seen.lock().unwrap()[3], (4, Some(2), true));
    assert!(
        rep.warnings[0].contains("frame 3: skipped"),
        "{:?}",
        rep.warnings
    );
    assert_eq!(outputs(d.path()).len(), 5);
    // Checkpoints at even frames and the last: the file holds frame 5.
    let ck = crate::io::checkpoint::Checkpoint::read(&d.path().join("checkpoint.bin")).unwrap();
    assert_eq!(ck.text("run.frame").unwrap(), "5");
    let with_ck: Vec<i64> = rep
        .frames
        .iter()
        .filter(|f| f["checkpoint"] == true)
        .map(|f| f["frame"].as_i64().unwrap())
        .collect();
    assert_eq!(with_ck, vec![0, 2, 4, 5]);
}

#[test]
fn stateless_resume_skips_stamped_frames_refuses_stale_ones_and_removes_temporaries() {
    let d = tempfile::tempdir().unwrap();
    let mut g = go(d.path(), "0-5");
    g.stepping = Stepping::Stateless;
    g.run().unwrap();
    let want = outputs(d.path());
    // Frame 2's output lost, and a temporary file of a killed write of frame 4 left.
    std::fs::remove_file(d.path().join("out_0002.txt")).unwrap();
    let tmp = d.path().join(".out_0004.txt.123.0.tmp");
    std::fs::write(&tmp, b"partial").unwrap();
    let other = d.path().join(".unrelated.txt.123.0.tmp");
    std::fs::write(&other, b"not ours").unwrap();
    let mut g = go(d.path(), "0-5").with(|c| c.resume = true);
    g.stepping = Stepping::Stateless;
    g.run().unwrap();
    let stepped: Vec<i64> = g.seen.lock().unwrap().iter().map(|s| s.0).collect();
    assert_eq!(stepped, vec![2]);
    assert_eq!(outputs(d.path()), want);
    assert!(!tmp.exists() && other.exists());
    // Other parameters: stale outputs are never kept.
    let mut g = go(d.path(), "0-5").with(|c| c.resume = true);
    g.stepping = Stepping::Stateless;
    g.gain = 3.0;
    let e = g.run().unwrap_err();
    assert!(
        is_usage(&e) && format!("{e:#}").contains("gain: 1.0 → 3.0"),
        "{e:#}"
    );
    assert_eq!(outputs(d.path()), want);
}
