//! Regression comparison of two outputs (`iterfx diff A B`, docs/diff.md): files or
//! directories of the same kind, with a tolerance per metric.
//!
//! A file's kind follows its name (see [`kind_of`]): point sets through
//! [`crate::io::particles::read_particles`] ([`points`]), images through
//! [`crate::io::image::read_image`] ([`image`]), `.json` / `.jsonl` documents number by
//! number ([`report`]), anything else byte for byte. Two directories are paired by relative
//! path, recursively; a file on one side only is a difference.
//!
//! Every metric is exact by default (iterfx's outputs are deterministic: the same inputs
//! give the same bits on any thread count), so a default run answers "did anything change";
//! [`Tolerances`] loosens one metric at a time. Structural differences (point or image
//! sizes, attributes or keys on one side only, unequal strings) always count.

pub mod image;
pub mod points;
pub mod report;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};

use crate::io::IoError;

/// What a file is compared as.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// A particle frame (`.ply`, `.vtk`, `.vtu`, `.vtp`, `.bgeo[.gz]`, `.bhclassic[.gz]`,
    /// `.xyz`, `.txt`).
    Points,
    /// A PNG or EXR image.
    Image,
    /// A JSON document (`.json`) or JSON Lines (`.jsonl`), e.g. `report.json`.
    Report,
    /// Anything else: compared byte for byte.
    Bytes,
}

impl Kind {
    /// The kind's name in output (`points`, `image`, `report`, `bytes`).
    pub fn name(self) -> &'static str {
        match self {
            Kind::Points => "points",
            Kind::Image => "image",
            Kind::Report => "report",
            Kind::Bytes => "bytes",
        }
    }
}

/// The kind of `path`, by its (case-insensitive) extension.
pub fn kind_of(path: &Path) -> Kind {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    let bgeo = [".bgeo", ".bgeo.gz", ".bhclassic", ".bhclassic.gz"];
    if bgeo.iter().any(|s| name.ends_with(s)) {
        return Kind::Points;
    }
    match name.rsplit_once('.').map(|(_, e)| e) {
        Some("ply" | "vtk" | "vtu" | "vtp" | "xyz" | "txt") => Kind::Points,
        Some("png" | "exr") => Kind::Image,
        Some("json" | "jsonl") => Kind::Report,
        _ => Kind::Bytes,
    }
}

/// A metric a tolerance can be set for (`--tolerance NAME=VALUE`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Metric {
    /// Points: |count A − count B|.
    Count,
    /// Points: symmetric Chamfer distance (λ units with `--lambda`).
    Chamfer,
    /// Points: symmetric Hausdorff distance (λ units with `--lambda`).
    Hausdorff,
    /// Points: RMS difference of each attribute over particles matched by id.
    AttrRms,
    /// Images: root mean square difference.
    Rmse,
    /// Images: peak signal-to-noise ratio in dB (a minimum, not a maximum).
    Psnr,
    /// Images: largest absolute sample difference.
    MaxAbs,
    /// Reports: relative difference of a number.
    Rel,
    /// Reports: absolute difference of a number.
    Abs,
}

impl Metric {
    /// Every metric, in output order.
    pub const ALL: [Metric; 9] = [
        Metric::Count,
        Metric::Chamfer,
        Metric::Hausdorff,
        Metric::AttrRms,
        Metric::Rmse,
        Metric::Psnr,
        Metric::MaxAbs,
        Metric::Rel,
        Metric::Abs,
    ];

    /// The name used on the command line and in JSON.
    pub fn name(self) -> &'static str {
        match self {
            Metric::Count => "count",
            Metric::Chamfer => "chamfer",
            Metric::Hausdorff => "hausdorff",
            Metric::AttrRms => "attr_rms",
            Metric::Rmse => "rmse",
            Metric::Psnr => "psnr",
            Metric::MaxAbs => "max_abs",
            Metric::Rel => "rel",
            Metric::Abs => "abs",
        }
    }

    /// The metric called `name`.
    pub fn parse(name: &str) -> Option<Metric> {
        Metric::ALL.into_iter().find(|m| m.name() == name)
    }

    /// Whether the tolerance is a lower bound (PSNR: bigger is closer).
    pub fn is_minimum(self) -> bool {
        self == Metric::Psnr
    }

    /// Metrics that are exact by default until one of their group is given: then only the
    /// given ones are checked. `count` is a group of its own.
    fn group(self) -> u8 {
        match self {
            Metric::Count => 0,
            Metric::Chamfer | Metric::Hausdorff | Metric::AttrRms => 1,
            Metric::Rmse | Metric::Psnr | Metric::MaxAbs => 2,
            Metric::Rel | Metric::Abs => 3,
        }
    }

    /// The limit when nothing of the metric's group is given: 0 (exact) for the
    /// differences; PSNR and the absolute report difference are then unchecked (an RMSE
    /// of 0 is a PSNR of ∞; a relative difference of 0 is an absolute one of 0).
    fn default_limit(self) -> Option<f64> {
        match self {
            Metric::Psnr | Metric::Abs => None,
            _ => Some(0.0),
        }
    }
}

/// The limit of each metric: given ones, and the defaults described at
/// [`Tolerances::limit`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Tolerances {
    given: BTreeMap<Metric, f64>,
}

impl Tolerances {
    /// Parses `NAME=VALUE` items, each argument possibly a comma-separated list
    /// (`chamfer=0.01,hausdorff=0.05`). Errors say which item is wrong and why.
    pub fn parse<S: AsRef<str>>(args: &[S]) -> Result<Tolerances, String> {
        let mut given = BTreeMap::new();
        for arg in args {
            for item in arg.as_ref().split(',') {
                let (name, value) = parse_item(item.trim())?;
                if given.insert(name, value).is_some() {
                    return Err(format!("--tolerance: {} given twice", name.name()));
                }
            }
        }
        Ok(Tolerances { given })
    }

    /// The limit for `m`, `None` when it is not checked: the given value; else, when
    /// another metric of its group is given, unchecked (only what is named is checked);
    /// else the exact default (0; PSNR and `abs` unchecked). `count` is always checked
    /// (0 unless given).
    pub fn limit(&self, m: Metric) -> Option<f64> {
        if let Some(&v) = self.given.get(&m) {
            return Some(v);
        }
        if self.given.keys().any(|g| g.group() == m.group()) {
            return None;
        }
        m.default_limit()
    }

    /// Whether `value` of `m` is within its limit (true when unchecked). A NaN value is
    /// never within a limit.
    pub fn accepts(&self, m: Metric, value: f64) -> bool {
        match self.limit(m) {
            None => true,
            Some(l) if m.is_minimum() => value >= l,
            Some(l) => value <= l,
        }
    }
}

fn parse_item(item: &str) -> Result<(Metric, f64), String> {
    let names = Metric::ALL.map(Metric::name).join(", ");
    let (name, value) = item
        .split_once('=')
        .ok_or_else(|| format!("--tolerance: \"{item}\" is not METRIC=VALUE (metrics: {names})"))?;
    let metric = Metric::parse(name.trim()).ok_or_else(|| {
        format!(
            "--tolerance: unknown metric \"{}\" (metrics: {names})",
            name.trim()
        )
    })?;
    let v: f64 = value
        .trim()
        .parse()
        .map_err(|_| format!("--tolerance: {name}: \"{}\" is not a number", value.trim()))?;
    let ok = if metric.is_minimum() {
        !v.is_nan()
    } else {
        v.is_finite() && v >= 0.0
    };
    if !ok {
        let want = if metric.is_minimum() {
            "a number (dB) or inf"
        } else {
            "a finite number ≥ 0"
        };
        return Err(format!("--tolerance: {name}: {v} is not {want}"));
    }
    if metric == Metric::Count && v.fract() != 0.0 {
        return Err(format!("--tolerance: count: {v} is not a whole number"));
    }
    Ok((metric, v))
}

/// One metric of a pair held against its limit.
#[derive(Clone, Debug, PartialEq)]
pub struct Check {
    pub metric: Metric,
    /// What the check is about when a metric has several (`velocity` for `attr_rms`).
    pub label: String,
    pub value: f64,
    pub limit: f64,
    pub pass: bool,
}

/// Byte-for-byte comparison of two files.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BytesMetrics {
    pub size_a: u64,
    pub size_b: u64,
    /// Offset of the first differing byte (the shorter length when one is a prefix).
    pub first_difference: Option<u64>,
}

/// Compares two files byte for byte, streaming.
pub fn compare_bytes(a: &Path, b: &Path) -> Result<BytesMetrics, IoError> {
    let open = |p: &Path| -> Result<(BufReader<File>, u64), IoError> {
        let f = File::open(p).map_err(|e| IoError::read(p, "open", e))?;
        let len = f
            .metadata()
            .map_err(|e| IoError::read(p, "read the size of", e))?
            .len();
        Ok((BufReader::with_capacity(1 << 16, f), len))
    };
    let (mut ra, size_a) = open(a)?;
    let (mut rb, size_b) = open(b)?;
    let (mut ba, mut bb) = (vec![0u8; 1 << 16], vec![0u8; 1 << 16]);
    let mut offset = 0u64;
    loop {
        let na = read_full(&mut ra, &mut ba).map_err(|e| IoError::read(a, "read", e))?;
        let nb = read_full(&mut rb, &mut bb).map_err(|e| IoError::read(b, "read", e))?;
        let n = na.min(nb);
        if let Some(i) = (0..n).find(|&i| ba[i] != bb[i]) {
            return Ok(BytesMetrics {
                size_a,
                size_b,
                first_difference: Some(offset + i as u64),
            });
        }
        offset += n as u64;
        if na != nb {
            return Ok(BytesMetrics {
                size_a,
                size_b,
                first_difference: Some(offset),
            });
        }
        if na == 0 {
            return Ok(BytesMetrics {
                size_a,
                size_b,
                first_difference: None,
            });
        }
    }
}

/// Fills `buf` as far as the reader allows; the count is short only at the end.
fn read_full(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

/// How two files are compared.
#[derive(Clone, Debug, Default)]
pub struct Options {
    pub tolerances: Tolerances,
    /// Length unit of point-set distances (`--lambda`), > 0.
    pub lambda: Option<f64>,
    /// Which leaves of JSON documents are compared.
    pub keys: report::KeyFilter,
}

/// The metrics of one pair of files, by kind.
#[derive(Clone, Debug, PartialEq)]
pub enum Metrics {
    Points(points::PointMetrics),
    Image(image::ImageMetrics),
    Report(report::ReportMetrics),
    Bytes(BytesMetrics),
}

/// The comparison of two files: metrics, the checks made on them, and the differences
/// that count whatever the tolerances.
#[derive(Clone, Debug, PartialEq)]
pub struct Comparison {
    /// The kind actually compared (a `.txt` file that is not XYZ points, or a point file of
    /// a layout the readers do not take, is compared as bytes).
    pub kind: Kind,
    pub metrics: Metrics,
    pub checks: Vec<Check>,
    /// Differences beyond any tolerance (sizes, one-sided attributes or keys, …).
    pub problems: Vec<String>,
    /// Information that is not a difference (unmatched ids, why bytes were compared).
    pub notes: Vec<String>,
}

impl Comparison {
    /// Whether every check passes and nothing else differs.
    pub fn pass(&self) -> bool {
        self.problems.is_empty() && self.checks.iter().all(|c| c.pass)
    }
}

/// Largest JSON document read (a report of a long run is a few MB).
pub const MAX_JSON_BYTES: u64 = 1 << 30;

/// Compares the files `a` and `b` as `kind`. The error is one line naming the file.
pub fn compare_files(a: &Path, b: &Path, kind: Kind, opts: &Options) -> Result<Comparison, String> {
    match kind {
        Kind::Points => compare_point_files(a, b, opts),
        Kind::Image => {
            let ia = crate::io::image::read_image(a).map_err(|e| e.to_string())?;
            let ib = crate::io::image::read_image(b).map_err(|e| e.to_string())?;
            Ok(image_comparison(image::compare(&ia, &ib), &opts.tolerances))
        }
        Kind::Report => {
            let (va, vb) = (read_json(a)?, read_json(b)?);
            let t = &opts.tolerances;
            let limits = report::NumberLimits {
                rel: t.limit(Metric::Rel),
                abs: t.limit(Metric::Abs),
            };
            Ok(report_comparison(report::compare(
                &va, &vb, &opts.keys, limits,
            )))
        }
        Kind::Bytes => Ok(bytes_comparison(
            compare_bytes(a, b).map_err(|e| e.to_string())?,
            Vec::new(),
        )),
    }
}

fn compare_point_files(a: &Path, b: &Path, opts: &Options) -> Result<Comparison, String> {
    use crate::io::particles::read_particles;
    let txt = |p: &Path| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("txt"));
    // A layout the readers refuse as unsupported (a STRUCTURED_POINTS velocity grid, …), or
    // a `.txt` that is not XYZ text, is still an output: compared as bytes.
    let as_bytes = |e: &IoError, p: &Path| matches!(e, IoError::Unsupported { .. }) || txt(p);
    let (fa, fb) = match (read_particles(a), read_particles(b)) {
        (Ok(fa), Ok(fb)) => (fa, fb),
        (Err(e), _) if as_bytes(&e, a) => return point_fallback(a, b, &e),
        (_, Err(e)) if as_bytes(&e, b) => return point_fallback(a, b, &e),
        (Err(e), _) | (_, Err(e)) => return Err(e.to_string()),
    };
    let m = points::compare(&fa, &fb, opts.lambda);
    let t = &opts.tolerances;
    let mut checks = Vec::new();
    let mut check = |metric: Metric, label: &str, value: f64| {
        if let Some(limit) = t.limit(metric) {
            checks.push(Check {
                metric,
                label: label.to_string(),
                value,
                limit,
                pass: t.accepts(metric, value),
            });
        }
    };
    check(Metric::Count, "count", m.count_difference() as f64);
    check(Metric::Chamfer, "chamfer", m.chamfer());
    check(Metric::Hausdorff, "hausdorff", m.hausdorff());
    let mut notes = Vec::new();
    if let Some(id) = &m.by_id {
        for &(attr, rms) in &id.rms {
            check(Metric::AttrRms, &format!("{attr}_rms"), rms);
        }
        notes.extend(id.note.clone());
        if id.only_a + id.only_b > 0 {
            notes.push(format!(
                "{} ids only in A, {} only in B",
                id.only_a, id.only_b
            ));
        }
    } else if fa.velocities.is_some() && fb.velocities.is_some() {
        notes.push("no ids: velocities not compared".to_string());
    }
    // Only PLY and BGEO keep `age`, so an age on one side only is a note, not a
    // difference: the same particles in another format have none.
    if fa.ages.is_some() != fb.ages.is_some() {
        let side = if fa.ages.is_some() { "A" } else { "B" };
        notes.push(format!("age only in {side}: not compared"));
    }
    Ok(Comparison {
        kind: Kind::Points,
        problems: m.one_sided.clone(),
        metrics: Metrics::Points(m),
        checks,
        notes,
    })
}

fn point_fallback(a: &Path, b: &Path, why: &IoError) -> Result<Comparison, String> {
    let bytes = compare_bytes(a, b).map_err(|e| e.to_string())?;
    let note = format!("not read as points ({why}): compared byte for byte");
    Ok(bytes_comparison(bytes, vec![note]))
}

fn image_comparison(m: image::ImageMetrics, t: &Tolerances) -> Comparison {
    let mut checks = Vec::new();
    let mut problems = Vec::new();
    match m.values {
        Some(v) => {
            for (metric, value) in [
                (Metric::Rmse, v.rmse),
                (Metric::Psnr, v.psnr),
                (Metric::MaxAbs, v.max_abs),
            ] {
                if let Some(limit) = t.limit(metric) {
                    checks.push(Check {
                        metric,
                        label: metric.name().to_string(),
                        value,
                        limit,
                        pass: t.accepts(metric, value),
                    });
                }
            }
        }
        None => {
            let s = |(w, h, c): (usize, usize, usize)| format!("{w}×{h}×{c}");
            problems.push(format!(
                "sizes differ: {} vs {} (width×height×channels)",
                s(m.shape_a),
                s(m.shape_b)
            ));
        }
    }
    Comparison {
        kind: Kind::Image,
        metrics: Metrics::Image(m),
        checks,
        problems,
        notes: Vec::new(),
    }
}

fn report_comparison(m: report::ReportMetrics) -> Comparison {
    let mut problems = Vec::new();
    let first = |v: &[String]| v.first().cloned().unwrap_or_default();
    if !m.over.is_empty() {
        let worst = m
            .over
            .iter()
            .max_by(|x, y| x.rel.total_cmp(&y.rel))
            .expect("non-empty");
        problems.push(format!(
            "{} of {} numbers over tolerance (largest rel {:.3e} at {}: {} vs {})",
            m.over.len(),
            m.numbers,
            worst.rel,
            worst.path,
            worst.a,
            worst.b
        ));
    }
    for (list, side) in [(&m.only_a, "A"), (&m.only_b, "B")] {
        if !list.is_empty() {
            problems.push(format!("{} only in {side} ({}…)", list.len(), first(list)));
        }
    }
    if let Some((path, a, b)) = m.mismatched.first() {
        problems.push(format!(
            "{} values differ ({path}: {} vs {})",
            m.mismatched.len(),
            clip(a),
            clip(b)
        ));
    }
    Comparison {
        kind: Kind::Report,
        metrics: Metrics::Report(m),
        checks: Vec::new(),
        problems,
        notes: Vec::new(),
    }
}

/// At most 60 characters of `s`, with `…` when cut.
fn clip(s: &str) -> String {
    match s.char_indices().nth(60) {
        Some((at, _)) => format!("{}…", &s[..at]),
        None => s.to_string(),
    }
}

fn bytes_comparison(m: BytesMetrics, notes: Vec<String>) -> Comparison {
    let problems = match m.first_difference {
        Some(at) => vec![format!(
            "bytes differ from offset {at} (sizes {} and {})",
            m.size_a, m.size_b
        )],
        None => Vec::new(),
    };
    Comparison {
        kind: Kind::Bytes,
        metrics: Metrics::Bytes(m),
        checks: Vec::new(),
        problems,
        notes,
    }
}

/// A `.json` document, or a `.jsonl` file as the array of its lines' documents.
fn read_json(path: &Path) -> Result<serde_json::Value, String> {
    let shown = path.display();
    let file = File::open(path).map_err(|e| IoError::read(path, "open", e).to_string())?;
    let mut text = String::new();
    file.take(MAX_JSON_BYTES + 1)
        .read_to_string(&mut text)
        .map_err(|e| match e.kind() {
            std::io::ErrorKind::InvalidData => format!("{shown}: not UTF-8 text"),
            _ => IoError::read(path, "read", e).to_string(),
        })?;
    if text.len() as u64 > MAX_JSON_BYTES {
        return Err(format!(
            "{shown}: larger than the {} MiB a JSON document may have",
            MAX_JSON_BYTES >> 20
        ));
    }
    let lines = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("jsonl"));
    if lines {
        report::parse_json_lines(&text).map_err(|e| format!("{shown}: not JSON Lines: {e}"))
    } else {
        serde_json::from_str(&text).map_err(|e| format!("{shown}: not JSON: {e}"))
    }
}

/// Whether `text` matches the shell-style `pattern` (`*` any run of characters, `?` one).
pub fn glob_match(pattern: &str, text: &str) -> bool {
    let (p, t): (Vec<char>, Vec<char>) = (pattern.chars().collect(), text.chars().collect());
    // Iterative matching with one backtrack point (the last `*`).
    let (mut i, mut j) = (0, 0);
    let mut star: Option<(usize, usize)> = None;
    while j < t.len() {
        if i < p.len() && (p[i] == '?' || p[i] == t[j]) {
            i += 1;
            j += 1;
        } else if i < p.len() && p[i] == '*' {
            star = Some((i, j));
            i += 1;
        } else if let Some((si, sj)) = star {
            i = si + 1;
            j = sj + 1;
            star = Some((si, sj + 1));
        } else {
            return false;
        }
    }
    p[i..].iter().all(|&c| c == '*')
}

/// Which files of a directory tree take part.
#[derive(Clone, Debug, Default)]
pub struct WalkOptions {
    /// Patterns ([`glob_match`]) matched against a file's name and its relative path
    /// (`/`-separated); a directory that matches is skipped whole.
    pub exclude: Vec<String>,
    /// Also take entries whose name starts with `.` (iterfx's run bookkeeping, `.iterfx/`
    /// and `.iterfx-frame-N.json`, is hidden).
    pub hidden: bool,
}

/// Deepest directory nesting walked (a symbolic-link loop ends here with an error).
const MAX_DEPTH: usize = 64;

/// The files under `root`, by relative path (`/`-separated), sorted.
pub fn walk(root: &Path, opts: &WalkOptions) -> Result<BTreeMap<String, PathBuf>, IoError> {
    let mut out = BTreeMap::new();
    walk_into(root, "", opts, 0, &mut out)?;
    Ok(out)
}

fn walk_into(
    dir: &Path,
    prefix: &str,
    opts: &WalkOptions,
    depth: usize,
    out: &mut BTreeMap<String, PathBuf>,
) -> Result<(), IoError> {
    if depth > MAX_DEPTH {
        return Err(IoError::Invalid {
            path: dir.to_path_buf(),
            detail: format!("directories nested more than {MAX_DEPTH} deep (a link loop?)"),
        });
    }
    let entries = std::fs::read_dir(dir).map_err(|e| IoError::read(dir, "list", e))?;
    for entry in entries {
        let entry = entry.map_err(|e| IoError::read(dir, "list", e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let rel = format!("{prefix}{name}");
        if (!opts.hidden && name.starts_with('.'))
            || opts
                .exclude
                .iter()
                .any(|p| glob_match(p, &name) || glob_match(p, &rel))
        {
            continue;
        }
        let path = entry.path();
        let meta = std::fs::metadata(&path).map_err(|e| IoError::read(&path, "inspect", e))?;
        if meta.is_dir() {
            walk_into(&path, &format!("{rel}/"), opts, depth + 1, out)?;
        } else {
            out.insert(rel, path);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_by_extension() {
        for (name, kind) in [
            ("a/frame_0001.ply", Kind::Points),
            ("f.VTK", Kind::Points),
            ("f.vtu", Kind::Points),
            ("f.vtp", Kind::Points),
            ("f.bgeo.gz", Kind::Points),
            ("f.bhclassic", Kind::Points),
            ("f.xyz", Kind::Points),
            ("display_0.png", Kind::Image),
            ("x.EXR", Kind::Image),
            ("report.json", Kind::Report),
            ("report.jsonl", Kind::Report),
            ("checkpoint.bin", Kind::Bytes),
            ("f.bgeo.sc", Kind::Bytes),
            ("README", Kind::Bytes),
        ] {
            assert_eq!(kind_of(Path::new(name)), kind, "{name}");
        }
    }

    #[test]
    fn tolerance_defaults_and_groups() {
        let t = Tolerances::parse::<&str>(&[]).unwrap();
        for m in Metric::ALL {
            let want = if matches!(m, Metric::Psnr | Metric::Abs) {
                None
            } else {
                Some(0.0)
            };
            assert_eq!(t.limit(m), want, "{m:?}");
        }
        let t = Tolerances::parse(&["chamfer=0.01,hausdorff=0.05", "psnr=60"]).unwrap();
        assert_eq!(t.limit(Metric::Chamfer), Some(0.01));
        assert_eq!(t.limit(Metric::Hausdorff), Some(0.05));
        // Named in the group: only what is named is checked.
        assert_eq!(t.limit(Metric::AttrRms), None);
        assert_eq!(t.limit(Metric::Rmse), None);
        assert_eq!(t.limit(Metric::Psnr), Some(60.0));
        // Other groups keep their exact defaults; count is its own group.
        assert_eq!(t.limit(Metric::Count), Some(0.0));
        assert_eq!(t.limit(Metric::Rel), Some(0.0));
        assert!(t.accepts(Metric::Psnr, 60.0) && !t.accepts(Metric::Psnr, 59.9));
        assert!(t.accepts(Metric::Psnr, f64::INFINITY));
        assert!(t.accepts(Metric::Chamfer, 0.01) && !t.accepts(Metric::Chamfer, 0.0101));
        assert!(!t.accepts(Metric::Chamfer, f64::NAN));
        assert!(!t.accepts(Metric::Count, 1.0));
    }

    #[test]
    fn tolerance_syntax_errors_say_what_is_wrong() {
        for (arg, needle) in [
            ("chamfer", "is not METRIC=VALUE"),
            ("champher=1", "unknown metric \"champher\""),
            ("rmse=abc", "rmse: \"abc\" is not a number"),
            ("rmse=-1", "is not a finite number ≥ 0"),
            ("rel=inf", "is not a finite number ≥ 0"),
            ("count=1.5", "not a whole number"),
            ("rel=1,rel=2", "rel given twice"),
        ] {
            let e = Tolerances::parse(&[arg]).unwrap_err();
            assert!(e.contains(needle), "{arg}: {e}");
        }
        assert_eq!(
            Tolerances::parse(&["psnr=inf"])
                .unwrap()
                .limit(Metric::Psnr),
            Some(f64::INFINITY)
        );
    }

    #[test]
    fn globs() {
        assert!(glob_match("*.bin", "checkpoint.bin"));
        assert!(glob_match("checkpoint*", "checkpoint.bin"));
        assert!(glob_match("frame_000?.ply", "frame_0007.ply"));
        assert!(!glob_match("frame_000?.ply", "frame_0010.ply"));
        assert!(glob_match("a*b*c", "axxbyybc"));
        assert!(!glob_match("a*b*c", "axxbyyb"));
        assert!(glob_match("*", ""));
        assert!(!glob_match("?", ""));
    }

    #[test]
    fn bytes_first_difference() {
        let d = tempfile::tempdir().unwrap();
        let w = |n: &str, b: &[u8]| {
            let p = d.path().join(n);
            std::fs::write(&p, b).unwrap();
            p
        };
        let big: Vec<u8> = (0..200_000u32).map(|i| (i % 251) as u8).collect();
        let mut changed = big.clone();
        changed[150_001] ^= 1;
        let (a, b, c) = (w("a", &big), w("b", &changed), w("c", &big[..70_000]));
        assert_eq!(compare_bytes(&a, &a).unwrap().first_difference, None);
        let m = compare_bytes(&a, &b).unwrap();
        assert_eq!(m.first_difference, Some(150_001));
        let m = compare_bytes(&a, &c).unwrap();
        assert_eq!((m.size_a, m.size_b), (200_000, 70_000));
        assert_eq!(m.first_difference, Some(70_000));
        let e = compare_bytes(&a, &d.path().join("nope")).unwrap_err();
        assert!(matches!(e, IoError::NotFound { .. }), "{e}");
    }

    #[test]
    fn walk_pairs_by_relative_path_and_skips_hidden_and_excluded() {
        let d = tempfile::tempdir().unwrap();
        let root = d.path();
        std::fs::create_dir_all(root.join("sub/deeper")).unwrap();
        std::fs::create_dir_all(root.join(".iterfx")).unwrap();
        for f in [
            "a.ply",
            "sub/b.png",
            "sub/deeper/c.json",
            ".iterfx/chunk_1.json",
            ".iterfx-frame-3.json",
            "checkpoint.bin",
        ] {
            std::fs::write(root.join(f), b"x").unwrap();
        }
        let names = |o: &WalkOptions| walk(root, o).unwrap().into_keys().collect::<Vec<_>>();
        assert_eq!(
            names(&WalkOptions::default()),
            ["a.ply", "checkpoint.bin", "sub/b.png", "sub/deeper/c.json"]
        );
        let o = WalkOptions {
            exclude: vec!["*.bin".into(), "sub/deeper".into()],
            hidden: true,
        };
        assert_eq!(
            names(&o),
            [
                ".iterfx-frame-3.json",
                ".iterfx/chunk_1.json",
                "a.ply",
                "sub/b.png"
            ]
        );
    }
}
