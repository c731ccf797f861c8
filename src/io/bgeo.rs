//! BGEO particle input: Houdini's classic binary geometry (`.bgeo`, `.bgeo.gz`,
//! `.bhclassic`), points only, read by hand.
//!
//! The layout (all numbers big-endian; checked against two files written by partio):
//!
//! - A 41-byte header: the magic `Bgeo`, the byte `V`, the version (int32, must be 5), then
//!   eight int32 counts: points, primitives, point groups, primitive groups, point
//!   attributes, vertex attributes, primitive attributes, detail attributes.
//! - One definition per point attribute: the name (uint16 length, then the bytes), the size
//!   in 4-byte words (uint16) and the Houdini type code (int32), then
//!   - for type 0 (float), 1 (int) and 5 (vector): `size` words of default values;
//!   - for type 4 (index, i.e. an indexed string): an int32 count of strings, each a uint16
//!     length and its bytes (no default values).
//!
//!   Type 2 (string) and unknown codes are refused as unsupported: their per-point size is
//!   not known. A size of 0 is refused as corrupt (Houdini never writes one).
//! - Per point: `P` as four float32 (x, y, z, w), then every point attribute's `size` words in
//!   definition order.
//! - Primitives, groups, vertex and detail attributes follow; they are not read.
//!
//! What is taken from a point:
//!
//! - **position**: x, y, z of `P`, as stored. The fourth component w is ignored (not divided
//!   by), as partio does: Houdini keeps a point's position and its rational weight `Pw`
//!   apart, and w only matters for NURBS/Bézier control points; particle writers store 1.
//! - **velocity**: the first point attribute named `v`, `vel` or `velocity` (names compared
//!   case-insensitively), which must be float or vector typed with size 3; any other shape
//!   (e.g. size 2, or int) is an error rather than silently dropped velocities.
//! - **id**: the first point attribute named `id` (case-insensitively), which must be int
//!   typed with size 1; a negative id is an error naming the point.
//! - **age**: the first point attribute named `age` (case-insensitively) when it is one
//!   float (Houdini's particle age); another shape is skipped like any other attribute.
//!
//! Every other point attribute is skipped (its size still counts in the per-point record).
//!
//! Compression: a file that starts with the gzip magic (`1f 8b`) is inflated first, whatever
//! its extension. The inflated size is bounded: inflation stops once the point data the
//! header describes is in memory, and neither that nor the whole stream may exceed
//! [`MAX_INFLATED_BYTES`], so a small file that inflates to gigabytes (or whose header claims
//! more points than the limit allows) is refused without holding more than the limit. The
//! rest of the stream is still decoded (into a scratch buffer) to check its CRC, so a
//! truncated stream is an error.
//!
//! A lying header is harmless: the bytes the points need (count × record size) are checked
//! against the bytes that follow the attribute definitions before anything is allocated for
//! them, so a header that claims 2³¹ − 1 points in a 100-byte file is refused at once.
//!
//! Not read, refused with a one-line message that says how to convert: Blosc-compressed
//! `.bgeo.sc`, and the geometry format of Houdini 12 and later (binary JSON, starting with
//! `7f 4e 53 4a` — what Houdini writes to `.bgeo` today — or ASCII JSON), and ASCII classic
//! `.geo` (`PGEOMETRY`). As with PLY and VTK, finiteness is checked by
//! [`crate::io::particles::read_particles`].

use std::io::Read;
use std::path::Path;

use super::error::{one_line, IoError};
use super::guard::check_fits;
use super::particles::ParticleFrame;
use crate::math::Real;

const FORMAT: &str = "BGEO";

/// The most bytes a compressed BGEO file may inflate to (4 GiB): enough for about
/// 100 million points with position, velocity and id.
pub const MAX_INFLATED_BYTES: u64 = 4 << 30;

/// The bytes before the attribute definitions: magic, `V`, version and eight counts.
const HEADER_BYTES: usize = 41;

/// The least bytes one attribute definition can take (name length, size, type code).
const MIN_DEFINITION_BYTES: u64 = 8;

const GZIP_MAGIC: [u8; 2] = [0x1f, 0x8b];

/// How to get a file this reader can read, for the refusal messages.
const CONVERT_HINT: &str = "convert it to .ply (e.g. Houdini's `gconvert in.bgeo.sc out.ply`), \
                            or save classic binary geometry from Houdini (.bhclassic, which \
                            reads as .bgeo)";

/// Houdini's type codes for point attributes.
const TYPE_FLOAT: i32 = 0;
const TYPE_INT: i32 = 1;
const TYPE_STRING: i32 = 2;
const TYPE_INDEX: i32 = 4;
const TYPE_VECTOR: i32 = 5;

/// Reads a classic BGEO file (plain or gzip-compressed) as a particle frame (see the module
/// docs).
///
/// Does not check finiteness; [`crate::io::particles::read_particles`] does.
pub fn read_bgeo_particles(path: &Path) -> Result<ParticleFrame, IoError> {
    refuse_blosc(path)?;
    let bytes = std::fs::read(path).map_err(|e| IoError::read(path, "read", e))?;
    parse_bgeo_particles(path, &bytes)
}

/// [`read_bgeo_particles`] on the bytes of a file already in memory (`path` names the file
/// in errors, and a `.bgeo.sc` name is refused).
pub fn parse_bgeo_particles(path: &Path, bytes: &[u8]) -> Result<ParticleFrame, IoError> {
    parse_with_limit(path, bytes, MAX_INFLATED_BYTES)
}

/// [`parse_bgeo_particles`] with the inflation limit as a parameter (for tests).
fn parse_with_limit(path: &Path, bytes: &[u8], limit: u64) -> Result<ParticleFrame, IoError> {
    refuse_blosc(path)?;
    if bytes.starts_with(&GZIP_MAGIC) {
        let inflated = inflate(path, bytes, limit)?;
        parse_plain(path, &inflated)
    } else {
        parse_plain(path, bytes)
    }
}

/// Refuses a `.bgeo.sc` name (Blosc compression).
fn refuse_blosc(path: &Path) -> Result<(), IoError> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    if name.ends_with(".sc") {
        return Err(IoError::Unsupported {
            path: path.to_path_buf(),
            format: FORMAT,
            detail: format!("Blosc-compressed .bgeo.sc is not read; {CONVERT_HINT}"),
        });
    }
    Ok(())
}

/// One point attribute definition, as far as reading the points needs it.
#[derive(Clone, Debug, PartialEq)]
struct Attribute {
    name: String,
    /// Size in 4-byte words.
    size: u16,
    /// Houdini type code.
    type_code: i32,
}

/// The header and point attribute definitions.
#[derive(Debug)]
struct Header {
    points: u64,
    attributes: Vec<Attribute>,
    /// Offset of the first point.
    data_start: usize,
}

impl Header {
    /// Bytes per point: `P` (4 words) and every attribute's words.
    fn record_bytes(&self) -> u64 {
        4 * (4 + self.attributes.iter().map(|a| a.size as u64).sum::<u64>())
    }

    /// Offset just past the last point (u128: a lying header must not overflow).
    fn points_end(&self) -> u128 {
        self.data_start as u128 + self.points as u128 * self.record_bytes() as u128
    }
}

/// Why the header could not be parsed.
enum Stop {
    /// The bytes end inside the header; the message for a complete file.
    Short(String),
    /// Anything else.
    Error(IoError),
}

impl From<IoError> for Stop {
    fn from(e: IoError) -> Self {
        Stop::Error(e)
    }
}

/// Parses uncompressed BGEO bytes.
fn parse_plain(path: &Path, bytes: &[u8]) -> Result<ParticleFrame, IoError> {
    let header = match parse_header(path, bytes) {
        Ok(h) => h,
        Err(Stop::Short(detail)) => return Err(IoError::corrupt(path, FORMAT, detail)),
        Err(Stop::Error(e)) => return Err(e),
    };
    let layout = Layout::new(path, &header.attributes)?;
    check_points_fit(path, &header, bytes.len())?;
    read_points(path, bytes, &header, &layout)
}

/// Refuses a header whose points need more bytes than `available` (the whole file).
fn check_points_fit(path: &Path, header: &Header, available: usize) -> Result<(), IoError> {
    check_fits(
        path,
        FORMAT,
        header.points_end(),
        available as u128,
        |_, _| {
            format!(
                "header claims {} points of {} bytes each ({} bytes), but only {} bytes \
             follow the attribute definitions",
                header.points,
                header.record_bytes(),
                header.points as u128 * header.record_bytes() as u128,
                available.saturating_sub(header.data_start)
            )
        },
    )
}

/// A big-endian reader over bytes whose end is reported as [`Stop::Short`].
struct Cursor<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize, what: &dyn Fn() -> String) -> Result<&'a [u8], Stop> {
        match self.bytes.get(self.pos..).and_then(|rest| rest.get(..n)) {
            Some(s) => {
                self.pos += n;
                Ok(s)
            }
            None => Err(Stop::Short(format!(
                "file ends in {} ({} bytes in all)",
                what(),
                self.bytes.len()
            ))),
        }
    }

    fn u16(&mut self, what: &dyn Fn() -> String) -> Result<u16, Stop> {
        let b = self.take(2, what)?;
        Ok(u16::from_be_bytes([b[0], b[1]]))
    }

    fn i32(&mut self, what: &dyn Fn() -> String) -> Result<i32, Stop> {
        let b = self.take(4, what)?;
        Ok(i32::from_be_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn left(&self) -> u64 {
        self.bytes.len().saturating_sub(self.pos) as u64
    }
}

/// Parses the header and the point attribute definitions (see the module docs).
fn parse_header(path: &Path, bytes: &[u8]) -> Result<Header, Stop> {
    check_magic(path, bytes)?;
    let mut cur = Cursor { bytes, pos: 5 };
    let header = || "the header".to_string();
    let version = cur.i32(&header)?;
    if version != 5 {
        return Err(Stop::Error(IoError::Unsupported {
            path: path.to_path_buf(),
            format: FORMAT,
            detail: format!("classic BGEO version {version} (only version 5 is read)"),
        }));
    }
    const NAMES: [&str; 8] = [
        "points",
        "primitives",
        "point groups",
        "primitive groups",
        "point attributes",
        "vertex attributes",
        "primitive attributes",
        "detail attributes",
    ];
    let mut counts = [0u64; 8];
    for (count, name) in counts.iter_mut().zip(NAMES) {
        let n = cur.i32(&header)?;
        *count = u64::try_from(n).map_err(|_| {
            IoError::corrupt(
                path,
                FORMAT,
                format!("header: negative count of {name} ({n})"),
            )
        })?;
    }
    let (points, n_attributes) = (counts[0], counts[4]);
    if n_attributes * MIN_DEFINITION_BYTES > cur.left() {
        return Err(Stop::Short(format!(
            "header claims {n_attributes} point attributes (at least {} bytes of \
             definitions), but only {} bytes follow the header",
            n_attributes * MIN_DEFINITION_BYTES,
            cur.left()
        )));
    }
    let mut attributes = Vec::new();
    for k in 0..n_attributes {
        attributes.push(parse_definition(path, &mut cur, k)?);
    }
    Ok(Header {
        points,
        attributes,
        data_start: cur.pos,
    })
}

/// Checks the magic and `V`, naming the other Houdini formats this reader does not read.
fn check_magic(path: &Path, bytes: &[u8]) -> Result<(), Stop> {
    let unsupported = |what: &str| {
        Stop::Error(IoError::Unsupported {
            path: path.to_path_buf(),
            format: FORMAT,
            detail: format!("{what}; only classic binary BGEO is read: {CONVERT_HINT}"),
        })
    };
    if bytes.starts_with(b"Bgeo") {
        return match bytes.get(4) {
            Some(b'V') => Ok(()),
            Some(&b) => Err(Stop::Error(IoError::corrupt(
                path,
                FORMAT,
                format!("byte 4 is 0x{b:02x}, expected 'V' after the magic \"Bgeo\""),
            ))),
            None => Err(Stop::Short(format!(
                "file ends in the header ({} bytes in all)",
                bytes.len()
            ))),
        };
    }
    if bytes.starts_with(&[0x7f, b'N', b'S', b'J']) {
        return Err(unsupported(
            "Houdini 12+ binary JSON geometry (the format Houdini now writes to .bgeo)",
        ));
    }
    let first = bytes.iter().find(|b| !b.is_ascii_whitespace());
    if first == Some(&b'[') || first == Some(&b'{') {
        return Err(unsupported("Houdini 12+ ASCII JSON geometry"));
    }
    if bytes.starts_with(b"PGEOMETRY") {
        return Err(unsupported("classic ASCII geometry (.geo)"));
    }
    if bytes.len() < 4 && b"Bgeo".starts_with(bytes) {
        return Err(Stop::Short(format!(
            "file ends in the magic ({} bytes in all)",
            bytes.len()
        )));
    }
    let shown: Vec<String> = bytes.iter().take(4).map(|b| format!("{b:02x}")).collect();
    Err(Stop::Error(IoError::corrupt(
        path,
        FORMAT,
        format!(
            "not a BGEO file (starts with [{}], expected \"Bgeo\")",
            shown.join(" ")
        ),
    )))
}

/// Parses point attribute definition `k` (0-based).
fn parse_definition(path: &Path, cur: &mut Cursor, k: u64) -> Result<Attribute, Stop> {
    let at = || format!("the definition of point attribute {k}");
    let len = cur.u16(&at)?;
    let name = one_line(&String::from_utf8_lossy(cur.take(len as usize, &at)?));
    let named = || format!("the definition of point attribute {k} ({})", shown(&name));
    let size = cur.u16(&named)?;
    let type_code = cur.i32(&named)?;
    let corrupt = |detail: String| Stop::Error(IoError::corrupt(path, FORMAT, detail));
    if size == 0 {
        return Err(corrupt(format!(
            "point attribute {k} ({}) has size 0",
            shown(&name)
        )));
    }
    match type_code {
        TYPE_FLOAT | TYPE_INT | TYPE_VECTOR => {
            cur.take(4 * size as usize, &named)?;
        }
        TYPE_INDEX => {
            let strings = cur.i32(&named)?;
            let strings = u64::try_from(strings).map_err(|_| {
                corrupt(format!(
                    "point attribute {k} ({}): negative string count {strings}",
                    shown(&name)
                ))
            })?;
            for _ in 0..strings {
                let n = cur.u16(&named)?;
                cur.take(n as usize, &named)?;
            }
        }
        TYPE_STRING => {
            return Err(Stop::Error(IoError::Unsupported {
                path: path.to_path_buf(),
                format: FORMAT,
                detail: format!(
                    "point attribute {k} ({}) has type 2 (string), whose size per point is \
                     not stored",
                    shown(&name)
                ),
            }))
        }
        other => {
            return Err(Stop::Error(IoError::Unsupported {
                path: path.to_path_buf(),
                format: FORMAT,
                detail: format!(
                    "point attribute {k} ({}) has unknown type code {other} (known: 0 float, \
                     1 int, 4 index, 5 vector)",
                    shown(&name)
                ),
            }))
        }
    }
    Ok(Attribute {
        name,
        size,
        type_code,
    })
}

/// A name for messages: quoted, at most 40 characters.
fn shown(name: &str) -> String {
    match name.char_indices().nth(40) {
        Some((at, _)) => format!("\"{}…\"", &name[..at]),
        None => format!("\"{name}\""),
    }
}

/// Where velocity and id sit in a point record (byte offsets), if present.
#[derive(Debug, Default)]
struct Layout {
    velocity: Option<usize>,
    id: Option<usize>,
    age: Option<usize>,
}

impl Layout {
    /// Finds the velocity and id attributes and checks their shape (see the module docs).
    fn new(path: &Path, attributes: &[Attribute]) -> Result<Layout, IoError> {
        let invalid = |detail: String| IoError::Invalid {
            path: path.to_path_buf(),
            detail,
        };
        let mut layout = Layout::default();
        let mut offset = 16usize;
        for a in attributes {
            let lower = a.name.to_ascii_lowercase();
            if layout.velocity.is_none() && matches!(lower.as_str(), "v" | "vel" | "velocity") {
                if a.size != 3 || !matches!(a.type_code, TYPE_FLOAT | TYPE_VECTOR) {
                    return Err(invalid(format!(
                        "point attribute {} is {}, expected a velocity of 3 floats",
                        shown(&a.name),
                        describe(a)
                    )));
                }
                layout.velocity = Some(offset);
            } else if layout.id.is_none() && lower == "id" {
                if a.size != 1 || a.type_code != TYPE_INT {
                    return Err(invalid(format!(
                        "point attribute {} is {}, expected an id of 1 int",
                        shown(&a.name),
                        describe(a)
                    )));
                }
                layout.id = Some(offset);
            } else if layout.age.is_none()
                && lower == "age"
                && a.size == 1
                && a.type_code == TYPE_FLOAT
            {
                layout.age = Some(offset);
            }
            offset += 4 * a.size as usize;
        }
        Ok(layout)
    }
}

/// `3 floats`, `2 ints`, `1 vector`…: an attribute's shape for messages.
fn describe(a: &Attribute) -> String {
    let kind = match a.type_code {
        TYPE_FLOAT => "float",
        TYPE_INT => "int",
        TYPE_INDEX => "index",
        TYPE_VECTOR => "vector float",
        _ => "value",
    };
    let plural = if a.size == 1 { "" } else { "s" };
    format!("{} {kind}{plural}", a.size)
}

/// Reads the points (their bytes are known to fit).
fn read_points(
    path: &Path,
    bytes: &[u8],
    header: &Header,
    layout: &Layout,
) -> Result<ParticleFrame, IoError> {
    let n = header.points as usize;
    let record = header.record_bytes() as usize;
    let data = &bytes[header.data_start..header.points_end() as usize];
    let mut positions = Vec::with_capacity(n);
    let mut velocities = layout.velocity.map(|_| Vec::with_capacity(n));
    let mut ids = layout.id.map(|_| Vec::with_capacity(n));
    let mut ages = layout.age.map(|_| Vec::with_capacity(n));
    for (i, r) in data.chunks_exact(record).enumerate() {
        if let (Some(at), Some(a)) = (layout.age, ages.as_mut()) {
            a.push(f32::from_bits(word(r, at)) as Real);
        }
        positions.push(vec3(r, 0));
        if let (Some(at), Some(v)) = (layout.velocity, velocities.as_mut()) {
            v.push(vec3(r, at));
        }
        if let (Some(at), Some(ids)) = (layout.id, ids.as_mut()) {
            let id = word(r, at) as i32;
            let id = u64::try_from(id).map_err(|_| IoError::Invalid {
                path: path.to_path_buf(),
                detail: format!("point {i}: id {id} is negative"),
            })?;
            ids.push(id);
        }
    }
    Ok(ParticleFrame {
        positions,
        velocities,
        ids,
        ages,
    })
}

/// The big-endian word at byte `at` of a record.
fn word(r: &[u8], at: usize) -> u32 {
    u32::from_be_bytes([r[at], r[at + 1], r[at + 2], r[at + 3]])
}

/// Three big-endian float32 from byte `at` of a record.
fn vec3(r: &[u8], at: usize) -> [Real; 3] {
    let f = |k: usize| f32::from_bits(word(r, at + 4 * k)) as Real;
    [f(0), f(1), f(2)]
}

/// Inflates a gzip-compressed file: up to the end of the point data the header describes,
/// then the rest into a scratch buffer to check the stream; refuses more than `limit` bytes
/// (see the module docs).
fn inflate(path: &Path, gz: &[u8], limit: u64) -> Result<Vec<u8>, IoError> {
    let too_big = |detail: String| IoError::DecoderLimit {
        path: path.to_path_buf(),
        format: "gzip BGEO",
        detail,
    };
    let mut decoder = flate2::read::GzDecoder::new(gz);
    let mut chunk = vec![0u8; 1 << 16];
    let read = |decoder: &mut flate2::read::GzDecoder<&[u8]>, chunk: &mut [u8]| {
        decoder
            .read(chunk)
            .map_err(|e| IoError::corrupt(path, FORMAT, format!("gzip stream: {e}")))
    };
    let mut out = Vec::new();
    // The inflated bytes the header says the points end at, once it has been parsed.
    let mut wanted: Option<u128> = None;
    // Retry the header parse only when the bytes have doubled (linear work overall).
    let mut next_try = HEADER_BYTES;
    while wanted.is_none_or(|w| (out.len() as u128) < w) {
        let n = read(&mut decoder, &mut chunk)?;
        if n == 0 {
            return Ok(out); // parse_plain reports what is missing
        }
        out.extend_from_slice(&chunk[..n]);
        if out.len() as u64 > limit {
            return Err(too_big(format!(
                "inflates to more than {limit} bytes before the end of the point data"
            )));
        }
        if wanted.is_none() && out.len() >= next_try {
            next_try = out.len().saturating_mul(2);
            match parse_header(path, &out) {
                Ok(h) => {
                    if h.points_end() > limit as u128 {
                        return Err(too_big(format!(
                            "header claims {} points of {} bytes each, more than the limit of \
                             {limit} inflated bytes",
                            h.points,
                            h.record_bytes()
                        )));
                    }
                    wanted = Some(h.points_end());
                }
                Err(Stop::Short(_)) => {}
                Err(Stop::Error(e)) => return Err(e),
            }
        }
    }
    let mut total = out.len() as u64;
    loop {
        let n = read(&mut decoder, &mut chunk)?;
        if n == 0 {
            return Ok(out);
        }
        total += n as u64;
        if total > limit {
            return Err(too_big(format!("inflates to more than {limit} bytes")));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::particles::{parse_particles, read_particles};
    use std::io::Write;
    use std::path::PathBuf;

    /// One point attribute for [`write_bgeo`]: per-point words (`size` per point).
    struct Attr {
        name: String,
        type_code: i32,
        size: u16,
        words: Vec<u32>,
        /// Strings of a type-4 (index) attribute's table.
        strings: Vec<String>,
    }

    impl Attr {
        fn floats(name: &str, size: u16, values: &[f32]) -> Attr {
            let code = if size == 3 { TYPE_VECTOR } else { TYPE_FLOAT };
            Attr::raw(
                name,
                code,
                size,
                values.iter().map(|v| v.to_bits()).collect(),
            )
        }
        fn ints(name: &str, size: u16, values: &[i32]) -> Attr {
            Attr::raw(
                name,
                TYPE_INT,
                size,
                values.iter().map(|&v| v as u32).collect(),
            )
        }
        fn raw(name: &str, type_code: i32, size: u16, words: Vec<u32>) -> Attr {
            Attr {
                name: name.to_string(),
                type_code,
                size,
                words,
                strings: Vec::new(),
            }
        }
    }

    /// Test-only BGEO writer: classic version 5, points only, the `00 ff` end bytes partio
    /// writes. `counts` overrides the header's point and attribute counts when set.
    fn write_bgeo(points: &[[f32; 4]], attrs: &[Attr], counts: Option<(i32, i32)>) -> Vec<u8> {
        let (np, na) = counts.unwrap_or((points.len() as i32, attrs.len() as i32));
        let mut b = b"BgeoV".to_vec();
        for v in [5, np, 0, 0, 0, na, 0, 0, 0] {
            b.extend_from_slice(&i32::to_be_bytes(v));
        }
        for a in attrs {
            b.extend_from_slice(&(a.name.len() as u16).to_be_bytes());
            b.extend_from_slice(a.name.as_bytes());
            b.extend_from_slice(&a.size.to_be_bytes());
            b.extend_from_slice(&a.type_code.to_be_bytes());
            if a.type_code == TYPE_INDEX {
                b.extend_from_slice(&(a.strings.len() as i32).to_be_bytes());
                for s in &a.strings {
                    b.extend_from_slice(&(s.len() as u16).to_be_bytes());
                    b.extend_from_slice(s.as_bytes());
                }
            } else {
                for k in 0..a.size {
                    b.extend_from_slice(&(k as u32 * 7).to_be_bytes());
                }
            }
        }
        for (i, p) in points.iter().enumerate() {
            for c in p {
                b.extend_from_slice(&c.to_be_bytes());
            }
            for a in attrs {
                let s = a.size as usize;
                for w in &a.words[i * s..(i + 1) * s] {
                    b.extend_from_slice(&w.to_be_bytes());
                }
            }
        }
        b.extend_from_slice(&[0x00, 0xff]);
        b
    }

    fn gzip(bytes: &[u8]) -> Vec<u8> {
        let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
        e.write_all(bytes).unwrap();
        e.finish().unwrap()
    }

    fn fixture(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/bgeo")
            .join(name)
    }

    /// Three points with velocity and id.
    fn sample() -> (Vec<[f32; 4]>, Vec<Attr>) {
        let pts = vec![
            [0.5, -1.25, 2.0, 1.0],
            [1e-3, 3.5, -7.0, 1.0],
            [100.0, 0.0, 0.25, 1.0],
        ];
        let vel: Vec<f32> = (0..9).map(|k| k as f32 * 0.5 - 2.0).collect();
        let attrs = vec![
            Attr::ints("id", 1, &[7, 0, 123_456]),
            Attr::floats("v", 3, &vel),
        ];
        (pts, attrs)
    }

    fn parse(bytes: &[u8]) -> Result<ParticleFrame, IoError> {
        parse_particles(Path::new("frame.bgeo"), bytes)
    }

    /// The error message for `bytes`, checked to be one line naming `frame.bgeo`.
    fn message(bytes: &[u8]) -> String {
        let m = parse(bytes).unwrap_err().to_string();
        assert!(m.starts_with("frame.bgeo: "), "{m}");
        assert!(!m.contains('\n') && !m.contains('\r'), "{m:?}");
        m
    }

    /// Min and max over the positions.
    fn bounds(f: &ParticleFrame) -> ([Real; 3], [Real; 3]) {
        let mut lo = [Real::INFINITY; 3];
        let mut hi = [Real::NEG_INFINITY; 3];
        for p in &f.positions {
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        (lo, hi)
    }

    /// Bounding boxes, first position and velocity computed with a separate decoder
    /// (Python's gzip + struct, by hand), as float32 values.
    #[test]
    fn reads_the_two_real_files() {
        type Case = (&'static str, usize, [f32; 3], [f32; 3], [f32; 3], [f32; 3]);
        let cases: [Case; 2] = [
            (
                "ParticleData_Fluid_50.bgeo",
                4732,
                [-1.498_310_1, -0.007_562_048, -1.497_527_2],
                [1.499_594, 0.111_778_87, 1.495_114_3],
                [-0.399_794_4, 0.005_495_872_3, -0.151_329_86],
                [-0.212_161_1, -0.045_639_656, 0.170_455_26],
            ),
            (
                "dam_break_frame_9_6859_particles.bgeo",
                6859,
                [-1.951_632_4, 0.035_682_14, -0.710_431_9],
                [-0.387_621_97, 0.681_650_1, 0.710_896_13],
                [-1.910_224_2, 0.058_644_753, 0.157_893_87],
                [0.367_050_7, -0.417_628_38, 0.426_599_23],
            ),
        ];
        for (name, n, lo, hi, p0, v0) in cases {
            let path = fixture(name);
            let f = read_particles(&path).unwrap();
            assert_eq!(f.len(), n, "{name}");
            let r = |a: [f32; 3]| a.map(|c| c as Real);
            assert_eq!(bounds(&f), (r(lo), r(hi)), "{name}");
            assert_eq!(f.positions[0], r(p0), "{name}");
            let v = f.velocities.as_ref().expect("velocity attribute");
            assert_eq!(v.len(), n);
            assert_eq!(v[0], r(v0), "{name}");
            assert!(v.iter().any(|v| v != &[0.0; 3]));
            // ids: a permutation of 0..n (not in order).
            let mut ids = f.ids.clone().expect("id attribute");
            assert_ne!(ids[..3], [0, 1, 2]);
            ids.sort_unstable();
            assert_eq!(ids, (0..n as u64).collect::<Vec<_>>(), "{name}");

            // The header and definitions as the README describes them.
            let gz = std::fs::read(&path).unwrap();
            assert_eq!(gz[..2], GZIP_MAGIC);
            let plain = inflate(&path, &gz, MAX_INFLATED_BYTES).unwrap();
            let Ok(h) = parse_header(&path, &plain) else {
                panic!("header of {name}")
            };
            assert_eq!(h.points, n as u64);
            let defs: Vec<(&str, u16, i32)> = h
                .attributes
                .iter()
                .map(|a| (a.name.as_str(), a.size, a.type_code))
                .collect();
            let want: &[(&str, u16, i32)] = if n == 4732 {
                &[("id", 1, 1), ("velocity", 3, 5)]
            } else {
                &[("id", 1, 1), ("density", 1, 0), ("velocity", 3, 5)]
            };
            assert_eq!(defs, want);
            // Points end two bytes (00 ff) before the end of the stream.
            assert_eq!(h.points_end(), plain.len() as u128 - 2);
            assert_eq!(plain[plain.len() - 2..], [0x00, 0xff]);

            // The same bytes uncompressed, and under a .bgeo.gz name, read the same.
            assert_eq!(parse_particles(&path, &plain).unwrap(), f);
            let gz_name = Path::new("x/frame.BGEO.GZ");
            assert_eq!(parse_particles(gz_name, &gz).unwrap(), f);
        }
    }

    #[test]
    fn written_files_round_trip_exactly() {
        let (pts, attrs) = sample();
        let bytes = write_bgeo(&pts, &attrs, None);
        for b in [bytes.clone(), gzip(&bytes)] {
            let f = parse(&b).unwrap();
            let r = |p: &[f32]| [p[0] as Real, p[1] as Real, p[2] as Real];
            assert_eq!(f.positions, pts.iter().map(|p| r(p)).collect::<Vec<_>>());
            let vel: Vec<[Real; 3]> = attrs[1]
                .words
                .chunks(3)
                .map(|w| r(&w.iter().map(|&x| f32::from_bits(x)).collect::<Vec<_>>()))
                .collect();
            assert_eq!(f.velocities, Some(vel));
            assert_eq!(f.ids, Some(vec![7, 0, 123_456]));
        }
    }

    /// A one-float `age` (any case) is kept, read at its own offset after other attributes;
    /// an `age` of another shape is skipped like any other attribute.
    #[test]
    fn one_float_age_is_kept_other_shapes_skipped() {
        let (pts, mut attrs) = sample();
        attrs.insert(1, Attr::floats("density", 1, &[9.0, 8.0, 7.0]));
        attrs.push(Attr::floats("Age", 1, &[0.5, 1.25, 3.0]));
        let f = parse(&write_bgeo(&pts, &attrs, None)).unwrap();
        assert_eq!(f.ages, Some(vec![0.5, 1.25, 3.0]));
        assert_eq!(f.ids, Some(vec![7, 0, 123_456]));
        for other in [
            Attr::floats("age", 2, &[0.0; 6]),
            Attr::ints("age", 1, &[1, 2, 3]),
        ] {
            let (pts, mut attrs) = sample();
            attrs.push(other);
            let f = parse(&write_bgeo(&pts, &attrs, None)).unwrap();
            assert_eq!((f.ages, f.ids), (None, Some(vec![7, 0, 123_456])));
        }
    }

    #[test]
    fn zero_points_and_no_attributes() {
        let f = parse(&write_bgeo(&[], &[], None)).unwrap();
        assert!(f.is_empty() && f.velocities.is_none() && f.ids.is_none());
        // Attributes defined, no points: present but empty.
        let attrs = [Attr::ints("id", 1, &[]), Attr::floats("vel", 3, &[])];
        let f = parse(&write_bgeo(&[], &attrs, None)).unwrap();
        assert_eq!((f.velocities, f.ids), (Some(vec![]), Some(vec![])));
        // Positions only.
        let pts = [[1.0, 2.0, 3.0, 1.0], [4.0, 5.0, 6.0, 1.0]];
        let f = parse(&write_bgeo(&pts, &[], None)).unwrap();
        assert_eq!(f.positions, vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        assert!(f.velocities.is_none() && f.ids.is_none());
    }

    #[test]
    fn w_is_ignored_not_divided_by() {
        let pts = [[2.0, 4.0, 6.0, 2.0], [1.0, 1.0, 1.0, 0.0]];
        let f = parse(&write_bgeo(&pts, &[], None)).unwrap();
        assert_eq!(f.positions, vec![[2.0, 4.0, 6.0], [1.0, 1.0, 1.0]]);
    }

    /// 20 attributes of mixed types (float, int, vector, index with a string table, sizes 1
    /// to 7) around the velocity and id: each is skipped by its own size.
    #[test]
    fn many_mixed_attributes_are_skipped_by_size() {
        let n = 5usize;
        let pts: Vec<[f32; 4]> = (0..n)
            .map(|i| [i as f32, -(i as f32), 0.5 * i as f32, 1.0])
            .collect();
        let mut attrs = Vec::new();
        for k in 0..20u16 {
            let size = 1 + k % 7;
            let words: Vec<u32> = (0..n * size as usize)
                .map(|j| 0xdead_0000 + j as u32)
                .collect();
            let mut a = match k % 4 {
                0 => Attr::raw(&format!("f{k}"), TYPE_FLOAT, size, words),
                1 => Attr::raw(&format!("i{k}"), TYPE_INT, size, words),
                2 => Attr::raw(&format!("vec{k}"), TYPE_VECTOR, size, words),
                _ => Attr::raw(&format!("name{k}"), TYPE_INDEX, size, words),
            };
            if k % 4 == 3 {
                a.strings = vec!["piece0".into(), String::new(), "a longer name".into()];
            }
            attrs.push(a);
            if k == 6 {
                attrs.push(Attr::ints("ID", 1, &[10, 11, 12, 13, 14]));
            }
            if k == 13 {
                let vel: Vec<f32> = (0..3 * n).map(|j| j as f32).collect();
                attrs.push(Attr::floats("Velocity", 3, &vel));
            }
        }
        let f = parse(&write_bgeo(&pts, &attrs, None)).unwrap();
        assert_eq!(f.len(), n);
        assert_eq!(f.positions[3], [3.0, -3.0, 1.5]);
        assert_eq!(f.ids, Some(vec![10, 11, 12, 13, 14]));
        assert_eq!(f.velocities.as_ref().unwrap()[4], [12.0, 13.0, 14.0]);
        // Velocity as three floats of type 0 reads the same.
        let vel = Attr::raw(
            "v",
            TYPE_FLOAT,
            3,
            [1.0f32, 2.0, 3.0].map(f32::to_bits).to_vec(),
        );
        let f = parse(&write_bgeo(&[[0.0; 4]], &[vel], None)).unwrap();
        assert_eq!(f.velocities, Some(vec![[1.0, 2.0, 3.0]]));
    }

    #[test]
    fn truncated_files_name_where_they_end() {
        let (pts, attrs) = sample();
        let bytes = write_bgeo(&pts, &attrs, None);
        // header 41, "id" definition 14, "v" definition 21, points of 32 bytes.
        for (cut, needle) in [
            (0, "file ends in the magic (0 bytes in all)"),
            (3, "file ends in the magic (3 bytes in all)"),
            (4, "file ends in the header (4 bytes in all)"),
            (20, "file ends in the header (20 bytes in all)"),
            (40, "file ends in the header (40 bytes in all)"),
            // The counts are in, the definitions are not: the attribute count check.
            (
                44,
                "header claims 2 point attributes (at least 16 bytes of definitions), but only 3",
            ),
            (
                52,
                "2 point attributes (at least 16 bytes of definitions), but only 11 bytes",
            ),
            (
                57,
                "file ends in the definition of point attribute 1 (57 bytes",
            ),
            (
                70,
                "file ends in the definition of point attribute 1 (\"v\") (70 bytes",
            ),
            (
                76,
                "header claims 3 points of 32 bytes each (96 bytes), but only 0 bytes",
            ),
            (
                76 + 40,
                "header claims 3 points of 32 bytes each (96 bytes), but only 40 bytes",
            ),
            (
                76 + 95,
                "but only 95 bytes follow the attribute definitions",
            ),
        ] {
            let m = message(&bytes[..cut]);
            assert!(m.contains("truncated or corrupt BGEO"), "{cut}: {m}");
            assert!(m.contains(needle), "{cut}: {m}");
        }
        // Inside the first definition (a long name, so the count check passes).
        let (pts, mut attrs) = sample();
        attrs[0].name = "a_rather_long_attribute_name".into();
        let long = write_bgeo(&pts, &attrs, None);
        for (cut, needle) in [
            (58, "point attribute 0 (58 bytes"),
            (
                75,
                "point attribute 0 (\"a_rather_long_attribute_name\") (75 bytes",
            ),
        ] {
            let m = message(&long[..cut]);
            assert!(
                m.contains(&format!("file ends in the definition of {needle}")),
                "{m}"
            );
        }
        // The whole points but not the end bytes: fine (what follows is not read).
        assert_eq!(parse(&bytes[..76 + 96]).unwrap().len(), 3);
    }

    #[test]
    fn wrong_magic_and_version() {
        let (pts, attrs) = sample();
        let mut b = write_bgeo(&pts, &attrs, None);
        b[0] = b'b';
        let m = message(&b);
        assert!(
            m.contains("not a BGEO file (starts with [62 67 65 6f], expected \"Bgeo\")"),
            "{m}"
        );
        let mut b = write_bgeo(&pts, &attrs, None);
        b[4] = b'W';
        assert!(message(&b).contains("byte 4 is 0x57, expected 'V'"));
        let mut b = write_bgeo(&pts, &attrs, None);
        b[8] = 4;
        let m = message(&b);
        assert!(
            m.contains(
                "unsupported BGEO content (classic BGEO version 4 (only version 5 is read))"
            ),
            "{m}"
        );
        // A negative count.
        let mut b = write_bgeo(&pts, &attrs, None);
        b[9..13].copy_from_slice(&(-3i32).to_be_bytes());
        assert!(message(&b).contains("header: negative count of points (-3)"));
    }

    #[test]
    fn other_houdini_formats_are_refused_with_a_conversion_hint() {
        for (bytes, what) in [
            (&b"\x7fNSJb\x00\x00"[..], "Houdini 12+ binary JSON geometry"),
            (
                b"  [\"fileversion\",\"19.5\"]",
                "Houdini 12+ ASCII JSON geometry",
            ),
            (b"PGEOMETRY V5\nNPoints 1", "classic ASCII geometry (.geo)"),
        ] {
            for b in [bytes.to_vec(), gzip(bytes)] {
                let m = message(&b);
                assert!(m.contains(what), "{m}");
                assert!(m.contains("only classic binary BGEO is read"), "{m}");
                assert!(m.contains("gconvert") && m.contains(".bhclassic"), "{m}");
            }
        }
        // .bgeo.sc by name, before reading (the file need not exist), case-insensitively.
        let path = Path::new("/nonexistent/frame_0001.BGEO.sc");
        let m = read_particles(path).unwrap_err().to_string();
        assert!(m.starts_with("/nonexistent/frame_0001.BGEO.sc: unsupported BGEO content (Blosc-compressed .bgeo.sc is not read; convert it"), "{m}");
        assert!(!m.contains('\n'));
    }

    #[test]
    fn huge_point_count_is_refused_before_allocating() {
        let b = write_bgeo(&[[0.0; 4]], &[], Some((i32::MAX, 0)));
        assert!(b.len() < 100);
        let t = std::time::Instant::now();
        let m = message(&b);
        assert!(t.elapsed().as_secs_f64() < 0.5);
        assert!(m.contains("header claims 2147483647 points of 16 bytes each (34359738352 bytes), but only 18 bytes follow"), "{m}");
        // Compressed: refused on the claim, by the inflation limit, as soon as the header is in.
        let m = message(&gzip(&b));
        assert!(m.contains("gzip BGEO decoder memory limit exceeded (header claims 2147483647 points of 16 bytes each, more than the limit of 4294967296 inflated bytes)"), "{m}");
    }

    #[test]
    fn huge_attribute_count_and_sizes_are_refused() {
        let b = write_bgeo(&[], &[], Some((0, i32::MAX)));
        let m = message(&b);
        assert!(m.contains("header claims 2147483647 point attributes (at least 17179869176 bytes of definitions), but only 2 bytes follow the header"), "{m}");
        // Size 0.
        let b = write_bgeo(
            &[[0.0; 4]],
            &[Attr::raw("empty", TYPE_FLOAT, 0, vec![])],
            None,
        );
        assert!(message(&b).contains("point attribute 0 (\"empty\") has size 0"));
        // Size 65535: its defaults (256 KiB) are not in the file.
        let b = write_bgeo(&[], &[Attr::raw("big", TYPE_FLOAT, 1, vec![])], None);
        let mut b = b[..b.len() - 2].to_vec(); // drop the 00 ff end bytes
        let at = b.len() - 10;
        b[at..at + 2].copy_from_slice(&u16::MAX.to_be_bytes());
        let m = message(&b);
        assert!(
            m.contains("file ends in the definition of point attribute 0 (\"big\")"),
            "{m}"
        );
        // A size that fits its defaults but not the points.
        let words = vec![0u32; 4000];
        let b = write_bgeo(
            &[[0.0; 4]],
            &[Attr::raw("wide", TYPE_FLOAT, 4000, words)],
            None,
        );
        let b = &b[..b.len() - 3];
        let m = message(b);
        assert!(
            m.contains(
                "header claims 1 points of 16016 bytes each (16016 bytes), but only 16015 bytes"
            ),
            "{m}"
        );
        // A huge string table count.
        let mut idx = Attr::raw("name", TYPE_INDEX, 1, vec![0]);
        idx.strings = vec!["a".into()];
        let mut b = write_bgeo(&[[0.0; 4]], &[idx], None);
        let at = HEADER_BYTES + 2 + 4 + 2 + 4;
        b[at..at + 4].copy_from_slice(&i32::MAX.to_be_bytes());
        assert!(message(&b).contains("file ends in the definition of point attribute 0 (\"name\")"));
        b[at..at + 4].copy_from_slice(&(-1i32).to_be_bytes());
        assert!(message(&b).contains("point attribute 0 (\"name\"): negative string count -1"));
    }

    #[test]
    fn unsupported_attribute_types() {
        let b = write_bgeo(&[], &[Attr::raw("s", TYPE_STRING, 1, vec![])], None);
        let m = message(&b);
        assert!(
            m.contains("unsupported BGEO content (point attribute 0 (\"s\") has type 2 (string)"),
            "{m}"
        );
        let b = write_bgeo(&[], &[Attr::raw("odd", 9, 1, vec![])], None);
        assert!(message(&b).contains("point attribute 0 (\"odd\") has unknown type code 9"));
    }

    #[test]
    fn non_finite_positions_velocities_and_ages_name_the_particle() {
        let (mut pts, attrs) = sample();
        pts[1][2] = f32::NAN;
        let m = message(&write_bgeo(&pts, &attrs, None));
        assert!(
            m.ends_with(
                "frame.bgeo: particle 1: position is not finite (0.0010000000474974513, 3.5, NaN)"
            ),
            "{m}"
        );
        let (pts, mut attrs) = sample();
        attrs[1].words[6] = f32::INFINITY.to_bits();
        let m = message(&write_bgeo(&pts, &attrs, None));
        assert!(
            m.ends_with("particle 2: velocity is not finite (inf, 1.5, 2)"),
            "{m}"
        );
        let (pts, mut attrs) = sample();
        attrs.push(Attr::floats("age", 1, &[0.5, f32::NAN, 3.0]));
        let m = message(&write_bgeo(&pts, &attrs, None));
        assert!(
            m.ends_with("frame.bgeo: particle 1: age is not finite (NaN)"),
            "{m}"
        );
    }

    #[test]
    fn velocity_and_id_of_the_wrong_shape_are_errors() {
        let pts = [[0.0; 4]];
        let b = write_bgeo(&pts, &[Attr::floats("v", 2, &[1.0, 2.0])], None);
        let m = message(&b);
        assert!(
            m.ends_with(
                "frame.bgeo: point attribute \"v\" is 2 floats, expected a velocity of 3 floats"
            ),
            "{m}"
        );
        let b = write_bgeo(&pts, &[Attr::ints("vel", 3, &[1, 2, 3])], None);
        assert!(message(&b).contains("point attribute \"vel\" is 3 ints, expected a velocity"));
        let b = write_bgeo(&pts, &[Attr::floats("id", 1, &[1.0])], None);
        assert!(message(&b).contains("point attribute \"id\" is 1 float, expected an id of 1 int"));
        let b = write_bgeo(&pts, &[Attr::ints("id", 2, &[1, 2])], None);
        assert!(message(&b).contains("point attribute \"id\" is 2 ints, expected an id of 1 int"));
        // Not velocity names: skipped.
        let b = write_bgeo(&pts, &[Attr::floats("vv", 2, &[1.0, 2.0])], None);
        assert!(parse(&b).unwrap().velocities.is_none());
    }

    #[test]
    fn negative_id_names_the_point() {
        let (pts, mut attrs) = sample();
        attrs[0].words[2] = (-5i32) as u32;
        let m = message(&write_bgeo(&pts, &attrs, None));
        assert!(m.ends_with("frame.bgeo: point 2: id -5 is negative"), "{m}");
    }

    #[test]
    fn truncated_or_damaged_gzip_is_an_error() {
        let gz = std::fs::read(fixture("ParticleData_Fluid_50.bgeo")).unwrap();
        for cut in [3, 10, 30, gz.len() / 2, gz.len() - 9, gz.len() - 1] {
            let m = message(&gz[..cut]);
            assert!(m.contains("truncated or corrupt BGEO"), "{cut}: {m}");
        }
        // Cut inside the deflate data: the stream ends early.
        assert!(message(&gz[..gz.len() / 2]).contains("gzip stream"));
        // Past the point data, only the CRC or length is missing: still refused.
        assert!(message(&gz[..gz.len() - 4]).contains("gzip stream"));
        // A flipped byte in the trailer's CRC.
        let mut bad = gz.clone();
        let at = bad.len() - 6;
        bad[at] ^= 0x55;
        assert!(message(&bad).contains("gzip stream"));
    }

    /// A gzip "bomb": a tiny compressed file whose header claims what it cannot hold, or
    /// that inflates far past its points. Memory stays at the inflated size or the limit.
    #[test]
    fn inflation_is_bounded() {
        let path = Path::new("bomb.bgeo");
        // Claims 2^26 points (1 GiB), holds 8 MiB of zeros (8 KiB compressed).
        let mut b = write_bgeo(&[], &[], Some((1 << 26, 0)));
        b.truncate(HEADER_BYTES);
        b.resize(8 << 20, 0);
        let gz = gzip(&b);
        assert!(gz.len() < 20_000, "{}", gz.len());
        let m = parse_with_limit(path, &gz, 4 << 20)
            .unwrap_err()
            .to_string();
        assert!(m.contains("bomb.bgeo: gzip BGEO decoder memory limit exceeded (header claims 67108864 points of 16 bytes each, more than the limit of 4194304 inflated bytes)"), "{m}");
        let m = parse_bgeo_particles(path, &gz).unwrap_err().to_string();
        assert!(m.contains("header claims 67108864 points of 16 bytes each (1073741824 bytes), but only 8388567 bytes follow"), "{m}");
        // One point, then 8 MiB of trailing zeros: fine under the limit, refused over it.
        let mut b = write_bgeo(&[[1.0, 2.0, 3.0, 1.0]], &[], None);
        b.resize(8 << 20, 0);
        let gz = gzip(&b);
        assert_eq!(
            parse_bgeo_particles(path, &gz).unwrap().positions,
            vec![[1.0, 2.0, 3.0]]
        );
        let m = parse_with_limit(path, &gz, 1 << 20)
            .unwrap_err()
            .to_string();
        assert!(
            m.ends_with("decoder memory limit exceeded (inflates to more than 1048576 bytes)"),
            "{m}"
        );
        // A header that never ends (a huge index table) hits the limit before the points.
        let mut b = write_bgeo(&[], &[], Some((0, 1)));
        b.truncate(HEADER_BYTES);
        for w in [
            &1u16.to_be_bytes()[..],
            b"s",
            &1u16.to_be_bytes(),
            &TYPE_INDEX.to_be_bytes(),
            &i32::MAX.to_be_bytes(),
        ] {
            b.extend_from_slice(w);
        }
        b.resize(8 << 20, 0);
        let m = parse_with_limit(path, &gzip(&b), 1 << 20)
            .unwrap_err()
            .to_string();
        assert!(
            m.contains("inflates to more than 1048576 bytes before the end of the point data"),
            "{m}"
        );
    }

    /// Random byte flips, word overwrites and truncations of valid files (plain and gzip):
    /// every outcome is Ok or a one-line error naming the file, never a panic.
    #[test]
    fn mutated_files_never_panic() {
        let (pts, mut attrs) = sample();
        let mut idx = Attr::raw("name", TYPE_INDEX, 1, vec![0, 1, 0]);
        idx.strings = vec!["a".into(), "bc".into()];
        attrs.push(idx);
        attrs.push(Attr::floats("density", 1, &[1.0, 2.0, 3.0]));
        let plain = write_bgeo(&pts, &attrs, None);
        let mut rng = crate::math::SplitMix64::new(0x9e37_79b9_7f4a_7c15);
        let (mut ok, mut refused) = (0, 0);
        let t = std::time::Instant::now();
        for iter in 0..600 {
            let mut b = plain.clone();
            for _ in 0..1 + rng.below(3) {
                match rng.below(4) {
                    0 if !b.is_empty() => {
                        let at = rng.below(b.len());
                        b[at] ^= 1 << rng.below(8);
                    }
                    1 if !b.is_empty() => {
                        let at = rng.below(b.len());
                        b[at] = rng.next_u64() as u8;
                    }
                    2 if b.len() >= 4 => {
                        let at = rng.below(b.len() - 3);
                        let w = [0u32, 1, 0x7fff_ffff, 0xffff_ffff, 0x8000_0000, 0xffff];
                        let w = w[rng.below(w.len())];
                        b[at..at + 4].copy_from_slice(&w.to_be_bytes());
                    }
                    _ => b.truncate(rng.below(b.len() + 1)),
                }
            }
            let input = if iter % 5 == 0 { gzip(&b) } else { b };
            match parse(&input) {
                Ok(f) => {
                    ok += 1;
                    // Every point takes at least 16 inflated bytes; mutations never add any.
                    assert!(f.len() * 16 <= plain.len(), "{} points", f.len());
                }
                Err(e) => {
                    refused += 1;
                    let m = e.to_string();
                    assert!(m.starts_with("frame.bgeo: ") && !m.contains('\n'), "{m:?}");
                }
            }
        }
        // Mutations of the compressed real file (a few: each inflates 150 KB).
        let gz = std::fs::read(fixture("ParticleData_Fluid_50.bgeo")).unwrap();
        for _ in 0..20 {
            let mut b = gz.clone();
            let at = rng.below(b.len());
            b[at] ^= 1 << rng.below(8);
            if let Err(e) = parse(&b) {
                assert!(!e.to_string().contains('\n'));
            }
        }
        assert!(ok > 10 && refused > 100, "{ok} accepted, {refused} refused");
        assert!(t.elapsed().as_secs_f64() < 5.0, "{:?}", t.elapsed());
    }
}
