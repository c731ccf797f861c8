//! The typed error of every file operation in [`crate::io`].

use std::fmt;
use std::path::{Path, PathBuf};

/// A failed file operation. Every variant carries the file's `path`, and the message is one
/// line that starts with it, e.g. `stack/slice_03.png: truncated or corrupt PNG (…)`.
///
/// The message already contains the underlying cause (as text), so no variant reports a
/// `source()`: an error chain printed with `: ` joins does not repeat it.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum IoError {
    /// The file's content is valid syntax but wrong for its purpose (a sidecar naming a
    /// missing slice, NaN depth, …): `stack.json: slice 3 (slice_03.png): not found`.
    #[error("{}: {detail}", .path.display())]
    Invalid { path: PathBuf, detail: String },

    /// The file (or a directory on its path) does not exist.
    #[error("{}: not found", .path.display())]
    NotFound { path: PathBuf },

    /// An operating-system error while opening, reading, writing or renaming.
    #[error("{}: cannot {action}: {}", .path.display(), one_line(.cause))]
    Io {
        path: PathBuf,
        action: &'static str,
        cause: std::io::Error,
    },

    /// The path has no file name (e.g. `out/..`) where one is needed.
    #[error("{}: {reason}", .path.display())]
    InvalidPath { path: PathBuf, reason: &'static str },

    /// The extension selects no image format.
    #[error("{}: unsupported image extension {} (expected .png or .exr)", .path.display(), describe_ext(.ext))]
    UnsupportedExtension { path: PathBuf, ext: String },

    /// The bytes are not a valid file of the format (includes truncation).
    #[error("{}: truncated or corrupt {format} ({detail})", .path.display())]
    Corrupt {
        path: PathBuf,
        format: &'static str,
        detail: String,
    },

    /// A valid file that uses a feature this reader does not support.
    #[error("{}: unsupported {format} content ({detail})", .path.display())]
    Unsupported {
        path: PathBuf,
        format: &'static str,
        detail: String,
    },

    /// The file is valid but not what the caller needs, e.g.
    /// `depth.png: expected a 16-bit single-channel PNG, found 8-bit RGB`.
    #[error("{}: expected {expected}, found {found}", .path.display())]
    Format {
        path: PathBuf,
        expected: String,
        found: String,
    },

    /// The header claims more pixels than [`crate::io::image::MAX_PIXELS`]; refused before
    /// any pixel memory is allocated.
    #[error("{}: image claims {width}×{height} = {} pixels, more than the limit of {limit}", .path.display(), (*.width as u128) * (*.height as u128))]
    TooLarge {
        path: PathBuf,
        width: u64,
        height: u64,
        limit: u64,
    },

    /// A decoder's own memory limit was hit (e.g. a huge metadata chunk).
    #[error("{}: {format} decoder memory limit exceeded ({detail})", .path.display())]
    DecoderLimit {
        path: PathBuf,
        format: &'static str,
        detail: String,
    },

    /// The pixel buffer could not be allocated.
    #[error("{}: cannot allocate {bytes} bytes of pixel memory", .path.display())]
    OutOfMemory { path: PathBuf, bytes: u64 },

    /// An image with zero width or height.
    #[error("{}: image is empty ({width}×{height})", .path.display())]
    Empty {
        path: PathBuf,
        width: u64,
        height: u64,
    },

    /// The in-memory image cannot be written in the requested format.
    #[error("{}: cannot write image: {reason}", .path.display())]
    Unwritable { path: PathBuf, reason: String },

    /// The encoder failed.
    #[error("{}: cannot encode {format} ({detail})", .path.display())]
    Encode {
        path: PathBuf,
        format: &'static str,
        detail: String,
    },
}

impl IoError {
    /// The file the error is about.
    pub fn path(&self) -> &Path {
        match self {
            IoError::NotFound { path }
            | IoError::Invalid { path, .. }
            | IoError::Io { path, .. }
            | IoError::InvalidPath { path, .. }
            | IoError::UnsupportedExtension { path, .. }
            | IoError::Corrupt { path, .. }
            | IoError::Unsupported { path, .. }
            | IoError::Format { path, .. }
            | IoError::TooLarge { path, .. }
            | IoError::DecoderLimit { path, .. }
            | IoError::OutOfMemory { path, .. }
            | IoError::Empty { path, .. }
            | IoError::Unwritable { path, .. }
            | IoError::Encode { path, .. } => path,
        }
    }

    /// An OS error from opening or reading `path`: `NotFound` becomes [`IoError::NotFound`].
    pub(crate) fn read(path: &Path, action: &'static str, cause: std::io::Error) -> Self {
        if cause.kind() == std::io::ErrorKind::NotFound {
            IoError::NotFound {
                path: path.to_path_buf(),
            }
        } else {
            IoError::Io {
                path: path.to_path_buf(),
                action,
                cause,
            }
        }
    }

    /// An OS error from writing `path` (kept as [`IoError::Io`], even for `NotFound`).
    pub(crate) fn write(path: &Path, action: &'static str, cause: std::io::Error) -> Self {
        IoError::Io {
            path: path.to_path_buf(),
            action,
            cause,
        }
    }

    pub(crate) fn corrupt(path: &Path, format: &'static str, detail: impl fmt::Display) -> Self {
        IoError::Corrupt {
            path: path.to_path_buf(),
            format,
            detail: one_line(&detail),
        }
    }
}

/// `s` on one line: control characters (newlines included) become spaces, runs of
/// whitespace collapse to one space.
pub(crate) fn one_line(s: &impl fmt::Display) -> String {
    let text = s.to_string();
    let mut out = String::with_capacity(text.len());
    for word in text.split(|c: char| c.is_whitespace() || c.is_control()) {
        if word.is_empty() {
            continue;
        }
        if !out.is_empty() {
            out.push(' ');
        }
        out.push_str(word);
    }
    out
}

fn describe_ext(ext: &str) -> String {
    if ext.is_empty() {
        "(none)".to_string()
    } else {
        format!("\".{}\"", one_line(&ext))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_are_one_line_and_start_with_the_path() {
        let p = Path::new("stack/slice_03.png");
        let errors = [
            IoError::NotFound { path: p.into() },
            IoError::corrupt(p, "PNG", "line one\nline two\r\n"),
            IoError::Format {
                path: "depth.png".into(),
                expected: "a 16-bit single-channel PNG".into(),
                found: "8-bit RGB".into(),
            },
            IoError::TooLarge {
                path: p.into(),
                width: 1 << 20,
                height: 1 << 20,
                limit: 1 << 28,
            },
            IoError::UnsupportedExtension {
                path: p.into(),
                ext: String::new(),
            },
            IoError::write(p, "write", std::io::Error::other("disk\nfull")),
        ];
        for e in &errors {
            let m = e.to_string();
            assert!(m.starts_with(&e.path().display().to_string()), "{m}");
            assert!(!m.contains('\n') && !m.contains('\r'), "{m:?}");
        }
        assert_eq!(errors[0].to_string(), "stack/slice_03.png: not found");
        assert_eq!(
            errors[1].to_string(),
            "stack/slice_03.png: truncated or corrupt PNG (line one line two)"
        );
        assert_eq!(
            errors[2].to_string(),
            "depth.png: expected a 16-bit single-channel PNG, found 8-bit RGB"
        );
        assert!(errors[3]
            .to_string()
            .contains("1048576×1048576 = 1099511627776 pixels"));
    }
}
