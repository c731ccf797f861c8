//! `iterfx farm slurm` on a real single-node Slurm cluster (scripts/slurm-local.sh): an
//! 8-task decompose array and a 4-chunk upres chain write the bytes of one local run, and a
//! smoke chunk killed mid-run — requeued as after a node failure, or cancelled, requeued and
//! its dependent's dependency restored — resumes from its checkpoint and the chain finishes
//! with the bytes of one local run.
//!
//! Each test first checks that the cluster answers (`sinfo -h -o %T`, with SLURM_CONF from
//! the environment). If it does not, the test prints `skipping: REASON` and passes, unless
//! ITERFX_REQUIRE_SLURM=1 (CI), where it fails with the reason. The tests take the cluster
//! one at a time.

use crate::decompose_cli::{focal_stack, ok, output_images, read_json, write_rgbd};
use crate::util::{assert_same_upres_outputs, bin, fixture, run, write};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::{Duration, Instant};

static CLUSTER: Mutex<()> = Mutex::new(());
/// Why the cluster is not usable (checked once: `sinfo` takes ~10 s to give up on a
/// controller that does not answer).
static UNUSABLE: OnceLock<Option<String>> = OnceLock::new();

/// How long one test may wait for its jobs.
const BUDGET: Duration = Duration::from_secs(120);

/// `cmd`'s output, or an error when it does not finish within `limit` (it is killed).
fn output_within(cmd: &mut Command, limit: Duration) -> Result<std::process::Output, String> {
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| e.to_string())?;
    let t0 = Instant::now();
    loop {
        match child.try_wait() {
            Ok(Some(_)) => return child.wait_with_output().map_err(|e| e.to_string()),
            Ok(None) if t0.elapsed() < limit => std::thread::sleep(Duration::from_millis(50)),
            Ok(None) => {
                let _ = child.kill();
                let _ = child.wait();
                return Err(format!("no answer within {} s", limit.as_secs()));
            }
            Err(e) => return Err(e.to_string()),
        }
    }
}

/// Why the cluster cannot be used, if it cannot.
fn slurm_unusable() -> Option<String> {
    let hint = "start one with: bash scripts/slurm-local.sh start; eval \"$(bash scripts/slurm-local.sh env)\"";
    let Ok(conf) = std::env::var("SLURM_CONF") else {
        return Some(format!("SLURM_CONF is not set ({hint})"));
    };
    let out = match output_within(
        Command::new("sinfo").args(["-h", "-o", "%T"]),
        Duration::from_secs(10),
    ) {
        Ok(o) => o,
        Err(e) => return Some(format!("sinfo (SLURM_CONF={conf}): {e} ({hint})")),
    };
    let states = String::from_utf8_lossy(&out.stdout);
    if states
        .lines()
        .any(|l| matches!(l.trim(), "idle" | "mixed" | "allocated" | "completing"))
    {
        return None;
    }
    let err = String::from_utf8_lossy(&out.stderr);
    Some(format!(
        "no usable Slurm node (SLURM_CONF={conf}; sinfo -h -o %T printed {:?}{}) ({hint})",
        states.trim(),
        err.lines()
            .next()
            .map(|l| format!(", {l}"))
            .unwrap_or_default()
    ))
}

/// The cluster for this test, or `None` (after `skipping: …`) when there is none and none
/// is required.
fn cluster() -> Option<MutexGuard<'static, ()>> {
    let guard = CLUSTER.lock().unwrap_or_else(|e| e.into_inner());
    match UNUSABLE.get_or_init(slurm_unusable) {
        None => Some(guard),
        Some(why) => {
            if std::env::var("ITERFX_REQUIRE_SLURM").as_deref() == Ok("1") {
                panic!("ITERFX_REQUIRE_SLURM=1 but Slurm is not usable: {why}");
            }
            eprintln!("skipping: {why}");
            None
        }
    }
}

/// Jobs this test submitted: cancelled when it ends, however it ends.
struct Jobs(Vec<String>);

impl Drop for Jobs {
    fn drop(&mut self) {
        if !self.0.is_empty() {
            let _ = Command::new("scancel")
                .args(&self.0)
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .status();
        }
    }
}

fn strings(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}

/// `iterfx farm slurm --submit FARM… -- CMD…` in `dir`; the job ids, in order.
fn submit(dir: &Path, farm: &[&str], cmd: &[String], jobs: &mut Jobs) -> Vec<String> {
    let r = run(bin()
        .current_dir(dir)
        .args(["-q", "farm", "slurm", "--submit"])
        .args(farm)
        .arg("--")
        .args(cmd));
    let ids: Vec<String> = r
        .stdout
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| l.split('\t').next().unwrap_or("").to_string())
        .collect();
    jobs.0.extend(ids.iter().cloned());
    assert_eq!(r.code, 0, "farm slurm failed: {}{}", r.stdout, r.stderr);
    assert!(
        ids.iter()
            .all(|i| !i.is_empty() && i.bytes().all(|b| b.is_ascii_digit())),
        "job ids: {}",
        r.stdout
    );
    ids
}

fn scontrol_show(id: &str) -> String {
    let out = Command::new("scontrol")
        .args(["show", "job", id])
        .output()
        .expect("scontrol runs");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The values of `KEY=` in `scontrol show job ID` (one per array task).
fn job_field(id: &str, key: &str) -> Vec<String> {
    let pat = format!("{key}=");
    scontrol_show(id)
        .split_whitespace()
        .filter_map(|w| w.strip_prefix(&pat).map(String::from))
        .collect()
}

fn scontrol(args: &[&str]) {
    let out = Command::new("scontrol")
        .args(args)
        .output()
        .expect("scontrol runs");
    assert!(
        out.status.success(),
        "scontrol {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// What to print when a wait fails: the queue, the jobs, and the task logs in `out/slurm`.
fn diagnostics(ids: &[String], out: &Path) -> String {
    let mut s = String::new();
    if let Ok(o) = Command::new("squeue").args(["-o", "%i %T %r %E"]).output() {
        s.push_str(&String::from_utf8_lossy(&o.stdout));
    }
    for id in ids {
        s.push_str(&scontrol_show(id));
    }
    let mut logs: Vec<PathBuf> = std::fs::read_dir(out.join("slurm"))
        .map(|r| r.flatten().map(|e| e.path()).collect())
        .unwrap_or_default();
    logs.sort();
    for p in logs
        .iter()
        .filter(|p| p.extension().is_some_and(|e| e == "out"))
    {
        let text = std::fs::read_to_string(p).unwrap_or_default();
        s.push_str(&format!("--- {}\n{text}", p.display()));
    }
    s
}

/// Waits (until `deadline`) for `until` to hold, polling every 50 ms.
fn wait_for(
    what: &str,
    deadline: Instant,
    ids: &[String],
    out: &Path,
    mut until: impl FnMut() -> bool,
) {
    while !until() {
        if Instant::now() > deadline {
            panic!("timed out waiting for {what}\n{}", diagnostics(ids, out));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Waits until none of `ids` is queued, running or completing, then checks that every task
/// COMPLETED.
fn wait_completed(ids: &[String], deadline: Instant, out: &Path) {
    let list = ids.join(",");
    wait_for("the jobs to finish", deadline, ids, out, || {
        match Command::new("squeue")
            .args(["-h", "-o", "%i", "-j", &list])
            .output()
        {
            Ok(o) if o.status.success() => String::from_utf8_lossy(&o.stdout).trim().is_empty(),
            // Jobs already purged from the controller's memory are not queued either.
            Ok(o) => String::from_utf8_lossy(&o.stderr).contains("Invalid job id"),
            Err(_) => false,
        }
    });
    for id in ids {
        let states = job_field(id, "JobState");
        assert!(
            !states.is_empty() && states.iter().all(|s| s == "COMPLETED"),
            "job {id}: {states:?}\n{}",
            diagnostics(ids, out)
        );
    }
}

/// The report of a farm chunk (written by the pipeline), checked to be complete.
fn chunk_report(out: &Path, first: i64, last: i64) -> Value {
    let r = read_json(&out.join(format!("reports/chunk_{first}-{last}.json")));
    assert_eq!(r["error"], Value::Null, "chunk {first}-{last}: {r}");
    // Runs on the pipeline's frame loop say so in `run` and mark the report complete at the
    // end (decompose's own loop in a023d09 does neither).
    if r["run"].is_object() {
        assert_eq!(r["complete"], true, "chunk {first}-{last}: {r}");
    }
    r
}

fn frames_of(report: &Value) -> Vec<i64> {
    let mut v: Vec<i64> = report["frames"]
        .as_array()
        .expect("frames")
        .iter()
        .filter_map(|f| f["frame"].as_i64())
        .collect();
    v.sort();
    v
}

#[test]
fn an_8_task_decompose_array_writes_the_bytes_of_one_local_run() {
    let Some(_cluster) = cluster() else { return };
    let d = tempfile::tempdir().unwrap();
    let dir = d.path();
    for f in 1..=8 {
        write_rgbd(dir, &format!("scene_{f:04}"), 32, 32, 300 + f);
    }
    let rgbd = (
        "scene_{:04}_color.png".to_string(),
        "scene_{:04}_depth.exr".to_string(),
    );
    focal_stack(dir, &rgbd, "0.6:1.8:3", "seq/{:04}/", &["--frames", "1-8"]);
    let cmd = |out: &str| {
        strings(&[
            "decompose",
            "--focal-stack",
            "seq/{:04}/",
            "--frames",
            "1-8",
            "--write-reconstruction",
            "-o",
            out,
        ])
    };
    ok(&run(bin()
        .current_dir(dir)
        .arg("-q")
        .args(cmd("local/{:04}/"))));

    let deadline = Instant::now() + BUDGET;
    let mut jobs = Jobs(Vec::new());
    let ids = submit(dir, &["--chunks", "8"], &cmd("farm/{:04}/"), &mut jobs);
    assert_eq!(ids.len(), 1, "one job array");
    let farm = dir.join("farm");
    wait_completed(&ids, deadline, &farm);
    assert_eq!(job_field(&ids[0], "JobState").len(), 8, "8 array tasks");

    let rel = |root: &Path| -> Vec<PathBuf> {
        output_images(root)
            .into_iter()
            .map(|p| p.strip_prefix(root).unwrap().to_path_buf())
            .collect()
    };
    let (local, ours) = (rel(&dir.join("local")), rel(&farm));
    assert_eq!(
        local.len(),
        8 * (3 + 3),
        "3 displays + 3 reconstructions per frame"
    );
    assert_eq!(local, ours, "the same image files");
    for p in &local {
        assert!(
            std::fs::read(dir.join("local").join(p)).unwrap()
                == std::fs::read(farm.join(p)).unwrap(),
            "{} differs between the local run and the job array",
            p.display()
        );
    }
    for f in 1..=8 {
        assert_eq!(frames_of(&chunk_report(&farm, f, f)), [f]);
    }
}

fn upres_cmd(out: &str) -> Vec<String> {
    let input = fixture("upres/double_drop/frame_{:04}.ply")
        .display()
        .to_string();
    strings(&[
        "upres",
        "--input",
        &input,
        "--frames",
        "4-11",
        "--lambda-c",
        "0.03125",
        "--walls",
        "0.0625,0.0625,0.0625,0.9375,0.9375,0.9375",
        "--density",
        "6",
        "--init-iterations",
        "8",
        "--iterations",
        "2",
        "-o",
        out,
    ])
}

#[test]
fn a_4_chunk_upres_chain_writes_the_bytes_of_one_local_run() {
    let Some(_cluster) = cluster() else { return };
    let d = tempfile::tempdir().unwrap();
    let dir = d.path();
    ok(&run(bin()
        .current_dir(dir)
        .arg("-q")
        .args(upres_cmd("local"))));

    let deadline = Instant::now() + BUDGET;
    let mut jobs = Jobs(Vec::new());
    let ids = submit(dir, &["--chunk-size", "2"], &upres_cmd("farm"), &mut jobs);
    assert_eq!(ids.len(), 4, "a chain of 4 chunk jobs");
    let farm = dir.join("farm");
    // The chain as Slurm holds it: each chunk afterok on the one before.
    for k in 1..4 {
        let dep = job_field(&ids[k], "Dependency").join(" ");
        assert!(
            dep.contains(&format!("afterok:{}_{}", ids[k - 1], k - 1)) || dep == "(null)",
            "chunk {k}: Dependency={dep}"
        );
    }
    wait_completed(&ids, deadline, &farm);
    assert_same_upres_outputs(&dir.join("local"), &farm, 4..=11);
    for (k, first) in [4i64, 6, 8, 10].into_iter().enumerate() {
        let r = chunk_report(&farm, first, first + 1);
        assert_eq!(frames_of(&r), [first, first + 1]);
        let after = &r["run"]["started_after_frame"];
        if k == 0 {
            assert_eq!(*after, Value::Null, "chunk 0 starts the sequence");
        } else {
            assert_eq!(
                after.as_i64(),
                Some(first - 1),
                "chunk {k} continues chunk {}",
                k - 1
            );
        }
    }
}

/// A 2D smoke scene of 360 frames: 3 chunks of 120 frames, ≈ 2–4 s each on 2 cores.
const SMOKE_FRAMES: i64 = 360;

fn smoke_scene(dir: &Path) -> PathBuf {
    write(
        dir,
        "scene.json",
        &format!(
            r#"{{"dimension": 2, "domain": {{"min": [0, 0], "max": [1, 1]}}, "frames": {SMOKE_FRAMES},
                "layers": {{"levels": 2}}, "coverage": {{"strategy": "regular"}},
                "sources": [{{"shape": "sphere", "center": [0.5, 0.3], "radius": 0.1, "rate": 200}}]}}"#
        ),
    )
}

/// Submits the scene as a 3-chunk chain into `dir/name`, kills chunk 1 once it has written 5
/// frames — `scontrol requeue` while it runs (what a node failure does), or with `cancel`
/// `scancel`, then `scontrol requeue` and restoring its dependent's dependency — and waits
/// for the chain. Checks that chunk 1 resumed after one of its own frames.
fn killed_chain(dir: &Path, name: &str, cancel: bool, deadline: Instant) -> PathBuf {
    let out = dir.join(name);
    let mut jobs = Jobs(Vec::new());
    let cmd = strings(&["smoke", "--scene", "scene.json", "-o", name]);
    // No --frames: the farm takes the scene's frames.
    let ids = submit(dir, &["--chunks", "3"], &cmd, &mut jobs);
    assert_eq!(ids.len(), 3);
    let (first, last) = (SMOKE_FRAMES / 3 + 1, 2 * SMOKE_FRAMES / 3);
    let log = out.join(format!("reports/chunk_{first}-{last}.jsonl"));
    let written = || {
        std::fs::read_to_string(&log)
            .map(|t| t.lines().filter(|l| l.contains("\"frame\"")).count())
            .unwrap_or(0)
    };
    wait_for("chunk 1 to write 5 frames", deadline, &ids, &out, || {
        written() >= 5
    });
    let state = job_field(&ids[1], "JobState");
    assert_eq!(
        state,
        ["RUNNING"],
        "chunk 1 must still run when it is killed (a longer scene is needed)"
    );
    let victim = ids[1].as_str();
    if cancel {
        let out_s = Command::new("scancel")
            .arg(victim)
            .output()
            .expect("scancel runs");
        assert!(out_s.status.success());
        wait_for("chunk 1 to be cancelled", deadline, &ids, &out, || {
            job_field(victim, "JobState") == ["CANCELLED"]
        });
        // Its dependent stays pending, its dependency never to be satisfied …
        wait_for("chunk 2 to be stuck", deadline, &ids, &out, || {
            job_field(&ids[2], "Reason") == ["DependencyNeverSatisfied"]
        });
        assert_eq!(job_field(&ids[2], "JobState"), ["PENDING"]);
        // … until chunk 1 is requeued and the dependency is given again.
        scontrol(&["requeue", victim]);
        scontrol(&[
            "update",
            &format!("JobId={}", ids[2]),
            &format!("Dependency=afterok:{victim}_1"),
        ]);
    } else {
        scontrol(&["requeue", victim]);
    }
    wait_completed(&ids, deadline, &out);
    assert_eq!(job_field(victim, "Restarts"), ["1"], "chunk 1 ran twice");

    let r = chunk_report(&out, first, last);
    let after = r["run"]["started_after_frame"]
        .as_i64()
        .unwrap_or_else(|| panic!("the rerun of chunk 1 started from nothing: {}", r["run"]));
    assert!(
        after > first && after < last,
        "the rerun of chunk {first}-{last} continued after frame {after}: it must resume inside its range"
    );
    // The report keeps every frame of the killed run (the output thread logs a frame's
    // report line before its checkpoint, so a kill between them cannot lose a line).
    let have = frames_of(&r);
    let want: Vec<i64> = (first..=last).collect();
    assert_eq!(have, want, "the report keeps the frames of the killed run");
    assert_eq!(
        chunk_report(&out, last + 1, SMOKE_FRAMES)["run"]["started_after_frame"].as_i64(),
        Some(last),
        "chunk 2 continues chunk 1"
    );
    let tmp: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(tmp.is_empty(), "temporary files left: {tmp:?}");
    out
}

#[test]
fn a_smoke_chunk_killed_mid_run_resumes_and_the_chain_finishes_identically() {
    let Some(_cluster) = cluster() else { return };
    let d = tempfile::tempdir().unwrap();
    let dir = d.path();
    smoke_scene(dir);
    let deadline = Instant::now() + BUDGET;
    // Both recoveries and the local reference run at once (2 CPUs on the node).
    let (requeued, cancelled) = std::thread::scope(|s| {
        let local = s.spawn(|| {
            run(bin().current_dir(dir).args([
                "-q",
                "smoke",
                "--scene",
                "scene.json",
                "-o",
                "local",
            ]))
        });
        let a = s.spawn(|| killed_chain(dir, "requeued", false, deadline));
        let b = s.spawn(|| killed_chain(dir, "cancelled", true, deadline));
        let join = |h: std::thread::ScopedJoinHandle<'_, PathBuf>| {
            h.join().unwrap_or_else(|e| std::panic::resume_unwind(e))
        };
        let (a, b) = (join(a), join(b));
        ok(&local.join().unwrap());
        (a, b)
    });
    for f in 1..=SMOKE_FRAMES {
        let name = format!("particles_{f:04}.ply");
        let want = std::fs::read(dir.join("local").join(&name)).unwrap();
        for out in [&requeued, &cancelled] {
            assert!(
                std::fs::read(out.join(&name)).unwrap() == want,
                "{} differs from the local run",
                out.join(&name).display()
            );
        }
    }
}

#[test]
fn bad_farm_usage_is_a_one_line_usage_error() {
    // No cluster needed: all of these stop before anything is written or submitted.
    let d = tempfile::tempdir().unwrap();
    let c = tempfile::tempdir().unwrap();
    let bad_config = write(c.path(), "bad.json", r#"{"bouyancy": 1}"#)
        .display()
        .to_string();
    let input = fixture("upres/double_drop/frame_{:04}.ply")
        .display()
        .to_string();
    for (farm, cmd, needle) in [
        (
            &["--chunks", "2"][..],
            &["upres", "--input", &input, "--frames", "4-11"][..],
            "after `--`",
        ),
        (&["--chunks", "2", "--"], &[], "after `--`"),
        (&["--chunks", "2", "--"], &["demo"], "`demo` is not"),
        (
            &["--chunks", "9", "--"],
            &["upres", "--input", &input, "--frames", "4-11"],
            "only 8 frame(s)",
        ),
        (
            &["--chunk-size", "0", "--"],
            &["upres", "--input", &input, "--frames", "4-11"],
            "at least 1",
        ),
        (
            &["--chunks", "2", "--"],
            &["upres", "--input", &input],
            "needs --frames",
        ),
        (
            &["--chunks", "2", "--"],
            &["upres", "--frames", "4-11", "--bogus"],
            "--bogus",
        ),
        (
            &["--chunks", "2", "--"],
            &["upres", "--frames", "4-11", "--config", &bad_config],
            "`bouyancy`",
        ),
    ] {
        let r = run(bin()
            .current_dir(d.path())
            .args(["-q", "farm", "slurm"])
            .args(farm)
            .args(cmd));
        crate::util::assert_one_line_error(&r, 2, needle);
    }
    assert!(
        std::fs::read_dir(d.path()).unwrap().next().is_none(),
        "nothing written"
    );
}

#[test]
fn submit_without_sbatch_is_a_one_line_runtime_error() {
    let d = tempfile::tempdir().unwrap();
    let empty = d.path().join("no-slurm-here");
    std::fs::create_dir(&empty).unwrap();
    let r = run(bin()
        .current_dir(d.path())
        .env("PATH", &empty)
        .args(["-q", "farm", "slurm", "--submit", "--chunks", "2", "--"])
        .args(upres_cmd("out")));
    crate::util::assert_one_line_error(&r, 1, "sbatch --parsable --array=0");
    assert!(r.stderr.contains("not found"), "{}", r.stderr);
    // The scripts are written, to be submitted later.
    assert!(d.path().join("out/slurm/submit.sh").is_file());
}

#[test]
fn a_failing_sbatch_is_a_one_line_runtime_error_naming_it() {
    let Some(_cluster) = cluster() else { return };
    let d = tempfile::tempdir().unwrap();
    let r = run(bin()
        .current_dir(d.path())
        .args(["-q", "farm", "slurm", "--submit", "--chunks", "2"])
        .arg("--sbatch=--partition=no-such-partition")
        .arg("--")
        .args(upres_cmd("out")));
    crate::util::assert_one_line_error(&r, 1, "Invalid partition");
    assert!(r.stderr.contains("sbatch --parsable"), "{}", r.stderr);
    assert!(r.stdout.is_empty(), "no job submitted: {}", r.stdout);
}
