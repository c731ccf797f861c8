//! Records the git commit in the binary (`iterfx --version`, run reports).
//!
//! Rebuilds when the commit changes: git names the files to watch (`--git-path`), so this
//! also holds in a worktree, where `.git` is a file and the HEAD and index live elsewhere, and
//! the branch's ref file is watched too (a commit moves the ref, not HEAD). Outside a git
//! checkout only this script is watched, so the crate is not rebuilt on every build.
use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    Command::new("git")
        .args(args)
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .filter(|s| !s.is_empty())
}

fn main() {
    let hash = git(&["rev-parse", "--short=10", "HEAD"]).unwrap_or_else(|| "unknown".to_string());
    println!("cargo:rustc-env=ITERFX_GIT_HASH={hash}");
    println!("cargo:rerun-if-changed=build.rs");
    let mut watch = vec![
        "HEAD".to_string(),
        "index".to_string(),
        "packed-refs".to_string(),
    ];
    if let Some(r) = git(&["symbolic-ref", "-q", "HEAD"]) {
        watch.push(r);
    }
    for name in watch {
        if let Some(path) = git(&["rev-parse", "--git-path", &name]) {
            if std::path::Path::new(&path).exists() {
                println!("cargo:rerun-if-changed={path}");
            }
        }
    }
}
