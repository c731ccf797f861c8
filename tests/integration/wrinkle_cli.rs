//! `iterfx upres --model wrinkles` on the viscous-pour fixture (§2.C, issue 5).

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
        .args(["--frames", "3-6", "--lambda-c", "0.05", "--density", "12"])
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
        // Clamped to --max-amplitude (default λf = π·0.075/12 ≈ 0.0196).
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
