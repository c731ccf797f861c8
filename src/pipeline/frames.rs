//! Frame patterns (`sim/fluid_{:04}.ply`, `stack/{:04}/`) and ranges (`--frames 1-240:2`).

use std::path::PathBuf;

/// A path with at most one frame placeholder: `{}`, `{:04}` (zero-padded width) or `{:4}`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FramePattern {
    prefix: String,
    suffix: String,
    /// `None` when the path has no placeholder (a single file or directory).
    width: Option<usize>,
}

impl FramePattern {
    pub fn parse(s: &str) -> Result<Self, String> {
        let Some(open) = s.find('{') else {
            if s.contains('}') {
                return Err(format!("frame pattern {s:?}: unmatched '}}'"));
            }
            return Ok(FramePattern {
                prefix: s.to_string(),
                suffix: String::new(),
                width: None,
            });
        };
        let close = s[open..]
            .find('}')
            .map(|i| open + i)
            .ok_or_else(|| format!("frame pattern {s:?}: unmatched '{{'"))?;
        let spec = &s[open + 1..close];
        let width = if spec.is_empty() {
            0
        } else {
            let digits = spec.strip_prefix(':').ok_or_else(|| {
                format!("frame pattern {s:?}: placeholder must be {{}} or {{:04}}, got {{{spec}}}")
            })?;
            let digits = digits.strip_prefix('0').unwrap_or(digits);
            if digits.is_empty() {
                0
            } else {
                digits.parse::<usize>().map_err(|_| {
                    format!(
                        "frame pattern {s:?}: placeholder must be {{}} or {{:04}}, got {{{spec}}}"
                    )
                })?
            }
        };
        if width > MAX_WIDTH {
            return Err(format!(
                "frame pattern {s:?}: width {width} is more than {MAX_WIDTH} digits"
            ));
        }
        let suffix = &s[close + 1..];
        if suffix.contains('{') || suffix.contains('}') {
            return Err(format!(
                "frame pattern {s:?}: only one {{:04}} placeholder is allowed"
            ));
        }
        Ok(FramePattern {
            prefix: s[..open].to_string(),
            suffix: suffix.to_string(),
            width: Some(width),
        })
    }

    pub fn is_sequence(&self) -> bool {
        self.width.is_some()
    }

    pub fn path(&self, frame: i64) -> PathBuf {
        match self.width {
            None => PathBuf::from(&self.prefix),
            Some(_) => PathBuf::from(format!(
                "{}{}{}",
                self.prefix,
                self.number(frame),
                self.suffix
            )),
        }
    }

    /// The frame number as the placeholder writes it.
    fn number(&self, frame: i64) -> String {
        let w = self.width.unwrap_or(0);
        if frame < 0 {
            format!("-{:0w$}", frame.unsigned_abs(), w = w)
        } else {
            format!("{:0w$}", frame, w = w)
        }
    }

    /// The lowest frame whose path exists on disk (the sequence's first frame), found by
    /// listing the one directory that holds the placeholder's path component (at most
    /// [`MAX_SCAN`] entries are looked at). `None` for a plain path or when nothing matches.
    pub fn first_on_disk(&self) -> Option<i64> {
        self.width?;
        // The component holding the placeholder: the prefix's tail after its last '/', and
        // the suffix's head up to its first '/'.
        let (dir, head) = match self.prefix.rfind('/') {
            Some(i) => (&self.prefix[..=i], &self.prefix[i + 1..]),
            None => ("./", self.prefix.as_str()),
        };
        let tail = self.suffix.split('/').next().unwrap_or("");
        let mut best: Option<i64> = None;
        for e in std::fs::read_dir(dir).ok()?.take(MAX_SCAN).flatten() {
            let name = e.file_name();
            let Some(name) = name.to_str() else { continue };
            let Some(mid) = name.strip_prefix(head).and_then(|r| r.strip_suffix(tail)) else {
                continue;
            };
            let digits = mid.strip_prefix('-').unwrap_or(mid);
            if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
                continue;
            }
            let Ok(f) = mid.parse::<i64>() else { continue };
            // Only names this pattern would write (width and padding), and only if the full
            // path (the part after the component too) exists.
            if self.number(f) == mid && self.path(f).exists() {
                best = Some(best.map_or(f, |b| b.min(f)));
            }
        }
        best
    }

    /// The directory an output pattern writes under: the pattern itself when it has no
    /// placeholder, else the directory above the placeholder's path component
    /// (`out/{:04}/` → `out/`, `f_{:04}` → `.`).
    pub fn root_dir(&self) -> PathBuf {
        if self.width.is_none() {
            return PathBuf::from(&self.prefix);
        }
        match self.prefix.rfind('/') {
            Some(i) => PathBuf::from(&self.prefix[..=i]),
            None => PathBuf::from("."),
        }
    }

    pub fn raw(&self) -> String {
        match self.width {
            None => self.prefix.clone(),
            Some(0) => format!("{}{{}}{}", self.prefix, self.suffix),
            Some(w) => format!("{}{{:0{}}}{}", self.prefix, w, self.suffix),
        }
    }
}

/// The widest frame number a pattern may pad to.
pub const MAX_WIDTH: usize = 64;

/// The most directory entries [`FramePattern::first_on_disk`] looks at.
pub const MAX_SCAN: usize = 1_000_000;

/// The most frames one range may name (a typo like `0-1000000000` is refused, not allocated).
pub const MAX_FRAMES: usize = 10_000_000;

/// An inclusive frame range with a step: `a`, `a-b` or `a-b:s`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct FrameRange {
    pub start: i64,
    pub end: i64,
    pub step: i64,
}

impl FrameRange {
    pub fn parse(s: &str) -> Result<Self, String> {
        let bad =
            || format!("--frames {s:?}: expected N, A-B or A-B:STEP (inclusive, A ≤ B, STEP ≥ 1)");
        let (range, step) = match s.split_once(':') {
            Some((r, st)) => (r, st.trim().parse::<i64>().map_err(|_| bad())?),
            None => (s, 1),
        };
        // Allow a leading minus on the start (negative frame numbers exist in some pipelines).
        let split = range
            .char_indices()
            .skip(1)
            .find(|&(_, c)| c == '-')
            .map(|(i, _)| i);
        let (a, b) = match split {
            Some(i) => (&range[..i], &range[i + 1..]),
            None => (range, range),
        };
        let start = a.trim().parse::<i64>().map_err(|_| bad())?;
        let end = b.trim().parse::<i64>().map_err(|_| bad())?;
        if end < start || step < 1 {
            return Err(bad());
        }
        let count = (end as i128 - start as i128) / step as i128 + 1;
        if count > MAX_FRAMES as i128 {
            return Err(format!(
                "--frames {s:?}: {count} frames is more than the limit of {MAX_FRAMES}"
            ));
        }
        Ok(FrameRange { start, end, step })
    }

    pub fn frames(&self) -> Vec<i64> {
        (self.start..=self.end)
            .step_by(self.step as usize)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patterns() {
        let p = FramePattern::parse("sim/fluid_{:04}.ply").unwrap();
        assert!(p.is_sequence());
        assert_eq!(p.path(7), PathBuf::from("sim/fluid_0007.ply"));
        assert_eq!(p.path(12345), PathBuf::from("sim/fluid_12345.ply"));
        assert_eq!(p.raw(), "sim/fluid_{:04}.ply");
        let d = FramePattern::parse("stack/{:04}/").unwrap();
        assert_eq!(d.path(3), PathBuf::from("stack/0003/"));
        let plain = FramePattern::parse("stack/").unwrap();
        assert!(!plain.is_sequence());
        assert_eq!(plain.path(9), PathBuf::from("stack/"));
        assert_eq!(plain.root_dir(), PathBuf::from("stack/"));
        assert_eq!(d.root_dir(), PathBuf::from("stack/"));
        assert_eq!(
            FramePattern::parse("f_{:04}").unwrap().root_dir(),
            PathBuf::from(".")
        );
        assert_eq!(
            FramePattern::parse("f_{}.png").unwrap().path(42),
            PathBuf::from("f_42.png")
        );
        assert_eq!(
            FramePattern::parse("f_{:3}.png").unwrap().path(4),
            PathBuf::from("f_004.png")
        );
        assert!(FramePattern::parse("f_{:x}.png").is_err());
        assert!(FramePattern::parse("f_{:04}_{:04}.png").is_err());
        assert!(FramePattern::parse("f_{:04.png").is_err());
        // Widths beyond the limit are refused, not handed to the formatter (which panics
        // above 65535).
        assert!(FramePattern::parse("f_{:064}.ply").is_ok());
        for w in ["065", "65536", "99999999999999999999999"] {
            let e = FramePattern::parse(&format!("f_{{:{w}}}.ply")).unwrap_err();
            assert!(e.contains("width") || e.contains("placeholder"), "{e}");
        }
    }

    #[test]
    fn the_first_frame_on_disk_is_found_for_files_and_directories() {
        let d = tempfile::tempdir().unwrap();
        let root = d.path().display().to_string();
        for f in [12, 7, 30, 1000] {
            std::fs::write(d.path().join(format!("fluid_{f:04}.ply")), b"").unwrap();
            std::fs::create_dir_all(d.path().join(format!("stack/{f:04}"))).unwrap();
        }
        std::fs::write(d.path().join("fluid_0003.ply.bak"), b"").unwrap();
        std::fs::write(d.path().join("fluid_2.ply"), b"").unwrap(); // other width
        std::fs::write(d.path().join("fluid_x.ply"), b"").unwrap();
        let p = FramePattern::parse(&format!("{root}/fluid_{{:04}}.ply")).unwrap();
        assert_eq!(p.first_on_disk(), Some(7));
        let s = FramePattern::parse(&format!("{root}/stack/{{:04}}/")).unwrap();
        assert_eq!(s.first_on_disk(), Some(7));
        let none = FramePattern::parse(&format!("{root}/other_{{:04}}.ply")).unwrap();
        assert_eq!(none.first_on_disk(), None);
        assert_eq!(FramePattern::parse("x.ply").unwrap().first_on_disk(), None);
    }

    #[test]
    fn ranges() {
        assert_eq!(
            FrameRange::parse("1-5").unwrap().frames(),
            vec![1, 2, 3, 4, 5]
        );
        assert_eq!(
            FrameRange::parse("10-20:5").unwrap().frames(),
            vec![10, 15, 20]
        );
        assert_eq!(FrameRange::parse("10-19:5").unwrap().frames(), vec![10, 15]);
        assert_eq!(FrameRange::parse("7").unwrap().frames(), vec![7]);
        assert_eq!(
            FrameRange::parse("-2-1").unwrap().frames(),
            vec![-2, -1, 0, 1]
        );
        assert!(FrameRange::parse("0-99999999999").is_err());
        for bad in ["5-1", "1-5:0", "a-b", "1-", ""] {
            assert!(FrameRange::parse(bad).is_err(), "{bad}");
        }
    }
}
