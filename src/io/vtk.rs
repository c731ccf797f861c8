//! Legacy VTK particle input (`.vtk`, the "simple legacy format" of the VTK file-formats
//! document), read by hand.
//!
//! What is read:
//!
//! - The three header lines: `# vtk DataFile Version x.y`, a title (ignored), and `ASCII` or
//!   `BINARY`. Binary data is big-endian, as the format requires.
//! - `DATASET POLYDATA` or `DATASET UNSTRUCTURED_GRID` (other dataset types are refused as
//!   unsupported), with one `POINTS n float|double` section: the particle positions.
//! - Cell sections are skipped: `VERTICES`, `LINES`, `POLYGONS`, `TRIANGLE_STRIPS`, `CELLS`
//!   (both the classic `n size` form and the 5.x `OFFSETS` / `CONNECTIVITY` form) and
//!   `CELL_TYPES`.
//! - `POINT_DATA n` (n must equal the point count) attributes: `SCALARS name type [1-4]`
//!   (with an optional `LOOKUP_TABLE`), `VECTORS`, `NORMALS`, `TEXTURE_COORDINATES`,
//!   `TENSORS`, `TENSORS6`, `COLOR_SCALARS`, `LOOKUP_TABLE` and `FIELD name k` arrays
//!   (`name components tuples type`). Recognised, with names compared case-insensitively:
//!   - **ids**: a 1-component array named `id`, `ids` or `particle_id`, of any integer type
//!     (non-negative), or a float type holding non-negative whole numbers below 2⁵³;
//!   - **velocities**: a 3-component array (`VECTORS`, `SCALARS … 3` or a `FIELD` array)
//!     named `v`, `vel` or `velocity`, of any numeric type.
//!
//!   The first matching array wins; every other attribute is skipped. `CELL_DATA` attributes,
//!   dataset-level `FIELD` data and `METADATA` blocks are skipped.
//! - Data types: `bit` (skipped only), `unsigned_char`, `char`, `unsigned_short`, `short`,
//!   `unsigned_int`, `int`, `unsigned_long`, `long` (8 bytes), `float`, `double`,
//!   `vtkIdType` (4 bytes, as the legacy writer stores it) and the `vtktype{u,}int{8,16,32,64}`
//!   / `vtktypefloat{32,64}` names of format 5.x.
//!
//! Not read: `STRUCTURED_POINTS`, `STRUCTURED_GRID`, `RECTILINEAR_GRID` and field-only
//! files; XML VTK (`.vtp`, `.vtu`) is read by [`crate::io::vtu`].
//!
//! A lying header is harmless: before values are read (and before anything is allocated for
//! them), the claimed count is checked against the bytes left in the file (binary: the
//! exact size; ASCII: at least two bytes per value), so `POINTS 1000000000000 float` in a
//! small file is refused at once. As with PLY, finiteness is checked by
//! [`crate::io::particles::read_particles`].

use std::path::Path;

use super::error::{one_line, IoError};
use super::guard::check_fits;
use super::particles::ParticleFrame;
use crate::math::Real;

const FORMAT: &str = "VTK";

/// Reads a legacy VTK file as a particle frame (see the module docs).
pub fn read_vtk_particles(path: &Path) -> Result<ParticleFrame, IoError> {
    let bytes = std::fs::read(path).map_err(|e| IoError::read(path, "read", e))?;
    parse_vtk_particles(path, &bytes)
}

/// Parses the bytes of a legacy VTK file (`path` only names the file in errors).
pub fn parse_vtk_particles(path: &Path, bytes: &[u8]) -> Result<ParticleFrame, IoError> {
    let mut cur = Cursor {
        bytes,
        pos: 0,
        path,
        binary: false,
    };
    let version = cur.line().unwrap_or_default();
    let version_text = String::from_utf8_lossy(version);
    if !version_text
        .trim_start()
        .to_ascii_lowercase()
        .starts_with("# vtk datafile version")
    {
        return Err(cur.corrupt(format!(
            "not a legacy VTK file (line 1 is {}, expected \"# vtk DataFile Version …\")",
            shown(version)
        )));
    }
    if cur.line().is_none() {
        return Err(cur.corrupt("file ends after line 1 (expected a title line)".to_string()));
    }
    let encoding = cur.line().unwrap_or_default();
    cur.binary = match String::from_utf8_lossy(encoding)
        .trim()
        .to_ascii_uppercase()
        .as_str()
    {
        "ASCII" => false,
        "BINARY" => true,
        _ => {
            return Err(cur.corrupt(format!(
                "line 3 is {}, expected ASCII or BINARY",
                shown(encoding)
            )))
        }
    };
    match cur.keyword().as_deref() {
        Some("DATASET") => {}
        Some(other) => {
            return Err(cur.invalid(format!(
                "expected DATASET after the header, found {}",
                shown(other.as_bytes())
            )))
        }
        None => return Err(cur.invalid("no DATASET (and no POINTS section)".to_string())),
    }
    let dataset = cur.word("DATASET type")?.to_ascii_uppercase();
    if dataset != "POLYDATA" && dataset != "UNSTRUCTURED_GRID" {
        return Err(IoError::Unsupported {
            path: path.to_path_buf(),
            format: FORMAT,
            detail: format!(
                "DATASET {} (particles are read from POLYDATA or UNSTRUCTURED_GRID)",
                one_line(&dataset)
            ),
        });
    }

    let mut state = State::default();
    while let Some(kw) = cur.keyword() {
        match kw.as_str() {
            "POINTS" => read_points(&mut cur, &mut state)?,
            "VERTICES" | "LINES" | "POLYGONS" | "TRIANGLE_STRIPS" | "CELLS" => {
                let a = cur.count(&kw)?;
                let b = cur.count(&kw)?;
                skip_cells(&mut cur, &kw, a, b)?;
            }
            "CELL_TYPES" => {
                let n = cur.count(&kw)?;
                cur.values(DType::I32, n, "CELL_TYPES", None)?;
            }
            "POINT_DATA" => {
                let n = cur.count(&kw)?;
                let Some(points) = &state.positions else {
                    return Err(cur.invalid("POINT_DATA before POINTS".to_string()));
                };
                if n != points.len() as u64 {
                    return Err(cur.invalid(format!(
                        "POINT_DATA has {n} values for {} points",
                        points.len()
                    )));
                }
                state.assoc = Assoc::Point(n);
            }
            "CELL_DATA" => {
                let n = cur.count(&kw)?;
                state.assoc = Assoc::Cell(n);
            }
            "SCALARS" => {
                let tuples = state.tuples(&cur, &kw)?;
                let name = cur.word("SCALARS name")?;
                let dtype = cur.dtype("SCALARS")?;
                let mut comps = 1;
                if let Some(t) = cur.peek_word() {
                    if t.bytes().all(|b| b.is_ascii_digit()) {
                        comps = cur.count("SCALARS components")?;
                    }
                }
                if cur
                    .peek_word()
                    .is_some_and(|t| t.eq_ignore_ascii_case("LOOKUP_TABLE"))
                {
                    cur.word("LOOKUP_TABLE")?;
                    cur.word("LOOKUP_TABLE name")?;
                }
                let section = format!("SCALARS {name}");
                read_array(&mut cur, &mut state, &section, &name, dtype, comps, tuples)?;
            }
            "VECTORS" | "NORMALS" => {
                let tuples = state.tuples(&cur, &kw)?;
                let name = cur.word(&kw)?;
                let dtype = cur.dtype(&kw)?;
                let section = format!("{kw} {name}");
                let name = if kw == "VECTORS" { name } else { String::new() };
                read_array(&mut cur, &mut state, &section, &name, dtype, 3, tuples)?;
            }
            "TEXTURE_COORDINATES" => {
                let tuples = state.tuples(&cur, &kw)?;
                let name = cur.word(&kw)?;
                let dim = cur.count(&kw)?;
                let dtype = cur.dtype(&kw)?;
                let section = format!("{kw} {name}");
                read_array(&mut cur, &mut state, &section, "", dtype, dim, tuples)?;
            }
            "TENSORS" | "TENSORS6" => {
                let tuples = state.tuples(&cur, &kw)?;
                let name = cur.word(&kw)?;
                let dtype = cur.dtype(&kw)?;
                let comps = if kw == "TENSORS" { 9 } else { 6 };
                let section = format!("{kw} {name}");
                read_array(&mut cur, &mut state, &section, "", dtype, comps, tuples)?;
            }
            "COLOR_SCALARS" => {
                let tuples = state.tuples(&cur, &kw)?;
                let name = cur.word(&kw)?;
                let comps = cur.count(&kw)?;
                let dtype = if cur.binary { DType::U8 } else { DType::F32 };
                let section = format!("{kw} {name}");
                read_array(&mut cur, &mut state, &section, "", dtype, comps, tuples)?;
            }
            "LOOKUP_TABLE" => {
                let name = cur.word(&kw)?;
                let size = cur.count(&kw)?;
                let dtype = if cur.binary { DType::U8 } else { DType::F32 };
                let section = format!("{kw} {name}");
                read_array(&mut cur, &mut state, &section, "", dtype, 4, size)?;
            }
            "FIELD" => {
                let _name = cur.word("FIELD name")?;
                let arrays = cur.count("FIELD")?;
                for _ in 0..arrays {
                    while cur
                        .peek_word()
                        .is_some_and(|t| t.eq_ignore_ascii_case("METADATA"))
                    {
                        cur.word("METADATA")?;
                        cur.skip_metadata();
                    }
                    let name = cur.word("FIELD array name")?;
                    if name == "NULL_ARRAY" {
                        continue;
                    }
                    let comps = cur.count(&format!("FIELD array {name}"))?;
                    let tuples = cur.count(&format!("FIELD array {name}"))?;
                    let dtype = cur.dtype(&format!("FIELD array {name}"))?;
                    let section = format!("FIELD array {name}");
                    // Arrays of dataset or cell field data, or of another length, are skipped.
                    let matchable = matches!(state.assoc, Assoc::Point(n) if n == tuples);
                    if !matchable && (is_id_name(&name) || is_velocity_name(&name)) {
                        if let Assoc::Point(n) = state.assoc {
                            return Err(cur
                                .invalid(format!("{section} has {tuples} tuples for {n} points")));
                        }
                    }
                    let name = if matchable { name } else { String::new() };
                    read_array(&mut cur, &mut state, &section, &name, dtype, comps, tuples)?;
                }
            }
            "METADATA" => cur.skip_metadata(),
            other => {
                return Err(cur.corrupt(format!(
                    "line {}: unexpected keyword {}",
                    cur.line_number(),
                    shown(other.as_bytes())
                )))
            }
        }
    }
    let Some(positions) = state.positions else {
        return Err(cur.invalid(format!("DATASET {dataset} has no POINTS section")));
    };
    Ok(ParticleFrame {
        positions,
        velocities: state.velocities,
        ids: state.ids,
        ages: None,
    })
}

/// What the arrays that follow are attached to.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
enum Assoc {
    /// Before any `POINT_DATA` / `CELL_DATA`.
    #[default]
    None,
    Point(u64),
    Cell(u64),
}

#[derive(Default)]
struct State {
    positions: Option<Vec<[Real; 3]>>,
    velocities: Option<Vec<[Real; 3]>>,
    ids: Option<Vec<u64>>,
    assoc: Assoc,
}

impl State {
    /// Tuples per attribute array in the current `POINT_DATA` / `CELL_DATA` block.
    fn tuples(&self, cur: &Cursor, kw: &str) -> Result<u64, IoError> {
        match self.assoc {
            Assoc::Point(n) | Assoc::Cell(n) => Ok(n),
            Assoc::None => Err(cur.invalid(format!("{kw} before POINT_DATA or CELL_DATA"))),
        }
    }
}

pub(super) fn is_id_name(name: &str) -> bool {
    ["id", "ids", "particle_id"]
        .iter()
        .any(|n| n.eq_ignore_ascii_case(name))
}

pub(super) fn is_velocity_name(name: &str) -> bool {
    ["v", "vel", "velocity"]
        .iter()
        .any(|n| n.eq_ignore_ascii_case(name))
}

fn read_points(cur: &mut Cursor, state: &mut State) -> Result<(), IoError> {
    if state.positions.is_some() {
        return Err(cur.invalid("second POINTS section".to_string()));
    }
    let n = cur.count("POINTS")?;
    let dtype = cur.dtype("POINTS")?;
    if !matches!(dtype, DType::F32 | DType::F64) {
        return Err(IoError::Unsupported {
            path: cur.path.to_path_buf(),
            format: FORMAT,
            detail: format!("POINTS type {} (expected float or double)", dtype.name()),
        });
    }
    let values = 3u128 * n as u128;
    cur.check_fits(values, dtype, &format!("POINTS claims {n} points"))?;
    let mut positions = vec![[0.0; 3]; n as usize];
    cur.values(
        dtype,
        values as u64,
        "POINTS",
        Some(&mut |i, v| {
            positions[i / 3][i % 3] = v.real();
            Ok(())
        }),
    )?;
    state.positions = Some(positions);
    Ok(())
}

/// Skips a cell section given its two header numbers (`n size`, or in format 5.x
/// `offsets connectivity` followed by `OFFSETS type` and `CONNECTIVITY type` arrays).
fn skip_cells(cur: &mut Cursor, kw: &str, a: u64, b: u64) -> Result<(), IoError> {
    if cur
        .peek_word()
        .is_some_and(|t| t.eq_ignore_ascii_case("OFFSETS"))
    {
        cur.word("OFFSETS")?;
        let t = cur.dtype(&format!("{kw} OFFSETS"))?;
        cur.values(t, a, &format!("{kw} OFFSETS"), None)?;
        let next = cur.word(&format!("{kw} CONNECTIVITY"))?;
        if !next.eq_ignore_ascii_case("CONNECTIVITY") {
            return Err(cur.corrupt(format!(
                "{kw}: expected CONNECTIVITY after OFFSETS, found {}",
                shown(next.as_bytes())
            )));
        }
        let t = cur.dtype(&format!("{kw} CONNECTIVITY"))?;
        cur.values(t, b, &format!("{kw} CONNECTIVITY"), None)
    } else {
        cur.values(DType::I32, b, kw, None)
    }
}

/// Reads one attribute array of `tuples × comps` values: keeps it as ids or velocities when
/// `name` says so and the shape fits, skips it otherwise. An empty `name` never matches.
fn read_array(
    cur: &mut Cursor,
    state: &mut State,
    section: &str,
    name: &str,
    dtype: DType,
    comps: u64,
    tuples: u64,
) -> Result<(), IoError> {
    let count = tuples as u128 * comps as u128;
    let point_data = matches!(state.assoc, Assoc::Point(n) if n == tuples);
    let want_ids = point_data && comps == 1 && state.ids.is_none() && is_id_name(name);
    let want_vel = point_data && comps == 3 && state.velocities.is_none() && is_velocity_name(name);
    cur.check_fits(count, dtype, &format!("{section} claims {count} values"))?;
    let count = count as u64;
    if want_ids {
        if dtype == DType::Bit {
            return Err(cur.unsupported(format!("{section}: bit ids")));
        }
        let mut ids = vec![0u64; tuples as usize];
        let path = cur.path;
        cur.values(
            dtype,
            count,
            section,
            Some(&mut |i, v| {
                ids[i] = v.id().map_err(|why| IoError::Invalid {
                    path: path.to_path_buf(),
                    detail: format!("particle {i}: id {why}"),
                })?;
                Ok(())
            }),
        )?;
        state.ids = Some(ids);
    } else if want_vel {
        let mut vel = vec![[0.0; 3]; tuples as usize];
        cur.values(
            dtype,
            count,
            section,
            Some(&mut |i, v| {
                vel[i / 3][i % 3] = v.real();
                Ok(())
            }),
        )?;
        state.velocities = Some(vel);
    } else {
        cur.values(dtype, count, section, None)?;
    }
    Ok(())
}

/// A value as read: integers exactly, floats as `f64` (also the XML reader's, [`super::vtu`]).
#[derive(Clone, Copy, Debug)]
pub(super) enum Num {
    Int(i128),
    Float(f64),
}

impl Num {
    pub(super) fn real(self) -> Real {
        match self {
            Num::Int(i) => i as Real,
            Num::Float(f) => f,
        }
    }

    /// As a particle id; the error text follows "id ".
    pub(super) fn id(self) -> Result<u64, String> {
        match self {
            Num::Int(i) if i < 0 => Err(format!("{i} is negative")),
            Num::Int(i) => u64::try_from(i).map_err(|_| format!("{i} is too large")),
            Num::Float(f) if f >= 0.0 && f.fract() == 0.0 && f < 9_007_199_254_740_992.0 => {
                Ok(f as u64)
            }
            Num::Float(f) => Err(format!("{f} is not a non-negative whole number below 2^53")),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum DType {
    Bit,
    U8,
    I8,
    U16,
    I16,
    U32,
    I32,
    U64,
    I64,
    F32,
    F64,
}

impl DType {
    fn parse(word: &str) -> Option<DType> {
        Some(match word.to_ascii_lowercase().as_str() {
            "bit" => DType::Bit,
            "unsigned_char" | "vtktypeuint8" => DType::U8,
            "char" | "signed_char" | "vtktypeint8" => DType::I8,
            "unsigned_short" | "vtktypeuint16" => DType::U16,
            "short" | "vtktypeint16" => DType::I16,
            "unsigned_int" | "vtktypeuint32" => DType::U32,
            "int" | "vtkidtype" | "vtktypeint32" => DType::I32,
            "unsigned_long" | "vtktypeuint64" => DType::U64,
            "long" | "vtktypeint64" => DType::I64,
            "float" | "vtktypefloat32" => DType::F32,
            "double" | "vtktypefloat64" => DType::F64,
            _ => return None,
        })
    }

    fn name(self) -> &'static str {
        match self {
            DType::Bit => "bit",
            DType::U8 => "unsigned_char",
            DType::I8 => "char",
            DType::U16 => "unsigned_short",
            DType::I16 => "short",
            DType::U32 => "unsigned_int",
            DType::I32 => "int",
            DType::U64 => "unsigned_long",
            DType::I64 => "long",
            DType::F32 => "float",
            DType::F64 => "double",
        }
    }

    /// Bytes per binary value (`bit` is handled apart).
    fn size(self) -> usize {
        match self {
            DType::Bit | DType::U8 | DType::I8 => 1,
            DType::U16 | DType::I16 => 2,
            DType::U32 | DType::I32 | DType::F32 => 4,
            DType::U64 | DType::I64 | DType::F64 => 8,
        }
    }

    /// Decodes one big-endian value (`b.len() == self.size()`).
    fn decode(self, b: &[u8]) -> Num {
        let be2 = || [b[0], b[1]];
        let be4 = || [b[0], b[1], b[2], b[3]];
        let be8 = || [b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]];
        match self {
            DType::Bit | DType::U8 => Num::Int(b[0].into()),
            DType::I8 => Num::Int((b[0] as i8).into()),
            DType::U16 => Num::Int(u16::from_be_bytes(be2()).into()),
            DType::I16 => Num::Int(i16::from_be_bytes(be2()).into()),
            DType::U32 => Num::Int(u32::from_be_bytes(be4()).into()),
            DType::I32 => Num::Int(i32::from_be_bytes(be4()).into()),
            DType::U64 => Num::Int(u64::from_be_bytes(be8()).into()),
            DType::I64 => Num::Int(i64::from_be_bytes(be8()).into()),
            DType::F32 => Num::Float(f32::from_be_bytes(be4()).into()),
            DType::F64 => Num::Float(f64::from_be_bytes(be8())),
        }
    }
}

/// Receives value `i` of a section.
type Sink<'s> = &'s mut dyn FnMut(usize, Num) -> Result<(), IoError>;

/// A position in the file's bytes: text keywords and ASCII values are words separated by
/// whitespace; binary values follow their keyword line directly.
struct Cursor<'a> {
    bytes: &'a [u8],
    pos: usize,
    path: &'a Path,
    binary: bool,
}

impl<'a> Cursor<'a> {
    fn corrupt(&self, detail: String) -> IoError {
        IoError::corrupt(self.path, FORMAT, detail)
    }

    fn invalid(&self, detail: String) -> IoError {
        IoError::Invalid {
            path: self.path.to_path_buf(),
            detail,
        }
    }

    fn unsupported(&self, detail: String) -> IoError {
        IoError::Unsupported {
            path: self.path.to_path_buf(),
            format: FORMAT,
            detail,
        }
    }

    fn remaining(&self) -> usize {
        self.bytes.len() - self.pos
    }

    /// 1-based line of the current position (for messages).
    fn line_number(&self) -> usize {
        1 + self.bytes[..self.pos]
            .iter()
            .filter(|&&b| b == b'\n')
            .count()
    }

    /// The rest of the current line (without `\r\n`), moving past it; `None` at the end.
    fn line(&mut self) -> Option<&'a [u8]> {
        if self.pos >= self.bytes.len() {
            return None;
        }
        let rest = &self.bytes[self.pos..];
        let end = rest.iter().position(|&b| b == b'\n');
        let line = &rest[..end.unwrap_or(rest.len())];
        self.pos += end.map_or(rest.len(), |e| e + 1);
        Some(line.strip_suffix(b"\r").unwrap_or(line))
    }

    fn skip_space(&mut self) {
        while self.pos < self.bytes.len() && self.bytes[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
    }

    fn token(&mut self) -> Option<&'a [u8]> {
        self.skip_space();
        let start = self.pos;
        while self.pos < self.bytes.len() && !self.bytes[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
        (self.pos > start).then(|| &self.bytes[start..self.pos])
    }

    /// The next word on the *current line*, without consuming it (`None` at a line end, so a
    /// peek never runs into binary data that follows a header line).
    fn peek_word(&self) -> Option<String> {
        let mut p = self.pos;
        while p < self.bytes.len() && matches!(self.bytes[p], b' ' | b'\t' | b'\r') {
            p += 1;
        }
        if p >= self.bytes.len() || self.bytes[p] == b'\n' {
            // Keywords like LOOKUP_TABLE and OFFSETS sit on the next line.
            let mut q = p;
            while q < self.bytes.len() && self.bytes[q].is_ascii_whitespace() {
                q += 1;
            }
            let start = q;
            while q < self.bytes.len() && !self.bytes[q].is_ascii_whitespace() {
                q += 1;
            }
            let w = &self.bytes[start..q];
            // Only a keyword (letters, digits, '_') is returned from the next line.
            return (!w.is_empty() && w[0].is_ascii_alphabetic())
                .then(|| String::from_utf8_lossy(w).into_owned())
                .filter(|s| s.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_'));
        }
        let start = p;
        while p < self.bytes.len() && !self.bytes[p].is_ascii_whitespace() {
            p += 1;
        }
        Some(String::from_utf8_lossy(&self.bytes[start..p]).into_owned())
    }

    /// The next keyword, upper-cased; `None` at the end of the file.
    fn keyword(&mut self) -> Option<String> {
        self.token()
            .map(|t| String::from_utf8_lossy(t).to_ascii_uppercase())
    }

    /// The next word, which must exist (`what` names it in the error).
    fn word(&mut self, what: &str) -> Result<String, IoError> {
        match self.token() {
            Some(t) => Ok(String::from_utf8_lossy(t).into_owned()),
            None => Err(self.corrupt(format!("file ends before {what}"))),
        }
    }

    /// A non-negative count.
    fn count(&mut self, what: &str) -> Result<u64, IoError> {
        let w = self.word(what)?;
        w.parse::<u64>().map_err(|_| {
            self.corrupt(format!(
                "line {}: {what}: expected a count, found {}",
                self.line_number(),
                shown(w.as_bytes())
            ))
        })
    }

    fn dtype(&mut self, what: &str) -> Result<DType, IoError> {
        let w = self.word(what)?;
        DType::parse(&w)
            .ok_or_else(|| self.unsupported(format!("{what}: data type {}", shown(w.as_bytes()))))
    }

    /// Bytes left for data: in binary, those after the current (keyword) line.
    fn data_remaining(&self) -> usize {
        if !self.binary {
            return self.remaining();
        }
        match self.bytes[self.pos..].iter().position(|&b| b == b'\n') {
            Some(nl) => self.remaining() - nl - 1,
            None => 0,
        }
    }

    /// Refuses `values` values of `dtype` that cannot fit in the rest of the file (binary:
    /// their exact size; ASCII: two bytes each, less the last separator).
    fn check_fits(&self, values: u128, dtype: DType, claim: &str) -> Result<(), IoError> {
        let rest = self.data_remaining() as u128;
        let needed = if self.binary {
            if dtype == DType::Bit {
                values.div_ceil(8)
            } else {
                values * dtype.size() as u128
            }
        } else {
            (2 * values).saturating_sub(1)
        };
        let enc = if self.binary { "binary" } else { "ASCII" };
        check_fits(self.path, FORMAT, needed, rest, |needed, rest| {
            format!(
                "{claim} (at least {needed} bytes of {enc} data), but only {rest} bytes are left"
            )
        })
    }

    /// Reads `count` values of `dtype`, passing each to `sink` (or skipping them when there is
    /// none).
    fn values(
        &mut self,
        dtype: DType,
        count: u64,
        section: &str,
        mut sink: Option<Sink>,
    ) -> Result<(), IoError> {
        self.check_fits(
            count as u128,
            dtype,
            &format!("{section} claims {count} values"),
        )?;
        if self.binary {
            // The data starts on the line after the keyword line.
            self.line();
            if dtype == DType::Bit {
                let n = (count as usize).div_ceil(8);
                let bits = self.take(n, section)?;
                if let Some(sink) = sink.as_mut() {
                    for i in 0..count as usize {
                        sink(i, Num::Int(((bits[i / 8] >> (7 - i % 8)) & 1).into()))?;
                    }
                }
                return Ok(());
            }
            let size = dtype.size();
            let data = self.take(count as usize * size, section)?;
            if let Some(sink) = sink.as_mut() {
                for (i, b) in data.chunks_exact(size).enumerate() {
                    sink(i, dtype.decode(b))?;
                }
            }
            return Ok(());
        }
        for i in 0..count as usize {
            let Some(t) = self.token() else {
                return Err(
                    self.corrupt(format!("{section}: file ends after {i} of {count} values"))
                );
            };
            let Some(sink) = sink.as_mut() else {
                continue;
            };
            let v = parse_ascii(t, dtype).ok_or_else(|| IoError::Invalid {
                path: self.path.to_path_buf(),
                detail: format!(
                    "line {}: {section}: cannot parse {} as {}",
                    self.line_number(),
                    shown(t),
                    dtype.name()
                ),
            })?;
            sink(i, v)?;
        }
        Ok(())
    }

    fn take(&mut self, n: usize, section: &str) -> Result<&'a [u8], IoError> {
        if n > self.remaining() {
            return Err(self.corrupt(format!(
                "{section}: truncated binary data (needs {n} bytes, only {} left)",
                self.remaining()
            )));
        }
        let out = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(out)
    }

    /// Skips a `METADATA` block: the rest of its line, then lines up to a blank one.
    fn skip_metadata(&mut self) {
        self.line();
        while let Some(l) = self.line() {
            if l.iter().all(|b| b.is_ascii_whitespace()) {
                break;
            }
        }
    }
}

fn parse_ascii(t: &[u8], dtype: DType) -> Option<Num> {
    let s = std::str::from_utf8(t).ok()?;
    // `float` values are rounded to f32 as VTK stores them, so an ASCII file reads exactly
    // like its binary twin.
    match dtype {
        DType::F32 => return s.parse::<f32>().ok().map(|v| Num::Float(v.into())),
        DType::F64 => return s.parse::<f64>().ok().map(Num::Float),
        _ => {}
    }
    match s.parse::<i128>() {
        Ok(i) => Some(Num::Int(i)),
        // Some writers print integer arrays as floats ("3.0", "1e3").
        Err(_) => s.parse::<f64>().ok().map(Num::Float),
    }
}

/// A word from the file, quoted, on one line and at most 40 characters.
fn shown(w: &[u8]) -> String {
    let text = String::from_utf8_lossy(w);
    let cut: String = text.chars().take(40).collect();
    let more = if text.chars().count() > 40 { "…" } else { "" };
    format!("\"{}{more}\"", one_line(&cut))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::particles::read_particles;
    use std::path::PathBuf;

    /// A minimal legacy VTK writer for the tests (ASCII or big-endian binary).
    struct Writer {
        binary: bool,
        out: Vec<u8>,
    }

    impl Writer {
        fn new(binary: bool, dataset: &str) -> Writer {
            let enc = if binary { "BINARY" } else { "ASCII" };
            let mut w = Writer {
                binary,
                out: Vec::new(),
            };
            w.line(&format!(
                "# vtk DataFile Version 3.0\nparticles written by the test\n{enc}\nDATASET {dataset}"
            ));
            w
        }

        fn line(&mut self, s: &str) {
            self.out.extend_from_slice(s.as_bytes());
            self.out.push(b'\n');
        }

        /// Values of VTK type `ty`, converted from f64.
        fn values(&mut self, ty: &str, values: &[f64]) {
            if !self.binary {
                let words: Vec<String> = values
                    .iter()
                    .map(|&v| match ty {
                        "float" => format!("{}", v as f32),
                        "double" => format!("{v}"),
                        _ => format!("{}", v as i64),
                    })
                    .collect();
                // Nine values a line, as VTK writes them.
                for chunk in words.chunks(9) {
                    self.line(&chunk.join(" "));
                }
                return;
            }
            for &v in values {
                match ty {
                    "float" => self.out.extend((v as f32).to_be_bytes()),
                    "double" => self.out.extend(v.to_be_bytes()),
                    "int" | "vtkIdType" => self.out.extend((v as i32).to_be_bytes()),
                    "unsigned_int" => self.out.extend((v as u32).to_be_bytes()),
                    "long" | "vtktypeint64" => self.out.extend((v as i64).to_be_bytes()),
                    "unsigned_char" => self.out.push(v as u8),
                    other => panic!("test writer: type {other}"),
                }
            }
            self.out.push(b'\n');
        }

        fn section(&mut self, header: &str, ty: &str, values: &[f64]) {
            self.line(header);
            self.values(ty, values);
        }
    }

    fn positions(n: usize) -> Vec<[f64; 3]> {
        (0..n)
            .map(|i| {
                let f = i as f64;
                [0.25 * f + 0.1, -1.5 + f / 3.0, 1e3 + 0.125 * f]
            })
            .collect()
    }

    fn flat(v: &[[f64; 3]]) -> Vec<f64> {
        v.iter().flatten().copied().collect()
    }

    fn as_f32(v: &[[f64; 3]]) -> Vec<[f64; 3]> {
        v.iter().map(|p| p.map(|c| f64::from(c as f32))).collect()
    }

    fn tmp(dir: &tempfile::TempDir, name: &str, bytes: &[u8]) -> PathBuf {
        let p = dir.path().join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    }

    /// POLYDATA with VERTICES, optional ids and velocities, an unrelated scalar with a
    /// lookup table, normals, and cell data.
    fn polydata(binary: bool, ty: &str, with_id: bool, with_vel: bool) -> Vec<u8> {
        let n = 7;
        let pos = positions(n);
        let mut w = Writer::new(binary, "POLYDATA");
        w.section(&format!("POINTS {n} {ty}"), ty, &flat(&pos));
        let verts: Vec<f64> = (0..n).flat_map(|i| [1.0, i as f64]).collect();
        w.section(&format!("VERTICES {n} {}", 2 * n), "int", &verts);
        w.line(&format!("POINT_DATA {n}"));
        w.section(
            "SCALARS density float 1\nLOOKUP_TABLE default",
            "float",
            &vec![1000.0; n],
        );
        if with_id {
            let ids: Vec<f64> = (0..n).map(|i| (100 + 3 * i) as f64).collect();
            w.section("SCALARS Id int\nLOOKUP_TABLE default", "int", &ids);
        }
        w.section(&format!("NORMALS normals {ty}"), ty, &vec![0.5; 3 * n]);
        if with_vel {
            let vel: Vec<f64> = (0..3 * n).map(|i| 0.5 * i as f64 - 2.0).collect();
            w.section(&format!("VECTORS Velocity {ty}"), ty, &vel);
        }
        w.line(&format!("CELL_DATA {n}"));
        w.section(
            "SCALARS id int 1\nLOOKUP_TABLE default",
            "int",
            &vec![-1.0; n],
        );
        w.out
    }

    #[test]
    fn polydata_round_trips_ascii_binary_float_double() {
        let dir = tempfile::tempdir().unwrap();
        for binary in [false, true] {
            for ty in ["float", "double"] {
                for with_id in [false, true] {
                    for with_vel in [false, true] {
                        let bytes = polydata(binary, ty, with_id, with_vel);
                        let p = tmp(&dir, "f.vtk", &bytes);
                        let f = read_particles(&p).unwrap();
                        let case = format!("binary={binary} {ty} id={with_id} vel={with_vel}");
                        let want = positions(7);
                        let want = if ty == "float" { as_f32(&want) } else { want };
                        assert_eq!(f.positions, want, "{case}");
                        let ids: Vec<u64> = (0..7).map(|i| 100 + 3 * i).collect();
                        assert_eq!(f.ids, with_id.then_some(ids), "{case}");
                        let vel: Vec<[f64; 3]> = (0..7)
                            .map(|i| {
                                let b = 3.0 * i as f64;
                                [0.5 * b - 2.0, 0.5 * (b + 1.0) - 2.0, 0.5 * (b + 2.0) - 2.0]
                            })
                            .collect();
                        assert_eq!(f.velocities, with_vel.then_some(vel), "{case}");
                    }
                }
            }
        }
    }

    #[test]
    fn unstructured_grid_classic_and_offsets_cells() {
        let dir = tempfile::tempdir().unwrap();
        let pos = positions(4);
        for binary in [false, true] {
            for modern in [false, true] {
                let mut w = Writer::new(binary, "UNSTRUCTURED_GRID");
                w.line("FIELD FieldData 1");
                w.section("TIME 1 1 double", "double", &[0.04]);
                w.section("POINTS 4 double", "double", &flat(&pos));
                if modern {
                    w.line("CELLS 5 4");
                    w.section(
                        "OFFSETS vtktypeint64",
                        "vtktypeint64",
                        &[0.0, 1.0, 2.0, 3.0, 4.0],
                    );
                    w.section(
                        "CONNECTIVITY vtktypeint64",
                        "vtktypeint64",
                        &[0.0, 1.0, 2.0, 3.0],
                    );
                } else {
                    let cells: Vec<f64> = (0..4).flat_map(|i| [1.0, i as f64]).collect();
                    w.section("CELLS 4 8", "int", &cells);
                }
                w.section("CELL_TYPES 4", "int", &[1.0; 4]);
                w.line("POINT_DATA 4");
                w.section(
                    "SCALARS particle_id unsigned_int",
                    "unsigned_int",
                    &[9.0, 8.0, 7.0, 6.0],
                );
                let p = tmp(&dir, "u.vtk", &w.out);
                let f = read_particles(&p).unwrap();
                assert_eq!(f.positions, pos, "binary={binary} modern={modern}");
                assert_eq!(f.ids, Some(vec![9, 8, 7, 6]));
                assert_eq!(f.velocities, None);
            }
        }
    }

    #[test]
    fn field_data_arrays() {
        let dir = tempfile::tempdir().unwrap();
        let pos = positions(5);
        for binary in [false, true] {
            let mut w = Writer::new(binary, "POLYDATA");
            w.section("POINTS 5 float", "float", &flat(&pos));
            w.line("POINT_DATA 5");
            w.line("FIELD FieldData 3");
            w.section("mass 1 5 double", "double", &[1.0; 5]);
            w.line(
                "METADATA\nINFORMATION 1\nNAME L2_NORM_RANGE LOCATION vtkDataArray\nDATA 2 1 1\n",
            );
            w.section("VEL 3 5 float", "float", &[0.25; 15]);
            w.section("IDS 1 5 long", "long", &[5.0, 4.0, 3.0, 2.0, 1.0]);
            let p = tmp(&dir, "field.VTK", &w.out);
            let f = read_particles(&p).unwrap();
            assert_eq!(f.positions, as_f32(&pos));
            assert_eq!(f.velocities, Some(vec![[0.25; 3]; 5]));
            assert_eq!(f.ids, Some(vec![5, 4, 3, 2, 1]));
        }
        // A velocity field array of the wrong length names itself.
        let mut w = Writer::new(false, "POLYDATA");
        w.section("POINTS 2 float", "float", &[0.0; 6]);
        w.line("POINT_DATA 2\nFIELD FieldData 1");
        w.section("velocity 3 3 float", "float", &[0.0; 9]);
        let p = tmp(&dir, "short.vtk", &w.out);
        let m = read_particles(&p).unwrap_err().to_string();
        assert!(
            m.ends_with("FIELD array velocity has 3 tuples for 2 points"),
            "{m}"
        );
    }

    #[test]
    fn truncated_binary_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let bytes = polydata(true, "float", false, false);
        // Cut inside the POINTS data.
        let at = bytes.windows(6).position(|w| w == b"float\n").unwrap() + 6;
        let p = tmp(&dir, "cut.vtk", &bytes[..at + 40]);
        let e = read_particles(&p).unwrap_err();
        let m = e.to_string();
        assert!(matches!(e, IoError::Corrupt { .. }), "{m}");
        assert!(m.starts_with(&p.display().to_string()), "{m}");
        assert!(
            m.contains("POINTS claims 7 points (at least 84 bytes of binary data), but only 40"),
            "{m}"
        );
        // Cut inside the last attribute.
        let p = tmp(&dir, "cut2.vtk", &bytes[..bytes.len() - 5]);
        let m = read_particles(&p).unwrap_err().to_string();
        assert!(m.contains("SCALARS id claims 7 values"), "{m}");
        assert!(!m.contains('\n'));
    }

    #[test]
    fn lying_count_is_refused_before_allocating() {
        let dir = tempfile::tempdir().unwrap();
        for binary in [false, true] {
            let mut w = Writer::new(binary, "POLYDATA");
            w.section("POINTS 1000000000000 float", "float", &[0.0; 30]);
            let p = tmp(&dir, "huge.vtk", &w.out);
            let t = std::time::Instant::now();
            let m = read_particles(&p).unwrap_err().to_string();
            assert!(t.elapsed().as_secs_f64() < 1.0);
            assert!(m.contains("POINTS claims 1000000000000 points"), "{m}");
        }
        let mut w = Writer::new(true, "POLYDATA");
        w.section("POINTS 2 float", "float", &[0.0; 6]);
        w.line("POINT_DATA 2");
        w.section("FIELD f 1\nmass 3 99999999999999 float", "float", &[0.0; 6]);
        let p = tmp(&dir, "huge2.vtk", &w.out);
        let m = read_particles(&p).unwrap_err().to_string();
        assert!(m.contains("claims 299999999999997 values"), "{m}");
    }

    #[test]
    fn nan_position_names_the_particle() {
        let dir = tempfile::tempdir().unwrap();
        let mut pos: Vec<[f64; 3]> = (0..20).map(|i| [i as f64, 0.0, 1.0]).collect();
        pos[17][0] = f64::NAN;
        for binary in [false, true] {
            let mut w = Writer::new(binary, "POLYDATA");
            w.section("POINTS 20 float", "float", &flat(&pos));
            let p = tmp(&dir, "nan.vtk", &w.out);
            let m = read_particles(&p).unwrap_err().to_string();
            assert_eq!(
                m,
                format!(
                    "{}: particle 17: position is not finite (NaN, 0, 1)",
                    p.display()
                )
            );
        }
    }

    #[test]
    fn unsupported_and_malformed_files() {
        let dir = tempfile::tempdir().unwrap();
        let check = |name: &str, bytes: &[u8], want: &str| {
            let p = tmp(&dir, name, bytes);
            let m = read_particles(&p).unwrap_err().to_string();
            assert!(m.starts_with(&p.display().to_string()), "{m}");
            assert!(m.contains(want), "{m} / {want}");
            assert!(!m.contains('\n'), "{m:?}");
        };
        check(
            "sp.vtk",
            b"# vtk DataFile Version 3.0\nimage\nASCII\nDATASET STRUCTURED_POINTS\nDIMENSIONS 2 2 2\n",
            "unsupported VTK content (DATASET STRUCTURED_POINTS",
        );
        check(
            "nopoints.vtk",
            b"# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\n",
            "DATASET POLYDATA has no POINTS section",
        );
        check(
            "header.vtk",
            b"ply\nformat ascii 1.0\n",
            "not a legacy VTK file",
        );
        check("empty.vtk", b"", "not a legacy VTK file");
        check(
            "enc.vtk",
            b"# vtk DataFile Version 3.0\nt\nXML\nDATASET POLYDATA\n",
            "line 3 is \"XML\", expected ASCII or BINARY",
        );
        check(
            "int.vtk",
            b"# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\nPOINTS 1 int\n0 0 0\n",
            "POINTS type int (expected float or double)",
        );
        check(
            "count.vtk",
            b"# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\nPOINTS 1 float\n0 0 0\nPOINT_DATA 2\n",
            "POINT_DATA has 2 values for 1 points",
        );
        check(
            "word.vtk",
            b"# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\nPOINTS 1 float\n0 zero 0\n",
            "line 6: POINTS: cannot parse \"zero\" as float",
        );
        check(
            "kw.vtk",
            b"# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\nPOINTS 1 float\n0 0 0\nBOGUS 3\n",
            "line 7: unexpected keyword \"BOGUS\"",
        );
        check(
            "negid.vtk",
            b"# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\nPOINTS 2 float\n0 0 0 1 1 1\n\
POINT_DATA 2\nSCALARS id int\nLOOKUP_TABLE default\n3 -4\n",
            "particle 1: id -4 is negative",
        );
        check(
            "fracid.vtk",
            b"# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\nPOINTS 2 float\n0 0 0 1 1 1\n\
POINT_DATA 2\nSCALARS ID double\nLOOKUP_TABLE default\n3 4.5\n",
            "particle 1: id 4.5 is not a non-negative whole number",
        );
        check(
            "ends.vtk",
            b"# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\nPOINTS 2 float\n0 0 0 1 1 1\n\
POINT_DATA 2\nVECTORS vel float\n1 2 3\n",
            "VECTORS vel claims 6 values (at least 11 bytes of ASCII data), but only 7 bytes",
        );
        check(
            "ends2.vtk",
            b"# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\nPOINTS 2 float\n0 0 0 1 1 1\n\
POINT_DATA 2\nVECTORS vel float\n1 2 3            \n",
            "VECTORS vel: file ends after 3 of 6 values",
        );
        check(
            "before.vtk",
            b"# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\nSCALARS a float\n",
            "SCALARS before POINT_DATA or CELL_DATA",
        );
    }

    #[test]
    fn float_ids_and_empty_frames() {
        let dir = tempfile::tempdir().unwrap();
        // Float-typed ids are accepted when whole; zero points is a valid (empty) frame.
        let text = b"# vtk DataFile Version 4.2\nt\nascii\ndataset polydata\npoints 3 double\n\
0 0 0\n1 1 1\n2 2 2\npoint_data 3\nscalars ids float 1\nlookup_table default\n7 8 9\n";
        let p = tmp(&dir, "a.vtk", text);
        let f = read_particles(&p).unwrap();
        assert_eq!(f.ids, Some(vec![7, 8, 9]));
        let text = b"# vtk DataFile Version 3.0\nt\nBINARY\nDATASET POLYDATA\nPOINTS 0 float\n\n";
        let p = tmp(&dir, "e.vtk", text);
        assert!(read_particles(&p).unwrap().is_empty());
    }
}
