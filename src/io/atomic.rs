//! Atomic file outputs: write a temporary file next to the target, fsync, rename over it.
//!
//! A file that exists under its final name is therefore complete; an interrupted or failed
//! write leaves the previous content (or nothing) under that name and no temporary file.

use std::ffi::OsString;
use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use super::error::IoError;

/// Distinguishes temporary files of concurrent writes within one process.
static COUNTER: AtomicU64 = AtomicU64::new(0);

/// Writes `path` atomically with `f`.
///
/// `f` writes into a buffered temporary file `.{filename}.{pid}.{counter}.tmp` in the same
/// directory (created if missing); the file is then flushed, fsynced and renamed over `path`.
/// On any error — from `f`, the file system, or a panic in `f` — the temporary file is removed
/// and `path` is left untouched: no new file appears there, and an existing one keeps its
/// old content.
pub fn write_atomic(
    path: &Path,
    f: impl FnOnce(&mut dyn Write) -> io::Result<()>,
) -> Result<(), IoError> {
    let name = path.file_name().ok_or_else(|| IoError::InvalidPath {
        path: path.to_path_buf(),
        reason: "not a file name to write to",
    })?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    if !dir.is_dir() {
        fs::create_dir_all(dir)
            .map_err(|e| IoError::write(path, "create the parent directory", e))?;
    }

    let (tmp_path, file) =
        create_temp(dir, name).map_err(|e| IoError::write(path, "create a temporary file", e))?;
    let mut guard = TempGuard(Some(tmp_path.clone()));

    write_and_sync(file, f).map_err(|e| IoError::write(path, "write", e))?;
    fs::rename(&tmp_path, path)
        .map_err(|e| IoError::write(path, "rename the temporary file into place", e))?;
    guard.0 = None;
    sync_dir(dir);
    Ok(())
}

/// Writes `bytes` to `path` atomically (see [`write_atomic`]).
pub fn write_atomic_bytes(path: &Path, bytes: &[u8]) -> Result<(), IoError> {
    write_atomic(path, |w| w.write_all(bytes))
}

/// Removes the temporary file on drop unless disarmed (covers errors and panics alike).
struct TempGuard(Option<PathBuf>);

impl Drop for TempGuard {
    fn drop(&mut self) {
        if let Some(p) = self.0.take() {
            let _ = fs::remove_file(p);
        }
    }
}

fn create_temp(dir: &Path, name: &std::ffi::OsStr) -> io::Result<(PathBuf, File)> {
    let pid = std::process::id();
    let mut last_err = None;
    // A stale file of an earlier process with the same pid and counter is skipped, not reused.
    for _ in 0..64 {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let mut tmp_name = OsString::from(".");
        tmp_name.push(name);
        tmp_name.push(format!(".{pid}.{n}.tmp"));
        let tmp_path = dir.join(tmp_name);
        match OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp_path)
        {
            Ok(file) => return Ok((tmp_path, file)),
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => last_err = Some(e),
            Err(e) => return Err(e),
        }
    }
    Err(last_err.unwrap_or_else(|| io::Error::other("no free temporary file name")))
}

fn write_and_sync(file: File, f: impl FnOnce(&mut dyn Write) -> io::Result<()>) -> io::Result<()> {
    let mut w = BufWriter::with_capacity(1 << 16, file);
    f(&mut w)?;
    w.flush()?;
    let file = w.into_inner().map_err(|e| e.into_error())?;
    file.sync_all()
}

/// Best-effort fsync of the directory so the rename itself is durable (Unix only).
fn sync_dir(dir: &Path) {
    #[cfg(unix)]
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
    #[cfg(not(unix))]
    let _ = dir;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entries(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn writes_and_replaces() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("sub/dir/out.txt");
        write_atomic_bytes(&p, b"first").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"first");
        write_atomic(&p, |w| {
            w.write_all(b"sec")?;
            w.write_all(b"ond")
        })
        .unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"second");
        assert_eq!(
            entries(&dir.path().join("sub/dir")),
            vec!["out.txt".to_string()]
        );
    }

    #[test]
    fn failing_closure_leaves_no_file_and_no_temp() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("frame_0001.png");
        let err = write_atomic(&p, |w| {
            w.write_all(&[7u8; 100_000])?;
            Err(io::Error::other("solver exploded"))
        })
        .unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("frame_0001.png") && msg.contains("solver exploded"),
            "{msg}"
        );
        assert!(!p.exists());
        assert!(entries(dir.path()).is_empty(), "{:?}", entries(dir.path()));
    }

    #[test]
    fn failure_keeps_previous_content() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("report.json");
        write_atomic_bytes(&p, b"old").unwrap();
        assert!(write_atomic(&p, |w| {
            w.write_all(b"partial")?;
            Err(io::Error::other("no"))
        })
        .is_err());
        assert_eq!(fs::read(&p).unwrap(), b"old");
        assert_eq!(entries(dir.path()), vec!["report.json".to_string()]);
    }

    #[test]
    fn panicking_closure_leaves_no_temp() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.bin");
        let r = std::panic::catch_unwind(|| {
            let _ = write_atomic(&p, |_| panic!("boom"));
        });
        assert!(r.is_err());
        assert!(entries(dir.path()).is_empty());
    }

    #[test]
    fn path_without_file_name_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("..");
        let e = write_atomic_bytes(&p, b"x").unwrap_err();
        assert!(matches!(e, IoError::InvalidPath { .. }), "{e}");
    }
}
