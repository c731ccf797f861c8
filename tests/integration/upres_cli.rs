//! `iterfx upres` end to end: outputs, resume, thread independence, extremes, bad input.
#![allow(clippy::needless_range_loop)]

use crate::util::{assert_one_line_error, bin, fixture, run};
use std::fs;
use std::path::{Path, PathBuf};

/// Fast settings for tests: coarse surface (density 6), few iterations.
pub(crate) const FAST: &[&str] = &[
    "--density",
    "6",
    "--init-iterations",
    "8",
    "--iterations",
    "2",
];

fn ascii_ply(path: &Path, pts: &[[f64; 3]]) {
    let mut s = format!("ply\nformat ascii 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nend_header\n", pts.len());
    for p in pts {
        s.push_str(&format!("{} {} {}\n", p[0], p[1], p[2]));
    }
    fs::write(path, s).unwrap();
}

/// A blob of particles on a jittered lattice of spacing λc/2 inside a sphere.
fn blob(center: [f64; 3], radius: f64, lc: f64) -> Vec<[f64; 3]> {
    let h = 0.5 * lc;
    let n = (radius / h).ceil() as i64;
    let mut out = Vec::new();
    for i in -n..=n {
        for j in -n..=n {
            for k in -n..=n {
                let j2 = ((i * 31 + j * 17 + k * 7) as f64).sin() * 0.1 * h;
                let p = [
                    i as f64 * h + j2,
                    j as f64 * h - j2,
                    k as f64 * h + 0.5 * j2,
                ];
                if p.iter().map(|v| v * v).sum::<f64>() <= radius * radius {
                    out.push([p[0] + center[0], p[1] + center[1], p[2] + center[2]]);
                }
            }
        }
    }
    out
}

/// Reads the float vertex columns of a binary little-endian PLY written by iterfx.
fn read_columns(path: &Path) -> (Vec<String>, Vec<Vec<f32>>) {
    let bytes = fs::read(path).unwrap();
    let end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .unwrap()
        + 11;
    let header = std::str::from_utf8(&bytes[..end]).unwrap();
    assert!(
        header.contains("format binary_little_endian 1.0"),
        "{header}"
    );
    let n: usize = header
        .lines()
        .find_map(|l| l.strip_prefix("element vertex "))
        .unwrap()
        .parse()
        .unwrap();
    let names: Vec<String> = header
        .lines()
        .filter_map(|l| l.strip_prefix("property float "))
        .map(String::from)
        .collect();
    let body = &bytes[end..];
    assert_eq!(body.len(), n * names.len() * 4, "{}", path.display());
    let mut cols = vec![Vec::with_capacity(n); names.len()];
    for (k, c) in body.chunks_exact(4).enumerate() {
        cols[k % names.len()].push(f32::from_le_bytes(c.try_into().unwrap()));
    }
    (names, cols)
}

fn fixture_pattern() -> String {
    fixture("upres/double_drop/frame_{:04}.ply")
        .display()
        .to_string()
}

fn upres(out: &Path, extra: &[&str]) -> crate::util::Run {
    let mut c = bin();
    c.arg("-q").arg("upres").arg("-o").arg(out).args(extra);
    // Fast settings unless the case sets its own.
    for pair in FAST.chunks(2) {
        if !extra.contains(&pair[0]) {
            c.args(pair);
        }
    }
    run(&mut c)
}

#[test]
fn outputs_are_binary_ply_and_displaced_is_point_plus_wave_normal() {
    let d = tempfile::tempdir().unwrap();
    let r = upres(
        d.path(),
        &[
            "--input",
            &fixture_pattern(),
            "--frames",
            "4-5",
            "--lambda-c",
            "0.03125",
            "--walls",
            "0.0625,0.0625,0.0625,0.9375,0.9375,0.9375",
            "--extras",
        ],
    );
    assert_eq!(r.code, 0, "{}", r.stderr);
    let (names, s) = read_columns(&d.path().join("surface_0005.ply"));
    assert_eq!(
        names,
        ["x", "y", "z", "nx", "ny", "nz", "wave", "seed", "curvature"]
    );
    let (dn, disp) = read_columns(&d.path().join("displaced_0005.ply"));
    assert_eq!(dn, ["x", "y", "z"]);
    assert!(s[0].len() > 500);
    for i in 0..s[0].len() {
        let n = (s[3][i] as f64).hypot(s[4][i] as f64).hypot(s[5][i] as f64);
        assert!((n - 1.0).abs() < 1e-5, "unit normals");
        for a in 0..3 {
            let want = s[a][i] + s[6][i] * s[3 + a][i];
            assert!((disp[a][i] - want).abs() <= 1e-6, "displaced = x + wave·n");
        }
        // Inside the walls.
        for a in 0..3 {
            assert!(s[a][i] >= 0.0625 && s[a][i] <= 0.9375);
        }
    }
    let report: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(d.path().join("report.json")).unwrap()).unwrap();
    let f = &report["frames"][1]["stats"];
    for key in [
        "advection_s",
        "regularisation_s",
        "curvature_s",
        "laplacian_s",
        "wave_s",
    ] {
        assert!(f[key].as_f64().unwrap() >= 0.0, "{key}");
    }
    assert!(report["frames"][1]["disk_io_s"].as_f64().unwrap() > 0.0);
    assert_eq!(f["iterations"], 2);
    assert_eq!(f["matching"], "index");
}

#[test]
fn a_resumed_run_writes_identical_files_at_any_thread_count() {
    let full = tempfile::tempdir().unwrap();
    let part = tempfile::tempdir().unwrap();
    let args = ["--input", &fixture_pattern(), "--lambda-c", "0.03125"];
    let mut c = bin();
    c.env("RAYON_NUM_THREADS", "1")
        .arg("-q")
        .arg("upres")
        .args(FAST)
        .args(args)
        .args(["--frames", "4-7", "-o"])
        .arg(full.path());
    assert_eq!(run(&mut c).code, 0);
    // First two frames on 2 threads, then resume to the end on 3 threads.
    let mut c = bin();
    c.env("RAYON_NUM_THREADS", "2")
        .arg("-q")
        .arg("upres")
        .args(FAST)
        .args(args)
        .args(["--frames", "4-5", "-o"])
        .arg(part.path());
    assert_eq!(run(&mut c).code, 0);
    assert!(!part.path().join("surface_0006.ply").exists());
    let mut c = bin();
    c.env("RAYON_NUM_THREADS", "3")
        .arg("-q")
        .arg("upres")
        .args(FAST)
        .args(args)
        .args(["--frames", "4-7", "--resume", "-o"])
        .arg(part.path());
    let r = run(&mut c);
    assert_eq!(r.code, 0, "{}", r.stderr);
    crate::util::assert_same_upres_outputs(full.path(), part.path(), 4..=7);
}

#[test]
fn a_failed_write_stops_the_run_with_the_checkpoint_at_the_last_complete_frame() {
    // Outputs are written on a background thread while the next frame is computed: when
    // frame 6's surface cannot be written (a directory is in the way), the run must stop
    // with a one-line error naming that file, the checkpoint must name frame 5 (every file
    // of 4 and 5 in place), no temporary file may be left, and resuming once the obstacle
    // is gone must give the files of an uninterrupted run.
    let full = tempfile::tempdir().unwrap();
    let part = tempfile::tempdir().unwrap();
    let args = [
        "--input",
        &fixture_pattern(),
        "--lambda-c",
        "0.03125",
        "--frames",
        "4-7",
    ];
    assert_eq!(upres(full.path(), &args).code, 0);
    let blocker = part.path().join("surface_0006.ply");
    fs::create_dir_all(blocker.join("x")).unwrap();
    let r = upres(part.path(), &args);
    assert_one_line_error(&r, 1, "surface_0006.ply");
    for f in [4, 5] {
        assert!(part.path().join(format!("displaced_{f:04}.ply")).is_file());
    }
    assert!(!part.path().join("displaced_0006.ply").exists());
    assert!(!part.path().join("surface_0007.ply").exists());
    let names: Vec<String> = fs::read_dir(part.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        names.iter().all(|n| !n.ends_with(".tmp")),
        "temporary files left: {names:?}"
    );
    let report: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(part.path().join("report.json")).unwrap())
            .unwrap();
    let done: Vec<i64> = report["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["frame"].as_i64().unwrap())
        .collect();
    assert_eq!(done, [4, 5]);
    fs::remove_dir_all(&blocker).unwrap();
    let mut resumed = args.to_vec();
    resumed.push("--resume");
    let r = upres(part.path(), &resumed);
    assert_eq!(r.code, 0, "{}", r.stderr);
    crate::util::assert_same_upres_outputs(full.path(), part.path(), 4..=7);
}

#[test]
fn lambda_c_is_inferred_with_a_warning() {
    let d = tempfile::tempdir().unwrap();
    let r = upres(
        d.path(),
        &[
            "--input",
            &fixture_pattern(),
            "--frames",
            "4-4",
            "--print-config",
        ],
    );
    assert_eq!(r.code, 0);
    let mut c = bin();
    c.arg("upres")
        .args(FAST)
        .args(["--input", &fixture_pattern(), "--frames", "4-4", "-o"])
        .arg(d.path());
    let r = run(&mut c);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(r.stderr.contains("inferred"), "{}", r.stderr);
    let report: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(d.path().join("report.json")).unwrap()).unwrap();
    let lc = report["params"]["resolved_lengths"]["lambda_c"]
        .as_f64()
        .unwrap();
    // The FLIP cell size of double_drop is 1/32.
    assert!((lc * 32.0 - 1.0).abs() < 0.15, "inferred λc {lc}");
}

#[test]
fn lone_and_coincident_particles_and_an_empty_frame() {
    let d = tempfile::tempdir().unwrap();
    let lc = 0.1;
    let ids = |path: &PathBuf, pts: &[[f64; 3]]| {
        let mut s = format!("ply\nformat ascii 1.0\nelement vertex {}\nproperty double x\nproperty double y\nproperty double z\nproperty int id\nend_header\n", pts.len());
        for (i, p) in pts.iter().enumerate() {
            s.push_str(&format!("{} {} {} {i}\n", p[0], p[1], p[2]));
        }
        fs::write(path, s).unwrap();
    };
    ids(&d.path().join("f_0000.ply"), &[[0.0, 0.0, 0.0]]);
    ids(&d.path().join("f_0001.ply"), &[[0.01, 0.0, 0.0]]);
    ids(&d.path().join("f_0002.ply"), &[[0.0; 3], [0.0; 3]]);
    ids(&d.path().join("f_0003.ply"), &[]);
    ids(&d.path().join("f_0004.ply"), &blob([0.0; 3], 0.25, lc));
    let pat = d.path().join("f_{:04}.ply").display().to_string();
    let out = d.path().join("out");
    let r = upres(
        &out,
        &[
            "--input",
            &pat,
            "--frames",
            "0-4",
            "--lambda-c",
            "0.1",
            "--density",
            "16",
        ],
    );
    assert_eq!(r.code, 0, "{}", r.stderr);
    let count = |f: usize| read_columns(&out.join(format!("surface_{f:04}.ply"))).1[0].len();
    // One particle: a sphere of radius between r = R/2 and R around it.
    let (_, s0) = read_columns(&out.join("surface_0000.ply"));
    assert!(s0[0].len() > 20);
    for i in 0..s0[0].len() {
        let r = (s0[0][i] as f64)
            .hypot(s0[1][i] as f64)
            .hypot(s0[2][i] as f64);
        assert!(r > 0.05 && r < 0.11, "radius {r}");
    }
    assert!(
        count(2) > 20,
        "two coincident particles still give a surface"
    );
    assert_eq!(count(3), 0, "empty frame, empty surface");
    assert!(
        count(4) > count(0),
        "the surface re-initialises when particles return"
    );
    let report: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["frames"][4]["stats"]["initialised"], true);
}

#[test]
fn too_many_points_are_refused_with_a_memory_estimate() {
    let d = tempfile::tempdir().unwrap();
    let r = upres(
        d.path(),
        &[
            "--input",
            &fixture_pattern(),
            "--frames",
            "4-5",
            "--lambda-c",
            "0.03125",
            "--lambda-f",
            "0.0015625",
            "--max-points",
            "100000",
        ],
    );
    assert_one_line_error(&r, 2, "GB");
    assert!(
        r.stderr.contains("frame 4") && r.stderr.contains("--max-points"),
        "{}",
        r.stderr
    );
    assert!(!d.path().join("surface_0004.ply").exists());
}

fn bad_input_case(files: &[(&str, Vec<u8>)], extra: &[&str], code: i32, needles: &[&str]) {
    let d = tempfile::tempdir().unwrap();
    for (name, bytes) in files {
        fs::write(d.path().join(name), bytes).unwrap();
    }
    let pat = d.path().join("f_{:04}.ply").display().to_string();
    let out = d.path().join("out");
    let r = upres(
        &out,
        &[
            &[
                "--input",
                pat.as_str(),
                "--frames",
                "0-1",
                "--lambda-c",
                "0.1",
            ],
            extra,
        ]
        .concat(),
    );
    assert_one_line_error(&r, code, needles[0]);
    for n in needles {
        assert!(r.stderr.contains(n), "{:?} should contain {n:?}", r.stderr);
    }
    // No partial output: only complete files of finished frames, no temporaries.
    if out.exists() {
        for e in fs::read_dir(&out).unwrap() {
            let name = e.unwrap().file_name().into_string().unwrap();
            assert!(!name.ends_with(".tmp"), "temporary left: {name}");
            assert!(
                !name.contains("_0001"),
                "output of the failing frame: {name}"
            );
        }
    }
}

fn ply_bytes(pts: &[[f64; 3]]) -> Vec<u8> {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("a.ply");
    ascii_ply(&p, pts);
    fs::read(p).unwrap()
}

fn binary_ply(n_claimed: u64, pts: &[[f32; 3]]) -> Vec<u8> {
    let mut b = format!("ply\nformat binary_little_endian 1.0\nelement vertex {n_claimed}\nproperty float x\nproperty float y\nproperty float z\nend_header\n").into_bytes();
    for p in pts {
        for v in p {
            b.extend_from_slice(&v.to_le_bytes());
        }
    }
    b
}

#[test]
fn bad_inputs_are_one_line_errors_naming_file_and_frame() {
    let a = blob([0.0; 3], 0.15, 0.1);
    let fewer = &a[1..];
    bad_input_case(
        &[
            ("f_0000.ply", ply_bytes(&a)),
            ("f_0001.ply", ply_bytes(fewer)),
        ],
        &[],
        1,
        &["frame 1", "f_0001.ply", "export"],
    );
    let pts: Vec<[f32; 3]> = a
        .iter()
        .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
        .collect();
    let mut nan = pts.clone();
    nan[3][1] = f32::NAN;
    bad_input_case(
        &[
            ("f_0000.ply", ply_bytes(&a)),
            ("f_0001.ply", binary_ply(nan.len() as u64, &nan)),
        ],
        &[],
        1,
        &["frame 1", "f_0001.ply", "finite"],
    );
    let mut trunc = binary_ply(pts.len() as u64, &pts);
    trunc.truncate(trunc.len() - 7);
    bad_input_case(
        &[("f_0000.ply", ply_bytes(&a)), ("f_0001.ply", trunc)],
        &[],
        1,
        &["frame 1", "f_0001.ply"],
    );
    bad_input_case(
        &[("f_0000.ply", binary_ply(1_000_000_000_000, &pts))],
        &[],
        1,
        &["frame 0", "f_0000.ply"],
    );
    let no_z = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n0 0\n".to_vec();
    bad_input_case(
        &[("f_0000.ply", no_z)],
        &[],
        1,
        &["frame 0", "f_0000.ply", "z"],
    );
    let d = tempfile::tempdir().unwrap();
    let cfg = d.path().join("c.json");
    fs::write(&cfg, r#"{"density": 8, "wave_sped": 2}"#).unwrap();
    bad_input_case(
        &[("f_0000.ply", ply_bytes(&a))],
        &["--config", cfg.to_str().unwrap()],
        2,
        &["c.json", "wave_sped"],
    );
}

#[test]
fn help_and_config_keys_agree() {
    let r = run(bin().args(["upres", "--print-config"]));
    assert_eq!(r.code, 0);
    let v: serde_json::Value = serde_json::from_str(&r.stdout).unwrap();
    let help = run(bin().args(["upres", "--help"])).stdout;
    for k in v.as_object().unwrap().keys() {
        // Config-only keys (structured values): obstacles; flag-less toggles: checkpoint.
        if k == "obstacles" || k == "checkpoint" {
            continue;
        }
        let flag = format!("--{}", k.replace('_', "-"));
        assert!(help.contains(&flag), "config key {k} has no flag {flag}");
    }
}

#[test]
fn obstacles_keep_points_outside_and_an_unreadable_mesh_is_an_error() {
    let d = tempfile::tempdir().unwrap();
    let lc = 0.1;
    let pts = blob([0.0; 3], 0.3, lc);
    ascii_ply(&d.path().join("f_0000.ply"), &pts);
    ascii_ply(&d.path().join("f_0001.ply"), &pts);
    let pat = d.path().join("f_{:04}.ply").display().to_string();
    // A sphere cutting into the blob's top, moving up in frame 1; a cube mesh at the side.
    let obj = d.path().join("cube.obj");
    let mut o = String::new();
    for v in 0..8 {
        let c = |b: i32| if v & b != 0 { 0.45 } else { 0.25 };
        o.push_str(&format!("v {} {} {}\n", c(1), c(2) - 0.1, c(4) - 0.1));
    }
    for f in [
        "1 3 4 2", "5 6 8 7", "1 2 6 5", "3 7 8 4", "1 5 7 3", "2 4 8 6",
    ] {
        o.push_str(&format!("f {f}\n"));
    }
    fs::write(&obj, o).unwrap();
    let cfg = d.path().join("c.json");
    fs::write(
        &cfg,
        format!(
            r#"{{"obstacles": [{{"type": "sphere", "center": [0, 0.35, 0], "radius": 0.15, "path": {{"1": [0, 0.4, 0]}}}},
                               {{"type": "mesh", "file": "{}"}}]}}"#,
            obj.display()
        ),
    )
    .unwrap();
    let out = d.path().join("out");
    let r = upres(
        &out,
        &[
            "--input",
            &pat,
            "--frames",
            "0-1",
            "--lambda-c",
            "0.1",
            "--density",
            "12",
            "--config",
            cfg.to_str().unwrap(),
        ],
    );
    assert_eq!(r.code, 0, "{}", r.stderr);
    let report = fs::read_to_string(out.join("report.json")).unwrap();
    assert!(report.contains("\"ghosts\""));
    for (f, cy) in [(0, 0.35), (1, 0.4)] {
        let (_, s) = read_columns(&out.join(format!("surface_{f:04}.ply")));
        assert!(s[0].len() > 100);
        for i in 0..s[0].len() {
            let p = [s[0][i] as f64, s[1][i] as f64, s[2][i] as f64];
            let ds = (p[0] * p[0] + (p[1] - cy).powi(2) + p[2] * p[2]).sqrt();
            assert!(ds >= 0.15 - 1e-6, "frame {f}: point inside the sphere");
            let inside_cube = p[0] > 0.25
                && p[0] < 0.45
                && p[1] > 0.15
                && p[1] < 0.35
                && p[2] > 0.15
                && p[2] < 0.35;
            assert!(!inside_cube, "frame {f}: point inside the mesh");
        }
    }
    // Unreadable mesh: one line naming the file and the frame, no outputs.
    fs::write(
        &cfg,
        r#"{"obstacles": [{"type": "mesh", "file": "/nonexistent/rock.obj"}]}"#,
    )
    .unwrap();
    let out2 = d.path().join("out2");
    let r = upres(
        &out2,
        &[
            "--input",
            &pat,
            "--frames",
            "0-1",
            "--lambda-c",
            "0.1",
            "--config",
            cfg.to_str().unwrap(),
        ],
    );
    assert_one_line_error(&r, 1, "rock.obj");
    assert!(r.stderr.contains("frame 0"), "{}", r.stderr);
    assert!(!out2.join("surface_0000.ply").exists());
}

/// A classic BGEO file (version 5, points only) with optional `v` (vector) and `id` (int)
/// point attributes and an unrelated `density` float between them, gzip-compressed when
/// `gz` is set.
pub(crate) fn bgeo_bytes(
    pts: &[[f64; 3]],
    vel: Option<[f32; 3]>,
    ids: Option<&[i32]>,
    gz: bool,
) -> Vec<u8> {
    let mut attrs: Vec<(&str, u16, i32)> = Vec::new();
    if vel.is_some() {
        attrs.push(("v", 3, 5));
    }
    attrs.push(("density", 1, 0));
    if ids.is_some() {
        attrs.push(("id", 1, 1));
    }
    let mut b = b"BgeoV".to_vec();
    for v in [5, pts.len() as i32, 0, 0, 0, attrs.len() as i32, 0, 0, 0] {
        b.extend_from_slice(&v.to_be_bytes());
    }
    for (name, size, code) in &attrs {
        b.extend_from_slice(&(name.len() as u16).to_be_bytes());
        b.extend_from_slice(name.as_bytes());
        b.extend_from_slice(&size.to_be_bytes());
        b.extend_from_slice(&code.to_be_bytes());
        b.resize(b.len() + 4 * *size as usize, 0);
    }
    for (i, p) in pts.iter().enumerate() {
        for c in [p[0] as f32, p[1] as f32, p[2] as f32, 1.0] {
            b.extend_from_slice(&c.to_be_bytes());
        }
        if let Some(v) = vel {
            for c in v {
                b.extend_from_slice(&c.to_be_bytes());
            }
        }
        b.extend_from_slice(&1000f32.to_be_bytes());
        if let Some(ids) = ids {
            b.extend_from_slice(&ids[i].to_be_bytes());
        }
    }
    b.extend_from_slice(&[0x00, 0xff]);
    if !gz {
        return b;
    }
    use std::io::Write;
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    e.write_all(&b).unwrap();
    e.finish().unwrap()
}

#[test]
fn a_bgeo_sequence_runs_with_velocities_then_ids() {
    let d = tempfile::tempdir().unwrap();
    let lc = 0.1;
    let a = blob([0.0; 3], 0.25, lc);
    let n = a.len();
    let ids: Vec<i32> = (0..n as i32).collect();
    // Frame 0: plain, with velocity and ids. Frames 1 and 2: gzip inside `.bgeo`, ids only,
    // stored in reverse order and moved by 0.02 along x per frame.
    let shifted = |k: f64| -> Vec<[f64; 3]> {
        a.iter()
            .rev()
            .map(|p| [p[0] + 0.02 * k, p[1], p[2]])
            .collect()
    };
    let rev: Vec<i32> = ids.iter().rev().copied().collect();
    let frames = [
        bgeo_bytes(&a, Some([0.02, 0.0, 0.0]), Some(&ids), false),
        bgeo_bytes(&shifted(1.0), None, Some(&rev), true),
        bgeo_bytes(&shifted(2.0), None, Some(&rev), true),
    ];
    assert_eq!(frames[1][..2], [0x1f, 0x8b]);
    for (k, b) in frames.iter().enumerate() {
        fs::write(d.path().join(format!("frame_{k:04}.bgeo")), b).unwrap();
    }
    let pat = d.path().join("frame_{:04}.bgeo").display().to_string();
    let out = d.path().join("out");
    let r = upres(
        &out,
        &["--input", &pat, "--frames", "0-2", "--lambda-c", "0.1"],
    );
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert_follows_velocity_then_id(&out);

    // A truncated frame stops the run with a one-line error naming the file.
    let cut = &frames[2][..frames[2].len() / 2];
    fs::write(d.path().join("frame_0002.bgeo"), cut).unwrap();
    let r = upres(
        &d.path().join("out2"),
        &["--input", &pat, "--frames", "0-2", "--lambda-c", "0.1"],
    );
    assert_one_line_error(
        &r,
        1,
        "frame_0002.bgeo: truncated or corrupt BGEO (gzip stream",
    );
    assert!(r.stderr.contains("frame 2"), "{}", r.stderr);
}

/// Standard base64 with padding (what VTK writes).
fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::new();
    for c in bytes.chunks(3) {
        let w = [c[0], *c.get(1).unwrap_or(&0), *c.get(2).unwrap_or(&0)];
        let bits = (w[0] as u32) << 16 | (w[1] as u32) << 8 | w[2] as u32;
        for k in 0..4 {
            s.push(if k <= c.len() {
                A[(bits >> (18 - 6 * k) & 63) as usize] as char
            } else {
                '='
            });
        }
    }
    s
}

/// A VTK XML UnstructuredGrid as VTK lays it out, Float32 points with an optional
/// `velocity` (Float32 × 3) and `id` (Int64) array; `appended`: raw appended data with
/// UInt64 headers, else inline base64 with zlib blocks (header encoded apart, as VTK does).
fn vtu_bytes(
    points: &[[f64; 3]],
    velocity: Option<[f64; 3]>,
    ids: Option<&[i64]>,
    appended: bool,
) -> Vec<u8> {
    use std::io::Write;
    let f32s = |v: &mut dyn Iterator<Item = f64>| -> Vec<u8> {
        v.flat_map(|x| (x as f32).to_le_bytes()).collect()
    };
    let mut arrays: Vec<(String, Vec<u8>)> = Vec::new();
    if let Some(v) = velocity {
        let data = f32s(&mut points.iter().flat_map(|_| v));
        arrays.push((
            "type=\"Float32\" Name=\"velocity\" NumberOfComponents=\"3\"".into(),
            data,
        ));
    }
    if let Some(ids) = ids {
        let data = ids.iter().flat_map(|i| i.to_le_bytes()).collect();
        arrays.push(("type=\"Int64\" Name=\"id\"".into(), data));
    }
    let pts = f32s(&mut points.iter().flat_map(|p| *p));
    let mut appended_data = Vec::new();
    let mut element = |attrs: &str, data: &[u8]| -> String {
        if appended {
            let offset = appended_data.len();
            appended_data.extend_from_slice(&(data.len() as u64).to_le_bytes());
            appended_data.extend_from_slice(data);
            format!("<DataArray {attrs} format=\"appended\" offset=\"{offset}\"/>\n")
        } else {
            let block = 1024;
            let blocks: Vec<Vec<u8>> = data
                .chunks(block)
                .map(|c| {
                    let mut z =
                        flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
                    z.write_all(c).unwrap();
                    z.finish().unwrap()
                })
                .collect();
            let mut h = vec![
                blocks.len() as u32,
                block as u32,
                (data.len() % block) as u32,
            ];
            h.extend(blocks.iter().map(|b| b.len() as u32));
            let h: Vec<u8> = h.iter().flat_map(|x| x.to_le_bytes()).collect();
            format!(
                "<DataArray {attrs} format=\"binary\">\n{}{}\n</DataArray>\n",
                base64(&h),
                base64(&blocks.concat())
            )
        }
    };
    let point_data: String = arrays.iter().map(|(a, d)| element(a, d)).collect();
    let points_array = element(
        "type=\"Float32\" Name=\"Points\" NumberOfComponents=\"3\"",
        &pts,
    );
    let root = if appended {
        "header_type=\"UInt64\""
    } else {
        "header_type=\"UInt32\" compressor=\"vtkZLibDataCompressor\""
    };
    let mut b = format!(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"UnstructuredGrid\" version=\"1.0\" \
         byte_order=\"LittleEndian\" {root}>\n<UnstructuredGrid>\n<Piece NumberOfPoints=\"{}\" \
         NumberOfCells=\"0\">\n<PointData>\n{point_data}</PointData>\n<Points>\n{points_array}\
         </Points>\n<Cells/>\n</Piece>\n</UnstructuredGrid>\n",
        points.len()
    )
    .into_bytes();
    if appended {
        b.extend_from_slice(b"<AppendedData encoding=\"raw\">\n   _");
        b.extend_from_slice(&appended_data);
        b.extend_from_slice(b"\n</AppendedData>\n");
    }
    b.extend_from_slice(b"</VTKFile>\n");
    b
}

#[test]
fn a_vtu_sequence_runs_with_velocities_then_ids() {
    let d = tempfile::tempdir().unwrap();
    let lc = 0.1;
    let a = blob([0.0; 3], 0.25, lc);
    let n = a.len();
    let ids: Vec<i64> = (0..n as i64).collect();
    // Frame 0: appended raw data, velocity and ids. Frames 1 and 2: inline base64 with zlib,
    // ids only, stored in reverse order and moved by 0.02 along x per frame.
    let shifted = |k: f64| -> Vec<[f64; 3]> {
        a.iter()
            .rev()
            .map(|p| [p[0] + 0.02 * k, p[1], p[2]])
            .collect()
    };
    let rev: Vec<i64> = ids.iter().rev().copied().collect();
    let frames = [
        vtu_bytes(&a, Some([0.02, 0.0, 0.0]), Some(&ids), true),
        vtu_bytes(&shifted(1.0), None, Some(&rev), false),
        vtu_bytes(&shifted(2.0), None, Some(&rev), false),
    ];
    for (k, b) in frames.iter().enumerate() {
        fs::write(d.path().join(format!("frame_{k:04}.vtu")), b).unwrap();
    }
    let pat = d.path().join("frame_{:04}.vtu").display().to_string();
    let out = d.path().join("out");
    let r = upres(
        &out,
        &["--input", &pat, "--frames", "0-2", "--lambda-c", "0.1"],
    );
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert_follows_velocity_then_id(&out);

    // A frame that claims one point more than its arrays hold stops the run, naming the file.
    let mut short = a.clone();
    short.pop();
    let mut bad = vtu_bytes(&short, Some([0.0; 3]), None, true);
    let s = String::from_utf8_lossy(&bad).into_owned();
    let at = s.find(&format!("NumberOfPoints=\"{}\"", n - 1)).unwrap();
    bad.splice(
        at..at + format!("NumberOfPoints=\"{}\"", n - 1).len(),
        format!("NumberOfPoints=\"{n}\"").into_bytes(),
    );
    fs::write(d.path().join("frame_0002.vtu"), &bad).unwrap();
    let r = upres(
        &d.path().join("out2"),
        &["--input", &pat, "--frames", "0-2", "--lambda-c", "0.1"],
    );
    assert_one_line_error(
        &r,
        1,
        &format!(
            "frame_0002.vtu: piece 0 Points: header says {} bytes of data, expected {} bytes",
            12 * (n - 1),
            12 * n
        ),
    );
    assert!(r.stderr.contains("frame 2"), "{}", r.stderr);
}

/// The three-frame run of a reader's CLI test (a blob moving 0.02 in x per frame; frame 0
/// carries velocities, frames 1-2 ids in reverse order): the surface follows the particles
/// (its mean x moves with them) and the report names how each frame was matched.
fn assert_follows_velocity_then_id(out: &Path) {
    for k in 0..3 {
        let (names, cols) = read_columns(&out.join(format!("surface_{k:04}.ply")));
        assert_eq!(names[..3], ["x", "y", "z"]);
        assert!(cols[0].len() > 100, "frame {k}: {} points", cols[0].len());
        let mean_x = cols[0].iter().map(|&x| x as f64).sum::<f64>() / cols[0].len() as f64;
        assert!(
            (mean_x - 0.02 * k as f64).abs() < 0.01,
            "frame {k}: mean x {mean_x}"
        );
    }
    let report: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["frames"][1]["stats"]["matching"], "velocity");
    assert_eq!(report["frames"][2]["stats"]["matching"], "id");
}
