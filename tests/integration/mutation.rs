//! Seeded mutation tests of every file parser (see `docs/fuzzing.md`), since any file a user
//! passes may be malformed.
//!
//! Each parser of [`crate::parsers::TARGETS`] gets the repository's fixtures and small
//! inputs generated here (every one of which it must accept), then a few thousand
//! deterministic mutations of them: bit flips, bytes set to 0/0xff/0x7f/0x80/…, 16/32/64-bit
//! words set to boundary values, truncation, chunks duplicated, deleted or spliced from
//! another seed, and numbers in text replaced by boundary numbers (huge counts, negative,
//! NaN, overflow). For every input the test asserts that the parser
//!
//! - does not panic (`catch_unwind`),
//! - allocates at most [`MAX_ALLOC`] bytes on the calling thread, live at once or in one
//!   request (the counting allocator below, armed only around the parser call),
//! - finishes within [`MAX_SECONDS`],
//! - and either accepts the input or refuses it with a one-line error naming the file
//!   (the checks of `parsers.rs`).
//!
//! A failing input is written to `$TMPDIR/iterfx-mutation-<target>-<n>.bin` and named in
//! the failure. `write_seed_corpus` (ignored; `scripts/fuzz-seeds.sh` runs it) writes the
//! seeds of every target to `fuzz/corpus/<target>/` for cargo-fuzz.

use crate::parsers::{target, Outcome, Scratch, Target, Violation, TARGETS};
use crate::util::fixture;
use iterfx::math::SplitMix64;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;
use std::time::Instant;

/// Most bytes one input may have allocated at once, or ask for in one request.
const MAX_ALLOC: usize = 256 << 20;
/// Longest one input (all its variants) may take: far above any parse of these small
/// inputs, so only a hang or a runaway loop trips it.
const MAX_SECONDS: f64 = 5.0;
/// Mutated inputs per parser.
const MUTATIONS: usize = 3000;

// ---------------------------------------------------------------------------------------
// A counting allocator: per thread, only while armed (other tests are not affected).

struct Counting;

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
    static LIVE: Cell<isize> = const { Cell::new(0) };
    static PEAK: Cell<isize> = const { Cell::new(0) };
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

fn note_alloc(size: usize) {
    let _ = ARMED.try_with(|a| {
        if a.get() {
            LARGEST.with(|l| l.set(l.get().max(size)));
            LIVE.with(|live| {
                let now = live.get() + size as isize;
                live.set(now);
                PEAK.with(|p| p.set(p.get().max(now)));
            });
        }
    });
}

fn note_free(size: usize) {
    let _ = ARMED.try_with(|a| {
        if a.get() {
            LIVE.with(|live| live.set(live.get() - size as isize));
        }
    });
}

// SAFETY: every call is forwarded to `System` unchanged; the bookkeeping only touches
// const-initialised thread-locals without destructors (no allocation, no reentrancy).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note_alloc(layout.size());
        let p = System.alloc(layout);
        if p.is_null() {
            note_free(layout.size());
        }
        p
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note_alloc(layout.size());
        let p = System.alloc_zeroed(layout);
        if p.is_null() {
            note_free(layout.size());
        }
        p
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        note_free(layout.size());
        System.dealloc(ptr, layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note_alloc(new_size);
        let p = System.realloc(ptr, layout, new_size);
        if p.is_null() {
            note_free(new_size);
        } else {
            note_free(layout.size());
        }
        p
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Allocation of one call on this thread: (peak live bytes, largest single request).
fn measured<T>(f: impl FnOnce() -> T) -> (T, usize, usize) {
    LIVE.with(|l| l.set(0));
    PEAK.with(|p| p.set(0));
    LARGEST.with(|l| l.set(0));
    ARMED.with(|a| a.set(true));
    let out = f();
    ARMED.with(|a| a.set(false));
    (
        out,
        PEAK.with(|p| p.get()).max(0) as usize,
        LARGEST.with(|l| l.get()),
    )
}

#[test]
fn counting_allocator_sees_the_calling_threads_allocations() {
    let (v, peak, largest) = measured(|| {
        let a = vec![0u8; 3 << 20];
        let b = vec![1u8; 1 << 20];
        drop(a);
        let c = vec![2u8; 2 << 20];
        b.len() + c.len()
    });
    assert_eq!(v, 3 << 20);
    assert!((4 << 20..(4 << 20) + 4096).contains(&peak), "{peak}");
    assert_eq!(largest, 3 << 20);
    // Unarmed: nothing is counted.
    let _x = vec![0u8; 1 << 20];
    assert_eq!(LARGEST.with(|l| l.get()), 3 << 20);
}

// ---------------------------------------------------------------------------------------
// Deterministic mutations

/// Picks for the mutations, from the crate's seeded generator.
trait Pick {
    fn pick<'a, T>(&mut self, v: &'a [T]) -> &'a T;
    /// A position in `0..len`: half of them in the first 256 bytes, where the headers are.
    fn pos(&mut self, len: usize) -> usize;
}

impl Pick for SplitMix64 {
    fn pick<'a, T>(&mut self, v: &'a [T]) -> &'a T {
        &v[self.below(v.len())]
    }
    fn pos(&mut self, len: usize) -> usize {
        if self.below(2) == 0 {
            self.below(len.min(256))
        } else {
            self.below(len)
        }
    }
}

const BYTES: &[u8] = &[
    0, 0xff, 0x7f, 0x80, 0x01, 0xfe, b'\n', b'\r', b' ', b'#', b'-', b'.',
];
const WORDS: &[u64] = &[
    0,
    1,
    0x7f,
    0x80,
    0xff,
    0x7fff,
    0x8000,
    0xffff,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_ffff,
    0x1_0000_0000,
    0x7fff_ffff_ffff_ffff,
    0x8000_0000_0000_0000,
    u64::MAX,
    0x7ff8_0000_0000_0000, // f64 NaN
    0x7ff0_0000_0000_0000, // f64 +inf
    0x7fc0_0000,           // f32 NaN
];
const NUMBERS: &[&str] = &[
    "0",
    "-1",
    "1",
    "2",
    "3",
    "255",
    "256",
    "65535",
    "65536",
    "2147483647",
    "2147483648",
    "-2147483649",
    "4294967295",
    "4294967296",
    "9223372036854775807",
    "18446744073709551615",
    "18446744073709551616",
    "99999999999999999999999",
    "1e308",
    "1e309",
    "-1e309",
    "1e-320",
    "nan",
    "NaN",
    "inf",
    "-inf",
    "-0",
    "0.5",
    "1.5",
    "",
];

/// Inserted into text: JSON escapes of line breaks and control characters, structure.
const TOKENS: &[&str] = &[
    r"\n", r"\r", r"\f", r"\u000b", r"\u0085", r"\u2028", r"\u0000", "\\\"", "\"", ",", ":", "{",
    "}", "[", "]", "null", "true", "-", "1e999", "\n", "\t",
];

/// One mutant of `seed` (1–4 stacked edits); `others` are the target's other seeds (for
/// splicing).
fn mutate(rng: &mut SplitMix64, seed: &[u8], others: &[Vec<u8>], text: bool) -> Vec<u8> {
    let mut d = seed.to_vec();
    for _ in 0..1 + rng.below(4) {
        let len = d.len();
        let kinds = if text { 13 } else { 9 };
        match rng.below(kinds) {
            0 if len > 0 => {
                let i = rng.pos(len);
                d[i] ^= 1 << rng.below(8);
            }
            1 if len > 0 => {
                let i = rng.pos(len);
                d[i] = *rng.pick(BYTES);
            }
            2 if len > 0 => {
                let i = rng.pos(len);
                d[i] = rng.next_u64() as u8;
            }
            3 => {
                let cut = rng.below(len + 1);
                d.truncate(cut);
            }
            4 if len > 0 => {
                // Duplicate a chunk (repeated records, repeated header lines).
                let a = rng.pos(len);
                let n = 1 + rng.below(64.min(len - a));
                let chunk = d[a..a + n].to_vec();
                let at = rng.below(len + 1);
                for _ in 0..1 + rng.below(3) {
                    d.splice(at..at, chunk.iter().copied());
                }
            }
            5 if len > 0 => {
                let a = rng.pos(len);
                let n = 1 + rng.below(64.min(len - a));
                d.drain(a..a + n);
            }
            6 if len > 0 => {
                let width = *rng.pick(&[2usize, 4, 8]);
                let v = *rng.pick(WORDS);
                // The low `width` bytes of `v`, little- or big-endian.
                let (le, be) = (v.to_le_bytes(), v.to_be_bytes());
                let bytes = if rng.below(2) == 0 {
                    &le[..width]
                } else {
                    &be[8 - width..]
                };
                let i = rng.pos(len);
                for (k, b) in bytes.iter().enumerate() {
                    if i + k < d.len() {
                        d[i + k] = *b;
                    }
                }
            }
            7 if !others.is_empty() => {
                // Splice: our head, another seed's tail.
                let o = rng.pick(others);
                let a = rng.below(len + 1);
                let b = rng.below(o.len() + 1);
                d.truncate(a);
                d.extend_from_slice(&o[b..]);
            }
            8..=10 => edit_number(rng, &mut d),
            11 | 12 => {
                // A JSON escape or token, most often landing inside a key or string.
                let i = rng.pos(len + 1).min(len);
                d.splice(i..i, rng.pick(TOKENS).bytes());
            }
            _ => {
                let i = rng.below(len + 1);
                d.insert(i, *rng.pick(BYTES));
            }
        }
    }
    d
}

/// Replaces the number (run of digits, with sign, point and exponent) nearest after a
/// random position by a boundary number; a header count, a dimension, a length.
fn edit_number(rng: &mut SplitMix64, d: &mut Vec<u8>) {
    let is_num = |b: u8| b.is_ascii_digit() || matches!(b, b'-' | b'+' | b'.' | b'e' | b'E');
    let start = rng.pos(d.len().max(1));
    let Some(a) = (start..d.len()).find(|&i| d[i].is_ascii_digit()) else {
        return;
    };
    let mut lo = a;
    while lo > 0 && is_num(d[lo - 1]) {
        lo -= 1;
    }
    let mut hi = a;
    while hi < d.len() && is_num(d[hi]) {
        hi += 1;
    }
    let n = rng.pick(NUMBERS);
    d.splice(lo..hi, n.bytes());
}

// ---------------------------------------------------------------------------------------
// Running a target

#[derive(Default)]
struct Tally {
    inputs: usize,
    accepted: usize,
    refused: usize,
    peak: usize,
    largest: usize,
    slowest: f64,
}

/// Runs one input through `t` under every check; `Err` describes the failure.
fn run_one(
    t: &Target,
    scratch: &Scratch,
    data: &[u8],
    tally: &mut Tally,
) -> Result<Outcome, String> {
    let start = Instant::now();
    let (r, peak, largest) = measured(|| {
        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| t.check(scratch, data)))
    });
    let secs = start.elapsed().as_secs_f64();
    tally.inputs += 1;
    tally.peak = tally.peak.max(peak);
    tally.largest = tally.largest.max(largest);
    tally.slowest = tally.slowest.max(secs);
    let outcome = match r {
        Err(p) => {
            let msg = p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            return Err(format!("panicked: {msg}"));
        }
        Ok(Err(Violation(v))) => return Err(v),
        Ok(Ok(o)) => o,
    };
    if peak > MAX_ALLOC || largest > MAX_ALLOC {
        return Err(format!(
            "allocated {peak} bytes at once, {largest} in one request (limit {MAX_ALLOC})"
        ));
    }
    if secs > MAX_SECONDS {
        return Err(format!("took {secs:.1} s (limit {MAX_SECONDS} s)"));
    }
    match outcome {
        Outcome::Accepted => tally.accepted += 1,
        Outcome::Refused(_) => tally.refused += 1,
    }
    Ok(outcome)
}

/// Seeds (all accepted), then [`MUTATIONS`] mutants; fails on the first broken input.
fn mutation_test(name: &str) {
    let t = target(name);
    let scratch = Scratch::new();
    let seeds = seeds(name);
    assert!(!seeds.is_empty(), "{name}: no seeds");
    let mut tally = Tally::default();
    let fail = |data: &[u8], what: &str, n: usize| -> ! {
        let file = std::env::temp_dir().join(format!("iterfx-mutation-{name}-{n}.bin"));
        let _ = std::fs::write(&file, data);
        panic!("{name}: input {n} ({}): {what}", file.display());
    };
    for (k, (seed_name, data)) in seeds.iter().enumerate() {
        match run_one(t, &scratch, data, &mut tally) {
            Err(e) => fail(data, &format!("seed {seed_name}: {e}"), k),
            Ok(Outcome::Accepted) => {}
            Ok(other) => panic!("{name}: seed {seed_name} was not accepted: {other:?}"),
        }
    }
    let others: Vec<Vec<u8>> = seeds.iter().map(|(_, d)| d.clone()).collect();
    let mut rng = SplitMix64::new(iterfx::io::hash::fnv1a(name.as_bytes()));
    for n in 0..MUTATIONS {
        let seed = &seeds[n % seeds.len()].1;
        let data = mutate(&mut rng, seed, &others, t.text);
        if let Err(e) = run_one(t, &scratch, &data, &mut tally) {
            fail(&data, &e, n);
        }
    }
    eprintln!(
        "{name}: {} inputs, {} accepted, {} refused; peak {} KiB, largest request {} KiB, slowest {:.1} ms",
        tally.inputs,
        tally.accepted,
        tally.refused,
        tally.peak >> 10,
        tally.largest >> 10,
        tally.slowest * 1e3
    );
    // The mutants must exercise both outcomes.
    assert!(
        tally.refused > MUTATIONS / 10,
        "{name}: only {} refused",
        tally.refused
    );
    assert!(
        tally.accepted > seeds.len(),
        "{name}: no mutant was accepted"
    );
}

macro_rules! mutation_tests {
    ($($test:ident => $name:literal,)*) => {
        $(
            #[test]
            fn $test() {
                mutation_test($name);
            }
        )*

        #[test]
        fn every_parser_target_has_a_mutation_test() {
            let tested = [$($name),*];
            for t in TARGETS {
                assert!(tested.contains(&t.name), "{} has no mutation test", t.name);
            }
            assert_eq!(tested.len(), TARGETS.len());
        }
    };
}

mutation_tests! {
    mutate_ply_particles => "ply_particles",
    mutate_vtk_particles => "vtk_particles",
    mutate_vtu_particles => "vtu_particles",
    mutate_bgeo_particles => "bgeo_particles",
    mutate_xyz_particles => "xyz_particles",
    mutate_png_image => "png_image",
    mutate_exr_image => "exr_image",
    mutate_depth => "depth",
    mutate_stack_json => "stack_json",
    mutate_smoke_scene => "smoke_scene",
    mutate_config => "config",
    mutate_gaze_track => "gaze_track",
    mutate_dictionary => "dictionary",
    mutate_checkpoint => "checkpoint",
    mutate_obj_mesh => "obj_mesh",
    mutate_ply_mesh => "ply_mesh",
}

/// Writes every target's seeds to `$ITERFX_SEED_DIR/<target>/` (`scripts/fuzz-seeds.sh`).
#[test]
#[ignore = "writes the cargo-fuzz seed corpus; run by scripts/fuzz-seeds.sh"]
fn write_seed_corpus() {
    let root = std::env::var_os("ITERFX_SEED_DIR").expect("ITERFX_SEED_DIR");
    for t in TARGETS {
        let dir = Path::new(&root).join(t.name);
        std::fs::create_dir_all(&dir).unwrap();
        for (name, data) in seeds(t.name) {
            std::fs::write(dir.join(name), data).unwrap();
        }
    }
}

/// The inputs cargo-fuzz found (minimised by hand): each must now be refused within the
/// contract. Before the fixes, an unknown key spelled with JSON escapes of line breaks put
/// them into the message (io::json for scenes, gaze tracks and configs; io::stack), and so
/// did a checkpoint entry's name (io::checkpoint).
#[test]
fn inputs_found_by_fuzzing_keep_the_contract() {
    let scratch = Scratch::new();
    for (name, input) in [
        ("smoke_scene", r#"{"coverage": {"bound\ry_distance": 0.3}}"#),
        ("gaze_track", "[\n  {\"fr\\\\\\fame\": -2}\n]"),
        ("stack_json", r#"{"\fo": 1}"#),
        (
            "stack_json",
            r#"{"focal_slices": [{"file": "a", "diopters": 0, "x\u2028": 1}]}"#,
        ),
        ("config", r#"{"iterations\r": 3}"#),
    ] {
        match target(name).check(&scratch, input.as_bytes()) {
            Ok(Outcome::Refused(m)) => assert!(m.contains("unknown field"), "{name}: {m}"),
            other => panic!("{name}: {input}: {other:?}"),
        }
    }
    // A checkpoint entry of unknown kind whose name holds control characters (the name was
    // put into the message as it is).
    let mut c = iterfx::io::checkpoint::Checkpoint::default();
    c.ints.insert("posil\u{1}\u{b}\0\0".into(), vec![7]);
    let mut b = c.to_bytes();
    b[8 + 8 + 8 + 9] = 5;
    match target("checkpoint").check(&scratch, &crate::parsers::fix_trailing_fnv(&b)) {
        Ok(Outcome::Refused(m)) => assert!(m.ends_with("unknown kind 5)"), "{m}"),
        other => panic!("checkpoint: {other:?}"),
    }
    // Image headers claiming 16384² from 69 bytes and 9.5 KB (2 GB each before io::image
    // bounded the samples by what the file can inflate to): refused within the bounds.
    for (name, file) in [
        ("png_image", "png_claims_16384x16383_rgba16.png"),
        ("exr_image", "exr_zip_16384x16384_one_chunk.exr"),
    ] {
        let data = std::fs::read(crate::util::fixture(&format!("fuzz/{file}"))).unwrap();
        match run_one(target(name), &scratch, &data, &mut Tally::default()) {
            Ok(Outcome::Refused(m)) => assert!(m.contains("file can hold"), "{name}: {m}"),
            other => panic!("{name}: {other:?}"),
        }
    }
}

#[test]
fn checksum_fixers_make_mutated_files_pass_their_checksums() {
    use crate::parsers::{crc32, fix_png_crcs, fix_trailing_fnv};
    assert_eq!(crc32(b"123456789"), 0xcbf4_3926);
    let png = &seeds("png_image")[0].1;
    assert_eq!(&fix_png_crcs(png), png, "a valid PNG keeps its CRCs");
    let ck = &seeds("checkpoint")[0].1;
    assert_eq!(
        &fix_trailing_fnv(ck),
        ck,
        "a valid checkpoint keeps its checksum"
    );
    let mut bad = ck.clone();
    bad[20] ^= 4;
    assert!(iterfx::io::checkpoint::Checkpoint::from_bytes(&bad)
        .unwrap_err()
        .contains("checksum"));
    let fixed = fix_trailing_fnv(&bad);
    assert!(!iterfx::io::checkpoint::Checkpoint::from_bytes(&fixed)
        .err()
        .unwrap_or_default()
        .contains("checksum"));
}

// ---------------------------------------------------------------------------------------
// Seeds: the repository's fixtures and small generated files, by target

type Seeds = Vec<(String, Vec<u8>)>;

fn text(name: &str, s: &str) -> (String, Vec<u8>) {
    (name.to_string(), s.as_bytes().to_vec())
}

fn read(name: &str, path: &Path) -> (String, Vec<u8>) {
    (name.to_string(), std::fs::read(path).unwrap())
}

fn seeds(name: &str) -> Seeds {
    match name {
        "ply_particles" => ply_particle_seeds(),
        "vtk_particles" => vtk_seeds(),
        "vtu_particles" => [
            "ascii.vtu",
            "binary_zlib_h64_be.vtu",
            "appended_raw_zlib.vtu",
            "appended_base64.vtu",
            "polydata_binary_zlib.vtp",
            "two_pieces_ascii.vtu",
        ]
        .iter()
        .map(|f| read(f, &fixture(&format!("vtu/{f}"))))
        .collect(),
        "bgeo_particles" => {
            use crate::upres_cli::bgeo_bytes;
            let pts = [[0.0, 0.5, 1.0], [2.0, -3.0, 0.25], [1e-3, 7.0, -1.0]];
            vec![
                ("vel_id.bgeo".into(), bgeo_bytes(&pts, Some([0.1, 0.2, 0.3]), Some(&[4, 0, 9]), false)),
                ("id_only.bgeo".into(), bgeo_bytes(&pts[..2], None, Some(&[1, 2]), false)),
                ("gzip.bgeo".into(), bgeo_bytes(&pts, Some([1.0, 0.0, -1.0]), None, true)),
                ("empty.bgeo".into(), bgeo_bytes(&[], None, None, false)),
            ]
        }
        "xyz_particles" => vec![
            text("three.xyz", "0 0 0\n1 2 3\n-1e-3 0.5 7\n"),
            text(
                "six.xyz",
                "# x y z vx vy vz\n0 0 0 0.1 0.2 0.3\n\n1 1 1 -1 -2 -3 # moving\n",
            ),
            text("empty.xyz", "# no particles\n"),
        ],
        "png_image" => {
            let mut s = vec![read(
                "color.png",
                &fixture("decompose/rgbd/color.png"),
            )];
            s.extend(png_seeds());
            s
        }
        "exr_image" => exr_seeds(),
        "depth" => {
            let mut s = vec![read("depth.png", &fixture("decompose/rgbd/depth.png"))];
            s.push(("depth16.png".into(), png(1, true, 5, 4)));
            s.push(("depth.exr".into(), exr_zip(1, 5, 4)));
            s
        }
        "stack_json" => vec![
            text(
                "readme.json",
                r#"{"focal_slices": [{"file": "slice_00.png", "diopters": 0.6}, {"file": "slice_01.png", "diopters": 1.2}], "fov_deg": 20, "pupil_mm": 4, "color_space": "srgb", "depth": {"file": "depth.exr", "unit": "diopters"}, "all_in_focus": "color.png"}"#,
            ),
            text(
                "minimal.json",
                r#"{"focal_slices": [{"file": "a.exr", "diopters": 0}]}"#,
            ),
            text(
                "scaled.json",
                "{\n  \"focal_slices\": [\n    {\"file\": \"s.png\", \"diopters\": 1.5e0}\n  ],\n  \"color_space\": \"linear\",\n  \"depth\": {\"file\": \"d.png\", \"unit\": \"metres\", \"scale\": 0.001}\n}\n",
            ),
        ],
        "smoke_scene" => {
            let c = |f: &str| Path::new(env!("CARGO_MANIFEST_DIR")).join("configs").join(f);
            vec![
                read("smoke-plume.json", &c("smoke-plume.json")),
                read("smoke-2d-obstacle.json", &c("smoke-2d-obstacle.json")),
                read("smoke-bench-plume.json", &c("smoke-bench-plume.json")),
                text(
                    "mesh-obstacle.json",
                    r#"{"dimension": 3, "obstacles": [{"type": "mesh", "file": "cube.obj", "rotation_deg": [0, 45, 0], "translation": [0.5, 0.5, 0.5]}]}"#,
                ),
                text("defaults.json", "{}"),
            ]
        }
        "config" => {
            let c = |f: &str| Path::new(env!("CARGO_MANIFEST_DIR")).join("configs").join(f);
            vec![
                read("decompose.json", &c("decompose.json")),
                read("upres-mantaflow.json", &c("upres-mantaflow.json")),
                text("empty.json", "{}"),
                text(
                    "run.json",
                    r#"{"frames": "1-20:2", "resume": true, "checkpoint_every": 4, "report": "r.json"}"#,
                ),
            ]
        }
        "gaze_track" => vec![
            text(
                "track.json",
                r#"[{"frame": 0, "eye_offset_mm": [1.5, 0, 0], "gaze": [0, 0, 1]}, {"frame": 3, "gaze": [0.1, -0.05, 1]}]"#,
            ),
            text(
                "lines.json",
                "[\n  {\"frame\": -2, \"eye_offset_mm\": [0, 2, -10]},\n  {\"frame\": 7}\n]\n",
            ),
            text("empty.json", "[]"),
        ],
        "dictionary" => dictionary_seeds(),
        "checkpoint" => checkpoint_seeds(),
        "obj_mesh" => vec![
            text("cube.obj", crate::parsers::CUBE_OBJ),
            text(
                "forms.obj",
                "# every face form\nmtllib m.mtl\no quad\nv 0 0 0\nv 1 0 0 1.0\nv 1 1 0 0.2 0.3 0.4\nv 0 1 0\n\
                 vt 0 0\nvn 0 0 1\ng sides\ns off\nusemtl red\nf 1/1/1 2/1/1 3/1/1 4/1/1\nf -4//1 -2//1 -1//1\n\
                 f 1/1 3/1 2/1\nl 1 2\n",
            ),
            text("forward.obj", "f 1 2 3\nv 0 0 0\nv 1 0 0\nv 0 1 0\n"),
        ],
        "ply_mesh" => ply_mesh_seeds(),
        other => panic!("no seeds for {other}"),
    }
}

/// A PLY header (`format`, elements as (name, count, property lines)) and its payload.
fn ply_file(format: &str, elements: &[(&str, usize, &[&str])], payload: &[u8]) -> Vec<u8> {
    let mut h = format!("ply\nformat {format} 1.0\ncomment iterfx mutation seed\n");
    for (name, count, props) in elements {
        h += &format!("element {name} {count}\n");
        for p in *props {
            h += &format!("property {p}\n");
        }
    }
    h += "end_header\n";
    let mut b = h.into_bytes();
    b.extend_from_slice(payload);
    b
}

fn ply_particle_seeds() -> Seeds {
    let mut s = Vec::new();
    for k in [0, 3] {
        let f = format!("frame_{k:04}.ply");
        s.push(read(&f, &fixture(&format!("upres/viscous_pour/{f}"))));
    }
    // Our own writer (binary little-endian and ASCII), with velocities.
    let scratch = Scratch::new();
    let xs = [0.1, 0.2, 0.3];
    let cols = |n: &'static str| iterfx::io::ply_out::Column::float(n, &xs);
    for ascii in [false, true] {
        let p = scratch.dir.join("out.ply");
        let columns = [
            cols("x"),
            cols("y"),
            cols("z"),
            cols("vx"),
            cols("vy"),
            cols("vz"),
        ];
        iterfx::io::ply_out::write_points(&p, &columns, ascii, "seed").unwrap();
        s.push(read(&format!("ply_out_ascii_{ascii}.ply"), &p));
    }
    // Double positions, integer ids, a list property and an element before the vertices.
    let props: &[&str] = &[
        "double x",
        "double y",
        "double z",
        "int id",
        "list uchar float extra",
    ];
    let mut le = Vec::new();
    le.extend_from_slice(&7u8.to_le_bytes());
    for (i, p) in [[0.0f64, 0.5, 1.0], [2.0, 3.0, 4.0]].iter().enumerate() {
        let mut rec = Vec::new();
        for c in p {
            rec.extend_from_slice(&c.to_le_bytes());
        }
        rec.extend_from_slice(&(i as i32 + 10).to_le_bytes());
        rec.push(2);
        rec.extend_from_slice(&1.5f32.to_le_bytes());
        rec.extend_from_slice(&2.5f32.to_le_bytes());
        le.extend_from_slice(&rec);
    }
    s.push((
        "ids_le.ply".into(),
        ply_file(
            "binary_little_endian",
            &[("info", 1, &["uchar version"]), ("vertex", 2, props)],
            &le,
        ),
    ));
    let mut be = Vec::new();
    for p in [[1.0f32, 2.0, 3.0, 0.1, 0.2, 0.3]] {
        for c in p {
            be.extend_from_slice(&c.to_be_bytes());
        }
        be.extend_from_slice(&5u16.to_be_bytes());
    }
    let props: &[&str] = &[
        "float x",
        "float y",
        "float z",
        "float vx",
        "float vy",
        "float vz",
        "ushort id",
    ];
    s.push((
        "vel_be.ply".into(),
        ply_file("binary_big_endian", &[("vertex", 1, props)], &be),
    ));
    s.push((
        "ascii.ply".into(),
        ply_file(
            "ascii",
            &[
                ("vertex", 2, &["float x", "float y", "float z", "uchar id"]),
                ("face", 0, &["list uchar int vertex_indices"]),
            ],
            b"0 0 0 1\n1 1 1 2\n",
        ),
    ));
    s
}

fn vtk_seeds() -> Seeds {
    let mut s = vec![
        text(
            "ascii_polydata.vtk",
            "# vtk DataFile Version 3.0\nparticles\nASCII\nDATASET POLYDATA\nPOINTS 3 float\n\
             0 0 0 1 0 0\n0 1 0\nVERTICES 3 6\n1 0\n1 1\n1 2\nPOINT_DATA 3\nSCALARS id int 1\nLOOKUP_TABLE default\n\
             4 5 6\nVECTORS velocity double\n0.1 0 0 0 0.2 0 0 0 0.3\nNORMALS n float\n0 0 1 0 0 1 0 0 1\n",
        ),
        text(
            "ascii_ugrid.vtk",
            "# vtk DataFile Version 5.1\ngrid\nASCII\nDATASET UNSTRUCTURED_GRID\nPOINTS 2 double\n\
             0 0 0\n1 1 1\nCELLS 3 2\nOFFSETS vtktypeint64\n0 1 2\nCONNECTIVITY vtktypeint64\n0 1\n\
             CELL_TYPES 2\n1\n1\nCELL_DATA 2\nSCALARS c float\nLOOKUP_TABLE default\n1 2\n\
             POINT_DATA 2\nFIELD attrs 2\nparticle_id 1 2 vtktypeuint32\n8 9\nvel 3 2 float\n1 2 3 4 5 6\n\
             METADATA\nINFORMATION 0\n\n",
        ),
        text(
            "ascii_field.vtk",
            "# vtk DataFile Version 2.0\nt\nascii\ndataset polydata\nfield fielddata 1\ntime 1 1 double\n0.5\n\
             points 1 float\n1 2 3\npoint_data 1\ncolor_scalars rgb 3\n1 0 0\ntensors t float\n1 0 0 0 1 0 0 0 1\n\
             texture_coordinates uv 2 float\n0 1\nscalars ID double\nlookup_table default\n3\n",
        ),
    ];
    // Binary (big-endian): float points, int ids, float velocities, cells.
    let mut b =
        b"# vtk DataFile Version 3.0\nbinary particles\nBINARY\nDATASET POLYDATA\nPOINTS 2 float\n"
            .to_vec();
    for v in [0.0f32, 0.0, 0.0, 1.0, 2.0, 3.0] {
        b.extend_from_slice(&v.to_be_bytes());
    }
    b.extend_from_slice(b"\nVERTICES 2 4\n");
    for v in [1i32, 0, 1, 1] {
        b.extend_from_slice(&v.to_be_bytes());
    }
    b.extend_from_slice(b"\nPOINT_DATA 2\nSCALARS id int\nLOOKUP_TABLE default\n");
    for v in [11i32, 12] {
        b.extend_from_slice(&v.to_be_bytes());
    }
    b.extend_from_slice(b"\nVECTORS vel float\n");
    for v in [0.5f32, 0.0, 0.0, 0.0, 0.5, 0.0] {
        b.extend_from_slice(&v.to_be_bytes());
    }
    b.push(b'\n');
    s.push(("binary_polydata.vtk".into(), b));
    s
}

/// A `w`×`h` PNG with `channels` (1 or 3) at 8 or 16 bits, written by `io::image`.
fn png(channels: usize, wide: bool, w: usize, h: usize) -> Vec<u8> {
    let scratch = Scratch::new();
    let p = scratch.dir.join("s.png");
    let img = gradient(channels, w, h);
    if wide {
        iterfx::io::image::write_png16(&p, &img).unwrap();
    } else {
        iterfx::io::image::write_png8(&p, &img).unwrap();
    }
    std::fs::read(&p).unwrap()
}

fn gradient(channels: usize, w: usize, h: usize) -> iterfx::raster::Image {
    let planes = (0..channels)
        .map(|c| iterfx::raster::Plane {
            width: w,
            height: h,
            data: (0..w * h)
                .map(|i| ((i * (c + 1)) % 17) as f64 / 16.0)
                .collect(),
        })
        .collect();
    iterfx::raster::Image::from_planes(planes)
}

fn png_seeds() -> Seeds {
    vec![
        ("gray8.png".into(), png(1, false, 5, 4)),
        ("rgb16.png".into(), png(3, true, 3, 2)),
        ("rgb8.png".into(), png(3, false, 7, 1)),
    ]
}

/// A `w`×`h` EXR with `channels` (1 or 3), ZIP-compressed f32, written by `io::image`.
fn exr_zip(channels: usize, w: usize, h: usize) -> Vec<u8> {
    let scratch = Scratch::new();
    let p = scratch.dir.join("s.exr");
    iterfx::io::image::write_exr(&p, &gradient(channels, w, h)).unwrap();
    std::fs::read(&p).unwrap()
}

fn exr_seeds() -> Seeds {
    use exr::prelude::*;
    let mut s = vec![
        ("gray_zip.exr".into(), exr_zip(1, 5, 4)),
        ("rgb_zip.exr".into(), exr_zip(3, 4, 3)),
    ];
    // Uncompressed and RLE f16 RGBA, and a single named channel plus alpha.
    let n = 4 * 3;
    let ch = |name: &str, v: f32| {
        AnyChannel::new(
            name,
            FlatSamples::F16((0..n).map(|i| f16::from_f32(v * i as f32)).collect()),
        )
    };
    for (file, enc, chans) in [
        (
            "rgba_raw.exr",
            Encoding::UNCOMPRESSED,
            vec![ch("R", 0.1), ch("G", 0.2), ch("B", 0.3), ch("A", 1.0)],
        ),
        (
            "depth_alpha_rle.exr",
            Encoding {
                compression: Compression::RLE,
                ..Encoding::UNCOMPRESSED
            },
            vec![ch("Z", 0.5), ch("A", 1.0)],
        ),
    ] {
        let layer = Layer::new(
            (4, 3),
            LayerAttributes::named("main"),
            enc,
            AnyChannels::sort(chans.into()),
        );
        let mut buf = std::io::Cursor::new(Vec::new());
        Image::from_layer(layer)
            .write()
            .to_buffered(&mut buf)
            .unwrap();
        s.push((file.into(), buf.into_inner()));
    }
    s
}

fn dictionary_seeds() -> Seeds {
    use iterfx::smoke::model::factory::SIM_CELLS;
    use iterfx::smoke::model::interactions_2d::{Dictionary, Interactions};
    use iterfx::smoke::model::interactions_3d::Dictionary3;
    use iterfx::smoke::model::lattice_2d::{Lattice, LatticeSpec};
    let mut s = Vec::new();
    let mut b = Vec::new();
    Dictionary::new(SIM_CELLS).save(&mut b).unwrap();
    s.push(("empty2.dict".into(), b));
    let lat = Lattice::new(LatticeSpec {
        levels: 1,
        cells: SIM_CELLS,
        ..LatticeSpec::default()
    })
    .unwrap();
    let mut d = Dictionary::new(SIM_CELLS);
    Interactions::build(&lat, &mut d).unwrap();
    let mut b = Vec::new();
    d.save(&mut b).unwrap();
    s.push(("one_level2.dict".into(), b));
    let lat3 = crate::parsers::lattice3_for_dictionaries();
    let mut b = Vec::new();
    Dictionary3::for_lattice(lat3).save(&mut b).unwrap();
    s.push(("empty3.dict".into(), b));
    s
}

fn checkpoint_seeds() -> Seeds {
    use iterfx::io::checkpoint::Checkpoint;
    let mut c = Checkpoint::default();
    c.floats.insert(
        "positions".into(),
        vec![0.1, -0.0, 1e300, f64::MIN_POSITIVE],
    );
    c.ints.insert("serial".into(), vec![0, u64::MAX, 7]);
    c.strings.insert("run.kind".into(), "upres ✓".into());
    let mut one = Checkpoint::default();
    one.ints.insert("frame".into(), vec![12]);
    vec![
        ("mixed.ckpt".into(), c.to_bytes()),
        ("one.ckpt".into(), one.to_bytes()),
        ("empty.ckpt".into(), Checkpoint::default().to_bytes()),
    ]
}

fn ply_mesh_seeds() -> Seeds {
    let v: [[f32; 3]; 4] = [
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0],
    ];
    let faces: [&[i32]; 4] = [&[0, 2, 1], &[0, 1, 3], &[0, 3, 2], &[1, 2, 3]];
    let mut ascii = Vec::new();
    for p in v {
        ascii.extend_from_slice(format!("{} {} {} 0.5\n", p[0], p[1], p[2]).as_bytes());
    }
    for f in faces {
        let idx: Vec<String> = f.iter().map(|i| i.to_string()).collect();
        ascii.extend_from_slice(format!("{} {}\n", f.len(), idx.join(" ")).as_bytes());
    }
    let vprops: &[&str] = &["float x", "float y", "float z", "float confidence"];
    let fprops: &[&str] = &["list uchar int vertex_indices"];
    let mut s = vec![(
        "tetra_ascii.ply".into(),
        ply_file(
            "ascii",
            &[("vertex", 4, vprops), ("face", 4, fprops)],
            &ascii,
        ),
    )];
    let mut le = Vec::new();
    for p in v {
        for c in p {
            le.extend_from_slice(&(c as f64).to_le_bytes());
        }
    }
    // One quad (two triangles) and two triangles, with a uint list count.
    for f in [&[0u32, 1, 2, 3][..], &[0, 1, 3], &[1, 2, 3]] {
        le.extend_from_slice(&(f.len() as u32).to_le_bytes());
        for i in f {
            le.extend_from_slice(&i.to_le_bytes());
        }
    }
    s.push((
        "quad_le.ply".into(),
        ply_file(
            "binary_little_endian",
            &[
                ("vertex", 4, &["double x", "double y", "double z"]),
                ("face", 3, &["list uint uint vertex_index"]),
                ("edge", 0, &["int a", "int b"]),
            ],
            &le,
        ),
    ));
    s
}
