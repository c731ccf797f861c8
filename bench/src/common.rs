//! What every benchmark shares: the machine and commit it ran on, the load average, the
//! median of repeats, and the output directory that writes each file atomically.

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::Serialize;

use iterfx::io::atomic::write_atomic_bytes;

/// `rel` in the iterfx repository (the parent of this crate), where the benchmarks' default
/// data lie (`tests/fixtures/…`, `configs/…`).
pub fn repo_path(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

/// A load average (1 / 5 / 15 min) for the Markdown reports, or "unknown".
pub fn load_text(l: Option<[f64; 3]>) -> String {
    l.map_or("unknown".to_string(), |l| {
        format!("{:.1} / {:.1} / {:.1}", l[0], l[1], l[2])
    })
}

/// The files one benchmark writes into its output directory, each atomically, listed in
/// the order written (the list goes into the benchmark's summary JSON).
pub struct OutFiles {
    dir: PathBuf,
    pub files: Vec<PathBuf>,
}

impl OutFiles {
    /// Creates `dir` if missing.
    pub fn new(dir: &Path) -> anyhow::Result<Self> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        Ok(OutFiles {
            dir: dir.to_path_buf(),
            files: Vec::new(),
        })
    }

    /// Writes `dir/name`.
    pub fn put(&mut self, name: &str, bytes: &[u8]) -> anyhow::Result<()> {
        let p = self.dir.join(name);
        write_atomic_bytes(&p, bytes)?;
        self.files.push(p);
        Ok(())
    }

    /// Renders `plot` at 1200 × 800 into `dir/name` (PNG).
    pub fn plot(&mut self, name: &str, plot: &crate::plot::LinePlot) -> anyhow::Result<()> {
        let p = self.dir.join(name);
        iterfx::io::image::write_png8(&p, &plot.render(1200, 800)?)?;
        self.files.push(p);
        Ok(())
    }

    /// Writes the summary `dir/name` last: `finish` receives the list of every file,
    /// the summary included, to store in the report before it is serialised.
    pub fn summary<T: Serialize>(
        mut self,
        name: &str,
        report: &mut T,
        finish: impl FnOnce(&mut T, Vec<PathBuf>),
    ) -> anyhow::Result<()> {
        let json = self.dir.join(name);
        self.files.push(json.clone());
        finish(report, self.files);
        write_atomic_bytes(&json, &serde_json::to_vec_pretty(report)?)?;
        Ok(())
    }
}

/// The 1, 5 and 15 minute load averages of `/proc/loadavg` (Linux only).
pub fn load_average() -> Option<[f64; 3]> {
    let s = std::fs::read_to_string("/proc/loadavg").ok()?;
    let v: Vec<f64> = s
        .split_whitespace()
        .take(3)
        .filter_map(|x| x.parse().ok())
        .collect();
    (v.len() == 3).then(|| [v[0], v[1], v[2]])
}

/// The machine and commit a benchmark ran on.
#[derive(Clone, Debug, Serialize)]
pub struct MachineInfo {
    /// `std::thread::available_parallelism()`.
    pub available_parallelism: Option<usize>,
    /// `rayon::current_num_threads()`.
    pub rayon_threads: usize,
    /// `git rev-parse --short HEAD`, or `"unknown"`.
    pub git_commit: String,
    /// Whether tracked files differ from `HEAD` (`None` when git is unavailable).
    pub git_dirty: Option<bool>,
    pub os: String,
    pub arch: String,
    /// First `model name` of `/proc/cpuinfo`, or `"unknown"`.
    pub cpu_model: String,
    /// Seconds since the Unix epoch when the benchmark started.
    pub unix_time: u64,
    /// `"release"` or `"debug"` (`cfg!(debug_assertions)`).
    pub build: String,
}

impl MachineInfo {
    pub fn collect() -> Self {
        let git = |args: &[&str]| -> Option<String> {
            let out = std::process::Command::new("git").args(args).output().ok()?;
            out.status
                .success()
                .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
        };
        let git_commit = git(&["rev-parse", "--short", "HEAD"])
            .filter(|s| !s.is_empty())
            .unwrap_or_else(|| "unknown".to_string());
        let git_dirty =
            git(&["status", "--porcelain", "--untracked-files=no"]).map(|s| !s.is_empty());
        let cpu_model = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|s| {
                s.lines()
                    .find(|l| l.starts_with("model name"))
                    .and_then(|l| l.split_once(':'))
                    .map(|(_, v)| v.trim().to_string())
            })
            .unwrap_or_else(|| "unknown".to_string());
        MachineInfo {
            available_parallelism: std::thread::available_parallelism().ok().map(|n| n.get()),
            rayon_threads: rayon::current_num_threads(),
            git_commit,
            git_dirty,
            os: std::env::consts::OS.to_string(),
            arch: std::env::consts::ARCH.to_string(),
            cpu_model,
            unix_time: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0),
            build: if cfg!(debug_assertions) {
                "debug"
            } else {
                "release"
            }
            .to_string(),
        }
    }

    /// One line for reports: commit, CPU, threads, OS.
    pub fn one_line(&self) -> String {
        format!(
            "commit {}{}, {}, {} threads (available parallelism {}), {}/{}, {} build",
            self.git_commit,
            match self.git_dirty {
                Some(true) => " (+ uncommitted changes)",
                _ => "",
            },
            self.cpu_model,
            self.rayon_threads,
            self.available_parallelism
                .map_or("unknown".to_string(), |n| n.to_string()),
            self.os,
            self.arch,
            self.build,
        )
    }
}

/// Median of a non-empty sample (mean of the middle two for even counts).
pub fn median(v: &[f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    }
}

/// A rayon pool of `n` threads (the benchmarks time on dedicated pools).
pub fn pool(n: usize) -> anyhow::Result<rayon::ThreadPool> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .context("building a rayon thread pool")
}

/// The first lines of every benchmark's Markdown: its title (`title` is Markdown, e.g.
/// `` `iterfx-bench smoke` ``, with ` --quick` added inside the code span when `quick`)
/// and the machine line.
pub fn markdown_title(s: &mut String, command: &str, quick: bool, machine: &MachineInfo) {
    use std::fmt::Write as _;
    let _ = writeln!(
        s,
        "### `{command}{}`\n",
        if quick { " --quick" } else { "" }
    );
    let _ = writeln!(s, "Machine: {}.\n", machine.one_line());
}
