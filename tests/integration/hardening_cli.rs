//! Inputs and flags that must not hang, panic or be silently ignored (issue 13): each is a
//! one-line error naming what is wrong, exit 1 (files) or 2 (flags), within a second.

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
