//! `iterfx bench upres --quick` on the repository's fixtures: the harness writes its files,
//! its numbers are sane, and the reference settings are at equal quality with the reference
//! implementation's own surfaces (wall_splash frames 0, 5, 10).

use std::path::PathBuf;

#[test]
fn bench_upres_quick_measures_equal_quality_and_writes_its_files() {
    let fixtures = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/upres");
    let data = fixtures.join("double_drop");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("bench");
    let r = crate::util::run(
        crate::util::bin()
            .args(["bench", "upres", "--quick", "--frames", "4-11", "--data"])
            .arg(&data)
            .arg("-o")
            .arg(&out),
    );
    assert_eq!(r.code, 0, "stderr: {}", r.stderr);
    assert!(r.stdout.contains("Against the reference implementation"));
    assert!(!r.stderr.contains("panicked"), "{}", r.stderr);
    assert!(r.stdout.contains("Speed–accuracy") && r.stdout.contains("kd-tree"));

    let header = |name: &str| -> Vec<String> {
        let text = std::fs::read_to_string(out.join(name)).unwrap();
        assert!(text.lines().count() > 2, "{name}: no rows");
        text.lines()
            .next()
            .unwrap()
            .split(',')
            .map(String::from)
            .collect()
    };
    let stages = header("upres_stages.csv");
    for col in [
        "setting",
        "threads",
        "advection_s",
        "regularisation_s",
        "total_s",
        "points_mean",
    ] {
        assert!(
            stages.iter().any(|c| c == col),
            "upres_stages.csv lacks {col}"
        );
    }
    let sweep = header("upres_speed_accuracy.csv");
    for col in [
        "axis",
        "iterations",
        "laplacian",
        "density",
        "max_neighbours",
        "seconds_per_frame",
        "dist_mean_lf",
        "dist_p95_lf",
        "level_rms_from_1",
        "spacing_cv",
        "wave_diff_rel",
    ] {
        assert!(
            sweep.iter().any(|c| c == col),
            "upres_speed_accuracy.csv lacks {col}"
        );
    }
    let nb = header("upres_neighbours.csv");
    for col in [
        "query",
        "radius",
        "structure",
        "build_s",
        "query_s",
        "identical",
    ] {
        assert!(
            nb.iter().any(|c| c == col),
            "upres_neighbours.csv lacks {col}"
        );
    }
    let csv = std::fs::read_to_string(out.join("upres_neighbours.csv")).unwrap();
    assert!(csv.contains(",kdtree,") && csv.contains(",grid,"));
    assert!(
        csv.lines().skip(1).all(|l| l.ends_with(",true")),
        "grid and kd-tree rows differ:\n{csv}"
    );

    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("upres_summary.json")).unwrap()).unwrap();
    for key in [
        "machine",
        "config",
        "stages",
        "sweep",
        "neighbours",
        "neighbour_frame",
    ] {
        assert!(json.get(key).is_some(), "upres_summary.json lacks {key}");
    }
    assert!(!json["sweep"].as_array().unwrap().is_empty());

    // The stage rows account for the frame (every stage non-negative, less than a quarter
    // of the time outside them) and the surfaces have a plausible size (the quick runs use
    // density 8 on double_drop frames 4-7: a few thousand points).
    for row in json["stages"].as_array().unwrap() {
        let f = |k: &str| row[k].as_f64().unwrap();
        let stages = [
            "advection_s",
            "regularisation_s",
            "curvature_s",
            "laplacian_s",
            "wave_s",
            "other_s",
        ];
        assert!(stages.iter().all(|&k| f(k) >= 0.0), "{row}");
        assert!(f("other_s") < 0.25 * f("total_s"), "{row}");
        assert!((1000.0..20000.0).contains(&f("points_mean")), "{row}");
    }
    // More maintenance iterations bring the surface closer to the converged reference.
    let dist = |label: &str| {
        json["sweep"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["axis"] == "iterations" && r["label"] == label)
            .unwrap()["metrics"]["dist_mean_lf"]
            .as_f64()
            .unwrap()
    };
    assert!(
        dist("3 it.") < dist("1 it."),
        "{} vs {}",
        dist("3 it."),
        dist("1 it.")
    );

    // Equal quality against the plugin on every frame it left a surface for.
    let reference = &json["reference"];
    let frames = reference["frames"].as_array().unwrap();
    let compared: Vec<i64> = frames
        .iter()
        .map(|f| f["frame"].as_i64().unwrap())
        .collect();
    assert_eq!(compared, [0, 5, 10]);
    for (f, plugin_points) in frames.iter().zip([5814, 4954, 4803]) {
        assert_eq!(f["reference_points"], plugin_points);
        assert!(f["coverage"].as_f64().unwrap() >= 0.98, "{f}");
        assert!(f["to_reference"].as_f64().unwrap() <= 0.08, "{f}");
        assert!(f["from_reference"].as_f64().unwrap() <= 0.08, "{f}");
        let ours = f["points"].as_f64().unwrap() / plugin_points as f64;
        assert!((0.8..2.0).contains(&ours), "{f}");
    }
    assert_eq!(reference["equal_quality"], true);
    assert!(reference["median_s"].as_f64().unwrap() > 0.0);
    let csv = std::fs::read_to_string(out.join("upres_reference.csv")).unwrap();
    assert_eq!(csv.lines().count(), 4, "{csv}");
    for png in ["upres_error_vs_time.png", "upres_wave_error_vs_time.png"] {
        assert!(
            std::fs::metadata(out.join(png)).unwrap().len() > 1000,
            "{png}"
        );
    }
}

#[test]
fn bench_upres_reports_a_missing_data_dir_on_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let r = crate::util::run(
        crate::util::bin()
            .args(["bench", "upres", "--quick", "--data"])
            .arg(dir.path().join("nowhere"))
            .arg("-o")
            .arg(dir.path().join("out")),
    );
    crate::util::assert_one_line_error(&r, 1, "nowhere");
}

/// `iterfx bench smoke --quick`: the 2D speed–accuracy harness writes its three CSVs (with
/// rows for both tilings and the reference), both plots and the summary.
#[test]
fn bench_smoke_quick_writes_csv_json_and_plots() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("bench");
    let r = crate::util::run(
        crate::util::bin()
            .args(["bench", "smoke", "--quick", "-o"])
            .arg(&out),
    );
    assert_eq!(r.code, 0, "stderr: {}", r.stderr);
    assert!(r.stdout.contains("Gauss–Seidel sweeps vs residual"));
    for (name, col, rows) in [
        ("smoke_gs_sweeps.csv", "velocity_error", 40),
        ("smoke_projection.csv", "converged_error", 3),
        ("smoke_runs.csv", "seconds_per_frame", 3),
    ] {
        let text = std::fs::read_to_string(out.join(name)).unwrap();
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        assert!(header.contains(&col), "{name} lacks {col}");
        assert_eq!(lines.count(), rows, "{name}");
    }
    for png in ["smoke_error_vs_time.png", "smoke_gs_sweeps.png"] {
        assert!(std::fs::metadata(out.join(png)).unwrap().len() > 1000);
    }
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("smoke_summary.json")).unwrap()).unwrap();
    // At φ = 1/4 from a cold start the velocity error of CG falls with every iteration, and
    // the symmetric Gauss–Seidel preconditioner beats the diagonal one at equal iterations.
    let error = |solver: &str, n: u64| {
        v["sweeps"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| {
                r["phi"] == 0.25
                    && r["start"] == "cold"
                    && r["solver"] == solver
                    && r["sweeps"] == n
            })
            .unwrap()["velocity_error"]
            .as_f64()
            .unwrap()
    };
    assert!(error("cg", 1) > error("cg", 2) && error("cg", 2) > error("cg", 4));
    assert!(error("cg", 4) < error("cg-jacobi", 4));
    assert_eq!(v["config"]["reference_levels"], 2);
    assert_eq!(v["runs"].as_array().unwrap().len(), 3);
}
