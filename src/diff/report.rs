//! JSON differences for `iterfx diff`: every leaf of two documents (e.g. two `report.json`
//! files of `pipeline::report`) by its path, numbers by relative difference.
//!
//! Leaves are named by path, `frames[3].stats.deleted`. Two numbers a, b differ by
//! rel = |a − b| / max(|a|, |b|, 1e-300) and abs = |a − b|; they agree when rel ≤ `rel` or
//! abs ≤ `abs` (each limit only when checked; both exact by default, see
//! [`super::Tolerances`]). Strings, booleans and nulls must be equal; a leaf whose type
//! differs, a key on one side only and an array element past the other's end are
//! differences whatever the tolerances.
//!
//! Ignored by default (by key name, the last name on the path; every leaf below an ignored
//! key is ignored):
//!
//! - timings: names ending in `_s`, `_ms`, `_us`, `_ns` or `_seconds`, and `times`,
//!   `timings`, `seconds`, `elapsed`, `duration` — what the reports of `upres`, `smoke` and
//!   `decompose` use for wall-clock times (`compute_s`, `times`, `timings_s`). Not `time`:
//!   smoke's frames hold the simulated time there, a result;
//! - provenance: [`PROVENANCE`] (`version`, `git`, `command_line`, `threads`, `fingerprint`,
//!   dates and hosts);
//! - paths: string values under [`PATH_KEYS`] (`input`, `output`, `outputs`, `dir`, …).
//!
//! [`KeyFilter`] brings timings or provenance back and ignores more keys.

use serde_json::Value;

use super::glob_match;

/// Key names whose subtree is provenance: who ran what, where and when.
pub const PROVENANCE: [&str; 13] = [
    "version",
    "git",
    "git_hash",
    "commit",
    "command_line",
    "argv",
    "threads",
    "fingerprint",
    "date",
    "timestamp",
    "hostname",
    "host",
    "pid",
];

/// Key names whose string values are file paths.
pub const PATH_KEYS: [&str; 11] = [
    "input",
    "inputs",
    "output",
    "outputs",
    "output_dir",
    "dir",
    "report",
    "path",
    "file",
    "files",
    "dictionary",
];

const TIMING_SUFFIXES: [&str; 5] = ["_s", "_ms", "_us", "_ns", "_seconds"];
/// (Not `time`: smoke's frame entries hold the simulated time under it.)
const TIMING_NAMES: [&str; 5] = ["times", "timings", "seconds", "elapsed", "duration"];

/// Which leaves are compared.
#[derive(Clone, Debug, Default)]
pub struct KeyFilter {
    /// Compare timings too.
    pub include_timings: bool,
    /// Compare provenance and paths too.
    pub include_provenance: bool,
    /// More keys to ignore: patterns ([`glob_match`]) matched against a key's name and
    /// against the path of the leaf or object (`frames[*].stats.ghosts`).
    pub ignore: Vec<String>,
}

impl KeyFilter {
    /// Whether the subtree at `path`, under key `name`, holding `value`, is ignored.
    fn ignores(&self, name: &str, path: &str, value: &Value) -> bool {
        let lower = name.to_ascii_lowercase();
        if !self.include_timings
            && (TIMING_NAMES.contains(&lower.as_str())
                || TIMING_SUFFIXES.iter().any(|s| lower.ends_with(s)))
        {
            return true;
        }
        if !self.include_provenance {
            if PROVENANCE.contains(&lower.as_str()) {
                return true;
            }
            let stringy = match value {
                Value::String(_) => true,
                Value::Array(a) => a.iter().all(Value::is_string),
                _ => false,
            };
            if stringy && PATH_KEYS.contains(&lower.as_str()) {
                return true;
            }
        }
        self.ignore
            .iter()
            .any(|p| glob_match(p, name) || glob_match(p, path))
    }
}

/// Limits of a number's difference: `None` is unchecked.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct NumberLimits {
    pub rel: Option<f64>,
    pub abs: Option<f64>,
}

impl NumberLimits {
    fn accepts(&self, rel: f64, abs: f64) -> bool {
        let within = |l: Option<f64>, v: f64| l.is_some_and(|l| v <= l);
        (self.rel.is_none() && self.abs.is_none()) || within(self.rel, rel) || within(self.abs, abs)
    }
}

/// Two numbers that differ.
#[derive(Clone, Debug, PartialEq)]
pub struct NumberDiff {
    pub path: String,
    pub a: f64,
    pub b: f64,
    pub rel: f64,
    pub abs: f64,
}

/// The comparison of two documents.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ReportMetrics {
    /// Numbers compared (present on both sides, not ignored).
    pub numbers: usize,
    /// Leaves ignored (timings, provenance, paths, `--ignore`).
    pub ignored: usize,
    /// Numbers beyond the limits, in document order.
    pub over: Vec<NumberDiff>,
    /// The largest relative difference of any compared number, and where.
    pub max_rel: f64,
    pub max_rel_at: Option<String>,
    /// Paths present in A only / in B only.
    pub only_a: Vec<String>,
    pub only_b: Vec<String>,
    /// Leaves that differ in type or in a non-numeric value: `(path, a, b)` as compact JSON.
    pub mismatched: Vec<(String, String, String)>,
}

impl ReportMetrics {
    /// Whether nothing differs beyond the limits.
    pub fn same(&self) -> bool {
        self.over.is_empty()
            && self.only_a.is_empty()
            && self.only_b.is_empty()
            && self.mismatched.is_empty()
    }
}

/// The relative difference |a − b| / max(|a|, |b|, 1e-300).
pub fn relative_difference(a: f64, b: f64) -> f64 {
    if a == b {
        return 0.0;
    }
    (a - b).abs() / a.abs().max(b.abs()).max(1e-300)
}

/// Compares two documents leaf by leaf.
pub fn compare(a: &Value, b: &Value, filter: &KeyFilter, limits: NumberLimits) -> ReportMetrics {
    let mut m = ReportMetrics::default();
    walk(a, b, "", "", filter, limits, &mut m);
    m
}

/// Parses `.jsonl` text (one document per non-blank line) into an array of the documents;
/// errors name the line.
pub fn parse_json_lines(text: &str) -> Result<Value, String> {
    let mut docs = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        docs.push(serde_json::from_str(line).map_err(|e| format!("line {}: {e}", i + 1))?);
    }
    Ok(Value::Array(docs))
}

/// Leaves under a value (the count of what a one-sided or ignored key stands for).
fn leaves(v: &Value) -> usize {
    match v {
        Value::Object(o) => o.values().map(leaves).sum(),
        Value::Array(a) => a.iter().map(leaves).sum(),
        _ => 1,
    }
}

fn walk(
    a: &Value,
    b: &Value,
    path: &str,
    name: &str,
    filter: &KeyFilter,
    limits: NumberLimits,
    m: &mut ReportMetrics,
) {
    if !path.is_empty() && (filter.ignores(name, path, a) || filter.ignores(name, path, b)) {
        m.ignored += leaves(a).max(leaves(b));
        return;
    }
    match (a, b) {
        (Value::Object(oa), Value::Object(ob)) => {
            for (k, va) in oa {
                let p = join_key(path, k);
                match ob.get(k) {
                    Some(vb) => walk(va, vb, &p, k, filter, limits, m),
                    None if filter.ignores(k, &p, va) => m.ignored += leaves(va),
                    None => m.only_a.push(p),
                }
            }
            for (k, vb) in ob {
                if !oa.contains_key(k) {
                    let p = join_key(path, k);
                    if filter.ignores(k, &p, vb) {
                        m.ignored += leaves(vb);
                    } else {
                        m.only_b.push(p);
                    }
                }
            }
        }
        (Value::Array(xa), Value::Array(xb)) => {
            for (i, (va, vb)) in xa.iter().zip(xb).enumerate() {
                // Elements keep their array's key name (`regularisation_stages_s[2]`).
                walk(va, vb, &format!("{path}[{i}]"), name, filter, limits, m);
            }
            let n = xa.len().min(xb.len());
            m.only_a
                .extend((n..xa.len()).map(|i| format!("{path}[{i}]")));
            m.only_b
                .extend((n..xb.len()).map(|i| format!("{path}[{i}]")));
        }
        (Value::Number(na), Value::Number(nb)) => {
            m.numbers += 1;
            // Integers beyond 2⁵³ compare exactly, not through f64.
            let exact = match (na.as_i64(), nb.as_i64(), na.as_u64(), nb.as_u64()) {
                (Some(x), Some(y), _, _) => Some(x == y),
                (_, _, Some(x), Some(y)) => Some(x == y),
                _ => None,
            };
            if exact == Some(true) {
                return;
            }
            let (x, y) = (
                na.as_f64().unwrap_or(f64::NAN),
                nb.as_f64().unwrap_or(f64::NAN),
            );
            let (rel, abs) = (relative_difference(x, y), (x - y).abs());
            let rel = if exact == Some(false) && rel == 0.0 {
                f64::MIN_POSITIVE
            } else {
                rel
            };
            if rel > m.max_rel {
                m.max_rel = rel;
                m.max_rel_at = Some(path.to_string());
            }
            if rel > 0.0 && !limits.accepts(rel, abs) {
                m.over.push(NumberDiff {
                    path: path.to_string(),
                    a: x,
                    b: y,
                    rel,
                    abs,
                });
            }
        }
        _ if a == b => {}
        _ => m
            .mismatched
            .push((path.to_string(), a.to_string(), b.to_string())),
    }
}

fn join_key(path: &str, key: &str) -> String {
    if path.is_empty() {
        key.to_string()
    } else {
        format!("{path}.{key}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    const EXACT: NumberLimits = NumberLimits {
        rel: Some(0.0),
        abs: None,
    };

    /// What the subcommands' reports look like (upres, decompose, smoke keys).
    fn report(deleted: i64, ghosts: f64, t: f64) -> Value {
        json!({
            "tool": "iterfx upres", "version": "0.1.0", "git": "371dc986d1",
            "command_line": ["iterfx", "upres", "-o", "out1"], "threads": 2,
            "params": {"output": "out1", "density": 20.0, "input": null},
            "run": {"fingerprint": "63b05909004d51eb", "config": {"dir": "out1"}},
            "frames": [{
                "frame": 4, "time": 0.25, "compute_s": t, "elapsed_s": 2.0 * t,
                "outputs": ["out1/surface_0004.ply"],
                "stats": {"deleted": deleted, "ghosts": ghosts, "regularisation_stages_s": [t, t]},
                "times": {"solve": t}, "timings_s": {"encode": t},
                "eye_pose": {"offset_m": [0.0, 0.001]}
            }],
            "total_s": 3.0 * t, "complete": true
        })
    }

    #[test]
    fn timings_provenance_and_paths_are_ignored_by_default() {
        let mut b = report(59151, 1047.0, 0.7);
        b["command_line"][3] = json!("out2");
        b["params"]["output"] = json!("out2");
        b["run"]["config"]["dir"] = json!("out2");
        b["frames"][0]["outputs"][0] = json!("out2/surface_0004.ply");
        b["git"] = json!("0123456789");
        b["threads"] = json!(16);
        let a = report(59151, 1047.0, 1.9);
        let m = compare(&a, &b, &KeyFilter::default(), EXACT);
        assert!(m.same(), "{m:?}");
        // frame, time, density, deleted, ghosts and offset_m's two (`input` is null,
        // `complete` a bool).
        assert_eq!(m.numbers, 7);
        assert!(m.max_rel_at.is_none());

        let all = KeyFilter {
            include_timings: true,
            include_provenance: true,
            ignore: vec![],
        };
        let m = compare(&a, &b, &all, EXACT);
        let paths: Vec<&str> = m.over.iter().map(|d| d.path.as_str()).collect();
        assert_eq!(
            paths,
            [
                "frames[0].compute_s",
                "frames[0].elapsed_s",
                "frames[0].stats.regularisation_stages_s[0]",
                "frames[0].stats.regularisation_stages_s[1]",
                "frames[0].times.solve",
                "frames[0].timings_s.encode",
                "threads",
                "total_s"
            ]
        );
        assert_eq!(m.mismatched.len(), 5, "{:?}", m.mismatched);
    }

    #[test]
    fn relative_differences_against_limits() {
        let a = report(59151, 1047.0, 1.0);
        let b = report(59152, 1047.0 * (1.0 + 1e-9), 1.0);
        let m = compare(&a, &b, &KeyFilter::default(), EXACT);
        assert_eq!(m.over.len(), 2);
        let d = &m.over[0];
        assert_eq!(d.path, "frames[0].stats.deleted");
        assert_eq!((d.a, d.b, d.abs), (59151.0, 59152.0, 1.0));
        assert_eq!(d.rel, 1.0 / 59152.0);
        assert_eq!(m.max_rel_at.as_deref(), Some("frames[0].stats.deleted"));
        let ghosts = &m.over[1];
        assert!((ghosts.rel - 1e-9 / (1.0 + 1e-9)).abs() < 1e-15);
        // rel 1e-6 accepts ghosts, not deleted; abs 1 accepts deleted too.
        let lim = |rel, abs| NumberLimits { rel, abs };
        let m = compare(&a, &b, &KeyFilter::default(), lim(Some(1e-6), None));
        assert_eq!(m.over.len(), 1);
        let m = compare(&a, &b, &KeyFilter::default(), lim(Some(1e-6), Some(1.0)));
        assert!(m.same());
        let m = compare(&a, &b, &KeyFilter::default(), lim(None, Some(0.5)));
        assert_eq!(m.over.len(), 1);
        assert_eq!(relative_difference(0.0, 0.0), 0.0);
        assert_eq!(relative_difference(0.0, 1e-20), 1.0);
        assert_eq!(relative_difference(-2.0, 2.0), 2.0);
    }

    #[test]
    fn structure_differences_always_count() {
        let a = json!({"x": 1, "s": "jacobi", "arr": [1, 2, 3], "only_a": {"p": 1, "q": 2},
                       "t": true, "n": null});
        let b = json!({"x": "1", "s": "admm", "arr": [1, 2], "only_b": 0, "t": false, "n": 0});
        let loose = NumberLimits {
            rel: Some(1.0),
            abs: Some(1e9),
        };
        let m = compare(&a, &b, &KeyFilter::default(), loose);
        assert_eq!(m.only_a, ["arr[2]", "only_a"]);
        assert_eq!(m.only_b, ["only_b"]);
        let mis: Vec<&str> = m.mismatched.iter().map(|x| x.0.as_str()).collect();
        assert_eq!(mis, ["n", "s", "t", "x"]);
        assert!(!m.same());
        // --ignore by name or by path pattern.
        let f = KeyFilter {
            ignore: vec!["only_*".into(), "arr".into(), "s".into(), "t".into()],
            ..KeyFilter::default()
        };
        let m = compare(&a, &b, &f, loose);
        assert!(m.only_a.is_empty() && m.only_b.is_empty());
        assert_eq!(m.mismatched.len(), 2);
    }

    #[test]
    fn big_integers_compare_exactly() {
        let a = json!({"seed": 9007199254740993u64});
        let b = json!({"seed": 9007199254740992u64});
        let m = compare(&a, &b, &KeyFilter::default(), EXACT);
        assert_eq!(m.over.len(), 1);
        assert!(compare(&a, &a, &KeyFilter::default(), EXACT).same());
    }

    #[test]
    fn json_lines() {
        let v = parse_json_lines("{\"frame\": 1}\n\n{\"frame\": 2}\n").unwrap();
        assert_eq!(v, json!([{"frame": 1}, {"frame": 2}]));
        let e = parse_json_lines("{\"frame\": 1}\n{\"frame\": \n").unwrap_err();
        assert!(e.starts_with("line 2: "), "{e}");
    }
}
