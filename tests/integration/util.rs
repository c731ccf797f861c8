//! Shared helpers: deterministic random numbers, fixture paths, running the binary.
#![allow(dead_code)]

use iterfx::math::SplitMix64;
use iterfx::raster::Plane;
use std::path::PathBuf;
use std::process::Command;

/// Random planes from the crate's seeded generator.
pub trait RandomPlane {
    /// A `w × h` plane of values uniform in [0, 1).
    fn plane(&mut self, w: usize, h: usize) -> Plane;
}

impl RandomPlane for SplitMix64 {
    fn plane(&mut self, w: usize, h: usize) -> Plane {
        let data = (0..w * h).map(|_| self.uniform()).collect();
        Plane {
            width: w,
            height: h,
            data,
        }
    }
}

pub fn fixture(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(rel)
}

pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_iterfx"))
}

pub struct Run {
    pub code: i32,
    pub stdout: String,
    pub stderr: String,
}

pub fn run(cmd: &mut Command) -> Run {
    let out = cmd.output().expect("binary runs");
    Run {
        code: out.status.code().unwrap_or(-1),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

/// Assert a failed run printed one error line naming `needle`, and did not panic.
pub fn assert_one_line_error(r: &Run, code: i32, needle: &str) {
    assert_eq!(r.code, code, "exit code; stderr: {}", r.stderr);
    assert!(!r.stderr.contains("panicked"), "panic: {}", r.stderr);
    let lines: Vec<&str> = r.stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "one error line expected, got: {:?}", lines);
    assert!(
        lines[0].contains(needle),
        "error {:?} should name {:?}",
        lines[0],
        needle
    );
}

/// Writes `text` to `dir/name` and returns the path.
pub fn write(dir: &std::path::Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// Asserts that `surface_NNNN.ply` and `displaced_NNNN.ply` of every frame in `frames` are
/// byte-identical in directories `a` and `b`.
pub fn assert_same_upres_outputs(
    a: &std::path::Path,
    b: &std::path::Path,
    frames: std::ops::RangeInclusive<i64>,
) {
    for f in frames {
        for kind in ["surface", "displaced"] {
            let name = format!("{kind}_{f:04}.ply");
            assert_eq!(
                std::fs::read(a.join(&name)).unwrap(),
                std::fs::read(b.join(&name)).unwrap(),
                "{name}"
            );
        }
    }
}
