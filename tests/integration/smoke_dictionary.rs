//! The interaction dictionary of §3.5.4 saved and reused: the 3D [`Dictionary3`] and the 2D
//! [`Dictionary`] round-trip bit for bit and give the same models as direct computation,
//! files of other parameters or broken files are clear errors (never panics), and
//! `iterfx smoke --dictionary FILE` builds, then loads, with outputs byte-identical to a
//! run without it.

use crate::util::{bin, run, write};
use iterfx::geom::vec3::V3;
use iterfx::math::Real;
use iterfx::smoke::basis::analytic::Tiling;
use iterfx::smoke::model::cascade::CascadeParams;
use iterfx::smoke::model::dictionary_file::{self, Value};
use iterfx::smoke::model::interactions_2d::{Dictionary, Interactions};
use iterfx::smoke::model::interactions_3d::Dictionary3;
use iterfx::smoke::model::lattice_2d::{Lattice, LatticeSpec};
use iterfx::smoke::model::lattice_3d::{Lattice3, Lattice3Spec};
use iterfx::smoke::model::projection::GsParams;
use iterfx::smoke::model::reduced_3d::Model3;
use iterfx::smoke::model::{ForceSample, Model};
use std::fs;
use std::path::Path;

fn spec3(coarsest: u32, levels: u32, tiling: Tiling, offset: bool) -> Lattice3Spec {
    Lattice3Spec {
        hi: [1.0, 1.0, 1.0],
        coarsest,
        levels,
        tiling,
        offset,
        ..Lattice3Spec::default()
    }
}

fn bits(v: &[Real]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Projection, transport, cascade and velocity of two models on the same inputs, as bits.
fn dynamics(m: &dyn Model) -> Vec<u64> {
    let n = m.len();
    let samples: Vec<ForceSample> = (0..200)
        .map(|p| {
            let f = |a: Real| (p as Real * a).sin().abs();
            ForceSample {
                x: V3::new(f(0.618), f(0.377), f(0.913)),
                f: V3::new(0.1 * f(0.3), 1.0, -0.2 * f(0.7)),
                w: 0.01,
            }
        })
        .collect();
    let rhs = m.rhs(&samples);
    let mut c = vec![0.0; n];
    m.project(&rhs, &mut c, GsParams::default());
    let (moved, _) = m.transport(&c, 0.02).unwrap();
    let casc = m.cascade(&moved).unwrap();
    let mut out = bits(&c);
    out.extend(bits(&moved));
    out.extend(bits(&casc));
    for p in 0..20 {
        let x = V3::new(0.05 * p as Real, 0.5, 0.3 + 0.02 * p as Real);
        out.extend(bits(&m.velocity(&casc, x).0));
    }
    assert!(c.iter().any(|v| *v != 0.0), "the forcing moves something");
    out
}

fn saved3(d: &Dictionary3) -> Vec<u8> {
    let mut b = Vec::new();
    d.save(&mut b).unwrap();
    b
}

#[test]
fn smoke3_dictionary_round_trips_bit_identically_and_reproduces_the_model() {
    let spec = spec3(0, 2, Tiling::Quarter, true);
    let lat = Lattice3::new(spec.clone()).unwrap();
    let mut dict = Dictionary3::for_lattice(&lat);
    let computed = dict.fill(&lat).unwrap();
    assert_eq!(computed, dict.len());
    assert_eq!(dict.differences().collect::<Vec<_>>(), vec![-1, 0, 1]);
    let bytes = saved3(&dict);
    let back = Dictionary3::load(&mut bytes.as_slice(), &lat).unwrap();
    assert!(back == dict);
    assert_eq!(
        saved3(&back),
        bytes,
        "save ∘ load ∘ save is the identity on bytes"
    );
    // A model from the loaded dictionary computes nothing and is the fresh model, bit for bit.
    let fresh = Model3::new(spec.clone(), CascadeParams::default()).unwrap();
    let mut loaded = back.clone();
    let m = Model3::from_lattice(lat, CascadeParams::default(), &mut loaded).unwrap();
    assert_eq!(m.stencils().computed, 0);
    assert_eq!(fresh.stencils().entries(), m.stencils().entries());
    for i in (0..m.len()).step_by(17) {
        for j in (0..m.len()).step_by(5) {
            assert_eq!(m.gram(i, j).to_bits(), fresh.gram(i, j).to_bits());
            let (a, b) = (m.t_r(i, j), fresh.t_r(i, j));
            assert_eq!(bits(&a.0), bits(&b.0));
            assert_eq!(bits(&a.1), bits(&b.1));
        }
    }
    assert_eq!(dynamics(&m), dynamics(&fresh));
    // The dictionary is keyed by relative scale: the k = 1, 2 values serve the k = 2, 4
    // lattice through Table 3.2 (same model as direct computation at that scale), and a
    // third level adds only the new layer differences.
    let fine = spec3(1, 2, Tiling::Quarter, true);
    let mut reuse = back.clone();
    let m2 = Model3::from_lattice(
        Lattice3::new(fine.clone()).unwrap(),
        CascadeParams::default(),
        &mut reuse,
    )
    .unwrap();
    assert_eq!(m2.stencils().computed, 0);
    assert_eq!(
        dynamics(&m2),
        dynamics(&Model3::new(fine, CascadeParams::default()).unwrap())
    );
    let three = spec3(0, 3, Tiling::Quarter, true);
    let mut grow = back;
    let m3 = Model3::from_lattice(
        Lattice3::new(three.clone()).unwrap(),
        CascadeParams::default(),
        &mut grow,
    )
    .unwrap();
    assert!(m3.stencils().computed > 0 && m3.stencils().computed < grow.len());
    assert_eq!(grow.len(), dict.len() + m3.stencils().computed);
    assert_eq!(
        dynamics(&m3),
        dynamics(&Model3::new(three, CascadeParams::default()).unwrap())
    );
}

fn err3(bytes: &[u8], lat: &Lattice3) -> String {
    Dictionary3::load(&mut &bytes[..], lat)
        .expect_err("must be refused")
        .to_string()
}

#[test]
fn smoke3_dictionary_refuses_other_parameters_and_broken_files() {
    let lat = Lattice3::new(spec3(0, 2, Tiling::Quarter, true)).unwrap();
    let mut dict = Dictionary3::for_lattice(&lat);
    dict.fill(&lat).unwrap();
    let bytes = saved3(&dict);
    // Other φ, other offsets: the message names the parameter and both values.
    let half = Lattice3::new(spec3(0, 2, Tiling::Half, true)).unwrap();
    let e = err3(&bytes, &half);
    assert!(e.contains("phi = 0.25") && e.contains("phi = 0.5"), "{e}");
    let no_off = Lattice3::new(spec3(0, 2, Tiling::Quarter, false)).unwrap();
    let e = err3(&bytes, &no_off);
    assert!(
        e.contains("offset = true") && e.contains("offset = false"),
        "{e}"
    );
    // A 2D dictionary is not a 3D one.
    let mut d2 = Vec::new();
    Dictionary::new(32).save(&mut d2).unwrap();
    let e = err3(&d2, &lat);
    assert!(e.contains("2D") && e.contains("3D"), "{e}");
    // Truncated anywhere, a flipped byte, trailing bytes, garbage: errors, not panics.
    for cut in [
        0,
        7,
        19,
        30,
        200,
        bytes.len() / 2,
        bytes.len() - 9,
        bytes.len() - 1,
    ] {
        let e = err3(&bytes[..cut], &lat);
        assert!(
            e.contains("truncated") || e.contains("magic"),
            "cut {cut}: {e}"
        );
    }
    let mut flip = bytes.clone();
    flip[bytes.len() / 2] ^= 0x10;
    assert!(err3(&flip, &lat).contains("checksum"));
    let mut long = bytes.clone();
    long.push(0);
    assert!(err3(&long, &lat).contains("after the checksum"));
    assert!(err3(b"garbage garbage garbage garbage", &lat).contains("magic"));
    // Absurd lengths and counts are refused before allocating: a header claiming a
    // 2^40-byte payload, and a well-formed file claiming 2^60 positions.
    let mut huge = bytes[..20].to_vec();
    let np = u32::from_le_bytes([bytes[16], bytes[17], bytes[18], bytes[19]]) as usize;
    huge.extend_from_slice(&bytes[20..20 + 24 * np]);
    huge.extend_from_slice(&(1u64 << 40).to_le_bytes());
    assert!(err3(&huge, &lat).contains("payload of"));
    let mut payload = 1u32.to_le_bytes().to_vec();
    payload.extend_from_slice(&0i32.to_le_bytes());
    payload.extend_from_slice(&(1u64 << 60).to_le_bytes());
    let params = params_of(&bytes);
    let mut forged = Vec::new();
    dictionary_file::write(&mut forged, 3, &params, &payload).unwrap();
    assert!(err3(&forged, &lat).contains("positions"));
}

/// The parameters of a saved file (to forge a well-formed file with another payload).
fn params_of(bytes: &[u8]) -> dictionary_file::Params {
    let np = u32::from_le_bytes([bytes[16], bytes[17], bytes[18], bytes[19]]) as usize;
    (0..np)
        .map(|p| {
            let o = 20 + 24 * p;
            let end = bytes[o..o + 16].iter().position(|&b| b == 0).unwrap_or(16);
            let name: &'static str = Box::leak(
                String::from_utf8(bytes[o..o + end].to_vec())
                    .unwrap()
                    .into_boxed_str(),
            );
            (name, Value::Int(dictionary_file::u64_at(bytes, o + 16)))
        })
        .collect()
}

#[test]
fn smoke2_dictionary_file_round_trips_and_refuses_other_cells_and_broken_files() {
    let lat = Lattice::new(LatticeSpec {
        lo: [0.0, 0.0],
        hi: [1.0, 1.0],
        levels: 2,
        cells: 8,
        ..LatticeSpec::default()
    })
    .unwrap();
    let mut dict = Dictionary::new(8);
    let inter = Interactions::build(&lat, &mut dict).unwrap();
    let mut bytes = Vec::new();
    dict.save(&mut bytes).unwrap();
    let mut back = Dictionary::load(&mut bytes.as_slice(), 8).unwrap();
    assert!(back.entries().zip(dict.entries()).all(|(a, b)| a.0 == b.0
        && a.1.gram.to_bits() == b.1.gram.to_bits()
        && bits(&a.1.t) == bits(&b.1.t)
        && a.1.r.to_bits() == b.1.r.to_bits()));
    let again = Interactions::build(&lat, &mut back).unwrap();
    assert_eq!(back.misses, 0);
    assert!(again.rows == inter.rows);
    let e = Dictionary::load(&mut bytes.as_slice(), 32)
        .unwrap_err()
        .to_string();
    assert!(e.contains("cells = 8") && e.contains("cells = 32"), "{e}");
    for cut in [5, 40, bytes.len() - 3] {
        assert!(Dictionary::load(&mut &bytes[..cut], 8).is_err());
    }
    let mut flip = bytes.clone();
    flip[bytes.len() - 20] ^= 1;
    assert!(Dictionary::load(&mut flip.as_slice(), 8)
        .unwrap_err()
        .to_string()
        .contains("checksum"));
    // A well-formed file claiming 2^60 entries.
    let mut forged = Vec::new();
    dictionary_file::write(
        &mut forged,
        2,
        &Dictionary::file_params(8),
        &(1u64 << 60).to_le_bytes(),
    )
    .unwrap();
    let e = Dictionary::load(&mut forged.as_slice(), 8)
        .unwrap_err()
        .to_string();
    assert!(e.contains("entries"), "{e}");
}

/// Runs the scene into `out` (with `extra` flags); returns stderr.
fn sim(scene: &Path, out: &Path, extra: &[&str]) -> String {
    let r = run(bin()
        .args(["smoke", "--scene"])
        .arg(scene)
        .arg("--output")
        .arg(out)
        .args(extra));
    assert_eq!(r.code, 0, "{}", r.stderr);
    r.stderr
}

fn same_outputs(a: &Path, b: &Path, files: &[&str]) {
    for f in files {
        assert_eq!(
            fs::read(a.join(f)).unwrap(),
            fs::read(b.join(f)).unwrap(),
            "{f} differs"
        );
    }
}

#[test]
fn smoke_cli_dictionary_builds_then_loads_with_identical_outputs_2d_and_3d() {
    let d = tempfile::tempdir().unwrap();
    let s2 = write(
        d.path(),
        "tiny2.json",
        r#"{"dimension": 2, "domain": {"min": [0, 0], "max": [1, 1]}, "frames": 3,
            "layers": {"levels": 2}, "coverage": {"strategy": "regular"},
            "sources": [{"shape": "sphere", "center": [0.5, 0.3], "radius": 0.1, "rate": 200}]}"#,
    );
    let s3 = write(
        d.path(),
        "tiny3.json",
        r#"{"dimension": 3, "domain": {"min": [0, 0, 0], "max": [1, 1, 1]}, "frames": 2,
            "substeps": 1, "coverage": {"strategy": "regular"},
            "sources": [{"shape": "sphere", "center": [0.5, 0.3, 0.5], "radius": 0.1, "rate": 600}]}"#,
    );
    let files = ["particles_0001.ply", "particles_0002.ply", "checkpoint.bin"];
    for (dim, s) in [(2, &s2), (3, &s3)] {
        let dict = d.path().join(format!("dict{dim}.bin"));
        let plain = d.path().join(format!("plain{dim}"));
        sim(s, &plain, &["-q"]);
        let first = d.path().join(format!("first{dim}"));
        let e = sim(s, &first, &["--dictionary", dict.to_str().unwrap()]);
        assert!(e.contains("not found") && e.contains("wrote"), "{e}");
        let written = fs::read(&dict).unwrap();
        assert_eq!(&written[..8], b"IFXIDICT");
        let second = d.path().join(format!("second{dim}"));
        let e = sim(
            s,
            &second,
            &["--dictionary", dict.to_str().unwrap(), "--threads", "1"],
        );
        assert!(e.contains("dictionary: loaded"), "{e}");
        assert_eq!(
            fs::read(&dict).unwrap(),
            written,
            "a loaded file is not rewritten"
        );
        same_outputs(&plain, &first, &files);
        same_outputs(&plain, &second, &files);
    }
    // A 3D scene with another φ refuses the φ = 1/4 file, naming the file and the
    // parameter, and leaves the file alone; so does a 2D scene given the 3D file.
    let dict3 = d.path().join("dict3.bin");
    let before = fs::read(&dict3).unwrap();
    let refused = |scene: &Path, extra: &[&str], needle: &str| {
        let r = run(bin()
            .args(["smoke", "-q", "--scene"])
            .arg(scene)
            .arg("--output")
            .arg(d.path().join("refused"))
            .arg("--dictionary")
            .arg(&dict3)
            .args(extra));
        crate::util::assert_one_line_error(&r, 2, needle);
        assert!(r.stderr.contains("dict3.bin"), "{}", r.stderr);
        assert!(r.stderr.contains("delete the file"), "{}", r.stderr);
        assert_eq!(fs::read(&dict3).unwrap(), before);
    };
    refused(&s3, &["--set", "phi=0.5"], "phi = 0.25");
    refused(&s2, &[], "3D");
    // A truncated file is refused the same way.
    fs::write(&dict3, &before[..before.len() / 3]).unwrap();
    let r = run(bin()
        .args(["smoke", "-q", "--scene"])
        .arg(&s3)
        .arg("--output")
        .arg(d.path().join("refused"))
        .arg("--dictionary")
        .arg(&dict3));
    crate::util::assert_one_line_error(&r, 2, "truncated");
}
