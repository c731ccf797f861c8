//! Inputs and flags that must not hang, panic or be silently ignored: each is a one-line
//! error naming what is wrong, exit 1 (files) or 2 (flags), within a second.

use crate::util::{assert_one_line_error, bin, run};
use std::time::{Duration, Instant};

fn quick(r: impl FnOnce() -> crate::util::Run) -> crate::util::Run {
    let t = Instant::now();
    let r = r();
    assert!(
        t.elapsed() < Duration::from_secs(5),
        "took {:?}",
        t.elapsed()
    );
    r
}

#[test]
fn non_finite_flags_are_refused_by_name() {
    let d = tempfile::tempdir().unwrap();
    for (args, flag) in [
        (&["upres", "--lambda-c", "nan"][..], "--lambda-c"),
        (&["upres", "--damping", "inf"][..], "--damping"),
        (&["upres", "--walls", "0,0,0,1,1,nan"][..], "--walls"),
        (&["decompose", "--pupil-mm", "nan"][..], "--pupil-mm"),
        (&["decompose", "--displays", "0.6,NaN"][..], "--displays"),
        (&["decompose", "--beta=-inf"][..], "--beta"),
    ] {
        let r = quick(|| run(bin().current_dir(d.path()).args(args)));
        assert_one_line_error(&r, 2, flag);
        assert!(r.stderr.contains("finite"), "{args:?}: {}", r.stderr);
    }
    let r = run(bin().current_dir(d.path()).args([
        "focal-stack",
        "--rgbd",
        "c.png",
        "d.png",
        "-o",
        "o",
        "--depth-scale",
        "inf",
    ]));
    assert_one_line_error(&r, 2, "--depth-scale");
    assert!(
        std::fs::read_dir(d.path()).unwrap().next().is_none(),
        "nothing written"
    );
}

#[test]
fn a_ply_element_without_properties_and_a_huge_count_is_refused_at_once() {
    let d = tempfile::tempdir().unwrap();
    let mut b = b"ply\nformat binary_little_endian 1.0\nelement junk 1000000000000\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n".to_vec();
    b.extend_from_slice(&[0u8; 12]);
    let p = d.path().join("h.ply");
    std::fs::write(&p, &b).unwrap();
    let r = quick(|| {
        run(bin()
            .args(["upres", "--input"])
            .arg(&p)
            .args(["--lambda-c", "0.03", "-o"])
            .arg(d.path().join("out")))
    });
    assert_one_line_error(&r, 1, "h.ply");
    assert!(
        r.stderr.contains("element junk has no properties"),
        "{}",
        r.stderr
    );
    // The same file as a smoke mesh obstacle.
    let scene = crate::util::write(
        d.path(),
        "s.json",
        &format!(
            r#"{{"dimension": 3, "domain": {{"min": [0, 0, 0], "max": [1, 1, 1]}}, "frames": 1,
                "layers": {{"levels": 1}}, "obstacles": [{{"type": "mesh", "file": "{}"}}]}}"#,
            p.display()
        ),
    );
    let r = quick(|| {
        run(bin()
            .args(["smoke", "--scene"])
            .arg(&scene)
            .arg("-o")
            .arg(d.path().join("sm")))
    });
    assert_ne!(r.code, 0);
    assert!(!r.stderr.contains("panicked"), "{}", r.stderr);
    assert!(r.stderr.contains("h.ply"), "{}", r.stderr);
}

#[test]
fn a_frame_pattern_wider_than_the_limit_is_a_usage_error() {
    let d = tempfile::tempdir().unwrap();
    let r = quick(|| {
        run(bin().current_dir(d.path()).args([
            "upres",
            "--input",
            "f_{:065536}.ply",
            "--frames",
            "0-1",
        ]))
    });
    assert_one_line_error(&r, 2, "width");
}

/// iterfx with its address space limited to `mib` MiB (`ulimit -v`): an allocation that a
/// check should have prevented fails (exit 101/134) instead of quietly succeeding.
fn bounded(mib: u64) -> std::process::Command {
    let mut c = std::process::Command::new("sh");
    c.arg("-c")
        .arg(format!("ulimit -v {} && exec \"$0\" \"$@\"", mib * 1024))
        .arg(env!("CARGO_BIN_EXE_iterfx"));
    c
}

/// Address space for the memory tests: a normal small run fits in it, the refused ones
/// would need several GB.
const LIMIT_MIB: u64 = 1024;

#[test]
fn upres_estimates_the_surface_before_allocating_it() {
    let d = tempfile::tempdir().unwrap();
    let frame = crate::util::fixture("upres/double_drop/frame_0004.ply");
    let up = |extra: &[&str]| {
        quick(|| {
            run(bounded(LIMIT_MIB)
                .args(["upres", "--input"])
                .arg(&frame)
                .arg("-o")
                .arg(d.path().join("o"))
                .args(extra))
        })
    };
    // λc far below the particles' spacing: each particle its own sphere (5M points here).
    let r = up(&["--lambda-c", "1e-3"]);
    assert_one_line_error(&r, 2, "do not touch");
    // Ten times the density: about 1e7 points and 1.7 TB, refused from the estimate.
    let r = up(&["--density", "200"]);
    assert_one_line_error(&r, 2, "--max-memory-gb");
    assert!(r.stderr.contains("surface points"), "{}", r.stderr);
    // λf at or above λc.
    let r = up(&["--lambda-c", "0.03", "--lambda-f", "0.05"]);
    assert_one_line_error(&r, 2, "must be smaller than λc");
    // The same frame at its own settings runs in the same address space.
    let r = run(bounded(LIMIT_MIB)
        .args(["upres", "--input"])
        .arg(&frame)
        .arg("-o")
        .arg(d.path().join("o"))
        .args(["--lambda-c", "0.03"]));
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(d.path().join("o/surface_0000.ply").is_file());
}

fn crc32(bytes: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in bytes {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// A PNG whose header says `side`² 8-bit gray, with `idat` bytes of (undecoded) data.
fn png_claiming(side: u32, idat: usize) -> Vec<u8> {
    let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut chunk = |kind: &[u8; 4], data: &[u8]| {
        out.extend_from_slice(&(data.len() as u32).to_be_bytes());
        let start = out.len();
        out.extend_from_slice(kind);
        out.extend_from_slice(data);
        let crc = crc32(&out[start..]);
        out.extend_from_slice(&crc.to_be_bytes());
    };
    let mut ihdr = side.to_be_bytes().to_vec();
    ihdr.extend_from_slice(&side.to_be_bytes());
    ihdr.extend_from_slice(&[8, 0, 0, 0, 0]);
    chunk(b"IHDR", &ihdr);
    chunk(b"IDAT", &vec![0u8; idat]);
    chunk(b"IEND", &[]);
    out
}

#[test]
fn decompose_sizes_a_frame_from_its_headers_before_decoding() {
    // Three 300 KB PNGs whose headers say 16384² (a size their bytes could inflate to):
    // the decomposition would need tens of GB, refused before any slice is decoded.
    let d = tempfile::tempdir().unwrap();
    let stack = d.path().join("stack");
    std::fs::create_dir(&stack).unwrap();
    for i in 0..3 {
        std::fs::write(
            stack.join(format!("s{i}.png")),
            png_claiming(16384, 300_000),
        )
        .unwrap();
    }
    crate::util::write(
        &stack,
        "stack.json",
        r#"{"focal_slices": [{"file": "s0.png", "diopters": 0.6},
            {"file": "s1.png", "diopters": 1.2}, {"file": "s2.png", "diopters": 1.8}]}"#,
    );
    let r = quick(|| {
        run(bounded(LIMIT_MIB)
            .args(["decompose", "--focal-stack"])
            .arg(&stack)
            .arg("-o")
            .arg(d.path().join("o")))
    });
    assert_one_line_error(&r, 2, "--max-memory-gb");
    assert!(r.stderr.contains("16384×16384"), "{}", r.stderr);

    // A slice named in stack.json that is a directory is reported as one.
    std::fs::remove_file(stack.join("s1.png")).unwrap();
    std::fs::create_dir(stack.join("s1.png")).unwrap();
    let r = quick(|| {
        run(bin()
            .args(["decompose", "--focal-stack"])
            .arg(&stack)
            .arg("-o")
            .arg(d.path().join("o")))
    });
    assert_one_line_error(&r, 1, "which is a directory");
}

#[test]
fn an_exr_claiming_more_samples_than_its_file_holds_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("c.exr");
    let tiny = iterfx::raster::Image::from_planes(
        (0..3).map(|_| iterfx::raster::Plane::zeros(4, 4)).collect(),
    );
    iterfx::io::image::write_exr(&p, &tiny).unwrap();
    let mut b = std::fs::read(&p).unwrap();
    let key = b"dataWindow\0box2i\0";
    let at = b.windows(key.len()).position(|w| w == key).unwrap() + key.len() + 4;
    b[at + 8..at + 12].copy_from_slice(&16383i32.to_le_bytes());
    b[at + 12..at + 16].copy_from_slice(&16383i32.to_le_bytes());
    assert!(b.len() < 2048, "a small file: {} bytes", b.len());
    std::fs::write(&p, &b).unwrap();
    let r = quick(|| {
        run(bounded(LIMIT_MIB)
            .args(["focal-stack", "--rgbd"])
            .arg(&p)
            .arg(&p)
            .arg("-o")
            .arg(d.path().join("o")))
    });
    assert_one_line_error(&r, 1, "c.exr");
    assert!(r.stderr.contains("file can hold"), "{}", r.stderr);
}

#[test]
fn slice_counts_and_blur_sizes_have_limits() {
    let d = tempfile::tempdir().unwrap();
    for (args, needle) in [
        (
            &[
                "focal-stack",
                "--rgbd",
                "c.png",
                "d.png",
                "-o",
                "o",
                "--slices",
                "0.6:1.8:1000000",
            ][..],
            "limit of 1024",
        ),
        (
            &["decompose", "--focal-slices", "1000000000000"][..],
            "limit of 1024",
        ),
        (&["decompose", "--pupil-mm", "1e5"][..], "blur radius"),
    ] {
        let r = quick(|| run(bounded(LIMIT_MIB).current_dir(d.path()).args(args)));
        assert_one_line_error(&r, 2, needle);
    }
}

#[test]
fn negative_numbers_reach_the_parameter_checks() {
    let d = tempfile::tempdir().unwrap();
    let r = run(bin()
        .current_dir(d.path())
        .args(["upres", "--lambda-c", "-1"]));
    assert_one_line_error(&r, 2, "lambda_c must be positive (got -1)");
    let r = run(bin()
        .current_dir(d.path())
        .args(["decompose", "--displays", "-1,2"]));
    assert_one_line_error(&r, 2, "--displays");
    // Negative coordinates are values, not flags.
    let r = run(bin().current_dir(d.path()).args([
        "upres",
        "--walls",
        "-1,-1,-1,1,1,1",
        "--print-config",
    ]));
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(r.stdout.contains("-1.0"), "{}", r.stdout);
}

#[test]
fn one_input_file_over_several_frames_says_so() {
    let d = tempfile::tempdir().unwrap();
    let frame = crate::util::fixture("upres/double_drop/frame_0004.ply");
    let r = run(bin()
        .args(["upres", "-q", "--input"])
        .arg(&frame)
        .args(["--frames", "0-2", "--lambda-c", "0.03", "-o"])
        .arg(d.path().join("o")));
    assert_eq!(r.code, 0, "{}", r.stderr);
    let said = "has no {:04} placeholder: all 3 frames read the same input";
    assert!(r.stderr.contains(said), "{}", r.stderr);
    let rep = std::fs::read_to_string(d.path().join("o/report.json")).unwrap();
    assert!(rep.contains(said), "{rep}");
}

#[test]
fn an_empty_frame_in_a_sequence_is_a_warning_and_the_next_reseeds() {
    let d = tempfile::tempdir().unwrap();
    let src = crate::util::fixture("upres/double_drop");
    for (from, to) in [(4, 4), (5, 5), (5, 7)] {
        std::fs::copy(
            src.join(format!("frame_{from:04}.ply")),
            d.path().join(format!("f_{to:04}.ply")),
        )
        .unwrap();
    }
    crate::util::write(
        d.path(),
        "f_0006.ply",
        "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
    );
    let r = run(bin()
        .current_dir(d.path())
        .args(["upres", "-q", "--input", "f_{:04}.ply", "--frames", "4-7"])
        .args(["--lambda-c", "0.03", "-o", "o"]));
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(
        r.stderr.contains("frame 6") && r.stderr.contains("no particles"),
        "{}",
        r.stderr
    );
    let rep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.path().join("o/report.json")).unwrap())
            .unwrap();
    let warnings = rep["warnings"].to_string();
    assert!(
        warnings.contains("f_0006.ply has no particles"),
        "{warnings}"
    );
    let points = |f: usize| {
        rep["frames"][f]["stats"]["surface_points"]
            .as_u64()
            .unwrap()
    };
    assert_eq!(points(2), 0);
    assert!(
        points(3) > 1000,
        "frame 7 seeds a new surface: {}",
        points(3)
    );
    assert_eq!(rep["frames"][3]["stats"]["initialised"], true);
}

#[test]
fn a_checkpoint_that_cannot_be_written_names_the_frame() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("sm");
    std::fs::create_dir_all(out.join("checkpoint.bin")).unwrap();
    let scene =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/smoke-2d-obstacle.json");
    let r = run(bin()
        .args(["smoke", "-q", "--scene"])
        .arg(&scene)
        .args(["--frames", "1-1", "-o"])
        .arg(&out));
    assert_one_line_error(&r, 1, "checkpoint.bin");
    assert!(r.stderr.contains("frame 1:"), "{}", r.stderr);
}
