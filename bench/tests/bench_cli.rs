//! The `iterfx-bench` binary. `iterfx-bench upres --quick` on its default data, the
//! repository's fixtures: the harness writes its files, its numbers are sane, and the
//! reference settings are at equal quality with the reference implementation's own surfaces
//! (wall_splash frames 0, 5, 10). `iterfx-bench smoke --quick` writes its tables and plots;
//! `iterfx-bench smoke3 --quick` orders the 3D projection solvers and compares runs with its
//! reference.

use std::path::Path;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_iterfx-bench"))
}

struct Run {
    code: i32,
    stdout: String,
    stderr: String,
}

fn run(cmd: &mut Command) -> Run {
    let out = cmd.output().expect("binary runs");
    Run {
        code: out.status.code().unwrap_or(-1),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

/// A failed run printed one error line naming `needle`, exited with `code`, did not panic.
fn assert_one_line_error(r: &Run, code: i32, needle: &str) {
    assert_eq!(r.code, code, "exit code; stderr: {}", r.stderr);
    assert!(!r.stderr.contains("panicked"), "panic: {}", r.stderr);
    let lines: Vec<&str> = r.stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "one error line expected, got: {lines:?}");
    assert!(
        lines[0].contains(needle),
        "{:?} should name {needle:?}",
        lines[0]
    );
}

/// An 8-bit RGB plot of 1200 × 800 pixels that is not blank: a white background, black
/// ink (frame, ticks, labels) and coloured series.
fn assert_is_a_plot(png: &Path) {
    let img = iterfx::io::image::read_image(png).unwrap();
    assert_eq!(
        (img.width, img.height, img.num_channels()),
        (1200, 800, 3),
        "{png:?}"
    );
    let n = img.width * img.height;
    let rgb = |i: usize| [0, 1, 2].map(|c| img.channels[c].data[i]);
    let white = (0..n).filter(|&i| rgb(i).iter().all(|&v| v > 0.99)).count();
    let black = (0..n).filter(|&i| rgb(i).iter().all(|&v| v < 0.2)).count();
    let coloured = (0..n)
        .filter(|&i| {
            let c = rgb(i);
            let (lo, hi) = (c[0].min(c[1]).min(c[2]), c[0].max(c[1]).max(c[2]));
            hi - lo > 0.3
        })
        .count();
    assert!(white > n / 2, "{png:?}: {white} white of {n}");
    assert!(black > 2000, "{png:?}: {black} black pixels");
    assert!(coloured > 400, "{png:?}: {coloured} coloured pixels");
}

#[test]
fn bench_upres_quick_measures_equal_quality_and_writes_its_files() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("bench");
    // No --data: the default is the double_drop frames 4-11 in tests/fixtures.
    let r = run(bin().args(["upres", "--quick", "-o"]).arg(&out));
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
    assert_eq!(json["config"]["frames"], serde_json::json!([4, 7]));
    for png in ["upres_error_vs_time.png", "upres_wave_error_vs_time.png"] {
        assert_is_a_plot(&out.join(png));
    }
}

#[test]
fn bench_upres_reports_a_missing_data_dir_on_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let r = run(bin()
        .args(["upres", "--quick", "--data"])
        .arg(dir.path().join("nowhere"))
        .arg("-o")
        .arg(dir.path().join("out")));
    assert_one_line_error(&r, 1, "nowhere");
}

/// `iterfx-bench smoke --quick`: the 2D speed–accuracy harness writes its three CSVs (with
/// rows for both tilings and the reference), both plots and the summary.
#[test]
fn bench_smoke_quick_writes_csv_json_and_plots() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("bench");
    let r = run(bin().args(["smoke", "--quick", "-o"]).arg(&out));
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
        assert_is_a_plot(&out.join(png));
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

/// `iterfx-bench smoke3 --quick`: the 3D harness on a one-level plume. Its numbers are
/// deterministic (only the timings vary): every solver's velocity error falls with its
/// iterations and with line blocks against points, a warm start beats a cold one at 10
/// sweeps, the converged solve reaches its
/// tolerance, and in the full runs the reference is at zero distance from itself while the
/// residual per frame orders the solvers as their iterations do.
#[test]
fn bench_smoke3_quick_orders_solvers_and_compares_runs_with_the_reference() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("bench");
    let r = run(bin().args(["smoke3", "--quick", "-o"]).arg(&out));
    assert_eq!(r.code, 0, "stderr: {}", r.stderr);
    assert!(r.stdout.contains("Projection solvers on the default run"));
    // Sweep rows: 2 starts × (3 sweeps + 2 × 2 CG counts) × 2 block kinds, + 2 starts × 2
    // relaxed line CG counts.
    for (name, rows) in [("smoke3_sweeps.csv", 32), ("smoke3_runs.csv", 5)] {
        let text = std::fs::read_to_string(out.join(name)).unwrap();
        assert!(text.lines().next().unwrap().contains("velocity_error"));
        assert_eq!(text.lines().count() - 1, rows, "{name}");
    }
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("smoke3_summary.json")).unwrap()).unwrap();
    let error = |start: &str, solver: &str, n: u64| {
        v["sweeps"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["start"] == start && r["solver"] == solver && r["iterations"] == n)
            .unwrap()["velocity_error"]
            .as_f64()
            .unwrap()
    };
    for start in ["cold", "warm"] {
        assert!(error(start, "gauss-seidel", 1) > error(start, "gauss-seidel", 10));
        assert!(error(start, "gauss-seidel", 10) > error(start, "gauss-seidel", 100));
        assert!(error(start, "cg", 4) > error(start, "cg", 40));
        assert!(error(start, "cg-jacobi", 4) > error(start, "cg-jacobi", 40));
        assert!(error(start, "cg", 40) < 1e-4, "{start}");
        // Line blocks: every solver gains on its point form at equal iterations.
        for (solver, n) in [
            ("gauss-seidel", 10),
            ("cg", 4),
            ("cg-jacobi", 4),
            ("cg-jacobi", 40),
        ] {
            let line = format!("{solver}-line");
            assert!(
                error(start, &line, n) < error(start, solver, n),
                "{start} {solver} {n}"
            );
        }
    }
    assert!(error("warm", "gauss-seidel", 10) < error("cold", "gauss-seidel", 10));
    assert!(v["converged"]["residual"].as_f64().unwrap() <= 1e-9);
    let runs = v["runs"].as_array().unwrap();
    let row = |name: &str| runs.iter().find(|r| r["setting"] == name).unwrap();
    let num = |name: &str, key: &str| row(name)[key].as_f64().unwrap();
    assert_eq!(num("reference", "velocity_error"), 0.0);
    assert_eq!(num("reference", "particle_offset_rms"), 0.0);
    assert!(num("reference", "residual_mean") <= 1e-4);
    assert!(num("cg 20", "residual_mean") < num("default", "residual_mean"));
    assert!(num("default", "residual_mean") < num("sweeps 3", "residual_mean"));
    for r in runs {
        let e = r["velocity_error"].as_f64().unwrap();
        assert!(e.is_finite() && e < 1.0, "{}: {e}", r["setting"]);
        assert_eq!(r["bases"], row("default")["bases"]);
    }
}

#[test]
fn bad_frame_ranges_are_usage_errors() {
    let dir = tempfile::tempdir().unwrap();
    let r = run(bin()
        .args(["upres", "--frames", "7-5", "-o"])
        .arg(dir.path().join("out")));
    assert_one_line_error(&r, 2, "--frames");
    assert!(!dir.path().join("out").exists());
}

#[test]
fn documented_help_is_current() {
    // docs/bench-help.md holds `iterfx-bench --help`; regenerate with
    // `ITERFX_UPDATE_HELP=1 cargo test --release -p iterfx-bench documented_help`.
    let r = run(bin().arg("--help").env("COLUMNS", "100"));
    assert_eq!(r.code, 0);
    for what in ["decompose", "upres", "smoke", "smoke3", "--data", "--quick"] {
        assert!(r.stdout.contains(what), "--help lacks {what}");
    }
    let doc = format!(
        "# `iterfx-bench --help`\n\nGenerated from the binary (see bench/tests/bench_cli.rs); do not edit.\n\n```text\n{}```\n",
        r.stdout
    );
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/bench-help.md");
    if std::env::var_os("ITERFX_UPDATE_HELP").is_some() {
        std::fs::write(&path, &doc).unwrap();
    }
    let have = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        have == doc,
        "docs/bench-help.md is stale: rerun with ITERFX_UPDATE_HELP=1"
    );
}
