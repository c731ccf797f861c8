//! `iterfx smoke` (the simulation driver) end to end: bad scenes are one-line usage errors
//! (exit 2) naming the file and leave no output; `--print-config` of the embedded default is
//! `configs/smoke-plume.json`; a valid scene either runs (once a model is wired) or fails
//! cleanly with the not-wired message.

use crate::util::{assert_one_line_error, bin, run, write};
use serde_json::Value;
use std::fs;
use std::path::Path;

/// Runs `smoke --scene FILE --output DIR/out` and checks a one-line exit-2 error naming
/// `needle` and that nothing was written.
fn refused(dir: &Path, scene: &Path, needle: &str) {
    let out = dir.join("out");
    let r = run(bin()
        .args(["smoke", "--scene"])
        .arg(scene)
        .arg("--output")
        .arg(&out));
    assert_one_line_error(&r, 2, needle);
    assert!(
        r.stderr.contains(&scene.display().to_string()),
        "the error names the scene file: {}",
        r.stderr
    );
    assert!(!out.exists(), "no output for a refused scene: {}", r.stderr);
}

#[test]
fn bad_scenes_are_one_line_usage_errors_without_outputs() {
    let d = tempfile::tempdir().unwrap();
    let dir = d.path();
    let s = write(
        dir,
        "unknown.json",
        "{\n  \"dimension\": 2,\n  \"bouyancy\": 1\n}\n",
    );
    refused(dir, &s, "`bouyancy`");
    let s = write(
        dir,
        "nested.json",
        "{\"coverage\": {\"stratgy\": \"view\"}}",
    );
    refused(dir, &s, "`stratgy`");
    let s = write(
        dir,
        "malformed.json",
        "{\n  \"dimension\": 2,\n  \"dt\": 0.1,,\n}\n",
    );
    refused(dir, &s, "line 3 column");
    let s = write(
        dir,
        "negative.json",
        r#"{"dimension": 2, "domain": {"min": [0, 0], "max": [1, -2]}}"#,
    );
    refused(dir, &s, "domain size along y must be positive");
    let s = write(
        dir,
        "outside.json",
        r#"{"sources": [{"shape": "box", "min": [0.4, 1.9, 0.4], "max": [0.6, 2.1, 0.6], "rate": 100}]}"#,
    );
    refused(dir, &s, "sources[0]: emitter bounds");
    let s = write(dir, "phi.json", r#"{"phi": 0.3, "frames": 0}"#);
    refused(dir, &s, "phi must be 0.5 or 0.25");
    let s = write(
        dir,
        "mesh.json",
        r#"{"obstacles": [{"type": "mesh", "file": "missing_bunny.obj"}]}"#,
    );
    refused(dir, &s, "missing_bunny.obj");
    // A wrong type names the key path, the expected type and the position.
    let s = write(dir, "type.json", r#"{"frames": "many"}"#);
    refused(dir, &s, "frames: invalid type");
    refused(dir, &s, "expected usize at line 1 column");
    let s = write(
        dir,
        "nested_type.json",
        r#"{"sources": [{"shape": "sphere", "center": [0.5, 0.3, 0.5], "radius": 0.1, "rate": "lots"}]}"#,
    );
    refused(dir, &s, "sources[0].rate: invalid type");
    // A missing scene file.
    let missing = dir.join("nope.json");
    let r = run(bin().args(["smoke", "--scene"]).arg(&missing));
    assert_one_line_error(&r, 2, "nope.json");
    // Flags checked against the scene.
    let ok = write(dir, "ok.json", r#"{"frames": 4}"#);
    for (flag, val, needle) in [
        ("--frames", "3-9", "frames 1-4"),
        ("--velocity-grid", "100000", "--velocity-grid"),
        ("--set", "frames", "KEY=JSON"),
        ("--set", "dt=-1", "dt must be positive"),
    ] {
        let out = dir.join("out");
        let r = run(bin()
            .args(["smoke", "--scene"])
            .arg(&ok)
            .args([flag, val, "--output"])
            .arg(&out));
        assert_one_line_error(&r, 2, needle);
        assert!(!out.exists());
    }
}

#[test]
fn a_scene_without_particles_runs_and_writes_empty_caches() {
    // No sources at all, once with bases everywhere and once with bases only around
    // particles (so none at all): the run completes, each frame's cache is a valid PLY with
    // zero vertices, and no velocity appears from nothing. The same in 3D with every basis
    // active and the line-block CG solver.
    let d = tempfile::tempdir().unwrap();
    for strategy in ["regular", "particles", "regular-3d-line"] {
        let scene = if strategy == "regular-3d-line" {
            r#"{"dimension": 3, "domain": {"min": [0, 0, 0], "max": [1, 1, 1]}, "frames": 3,
                "layers": {"coarsest": 1, "levels": 1}, "coverage": {"strategy": "regular"},
                "gauss_seidel": {"solver": "cg-jacobi", "blocks": "line", "sweeps": 40, "tol": 1e-6},
                "sources": []}"#
                .to_string()
        } else {
            format!(
                r#"{{"dimension": 2, "domain": {{"min": [0, 0], "max": [1, 1]}}, "frames": 3,
                    "layers": {{"levels": 2}}, "coverage": {{"strategy": "{strategy}"}}, "sources": []}}"#
            )
        };
        let s = write(d.path(), &format!("empty_{strategy}.json"), &scene);
        let out = d.path().join(format!("out_{strategy}"));
        let r = run(bin()
            .args(["smoke", "-q", "--scene"])
            .arg(&s)
            .arg("--output")
            .arg(&out)
            .args(["--velocity-grid", "4"]));
        assert_eq!(r.code, 0, "{strategy}: {}", r.stderr);
        for f in 1..=3 {
            let ply = fs::read(out.join(format!("particles_{f:04}.ply"))).unwrap();
            let text = String::from_utf8_lossy(&ply);
            assert!(
                text.starts_with("ply\n"),
                "{strategy}: frame {f} is not a PLY"
            );
            assert!(
                text.contains("element vertex 0\n"),
                "{strategy}: frame {f}: {text}"
            );
        }
        let rep: Value =
            serde_json::from_slice(&fs::read(out.join("report.json")).unwrap()).unwrap();
        let frames = rep["frames"].as_array().unwrap();
        assert_eq!(frames.len(), 3);
        for fr in frames {
            assert_eq!(fr["particles"].as_u64(), Some(0), "{strategy}: {fr}");
        }
        // The sampled velocity grid (binary big-endian float32 after the VECTORS line) is
        // exactly zero.
        let vtk = fs::read(out.join("velocity_0003.vtk")).unwrap();
        let at = vtk
            .windows(8)
            .position(|w| w == b"VECTORS ")
            .expect("VECTORS section");
        let start = at + vtk[at..].iter().position(|&b| b == b'\n').unwrap() + 1;
        let values: Vec<f32> = vtk[start..]
            .chunks_exact(4)
            .map(|b| f32::from_be_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        assert!(
            values.len() >= 3 * 16,
            "{strategy}: {} values",
            values.len()
        );
        assert!(
            values.iter().all(|&v| v == 0.0),
            "{strategy}: velocity from nothing"
        );
    }
}

#[test]
fn an_open_mesh_obstacle_warns_once_and_the_run_goes_on() {
    let d = tempfile::tempdir().unwrap();
    // A unit cube around (0.5, 0.6) with its top face missing: open.
    let mut obj = String::new();
    for z in [0.0, 1.0] {
        for y in [0.0, 1.0] {
            for x in [0.0, 1.0] {
                obj += &format!("v {} {} {}\n", 0.4 + 0.2 * x, 0.5 + 0.2 * y, -0.1 + 0.2 * z);
            }
        }
    }
    // Vertices 1..8: index = 1 + x + 2y + 4z. Five faces (no +y face), two triangles each.
    obj += "f 1 3 4\nf 1 4 2\nf 5 6 8\nf 5 8 7\nf 1 2 6\nf 1 6 5\nf 1 5 7\nf 1 7 3\nf 2 4 8\nf 2 8 6\n";
    write(d.path(), "open_box.obj", &obj);
    let s = write(
        d.path(),
        "open.json",
        r#"{"dimension": 2, "domain": {"min": [0, 0], "max": [1, 1]}, "frames": 2,
            "layers": {"levels": 1}, "coverage": {"strategy": "regular"},
            "sources": [{"shape": "sphere", "center": [0.5, 0.2], "radius": 0.1, "rate": 50}],
            "obstacles": [{"type": "mesh", "file": "open_box.obj"}]}"#,
    );
    let out = d.path().join("out");
    let r = run(bin()
        .args(["smoke", "-q", "--scene"])
        .arg(&s)
        .arg("--output")
        .arg(&out));
    assert_eq!(
        r.code, 0,
        "an open mesh is a warning, not an error: {}",
        r.stderr
    );
    let warned: Vec<&str> = r
        .stderr
        .lines()
        .filter(|l| l.contains("is not closed"))
        .collect();
    assert_eq!(warned.len(), 1, "one warning per run: {}", r.stderr);
    assert!(
        warned[0].contains("obstacles[0]") && warned[0].contains("open_box.obj"),
        "{}",
        warned[0]
    );
    assert!(out.join("particles_0002.ply").is_file());
}

#[test]
fn print_config_of_the_default_is_the_shipped_plume_and_set_overrides() {
    let r = run(bin().args(["smoke", "--print-config"]));
    assert_eq!(r.code, 0, "{}", r.stderr);
    let printed: Value = serde_json::from_str(&r.stdout).unwrap();
    let shipped: Value = serde_json::from_str(
        &fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/smoke-plume.json"))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(
        printed, shipped,
        "configs/smoke-plume.json differs from --print-config"
    );
    assert_eq!(printed["dimension"], 3);
    let r = run(bin().args([
        "smoke",
        "--print-config",
        "--set",
        "coverage.strategy=\"view\"",
        "--set",
        "frames=5",
    ]));
    assert_eq!(r.code, 0, "{}", r.stderr);
    let v: Value = serde_json::from_str(&r.stdout).unwrap();
    assert_eq!(v["coverage"]["strategy"], "view");
    assert_eq!(v["frames"], 5);
    // The 2D example parses and validates too.
    let obst = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/smoke-2d-obstacle.json");
    let r = run(bin()
        .args(["smoke", "--print-config", "--scene"])
        .arg(&obst));
    assert_eq!(r.code, 0, "{}", r.stderr);
}

#[test]
fn a_2d_scene_runs_with_the_real_model_resumes_exactly_and_ignores_thread_count() {
    let d = tempfile::tempdir().unwrap();
    let s = write(
        d.path(),
        "tiny.json",
        r#"{"dimension": 2, "domain": {"min": [0, 0], "max": [1, 1]}, "frames": 4,
            "layers": {"levels": 2}, "coverage": {"strategy": "regular"},
            "sources": [{"shape": "sphere", "center": [0.5, 0.3], "radius": 0.1, "rate": 200}]}"#,
    );
    let sim = |out: &Path, extra: &[&str]| {
        let r = run(bin()
            .args(["smoke", "-q", "--scene"])
            .arg(&s)
            .arg("--output")
            .arg(out)
            .args(extra));
        assert_eq!(r.code, 0, "{}", r.stderr);
    };
    let full = d.path().join("full");
    sim(
        &full,
        &["--velocity-grid", "8", "--preview", "--threads", "1"],
    );
    for f in [
        "particles_0001.ply",
        "particles_0004.ply",
        "velocity_0004.vtk",
        "preview_0004.png",
        "report.json",
        "checkpoint.bin",
    ] {
        assert!(full.join(f).is_file(), "{f} missing");
    }
    let rep: Value = serde_json::from_slice(&fs::read(full.join("report.json")).unwrap()).unwrap();
    assert_eq!(rep["frames"].as_array().map(Vec::len), Some(4));
    let last = &rep["frames"][3];
    assert!(last["particles"].as_u64().unwrap() > 0);
    assert!(last["active_bases"].as_u64().unwrap() > 0);
    // The buoyant smoke moves: some coefficient is non-zero.
    assert!(last["coefficient_l1"].as_f64().unwrap() > 0.0);
    // The reconstructed velocity is divergence-free (central differences, relative to
    // u_rms / L), and the spectrum is reported with its slope.
    let div = &last["measures"]["divergence"];
    assert!(div["u_rms"].as_f64().unwrap() > 0.0);
    let rel = div["relative_max"].as_f64().unwrap();
    assert!(rel < 1e-4, "relative divergence {rel}");
    assert!(last["measures"]["spectrum"]["slope"]
        .as_f64()
        .unwrap()
        .is_finite());
    let two = d.path().join("two");
    sim(&two, &["--threads", "2"]);
    // A job killed after frame 2 and resumed writes the same frames.
    let part = d.path().join("part");
    sim(&part, &["--frames", "1-2", "--threads", "2"]);
    sim(&part, &["--frames", "1-4", "--resume"]);
    for f in ["particles_0002.ply", "particles_0004.ply"] {
        let a = fs::read(full.join(f)).unwrap();
        assert_eq!(a, fs::read(two.join(f)).unwrap(), "{f}: 1 vs 2 threads");
        assert_eq!(a, fs::read(part.join(f)).unwrap(), "{f}: resumed run");
    }
}

#[test]
fn a_projection_capped_above_its_tolerance_warns_once_in_its_solvers_unit() {
    // tol 1e-14 is out of reach in 3 sweeps or iterations: each solver's run ends with one
    // warning that counts the capped frames, names the cap in the solver's unit and gives the
    // largest final residual; the run itself succeeds.
    let d = tempfile::tempdir().unwrap();
    for (solver, unit) in [
        ("gauss-seidel", "3 Gauss–Seidel sweeps"),
        ("cg", "3 `cg` iterations"),
        ("cg-jacobi", "3 `cg-jacobi` iterations"),
    ] {
        let s = write(
            d.path(),
            &format!("capped_{solver}.json"),
            &format!(
                r#"{{"dimension": 2, "domain": {{"min": [0, 0], "max": [1, 1]}}, "frames": 3,
                    "layers": {{"levels": 2}}, "coverage": {{"strategy": "regular"}},
                    "sources": [{{"shape": "sphere", "center": [0.5, 0.2], "radius": 0.1, "rate": 400}}],
                    "gauss_seidel": {{"solver": "{solver}", "sweeps": 3, "tol": 1e-14}}}}"#
            ),
        );
        let out = d.path().join(format!("out_{solver}"));
        let r = run(bin()
            .args(["smoke", "-q", "--scene"])
            .arg(&s)
            .arg("--output")
            .arg(&out));
        assert_eq!(r.code, 0, "{solver}: {}", r.stderr);
        let warned: Vec<&str> = (r.stderr.lines())
            .filter(|l| l.contains("force projections stopped at"))
            .collect();
        assert_eq!(warned.len(), 1, "{solver}: one warning: {}", r.stderr);
        assert!(
            warned[0].contains(&format!("stopped at {unit} above tol 1.0e-14"))
                && warned[0].contains("largest final residual"),
            "{solver}: {}",
            warned[0]
        );
    }
}
