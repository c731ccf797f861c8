//! One resume and hand-over rule for every subcommand, end to end: chunks that hand over
//! checkpoints write the bytes of one uninterrupted run, refused resumes and hand-overs
//! name what is wrong and touch nothing, warm starts survive, velocities use the
//! real gap between the frames read.

use crate::decompose_cli::{decompose, focal_stack, ok, read_json, write_rgbd};
use crate::util::{assert_one_line_error, assert_same_upres_outputs, bin, fixture, run, Run};
use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use crate::upres_cli::FAST;

fn pattern() -> String {
    fixture("upres/double_drop/frame_{:04}.ply")
        .display()
        .to_string()
}

fn upres(out: &Path, extra: &[&str]) -> Run {
    let p = pattern();
    run(bin()
        .args(["-q", "upres", "--input", &p])
        .args(FAST)
        .arg("-o")
        .arg(out)
        .args(extra))
}

/// Every file of a directory (not its hidden run metadata), by name.
fn files(dir: &Path, prefix: &str) -> BTreeMap<String, Vec<u8>> {
    fs::read_dir(dir)
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
        .map(|e| {
            (
                e.file_name().to_string_lossy().to_string(),
                fs::read(e.path()).unwrap(),
            )
        })
        .collect()
}

#[test]
fn upres_chunks_in_their_own_directories_hand_over_and_equal_one_run() {
    let t = tempfile::tempdir().unwrap();
    let full = t.path().join("full");
    ok(&upres(&full, &["--frames", "4-11"]));
    // Four chunks, each in its own directory, each from the one before (a checkpoint file,
    // or the directory holding it): the output path is not part of the fingerprint.
    let mut prev: Option<PathBuf> = None;
    for (k, r) in ["4-5", "6-7", "8-9", "10-11"].iter().enumerate() {
        let dir = t.path().join(format!("chunk{k}"));
        let mut extra = vec!["--frames", r];
        let from;
        if let Some(p) = &prev {
            from = if k % 2 == 0 {
                p.join("checkpoint.bin").display().to_string()
            } else {
                p.display().to_string()
            };
            extra.extend(["--start-from", from.as_str()]);
        }
        ok(&upres(&dir, &extra));
        let (a, b) = (4 + 2 * k as i64, 5 + 2 * k as i64);
        assert_same_upres_outputs(&full, &dir, a..=b);
        prev = Some(dir);
    }

    // Without a checkpoint a later chunk is refused (exit 1), naming what it needs …
    let lone = t.path().join("lone");
    let r = upres(&lone, &["--frames", "8-11"]);
    assert_one_line_error(&r, 1, "starts at frame 4");
    assert!(r.stderr.contains("after frame 7"), "{}", r.stderr);
    assert!(!lone.join("surface_0008.ply").exists());
    // … unless the prefix is simulated, which writes the same frames.
    ok(&upres(&lone, &["--frames", "8-11", "--simulate-prefix"]));
    assert_same_upres_outputs(&full, &lone, 8..=11);
    assert!(!lone.join("surface_0007.ply").exists());

    // A hand-over from a state that is not the frame before: exit 2, both frames.
    let bad = t.path().join("bad");
    let from = t.path().join("chunk0").display().to_string();
    let r = upres(&bad, &["--frames", "8-9", "--start-from", &from]);
    assert_one_line_error(&r, 2, "after frame 5");
    assert!(r.stderr.contains("after frame 7"), "{}", r.stderr);
    // Another parameter: exit 2 naming it, old → new.
    let r = upres(
        &bad,
        &["--frames", "6-7", "--start-from", &from, "--seed", "2"],
    );
    assert_one_line_error(&r, 2, "seed: 1 → 2");
    assert!(!bad.join("surface_0006.ply").exists());
}

#[test]
fn upres_resume_keeps_the_report_and_refuses_what_does_not_continue() {
    let t = tempfile::tempdir().unwrap();
    let full = t.path().join("full");
    ok(&upres(&full, &["--frames", "4-11"]));
    // A run stopped after frame 7, resumed from another spelling of the same directory
    // (relative to the working directory instead of absolute).
    let part = t.path().join("part");
    ok(&upres(
        &part,
        &["--frames", "4-7", "--checkpoint-every", "2"],
    ));
    let p = pattern();
    ok(&run(bin()
        .current_dir(t.path())
        .args(["-q", "upres", "--input", &p])
        .args(FAST)
        .args(["-o", "./part", "--frames", "4-11", "--resume"])));
    assert_same_upres_outputs(&full, &part, 4..=11);
    let rep = read_json(&part.join("report.json"));
    let frames: Vec<i64> = rep["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["frame"].as_i64().unwrap())
        .collect();
    assert_eq!(frames, (4..=11).collect::<Vec<_>>(), "every frame, once");
    assert_eq!(rep["run"]["started_after_frame"], 7);
    assert_eq!(rep["complete"], true);
    // The log has one line per frame too (and the λc warning, once).
    let log = fs::read_to_string(part.join("report.jsonl")).unwrap();
    let frame_lines = log.lines().filter(|l| l.contains("\"frame\":")).count();
    assert_eq!(frame_lines, 8, "{log}");
    assert_eq!(rep["warnings"].as_array().unwrap().len(), 1);

    // Frames after a gap: the state is frame 11, the range needs frame 13 (none) — and a
    // range entirely before the state: both refused naming both frames.
    let r = upres(&part, &["--frames", "4-5", "--resume"]);
    assert_one_line_error(&r, 2, "after frame 11");
    let before = files(&part, "surface_");
    let q = t.path().join("q");
    ok(&upres(&q, &["--frames", "4-5"]));
    let r = upres(&q, &["--frames", "8-10", "--resume"]);
    assert_one_line_error(&r, 2, "after frame 5");
    assert!(r.stderr.contains("after frame 7"), "{}", r.stderr);
    assert!(!q.join("surface_0008.ply").exists());

    // A corrupted checkpoint (one flipped bit) is refused, naming the file.
    let ck = q.join("checkpoint.bin");
    let mut b = fs::read(&ck).unwrap();
    let mid = b.len() / 2;
    b[mid] ^= 4;
    fs::write(&ck, &b).unwrap();
    let r = upres(&q, &["--frames", "4-7", "--resume"]);
    assert_one_line_error(&r, 1, "checkpoint.bin");
    assert!(r.stderr.contains("checksum"), "{}", r.stderr);
    // A smoke checkpoint in an upres directory.
    let sm = t.path().join("sm");
    let scene = crate::util::write(
        t.path(),
        "s.json",
        r#"{"dimension": 2, "domain": {"min": [0, 0], "max": [1, 1]}, "frames": 2,
            "layers": {"levels": 1}, "sources": []}"#,
    );
    let r = run(bin()
        .args(["-q", "smoke", "--scene"])
        .arg(&scene)
        .arg("-o")
        .arg(&sm));
    ok(&r);
    fs::copy(sm.join("checkpoint.bin"), &ck).unwrap();
    let r = upres(&q, &["--frames", "4-7", "--resume"]);
    assert_one_line_error(&r, 2, "iterfx smoke");
    // An overlapping chunk in a directory that holds another chunk's frames.
    let r = upres(
        &part,
        &["--frames", "6-9", "--start-from", full.to_str().unwrap()],
    );
    assert_one_line_error(&r, 2, "belong to another chunk");
    assert_eq!(files(&part, "surface_"), before, "no earlier file modified");
}

/// Frames written with velocities vx, vy, vz: a blob moving +x by `step` per frame, with
/// velocity `v` (input units per time unit) in the files.
fn moving_blob(dir: &Path, frames: &[i64], name: impl Fn(i64) -> String, step: f64, v: f64) {
    let lc = 0.05;
    for &f in frames {
        let mut s = String::new();
        let mut n = 0;
        let h = 0.5 * lc;
        for i in -6i64..=6 {
            for j in -6i64..=6 {
                for k in -6i64..=6 {
                    let p = [i as f64 * h, j as f64 * h, k as f64 * h];
                    if p.iter().map(|x| x * x).sum::<f64>() <= 0.15 * 0.15 {
                        let jit = ((i * 31 + j * 17 + k * 7) as f64).sin() * 0.1 * h;
                        s.push_str(&format!(
                            "{} {} {} {v} 0 0\n",
                            0.5 + p[0] + jit + step * f as f64,
                            0.5 + p[1] - jit,
                            0.5 + p[2]
                        ));
                        n += 1;
                    }
                }
            }
        }
        let head = format!("ply\nformat ascii 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\nproperty float vx\nproperty float vy\nproperty float vz\nend_header\n");
        fs::write(dir.join(name(f)), head + &s).unwrap();
    }
}

/// A PLY file's body (what follows the header, which names the frame).
fn body(p: &Path) -> Vec<u8> {
    let b = fs::read(p).unwrap();
    let end = b.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    b[end..].to_vec()
}

#[test]
fn velocities_carry_particles_over_the_real_gap_between_the_frames_read() {
    let t = tempfile::tempdir().unwrap();
    let v = 0.02;
    // a: frames 0, 2, 4 of a sequence with 1 time unit per frame; b: the same positions
    // as consecutive frames 0, 1, 2 of 2 time units each (same velocity per time unit).
    moving_blob(t.path(), &[0, 2, 4], |f| format!("a_{f:04}.ply"), v, v);
    moving_blob(
        t.path(),
        &[0, 1, 2],
        |f| format!("b_{f:04}.ply"),
        2.0 * v,
        v,
    );
    // The b frames hold the a positions at half the frame numbers.
    for (a, b) in [(0, 0), (2, 1), (4, 2)] {
        let pa = t.path().join(format!("a_{a:04}.ply"));
        let pb = t.path().join(format!("b_{b:04}.ply"));
        let strip = |s: String| -> Vec<String> {
            s.lines()
                .filter(|l| !l.starts_with("ply") && l.split(' ').count() == 6)
                .map(|l| l.split(' ').take(3).collect::<Vec<_>>().join(" "))
                .collect()
        };
        assert_eq!(
            strip(fs::read_to_string(pa).unwrap()),
            strip(fs::read_to_string(pb).unwrap())
        );
    }
    let go = |input: &str, frames: &str, extra: &[&str], out: &str| {
        let p = t.path().join(input).display().to_string();
        ok(&run(bin()
            .args(["-q", "upres", "--input", &p, "--frames", frames])
            .args(["--lambda-c", "0.05"])
            .args(FAST)
            .args(extra)
            .arg("-o")
            .arg(t.path().join(out))));
    };
    // Every other frame, 1 time unit per frame, vs consecutive frames of 2 time units.
    go("a_{:04}.ply", "0-4:2", &[], "stepped");
    go("b_{:04}.ply", "0-2", &["--frame-time", "2"], "dense");
    for (a, b) in [(2, 1), (4, 2)] {
        assert_eq!(
            body(&t.path().join(format!("stepped/surface_{a:04}.ply"))),
            body(&t.path().join(format!("dense/surface_{b:04}.ply"))),
            "frame {a}"
        );
    }
    // Frames 1 and 3 missing and skipped: the same gaps.
    go("a_{:04}.ply", "0-4", &["--skip-missing"], "skipped");
    assert_eq!(
        body(&t.path().join("skipped/surface_0004.ply")),
        body(&t.path().join("stepped/surface_0004.ply"))
    );
}

/// Three frames `seq/0001/` … of small focal stacks.
fn sequence(dir: &Path) {
    for f in 1..=3 {
        write_rgbd(dir, &format!("scene_{f:04}"), 24, 16, 200 + f);
    }
    let rgbd = (
        "scene_{:04}_color.png".to_string(),
        "scene_{:04}_depth.exr".to_string(),
    );
    focal_stack(dir, &rgbd, "0.6:1.8:3", "seq/{:04}/", &["--frames", "1-3"]);
}

fn displays(dir: &Path) -> Vec<Vec<u8>> {
    (0..3)
        .map(|i| fs::read(dir.join(format!("display_{i}.png"))).unwrap())
        .collect()
}

#[test]
fn decompose_warm_start_survives_resume_and_hand_over_and_stale_outputs_are_refused() {
    let t = tempfile::tempdir().unwrap();
    sequence(t.path());
    let dec = |frames: &str, out: &str, extra: &[&str]| {
        run(decompose(t.path())
            .args(["-q", "--focal-stack", "seq/{:04}/", "--frames", frames])
            .args(["--iterations", "2", "-o", out])
            .args(extra))
    };
    ok(&dec("1-3", "full", &["--warm-start"]));
    ok(&dec("3", "cold", &["--sequence-start", "3"]));
    // Warm frame 3 is not a cold start of frame 3 (the warm start matters) …
    assert_ne!(
        displays(&t.path().join("full/0003")),
        displays(&t.path().join("cold/0003"))
    );
    // … and a run stopped after frame 2 and resumed gives the warm frame 3.
    ok(&dec("1-2", "part", &["--warm-start"]));
    ok(&dec("1-3", "part", &["--warm-start", "--resume"]));
    assert_eq!(
        displays(&t.path().join("full/0003")),
        displays(&t.path().join("part/0003"))
    );
    // So does a chunk 3-3 started from chunk 1-2's checkpoint.
    ok(&dec("1-2", "c1", &["--warm-start"]));
    ok(&dec("3", "c2", &["--warm-start", "--start-from", "c1"]));
    assert_eq!(
        displays(&t.path().join("full/0003")),
        displays(&t.path().join("c2/0003"))
    );

    // Stateless: a resume with other parameters is refused naming the parameter; the
    // frames already written stay as they were.
    ok(&dec("1-3", "plain", &[]));
    let before = displays(&t.path().join("plain/0002"));
    let r = run(decompose(t.path())
        .args(["-q", "--focal-stack", "seq/{:04}/", "--frames", "1-3"])
        .args(["--iterations", "3", "-o", "plain", "--resume"]));
    assert_one_line_error(&r, 2, "iterations: 2 → 3");
    assert_eq!(displays(&t.path().join("plain/0002")), before);
    // A changed input frame is another input.
    let slice = t.path().join("seq/0002/stack.json");
    let mut sc: serde_json::Value = read_json(&slice);
    sc["pupil_mm"] = serde_json::json!(3.5);
    fs::write(&slice, sc.to_string()).unwrap();
    let r = dec("1-3", "plain", &["--resume"]);
    assert_one_line_error(&r, 2, "input.files");
    assert_eq!(displays(&t.path().join("plain/0002")), before);
}

#[test]
fn smoke_resume_removes_stale_temporaries_and_keeps_every_frame_in_the_report() {
    let t = tempfile::tempdir().unwrap();
    let scene = crate::util::write(
        t.path(),
        "s.json",
        r#"{"dimension": 2, "domain": {"min": [0, 0], "max": [2, 2]}, "dt": 0.05, "frames": 8,
            "layers": {"levels": 2}, "coverage": {"strategy": "particles"}, "forces": {"buoyancy": 0.01},
            "sources": [{"shape": "box", "min": [0.8, 0.2], "max": [1.2, 0.4], "rate": 300}]}"#,
    );
    let sm = |out: &str, extra: &[&str]| {
        run(bin()
            .args(["-q", "smoke", "--scene"])
            .arg(&scene)
            .arg("--preview")
            .arg("-o")
            .arg(t.path().join(out))
            .args(extra))
    };
    ok(&sm("full", &[]));
    ok(&sm("part", &["--frames", "1-5"]));
    // A kill during frame 6's preview write leaves its temporary file.
    let tmp = t.path().join("part/.preview_0006.png.4242.0.tmp");
    fs::write(&tmp, b"partial").unwrap();
    ok(&sm("part", &["--resume"]));
    assert!(!tmp.exists(), "stale temporary kept");
    assert_eq!(
        files(&t.path().join("full"), "particles_"),
        files(&t.path().join("part"), "particles_")
    );
    assert_eq!(
        files(&t.path().join("full"), "preview_"),
        files(&t.path().join("part"), "preview_")
    );
    let rep = read_json(&t.path().join("part/report.json"));
    assert_eq!(rep["frames"].as_array().unwrap().len(), 8);
    // Resuming the finished run keeps its report whole.
    ok(&sm("part", &["--resume"]));
    let rep = read_json(&t.path().join("part/report.json"));
    assert_eq!(rep["frames"].as_array().unwrap().len(), 8);
    // A chunk of frames 6-8 from the checkpoint of 1-5.
    ok(&sm("c1", &["--frames", "1-5"]));
    let from = t.path().join("c1").display().to_string();
    ok(&sm("c2", &["--frames", "6-8", "--start-from", &from]));
    for f in 6..=8 {
        let n = format!("particles_{f:04}.ply");
        assert_eq!(
            fs::read(t.path().join("full").join(&n)).unwrap(),
            fs::read(t.path().join("c2").join(&n)).unwrap()
        );
    }
    // Without it: refused.
    let r = sm("c3", &["--frames", "6-8"]);
    assert_one_line_error(&r, 1, "--start-from");
}
