//! Behaviour shared by every subcommand, tested through `iterfx decompose`: flags and config
//! keys are one set, config precedence and errors, frame sequences (`--frames`,
//! `--skip-missing`), the run report, `--resume`, atomic outputs, and thread-count
//! independence.

use crate::decompose_cli::{
    decompose, f64s, focal_stack, ok, output_images, read_json, write_rgbd, H, W,
};
use crate::util::{assert_one_line_error, run};
use clap::CommandFactory;
use iterfx::cli::Cli;
use serde_json::Value;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

/// `--print-config` with `extra` flags, parsed.
fn print_config(dir: &Path, extra: &[&str]) -> Value {
    let r = run(decompose(dir).args(extra).arg("--print-config"));
    ok(&r);
    serde_json::from_str(&r.stdout)
        .unwrap_or_else(|e| panic!("--print-config is not JSON ({e}): {}", r.stdout))
}

/// Five frames `seq/0001/` … `seq/0005/`, each a 3-slice stack of its own RGB-D scene.
fn make_sequence(dir: &Path) {
    for f in 1..=5 {
        write_rgbd(dir, &format!("scene_{f:04}"), W, H, 100 + f);
    }
    let rgbd = (
        "scene_{:04}_color.png".to_string(),
        "scene_{:04}_depth.exr".to_string(),
    );
    focal_stack(dir, &rgbd, "0.6:1.8:3", "seq/{:04}/", &["--frames", "1-5"]);
}

/// The frame directories of an output directory (not the run's hidden `.iterfx/` claims).
fn frame_dirs(out: &Path) -> BTreeSet<String> {
    std::fs::read_dir(out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| !n.starts_with('.'))
        .collect()
}

fn assert_displays(dir: &Path) {
    for i in 0..3 {
        assert!(
            dir.join(format!("display_{i}.png")).is_file(),
            "missing {}/display_{i}.png",
            dir.display()
        );
    }
}

/// Every file under `dir` whose name ends in `.tmp`.
fn tmp_files(dir: &Path) -> Vec<PathBuf> {
    let mut v = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            v.extend(tmp_files(&p));
        } else if p.to_string_lossy().ends_with(".tmp") {
            v.push(p);
        }
    }
    v
}

/// What identifies one write of a file: its mtime and (on Unix) its inode, which an atomic
/// rewrite (temporary file + rename) always changes.
fn stamp(p: &Path) -> (SystemTime, u64) {
    let m = std::fs::metadata(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    #[cfg(unix)]
    let ino = std::os::unix::fs::MetadataExt::ino(&m);
    #[cfg(not(unix))]
    let ino = 0;
    (m.modified().unwrap(), ino)
}

// ---------------------------------------------------------------------------------------
// Flags and configuration
// ---------------------------------------------------------------------------------------

#[test]
fn clap_definitions_are_consistent() {
    Cli::command().debug_assert();
}

#[test]
fn print_config_keys_are_the_long_flags() {
    let t = tempfile::tempdir().unwrap();
    let cfg = print_config(t.path(), &[]);
    let keys: BTreeSet<String> = cfg
        .as_object()
        .expect("a JSON object")
        .keys()
        .cloned()
        .collect();
    let not_params = [
        "config",
        "print-config",
        "help",
        "version",
        "quiet",
        "verbose",
    ];

    // The flags as clap defines them …
    let cmd = Cli::command();
    let sub = cmd
        .find_subcommand("decompose")
        .expect("decompose subcommand");
    let from_clap: BTreeSet<String> = sub
        .get_arguments()
        .filter_map(|a| a.get_long())
        .filter(|l| !not_params.contains(l))
        .map(|l| l.replace('-', "_"))
        .collect();
    assert_eq!(keys, from_clap, "--print-config keys vs decompose flags");

    // … and as `decompose --help` prints them (flag lines are indented less than descriptions).
    let r = run(decompose(t.path()).arg("--help"));
    ok(&r);
    let mut from_help = BTreeSet::new();
    for line in r.stdout.lines() {
        let indent = line.len() - line.trim_start().len();
        let s = line.trim_start();
        if indent >= 8 || !s.starts_with('-') {
            continue;
        }
        let Some(i) = s.find("--") else { continue };
        let name: String = s[i + 2..]
            .chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '-')
            .collect();
        if !not_params.contains(&name.as_str()) {
            from_help.insert(name.replace('-', "_"));
        }
    }
    assert_eq!(keys, from_help, "--print-config keys vs `decompose --help`");
    // --print-config prints and exits: nothing is written.
    assert!(
        std::fs::read_dir(t.path()).unwrap().next().is_none(),
        "--print-config wrote files"
    );
}

#[test]
fn config_file_then_flags() {
    let t = tempfile::tempdir().unwrap();
    let defaults = print_config(t.path(), &[]);
    assert_eq!(defaults["iterations"], 8);
    std::fs::write(
        t.path().join("cfg.json"),
        r#"{"iterations": 3, "displays": [0.5, 1.5]}"#,
    )
    .unwrap();
    let c = print_config(t.path(), &["--config", "cfg.json"]);
    assert_eq!(c["iterations"], 3);
    assert_eq!(f64s(&c["displays"]), vec![0.5, 1.5]);
    // Everything the file does not set keeps its default.
    let mut expect = defaults.clone();
    expect["iterations"] = 3.into();
    expect["displays"] = serde_json::json!([0.5, 1.5]);
    assert_eq!(c, expect);
    // Flags override the file, key by key.
    let c = print_config(t.path(), &["--config", "cfg.json", "--iterations", "5"]);
    assert_eq!(c["iterations"], 5);
    assert_eq!(f64s(&c["displays"]), vec![0.5, 1.5]);
}

#[test]
fn config_unknown_key_names_key_and_file() {
    let t = tempfile::tempdir().unwrap();
    std::fs::write(t.path().join("cfg.json"), r#"{"iterationz": 3}"#).unwrap();
    let r = run(decompose(t.path()).args(["--config", "cfg.json", "--print-config"]));
    assert_one_line_error(&r, 2, "iterationz");
    assert!(r.stderr.contains("cfg.json"), "{}", r.stderr);
    assert!(r.stdout.is_empty(), "{}", r.stdout);
    // A wrong type is a config error too.
    std::fs::write(t.path().join("typed.json"), r#"{"iterations": "many"}"#).unwrap();
    let r = run(decompose(t.path()).args(["--config", "typed.json", "--print-config"]));
    assert_one_line_error(&r, 2, "typed.json");
    // So is a missing config file.
    let r = run(decompose(t.path()).args(["--config", "nope.json", "--print-config"]));
    assert_one_line_error(&r, 2, "nope.json");
}

#[test]
fn config_malformed_json_reports_line_and_column() {
    let t = tempfile::tempdir().unwrap();
    std::fs::write(
        t.path().join("cfg.json"),
        "{\n  \"iterations\": 3,\n  \"beta\": ,\n}\n",
    )
    .unwrap();
    let r = run(decompose(t.path()).args(["--config", "cfg.json", "--print-config"]));
    assert_one_line_error(&r, 2, "cfg.json");
    assert!(
        r.stderr.contains("line 3") && r.stderr.contains("column"),
        "{}",
        r.stderr
    );
}

#[test]
fn shipped_config_equals_the_defaults() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/decompose.json");
    let shipped = read_json(&path);
    let t = tempfile::tempdir().unwrap();
    assert_eq!(
        shipped,
        print_config(t.path(), &[]),
        "configs/decompose.json differs from --print-config"
    );
    // Feeding it back changes nothing.
    let c = print_config(t.path(), &["--config", path.to_str().unwrap()]);
    assert_eq!(shipped, c);
}

// ---------------------------------------------------------------------------------------
// Frame sequences
// ---------------------------------------------------------------------------------------

#[test]
fn frame_range_and_step() {
    let t = tempfile::tempdir().unwrap();
    make_sequence(t.path());
    ok(&run(decompose(t.path()).args([
        "-q",
        "--focal-stack",
        "seq/{:04}/",
        "--frames",
        "1-3",
        "-o",
        "all",
    ])));
    let set = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<BTreeSet<_>>();
    assert_eq!(
        frame_dirs(&t.path().join("all")),
        set(&["0001", "0002", "0003"])
    );
    for f in ["0001", "0002", "0003"] {
        assert_displays(&t.path().join("all").join(f));
    }
    // Each frame is decomposed from its own input.
    let d = |f: &str| std::fs::read(t.path().join("all").join(f).join("display_1.png")).unwrap();
    assert_ne!(d("0001"), d("0002"));

    ok(&run(decompose(t.path()).args([
        "-q",
        "--focal-stack",
        "seq/{:04}/",
        "--frames",
        "1-5:2",
        "-o",
        "odd/{:04}/",
    ])));
    assert_eq!(
        frame_dirs(&t.path().join("odd")),
        set(&["0001", "0003", "0005"])
    );
    for f in ["0001", "0003", "0005"] {
        assert_displays(&t.path().join("odd").join(f));
    }
    // Same input, same parameters: the same bytes whichever range the frame was run in.
    assert_eq!(
        std::fs::read(t.path().join("odd/0003/display_1.png")).unwrap(),
        std::fs::read(t.path().join("all/0003/display_1.png")).unwrap()
    );

    // A pattern without --frames is a usage error.
    let r = run(decompose(t.path()).args(["--focal-stack", "seq/{:04}/", "-o", "x"]));
    assert_one_line_error(&r, 2, "--frames");
}

#[test]
fn missing_frame_fails_unless_skip_missing() {
    let t = tempfile::tempdir().unwrap();
    make_sequence(t.path());
    std::fs::remove_dir_all(t.path().join("seq/0002")).unwrap();
    let r = run(decompose(t.path()).args([
        "--focal-stack",
        "seq/{:04}/",
        "--frames",
        "1-3",
        "-o",
        "out",
    ]));
    assert_one_line_error(&r, 1, "seq/0002");
    assert!(r.stderr.contains("frame 2"), "{}", r.stderr);
    assert!(!t.path().join("out/0002").exists());
    assert!(
        !t.path().join("out/0003").exists(),
        "the run went on after a failed frame"
    );

    let r = run(decompose(t.path()).args([
        "--focal-stack",
        "seq/{:04}/",
        "--frames",
        "1-3",
        "--skip-missing",
        "-o",
        "skip",
        "--report",
        "r.json",
    ]));
    ok(&r);
    assert_displays(&t.path().join("skip/0001"));
    assert_displays(&t.path().join("skip/0003"));
    assert!(!t.path().join("skip/0002").exists());
    let rep = read_json(&t.path().join("r.json"));
    let warnings: Vec<&str> = rep["warnings"]
        .as_array()
        .unwrap()
        .iter()
        .map(|w| w.as_str().unwrap())
        .collect();
    assert!(
        warnings
            .iter()
            .any(|w| w.contains("frame 2") && w.contains("seq/0002")),
        "{warnings:?}"
    );
    assert!(
        r.stderr.contains("warning:") && r.stderr.contains("frame 2"),
        "{}",
        r.stderr
    );
    let frames: Vec<(i64, bool)> = rep["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| (f["frame"].as_i64().unwrap(), f["written"] == true))
        .collect();
    assert_eq!(frames, vec![(1, true), (2, false), (3, true)]);
    assert_eq!(rep["frames"][1]["skipped"], "input missing");
}

// ---------------------------------------------------------------------------------------
// Report, resume, atomic outputs, threads
// ---------------------------------------------------------------------------------------

#[test]
fn report_has_timings_objective_and_params() {
    let t = tempfile::tempdir().unwrap();
    make_sequence(t.path());
    let args = [
        "--focal-stack",
        "seq/{:04}/",
        "--frames",
        "1-2",
        "-o",
        "out",
        "--report",
        "r.json",
    ];
    ok(&run(decompose(t.path()).arg("-q").args(args)));
    let rep = read_json(&t.path().join("r.json"));
    let frames = rep["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 2);
    for (i, fr) in frames.iter().enumerate() {
        assert_eq!(fr["frame"], i as i64 + 1);
        // The frame loop's timings (the same keys for every subcommand) and the solver's.
        let timings = fr["timings_s"].as_object().expect("timings_s");
        for (k, v) in ["read_s", "compute_s", "write_s", "total_s"]
            .iter()
            .map(|k| (k.to_string(), fr[k].as_f64()))
            .chain(
                ["precompute", "solve"]
                    .iter()
                    .map(|k| (k.to_string(), timings.get(*k).and_then(Value::as_f64))),
            )
        {
            let v = v.unwrap_or_else(|| panic!("{k}: {fr}"));
            assert!(v.is_finite() && v >= 0.0, "{k} = {v}");
        }
        let solver = fr["solver"].as_array().unwrap();
        assert_eq!(solver.len(), 3, "one solve per colour channel");
        for s in solver {
            assert_eq!(s["solver"], "jacobi");
            let obj = f64s(&s["objective"]);
            // x_0, then one entry per iteration (8 by default).
            assert_eq!(obj.len(), 9, "{obj:?}");
            assert!(obj.iter().all(|v| v.is_finite()));
            for k in 1..obj.len() - 1 {
                assert!(obj[k + 1] <= obj[k], "objective rises at {k}: {obj:?}");
            }
            assert!(obj[8] < obj[0]);
        }
    }
    assert_eq!(rep["params"], print_config(t.path(), &args));
    assert!(rep["warnings"].as_array().unwrap().is_empty());
}

#[test]
fn resume_skips_complete_frames_and_redoes_incomplete_ones() {
    let t = tempfile::tempdir().unwrap();
    make_sequence(t.path());
    let args = [
        "-q",
        "--focal-stack",
        "seq/{:04}/",
        "--frames",
        "1-3",
        "-o",
        "out",
    ];
    ok(&run(decompose(t.path()).args(args)));
    let file = |f: &str, i: usize| {
        t.path()
            .join("out")
            .join(f)
            .join(format!("display_{i}.png"))
    };
    let all: Vec<PathBuf> = ["0001", "0002", "0003"]
        .iter()
        .flat_map(|f| (0..3).map(move |i| file(f, i)))
        .collect();
    let before: Vec<_> = all.iter().map(|p| stamp(p)).collect();
    let original = std::fs::read(file("0002", 1)).unwrap();

    ok(&run(decompose(t.path())
        .args(args)
        .args(["--resume", "--report", "r1.json"])));
    let rep = read_json(&t.path().join("r1.json"));
    let frames = rep["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 3);
    assert!(
        frames.iter().all(|f| f.get("skipped").is_some()),
        "{frames:?}"
    );
    let after: Vec<_> = all.iter().map(|p| stamp(p)).collect();
    assert_eq!(before, after, "--resume rewrote complete frames");

    std::fs::remove_file(file("0002", 1)).unwrap();
    ok(&run(decompose(t.path())
        .args(args)
        .args(["--resume", "--report", "r2.json"])));
    let rep = read_json(&t.path().join("r2.json"));
    let skipped: Vec<bool> = rep["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f.get("skipped").is_some())
        .collect();
    assert_eq!(skipped, vec![true, false, true]);
    assert_eq!(
        std::fs::read(file("0002", 1)).unwrap(),
        original,
        "the recomputed frame differs"
    );
    for (k, p) in all.iter().enumerate() {
        if !p.starts_with(t.path().join("out/0002")) {
            assert_eq!(stamp(p), before[k], "{} was rewritten", p.display());
        }
    }
}

#[test]
fn no_temporary_files_after_success_or_failure() {
    let t = tempfile::tempdir().unwrap();
    make_sequence(t.path());
    ok(&run(decompose(t.path()).args([
        "-q",
        "--focal-stack",
        "seq/{:04}/",
        "--frames",
        "1-2",
        "-o",
        "ok",
        "--write-reconstruction",
        "--report",
        "ok/r.json",
    ])));
    assert_eq!(output_images(&t.path().join("ok")).len(), 2 * (3 + 3));
    assert_eq!(tmp_files(t.path()), Vec::<PathBuf>::new());

    // A failure while loading: frame 2's slice is truncated.
    let f = t.path().join("seq/0002/slice_01.png");
    let b = std::fs::read(&f).unwrap();
    std::fs::write(&f, &b[..b.len() / 2]).unwrap();
    let r = run(decompose(t.path()).args([
        "--focal-stack",
        "seq/{:04}/",
        "--frames",
        "1-2",
        "-o",
        "bad",
        "--report",
        "bad/r.json",
    ]));
    assert_one_line_error(&r, 1, "slice_01.png");
    assert!(r.stderr.contains("frame 2"), "{}", r.stderr);
    assert_eq!(tmp_files(t.path()), Vec::<PathBuf>::new());
    // The report of the failed run is still valid JSON, with the finished frame.
    assert_eq!(
        read_json(&t.path().join("bad/r.json"))["frames"]
            .as_array()
            .unwrap()
            .len(),
        1
    );

    // A failure while writing: display_1.png cannot be renamed over a directory.
    std::fs::create_dir_all(t.path().join("blocked/display_1.png/x")).unwrap();
    let r = run(decompose(t.path()).args(["--focal-stack", "seq/0001", "-o", "blocked"]));
    assert_one_line_error(&r, 1, "display_1.png");
    assert_eq!(tmp_files(t.path()), Vec::<PathBuf>::new());
}

#[test]
fn thread_count_does_not_change_the_bytes() {
    let t = tempfile::tempdir().unwrap();
    // The embedded 256×256 scene spans many reduction chunks; EXR keeps every bit of f32.
    for (format, conv, solver) in [
        ("png", "auto", "jacobi"),
        ("exr", "fft", "jacobi"),
        ("exr", "auto", "admm"),
    ] {
        let mut outs = Vec::new();
        for threads in ["1", "3"] {
            let out = format!("{solver}_{conv}_{format}_{threads}");
            let report = format!("{out}.json");
            let r = run(decompose(t.path()).env("RAYON_NUM_THREADS", threads).args([
                "-q",
                "--iterations",
                "4",
                "--format",
                format,
                "--conv",
                conv,
                "--solver",
                solver,
                "-o",
                &out,
                "--report",
                &report,
            ]));
            ok(&r);
            assert_eq!(
                read_json(&t.path().join(&report))["threads"].as_u64(),
                Some(threads.parse().unwrap())
            );
            let files: Vec<Vec<u8>> = (0..3)
                .map(|i| {
                    std::fs::read(t.path().join(&out).join(format!("display_{i}.{format}")))
                        .unwrap()
                })
                .collect();
            outs.push(files);
        }
        for (i, (one, three)) in outs[0].iter().zip(&outs[1]).enumerate() {
            assert!(
                one == three,
                "display_{i}.{format} (--solver {solver} --conv {conv}) differs between 1 and 3 threads"
            );
        }
    }
}

/// The benchmarks live in `iterfx-bench` (bench/): `iterfx` lists no `bench` subcommand and
/// refuses one as a usage error.
#[test]
fn the_iterfx_binary_has_no_benchmarks() {
    let r = crate::util::run(crate::util::bin().arg("--help"));
    assert_eq!(r.code, 0);
    let commands: Vec<&str> = r
        .stdout
        .lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next())
        .collect();
    assert!(
        commands.contains(&"upres") && commands.contains(&"demo"),
        "{commands:?}"
    );
    assert!(!commands.contains(&"bench"), "{commands:?}");
    let r = crate::util::run(crate::util::bin().args(["bench", "upres", "--quick"]));
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(
        r.stderr.contains("unrecognized subcommand 'bench'"),
        "{}",
        r.stderr
    );
}

#[test]
fn documented_help_is_current() {
    // docs/cli-help.md holds the --help text of every subcommand; regenerate with
    // `ITERFX_UPDATE_HELP=1 cargo test --release documented_help_is_current`.
    let mut doc = String::from(
        "# `iterfx --help`\n\nGenerated from the binary (see tests/integration/pipeline_cli.rs); do not edit.\n",
    );
    for sub in [
        None,
        Some("decompose"),
        Some("upres"),
        Some("smoke"),
        Some("smoke basis"),
        Some("focal-stack"),
        Some("demo"),
        Some("diff"),
    ] {
        let mut cmd = crate::util::bin();
        if let Some(s) = sub {
            cmd.args(s.split(' '));
        }
        let r = crate::util::run(cmd.arg("--help").env("COLUMNS", "100"));
        assert_eq!(r.code, 0);
        let title = sub
            .map(|s| format!("iterfx {s}"))
            .unwrap_or_else(|| "iterfx".into());
        doc.push_str(&format!(
            "\n## `{title} --help`\n\n```text\n{}```\n",
            r.stdout
        ));
    }
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/cli-help.md");
    if std::env::var_os("ITERFX_UPDATE_HELP").is_some() {
        std::fs::write(&path, &doc).unwrap();
    }
    let have = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        have == doc,
        "docs/cli-help.md is stale: rerun with ITERFX_UPDATE_HELP=1"
    );
}
