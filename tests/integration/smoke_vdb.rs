//! `iterfx smoke --vdb` and `iterfx::io::vdb` read back by OpenVDB itself: Debian's
//! python3-openvdb (OpenVDB 10.0.1, module `pyopenvdb`) loads the files and prints what it
//! sees as JSON (grid names, types, classes, transforms, active voxels and their values),
//! and the tests compare that with a hand-built grid, with the density splat recomputed
//! here from the particle PLY of the same run, and with the `--velocity-grid` VTK samples
//! at coinciding points.
//!
//! A test that needs OpenVDB first looks for a `python3` (on PATH, then /usr/bin/python3)
//! that can `import pyopenvdb`. If there is none, it prints `skipping: REASON` and passes,
//! unless ITERFX_REQUIRE_OPENVDB=1 (CI, where .ci/run installs python3-openvdb), where it
//! fails with the reason. The bad-flag test needs no OpenVDB.

use crate::util::{assert_one_line_error, bin, run, write};
use iterfx::io::vdb::{write_vdb, Grid, GridClass, Transform, Values};
use iterfx::math::SplitMix64;
use serde_json::Value;
use std::collections::BTreeMap;
use std::fs;
use std::path::Path;
use std::process::Command;

/// Reads every grid of the file argv[1] with OpenVDB and prints JSON: file metadata, and per
/// grid its name, Python type, class, background, activeVoxelCount, voxel size, the world
/// positions of a few index points, its metadata and every active voxel with its value
/// (refusing tiles: the writer makes none).
const DUMP: &str = r#"
import json, sys
import pyopenvdb as vdb
grids, meta = vdb.readAll(sys.argv[1])
def plain(v):
    return list(v) if isinstance(v, tuple) else v
out = {"file_metadata": {k: plain(v) for k, v in meta.items()}, "grids": []}
for g in grids:
    voxels = []
    for it in g.citerOnValues():
        if it["count"] != 1 or it["depth"] != 3:
            raise SystemExit("an active tile: %r" % (it,))
        v = plain(it["value"])
        voxels.append([list(it["min"]), v if isinstance(v, list) else [v]])
    t = g.transform
    points = [(0, 0, 0), (1, 2, 3), (-5, 7, 100)]
    out["grids"].append({
        "name": g.name, "type": type(g).__name__, "class": g.gridClass,
        "background": plain(g.background), "active": g.activeVoxelCount(),
        "voxel_size": list(t.voxelSize()),
        "index_to_world": [[list(p), list(t.indexToWorld(p))] for p in points],
        "metadata": {k: plain(v) for k, v in g.metadata.items()},
        "voxels": voxels,
    })
json.dump(out, sys.stdout)
"#;

/// A python3 that can import pyopenvdb.
fn openvdb_python() -> Option<&'static str> {
    ["python3", "/usr/bin/python3"].into_iter().find(|p| {
        Command::new(p)
            .args(["-c", "import pyopenvdb"])
            .output()
            .is_ok_and(|o| o.status.success())
    })
}

/// The interpreter for this test, or `None` (after `skipping: …`) when there is none and
/// none is required.
fn openvdb() -> Option<&'static str> {
    let p = openvdb_python();
    if p.is_none() {
        let why = "no python3 that can import pyopenvdb (Debian: apt-get install python3-openvdb)";
        if std::env::var("ITERFX_REQUIRE_OPENVDB").as_deref() == Ok("1") {
            panic!("ITERFX_REQUIRE_OPENVDB=1 but {why}");
        }
        eprintln!("skipping: {why}");
    }
    p
}

/// What OpenVDB reads from `path` (see [`DUMP`]).
fn dump(python: &str, path: &Path) -> Value {
    let out = Command::new(python)
        .args(["-c", DUMP])
        .arg(path)
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "OpenVDB could not read {}: {}",
        path.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON from the dump script")
}

/// A grid's active voxels as read: index → components. The values are float32 in the
/// file: Python prints the exact double, and rounding what serde_json parses (within an
/// ulp of a double) back to float32 recovers the stored bits.
fn voxels(g: &Value) -> BTreeMap<[i32; 3], Vec<f32>> {
    g["voxels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            let c = &e[0];
            let ijk = [0, 1, 2].map(|a| c[a].as_i64().unwrap() as i32);
            let v = e[1]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap() as f32);
            (ijk, v.collect())
        })
        .collect()
}

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// Checks the grid's transform as OpenVDB applies it: voxel size `h` on every axis and
/// index (i, j, k) at origin + h·(i, j, k).
fn assert_transform(g: &Value, h: f64, origin: [f64; 3]) {
    assert_eq!(f64s(&g["voxel_size"]), [h; 3], "{}", g["name"]);
    for e in g["index_to_world"].as_array().unwrap() {
        let ijk = f64s(&e[0]);
        let w = f64s(&e[1]);
        for a in 0..3 {
            let want = origin[a] + h * ijk[a];
            assert!(
                (w[a] - want).abs() < 1e-12,
                "{}: {ijk:?} → {w:?}",
                g["name"]
            );
        }
    }
}

#[test]
fn openvdb_reads_a_hand_built_grid_pair_value_by_value() {
    let Some(py) = openvdb() else { return };
    let d = tempfile::tempdir().unwrap();
    // A few named voxels (negative coordinates, several root children) plus a random
    // cluster filling many leaves, with known values.
    let mut map: BTreeMap<[i32; 3], (f32, [f32; 3])> = BTreeMap::new();
    for (c, v) in [
        ([0, 0, 0], 0.5),
        ([7, 7, 7], 1.0),
        ([-1, -1, -1], 2.25),
        ([4096, -4097, 12], 3.0),
        ([100, 200, -300], 0.0),
    ] {
        map.insert(c, (v, [v, -v, 2.0 * v]));
    }
    let mut rng = SplitMix64::new(11);
    while map.len() < 1500 {
        let c = [0, 1, 2].map(|_| (rng.uniform() * 40.0) as i32 - 20);
        let v = rng.uniform() as f32;
        map.insert(c, (v, [v, (rng.uniform() - 0.5) as f32, -v]));
    }
    let coords: Vec<[i32; 3]> = map.keys().copied().collect();
    let density: Vec<f32> = map.values().map(|v| v.0).collect();
    let vel: Vec<[f32; 3]> = map.values().map(|v| v.1).collect();
    let transform = Transform {
        voxel_size: 0.375,
        origin: [-1.5, 0.25, 10.0],
    };
    let grids = [
        Grid {
            name: "density",
            class: GridClass::FogVolume,
            transform,
            coords: &coords,
            values: Values::Float(&density),
        },
        Grid {
            name: "v",
            class: GridClass::Unknown,
            transform,
            coords: &coords,
            values: Values::Vec3(&vel),
        },
    ];
    let path = d.path().join("hand.vdb");
    write_vdb(&path, &grids, "iterfx hand-built test").unwrap();
    let r = dump(py, &path);
    assert_eq!(r["file_metadata"]["creator"], "iterfx hand-built test");
    let g = r["grids"].as_array().unwrap();
    assert_eq!(g.len(), 2);
    for (g, name, ty, class) in [
        (&g[0], "density", "FloatGrid", "fog volume"),
        (&g[1], "v", "Vec3SGrid", "unknown"),
    ] {
        assert_eq!(g["name"], name);
        assert_eq!(g["type"], ty);
        assert_eq!(g["class"], class);
        assert_eq!(g["active"], map.len() as u64);
        assert_eq!(g["metadata"]["file_voxel_count"], map.len() as u64);
        assert_transform(g, 0.375, [-1.5, 0.25, 10.0]);
    }
    assert_eq!(g[0]["background"], 0.0);
    assert_eq!(f64s(&g[1]["background"]), [0.0; 3]);
    let (dv, vv) = (voxels(&g[0]), voxels(&g[1]));
    assert_eq!(dv.len(), map.len());
    assert_eq!(vv.len(), map.len());
    for (c, (den, v)) in &map {
        // float32 → Python float is exact.
        assert_eq!(dv[c], [*den], "density at {c:?}");
        assert_eq!(vv[c], v, "v at {c:?}");
    }
}

/// The particles of a PLY written by `iterfx smoke`, through the project's reader.
fn ply_positions(path: &Path) -> Vec<[f64; 3]> {
    iterfx::io::particles::read_particles(path)
        .unwrap()
        .positions
}

/// Cloud-in-cell splat (the docs/smoke.md definition, written again here): voxel centres
/// at `origin + h·ijk`, trilinear weights, z ignored when `dim` is 2.
fn splat(pos: &[[f64; 3]], origin: [f64; 3], h: f64, dim: usize) -> BTreeMap<[i32; 3], f64> {
    let mut m = BTreeMap::new();
    for x in pos {
        let u: Vec<f64> = (0..dim).map(|a| (x[a] - origin[a]) / h).collect();
        for corner in 0..(1 << dim) {
            let mut ijk = [0i32; 3];
            let mut w = 1.0;
            for a in 0..dim {
                let (i0, f) = (u[a].floor(), u[a] - u[a].floor());
                let hi = corner >> a & 1 == 1;
                ijk[a] = i0 as i32 + hi as i32;
                w *= if hi { f } else { 1.0 - f };
            }
            if w > 0.0 {
                *m.entry(ijk).or_insert(0.0) += w;
            }
        }
    }
    m
}

/// The `VECTORS velocity float` samples of a binary legacy VTK file and its dimensions.
fn vtk_velocity(path: &Path) -> ([usize; 3], Vec<[f32; 3]>) {
    let b = fs::read(path).unwrap();
    let key = b"VECTORS velocity float\n";
    let at = b.windows(key.len()).position(|w| w == key).unwrap() + key.len();
    let head = std::str::from_utf8(&b[..at]).unwrap();
    let dims: Vec<usize> = head
        .lines()
        .find_map(|l| l.strip_prefix("DIMENSIONS "))
        .unwrap()
        .split(' ')
        .map(|s| s.parse().unwrap())
        .collect();
    let n = dims[0] * dims[1] * dims[2];
    let vals = b[at..at + 12 * n]
        .chunks_exact(12)
        .map(|r| [0, 1, 2].map(|a| f32::from_be_bytes(r[4 * a..4 * a + 4].try_into().unwrap())))
        .collect();
    ([dims[0], dims[1], dims[2]], vals)
}

fn report(out: &Path) -> Value {
    serde_json::from_slice(&fs::read(out.join("report.json")).unwrap()).unwrap()
}

#[test]
fn smoke_vdb_density_and_velocity_match_the_particles_and_the_velocity_grid() {
    let Some(py) = openvdb() else { return };
    let d = tempfile::tempdir().unwrap();
    let scene = write(
        d.path(),
        "plume3.json",
        r#"{"dimension": 3, "domain": {"min": [0, 0, 0], "max": [1, 1, 1]}, "frames": 2,
            "substeps": 1, "coverage": {"strategy": "regular"},
            "sources": [{"shape": "sphere", "center": [0.5, 0.3, 0.5], "radius": 0.15, "rate": 9000}]}"#,
    );
    let out = d.path().join("out");
    // Voxel centres (i + ½)·0.125 = (2i + 1)/16 are points of the 16-per-unit velocity grid.
    let r = run(bin()
        .args(["smoke", "-q", "--scene"])
        .arg(&scene)
        .arg("--output")
        .arg(&out)
        .args(["--vdb", "0.125", "--velocity-grid", "16"]));
    assert_eq!(r.code, 0, "{}", r.stderr);
    let rep = report(&out);
    for frame in [1usize, 2] {
        let g = dump(py, &out.join(format!("volume_{frame:04}.vdb")));
        let creator = g["file_metadata"]["creator"].as_str().unwrap();
        assert!(
            creator.contains(&format!("smoke frame {frame} ")),
            "{creator}"
        );
        let grids = g["grids"].as_array().unwrap();
        assert_eq!(grids.len(), 2);
        let (den, vel) = (&grids[0], &grids[1]);
        assert_eq!(
            (&den["name"], &den["type"], &den["class"]),
            (&"density".into(), &"FloatGrid".into(), &"fog volume".into())
        );
        assert_eq!(
            (&vel["name"], &vel["type"]),
            (&"v".into(), &"Vec3SGrid".into())
        );
        for g in [den, vel] {
            assert_transform(g, 0.125, [0.0625; 3]);
        }

        // Active voxels and densities: the splat of this frame's PLY particles.
        let pos = ply_positions(&out.join(format!("particles_{frame:04}.ply")));
        assert!(pos.len() > 300, "{} particles", pos.len());
        let want = splat(&pos, [0.0625; 3], 0.125, 3);
        let entry = &rep["frames"][frame - 1]["vdb"];
        assert_eq!(
            entry["active_voxels"].as_u64().unwrap() as usize,
            want.len()
        );
        assert_eq!(den["active"].as_u64().unwrap() as usize, want.len());
        assert_eq!(vel["active"].as_u64().unwrap() as usize, want.len());
        let got = voxels(den);
        assert_eq!(
            got.keys().collect::<Vec<_>>(),
            want.keys().collect::<Vec<_>>()
        );
        let mut total = 0.0;
        for (c, w) in &want {
            // Positions are float32 in the PLY: weights agree to ~1e-6 per particle.
            assert!(
                (got[c][0] as f64 - w).abs() < 1e-5 * (1.0 + w),
                "{c:?}: {} vs {w}",
                got[c][0]
            );
            total += got[c][0] as f64;
        }
        assert!((total - pos.len() as f64).abs() < 1e-3, "Σ density {total}");

        // Velocity: where a voxel centre is a velocity-grid point, the same model sample.
        let ([nx, ny, nz], samples) = vtk_velocity(&out.join(format!("velocity_{frame:04}.vtk")));
        assert_eq!([nx, ny, nz], [17; 3]);
        let v = voxels(vel);
        assert_eq!(v.len(), want.len());
        let mut compared = 0;
        let mut nonzero = 0;
        for (c, u) in &v {
            let p = c.map(|i| 2 * i as i64 + 1);
            if p.iter().all(|&q| (0..17).contains(&q)) {
                let s = samples[(p[0] + 17 * (p[1] + 17 * p[2])) as usize];
                assert_eq!(u.as_slice(), s, "v at voxel {c:?} (grid point {p:?})");
                compared += 1;
                nonzero += (s != [0.0; 3]) as usize;
            }
        }
        assert!(
            compared > 50 && nonzero == compared,
            "{compared} compared, {nonzero} non-zero"
        );
    }
}

#[test]
fn smoke_vdb_of_a_2d_scene_is_a_one_voxel_slab_at_the_default_voxel_size() {
    let Some(py) = openvdb() else { return };
    let d = tempfile::tempdir().unwrap();
    let scene = write(
        d.path(),
        "plume2.json",
        r#"{"dimension": 2, "domain": {"min": [-1, 0], "max": [1, 2]}, "frames": 2,
            "layers": {"levels": 2}, "phi": 0.25,
            "sources": [{"shape": "sphere", "center": [0.0, 0.4], "radius": 0.2, "rate": 2000}]}"#,
    );
    let out = d.path().join("out");
    let r = run(bin()
        .args(["smoke", "-q", "--scene"])
        .arg(&scene)
        .arg("--output")
        .arg(&out)
        .arg("--vdb"));
    assert_eq!(r.code, 0, "{}", r.stderr);
    // Finest layer k = 2, spacing φ/k = 0.125: voxels of 0.0625, centre of (0, 0, 0) at
    // (−1 + h/2, h/2, 0).
    let h = 0.0625;
    let g = dump(py, &out.join("volume_0002.vdb"));
    let den = &g["grids"][0];
    assert_transform(den, h, [-1.0 + h / 2.0, h / 2.0, 0.0]);
    let pos = ply_positions(&out.join("particles_0002.ply"));
    assert!(pos.len() > 100, "{} particles", pos.len());
    let want = splat(&pos, [-1.0 + h / 2.0, h / 2.0, 0.0], h, 2);
    let got = voxels(den);
    assert!(got.keys().all(|c| c[2] == 0), "one voxel thick");
    assert_eq!(
        got.keys().collect::<Vec<_>>(),
        want.keys().collect::<Vec<_>>()
    );
    for (c, w) in &want {
        assert!((got[c][0] as f64 - w).abs() < 1e-5 * (1.0 + w), "{c:?}");
    }
    let v = voxels(&g["grids"][1]);
    assert_eq!(v.len(), want.len());
    assert!(v.values().all(|u| u[2] == 0.0), "2D velocity has no z");
    assert_eq!(report(&out)["frames"][1]["vdb"]["voxel_size"], h);
}

#[test]
fn bad_vdb_voxel_sizes_are_one_line_usage_errors_without_output() {
    let d = tempfile::tempdir().unwrap();
    let scene = write(d.path(), "s.json", r#"{"frames": 2}"#);
    for (val, needle) in [
        (
            "0",
            "--vdb: the voxel size must be positive and finite, got 0",
        ),
        ("-1", "got -1"),
        ("nan", "got NaN"),
        ("inf", "got inf"),
        // The plume's 1 × 2 × 1 domain at 1e-4: ≈ 2e12 voxels.
        ("0.0001", "use a larger VOXEL"),
    ] {
        let out = d.path().join("out");
        let r = run(bin()
            .args(["smoke", "--scene"])
            .arg(&scene)
            .args(["--vdb", val, "--output"])
            .arg(&out));
        assert_one_line_error(&r, 2, needle);
        assert!(r.stderr.contains("--vdb"), "{}", r.stderr);
        assert!(!out.exists(), "--vdb {val}: no output");
    }
}
