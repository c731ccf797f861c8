//! Every file parser of iterfx as one function from the bytes of a file to a checked
//! outcome, shared by the seeded mutation tests (`tests/integration/mutation.rs`) and the
//! cargo-fuzz targets (`fuzz/fuzz_targets/*.rs` include this file by path).
//!
//! A target runs its parser the way iterfx runs it (through a byte entry point where the
//! parser has one, else through a file in a scratch directory) and checks the contract of
//! `docs/fuzzing.md`: an input is either accepted or refused with an error whose message is
//! one line naming the file. A panic is left to propagate (the callers catch it); a broken
//! contract is returned as [`Violation`]. Allocation and time bounds are the callers' (the
//! counting allocator of the mutation tests, libFuzzer's `-malloc_limit_mb` / `-timeout`).
//!
//! Formats with checksums (PNG chunk CRCs, checkpoints, interaction dictionaries) are also
//! run with the checksums recomputed after mutation ([`Target::variants`]), so that mutated
//! inputs reach the code behind the checksum test instead of all stopping at it.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use iterfx::io::checkpoint::Checkpoint;
use iterfx::io::IoError;

/// How one input ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    /// The parser accepted the input.
    Accepted,
    /// The parser refused it with this (contract-abiding) message.
    Refused(String),
}

/// A broken contract: what was wrong, with the message that broke it.
#[derive(Clone, Debug, PartialEq)]
pub struct Violation(pub String);

pub type Checked = Result<Outcome, Violation>;

/// Recomputes a format's checksums in a (mutated) file.
pub type FixChecksums = fn(&[u8]) -> Vec<u8>;

/// One parser under test.
pub struct Target {
    /// Name of the cargo-fuzz target and of the corpus directory `fuzz/corpus/<name>/`.
    pub name: &'static str,
    /// Runs one input (already a variant, see [`Target::variants`]).
    pub run: fn(&Scratch, &[u8]) -> Checked,
    /// Recomputes the checksums of a format that has them (None: the input is run as is).
    pub fix_checksums: Option<FixChecksums>,
    /// A text format, where mutations also edit the numbers.
    pub text: bool,
}

impl Target {
    /// The inputs to run for `data`: the bytes as they are and, for formats with
    /// checksums, the bytes with the checksums recomputed (when that changes anything).
    pub fn variants<'a>(&self, data: &'a [u8]) -> Vec<std::borrow::Cow<'a, [u8]>> {
        let mut v = vec![std::borrow::Cow::Borrowed(data)];
        if let Some(fix) = self.fix_checksums {
            let fixed = fix(data);
            if fixed != data {
                v.push(std::borrow::Cow::Owned(fixed));
            }
        }
        v
    }

    /// Runs every variant of `data`; the first broken contract, else the last outcome.
    pub fn check(&self, scratch: &Scratch, data: &[u8]) -> Checked {
        let mut last = Outcome::Accepted;
        for input in self.variants(data) {
            last = (self.run)(scratch, &input)?;
        }
        Ok(last)
    }
}

/// Every target, in the order of `docs/fuzzing.md`.
pub const TARGETS: &[Target] = &[
    Target {
        name: "ply_particles",
        run: ply_particles,
        fix_checksums: None,
        text: false,
    },
    Target {
        name: "vtk_particles",
        run: vtk_particles,
        fix_checksums: None,
        text: false,
    },
    Target {
        name: "vtu_particles",
        run: vtu_particles,
        fix_checksums: None,
        text: false,
    },
    Target {
        name: "bgeo_particles",
        run: bgeo_particles,
        fix_checksums: None,
        text: false,
    },
    Target {
        name: "xyz_particles",
        run: xyz_particles,
        fix_checksums: None,
        text: true,
    },
    Target {
        name: "png_image",
        run: png_image,
        fix_checksums: Some(fix_png_crcs),
        text: false,
    },
    Target {
        name: "exr_image",
        run: exr_image,
        fix_checksums: None,
        text: false,
    },
    Target {
        name: "depth",
        run: depth,
        fix_checksums: Some(fix_png_crcs),
        text: false,
    },
    Target {
        name: "stack_json",
        run: stack_json,
        fix_checksums: None,
        text: true,
    },
    Target {
        name: "smoke_scene",
        run: smoke_scene,
        fix_checksums: None,
        text: true,
    },
    Target {
        name: "config",
        run: config,
        fix_checksums: None,
        text: true,
    },
    Target {
        name: "gaze_track",
        run: gaze_track,
        fix_checksums: None,
        text: true,
    },
    Target {
        name: "dictionary",
        run: dictionary,
        fix_checksums: Some(fix_trailing_fnv),
        text: false,
    },
    Target {
        name: "checkpoint",
        run: checkpoint,
        fix_checksums: Some(fix_trailing_fnv),
        text: false,
    },
    Target {
        name: "obj_mesh",
        run: obj_mesh,
        fix_checksums: None,
        text: true,
    },
    Target {
        name: "ply_mesh",
        run: ply_mesh,
        fix_checksums: None,
        text: false,
    },
];

/// The target called `name`.
pub fn target(name: &str) -> &'static Target {
    TARGETS
        .iter()
        .find(|t| t.name == name)
        .unwrap_or_else(|| panic!("no parser target {name}"))
}

/// For the cargo-fuzz targets: runs `data` through target `name` and panics on a broken
/// contract (libFuzzer reports panics, allocations over `-malloc_limit_mb` and timeouts).
///
/// libfuzzer-sys aborts on every panic, also one that iterfx catches and turns into an
/// error (a dependency's decoder panicking inside `no_panic`): by default those are
/// reported as crashes too. With `ITERFX_FUZZ_CAUGHT_PANICS=log` they are only printed,
/// and a panic that reaches the target (iterfx's own) still aborts.
pub fn fuzz(name: &str, data: &[u8]) {
    thread_local! {
        static SCRATCH: Scratch = Scratch::new();
    }
    static HOOK: std::sync::Once = std::sync::Once::new();
    HOOK.call_once(|| {
        if std::env::var("ITERFX_FUZZ_CAUGHT_PANICS").is_ok_and(|v| v == "log") {
            std::panic::set_hook(Box::new(|info| eprintln!("caught panic: {info}")));
        }
    });
    SCRATCH.with(|s| {
        if let Err(Violation(v)) = target(name).check(s, data) {
            panic!("{name}: {v}");
        }
    });
}

/// A directory for the parsers that only read files (removed on drop).
pub struct Scratch {
    pub dir: PathBuf,
}

impl Scratch {
    pub fn new() -> Scratch {
        use std::sync::atomic::{AtomicUsize, Ordering};
        static NEXT: AtomicUsize = AtomicUsize::new(0);
        let dir = std::env::temp_dir().join(format!(
            "iterfx-parsers-{}-{}",
            std::process::id(),
            NEXT.fetch_add(1, Ordering::Relaxed)
        ));
        std::fs::create_dir_all(&dir).expect("scratch directory");
        Scratch { dir }
    }

    /// Writes `data` to `name` in the scratch directory.
    pub fn file(&self, name: &str, data: &[u8]) -> PathBuf {
        let p = self.dir.join(name);
        std::fs::write(&p, data).expect("scratch file");
        p
    }
}

impl Default for Scratch {
    fn default() -> Self {
        Scratch::new()
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

// ---------------------------------------------------------------------------------------
// The contract

/// A message that must be one line (no line break of any kind).
fn one_line(msg: &str) -> Result<(), Violation> {
    if msg.contains([
        '\n', '\r', '\u{0b}', '\u{0c}', '\u{85}', '\u{2028}', '\u{2029}',
    ]) {
        return Err(Violation(format!("error is not one line: {msg:?}")));
    }
    if msg.trim().is_empty() {
        return Err(Violation("error message is empty".into()));
    }
    Ok(())
}

/// A refusal whose message must be one line starting with `file` (`"FILE: …"`).
fn refused_naming(msg: String, file: &str) -> Checked {
    one_line(&msg)?;
    if !msg.starts_with(&format!("{file}: ")) {
        return Err(Violation(format!(
            "error does not start with the file {file:?}: {msg:?}"
        )));
    }
    Ok(Outcome::Refused(msg))
}

/// An [`IoError`] refusal: one line starting with `path`, and `path()` is `path`.
fn io_refused(e: IoError, path: &Path) -> Checked {
    if e.path() != path {
        return Err(Violation(format!(
            "error names {} instead of {}: {e}",
            e.path().display(),
            path.display()
        )));
    }
    refused_naming(e.to_string(), &path.display().to_string())
}

fn io_checked<T>(r: Result<T, IoError>, path: &Path) -> Checked {
    match r {
        Ok(_) => Ok(Outcome::Accepted),
        Err(e) => io_refused(e, path),
    }
}

/// A message of a refusal the caller prefixes with the file (one line, not empty).
fn refused_unprefixed(msg: String) -> Checked {
    one_line(&msg)?;
    Ok(Outcome::Refused(msg))
}

/// An anyhow error from the CLI layer: the whole chain (as `{:#}` prints it, before the
/// CLI's own newline replacement) must be one line starting with `file`.
fn chain_refused(e: &anyhow::Error, file: &str) -> Checked {
    refused_naming(format!("{e:#}"), file)
}

// ---------------------------------------------------------------------------------------
// Particle frames: io::particles::parse_particles, by extension

fn particles(path: &Path, data: &[u8]) -> Checked {
    let r = iterfx::io::particles::parse_particles(path, data);
    if let Ok(f) = &r {
        // An accepted frame is consistent and finite (what read_particles promises).
        let n = f.positions.len();
        let finite = |p: &[f64; 3]| p.iter().all(|c| c.is_finite());
        if f.velocities.as_ref().is_some_and(|v| v.len() != n)
            || f.ids.as_ref().is_some_and(|v| v.len() != n)
            || !f.positions.iter().all(finite)
            || !f.velocities.iter().flatten().all(finite)
        {
            return Err(Violation(format!(
                "accepted an inconsistent or non-finite frame ({n} positions)"
            )));
        }
    }
    io_checked(r, path)
}

fn ply_particles(_: &Scratch, data: &[u8]) -> Checked {
    particles(Path::new("fuzz/frame_0001.ply"), data)
}

fn vtk_particles(_: &Scratch, data: &[u8]) -> Checked {
    particles(Path::new("fuzz/frame_0001.vtk"), data)
}

fn vtu_particles(_: &Scratch, data: &[u8]) -> Checked {
    particles(Path::new("fuzz/frame_0001.vtu"), data)
}

fn bgeo_particles(_: &Scratch, data: &[u8]) -> Checked {
    particles(Path::new("fuzz/frame_0001.bgeo"), data)
}

fn xyz_particles(_: &Scratch, data: &[u8]) -> Checked {
    particles(Path::new("fuzz/frame_0001.xyz"), data)
}

// ---------------------------------------------------------------------------------------
// Images and depth maps: io::image::read_image_with_format, io::stack::read_depth (files)

fn image(scratch: &Scratch, name: &str, data: &[u8]) -> Checked {
    let path = scratch.file(name, data);
    let r = iterfx::io::image::read_image_with_format(&path);
    if let Ok((img, fmt)) = &r {
        let n = img.width * img.height;
        if n == 0
            || !matches!(img.channels.len(), 1 | 3)
            || img.channels.iter().any(|c| c.data.len() != n)
            || (!fmt.float
                && img
                    .channels
                    .iter()
                    .flat_map(|c| &c.data)
                    .any(|v| !(0.0..=1.0).contains(v)))
        {
            return Err(Violation(format!(
                "accepted an inconsistent image ({}×{}, {} channels, {fmt})",
                img.width,
                img.height,
                img.channels.len()
            )));
        }
    }
    io_checked(r, &path)
}

fn png_image(scratch: &Scratch, data: &[u8]) -> Checked {
    image(scratch, "slice_00.png", data)
}

fn exr_image(scratch: &Scratch, data: &[u8]) -> Checked {
    image(scratch, "slice_00.exr", data)
}

/// A depth map (PNG or EXR by its magic), read in both units.
fn depth(scratch: &Scratch, data: &[u8]) -> Checked {
    use iterfx::io::stack::{read_depth, DepthUnit};
    let name = if data.starts_with(&[0x76, 0x2f, 0x31, 0x01]) {
        "depth.exr"
    } else {
        "depth.png"
    };
    let path = scratch.file(name, data);
    let mut last = Outcome::Accepted;
    for unit in [DepthUnit::Metres, DepthUnit::Diopters] {
        let r = read_depth(&path, unit, 0.001);
        if let Ok(p) = &r {
            if p.data.len() != p.width * p.height
                || p.data.iter().any(|d| !(d.is_finite() && *d >= 0.0))
            {
                return Err(Violation(
                    "accepted a depth map with a negative or non-finite depth".into(),
                ));
            }
        }
        last = io_checked(r, &path)?;
    }
    Ok(last)
}

// ---------------------------------------------------------------------------------------
// JSON: stack.json, smoke scenes, subcommand configs, gaze tracks

fn stack_json(_: &Scratch, data: &[u8]) -> Checked {
    // read_sidecar reads the file as UTF-8 text (an OS-level read error otherwise).
    let Ok(text) = std::str::from_utf8(data) else {
        return Ok(Outcome::Refused("not UTF-8".into()));
    };
    let path = Path::new("fuzz/stack/stack.json");
    let r = iterfx::io::stack::parse_sidecar(path, text);
    if let Ok(sc) = &r {
        if sc.focal_slices.is_empty() || sc.focal_slices.iter().any(|s| !s.diopters.is_finite()) {
            return Err(Violation("accepted a sidecar without finite slices".into()));
        }
    }
    io_checked(r, path)
}

/// A closed unit cube (outward normals): the mesh a scene's `"file": "cube.obj"` finds.
pub const CUBE_OBJ: &str = "# unit cube, outward normals\n\
v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nv 0 0 1\nv 1 0 1\nv 0 1 1\nv 1 1 1\n\
f 1 3 4\nf 1 4 2\nf 5 6 8\nf 5 8 7\nf 1 2 6\nf 1 6 5\nf 3 7 8\nf 3 8 4\nf 1 5 7\nf 1 7 3\nf 2 4 8\nf 2 8 6\n";

fn smoke_scene(scratch: &Scratch, data: &[u8]) -> Checked {
    use iterfx::smoke::sim::scene::{load_obstacles, Scene};
    let Ok(text) = std::str::from_utf8(data) else {
        return Ok(Outcome::Refused("not UTF-8".into()));
    };
    let name = "fuzz/scene.json";
    let scene = match Scene::parse(text, name) {
        Ok(s) => s,
        Err(e) => return refused_naming(e, name),
    };
    // What `iterfx smoke` does next: every problem (one line each, the CLI prefixes the
    // file and joins them), then the obstacles (meshes relative to the scene's folder).
    let problems = scene.problems();
    for p in &problems {
        one_line(p)?;
    }
    if !problems.is_empty() {
        return Ok(Outcome::Refused(problems.join("; ")));
    }
    if !scratch.dir.join("cube.obj").exists() {
        scratch.file("cube.obj", CUBE_OBJ.as_bytes());
    }
    let mut warnings = Vec::new();
    match load_obstacles(&scene, &scratch.dir, &mut warnings) {
        Ok(_) => Ok(Outcome::Accepted),
        Err(e) => refused_unprefixed(e),
    }
}

/// A `--config` file of `iterfx upres` and of `iterfx decompose`, resolved as the CLI does
/// (defaults, then the file; unknown keys and wrong types name the file; then validation).
fn config(scratch: &Scratch, data: &[u8]) -> Checked {
    use clap::Parser;
    use iterfx::cli::{Cli, Command};
    let path = scratch.file("config.json", data);
    let file = path.display().to_string();
    // Syntax errors, wrong types and unknown keys name the file; the validation of the
    // merged parameters (`problems()`) concerns flags and file together and names the
    // parameter instead. Only a well-typed object can get that far.
    let is_object = std::str::from_utf8(data)
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(t).ok())
        .is_some_and(|v| v.is_object());
    // An upres config is refused by decompose and the other way round: accepted when one
    // of them accepts it, and every refusal must keep the contract.
    let mut outcomes = Vec::new();
    for sub in ["upres", "decompose"] {
        let cli = Cli::try_parse_from(["iterfx", sub, "--config", &file]).expect("flags parse");
        let r = match &cli.command {
            Command::Upres(a) => iterfx::cli::upres::resolve(a).map(|_| ()),
            Command::Decompose(a) => iterfx::cli::decompose::resolve(a).map(|_| ()),
            _ => unreachable!(),
        };
        outcomes.push(match r {
            Ok(()) => Outcome::Accepted,
            Err(e) if is_object && !format!("{e:#}").starts_with(&file) => {
                one_line(&format!("{e:#}"))?;
                Outcome::Refused(format!("{e:#}"))
            }
            Err(e) => chain_refused(&e, &file)?,
        });
    }
    Ok(if outcomes.contains(&Outcome::Accepted) {
        Outcome::Accepted
    } else {
        outcomes.pop().expect("two outcomes")
    })
}

/// `iterfx decompose --gaze-track FILE`: the track is loaded by `cli::decompose` before any
/// input is read; the fixed pose of the run is then made invalid on purpose, so that an
/// accepted track ends at that check (a message about `--gaze`) instead of running the
/// solver.
fn gaze_track(scratch: &Scratch, data: &[u8]) -> Checked {
    use iterfx::cli::decompose::{run_resolved, Resolved};
    let path = scratch.file("track.json", data);
    let file = path.display().to_string();
    let params = iterfx::decompose::params::Params {
        gaze_track: Some(file.clone()),
        gaze: Some(vec![0.0, 0.0, -1.0]),
        ..Default::default()
    };
    let e = match run_resolved(&Resolved::embedded(params)) {
        Ok(_) => {
            return Err(Violation(
                "the run did not stop at the invalid --gaze".into(),
            ))
        }
        Err(e) => e,
    };
    let msg = format!("{e:#}");
    if msg.starts_with("--gaze/--eye-offset-mm: ") {
        return Ok(Outcome::Accepted);
    }
    chain_refused(&e, &file)
}

// ---------------------------------------------------------------------------------------
// Binary containers: interaction dictionaries, checkpoints

/// A 2D dictionary (template cells of the simulation) and a 3D one (the lattice of
/// `lattice3_for_dictionaries`). `smoke::build` prefixes the file to the message.
fn dictionary(_: &Scratch, data: &[u8]) -> Checked {
    use iterfx::smoke::model::factory::SIM_CELLS;
    use iterfx::smoke::model::interactions_2d::Dictionary;
    use iterfx::smoke::model::interactions_3d::Dictionary3;
    let two = match Dictionary::load(&mut &data[..], SIM_CELLS) {
        Ok(_) => Outcome::Accepted,
        Err(e) => refused_unprefixed(e.to_string())?,
    };
    let three = match Dictionary3::load(&mut &data[..], lattice3_for_dictionaries()) {
        Ok(_) => Outcome::Accepted,
        Err(e) => refused_unprefixed(e.to_string())?,
    };
    Ok(if two == Outcome::Accepted { two } else { three })
}

/// The 3D lattice the dictionary target loads against: 2 levels from k = 1, φ = 1/4,
/// offsets (the smallest lattice with layer differences −1, 0, 1).
pub fn lattice3_for_dictionaries() -> &'static iterfx::smoke::model::lattice_3d::Lattice3 {
    use iterfx::smoke::basis::analytic::Tiling;
    use iterfx::smoke::model::lattice_3d::{Lattice3, Lattice3Spec};
    static LAT: std::sync::OnceLock<Lattice3> = std::sync::OnceLock::new();
    LAT.get_or_init(|| {
        Lattice3::new(Lattice3Spec {
            hi: [1.0, 1.0, 1.0],
            coarsest: 0,
            levels: 2,
            tiling: Tiling::Quarter,
            offset: true,
            ..Lattice3Spec::default()
        })
        .expect("lattice")
    })
}

fn checkpoint(_: &Scratch, data: &[u8]) -> Checked {
    let path = Path::new("fuzz/run/checkpoint.bin");
    let r = Checkpoint::parse(path, data);
    if let Ok(c) = &r {
        // An accepted checkpoint is exactly what it reads back as (compared as bytes: a
        // NaN is not equal to itself).
        let again = Checkpoint::from_bytes(&c.to_bytes()).map(|c| c.to_bytes());
        if again.as_ref() != Ok(&c.to_bytes()) {
            return Err(Violation(
                "accepted a checkpoint that does not round-trip".into(),
            ));
        }
    }
    io_checked(r, path)
}

// ---------------------------------------------------------------------------------------
// Obstacle meshes: io::mesh::parse_mesh, by extension

fn mesh(path: &Path, data: &[u8]) -> Checked {
    let r = iterfx::io::mesh::parse_mesh(path, data);
    if let Ok(m) = &r {
        if m.triangles().is_empty() {
            return Err(Violation("accepted a mesh without triangles".into()));
        }
    }
    io_checked(r, path)
}

fn obj_mesh(_: &Scratch, data: &[u8]) -> Checked {
    mesh(Path::new("fuzz/obstacle.obj"), data)
}

fn ply_mesh(_: &Scratch, data: &[u8]) -> Checked {
    mesh(Path::new("fuzz/obstacle.ply"), data)
}

// ---------------------------------------------------------------------------------------
// Checksums recomputed after mutation

/// PNG: every chunk's CRC-32 recomputed over its type and data (stops at the first chunk
/// that does not fit in the file).
pub fn fix_png_crcs(data: &[u8]) -> Vec<u8> {
    let mut out = data.to_vec();
    if !out.starts_with(b"\x89PNG\r\n\x1a\n") {
        return out;
    }
    let mut at = 8usize;
    while at + 12 <= out.len() {
        let len = u32::from_be_bytes([out[at], out[at + 1], out[at + 2], out[at + 3]]) as usize;
        let Some(end) = (at + 8).checked_add(len).filter(|&e| e + 4 <= out.len()) else {
            break;
        };
        let crc = crc32(&out[at + 4..end]);
        out[end..end + 4].copy_from_slice(&crc.to_be_bytes());
        at = end + 4;
    }
    out
}

/// CRC-32 (ISO-HDLC, as PNG uses it).
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xffff_ffffu32;
    for &b in bytes {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xedb8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// Checkpoints and dictionaries end with the FNV-1a 64 of every byte before it
/// (little-endian): recomputed here.
pub fn fix_trailing_fnv(data: &[u8]) -> Vec<u8> {
    let mut out = data.to_vec();
    if out.len() >= 8 {
        let n = out.len() - 8;
        let sum = iterfx::io::hash::fnv1a(&out[..n]);
        out[n..].copy_from_slice(&sum.to_le_bytes());
    }
    out
}
