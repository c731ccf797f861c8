//! `iterfx diff`: equal outputs (two runs of `iterfx upres`), slightly perturbed and
//! different point sets, images and reports against hand-computed metrics; exit codes
//! 0 / 1 / 2; the JSON document.

use crate::upres_cli::FAST;
use crate::util::{assert_one_line_error, bin, fixture, run, Run};
use iterfx::io::image::{write_exr, write_png8};
use iterfx::raster::{Image, Plane};
use serde_json::Value;
use std::fmt::Write as _;
use std::path::Path;

fn diff(args: &[&str], a: &Path, b: &Path) -> Run {
    run(bin().arg("diff").args(args).arg(a).arg(b))
}

/// `iterfx diff --json …`, parsed; the exit code with it.
fn diff_json(args: &[&str], a: &Path, b: &Path) -> (i32, Value) {
    let r = run(bin().arg("diff").arg("--json").args(args).arg(a).arg(b));
    let v: Value = serde_json::from_str(&r.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}\nstderr: {}", r.stdout, r.stderr));
    assert_eq!(v["exit_code"], r.code, "{}", r.stdout);
    (r.code, v)
}

/// The `checks` of the only pair, by label.
fn check(doc: &Value, label: &str) -> Value {
    let pairs = doc["pairs"].as_array().unwrap();
    assert_eq!(pairs.len(), 1, "{doc}");
    pairs[0]["checks"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["label"] == label)
        .unwrap_or_else(|| panic!("no check {label}: {doc}"))
        .clone()
}

/// An ASCII PLY with double positions and velocities and int ids (exact round trip).
fn write_ply(path: &Path, pts: &[[f64; 3]], ids: bool) {
    let mut s = format!(
        "ply\nformat ascii 1.0\nelement vertex {}\nproperty double x\nproperty double y\n\
         property double z\nproperty double vx\nproperty double vy\nproperty double vz\n{}end_header\n",
        pts.len(),
        if ids { "property int id\n" } else { "" }
    );
    for (i, p) in pts.iter().enumerate() {
        write!(s, "{} {} {} {} {} 0.5", p[0], p[1], p[2], p[1], -p[0]).unwrap();
        if ids {
            write!(s, " {i}").unwrap();
        }
        s.push('\n');
    }
    std::fs::write(path, s).unwrap();
}

/// A regular `n³` lattice of spacing `h`.
fn lattice(n: usize, h: f64) -> Vec<[f64; 3]> {
    (0..n * n * n)
        .map(|i| [i % n, (i / n) % n, i / (n * n)].map(|k| k as f64 * h + 0.1))
        .collect()
}

fn shifted(pts: &[[f64; 3]], d: [f64; 3]) -> Vec<[f64; 3]> {
    pts.iter()
        .map(|p| [p[0] + d[0], p[1] + d[1], p[2] + d[2]])
        .collect()
}

fn close(v: &Value, want: f64, tol: f64) {
    let x = v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"));
    assert!((x - want).abs() <= tol, "{x} vs {want}");
}

/// Two runs of `iterfx upres` on the same input: every output file equal (the run is
/// deterministic), so `diff` exits 0 with Chamfer = Hausdorff = 0 and equal reports
/// although their timings and output paths differ.
#[test]
fn two_upres_runs_are_the_same() {
    let d = tempfile::tempdir().unwrap();
    let input = fixture("upres/double_drop/frame_{:04}.ply")
        .display()
        .to_string();
    let (a, b) = (d.path().join("a"), d.path().join("b"));
    for out in [&a, &b] {
        let r = run(bin()
            .args(["-q", "upres", "--input", &input, "--frames", "4-5"])
            .args(FAST)
            .arg("-o")
            .arg(out));
        assert_eq!(r.code, 0, "{}", r.stderr);
    }
    let r = diff(&[], &a, &b);
    assert_eq!(r.code, 0, "{}\n{}", r.stdout, r.stderr);
    assert!(
        r.stdout.lines().last().unwrap().starts_with("same: "),
        "{}",
        r.stdout
    );
    let (code, doc) = diff_json(&[], &a, &b);
    assert_eq!(code, 0);
    assert_eq!(doc["verdict"], "same");
    let pairs = doc["pairs"].as_array().unwrap();
    let by_path = |p: &str| pairs.iter().find(|x| x["path"] == p).unwrap().clone();
    for f in ["surface_0004.ply", "displaced_0005.ply"] {
        let m = &by_path(f)["metrics"];
        assert_eq!(by_path(f)["kind"], "points");
        assert_eq!(
            (m["chamfer"].as_f64(), m["hausdorff"].as_f64()),
            (Some(0.0), Some(0.0))
        );
        assert!(m["count_a"].as_u64().unwrap() > 1000, "{m}");
    }
    let rep = by_path("report.json");
    assert_eq!(
        (rep["kind"].as_str(), rep["verdict"].as_str()),
        (Some("report"), Some("pass"))
    );
    assert!(rep["metrics"]["numbers"].as_u64().unwrap() > 50, "{rep}");
    assert!(rep["metrics"]["ignored"].as_u64().unwrap() > 20, "{rep}");
    assert_eq!(by_path("checkpoint.bin")["kind"], "bytes");
    // The hidden run bookkeeping is skipped.
    assert!(pairs
        .iter()
        .all(|p| !p["path"].as_str().unwrap().starts_with('.')));
    // Timings differ between the runs: with them, the reports differ.
    let (code, doc) = diff_json(
        &["--include-timings"],
        &a.join("report.json"),
        &b.join("report.json"),
    );
    assert_eq!(code, 1);
    let over = doc["pairs"][0]["metrics"]["over"].as_array().unwrap();
    assert!(
        over.iter()
            .all(|d| d["path"].as_str().unwrap().ends_with("_s")
                || d["path"].as_str().unwrap().contains("_s[")),
        "{over:?}"
    );
}

/// Points moved by 1e-4 λ (λ a quarter of the spacing): C = H = 1e-4 in λ units, within
/// 2e-4 and not within 0.5e-4; the per-id position RMS is 1e-4 too.
#[test]
fn slightly_moved_points() {
    let d = tempfile::tempdir().unwrap();
    let (h, lambda) = (0.2, 0.05);
    let a_pts = lattice(6, h);
    let dir = [0.6, 0.0, 0.8];
    let e = 1e-4 * lambda;
    let (a, b) = (d.path().join("a.ply"), d.path().join("b.ply"));
    write_ply(&a, &a_pts, true);
    write_ply(&b, &shifted(&a_pts, dir.map(|c| c * e)), true);
    let l = lambda.to_string();
    let (code, doc) = diff_json(
        &["--lambda", &l, "-t", "chamfer=2e-4,hausdorff=2e-4"],
        &a,
        &b,
    );
    assert_eq!(code, 0, "{doc}");
    close(&check(&doc, "chamfer")["value"], 1e-4, 1e-9);
    close(&check(&doc, "hausdorff")["value"], 1e-4, 1e-9);
    close(
        &doc["pairs"][0]["metrics"]["by_id"]["rms"]["position"],
        1e-4,
        1e-9,
    );
    assert_eq!(doc["tolerance"]["chamfer"], 2e-4);
    // Only the named point metrics are checked: attr_rms is not, count still is.
    assert_eq!(doc["tolerance"]["attr_rms"], Value::Null);
    assert_eq!(doc["tolerance"]["count"], 0.0);
    let (code, doc) = diff_json(
        &[
            "--lambda",
            &l,
            "-t",
            "chamfer=0.5e-4",
            "-t",
            "hausdorff=2e-4",
        ],
        &a,
        &b,
    );
    assert_eq!(code, 1, "{doc}");
    assert_eq!(check(&doc, "chamfer")["pass"], false);
    assert_eq!(check(&doc, "hausdorff")["pass"], true);
    assert_eq!(doc["pairs"][0]["verdict"], "fail");
    // Exact by default.
    let r = diff(&[], &a, &b);
    assert_eq!(r.code, 1, "{}", r.stdout);
    assert!(r.stdout.starts_with("FAIL "), "{}", r.stdout);
}

/// Different sets: a shift by λ (well under half the spacing) gives C = H = 1 λ; one extra
/// point at distance D gives H = D and C = D / (2 (n + 1)); removed points fail on count
/// whatever the distance tolerances.
#[test]
fn different_points() {
    let d = tempfile::tempdir().unwrap();
    let (h, lambda) = (0.2, 0.05);
    let a_pts = lattice(5, h);
    let n = a_pts.len();
    let a = d.path().join("a.ply");
    write_ply(&a, &a_pts, true);
    let l = lambda.to_string();

    let b = d.path().join("shifted.ply");
    write_ply(&b, &shifted(&a_pts, [0.0, lambda, 0.0]), true);
    let (code, doc) = diff_json(&["--lambda", &l], &a, &b);
    assert_eq!(code, 1);
    close(&check(&doc, "chamfer")["value"], 1.0, 1e-12);
    close(&check(&doc, "hausdorff")["value"], 1.0, 1e-12);
    close(&check(&doc, "position_rms")["value"], 1.0, 1e-12);
    assert_eq!(check(&doc, "velocity_rms")["pass"], false);
    assert_eq!(check(&doc, "count")["pass"], true);

    // The extra point lies 1.0 beyond the lattice's +x face (x = 0.1 + 4·0.2 = 0.9), in
    // XYZ text (no ids, no velocities on either side).
    let mut extra = a_pts.clone();
    extra.push([1.9, 0.5, 0.5]);
    let b = d.path().join("extra.xyz");
    let text: String = extra
        .iter()
        .map(|p| format!("{} {} {}\n", p[0], p[1], p[2]))
        .collect();
    std::fs::write(&b, text).unwrap();
    let a_xyz = d.path().join("a.xyz");
    let text: String = a_pts
        .iter()
        .map(|p| format!("{} {} {}\n", p[0], p[1], p[2]))
        .collect();
    std::fs::write(&a_xyz, text).unwrap();
    let (code, doc) = diff_json(&["-t", "chamfer=1,hausdorff=2"], &a_xyz, &b);
    assert_eq!(code, 1, "{doc}");
    let dist = 1.0; // to the lattice point (0.9, 0.5, 0.5)
    close(&check(&doc, "hausdorff")["value"], dist, 1e-12);
    close(
        &check(&doc, "chamfer")["value"],
        dist / (2.0 * (n + 1) as f64),
        1e-12,
    );
    assert_eq!(check(&doc, "count")["pass"], false);
    let r = diff(&["-t", "count=1,chamfer=1,hausdorff=2"], &a_xyz, &b);
    assert_eq!(r.code, 0, "{}", r.stdout);

    // Ten points removed: count differs by 10.
    let b = d.path().join("fewer.ply");
    write_ply(&b, &a_pts[10..], true);
    let (code, doc) = diff_json(&["-t", "chamfer=1,hausdorff=1,attr_rms=1"], &a, &b);
    assert_eq!(code, 1);
    let c = check(&doc, "count");
    assert_eq!(
        (c["value"].as_f64(), c["pass"].as_bool()),
        (Some(10.0), Some(false))
    );
    assert_eq!(doc["pairs"][0]["metrics"]["by_id"]["only_a"], 10);
    let r = diff(&[], &a, &b);
    assert!(
        r.stdout.contains("count 125/115 (differ by 10 > 0)"),
        "{}",
        r.stdout
    );

    // Ids on one side only: a difference whatever the tolerances.
    let b = d.path().join("noids.ply");
    write_ply(&b, &a_pts, false);
    let (code, doc) = diff_json(&[], &a, &b);
    assert_eq!(code, 1);
    assert_eq!(doc["pairs"][0]["problems"][0], "ids only in A");
}

/// Every particle reader: the VTU fixtures written by VTK in several encodings hold the
/// same points, so any two compare equal; BGEO and legacy VTK against themselves.
#[test]
fn every_point_format_is_read() {
    for (a, b) in [
        ("vtu/ascii.vtu", "vtu/appended_raw_zlib_h64_be.vtu"),
        ("vtu/ascii.vtu", "vtu/binary_be.vtu"),
        (
            "bgeo/ParticleData_Fluid_50.bgeo",
            "bgeo/ParticleData_Fluid_50.bgeo",
        ),
    ] {
        let (code, doc) = diff_json(&[], &fixture(a), &fixture(b));
        assert_eq!(code, 0, "{a} {b}: {doc}");
        assert!(doc["pairs"][0]["metrics"]["count_a"].as_u64().unwrap() > 0);
        assert_eq!(doc["pairs"][0]["kind"], "points");
    }
    // VTU (Float32) against a legacy VTK of the same points in double: the float32
    // rounding of x = 0.1 i − 2.5 is below 1e-6.
    let d = tempfile::tempdir().unwrap();
    let mut s =
        String::from("# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\nPOINTS 40 double\n");
    for i in 0..40 {
        let (x, y, z) = (
            0.1 * i as f64 - 2.5,
            0.37 * ((7 * i) % 11) as f64,
            1.0 / (i + 1) as f64,
        );
        writeln!(s, "{x} {y} {z}").unwrap();
    }
    let vtk = d.path().join("same.vtk");
    std::fs::write(&vtk, s).unwrap();
    let (code, doc) = diff_json(&["-t", "hausdorff=1e-6"], &fixture("vtu/ascii.vtu"), &vtk);
    assert_eq!(code, 1, "velocity and ids only in A: {doc}");
    assert_eq!(
        doc["pairs"][0]["problems"],
        serde_json::json!(["velocity only in A", "ids only in A"])
    );
    let h = check(&doc, "hausdorff");
    assert!(
        h["pass"].as_bool().unwrap() && h["value"].as_f64().unwrap() > 0.0,
        "{h}"
    );
}

fn rgb(w: usize, h: usize, f: impl Fn(usize, usize, usize) -> f64) -> Image {
    Image::from_planes(
        (0..3)
            .map(|c| Plane::from_fn(w, h, |x, y| f(c, x, y)))
            .collect(),
    )
}

/// EXR values moved by 1e-5: RMSE = max_abs = 1e-5 (f32), PSNR 100 dB. A changed 8-bit PNG
/// sample (0 → 1 of 16·16·3): RMSE = 1/√768, PSNR = 10 log₁₀ 768, max_abs = 1.
#[test]
fn images_equal_perturbed_and_different() {
    let d = tempfile::tempdir().unwrap();
    let base = |c: usize, x: usize, y: usize| 0.25 + 0.5 * ((c + 3 * x + 5 * y) % 7) as f64 / 7.0;
    let (a, b) = (d.path().join("a.exr"), d.path().join("b.exr"));
    write_exr(&a, &rgb(16, 16, base)).unwrap();
    write_exr(&b, &rgb(16, 16, |c, x, y| base(c, x, y) + 1e-5)).unwrap();
    assert_eq!(diff(&[], &a, &a).code, 0);
    let (code, doc) = diff_json(&["-t", "rmse=2e-5"], &a, &b);
    assert_eq!(code, 0, "{doc}");
    let m = &doc["pairs"][0]["metrics"];
    close(&m["rmse"], 1e-5, 1e-7);
    close(&m["max_abs"], 1e-5, 1e-7);
    close(&m["psnr"], 100.0, 0.1);
    assert_eq!(diff(&["-t", "rmse=0.5e-5"], &a, &b).code, 1);
    assert_eq!(diff(&["-t", "psnr=90"], &a, &b).code, 0);
    assert_eq!(diff(&["-t", "psnr=110"], &a, &b).code, 1);
    assert_eq!(diff(&[], &a, &b).code, 1);

    let (a, b) = (d.path().join("a.png"), d.path().join("b.png"));
    let level = |c: usize, x: usize, y: usize| ((c * 40 + x * 7 + y * 11) % 200) as f64 / 255.0;
    write_png8(&a, &rgb(16, 16, level)).unwrap();
    write_png8(
        &b,
        &rgb(16, 16, |c, x, y| {
            if (c, x, y) == (1, 2, 3) {
                1.0
            } else {
                level(c, x, y)
            }
        }),
    )
    .unwrap();
    let (code, doc) = diff_json(&[], &a, &b);
    assert_eq!(code, 1);
    let was = level(1, 2, 3);
    let rmse = (1.0 - was) / 768f64.sqrt();
    close(&check(&doc, "rmse")["value"], rmse, 1e-12);
    close(&check(&doc, "max_abs")["value"], 1.0 - was, 1e-12);
    close(
        &doc["pairs"][0]["metrics"]["psnr"],
        -20.0 * rmse.log10(),
        1e-9,
    );
    // Equal images: PSNR is ∞, written "inf".
    let (code, doc) = diff_json(&[], &a, &a);
    assert_eq!(code, 0);
    assert_eq!(doc["pairs"][0]["metrics"]["psnr"], "inf");
    // Another size: different whatever the tolerances.
    let c = d.path().join("c.png");
    write_png8(&c, &rgb(16, 8, level)).unwrap();
    let (code, doc) = diff_json(&["-t", "rmse=1"], &a, &c);
    assert_eq!(code, 1);
    assert_eq!(
        doc["pairs"][0]["problems"][0],
        "sizes differ: 16×16×3 vs 16×8×3 (width×height×channels)"
    );
}

/// Directories: pairs by relative path (recursive), files on one side listed, reports
/// compared number by number, unknown kinds byte by byte.
#[test]
fn directories_reports_and_bytes() {
    let d = tempfile::tempdir().unwrap();
    let (a, b) = (d.path().join("a"), d.path().join("b"));
    for dir in [&a, &b] {
        std::fs::create_dir_all(dir.join("sub")).unwrap();
    }
    let report = |deleted: i64, t: f64, out: &str| {
        serde_json::json!({"tool": "iterfx upres", "git": out, "params": {"output": out},
            "frames": [{"frame": 1, "compute_s": t, "stats": {"deleted": deleted, "ghosts": 12}}]})
        .to_string()
    };
    std::fs::write(a.join("report.json"), report(100, 1.0, "a")).unwrap();
    std::fs::write(b.join("report.json"), report(100, 2.0, "b")).unwrap();
    std::fs::write(a.join("sub/state.bin"), b"\x00\x01\x02").unwrap();
    std::fs::write(b.join("sub/state.bin"), b"\x00\x01\x02").unwrap();
    std::fs::write(a.join("sub/only_a.txt.bin"), b"x").unwrap();
    let (code, doc) = diff_json(&[], &a, &b);
    assert_eq!(code, 1);
    let verdicts: Vec<(String, String)> = doc["pairs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            (
                p["path"].as_str().unwrap().into(),
                p["verdict"].as_str().unwrap().into(),
            )
        })
        .collect();
    let want = [
        ("report.json", "pass"),
        ("sub/only_a.txt.bin", "fail"),
        ("sub/state.bin", "pass"),
    ];
    assert_eq!(verdicts, want.map(|(p, v)| (p.to_string(), v.to_string())));
    assert_eq!(doc["pairs"][1]["only_in"], "a");
    assert_eq!(
        doc["summary"],
        serde_json::json!({"files": 3, "pass": 2, "fail": 1, "error": 0})
    );
    assert_eq!(diff(&["-x", "only_*"], &a, &b).code, 0);

    // One count changed by 1 of 100: rel = 1/101.
    std::fs::write(b.join("report.json"), report(101, 2.0, "b")).unwrap();
    let (code, doc) = diff_json(&["-x", "sub"], &a, &b);
    assert_eq!(code, 1);
    let m = &doc["pairs"][0]["metrics"];
    assert_eq!(m["over_count"], 1);
    assert_eq!(m["over"][0]["path"], "frames[0].stats.deleted");
    close(&m["over"][0]["rel"], 1.0 / 101.0, 1e-15);
    assert_eq!(diff(&["-x", "sub", "-t", "rel=0.01"], &a, &b).code, 0);
    assert_eq!(diff(&["-x", "sub", "-t", "rel=0.009"], &a, &b).code, 1);
    assert_eq!(
        diff(&["-x", "sub", "--ignore-key", "deleted"], &a, &b).code,
        0
    );
    // Timings and provenance come back on request.
    let (code, doc) = diff_json(
        &["-x", "sub", "-t", "rel=0.01", "--include-timings"],
        &a,
        &b,
    );
    assert_eq!(code, 1);
    assert_eq!(
        doc["pairs"][0]["metrics"]["over"][0]["path"],
        "frames[0].compute_s"
    );
    let (code, doc) = diff_json(
        &["-x", "sub", "-t", "rel=0.01", "--include-provenance"],
        &a,
        &b,
    );
    assert_eq!(code, 1);
    assert_eq!(doc["pairs"][0]["metrics"]["mismatched_count"], 2);

    // Bytes: one changed byte.
    std::fs::write(b.join("sub/state.bin"), b"\x00\x01\x03").unwrap();
    let (code, doc) = diff_json(&["-x", "report.json", "-x", "only_*"], &a, &b);
    assert_eq!(code, 1);
    assert_eq!(doc["pairs"][0]["metrics"]["first_difference"], 2);
}

/// Trouble exits 2 with one error line naming the file: missing inputs, different kinds,
/// a file against a directory, bad tolerances, a truncated PLY (alone, or in a directory,
/// where the other pairs are still listed).
#[test]
fn usage_and_bad_files_exit_2() {
    let d = tempfile::tempdir().unwrap();
    let a = d.path().join("a.ply");
    write_ply(&a, &lattice(3, 0.1), true);
    let missing = d.path().join("missing.ply");
    assert_one_line_error(&diff(&[], &a, &missing), 2, "missing.ply: not found");
    let png = d.path().join("x.png");
    write_png8(&png, &rgb(2, 2, |_, _, _| 0.0)).unwrap();
    assert_one_line_error(&diff(&[], &a, &png), 2, "(points) and ");
    assert_one_line_error(&diff(&[], d.path(), &a), 2, "is a directory but");
    for (t, needle) in [
        ("chamfer", "is not METRIC=VALUE"),
        ("nope=1", "unknown metric \"nope\""),
        ("rmse=x", "is not a number"),
        ("rmse=-1", "is not a finite number"),
    ] {
        assert_one_line_error(&diff(&["-t", t], &a, &a), 2, needle);
    }
    assert_one_line_error(&diff(&["--lambda", "0"], &a, &a), 2, "--lambda: 0");
    let r = run(bin().args(["diff", "--frobnicate"]).arg(&a).arg(&a));
    assert_eq!(r.code, 2);

    let bytes = std::fs::read(&a).unwrap();
    let cut = d.path().join("cut.ply");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    assert_one_line_error(&diff(&[], &a, &cut), 2, &cut.display().to_string());

    let (da, db) = (d.path().join("da"), d.path().join("db"));
    for dir in [&da, &db] {
        std::fs::create_dir_all(dir).unwrap();
        std::fs::copy(&a, dir.join("good.ply")).unwrap();
    }
    std::fs::copy(&a, da.join("frame.ply")).unwrap();
    std::fs::copy(&cut, db.join("frame.ply")).unwrap();
    let r = diff(&[], &da, &db);
    assert_one_line_error(&r, 2, &db.join("frame.ply").display().to_string());
    assert!(r.stdout.contains("PASS   points  good.ply"), "{}", r.stdout);
    let (code, doc) = diff_json(&[], &da, &db);
    assert_eq!((code, doc["verdict"].as_str()), (2, Some("error")));
    assert!(
        doc["pairs"][0]["error"]
            .as_str()
            .unwrap()
            .contains("frame.ply: "),
        "{doc}"
    );
}

/// Smoke caches carry `float age`: `iterfx diff` reports `age_rms` over the particles
/// matched by id and checks it against `attr_rms`; an age on one side only is a note.
#[test]
fn smoke_ages_are_compared_by_id() {
    let d = tempfile::tempdir().unwrap();
    let write =
        |name: &str, ages: Option<&[f64]>| {
            let pts = lattice(3, 0.25);
            let mut s =
                format!(
            "ply\nformat ascii 1.0\nelement vertex {}\nproperty float x\nproperty float y\n\
             property float z\nproperty uint id\n{}end_header\n",
            pts.len(),
            if ages.is_some() { "property float age\n" } else { "" }
        );
            for (i, p) in pts.iter().enumerate() {
                write!(s, "{} {} {} {i}", p[0], p[1], p[2]).unwrap();
                if let Some(a) = ages {
                    write!(s, " {}", a[i]).unwrap();
                }
                s.push('\n');
            }
            let path = d.path().join(name);
            std::fs::write(&path, s).unwrap();
            path
        };
    let young: Vec<f64> = (0..27).map(|i| 0.125 * i as f64).collect();
    let older: Vec<f64> = young.iter().map(|a| a + 0.5).collect();
    let a = write("a.ply", Some(&young));
    let b = write("b.ply", Some(&older));
    let (code, doc) = diff_json(&[], &a, &b);
    assert_eq!(code, 1, "{doc}");
    close(&check(&doc, "age_rms")["value"], 0.5, 1e-12);
    assert_eq!(check(&doc, "position_rms")["pass"], true);
    let (code, doc) = diff_json(&["-t", "attr_rms=0.5"], &a, &b);
    assert_eq!(
        (code, &check(&doc, "age_rms")["pass"]),
        (0, &Value::Bool(true))
    );
    let (code, doc) = diff_json(&[], &a, &write("same.ply", Some(&young)));
    assert_eq!(
        (code, &check(&doc, "age_rms")["value"]),
        (0, &Value::from(0.0))
    );
    let (code, doc) = diff_json(&[], &a, &write("no_age.ply", None));
    assert_eq!(code, 0, "{doc}");
    assert_eq!(
        doc["pairs"][0]["notes"],
        serde_json::json!(["age only in A: not compared"])
    );
}
