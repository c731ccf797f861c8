//! `iterfx upres --model wrinkles` on the viscous-pour fixture (§2.C): a run writes its
//! frames and reports its iterations, bad wrinkle values are usage errors, and a stopped and
//! resumed run writes the same files.

use crate::util::{assert_one_line_error, bin, fixture, run};
use std::fs;

fn pattern() -> String {
    fixture("upres/viscous_pour/frame_{:04}.ply")
        .display()
        .to_string()
}

#[test]
fn wrinkles_run_writes_frames_and_reports_iterations() {
    let d = tempfile::tempdir().unwrap();
    let r = run(bin()
        .args(["-q", "upres", "--model", "wrinkles", "--input", &pattern()])
        .args(["--frames", "3-6", "--sequence-start", "3"])
        .args(["--lambda-c", "0.05", "--density", "12"])
        .args([
            "--walls",
            "-1,-1,0,1,1,2",
            "--wrinkle-max-iterations",
            "30",
            "-o",
        ])
        .arg(d.path()));
    assert_eq!(r.code, 0, "{}", r.stderr);
    for f in 3..=6 {
        for kind in ["surface", "displaced"] {
            assert!(d.path().join(format!("{kind}_{f:04}.ply")).is_file());
        }
    }
    let report: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(d.path().join("report.json")).unwrap()).unwrap();
    assert_eq!(report["params"]["model"], "wrinkles");
    let frames = report["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 4);
    for f in &frames[1..] {
        let w = &f["stats"]["wrinkles"];
        let it = w["iterations"].as_u64().unwrap();
        assert!((1..=30).contains(&it), "{w}");
        assert!(w["final_change"].as_f64().unwrap().is_finite(), "{w}");
        // Saturated below --max-amplitude (default λf = π·0.075/12 ≈ 0.0196).
        assert!(w["max_abs_height"].as_f64().unwrap() <= 0.0197, "{w}");
    }
}

#[test]
fn bad_wrinkle_values_are_one_line_usage_errors() {
    for (flag, value, needle) in [
        ("--alpha-h", "-0.1", "alpha_h"),
        ("--alpha-laplacian", "-1", "alpha_laplacian"),
        ("--wrinkle-tolerance", "0", "wrinkle_tolerance"),
    ] {
        let d = tempfile::tempdir().unwrap();
        let r = run(bin()
            .args(["upres", "--model", "wrinkles", "--input", &pattern()])
            .args(["--frames", "0-1", flag, value, "-o"])
            .arg(d.path()));
        assert_one_line_error(&r, 2, needle);
    }
}

#[test]
fn a_wrinkles_run_stopped_after_a_frame_and_resumed_writes_identical_files() {
    let full = tempfile::tempdir().unwrap();
    let part = tempfile::tempdir().unwrap();
    let pat = pattern();
    let args = [
        "-q",
        "upres",
        "--model",
        "wrinkles",
        "--input",
        &pat,
        "--lambda-c",
        "0.05",
        "--density",
        "12",
        "--walls=-1,-1,0,1,1,2",
        "--sequence-start",
        "2",
    ];
    let go = |threads: &str, frames: &str, resume: bool, dir: &std::path::Path| {
        let mut c = bin();
        c.env("RAYON_NUM_THREADS", threads)
            .args(args)
            .args(["--frames", frames]);
        if resume {
            c.arg("--resume");
        }
        let r = run(c.arg("-o").arg(dir));
        assert_eq!(r.code, 0, "{}", r.stderr);
    };
    // Uninterrupted on 1 thread; stopped after frame 4 on 2 threads, resumed on 3.
    go("1", "2-6", false, full.path());
    go("2", "2-4", false, part.path());
    assert!(!part.path().join("surface_0005.ply").exists());
    go("3", "2-6", true, part.path());
    crate::util::assert_same_upres_outputs(full.path(), part.path(), 2..=6);
    // The resumed frames ran the wrinkle iteration from the restored heights.
    let report: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(part.path().join("report.json")).unwrap())
            .unwrap();
    let frames = report["frames"].as_array().unwrap();
    let last = &frames[frames.len() - 1]["stats"]["wrinkles"];
    assert!(last["max_abs_height"].as_f64().unwrap() > 0.0, "{last}");
    assert!(last["rms_change"].as_f64().unwrap() <= last["final_change"].as_f64().unwrap());
}
