//! `iterfx diff A B`: compares two outputs (files or directories) within tolerances and
//! exits 0 (same within tolerance), 1 (different) or 2 (trouble: usage, a missing or
//! unreadable file), as `cmp` and `diff` do. The comparisons are [`crate::diff`]'s; this
//! module pairs the files, prints one line per pair (or `--json`) and picks the exit code.
//! The CI pattern it serves is in docs/diff.md.

use crate::diff::{self, Check, Comparison, Kind, Metric, Metrics, Options, Tolerances};
use serde_json::{json, Map, Value};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Compare two outputs within tolerances: exit 0 same, 1 different, 2 trouble.
///
/// A and B are two files of the same kind or two directories (files paired by relative
/// path, recursively; a file on one side only is a difference). Point sets (.ply, .vtk,
/// .vtu, .vtp, .bgeo, .xyz): counts, Chamfer and Hausdorff distances, per-id attribute RMS.
/// Images (.png, .exr): RMSE, PSNR, max abs. JSON (.json, .jsonl, e.g. report.json):
/// every number by path, relative difference; timings, provenance and paths ignored.
/// Anything else: bytes. Every metric is exact by default (docs/diff.md).
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The reference output (file or directory), e.g. the last release's.
    #[arg(value_name = "A")]
    pub a: PathBuf,
    /// The output to check (same kind as A), e.g. the new release's.
    #[arg(value_name = "B")]
    pub b: PathBuf,
    /// Accept a metric up to VALUE (psnr: down to VALUE dB): count, chamfer, hausdorff,
    /// attr_rms, rmse, psnr, max_abs, rel, abs. Repeatable or comma-separated, e.g.
    /// --tolerance chamfer=0.01,hausdorff=0.05. Naming one metric of points (chamfer,
    /// hausdorff, attr_rms), images (rmse, psnr, max_abs) or JSON (rel, abs) checks only
    /// the named ones of that kind; unnamed kinds stay exact [default: every metric 0].
    #[arg(short, long, value_name = "METRIC=VALUE")]
    pub tolerance: Vec<String>,
    /// Particle spacing: Chamfer, Hausdorff and per-id position RMS (and their tolerances)
    /// in units of L [default: the files' own length units].
    #[arg(long, value_name = "L")]
    pub lambda: Option<f64>,
    /// Print one JSON document (metrics, tolerances and verdict per pair) instead of the
    /// table.
    #[arg(long)]
    pub json: bool,
    /// Compare timings in JSON (keys ending in _s, times, timings, …) too.
    #[arg(long)]
    pub include_timings: bool,
    /// Compare provenance (version, git, command_line, threads, fingerprint, dates, hosts)
    /// and path strings (input, output, outputs, dir, report, …) in JSON too.
    #[arg(long)]
    pub include_provenance: bool,
    /// Ignore JSON keys whose name or path matches PATTERN (`*`, `?`), e.g.
    /// 'frames[*].stats.ghosts' (repeatable).
    #[arg(long, value_name = "PATTERN")]
    pub ignore_key: Vec<String>,
    /// Skip files and directories whose name or relative path matches PATTERN (`*`, `?`),
    /// e.g. 'checkpoint*.bin' (repeatable).
    #[arg(short = 'x', long, value_name = "PATTERN")]
    pub exclude: Vec<String>,
    /// Also compare hidden entries (names starting with '.', such as iterfx's .iterfx/ run
    /// bookkeeping).
    #[arg(long)]
    pub hidden: bool,
}

/// The outcome of one pair.
#[derive(Debug)]
enum Outcome {
    Compared(Box<Comparison>),
    /// The file exists only under A (`true`) or only under B.
    OnlyIn(bool),
    Error(String),
}

/// One line of the result: a relative path (or A's path for two files) and its outcome.
#[derive(Debug)]
struct Pair {
    path: String,
    kind: Kind,
    outcome: Outcome,
}

impl Pair {
    fn verdict(&self) -> &'static str {
        match &self.outcome {
            Outcome::Compared(c) if c.pass() => "pass",
            Outcome::Compared(_) | Outcome::OnlyIn(_) => "fail",
            Outcome::Error(_) => "error",
        }
    }
}

/// Runs the comparison, prints the result and returns the exit code; errors print as one
/// `error:` line each on stderr.
pub fn run(args: &Args) -> ExitCode {
    match compare(args) {
        Ok((pairs, opts)) => {
            for p in &pairs {
                if let Outcome::Error(e) = &p.outcome {
                    eprintln!("error: {e}");
                }
            }
            let code = exit_code(&pairs);
            if args.json {
                let doc = json_document(args, &opts, &pairs, code);
                println!("{}", serde_json::to_string_pretty(&doc).unwrap_or_default());
            } else {
                print!("{}", table(&pairs));
            }
            ExitCode::from(code)
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

/// 2 when any pair could not be compared, else 1 when any differs, else 0.
fn exit_code(pairs: &[Pair]) -> u8 {
    if pairs.iter().any(|p| p.verdict() == "error") {
        2
    } else if pairs.iter().any(|p| p.verdict() == "fail") {
        1
    } else {
        0
    }
}

/// The options, then every pair compared; `Err` for trouble before any pair (usage).
fn compare(args: &Args) -> Result<(Vec<Pair>, Options), String> {
    let tolerances = Tolerances::parse(&args.tolerance)?;
    if let Some(l) = args.lambda {
        if !(l.is_finite() && l > 0.0) {
            return Err(format!("--lambda: {l} is not a positive length"));
        }
    }
    let opts = Options {
        tolerances,
        lambda: args.lambda,
        keys: diff::report::KeyFilter {
            include_timings: args.include_timings,
            include_provenance: args.include_provenance,
            ignore: args.ignore_key.clone(),
        },
    };
    let is_dir = |p: &Path| -> Result<bool, String> {
        std::fs::metadata(p)
            .map(|m| m.is_dir())
            .map_err(|e| crate::io::IoError::read(p, "inspect", e).to_string())
    };
    let (da, db) = (is_dir(&args.a)?, is_dir(&args.b)?);
    let pairs = match (da, db) {
        (true, true) => compare_dirs(&args.a, &args.b, args, &opts)?,
        (false, false) => {
            let (ka, kb) = (diff::kind_of(&args.a), diff::kind_of(&args.b));
            if ka != kb {
                return Err(format!(
                    "{} ({}) and {} ({}) are not of the same kind",
                    args.a.display(),
                    ka.name(),
                    args.b.display(),
                    kb.name()
                ));
            }
            vec![pair(
                args.a.display().to_string(),
                &args.a,
                &args.b,
                ka,
                &opts,
            )]
        }
        _ => {
            let (dir, file) = if da {
                (&args.a, &args.b)
            } else {
                (&args.b, &args.a)
            };
            return Err(format!(
                "{} is a directory but {} is a file (compare two files or two directories)",
                dir.display(),
                file.display()
            ));
        }
    };
    Ok((pairs, opts))
}

fn compare_dirs(a: &Path, b: &Path, args: &Args, opts: &Options) -> Result<Vec<Pair>, String> {
    let walk = diff::WalkOptions {
        exclude: args.exclude.clone(),
        hidden: args.hidden,
    };
    let fa = diff::walk(a, &walk).map_err(|e| e.to_string())?;
    let fb = diff::walk(b, &walk).map_err(|e| e.to_string())?;
    let mut names: Vec<&String> = fa.keys().chain(fb.keys()).collect();
    names.sort();
    names.dedup();
    let pairs = names
        .into_iter()
        .map(|rel| {
            let kind = diff::kind_of(Path::new(rel));
            match (fa.get(rel), fb.get(rel)) {
                (Some(pa), Some(pb)) => pair(rel.clone(), pa, pb, kind, opts),
                (side_a, _) => Pair {
                    path: rel.clone(),
                    kind,
                    outcome: Outcome::OnlyIn(side_a.is_some()),
                },
            }
        })
        .collect();
    Ok(pairs)
}

fn pair(path: String, a: &Path, b: &Path, kind: Kind, opts: &Options) -> Pair {
    match diff::compare_files(a, b, kind, opts) {
        Ok(c) => Pair {
            path,
            kind: c.kind,
            outcome: Outcome::Compared(Box::new(c)),
        },
        Err(e) => Pair {
            path,
            kind,
            outcome: Outcome::Error(e),
        },
    }
}

/// A number for people: `0`, `inf`, integers as such, else 4 significant digits.
fn show(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if v.is_infinite() {
        if v > 0.0 { "inf" } else { "-inf" }.into()
    } else if v.fract() == 0.0 && v.abs() < 1e9 {
        format!("{v}")
    } else if (1e-3..1e4).contains(&v.abs()) {
        format!("{v:.4}")
    } else {
        format!("{v:.3e}")
    }
}

/// `chamfer 1.2e-3` or, failing, `chamfer 1.2e-3 (> 1.0e-3)`; counts as `count A/B`.
fn show_check(c: &Check, m: &Metrics) -> String {
    if let (Metric::Count, Metrics::Points(p)) = (c.metric, m) {
        let mut s = format!("count {}/{}", p.count_a, p.count_b);
        if !c.pass {
            s.push_str(&format!(
                " (differ by {} > {})",
                show(c.value),
                show(c.limit)
            ));
        }
        return s;
    }
    let unit = if c.metric == Metric::Psnr { " dB" } else { "" };
    let mut s = format!("{} {}{unit}", c.label, show(c.value));
    if !c.pass {
        let op = if c.metric.is_minimum() { "<" } else { ">" };
        s.push_str(&format!(" ({op} {})", show(c.limit)));
    }
    s
}

/// Metrics shown although unchecked (PSNR under the exact default, counts).
fn details(c: &Comparison) -> Vec<String> {
    let mut out = Vec::new();
    let checked = |m: Metric| c.checks.iter().any(|k| k.metric == m);
    match &c.metrics {
        Metrics::Points(m) => {
            for (metric, v) in [
                (Metric::Chamfer, m.chamfer()),
                (Metric::Hausdorff, m.hausdorff()),
            ] {
                if !checked(metric) {
                    out.push(format!("{} {}", metric.name(), show(v)));
                }
            }
        }
        Metrics::Image(m) => {
            if let Some(v) = m.values {
                for (metric, v) in [(Metric::Rmse, v.rmse), (Metric::Psnr, v.psnr)] {
                    if !checked(metric) {
                        let unit = if metric == Metric::Psnr { " dB" } else { "" };
                        out.push(format!("{} {}{unit}", metric.name(), show(v)));
                    }
                }
            }
        }
        Metrics::Report(m) => out.push(format!("{} numbers, {} ignored", m.numbers, m.ignored)),
        Metrics::Bytes(m) if m.first_difference.is_none() => {
            out.push(format!("identical ({} bytes)", m.size_a))
        }
        Metrics::Bytes(_) => {}
    }
    out
}

/// The human table: one line per pair, then a summary line.
fn table(pairs: &[Pair]) -> String {
    let width = pairs
        .iter()
        .map(|p| p.path.chars().count())
        .max()
        .unwrap_or(0);
    let mut s = String::new();
    for p in pairs {
        let text = match &p.outcome {
            Outcome::OnlyIn(true) => "only in A".to_string(),
            Outcome::OnlyIn(false) => "only in B".to_string(),
            Outcome::Error(e) => e.clone(),
            Outcome::Compared(c) => {
                let mut parts: Vec<String> =
                    c.checks.iter().map(|k| show_check(k, &c.metrics)).collect();
                parts.extend(details(c));
                parts.extend(c.problems.iter().cloned());
                parts.extend(c.notes.iter().map(|n| format!("note: {n}")));
                parts.join("  ")
            }
        };
        s.push_str(&format!(
            "{:<5}  {:<6}  {:<width$}  {text}\n",
            p.verdict().to_ascii_uppercase(),
            p.kind.name(),
            p.path
        ));
    }
    let count = |v: &str| pairs.iter().filter(|p| p.verdict() == v).count();
    let (pass, fail, error) = (count("pass"), count("fail"), count("error"));
    let verdict = match exit_code(pairs) {
        0 => "same",
        1 => "different",
        _ => "error",
    };
    s.push_str(&format!(
        "{verdict}: {} file(s): {pass} pass, {fail} fail, {error} error(s)\n",
        pairs.len()
    ));
    s
}

/// A JSON number, or `"inf"`, `"-inf"`, `"nan"` for what JSON cannot hold.
fn num(v: f64) -> Value {
    if v.is_finite() {
        json!(v)
    } else if v.is_nan() {
        json!("nan")
    } else if v > 0.0 {
        json!("inf")
    } else {
        json!("-inf")
    }
}

/// At most this many entries of a list in the JSON document (the count says how many).
const JSON_LIST_MAX: usize = 100;

fn metrics_json(m: &Metrics) -> Value {
    match m {
        Metrics::Points(m) => {
            let mut o = json!({
                "count_a": m.count_a, "count_b": m.count_b,
                "count_difference": m.count_difference(),
                "chamfer": num(m.chamfer()), "hausdorff": num(m.hausdorff()),
                "mean_a_to_b": num(m.mean_ab), "mean_b_to_a": num(m.mean_ba),
                "max_a_to_b": num(m.max_ab), "max_b_to_a": num(m.max_ba),
            });
            if let Some(id) = &m.by_id {
                let rms: Map<String, Value> = id
                    .rms
                    .iter()
                    .map(|(k, v)| (k.to_string(), num(*v)))
                    .collect();
                o["by_id"] = json!({
                    "matched": id.matched, "only_a": id.only_a, "only_b": id.only_b,
                    "rms": rms, "note": id.note,
                });
            }
            o
        }
        Metrics::Image(m) => {
            let shape = |(w, h, c): (usize, usize, usize)| json!([w, h, c]);
            let mut o = json!({"shape_a": shape(m.shape_a), "shape_b": shape(m.shape_b)});
            if let Some(v) = m.values {
                o["rmse"] = num(v.rmse);
                o["psnr"] = num(v.psnr);
                o["max_abs"] = num(v.max_abs);
            }
            o
        }
        Metrics::Report(m) => report_json(m),
        Metrics::Bytes(m) => json!({
            "size_a": m.size_a, "size_b": m.size_b, "first_difference": m.first_difference,
        }),
    }
}

fn report_json(m: &diff::report::ReportMetrics) -> Value {
    let first = |v: &[String]| v.iter().take(JSON_LIST_MAX).cloned().collect::<Vec<_>>();
    let over: Vec<Value> = m
        .over
        .iter()
        .take(JSON_LIST_MAX)
        .map(|d| json!({"path": d.path, "a": d.a, "b": d.b, "rel": d.rel, "abs": d.abs}))
        .collect();
    let mismatched: Vec<Value> = m
        .mismatched
        .iter()
        .take(JSON_LIST_MAX)
        .map(|(p, a, b)| json!({"path": p, "a": a, "b": b}))
        .collect();
    json!({
        "numbers": m.numbers, "ignored": m.ignored,
        "max_rel": m.max_rel, "max_rel_at": m.max_rel_at,
        "over_count": m.over.len(), "over": over,
        "only_a_count": m.only_a.len(), "only_a": first(&m.only_a),
        "only_b_count": m.only_b.len(), "only_b": first(&m.only_b),
        "mismatched_count": m.mismatched.len(), "mismatched": mismatched,
    })
}

fn pair_json(p: &Pair) -> Value {
    let mut o = json!({"path": p.path, "kind": p.kind.name(), "verdict": p.verdict()});
    match &p.outcome {
        Outcome::OnlyIn(a) => o["only_in"] = json!(if *a { "a" } else { "b" }),
        Outcome::Error(e) => o["error"] = json!(e),
        Outcome::Compared(c) => {
            o["metrics"] = metrics_json(&c.metrics);
            o["checks"] = c
                .checks
                .iter()
                .map(|k| {
                    json!({"metric": k.metric.name(), "label": k.label, "value": num(k.value),
                           "limit": num(k.limit), "minimum": k.metric.is_minimum(), "pass": k.pass})
                })
                .collect();
            o["problems"] = json!(c.problems);
            o["notes"] = json!(c.notes);
        }
    }
    o
}

fn json_document(args: &Args, opts: &Options, pairs: &[Pair], code: u8) -> Value {
    let tolerance: Map<String, Value> = Metric::ALL
        .iter()
        .map(|&m| {
            let l = opts.tolerances.limit(m).map_or(Value::Null, num);
            (m.name().to_string(), l)
        })
        .collect();
    let count = |v: &str| pairs.iter().filter(|p| p.verdict() == v).count();
    let verdict = ["same", "different", "error"][code as usize];
    json!({
        "tool": "iterfx diff",
        "a": args.a.display().to_string(),
        "b": args.b.display().to_string(),
        "lambda": args.lambda,
        "tolerance": tolerance,
        "verdict": verdict,
        "exit_code": code,
        "summary": {"files": pairs.len(), "pass": count("pass"), "fail": count("fail"),
                    "error": count("error")},
        "pairs": pairs.iter().map(pair_json).collect::<Vec<_>>(),
    })
}
