//! Coarse liquid particle frames: [`read_particles`] reads one frame file.
//!
//! Formats, chosen by extension (case-insensitive):
//!
//! - `.ply` — see [`crate::io::ply`]: element `vertex` with `x, y, z` (float or double),
//!   optional `vx, vy, vz` (float or double, all three or none) and optional `id` (any
//!   integer type, non-negative). Other properties and other elements are ignored.
//! - `.vtk` — see [`crate::io::vtk`]: legacy VTK (ASCII or big-endian binary), `DATASET
//!   POLYDATA` or `UNSTRUCTURED_GRID` with `POINTS n float|double`; optional point-data
//!   arrays (`SCALARS`, `VECTORS` or `FIELD`) named `id`/`ids`/`particle_id` (ids) and
//!   `v`/`vel`/`velocity` (3 components, velocities), names case-insensitive.
//! - `.vtu`, `.vtp` — see [`crate::io::vtu`]: VTK XML `UnstructuredGrid` / `PolyData`
//!   (ascii, base64 or appended raw/base64 data, uncompressed or zlib, either byte order):
//!   the `Points` of every piece, and point-data arrays named as for legacy VTK (ids: 1
//!   component; velocities: 3 components).
//! - `.bgeo`, `.bgeo.gz`, `.bhclassic` — see [`crate::io::bgeo`]: Houdini's classic binary
//!   geometry (version 5), plain or gzip-compressed: the points' `P` (x, y, z), optional
//!   point attributes `v`/`vel`/`velocity` (3 floats, velocities) and `id` (1 int,
//!   non-negative). `.bgeo.sc` (Blosc) and Houdini 12+ JSON geometry are refused with a hint
//!   on how to convert them.
//! - `.xyz`, `.txt` — whitespace-separated text, one particle per line: 3 columns `x y z` or 6
//!   columns `x y z vx vy vz` (every line the same). `#` starts a comment (whole line or the
//!   rest of a line); blank lines are skipped. No ids.
//!
//! Every frame is validated: positions and velocities must be finite. A frame with zero
//! particles is valid here (the pipeline decides what an empty frame means).

use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::Path;

use super::error::IoError;
use crate::math::Real;

/// One frame of coarse particles. All present vectors have the same length; particle `i` is
/// `positions[i]` (with `velocities[i]`, `ids[i]` where present).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ParticleFrame {
    /// Positions, in the file's own length units.
    pub positions: Vec<[Real; 3]>,
    /// Per-particle velocity (`vx, vy, vz`), in the file's units per time unit, if the file has it.
    pub velocities: Option<Vec<[Real; 3]>>,
    /// Per-particle id (`id`), if the file has it; matches particles across frames.
    pub ids: Option<Vec<u64>>,
    /// Per-particle age (`age`: `iterfx smoke`'s caches, Houdini particles), if the file has
    /// it and its reader keeps it (PLY, BGEO).
    pub ages: Option<Vec<Real>>,
}

impl ParticleFrame {
    /// Number of particles.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// Whether the frame has no particles.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }
}

/// Reads one particle frame, choosing the format by extension (`.ply`, `.vtk`, `.vtu`,
/// `.vtp`, `.bgeo`, `.bgeo.gz`, `.xyz`, `.txt`; see the module docs).
///
/// Errors name the file: [`IoError::NotFound`], [`IoError::Corrupt`] for malformed or
/// truncated files, [`IoError::Invalid`] for missing attributes, non-finite values, an
/// unsupported extension, or a line/particle that is wrong (`particle 17: position is not
/// finite (NaN, 0, 1)`, `line 4: expected 3 columns (as on line 1), found 2`).
pub fn read_particles(path: &Path) -> Result<ParticleFrame, IoError> {
    let frame = match particle_format(path)? {
        Format::Ply => super::ply::read_ply_particles(path)?,
        Format::Vtk => super::vtk::read_vtk_particles(path)?,
        Format::Vtu => super::vtu::read_vtu_particles(path)?,
        Format::Bgeo => super::bgeo::read_bgeo_particles(path)?,
        Format::Xyz => {
            let file = File::open(path).map_err(|e| IoError::read(path, "open", e))?;
            read_xyz(path, BufReader::new(file))?
        }
    };
    validate(path, &frame)?;
    Ok(frame)
}

/// [`read_particles`] on the bytes of a frame file already in memory: the format is chosen
/// by `path`'s extension, and `path` names the file in errors.
pub fn parse_particles(path: &Path, bytes: &[u8]) -> Result<ParticleFrame, IoError> {
    let frame = match particle_format(path)? {
        Format::Ply => super::ply::parse_ply_particles(path, bytes)?,
        Format::Vtk => super::vtk::parse_vtk_particles(path, bytes)?,
        Format::Vtu => super::vtu::parse_vtu_particles(path, bytes)?,
        Format::Bgeo => super::bgeo::parse_bgeo_particles(path, bytes)?,
        Format::Xyz => read_xyz(path, bytes)?,
    };
    validate(path, &frame)?;
    Ok(frame)
}

/// The particle file formats, by extension.
enum Format {
    Ply,
    Vtk,
    Vtu,
    Bgeo,
    Xyz,
}

/// Double extensions of BGEO files (`Path::extension` sees only the last part).
const BGEO_SUFFIXES: [&str; 5] = [
    ".bgeo",
    ".bgeo.gz",
    ".bgeo.sc",
    ".bhclassic",
    ".bhclassic.gz",
];

fn particle_format(path: &Path) -> Result<Format, IoError> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    if BGEO_SUFFIXES.iter().any(|s| name.ends_with(s)) {
        return Ok(Format::Bgeo);
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .unwrap_or_default();
    match ext.as_str() {
        "ply" => Ok(Format::Ply),
        "vtk" => Ok(Format::Vtk),
        "vtu" | "vtp" => Ok(Format::Vtu),
        "xyz" | "txt" => Ok(Format::Xyz),
        _ => {
            let shown = if ext.is_empty() {
                "(none)".to_string()
            } else {
                format!("\".{}\"", super::error::one_line(&ext))
            };
            Err(IoError::Invalid {
                path: path.to_path_buf(),
                detail: format!(
                    "unsupported particle file extension {shown} (expected .ply, .vtk, .vtu, .vtp, .bgeo, .bgeo.gz, .xyz or .txt)"
                ),
            })
        }
    }
}

/// Checks lengths agree and that every position, velocity and age is finite.
pub(crate) fn validate(path: &Path, frame: &ParticleFrame) -> Result<(), IoError> {
    let invalid = |detail: String| IoError::Invalid {
        path: path.to_path_buf(),
        detail,
    };
    let n = frame.positions.len();
    if let Some(v) = &frame.velocities {
        if v.len() != n {
            return Err(invalid(format!("{} velocities for {n} particles", v.len())));
        }
    }
    if let Some(ids) = &frame.ids {
        if ids.len() != n {
            return Err(invalid(format!("{} ids for {n} particles", ids.len())));
        }
    }
    if let Some(ages) = &frame.ages {
        if ages.len() != n {
            return Err(invalid(format!("{} ages for {n} particles", ages.len())));
        }
        if let Some(i) = ages.iter().position(|a| !a.is_finite()) {
            return Err(invalid(format!(
                "particle {i}: age is not finite ({})",
                ages[i]
            )));
        }
    }
    let finite = |p: &[Real; 3]| p.iter().all(|c| c.is_finite());
    if let Some(i) = frame.positions.iter().position(|p| !finite(p)) {
        let p = frame.positions[i];
        return Err(invalid(format!(
            "particle {i}: position is not finite ({}, {}, {})",
            p[0], p[1], p[2]
        )));
    }
    if let Some(v) = &frame.velocities {
        if let Some(i) = v.iter().position(|p| !finite(p)) {
            let p = v[i];
            return Err(invalid(format!(
                "particle {i}: velocity is not finite ({}, {}, {})",
                p[0], p[1], p[2]
            )));
        }
    }
    Ok(())
}

/// Reads whitespace-separated `x y z` or `x y z vx vy vz` text (see the module docs).
fn read_xyz(path: &Path, mut reader: impl BufRead) -> Result<ParticleFrame, IoError> {
    let invalid = |detail: String| IoError::Invalid {
        path: path.to_path_buf(),
        detail,
    };
    let mut positions = Vec::new();
    let mut velocities = Vec::new();
    // (column count, line number where it was first seen)
    let mut columns: Option<(usize, usize)> = None;
    let mut line = String::new();
    let mut line_no = 0usize;
    let mut values = [0.0 as Real; 6];
    loop {
        line.clear();
        line_no += 1;
        match reader.read_line(&mut line) {
            Ok(0) => break,
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::InvalidData => {
                return Err(IoError::corrupt(
                    path,
                    "XYZ text",
                    format!("line {line_no}: not UTF-8 text"),
                ));
            }
            Err(e) => return Err(IoError::read(path, "read", e)),
        }
        let data = line.split('#').next().unwrap_or("");
        let mut count = 0usize;
        for word in data.split_whitespace() {
            if count < values.len() {
                values[count] = word.parse::<Real>().map_err(|_| {
                    invalid(format!(
                        "line {line_no}: cannot parse \"{}\" as a number",
                        super::error::one_line(&truncate(word, 40))
                    ))
                })?;
            }
            count += 1;
        }
        if count == 0 {
            continue;
        }
        match columns {
            None => {
                if count != 3 && count != 6 {
                    return Err(invalid(format!(
                        "line {line_no}: expected 3 columns (x y z) or 6 (x y z vx vy vz), found {count}"
                    )));
                }
                columns = Some((count, line_no));
            }
            Some((expected, first)) if expected != count => {
                return Err(invalid(format!(
                    "line {line_no}: expected {expected} columns (as on line {first}), found {count}"
                )));
            }
            Some(_) => {}
        }
        positions.push([values[0], values[1], values[2]]);
        if count == 6 {
            velocities.push([values[3], values[4], values[5]]);
        }
    }
    let has_velocity = matches!(columns, Some((6, _)));
    Ok(ParticleFrame {
        positions,
        velocities: has_velocity.then_some(velocities),
        ids: None,
        ages: None,
    })
}

/// At most `max` characters of `s`, with `…` when cut.
fn truncate(s: &str, max: usize) -> String {
    match s.char_indices().nth(max) {
        Some((at, _)) => format!("{}…", &s[..at]),
        None => s.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn write(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
        let path = dir.join(name);
        std::fs::File::create(&path)
            .unwrap()
            .write_all(text.as_bytes())
            .unwrap();
        path
    }

    #[test]
    fn xyz_three_columns_with_comments() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(
            dir.path(),
            "a.xyz",
            "# header comment\n0 0.5 1\n\n  2 3 4   # trailing\n-1e-3\t5 6\n",
        );
        let f = read_particles(&p).unwrap();
        assert_eq!(
            f.positions,
            vec![[0.0, 0.5, 1.0], [2.0, 3.0, 4.0], [-1e-3, 5.0, 6.0]]
        );
        assert_eq!(f.velocities, None);
        assert_eq!(f.ids, None);
    }

    #[test]
    fn txt_six_columns_gives_velocities() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(dir.path(), "a.TXT", "1 2 3 0.1 0.2 0.3\n4 5 6 -1 -2 -3\n");
        let f = read_particles(&p).unwrap();
        assert_eq!(f.positions, vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        assert_eq!(
            f.velocities,
            Some(vec![[0.1, 0.2, 0.3], [-1.0, -2.0, -3.0]])
        );
    }

    #[test]
    fn xyz_malformed_lines_name_the_line() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(dir.path(), "a.xyz", "# c\n1 2 3\n4 5\n");
        let m = read_particles(&p).unwrap_err().to_string();
        assert!(m.starts_with(&p.display().to_string()), "{m}");
        assert!(m.contains("line 3") && m.contains("found 2"), "{m}");

        let p = write(dir.path(), "b.xyz", "1 2 3\n\n4 five 6\n");
        let m = read_particles(&p).unwrap_err().to_string();
        assert!(m.contains("line 3") && m.contains("\"five\""), "{m}");

        let p = write(dir.path(), "c.xyz", "1 2 3 4\n");
        let m = read_particles(&p).unwrap_err().to_string();
        assert!(m.contains("line 1") && m.contains("found 4"), "{m}");

        let p = write(dir.path(), "d.xyz", "1 2 3\nnan 0 1\n");
        let m = read_particles(&p).unwrap_err().to_string();
        assert!(
            m.ends_with("particle 1: position is not finite (NaN, 0, 1)"),
            "{m}"
        );
        assert!(!m.contains('\n'));
    }

    #[test]
    fn empty_text_frame_is_valid() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(dir.path(), "e.xyz", "# nothing\n\n");
        let f = read_particles(&p).unwrap();
        assert!(f.is_empty());
    }

    #[test]
    fn missing_file_and_bad_extension() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("nope.ply");
        assert!(matches!(read_particles(&p), Err(IoError::NotFound { .. })));
        let p = write(dir.path(), "a.obj", "v 0 0 0\n");
        let m = read_particles(&p).unwrap_err().to_string();
        assert!(
            m.ends_with(
                "unsupported particle file extension \".obj\" \
                 (expected .ply, .vtk, .vtu, .vtp, .bgeo, .bgeo.gz, .xyz or .txt)"
            ),
            "{m}"
        );
        // `.gz` alone is not a particle format.
        let m = parse_particles(Path::new("a.gz"), b"")
            .unwrap_err()
            .to_string();
        assert!(
            m.contains("unsupported particle file extension \".gz\""),
            "{m}"
        );
    }

    /// BGEO is recognised by its double extensions, case-insensitively.
    #[test]
    fn bgeo_extensions() {
        // A 41-byte classic BGEO header with no points and no attributes.
        let mut empty = b"BgeoV".to_vec();
        for v in [5i32, 0, 0, 0, 0, 0, 0, 0, 0] {
            empty.extend_from_slice(&v.to_be_bytes());
        }
        for name in [
            "f.bgeo",
            "f.BGEO",
            "f.bgeo.gz",
            "f.Bgeo.GZ",
            "f.bhclassic",
            "f.v2.bhclassic.gz",
        ] {
            let f = parse_particles(Path::new(name), &empty).unwrap_or_else(|e| panic!("{e}"));
            assert!(f.is_empty(), "{name}");
        }
        let m = parse_particles(Path::new("f.bgeo.SC"), &empty)
            .unwrap_err()
            .to_string();
        assert!(
            m.starts_with("f.bgeo.SC: unsupported BGEO content (Blosc"),
            "{m}"
        );
        // The same bytes under another name are not BGEO.
        let m = parse_particles(Path::new("f.geo"), &empty)
            .unwrap_err()
            .to_string();
        assert!(
            m.contains("unsupported particle file extension \".geo\""),
            "{m}"
        );
    }

    /// A frame of the double_drop FLIP sequence as mantaflow wrote it (the repository's
    /// fixture, frames 4–11).
    #[test]
    fn reads_a_double_drop_frame() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/upres/double_drop/frame_0004.ply");
        let f = read_particles(&path).unwrap();
        // README: 20321 particles in every frame, positions only, domain [0,1]³ with liquid in
        // [0.0625, 0.9375]³.
        assert_eq!(f.len(), 20321);
        assert!(f.velocities.is_none());
        assert!(f.ids.is_none());
        for p in &f.positions {
            for c in p {
                assert!((0.0..=1.0).contains(c), "{p:?}");
            }
        }
    }
}
