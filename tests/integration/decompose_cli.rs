//! `iterfx decompose` end to end (thesis ch. 4): outputs and their formats, the ground-truth
//! report, focal-slice selection, gaze correction, the relaxation bound, extreme sizes and
//! spacings, and bad input (exit code, one error line naming the file, no partial output).
//!
//! Every test runs the real binary in its own temporary directory; inputs are written there
//! with `iterfx::io::image` and `iterfx focal-stack`.

use crate::util::{assert_one_line_error, bin, run, RandomPlane, Run};
use iterfx::decompose::geometry::Geometry;
use iterfx::decompose::solve::reconstruct;
use iterfx::io::image::{
    read_image, read_image_with_format, srgb_to_linear, write_exr, write_png16,
};
use iterfx::math::Real;
use iterfx::math::SplitMix64;
use iterfx::raster::{Image, Plane};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Small test images: blur radii of a few pixels at [`FOV`] keep the solves fast.
pub(crate) const W: usize = 24;
pub(crate) const H: usize = 16;
/// Field of view (degrees) of the test stacks: at 24 px a 1.2 D defocus blurs ≈ 1.65 px.
pub(crate) const FOV: &str = "2";

/// `iterfx decompose` with `dir` as the working directory (relative paths resolve there,
/// and the default output stays inside it).
pub(crate) fn decompose(dir: &Path) -> Command {
    let mut c = bin();
    c.current_dir(dir).arg("decompose");
    c
}

/// Assert a run succeeded without panicking.
pub(crate) fn ok(r: &Run) {
    assert_eq!(r.code, 0, "exit code; stderr: {}", r.stderr);
    assert!(!r.stderr.contains("panicked"), "panic: {}", r.stderr);
}

pub(crate) fn read_json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

pub(crate) fn write_json(path: &Path, v: &Value) {
    std::fs::write(path, serde_json::to_string_pretty(v).unwrap()).unwrap();
}

pub(crate) fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| x.as_f64().unwrap_or_else(|| panic!("not a number: {x}")))
        .collect()
}

/// A layered RGB-D pair `{name}_color.png` (16-bit sRGB) and `{name}_depth.exr` (metres):
/// a textured far wall at 0.6 D, a panel at 1.2 D, and a disc at 1.8 D occluding both.
pub(crate) fn write_rgbd(
    dir: &Path,
    name: &str,
    w: usize,
    h: usize,
    seed: u64,
) -> (String, String) {
    let mut rng = SplitMix64::new(seed);
    let mut rgb: Vec<Plane> = (0..3).map(|_| Plane::zeros(w, h)).collect();
    let mut depth = Plane::zeros(w, h);
    for y in 0..h {
        for x in 0..w {
            let u = (x as Real + 0.5) / w as Real;
            let v = (y as Real + 0.5) / h as Real;
            let (z, base) = if (u - 0.62).powi(2) + (v - 0.5).powi(2) < 0.05 {
                (1.8, [0.9, 0.35, 0.2])
            } else if (0.12..0.55).contains(&u) && (0.2..0.8).contains(&v) {
                (1.2, [0.2, 0.75, 0.3])
            } else {
                (0.6, [0.3, 0.35, 0.85])
            };
            for (c, b) in rgb.iter_mut().zip(base) {
                *c.at_mut(x, y) = b * (0.4 + 0.6 * rng.uniform());
            }
            *depth.at_mut(x, y) = 1.0 / z;
        }
    }
    let color = format!("{name}_color.png");
    let depth_file = format!("{name}_depth.exr");
    write_png16(&dir.join(&color), &Image::from_planes(rgb)).unwrap();
    write_exr(&dir.join(&depth_file), &Image::gray(depth)).unwrap();
    (color, depth_file)
}

/// `iterfx focal-stack` of an RGB-D pair into `dir/out` at `slices` (START:END:N or a list),
/// with the test field of view; `extra` adds flags (e.g. `--frames`).
pub(crate) fn focal_stack(
    dir: &Path,
    rgbd: &(String, String),
    slices: &str,
    out: &str,
    extra: &[&str],
) {
    let r = run(bin()
        .current_dir(dir)
        .args([
            "-q",
            "focal-stack",
            "--rgbd",
            &rgbd.0,
            &rgbd.1,
            "--slices",
            slices,
            "-o",
            out,
        ])
        .args(["--fov-deg", FOV])
        .args(extra));
    ok(&r);
}

/// A fresh RGB-D scene and its focal stack `dir/name` at `slices`.
pub(crate) fn make_stack(dir: &Path, name: &str, w: usize, h: usize, slices: &str) -> PathBuf {
    let rgbd = write_rgbd(dir, name, w, h, 11);
    focal_stack(dir, &rgbd, slices, name, &[]);
    dir.join(name)
}

/// Every `display_*` / `recon_*` file under `dir`, recursively, sorted.
pub(crate) fn output_images(dir: &Path) -> Vec<PathBuf> {
    let mut v = Vec::new();
    let Ok(rd) = std::fs::read_dir(dir) else {
        return v;
    };
    for e in rd {
        let p = e.unwrap().path();
        if p.is_dir() {
            v.extend(output_images(&p));
        } else {
            let n = p.file_name().unwrap().to_string_lossy().into_owned();
            if n.starts_with("display_") || n.starts_with("recon_") {
                v.push(p);
            }
        }
    }
    v.sort();
    v
}

/// A failed run left no display or reconstruction image under `dir`.
pub(crate) fn assert_no_outputs(dir: &Path) {
    let v = output_images(dir);
    assert!(v.is_empty(), "partial output left behind: {v:?}");
}

fn bytes(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn displays_bytes(dir: &Path, ext: &str, n: usize) -> Vec<Vec<u8>> {
    (0..n)
        .map(|i| bytes(&dir.join(format!("display_{i}.{ext}"))))
        .collect()
}

/// Objective curve of colour channel `c` of report frame `i`.
fn objective(report: &Value, i: usize, c: usize) -> Vec<f64> {
    f64s(&report["frames"][i]["solver"][c]["objective"])
}

/// Jacobi's objective: finite, non-increasing after the blur-gradient step (index 1),
/// and lower at the end than at the start.
fn assert_descends(obj: &[f64]) {
    assert!(obj.len() >= 2, "objective curve too short: {obj:?}");
    assert!(obj.iter().all(|v| v.is_finite()), "{obj:?}");
    for k in 1..obj.len() - 1 {
        assert!(
            obj[k + 1] <= obj[k] * (1.0 + 1e-9),
            "objective rises at {k}: {obj:?}"
        );
    }
    assert!(
        obj[obj.len() - 1] < obj[0],
        "objective did not decrease: {obj:?}"
    );
}

fn rmse(a: &[Plane], b: &[Plane], border: usize) -> f64 {
    let (w, h) = (a[0].width, a[0].height);
    let (mut s, mut n) = (0.0, 0usize);
    for (pa, pb) in a.iter().zip(b) {
        for y in border..h - border {
            for x in border..w - border {
                s += (pa.at(x, y) - pb.at(x, y)).powi(2);
                n += 1;
            }
        }
    }
    (s / n as f64).sqrt()
}

// ---------------------------------------------------------------------------------------
// Outputs and reports
// ---------------------------------------------------------------------------------------

#[test]
fn default_scene_writes_16bit_displays_and_beats_linear_blending() {
    let t = tempfile::tempdir().unwrap();
    let r = run(decompose(t.path()).args(["-o", "jacobi", "--report", "jacobi.json"]));
    ok(&r);
    for i in 0..3 {
        let (img, fmt) =
            read_image_with_format(&t.path().join(format!("jacobi/display_{i}.png"))).unwrap();
        assert_eq!(
            (fmt.bits, fmt.float),
            (16, false),
            "display_{i}.png is {fmt}"
        );
        assert_eq!((img.width, img.height, img.num_channels()), (256, 256, 3));
    }
    assert!(!t.path().join("jacobi/display_3.png").exists());
    let jac = read_json(&t.path().join("jacobi.json"));
    let gt = &jac["frames"][0]["ground_truth"];
    // 12 focal slices by default; the ground truth is sampled at 2F − 1 depths.
    assert_eq!(gt["rmse_per_slice"].as_array().unwrap().len(), 23);
    let e_jacobi = gt["rmse_mean"].as_f64().expect("rmse_mean");

    let r = run(decompose(t.path()).args([
        "-q",
        "-o",
        "linear",
        "--solver",
        "linear",
        "--report",
        "linear.json",
    ]));
    ok(&r);
    let lin = read_json(&t.path().join("linear.json"));
    let e_linear = lin["frames"][0]["ground_truth"]["rmse_mean"]
        .as_f64()
        .expect("rmse_mean");
    assert!(e_jacobi.is_finite() && e_jacobi > 0.0);
    // Table 4.2: 8 Jacobi iterations beat linear blending on a scene with occlusions.
    assert!(
        e_jacobi < e_linear,
        "jacobi {e_jacobi} vs linear blending {e_linear}"
    );
}

#[test]
fn exr_format_and_reconstructions_one_per_focal_slice() {
    let t = tempfile::tempdir().unwrap();
    make_stack(t.path(), "stk", W, H, "0.6:1.8:5");
    let r = run(decompose(t.path()).args([
        "-q",
        "--focal-stack",
        "stk",
        "--format",
        "exr",
        "--write-reconstruction",
        "-o",
        "out",
        "--report",
        "r.json",
    ]));
    ok(&r);
    let out = t.path().join("out");
    let rep = read_json(&t.path().join("r.json"));
    let foci = f64s(&rep["frames"][0]["focal_slices"]);
    assert_eq!(foci.len(), 5);
    let mut displays = Vec::new();
    for i in 0..3 {
        let (img, fmt) = read_image_with_format(&out.join(format!("display_{i}.exr"))).unwrap();
        assert!(fmt.float && fmt.bits == 32, "display_{i}.exr is {fmt}");
        assert_eq!((img.width, img.height), (W, H));
        displays.push(img);
        assert!(!out.join(format!("display_{i}.png")).exists());
    }
    let recon: Vec<PathBuf> = output_images(&out)
        .into_iter()
        .filter(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("recon_")
        })
        .collect();
    assert_eq!(recon.len(), foci.len(), "{recon:?}");
    // recon_j is what the eye sees focused at f_j: Σ_d K̄(f_j, d) ∗ x_d of the written displays.
    let geom = Geometry {
        displays: vec![0.6, 1.2, 1.8],
        focal: foci.clone(),
        pupil_m: 0.004,
        fov_x_deg: 2.0,
        width: W,
        height: H,
    };
    for (j, &f) in foci.iter().enumerate() {
        let got = read_image(&out.join(format!("recon_{j:02}.exr"))).unwrap();
        for c in 0..3 {
            let xs: Vec<Plane> = displays.iter().map(|d| d.channels[c].clone()).collect();
            let want = reconstruct(&geom, &xs, f);
            let err = rmse(&[want], &[got.channels[c].clone()], 0);
            assert!(
                err < 1e-5,
                "recon_{j:02} channel {c}: rmse {err} against Σ K∗x"
            );
        }
    }
}

#[test]
fn ground_truth_report_per_slice_and_border() {
    let t = tempfile::tempdir().unwrap();
    let rgbd = write_rgbd(t.path(), "scene", W, H, 5);
    focal_stack(t.path(), &rgbd, "0.6:1.8:9", "gt", &[]);
    focal_stack(t.path(), &rgbd, "0.6:1.8:5", "in", &[]);
    let base = [
        "-q",
        "--focal-stack",
        "in",
        "--ground-truth",
        "gt",
        "--format",
        "exr",
    ];
    ok(&run(decompose(t.path())
        .args(base)
        .args(["-o", "a", "--report", "a.json"])));
    ok(&run(decompose(t.path()).args(base).args([
        "-o",
        "b",
        "--report",
        "b.json",
        "--eval-border",
        "0",
    ])));
    let a = read_json(&t.path().join("a.json"));
    let b = read_json(&t.path().join("b.json"));
    let ga = &a["frames"][0]["ground_truth"];
    let gb = &b["frames"][0]["ground_truth"];
    let per_a = f64s(&ga["rmse_per_slice"]);
    let per_b = f64s(&gb["rmse_per_slice"]);
    assert_eq!(per_a.len(), 9);
    assert_eq!(per_b.len(), 9);
    let depths = f64s(&ga["depths"]);
    for (k, d) in depths.iter().enumerate() {
        assert!((d - (0.6 + 0.15 * k as f64)).abs() < 1e-9, "{depths:?}");
    }
    for (g, per) in [(ga, &per_a), (gb, &per_b)] {
        let mean = per.iter().sum::<f64>() / per.len() as f64;
        let got = g["rmse_mean"].as_f64().unwrap();
        assert!(
            (got - mean).abs() <= 1e-12 * mean,
            "rmse_mean {got} vs mean of slices {mean}"
        );
    }
    // Default border = ceil(largest blur radius) + 1, radius = (φ/2)·max|d − f| / pitch.
    let pitch = 2.0 * (1.0_f64).to_radians().tan() / W as f64;
    let r_max = 0.5 * 0.004 * 1.2 / pitch;
    let border = r_max.ceil() as u64 + 1;
    assert_eq!(border, 3, "test geometry");
    assert_eq!(ga["border"].as_u64(), Some(border));
    assert_eq!(gb["border"].as_u64(), Some(0));
    assert!(
        per_a.iter().zip(&per_b).any(|(x, y)| x != y),
        "--eval-border 0 changed nothing"
    );

    // Independent RMSE: reconstruct from the written (linear EXR) displays and compare with
    // the ground-truth slices (sRGB PNG, linearised).
    let geom = Geometry {
        displays: vec![0.6, 1.2, 1.8],
        focal: f64s(&a["frames"][0]["focal_slices"]),
        pupil_m: 0.004,
        fov_x_deg: 2.0,
        width: W,
        height: H,
    };
    let x: Vec<Image> = (0..3)
        .map(|i| read_image(&t.path().join(format!("a/display_{i}.exr"))).unwrap())
        .collect();
    let sc = read_json(&t.path().join("gt/stack.json"));
    for (k, &f) in depths.iter().enumerate() {
        let entry = &sc["focal_slices"][k];
        assert!((entry["diopters"].as_f64().unwrap() - f).abs() < 1e-9);
        let mut truth =
            read_image(&t.path().join("gt").join(entry["file"].as_str().unwrap())).unwrap();
        for p in &mut truth.channels {
            p.data.iter_mut().for_each(|v| *v = srgb_to_linear(*v));
        }
        let rec: Vec<Plane> = (0..3)
            .map(|c| {
                let xs: Vec<Plane> = x.iter().map(|d| d.channels[c].clone()).collect();
                reconstruct(&geom, &xs, f)
            })
            .collect();
        for (border, per) in [(3, &per_a), (0, &per_b)] {
            let want = rmse(&rec, &truth.channels, border);
            assert!(
                (want - per[k]).abs() < 1e-5,
                "slice {k} border {border}: report {} vs {want}",
                per[k]
            );
        }
    }
}

#[test]
fn focal_slices_select_from_the_stack() {
    let t = tempfile::tempdir().unwrap();
    make_stack(t.path(), "stk", W, H, "0.6:1.8:5");
    ok(&run(decompose(t.path()).args([
        "-q",
        "--focal-stack",
        "stk",
        "--focal-slices",
        "3",
        "--report",
        "r.json",
    ])));
    let rep = read_json(&t.path().join("r.json"));
    let got = f64s(&rep["frames"][0]["focal_slices"]);
    assert_eq!(got.len(), 3, "{got:?}");
    for (g, w) in got.iter().zip([0.6, 1.2, 1.8]) {
        assert!((g - w).abs() < 1e-9, "{got:?}");
    }
    assert_eq!(objective(&rep, 0, 0).len(), 9);

    ok(&run(decompose(t.path()).args([
        "-q",
        "--focal-stack",
        "stk",
        "--focal-slices",
        "1.5,0.9",
        "--report",
        "l.json",
    ])));
    let got = f64s(&read_json(&t.path().join("l.json"))["frames"][0]["focal_slices"]);
    assert!(
        got.len() == 2 && (got[0] - 0.9).abs() < 1e-9 && (got[1] - 1.5).abs() < 1e-9,
        "{got:?}"
    );

    let r = run(decompose(t.path()).args([
        "--focal-stack",
        "stk",
        "--focal-slices",
        "0.7",
        "-o",
        "bad",
    ]));
    assert_one_line_error(&r, 2, "stack.json");
    assert!(r.stderr.contains("0.7"), "{}", r.stderr);
    assert_no_outputs(&t.path().join("bad"));
}

// ---------------------------------------------------------------------------------------
// Gaze correction
// ---------------------------------------------------------------------------------------

#[test]
fn gaze_offsets_warp_and_nominal_pose_is_identity() {
    let t = tempfile::tempdir().unwrap();
    make_stack(t.path(), "stk", W, H, "0.6:1.8:5");
    let dec = |out: &str, extra: &[&str]| {
        ok(&run(decompose(t.path())
            .args(["-q", "--focal-stack", "stk", "-o", out])
            .args(extra)));
        displays_bytes(&t.path().join(out), "png", 3)
    };
    let nominal = dec("nominal", &[]);
    let shifted = dec("shifted", &["--eye-offset-mm", "1,0,0"]);
    assert_ne!(
        nominal, shifted,
        "a 1 mm eye offset left the displays unchanged"
    );
    // The nominal pose spelled out is the nominal pose: no warp, same bytes.
    let explicit = dec("explicit", &["--gaze", "0,0,1", "--eye-offset-mm", "0,0,0"]);
    assert!(
        nominal == explicit,
        "--gaze 0,0,1 --eye-offset-mm 0,0,0 differs from the nominal output"
    );
    // The gaze is a direction: its length does not matter.
    let long = dec("long", &["--gaze", "0,0,2"]);
    assert!(
        nominal == long,
        "--gaze 0,0,2 differs from the nominal output"
    );

    let pose = ["--eye-offset-mm", "1.5,-0.5,2", "--gaze", "0.05,0.02,1"];
    let flags = dec("flags", &pose);
    std::fs::write(
        t.path().join("track.json"),
        r#"[{"frame": 0, "eye_offset_mm": [1.5, -0.5, 2], "gaze": [0.05, 0.02, 1]},
            {"frame": 7, "eye_offset_mm": [9, 9, 0]}]"#,
    )
    .unwrap();
    let tracked = dec("tracked", &["--gaze-track", "track.json"]);
    assert_ne!(flags, nominal);
    assert!(
        flags == tracked,
        "--gaze-track entry for frame 0 differs from the same pose given by flags"
    );
}

// ---------------------------------------------------------------------------------------
// The relaxation bound (Eq. 4.9, Appendix 4.8)
// ---------------------------------------------------------------------------------------

#[test]
fn alpha_beyond_the_bound_is_refused_unless_forced() {
    let t = tempfile::tempdir().unwrap();
    make_stack(t.path(), "stk", W, H, "0.6:1.8:5");
    let r = run(decompose(t.path()).args([
        "--focal-stack",
        "stk",
        "--alpha-rel-hat",
        "2.5",
        "-o",
        "out",
    ]));
    assert_one_line_error(&r, 2, "bound");
    assert_no_outputs(&t.path().join("out"));

    let r = run(decompose(t.path()).args([
        "--focal-stack",
        "stk",
        "--alpha-rel-hat",
        "2.5",
        "--force",
        "-o",
        "out",
        "--report",
        "r.json",
    ]));
    ok(&r);
    let rep = read_json(&t.path().join("r.json"));
    let warnings = rep["warnings"].as_array().unwrap();
    assert!(
        warnings
            .iter()
            .any(|w| w.as_str().unwrap().contains("diverged")),
        "{warnings:?}"
    );
    assert_eq!(rep["frames"][0]["solver"][0]["stop_reason"], "diverged");
    assert!(
        r.stderr.contains("warning:"),
        "divergence not reported on stderr: {}",
        r.stderr
    );

    // Just below the strict bound 2α̂ the iteration still descends.
    ok(&run(decompose(t.path()).args([
        "-q",
        "--focal-stack",
        "stk",
        "--alpha-rel-hat",
        "1.9",
        "--report",
        "s.json",
    ])));
    let rep = read_json(&t.path().join("s.json"));
    for c in 0..3 {
        assert_eq!(
            rep["frames"][0]["solver"][c]["stop_reason"],
            "iteration_limit"
        );
        assert_descends(&objective(&rep, 0, c));
    }
}

// ---------------------------------------------------------------------------------------
// Bad input: exit code, one line naming the file, no panic, no partial output
// ---------------------------------------------------------------------------------------

#[test]
fn truncated_png_slice() {
    let t = tempfile::tempdir().unwrap();
    let stk = make_stack(t.path(), "stk", W, H, "0.6:1.8:5");
    let f = stk.join("slice_02.png");
    let b = bytes(&f);
    std::fs::write(&f, &b[..b.len() * 3 / 5]).unwrap();
    let r = run(decompose(t.path()).args(["--focal-stack", "stk", "-o", "out"]));
    assert_one_line_error(&r, 1, "slice_02.png");
    assert_no_outputs(&t.path().join("out"));
}

#[test]
fn slices_of_different_sizes() {
    let t = tempfile::tempdir().unwrap();
    let stk = make_stack(t.path(), "stk", W, H, "0.6:1.8:5");
    let small = Image::from_planes((0..3).map(|_| Plane::zeros(W - 4, H)).collect());
    write_png16(&stk.join("slice_03.png"), &small).unwrap();
    let r = run(decompose(t.path()).args(["--focal-stack", "stk", "-o", "out"]));
    assert_one_line_error(&r, 1, "slice_03.png");
    assert!(
        r.stderr.contains(&format!("{}×{}", W - 4, H)),
        "{}",
        r.stderr
    );
    assert_no_outputs(&t.path().join("out"));
}

#[test]
fn stack_json_missing() {
    let t = tempfile::tempdir().unwrap();
    let stk = make_stack(t.path(), "stk", W, H, "0.6:1.8:5");
    std::fs::remove_file(stk.join("stack.json")).unwrap();
    let r = run(decompose(t.path()).args(["--focal-stack", "stk", "-o", "out"]));
    assert_one_line_error(&r, 1, "stack.json");
    assert_no_outputs(&t.path().join("out"));
}

#[test]
fn stack_json_names_a_missing_file() {
    let t = tempfile::tempdir().unwrap();
    let stk = make_stack(t.path(), "stk", W, H, "0.6:1.8:5");
    let mut sc = read_json(&stk.join("stack.json"));
    sc["focal_slices"][1]["file"] = "no_such_slice.png".into();
    write_json(&stk.join("stack.json"), &sc);
    let r = run(decompose(t.path()).args(["--focal-stack", "stk", "-o", "out"]));
    assert_one_line_error(&r, 1, "stack.json");
    assert!(r.stderr.contains("no_such_slice.png"), "{}", r.stderr);
    assert_no_outputs(&t.path().join("out"));
}

/// A copy of the test depth map (metres) with one bad pixel.
fn bad_depth(dir: &Path, name: &str, value: Real) {
    let rgbd = write_rgbd(dir, "src", W, H, 3);
    let mut d = read_image(&dir.join(&rgbd.1)).unwrap();
    *d.channels[0].at_mut(5, 7) = value;
    write_exr(&dir.join(name), &d).unwrap();
}

#[test]
fn nan_and_negative_depth_for_rgbd() {
    let t = tempfile::tempdir().unwrap();
    for (name, value, what) in [
        ("nan_depth.exr", Real::NAN, "finite"),
        ("neg_depth.exr", -0.5, "negative"),
    ] {
        bad_depth(t.path(), name, value);
        for solver in ["jacobi", "linear"] {
            let out = format!("out_{name}_{solver}");
            let r = run(decompose(t.path()).args([
                "--rgbd",
                "src_color.png",
                name,
                "--solver",
                solver,
                "-o",
                &out,
            ]));
            assert_one_line_error(&r, 1, name);
            assert!(r.stderr.contains(what), "{}", r.stderr);
            assert!(
                r.stderr.contains("(5, 7)"),
                "bad pixel not named: {}",
                r.stderr
            );
            assert_no_outputs(&t.path().join(&out));
        }
    }
}

#[test]
fn nan_and_negative_depth_in_a_stack_for_linear_blending() {
    let t = tempfile::tempdir().unwrap();
    let stk = make_stack(t.path(), "stk", W, H, "0.6:1.8:5");
    // The sidecar's depth map is valid: linear blending runs.
    ok(&run(decompose(t.path()).args([
        "-q",
        "--focal-stack",
        "stk",
        "--solver",
        "linear",
        "-o",
        "good",
    ])));
    assert_eq!(output_images(&t.path().join("good")).len(), 3);
    let depth = read_image(&stk.join("depth.exr")).unwrap();
    for (value, what) in [(Real::NAN, "finite"), (-1.0, "negative")] {
        let mut d = depth.clone();
        *d.channels[0].at_mut(3, 2) = value;
        write_exr(&stk.join("depth.exr"), &d).unwrap();
        let r = run(decompose(t.path()).args([
            "--focal-stack",
            "stk",
            "--solver",
            "linear",
            "-o",
            "out",
        ]));
        assert_one_line_error(&r, 1, "depth.exr");
        assert!(
            r.stderr.contains(what) && r.stderr.contains("(3, 2)"),
            "{}",
            r.stderr
        );
        assert_no_outputs(&t.path().join("out"));
    }
}

#[test]
fn unknown_config_key_with_real_input() {
    let t = tempfile::tempdir().unwrap();
    make_stack(t.path(), "stk", W, H, "0.6:1.8:5");
    std::fs::write(
        t.path().join("cfg.json"),
        r#"{"iterations": 3, "iterationz": 3}"#,
    )
    .unwrap();
    let r = run(decompose(t.path()).args([
        "--focal-stack",
        "stk",
        "--config",
        "cfg.json",
        "-o",
        "out",
    ]));
    assert_one_line_error(&r, 2, "iterationz");
    assert!(r.stderr.contains("cfg.json"), "{}", r.stderr);
    assert_no_outputs(&t.path().join("out"));
}

#[test]
fn displays_not_strictly_increasing() {
    let t = tempfile::tempdir().unwrap();
    make_stack(t.path(), "stk", W, H, "0.6:1.8:5");
    for displays in ["1.2,0.6", "0.6,0.6,1.8"] {
        let r = run(decompose(t.path()).args([
            "--focal-stack",
            "stk",
            "--displays",
            displays,
            "-o",
            "out",
        ]));
        assert_one_line_error(&r, 2, "strictly increasing");
        assert_no_outputs(&t.path().join("out"));
    }
}

#[test]
fn pupil_must_be_positive_in_flags_and_stack_json() {
    let t = tempfile::tempdir().unwrap();
    let stk = make_stack(t.path(), "stk", W, H, "0.6:1.8:5");
    let r = run(decompose(t.path()).args(["--focal-stack", "stk", "--pupil-mm", "0", "-o", "out"]));
    assert_one_line_error(&r, 2, "--pupil-mm");
    assert_no_outputs(&t.path().join("out"));

    let mut sc = read_json(&stk.join("stack.json"));
    sc["pupil_mm"] = (-1.0).into();
    write_json(&stk.join("stack.json"), &sc);
    let r = run(decompose(t.path()).args(["--focal-stack", "stk", "-o", "out"]));
    assert_one_line_error(&r, 2, "stack.json");
    assert!(r.stderr.contains("pupil_mm"), "{}", r.stderr);
    assert_no_outputs(&t.path().join("out"));
}

#[test]
fn missing_frame_in_a_sequence_names_directory_and_frame() {
    let t = tempfile::tempdir().unwrap();
    let rgbd = write_rgbd(t.path(), "scene", W, H, 9);
    focal_stack(
        t.path(),
        &rgbd,
        "0.6:1.8:3",
        "seq/{:04}/",
        &["--frames", "1-2"],
    );
    let r = run(decompose(t.path()).args([
        "--focal-stack",
        "seq/{:04}/",
        "--frames",
        "1-3",
        "-o",
        "out/f{:03}/",
    ]));
    assert_one_line_error(&r, 1, "seq/0003");
    assert!(r.stderr.contains("frame 3"), "{}", r.stderr);
    // Frames before the failure are complete; the failed frame left nothing.
    assert_eq!(output_images(&t.path().join("out/f001")).len(), 3);
    assert_eq!(output_images(&t.path().join("out/f002")).len(), 3);
    assert!(!t.path().join("out/f003").exists());
}

// ---------------------------------------------------------------------------------------
// Extremes: sizes, F = 1, display spacing
// ---------------------------------------------------------------------------------------

#[test]
fn one_by_one_stack() {
    let t = tempfile::tempdir().unwrap();
    make_stack(t.path(), "stk", 1, 1, "0.6:1.8:5");
    let r = run(decompose(t.path()).args([
        "-q",
        "--focal-stack",
        "stk",
        "-o",
        "out",
        "--report",
        "r.json",
    ]));
    ok(&r);
    for i in 0..3 {
        let img = read_image(&t.path().join(format!("out/display_{i}.png"))).unwrap();
        assert_eq!((img.width, img.height), (1, 1));
    }
    let rep = read_json(&t.path().join("r.json"));
    for c in 0..3 {
        let obj = objective(&rep, 0, c);
        assert!(obj.iter().all(|v| v.is_finite()), "{obj:?}");
    }
}

#[test]
fn non_square_stack_keeps_its_size() {
    let t = tempfile::tempdir().unwrap();
    make_stack(t.path(), "stk", 40, 17, "0.6:1.8:5");
    let r = run(decompose(t.path()).args([
        "-q",
        "--focal-stack",
        "stk",
        "-o",
        "out",
        "--write-reconstruction",
        "--report",
        "r.json",
    ]));
    ok(&r);
    let files = output_images(&t.path().join("out"));
    assert_eq!(files.len(), 3 + 5, "{files:?}");
    for f in &files {
        let img = read_image(f).unwrap();
        assert_eq!((img.width, img.height), (40, 17), "{}", f.display());
    }
    let rep = read_json(&t.path().join("r.json"));
    assert_eq!(rep["frames"][0]["size"], serde_json::json!([40, 17]));
    assert_descends(&objective(&rep, 0, 1));
}

#[test]
fn a_single_focal_slice() {
    let t = tempfile::tempdir().unwrap();
    make_stack(t.path(), "stk", W, H, "1.2");
    let r = run(decompose(t.path()).args([
        "-q",
        "--focal-stack",
        "stk",
        "-o",
        "out",
        "--report",
        "r.json",
    ]));
    ok(&r);
    assert_eq!(output_images(&t.path().join("out")).len(), 3);
    let rep = read_json(&t.path().join("r.json"));
    assert_eq!(f64s(&rep["frames"][0]["focal_slices"]), vec![1.2]);
    for c in 0..3 {
        let obj = objective(&rep, 0, c);
        assert!(obj.iter().all(|v| v.is_finite()), "{obj:?}");
        // Without a blur-gradient step (needs F ≥ 2) every step is a plain descent step.
        for k in 0..obj.len() - 1 {
            assert!(
                obj[k + 1] <= obj[k] * (1.0 + 1e-9),
                "objective rises at {k}: {obj:?}"
            );
        }
        assert!(obj[obj.len() - 1] < obj[0], "{obj:?}");
    }
}

#[test]
fn display_spacing_from_a_tenth_to_two_diopters() {
    let t = tempfile::tempdir().unwrap();
    let rgbd = write_rgbd(t.path(), "scene", W, H, 4);
    for (k, displays) in ["1.0,1.1", "1.1,1.2,1.3", "0.5,2.5"].iter().enumerate() {
        let report = format!("r{k}.json");
        let out = format!("out{k}");
        let r = run(decompose(t.path()).args([
            "-q",
            "--rgbd",
            &rgbd.0,
            &rgbd.1,
            "--fov-deg",
            FOV,
            "--focal-slices",
            "5",
            "--displays",
            displays,
            "-o",
            &out,
            "--report",
            &report,
        ]));
        ok(&r);
        let n = displays.split(',').count();
        assert_eq!(output_images(&t.path().join(&out)).len(), n);
        let rep = read_json(&t.path().join(&report));
        for c in 0..3 {
            assert_descends(&objective(&rep, 0, c));
        }
    }
}

#[test]
fn forty_focal_slices() {
    let t = tempfile::tempdir().unwrap();
    make_stack(t.path(), "stk", W, H, "0.6:1.8:40");
    let r = run(decompose(t.path()).args([
        "-q",
        "--focal-stack",
        "stk",
        "-o",
        "out",
        "--report",
        "r.json",
    ]));
    ok(&r);
    assert_eq!(output_images(&t.path().join("out")).len(), 3);
    let rep = read_json(&t.path().join("r.json"));
    assert_eq!(
        rep["frames"][0]["focal_slices"].as_array().unwrap().len(),
        40
    );
    for c in 0..3 {
        assert_descends(&objective(&rep, 0, c));
    }
}

#[test]
fn malformed_or_empty_stack_json() {
    let t = tempfile::tempdir().unwrap();
    let stk = make_stack(t.path(), "stk", W, H, "0.6:1.8:5");
    let sc = std::fs::read_to_string(stk.join("stack.json")).unwrap();
    std::fs::write(stk.join("stack.json"), &sc[..sc.len() / 2]).unwrap();
    let r = run(decompose(t.path()).args(["--focal-stack", "stk", "-o", "out"]));
    assert_one_line_error(&r, 1, "stack.json");
    assert!(r.stderr.contains("line"), "no position in {}", r.stderr);
    assert_no_outputs(&t.path().join("out"));

    std::fs::write(stk.join("stack.json"), r#"{"focal_slices": []}"#).unwrap();
    let r = run(decompose(t.path()).args(["--focal-stack", "stk", "-o", "out"]));
    assert_one_line_error(&r, 1, "stack.json");
    assert!(r.stderr.contains("empty"), "{}", r.stderr);
    assert_no_outputs(&t.path().join("out"));
}

#[test]
fn field_of_view_in_stack_json_must_be_in_range() {
    // 0 and 200 degrees: exit 2, one line naming stack.json and fov_deg.
    for fov in [0.0, 200.0] {
        let t = tempfile::tempdir().unwrap();
        let stk = make_stack(t.path(), "stk", W, H, "0.6:1.8:5");
        let mut sc = read_json(&stk.join("stack.json"));
        sc["fov_deg"] = fov.into();
        write_json(&stk.join("stack.json"), &sc);
        let r = run(decompose(t.path()).args(["--focal-stack", "stk", "-o", "out"]));
        assert_one_line_error(&r, 2, "stack.json");
        assert!(r.stderr.contains("fov_deg"), "{fov}: {}", r.stderr);
        assert_no_outputs(&t.path().join("out"));
    }
}

#[test]
fn ground_truth_is_read_in_its_own_color_space() {
    // The same ground truth stored as sRGB PNG and as linear EXR gives the same RMSE
    // (up to 16-bit quantisation), whatever the input stack's encoding.
    let t = tempfile::tempdir().unwrap();
    let rgbd = write_rgbd(t.path(), "scene", W, H, 5);
    focal_stack(t.path(), &rgbd, "0.6:1.8:5", "in_png", &[]);
    focal_stack(t.path(), &rgbd, "0.6:1.8:5", "in_exr", &["--format", "exr"]);
    focal_stack(t.path(), &rgbd, "0.6:1.8:9", "gt_png", &[]);
    focal_stack(t.path(), &rgbd, "0.6:1.8:9", "gt_exr", &["--format", "exr"]);
    for input in ["in_png", "in_exr"] {
        let mut e = Vec::new();
        for gt in ["gt_png", "gt_exr"] {
            let report = format!("{input}_{gt}.json");
            let r = run(decompose(t.path()).args([
                "-q",
                "--focal-stack",
                input,
                "--ground-truth",
                gt,
                "-o",
                &format!("out_{input}_{gt}"),
                "--report",
                &report,
            ]));
            ok(&r);
            let rep = read_json(&t.path().join(&report));
            e.push(
                rep["frames"][0]["ground_truth"]["rmse_mean"]
                    .as_f64()
                    .unwrap(),
            );
        }
        assert!(
            (e[0] - e[1]).abs() < 1e-3 * e[1].max(1e-3),
            "{input}: rmse_mean with gt_png {} vs gt_exr {}",
            e[0],
            e[1]
        );
    }
}

#[test]
fn resume_redoes_a_frame_missing_a_reconstruction() {
    let t = tempfile::tempdir().unwrap();
    make_stack(t.path(), "stk", W, H, "0.6:1.8:5");
    let args = [
        "-q",
        "--focal-stack",
        "stk",
        "-o",
        "out",
        "--write-reconstruction",
    ];
    ok(&run(decompose(t.path()).args(args)));
    let recon = t.path().join("out/recon_02.png");
    let original = bytes(&recon);
    std::fs::remove_file(&recon).unwrap();
    ok(&run(decompose(t.path())
        .args(args)
        .args(["--resume", "--report", "r.json"])));
    let rep = read_json(&t.path().join("r.json"));
    assert!(
        rep["frames"][0].get("skipped").is_none(),
        "incomplete frame skipped: {}",
        rep["frames"][0]
    );
    assert!(recon.is_file(), "recon_02.png not rewritten");
    assert_eq!(bytes(&recon), original);
}

#[test]
fn frames_of_a_single_stack_do_not_overwrite_each_other() {
    // A static focal stack viewed by a tracked eye: one decomposition per frame.
    let t = tempfile::tempdir().unwrap();
    make_stack(t.path(), "stk", W, H, "0.6:1.8:5");
    std::fs::write(
        t.path().join("track.json"),
        r#"[{"frame": 1, "eye_offset_mm": [1, 0, 0]}, {"frame": 2, "eye_offset_mm": [-1, 0, 0]}]"#,
    )
    .unwrap();
    let r = run(decompose(t.path()).args([
        "--focal-stack",
        "stk",
        "--frames",
        "1-2",
        "--gaze-track",
        "track.json",
        "-o",
        "out",
    ]));
    if r.code == 0 {
        // Either per-frame directories …
        assert_eq!(
            output_images(&t.path().join("out")).len(),
            2 * 3,
            "frames overwrote each other"
        );
    } else {
        // … or a refusal of --frames without a pattern.
        assert_one_line_error(&r, 2, "--frames");
    }
}

#[test]
fn colour_channels_are_solved_independently() {
    // Changing the green channel of every slice leaves the red and blue displays
    // bit-for-bit unchanged: each colour channel is solved independently.
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let rgbd = write_rgbd(dir, "c", W, H, 5);
    focal_stack(dir, &rgbd, "0.6:1.8:5", "a", &["--format", "exr"]);
    std::fs::create_dir_all(dir.join("b")).unwrap();
    let mut rng = SplitMix64::new(99);
    for entry in std::fs::read_dir(dir.join("a")).unwrap() {
        let p = entry.unwrap().path();
        let name = p.file_name().unwrap().to_owned();
        if name.to_string_lossy().starts_with('.') {
            continue; // the run's metadata (chunk claim, frame stamp), not the stack
        }
        let target = dir.join("b").join(&name);
        if name.to_string_lossy().starts_with("slice_") {
            let mut img = iterfx::io::image::read_image(&p).unwrap();
            img.channels[1] = rng.plane(W, H);
            write_exr(&target, &img).unwrap();
        } else {
            std::fs::copy(&p, &target).unwrap();
        }
    }
    let mut outs = Vec::new();
    for s in ["a", "b"] {
        ok(&run(decompose(dir)
            .args(["-q", "--focal-stack", s, "--format", "exr", "-o"])
            .arg(format!("out_{s}"))));
        outs.push(
            (0..3)
                .map(|i| {
                    iterfx::io::image::read_image(&dir.join(format!("out_{s}/display_{i}.exr")))
                        .unwrap()
                })
                .collect::<Vec<Image>>(),
        );
    }
    for (a, b) in outs[0].iter().zip(&outs[1]) {
        assert_eq!(a.channels[0], b.channels[0]);
        assert_eq!(a.channels[2], b.channels[2]);
    }
    assert!(outs[0]
        .iter()
        .zip(&outs[1])
        .any(|(a, b)| a.channels[1] != b.channels[1]));
}
