//! VTK XML particle input: `.vtu` (`UnstructuredGrid`) and `.vtp` (`PolyData`) files, the
//! XML formats of the VTK file-formats document. The XML is tokenised by `quick-xml`; the
//! data arrays (base64, zlib blocks, raw appended bytes) are decoded here.
//!
//! The layout (checked against files written by VTK 9.7.2, `tests/fixtures/vtu`):
//!
//! ```text
//! <VTKFile type="UnstructuredGrid" version="0.1" byte_order="LittleEndian"
//!          header_type="UInt32" compressor="vtkZLibDataCompressor">
//!   <UnstructuredGrid>
//!     <Piece NumberOfPoints="40" NumberOfCells="40">
//!       <PointData>
//!         <DataArray type="Float32" Name="velocity" NumberOfComponents="3" format="binary">…
//!       </PointData>
//!       <Points>
//!         <DataArray type="Float32" NumberOfComponents="3" format="appended" offset="0"/>
//!       </Points>
//!       <Cells>…</Cells>
//!     </Piece>
//!   </UnstructuredGrid>
//!   <AppendedData encoding="raw">_…bytes…</AppendedData>
//! </VTKFile>
//! ```
//!
//! What is read:
//!
//! - The root `VTKFile` with `type="UnstructuredGrid"` or `type="PolyData"` (either
//!   extension; other types such as `StructuredGrid`, `ImageData` or the parallel `PUnstructuredGrid`
//!   are refused as unsupported); `byte_order` `LittleEndian` (the default) or `BigEndian`;
//!   `header_type` `UInt32` (the default, as in `version="0.1"` files) or `UInt64`; no
//!   `compressor` or `vtkZLibDataCompressor` (LZ4 and LZMA are refused as unsupported).
//! - Every `Piece` of the dataset element: `NumberOfPoints`, the first `DataArray` in
//!   `Points` (3 components, `Float32` or `Float64`) and, in `PointData`, the first
//!   3-component array named `v`, `vel` or `velocity` (velocities, any numeric type) and the
//!   first 1-component array named `id`, `ids` or `particle_id` (ids: any integer type,
//!   non-negative, or whole non-negative floats below 2⁵³) — the names of the legacy reader,
//!   [`crate::io::vtk`], compared case-insensitively. Other arrays, cells, cell and field data
//!   and `InformationKey` children are skipped. Several pieces are concatenated in file
//!   order (what VTK's own reader does); they must agree on having velocities and ids.
//! - `format="ascii"` (whitespace-separated numbers; `Float32` values are parsed as float32,
//!   so they read back exactly as VTK wrote them), `format="binary"` (base64 in the element
//!   text) and `format="appended"` (at `offset` into the `AppendedData` section, after its
//!   `_` marker: bytes for `encoding="raw"`, characters for `encoding="base64"`).
//! - Binary data, uncompressed: one `header_type` integer, the byte count, then the bytes.
//!   Compressed: `[blocks, block size, last block size (0: a full block), compressed size of
//!   each block…]`, then each block as a zlib stream. In base64 the header and the data are
//!   encoded apart (padding in the middle of the text) or together; both decode the same.
//!
//! A lying file is harmless. Before anything is allocated for an array, its size is checked:
//! the byte count (or, compressed, the sum of the block sizes) must equal `NumberOfPoints` ×
//! components × type size, ASCII text must hold exactly that many numbers, and the bytes
//! (or base64 characters) the header says follow must be in the file. Inflation is bounded by
//! the sizes the block header declares, each of which must be possible for its compressed
//! size (zlib inflates at most 1032:1), and by [`MAX_INFLATED_BYTES`] for the whole file; a
//! block that inflates to more or less than declared is an error. So `NumberOfPoints`
//! = 2⁴⁰ in a 5 KB file is refused at once.
//!
//! As with the other particle readers, finiteness is checked by
//! [`crate::io::particles::read_particles`].

use std::io::Read;
use std::path::Path;

use quick_xml::events::{BytesStart, Event};
use quick_xml::{Reader, XmlVersion};

use super::error::{one_line, IoError};
use super::guard::no_panic;
use super::particles::ParticleFrame;
use super::vtk::{is_id_name, is_velocity_name, Num};
use crate::math::Real;

const FORMAT: &str = "VTK XML";

/// The most bytes the compressed arrays of one file may inflate to (4 GiB): enough for
/// about 100 million particles with position, velocity and id.
pub const MAX_INFLATED_BYTES: u64 = 4 << 30;

/// The most bytes one compressed byte can inflate to with zlib (deflate's 258-byte matches
/// in 2 bits), plus slack for the stream's own header.
const MAX_DEFLATE_RATIO: u128 = 1032;
const DEFLATE_SLACK: u128 = 1024;

/// Reads a `.vtu` / `.vtp` file as a particle frame (see the module docs).
///
/// Does not check finiteness; [`crate::io::particles::read_particles`] does.
pub fn read_vtu_particles(path: &Path) -> Result<ParticleFrame, IoError> {
    let bytes = std::fs::read(path).map_err(|e| IoError::read(path, "read", e))?;
    parse_vtu_particles(path, &bytes)
}

/// [`read_vtu_particles`] on the bytes of a file already in memory (`path` names the file in
/// errors).
pub fn parse_vtu_particles(path: &Path, bytes: &[u8]) -> Result<ParticleFrame, IoError> {
    parse_with_limit(path, bytes, MAX_INFLATED_BYTES)
}

/// [`parse_vtu_particles`] with the inflation limit as a parameter (for tests).
fn parse_with_limit(path: &Path, bytes: &[u8], limit: u64) -> Result<ParticleFrame, IoError> {
    let doc = no_panic(path, FORMAT, "XML parser", || scan(path, bytes))??;
    let mut ctx = Decoder {
        path,
        doc: &doc,
        budget: limit,
        limit,
    };
    let mut frame = ParticleFrame::default();
    let (mut with_velocity, mut with_ids) = (None, None);
    for (k, piece) in doc.pieces.iter().enumerate() {
        agree(
            path,
            k,
            "velocity",
            piece.velocity.is_some(),
            &mut with_velocity,
        )?;
        agree(path, k, "id", piece.id.is_some(), &mut with_ids)?;
        let first = frame.positions.len();
        let positions = match &piece.positions {
            Some(a) => ctx.vectors(a, piece, &format!("{} Points", piece.label))?,
            None if piece.points == 0 => Vec::new(),
            None => {
                return Err(invalid(
                    path,
                    format!(
                        "{}: NumberOfPoints=\"{}\" but no <Points> DataArray",
                        piece.label, piece.points
                    ),
                ))
            }
        };
        frame.positions.extend_from_slice(&positions);
        if let Some(a) = &piece.velocity {
            let what = format!("{} PointData array {}", piece.label, shown(&a.name));
            let v = ctx.vectors(a, piece, &what)?;
            frame.velocities.get_or_insert_with(Vec::new).extend(v);
        }
        if let Some(a) = &piece.id {
            let what = format!("{} PointData array {}", piece.label, shown(&a.name));
            let ids = ctx.ids(a, piece, &what, first)?;
            frame.ids.get_or_insert_with(Vec::new).extend(ids);
        }
    }
    Ok(frame)
}

/// Pieces must all have an array (velocity, id) or all lack it.
fn agree(
    path: &Path,
    k: usize,
    what: &str,
    has: bool,
    seen: &mut Option<bool>,
) -> Result<(), IoError> {
    match *seen {
        None => *seen = Some(has),
        Some(before) if before != has => {
            let (with, without) = if has { (k, 0) } else { (0, k) };
            return Err(invalid(
                path,
                format!("piece {with} has a {what} array but piece {without} has none"),
            ));
        }
        Some(_) => {}
    }
    Ok(())
}

fn invalid(path: &Path, detail: String) -> IoError {
    IoError::Invalid {
        path: path.to_path_buf(),
        detail,
    }
}

fn unsupported(path: &Path, detail: String) -> IoError {
    IoError::Unsupported {
        path: path.to_path_buf(),
        format: FORMAT,
        detail,
    }
}

/// A name for messages: quoted, one line, at most 40 characters.
fn shown(name: &str) -> String {
    let name = one_line(&name);
    match name.char_indices().nth(40) {
        Some((at, _)) => format!("\"{}…\"", &name[..at]),
        None => format!("\"{name}\""),
    }
}

// ---------------------------------------------------------------------------------------
// The XML structure.

/// What the XML says, before any array is decoded.
#[derive(Debug)]
struct Doc<'a> {
    big_endian: bool,
    header64: bool,
    zlib: bool,
    pieces: Vec<Piece>,
    /// The `AppendedData` section after its `_`, if there is one.
    appended: Option<Appended<'a>>,
}

#[derive(Debug)]
struct Appended<'a> {
    base64: bool,
    data: &'a [u8],
}

#[derive(Debug)]
struct Piece {
    /// `piece 0`, for messages.
    label: String,
    points: u64,
    positions: Option<Array>,
    velocity: Option<Array>,
    id: Option<Array>,
}

#[derive(Debug)]
struct Array {
    name: String,
    dtype: DType,
    components: u64,
    data: Data,
}

#[derive(Debug)]
enum Data {
    /// The element's text: numbers.
    Ascii(Vec<u8>),
    /// The element's text: base64.
    Binary(Vec<u8>),
    /// An offset into the appended data.
    Appended(u64),
}

/// Which array of the current piece an element's text belongs to.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Slot {
    Positions,
    Velocity,
    Id,
}

/// The attributes of one element, as (name, value) text.
struct Attrs(Vec<(String, String)>);

impl Attrs {
    fn parse(path: &Path, e: &BytesStart) -> Result<Attrs, IoError> {
        let tag = e.name().as_ref().to_string();
        let mut out = Vec::new();
        for a in e.attributes() {
            let a = a.map_err(|err| {
                IoError::corrupt(path, FORMAT, format!("<{tag}> attributes: {err}"))
            })?;
            let key = a.key.as_ref().to_string();
            let value = a
                .normalized_value(XmlVersion::Implicit1_0)
                .map_err(|err| {
                    IoError::corrupt(path, FORMAT, format!("<{tag}> attribute {key}: {err}"))
                })?
                .into_owned();
            out.push((key, value));
        }
        Ok(Attrs(out))
    }

    fn get(&self, key: &str) -> Option<&str> {
        self.0
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }

    /// A non-negative integer attribute, `default` when absent.
    fn count(
        &self,
        path: &Path,
        tag: &str,
        key: &str,
        default: Option<u64>,
    ) -> Result<u64, IoError> {
        match (self.get(key), default) {
            (Some(v), _) => v.trim().parse::<u64>().map_err(|_| {
                IoError::corrupt(
                    path,
                    FORMAT,
                    format!("<{tag}> {key}={} is not a non-negative integer", shown(v)),
                )
            }),
            (None, Some(d)) => Ok(d),
            (None, None) => Err(IoError::corrupt(
                path,
                FORMAT,
                format!("<{tag}> has no {key} attribute"),
            )),
        }
    }
}

/// Scans the XML up to the end of the root element or the start of the appended data.
fn scan<'a>(path: &Path, bytes: &'a [u8]) -> Result<Doc<'a>, IoError> {
    let corrupt = |detail: String| IoError::corrupt(path, FORMAT, detail);
    let text = bytes.strip_prefix(b"\xef\xbb\xbf").unwrap_or(bytes);
    match text.iter().find(|b| !b.is_ascii_whitespace()) {
        None => return Err(corrupt("empty file, not VTK XML".into())),
        Some(b'<') => {}
        Some(_) => {
            let start = text
                .iter()
                .position(|b| !b.is_ascii_whitespace())
                .unwrap_or(0);
            let shown: Vec<String> = text[start..]
                .iter()
                .take(4)
                .map(|b| format!("{b:02x}"))
                .collect();
            return Err(corrupt(format!(
                "not an XML file (starts with [{}], expected '<')",
                shown.join(" ")
            )));
        }
    }
    let mut reader = Reader::from_reader(bytes);
    let mut doc = Doc {
        big_endian: false,
        header64: false,
        zlib: false,
        pieces: Vec::new(),
        appended: None,
    };
    // The dataset type (`UnstructuredGrid` / `PolyData`), once the root is read.
    let mut dataset = String::new();
    let mut stack: Vec<String> = Vec::new();
    // The array whose text is being collected, and the stack depth of its element.
    let mut collecting: Option<(Slot, usize)> = None;
    let mut root_done = false;
    loop {
        let event = reader.read_event().map_err(|e| {
            corrupt(format!(
                "XML error at byte {}: {}",
                reader.error_position(),
                one_line(&e)
            ))
        })?;
        match event {
            Event::Start(e) | Event::Empty(e) if root_done => {
                return Err(corrupt(format!(
                    "element <{}> after the end of <VTKFile>",
                    one_line(&e.name().as_ref())
                )))
            }
            Event::Start(ref e) | Event::Empty(ref e) => {
                let is_start = matches!(event, Event::Start(_));
                let name = e.name().as_ref().to_string();
                let at: Vec<&str> = stack.iter().map(String::as_str).collect();
                match at.as_slice() {
                    [] => {
                        dataset = root(path, e, &name, &mut doc)?;
                    }
                    ["VTKFile"] if name == "AppendedData" => {
                        let attrs = Attrs::parse(path, e)?;
                        let base64 = match attrs.get("encoding") {
                            Some("raw") => false,
                            Some("base64") => true,
                            Some(other) => {
                                return Err(unsupported(
                                    path,
                                    format!(
                                    "<AppendedData encoding={}> (expected \"raw\" or \"base64\")",
                                    shown(other)
                                ),
                                ))
                            }
                            None => {
                                return Err(corrupt(
                                    "<AppendedData> has no encoding attribute".into(),
                                ))
                            }
                        };
                        let data = if is_start {
                            let after = (reader.buffer_position() as usize).min(bytes.len());
                            let rest = &bytes[after..];
                            match rest.iter().position(|b| !b.is_ascii_whitespace()) {
                                Some(i) if rest[i] == b'_' => &rest[i + 1..],
                                _ => {
                                    return Err(corrupt(
                                        "<AppendedData> does not start with '_'".into(),
                                    ))
                                }
                            }
                        } else {
                            &[][..]
                        };
                        doc.appended = Some(Appended { base64, data });
                        // Everything needed precedes the appended data, which need not be XML.
                        break;
                    }
                    [_, ds] if *ds == dataset && name == "Piece" => {
                        let attrs = Attrs::parse(path, e)?;
                        let points = attrs.count(path, "Piece", "NumberOfPoints", None)?;
                        doc.pieces.push(Piece {
                            label: format!("piece {}", doc.pieces.len()),
                            points,
                            positions: None,
                            velocity: None,
                            id: None,
                        });
                    }
                    [_, ds, "Piece", "Points"] if *ds == dataset && name == "DataArray" => {
                        let piece = doc.pieces.last_mut().expect("inside a Piece");
                        if piece.positions.is_none() {
                            let attrs = Attrs::parse(path, e)?;
                            let a = array(path, &attrs, &format!("{} Points", piece.label))?;
                            if a.components != 3 {
                                return Err(invalid(
                                    path,
                                    format!(
                                        "{} Points: DataArray has {} components, expected 3",
                                        piece.label, a.components
                                    ),
                                ));
                            }
                            if !matches!(a.dtype, DType::F32 | DType::F64) {
                                return Err(unsupported(
                                    path,
                                    format!(
                                        "{} Points: DataArray type=\"{}\" (expected Float32 or Float64)",
                                        piece.label,
                                        a.dtype.name()
                                    ),
                                ));
                            }
                            piece.positions = Some(a);
                            if is_start {
                                collecting = Some((Slot::Positions, stack.len() + 1));
                            }
                        }
                    }
                    [_, ds, "Piece", "PointData"] if *ds == dataset && name == "DataArray" => {
                        let piece = doc.pieces.last_mut().expect("inside a Piece");
                        let attrs = Attrs::parse(path, e)?;
                        let array_name = attrs.get("Name").unwrap_or("");
                        let comps =
                            attrs.count(path, "DataArray", "NumberOfComponents", Some(1))?;
                        let slot = if piece.velocity.is_none()
                            && comps == 3
                            && is_velocity_name(array_name)
                        {
                            Some(Slot::Velocity)
                        } else if piece.id.is_none() && comps == 1 && is_id_name(array_name) {
                            Some(Slot::Id)
                        } else {
                            None
                        };
                        if let Some(slot) = slot {
                            let what =
                                format!("{} PointData array {}", piece.label, shown(array_name));
                            let a = array(path, &attrs, &what)?;
                            if slot == Slot::Velocity {
                                piece.velocity = Some(a);
                            } else {
                                piece.id = Some(a);
                            }
                            if is_start {
                                collecting = Some((slot, stack.len() + 1));
                            }
                        }
                    }
                    _ => {}
                }
                if is_start {
                    stack.push(name);
                }
            }
            Event::End(_) => {
                if collecting.is_some_and(|(_, depth)| depth == stack.len()) {
                    collecting = None;
                }
                stack.pop();
                if stack.is_empty() {
                    root_done = true;
                }
            }
            Event::Text(t) => collect(&mut doc, collecting, stack.len(), t.as_bytes()),
            Event::CData(t) => collect(&mut doc, collecting, stack.len(), t.as_bytes()),
            // An entity reference (`&amp;`) in array text is not a number or base64.
            Event::GeneralRef(_) => collect(&mut doc, collecting, stack.len(), b" & "),
            Event::Eof => {
                if let Some(open) = stack.last() {
                    return Err(corrupt(format!(
                        "file ends inside <{}> ({} bytes in all)",
                        one_line(open),
                        bytes.len()
                    )));
                }
                if !root_done {
                    return Err(corrupt("no <VTKFile> element, not VTK XML".into()));
                }
                break;
            }
            Event::Comment(_) | Event::Decl(_) | Event::PI(_) | Event::DocType(_) => {}
        }
    }
    if doc.pieces.is_empty() {
        return Err(invalid(
            path,
            format!("no <Piece> in <{}>", one_line(&dataset)),
        ));
    }
    Ok(doc)
}

/// Appends element text to the array being collected, if the text is its direct content
/// (not that of a child such as `InformationKey`).
fn collect(doc: &mut Doc, collecting: Option<(Slot, usize)>, depth: usize, text: &[u8]) {
    let Some((slot, at)) = collecting else {
        return;
    };
    if at != depth {
        return;
    }
    let Some(piece) = doc.pieces.last_mut() else {
        return;
    };
    let array = match slot {
        Slot::Positions => &mut piece.positions,
        Slot::Velocity => &mut piece.velocity,
        Slot::Id => &mut piece.id,
    };
    if let Some(Array {
        data: Data::Ascii(t) | Data::Binary(t),
        ..
    }) = array
    {
        t.extend_from_slice(text);
    }
}

/// Reads the root element's attributes; returns the dataset type.
fn root(path: &Path, e: &BytesStart, name: &str, doc: &mut Doc) -> Result<String, IoError> {
    if name != "VTKFile" {
        return Err(IoError::corrupt(
            path,
            FORMAT,
            format!("root element is <{}>, expected <VTKFile>", one_line(&name)),
        ));
    }
    let attrs = Attrs::parse(path, e)?;
    let dataset = match attrs.get("type") {
        Some(t @ ("UnstructuredGrid" | "PolyData")) => t.to_string(),
        Some(other) => {
            return Err(unsupported(
                path,
                format!(
                    "type={} (only UnstructuredGrid (.vtu) and PolyData (.vtp) are read)",
                    shown(other)
                ),
            ))
        }
        None => {
            return Err(IoError::corrupt(
                path,
                FORMAT,
                "<VTKFile> has no type attribute",
            ))
        }
    };
    doc.big_endian = match attrs.get("byte_order") {
        None | Some("LittleEndian") => false,
        Some("BigEndian") => true,
        Some(other) => {
            return Err(unsupported(
                path,
                format!(
                    "byte_order={} (expected LittleEndian or BigEndian)",
                    shown(other)
                ),
            ))
        }
    };
    doc.header64 = match attrs.get("header_type") {
        None | Some("UInt32") => false,
        Some("UInt64") => true,
        Some(other) => {
            return Err(unsupported(
                path,
                format!("header_type={} (expected UInt32 or UInt64)", shown(other)),
            ))
        }
    };
    doc.zlib = match attrs.get("compressor") {
        None | Some("") => false,
        Some("vtkZLibDataCompressor") => true,
        Some(other) => {
            return Err(unsupported(
                path,
                format!(
                    "compressor={} (only vtkZLibDataCompressor is read; write the file \
                     uncompressed or with zlib)",
                    shown(other)
                ),
            ))
        }
    };
    Ok(dataset)
}

/// A `DataArray` the reader needs (its text, if any, is collected later).
fn array(path: &Path, attrs: &Attrs, what: &str) -> Result<Array, IoError> {
    let name = attrs.get("Name").unwrap_or("").to_string();
    let type_name = attrs.get("type").ok_or_else(|| {
        IoError::corrupt(
            path,
            FORMAT,
            format!("{what}: DataArray has no type attribute"),
        )
    })?;
    let dtype = DType::parse(type_name).ok_or_else(|| {
        unsupported(
            path,
            format!(
                "{what}: DataArray type={} (expected Int8…UInt64, Float32 or Float64)",
                shown(type_name)
            ),
        )
    })?;
    let components = attrs.count(path, "DataArray", "NumberOfComponents", Some(1))?;
    let data = match attrs.get("format") {
        Some("ascii") => Data::Ascii(Vec::new()),
        Some("binary") => Data::Binary(Vec::new()),
        Some("appended") => Data::Appended(attrs.count(path, "DataArray", "offset", None)?),
        Some(other) => {
            return Err(unsupported(
                path,
                format!(
                    "{what}: DataArray format={} (expected ascii, binary or appended)",
                    shown(other)
                ),
            ))
        }
        None => {
            return Err(IoError::corrupt(
                path,
                FORMAT,
                format!("{what}: DataArray has no format attribute"),
            ))
        }
    };
    Ok(Array {
        name,
        dtype,
        components,
        data,
    })
}

// ---------------------------------------------------------------------------------------
// Values.

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum DType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    F32,
    F64,
}

impl DType {
    fn parse(name: &str) -> Option<DType> {
        Some(match name {
            "Int8" => DType::I8,
            "UInt8" => DType::U8,
            "Int16" => DType::I16,
            "UInt16" => DType::U16,
            "Int32" => DType::I32,
            "UInt32" => DType::U32,
            "Int64" => DType::I64,
            "UInt64" => DType::U64,
            "Float32" => DType::F32,
            "Float64" => DType::F64,
            _ => return None,
        })
    }

    fn name(self) -> &'static str {
        match self {
            DType::I8 => "Int8",
            DType::U8 => "UInt8",
            DType::I16 => "Int16",
            DType::U16 => "UInt16",
            DType::I32 => "Int32",
            DType::U32 => "UInt32",
            DType::I64 => "Int64",
            DType::U64 => "UInt64",
            DType::F32 => "Float32",
            DType::F64 => "Float64",
        }
    }

    fn size(self) -> usize {
        match self {
            DType::I8 | DType::U8 => 1,
            DType::I16 | DType::U16 => 2,
            DType::I32 | DType::U32 | DType::F32 => 4,
            DType::I64 | DType::U64 | DType::F64 => 8,
        }
    }

    /// Decodes one value (`b.len() == self.size()`).
    fn decode(self, b: &[u8], big: bool) -> Num {
        let mut w = [0u8; 8];
        w[..b.len()].copy_from_slice(b);
        if big {
            w[..b.len()].reverse();
        }
        // `w` now holds the value little-endian.
        match self {
            DType::I8 => Num::Int((w[0] as i8).into()),
            DType::U8 => Num::Int(w[0].into()),
            DType::I16 => Num::Int(i16::from_le_bytes([w[0], w[1]]).into()),
            DType::U16 => Num::Int(u16::from_le_bytes([w[0], w[1]]).into()),
            DType::I32 => Num::Int(i32::from_le_bytes([w[0], w[1], w[2], w[3]]).into()),
            DType::U32 => Num::Int(u32::from_le_bytes([w[0], w[1], w[2], w[3]]).into()),
            DType::I64 => Num::Int(i64::from_le_bytes(w).into()),
            DType::U64 => Num::Int(u64::from_le_bytes(w).into()),
            DType::F32 => Num::Float(f32::from_le_bytes([w[0], w[1], w[2], w[3]]).into()),
            DType::F64 => Num::Float(f64::from_le_bytes(w)),
        }
    }

    /// Parses one ASCII value; integers must fit the type.
    fn parse_text(self, word: &str) -> Option<Num> {
        let int = |lo: i128, hi: i128| {
            word.parse::<i128>()
                .ok()
                .filter(|v| (lo..=hi).contains(v))
                .map(Num::Int)
        };
        match self {
            DType::F32 => word.parse::<f32>().ok().map(|f| Num::Float(f.into())),
            DType::F64 => word.parse::<f64>().ok().map(Num::Float),
            DType::I8 => int(i8::MIN.into(), i8::MAX.into()),
            DType::U8 => int(0, u8::MAX.into()),
            DType::I16 => int(i16::MIN.into(), i16::MAX.into()),
            DType::U16 => int(0, u16::MAX.into()),
            DType::I32 => int(i32::MIN.into(), i32::MAX.into()),
            DType::U32 => int(0, u32::MAX.into()),
            DType::I64 => int(i64::MIN.into(), i64::MAX.into()),
            DType::U64 => int(0, u64::MAX.into()),
        }
    }
}

/// Decodes the arrays of a parsed document.
struct Decoder<'d, 'a> {
    path: &'d Path,
    doc: &'d Doc<'a>,
    /// Inflated bytes still allowed.
    budget: u64,
    limit: u64,
}

impl Decoder<'_, '_> {
    fn corrupt(&self, detail: String) -> IoError {
        IoError::corrupt(self.path, FORMAT, detail)
    }

    /// A 3-component array (positions, velocities) as `[x, y, z]` per point.
    fn vectors(&mut self, a: &Array, piece: &Piece, what: &str) -> Result<Vec<[Real; 3]>, IoError> {
        let n = piece.points as usize; // fits: the data was checked to hold n tuples
        let mut out: Vec<[Real; 3]> = Vec::new();
        let mut cur = [0.0 as Real; 3];
        self.values(a, piece, what, &mut |k, v| {
            if k == 0 {
                out.reserve_exact(n);
            }
            cur[k % 3] = v.real();
            if k % 3 == 2 {
                out.push(cur);
            }
            Ok(())
        })?;
        Ok(out)
    }

    /// A 1-component id array; `first` is the index of the piece's first point in the frame.
    fn ids(
        &mut self,
        a: &Array,
        piece: &Piece,
        what: &str,
        first: usize,
    ) -> Result<Vec<u64>, IoError> {
        let n = piece.points as usize;
        let path = self.path;
        let mut out: Vec<u64> = Vec::new();
        self.values(a, piece, what, &mut |k, v| {
            if k == 0 {
                out.reserve_exact(n);
            }
            let id = v
                .id()
                .map_err(|e| invalid(path, format!("point {}: id {e}", first + k)))?;
            out.push(id);
            Ok(())
        })?;
        Ok(out)
    }

    /// Calls `sink(k, value)` for the `points × components` values of an array, after
    /// checking that the file holds exactly that many.
    fn values(
        &mut self,
        a: &Array,
        piece: &Piece,
        what: &str,
        sink: &mut dyn FnMut(usize, Num) -> Result<(), IoError>,
    ) -> Result<(), IoError> {
        let path = self.path;
        let expected = piece.points as u128 * a.components as u128;
        let expected_bytes = expected * a.dtype.size() as u128;
        let mismatch = |got: String, unit: &str| {
            invalid(
                path,
                format!(
                    "{what}: {got}, expected {} {unit} ({} points × {} components{})",
                    if unit == "bytes" {
                        expected_bytes
                    } else {
                        expected
                    },
                    piece.points,
                    a.components,
                    if unit == "bytes" {
                        format!(" × {} bytes", a.dtype.size())
                    } else {
                        String::new()
                    }
                ),
            )
        };
        let bytes = match &a.data {
            Data::Ascii(text) => {
                let count = text
                    .split(|b| b.is_ascii_whitespace())
                    .filter(|w| !w.is_empty())
                    .count();
                if count as u128 != expected {
                    return Err(mismatch(format!("{count} values"), "values"));
                }
                let words = text
                    .split(|b| b.is_ascii_whitespace())
                    .filter(|w| !w.is_empty());
                for (k, w) in words.enumerate() {
                    let v = std::str::from_utf8(w)
                        .ok()
                        .and_then(|s| a.dtype.parse_text(s))
                        .ok_or_else(|| {
                            invalid(
                                self.path,
                                format!(
                                    "{what}: value {k}: cannot parse {} as {}",
                                    shown(&String::from_utf8_lossy(w)),
                                    a.dtype.name()
                                ),
                            )
                        })?;
                    sink(k, v)?;
                }
                return Ok(());
            }
            Data::Binary(text) => {
                let mut src = Source::new(text, true);
                self.binary(&mut src, expected_bytes, what, &mismatch)?
            }
            Data::Appended(offset) => {
                let Some(app) = &self.doc.appended else {
                    return Err(self.corrupt(format!(
                        "{what}: format=\"appended\" but the file has no <AppendedData>"
                    )));
                };
                if *offset as u128 > app.data.len() as u128 {
                    return Err(self.corrupt(format!(
                        "{what}: offset {offset} is past the end of the appended data ({} {})",
                        app.data.len(),
                        if app.base64 { "characters" } else { "bytes" }
                    )));
                }
                let mut src = Source::new(&app.data[*offset as usize..], app.base64);
                self.binary(&mut src, expected_bytes, what, &mismatch)?
            }
        };
        let size = a.dtype.size();
        for (k, b) in bytes.chunks_exact(size).enumerate() {
            sink(k, a.dtype.decode(b, self.doc.big_endian))?;
        }
        Ok(())
    }

    /// Reads one binary array (header and data) from `src`: exactly `expected` bytes.
    fn binary(
        &mut self,
        src: &mut Source,
        expected: u128,
        what: &str,
        mismatch: &dyn Fn(String, &str) -> IoError,
    ) -> Result<Vec<u8>, IoError> {
        let path = self.path;
        let hs = if self.doc.header64 { 8 } else { 4 };
        let big = self.doc.big_endian;
        let take = |src: &mut Source, n: u128, part: &str| {
            src.take(n)
                .map_err(|e| IoError::corrupt(path, FORMAT, format!("{what}: {part}: {e}")))
        };
        let uint = |b: &[u8]| match DType::U64.decode(b, big) {
            Num::Int(i) => i as u128,
            Num::Float(_) => 0,
        };
        if !self.doc.zlib {
            let n = uint(&take(src, hs as u128, "byte count header")?);
            if n != expected {
                return Err(mismatch(format!("header says {n} bytes of data"), "bytes"));
            }
            return take(src, n, "data");
        }
        let h = take(src, 3 * hs as u128, "compression header")?;
        let (blocks, block_size, last) = (uint(&h[..hs]), uint(&h[hs..2 * hs]), uint(&h[2 * hs..]));
        if last > block_size {
            return Err(self.corrupt(format!(
                "{what}: compression header: last block size {last} is larger than the block \
                 size {block_size}"
            )));
        }
        let total = match blocks {
            0 => 0,
            b => (b - 1) * block_size + if last == 0 { block_size } else { last },
        };
        if total != expected {
            return Err(mismatch(
                format!("compression header says {blocks} blocks holding {total} bytes"),
                "bytes",
            ));
        }
        if blocks * hs as u128 > src.max_left() {
            return Err(self.corrupt(format!(
                "{what}: compression header claims {blocks} blocks, but at most {} bytes follow",
                src.max_left()
            )));
        }
        let sizes = take(src, blocks * hs as u128, "compression header")?;
        let sizes: Vec<u128> = sizes.chunks_exact(hs).map(uint).collect();
        let compressed: u128 = sizes.iter().sum();
        if compressed > src.max_left() {
            return Err(self.corrupt(format!(
                "{what}: compressed blocks of {compressed} bytes in all, but at most {} bytes follow",
                src.max_left()
            )));
        }
        let block_bytes = |k: usize| {
            if k + 1 == sizes.len() && last != 0 {
                last
            } else {
                block_size
            }
        };
        for (k, &c) in sizes.iter().enumerate() {
            if block_bytes(k) > c * MAX_DEFLATE_RATIO + DEFLATE_SLACK {
                return Err(self.corrupt(format!(
                    "{what}: compression header: block {k} claims {} bytes from {c} compressed \
                     bytes, more than zlib can inflate to",
                    block_bytes(k)
                )));
            }
        }
        if expected > self.budget as u128 {
            return Err(IoError::DecoderLimit {
                path: self.path.to_path_buf(),
                format: FORMAT,
                detail: format!(
                    "{what}: {expected} inflated bytes, more than the {} left of the limit of {} \
                     inflated bytes per file",
                    self.budget, self.limit
                ),
            });
        }
        self.budget -= expected as u64;
        let mut out = Vec::new();
        for (k, &c) in sizes.iter().enumerate() {
            let block = take(src, c, "compressed block")?;
            let want = block_bytes(k) as u64;
            let before = out.len();
            let inflated = no_panic(
                self.path,
                FORMAT,
                format_args!("{what}: zlib block {k}:"),
                || {
                    flate2::read::ZlibDecoder::new(&block[..])
                        .take(want + 1)
                        .read_to_end(&mut out)
                },
            )?;
            if let Err(e) = inflated {
                return Err(self.corrupt(format!("{what}: zlib block {k}: {e}")));
            }
            let got = (out.len() - before) as u64;
            if got != want {
                let more = if got > want { "more than " } else { "" };
                return Err(self.corrupt(format!(
                    "{what}: zlib block {k} inflates to {more}{got} bytes, the header says {want}"
                )));
            }
        }
        Ok(out)
    }
}

/// The bytes of binary arrays: raw, or decoded from base64 text as they are taken.
struct Source<'a> {
    text: &'a [u8],
    pos: usize,
    base64: bool,
    /// Decoded bytes of the last base64 group not taken yet.
    pending: Vec<u8>,
}

impl<'a> Source<'a> {
    fn new(text: &'a [u8], base64: bool) -> Source<'a> {
        Source {
            text,
            pos: 0,
            base64,
            pending: Vec::new(),
        }
    }

    /// At least as many bytes as can still be taken.
    fn max_left(&self) -> u128 {
        let rest = (self.text.len() - self.pos) as u128;
        if self.base64 {
            self.pending.len() as u128 + rest / 4 * 3
        } else {
            rest
        }
    }

    /// The next `n` bytes; checked against [`Source::max_left`] before allocating.
    fn take(&mut self, n: u128) -> Result<Vec<u8>, String> {
        if n > self.max_left() {
            return Err(format!(
                "needs {n} bytes, but at most {} follow{}",
                self.max_left(),
                if self.base64 { " (as base64)" } else { "" }
            ));
        }
        let n = n as usize;
        if !self.base64 {
            let out = self.text[self.pos..self.pos + n].to_vec();
            self.pos += n;
            return Ok(out);
        }
        let mut out = Vec::with_capacity(n);
        let from_pending = n.min(self.pending.len());
        out.extend(self.pending.drain(..from_pending));
        while out.len() < n {
            let (group, len) = self.group(n - out.len())?;
            let need = (n - out.len()).min(len);
            out.extend_from_slice(&group[..need]);
            self.pending.extend_from_slice(&group[need..len]);
        }
        Ok(out)
    }

    /// Decodes the next base64 group of 4 characters (whitespace skipped) into 1–3 bytes.
    /// `wanted` is for the message when the text ends.
    fn group(&mut self, wanted: usize) -> Result<([u8; 3], usize), String> {
        let mut sym = [0u8; 4];
        let mut pad = 0usize;
        let mut k = 0;
        while k < 4 {
            let Some(&c) = self.text.get(self.pos) else {
                return Err(format!(
                    "base64 text ends {} ({wanted} more bytes wanted)",
                    if k == 0 {
                        "early"
                    } else {
                        "inside a 4-character group"
                    }
                ));
            };
            let at = self.pos;
            self.pos += 1;
            if c.is_ascii_whitespace() {
                continue;
            }
            let v = match c {
                b'A'..=b'Z' => c - b'A',
                b'a'..=b'z' => c - b'a' + 26,
                b'0'..=b'9' => c - b'0' + 52,
                b'+' => 62,
                b'/' => 63,
                b'=' if k >= 2 => {
                    pad += 1;
                    0
                }
                _ => {
                    return Err(format!(
                        "invalid base64 character 0x{c:02x} at character {at}"
                    ))
                }
            };
            if pad > 0 && c != b'=' {
                return Err(format!(
                    "invalid base64: data after '=' padding at character {at}"
                ));
            }
            sym[k] = v;
            k += 1;
        }
        let bits =
            (sym[0] as u32) << 18 | (sym[1] as u32) << 12 | (sym[2] as u32) << 6 | sym[3] as u32;
        Ok(([(bits >> 16) as u8, (bits >> 8) as u8, bits as u8], 3 - pad))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::particles::{parse_particles, read_particles};
    use std::path::PathBuf;

    fn fixture(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/vtu")
            .join(name)
    }

    /// The message of a refused file named `name` (through `parse_particles`, so finiteness
    /// is checked too); it must be one line that starts with the name.
    fn message(name: &str, bytes: &[u8]) -> String {
        let m = parse_particles(Path::new(name), bytes)
            .map(|f| panic!("{name}: accepted {} points", f.len()))
            .unwrap_err()
            .to_string();
        assert!(m.starts_with(&format!("{name}: ")), "{m}");
        assert!(!m.contains('\n') && !m.contains('\r'), "{m:?}");
        m
    }

    /// The fixture formula (tests/fixtures/vtu/README.md), in float64.
    fn formula(i: usize) -> ([f64; 3], [f64; 3], u64) {
        let f = i as f64;
        let pos = [0.1 * f - 2.5, 0.37 * ((7 * i) % 11) as f64, 1.0 / (f + 1.0)];
        let vel = [0.01 * f, -0.5, 0.25 * (i % 4) as f64];
        (pos, vel, 1000 + 3 * i as u64)
    }

    /// `v` cast to the named VTK type and back, as the script stored it.
    fn cast(v: [f64; 3], ty: &str) -> [f64; 3] {
        match ty {
            "Float32" => v.map(|c| c as f32 as f64),
            "Float64" => v,
            other => panic!("type {other}"),
        }
    }

    /// Every file the VTK script wrote reads back to exactly the values it wrote.
    #[test]
    fn every_vtk_written_fixture_reads_back_exactly() {
        let text = std::fs::read_to_string(fixture("expected.json")).unwrap();
        let expected: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(expected["vtk_version"], "9.7.2");
        let files = expected["files"].as_object().unwrap();
        // The sidecar lists every fixture file (none forgotten, none stale).
        let mut on_disk: Vec<String> = std::fs::read_dir(fixture(""))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".vtu") || n.ends_with(".vtp"))
            .collect();
        on_disk.sort();
        let listed: Vec<String> = files.keys().cloned().collect();
        assert_eq!(on_disk, listed);
        assert_eq!(listed.len(), 34);
        for (name, e) in files {
            let path = fixture(name);
            let f = read_particles(&path).unwrap_or_else(|err| panic!("{err}"));
            let n = e["points"].as_u64().unwrap() as usize;
            assert_eq!(f.len(), n, "{name}");
            // Two pieces: the 8-point grid twice.
            let per_piece = if name.starts_with("two_pieces") {
                n / 2
            } else {
                n
            };
            let pt = e["point_type"].as_str().unwrap();
            for (k, p) in f.positions.iter().enumerate() {
                assert_eq!(
                    *p,
                    cast(formula(k % per_piece.max(1)).0, pt),
                    "{name} point {k}"
                );
            }
            if n > 0 {
                let json3 = |v: &serde_json::Value| -> [f64; 3] {
                    let a = v.as_array().unwrap();
                    [0, 1, 2].map(|c| a[c].as_f64().unwrap())
                };
                assert_eq!(f.positions[0], json3(&e["first"]), "{name}");
                assert_eq!(f.positions[n - 1], json3(&e["last"]), "{name}");
                let sum = json3(&e["sum"]);
                for c in 0..3 {
                    let s: f64 = f.positions.iter().map(|p| p[c]).sum();
                    assert!((s - sum[c]).abs() < 1e-9, "{name}: {s} vs {}", sum[c]);
                }
            }
            match e.get("velocity_type") {
                Some(vt) => {
                    let vt = vt.as_str().unwrap();
                    let v = f.velocities.as_ref().unwrap_or_else(|| panic!("{name}"));
                    let ids = f.ids.as_ref().unwrap_or_else(|| panic!("{name}"));
                    assert_eq!(v.len(), n);
                    for k in 0..n {
                        let (_, vel, id) = formula(k % per_piece);
                        assert_eq!(v[k], cast(vel, vt), "{name} velocity {k}");
                        assert_eq!(ids[k], id, "{name} id {k}");
                    }
                    let id_sum: u64 = ids.iter().sum();
                    assert_eq!(id_sum, e["id_sum"].as_u64().unwrap(), "{name}");
                }
                None => {
                    assert!(f.velocities.is_none() && f.ids.is_none(), "{name}");
                }
            }
        }
        // The variants are all there (a renamed script output would show here).
        for name in [
            "ascii.vtu",
            "binary_zlib_h64_be.vtu",
            "appended_raw_zlib_h64_be.vtu",
            "appended_base64_zlib_h64_be.vtu",
            "appended_base64.vtu",
            "f64_appended_raw_be.vtu",
            "polydata_binary_zlib.vtp",
        ] {
            assert!(files.contains_key(name), "{name}");
        }
    }

    /// What the fixtures are (so the reading test above covers what it claims).
    #[test]
    fn fixtures_use_the_encodings_they_are_named_for() {
        let head = |name: &str| {
            let b = std::fs::read(fixture(name)).unwrap();
            String::from_utf8_lossy(&b[..b.len().min(2000)]).into_owned()
        };
        let h = head("appended_raw_zlib_h64_be.vtu");
        assert!(
            h.contains(
                r#"byte_order="BigEndian" header_type="UInt64" compressor="vtkZLibDataCompressor""#
            ),
            "{h}"
        );
        assert!(String::from_utf8_lossy(
            &std::fs::read(fixture("appended_raw_zlib_h64_be.vtu")).unwrap()
        )
        .contains(r#"<AppendedData encoding="raw">"#));
        let h = head("binary_zlib.vtu");
        assert!(h.contains(r#"version="0.1" byte_order="LittleEndian" header_type="UInt32" compressor="vtkZLibDataCompressor""#), "{h}");
        assert!(h.contains(r#"format="binary""#));
        let b = std::fs::read_to_string(fixture("appended_base64.vtu")).unwrap();
        assert!(b.contains(r#"<AppendedData encoding="base64">"#) && !b.contains("compressor"));
        let b = std::fs::read_to_string(fixture("two_pieces_ascii.vtu")).unwrap();
        assert_eq!(b.matches("<Piece ").count(), 2);
        assert!(b.contains(r#"format="ascii""#) && !b.contains(r#"format="binary""#));
    }

    // ---- a small writer for hand-made files -------------------------------------------

    fn b64(bytes: &[u8]) -> String {
        const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
        let mut s = String::new();
        for c in bytes.chunks(3) {
            let w = [c[0], *c.get(1).unwrap_or(&0), *c.get(2).unwrap_or(&0)];
            let bits = (w[0] as u32) << 16 | (w[1] as u32) << 8 | w[2] as u32;
            for k in 0..4 {
                if k <= c.len() {
                    s.push(A[(bits >> (18 - 6 * k) & 63) as usize] as char);
                } else {
                    s.push('=');
                }
            }
        }
        s
    }

    fn f32_bytes(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    /// Uncompressed base64 `binary` data: a UInt32 byte count, then the bytes.
    fn binary(data: &[u8]) -> String {
        let mut b = (data.len() as u32).to_le_bytes().to_vec();
        b.extend_from_slice(data);
        b64(&b)
    }

    /// zlib `binary` data with the header encoded apart (as VTK does), one block per
    /// `block` bytes.
    fn zlib_binary(data: &[u8], block: usize) -> String {
        use std::io::Write;
        let chunks: Vec<&[u8]> = data.chunks(block).collect();
        let compressed: Vec<Vec<u8>> = chunks
            .iter()
            .map(|c| {
                let mut z =
                    flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
                z.write_all(c).unwrap();
                z.finish().unwrap()
            })
            .collect();
        let last = data.len() % block;
        let mut h = vec![chunks.len() as u32, block as u32, last as u32];
        h.extend(compressed.iter().map(|c| c.len() as u32));
        let h: Vec<u8> = h.iter().flat_map(|x| x.to_le_bytes()).collect();
        b64(&h) + &b64(&compressed.concat())
    }

    /// A `.vtu` with the given point count, Points element text and PointData arrays.
    fn vtu(root_attrs: &str, points: u64, points_array: &str, point_data: &str) -> Vec<u8> {
        format!(
            "<?xml version=\"1.0\"?>\n<VTKFile type=\"UnstructuredGrid\" version=\"0.1\" {root_attrs}>\n\
             <UnstructuredGrid>\n<Piece NumberOfPoints=\"{points}\" NumberOfCells=\"0\">\n\
             <PointData>{point_data}</PointData>\n<Points>{points_array}</Points>\n\
             <Cells></Cells>\n</Piece>\n</UnstructuredGrid>\n</VTKFile>\n"
        )
        .into_bytes()
    }

    fn ascii_points(values: &str) -> String {
        format!("<DataArray type=\"Float32\" NumberOfComponents=\"3\" format=\"ascii\">{values}</DataArray>")
    }

    #[test]
    fn hand_made_files_round_trip() {
        let pts = [0.5f32, 1.0, 1.5, -2.0, 3.25, 4.0];
        let vel = [0.1f32, 0.2, 0.3, -0.1, -0.2, -0.3];
        let pa = format!(
            "<DataArray type=\"Float32\" NumberOfComponents=\"3\" format=\"binary\">{}</DataArray>",
            zlib_binary(&f32_bytes(&pts), 8)
        );
        let pd = format!(
            "<DataArray type=\"Float32\" Name=\"Vel\" NumberOfComponents=\"3\" format=\"binary\">\n  {}\n</DataArray>\
             <DataArray type=\"UInt8\" Name=\"PARTICLE_ID\" format=\"ascii\"> 7\n 255 </DataArray>",
            zlib_binary(&f32_bytes(&vel), 1000)
        );
        let b = vtu("compressor=\"vtkZLibDataCompressor\"", 2, &pa, &pd);
        let f = parse_particles(Path::new("h.vtu"), &b).unwrap();
        assert_eq!(f.positions, vec![[0.5, 1.0, 1.5], [-2.0, 3.25, 4.0]]);
        assert_eq!(
            f.velocities.unwrap(),
            vec![
                [0.1f32 as f64, 0.2f32 as f64, 0.3f32 as f64],
                [-0.1f32 as f64, -0.2f32 as f64, -0.3f32 as f64]
            ]
        );
        assert_eq!(f.ids, Some(vec![7, 255]));
        // A velocity-named array with 1 component and an id-named one with 3 are not
        // velocities or ids (the legacy reader's rule): skipped.
        let pd = "<DataArray type=\"Float32\" Name=\"v\" format=\"ascii\">1 2</DataArray>\
                  <DataArray type=\"Int32\" Name=\"id\" NumberOfComponents=\"3\" format=\"ascii\">1 2 3 4 5 6</DataArray>";
        let b = vtu("", 2, &ascii_points("0 0 0 1 1 1"), pd);
        let f = parse_particles(Path::new("h.vtp"), &b).unwrap();
        assert!(f.velocities.is_none() && f.ids.is_none());
        // Comments, CDATA and an empty <AppendedData/> are fine.
        let pa = "<DataArray type=\"Float64\" NumberOfComponents=\"3\" format=\"ascii\"><!-- x y z -->1 2 <![CDATA[3]]></DataArray>";
        let mut b = vtu("", 1, pa, "");
        let at = b.len() - "</VTKFile>\n".len();
        b.splice(at..at, b"<AppendedData encoding=\"raw\"/>".iter().copied());
        assert_eq!(
            parse_particles(Path::new("h.vtu"), &b).unwrap().positions,
            vec![[1.0, 2.0, 3.0]]
        );
    }

    #[test]
    fn truncated_files_are_refused() {
        let ascii = std::fs::read(fixture("ascii.vtu")).unwrap();
        let at = String::from_utf8_lossy(&ascii)
            .find("Name=\"Points\"")
            .unwrap()
            + 200;
        let m = message("cut.vtu", &ascii[..at]);
        assert!(
            m.contains("truncated or corrupt VTK XML (file ends inside <DataArray>"),
            "{m}"
        );
        let m = message("cut.vtu", &ascii[..10]);
        assert!(
            m.contains("(XML error at byte 0: syntax error: XML declaration not closed"),
            "{m}"
        );
        // Inside the appended data (offsets from the files: Points at 812, 457, 1088): the
        // declared bytes are not there.
        let appended = |b: &[u8]| {
            let s = String::from_utf8_lossy(b);
            let at = s.find("<AppendedData encoding=").unwrap();
            at + s[at..].find('_').unwrap() + 1
        };
        let raw = std::fs::read(fixture("appended_raw.vtu")).unwrap();
        let m = message("cut.vtu", &raw[..appended(&raw) + 900]);
        assert!(m.ends_with("truncated or corrupt VTK XML (piece 0 Points: data: needs 480 bytes, but at most 84 follow)"), "{m}");
        // Cutting only the cells (after the points) loses nothing that is read.
        assert_eq!(
            parse_particles(Path::new("cut.vtu"), &raw[..appended(&raw) + 1296])
                .unwrap()
                .len(),
            40
        );
        let z = std::fs::read(fixture("appended_raw_zlib.vtu")).unwrap();
        let m = message("cut.vtu", &z[..appended(&z) + 457 + 30]);
        assert!(
            m.contains("truncated or corrupt VTK XML (piece 0 Points: "),
            "{m}"
        );
        let b = std::fs::read(fixture("appended_base64.vtu")).unwrap();
        let m = message("cut.vtu", &b[..appended(&b) + 1088 + 100]);
        assert!(
            m.contains(
                "truncated or corrupt VTK XML (piece 0 Points: data: needs 480 bytes, but at most"
            ),
            "{m}"
        );
        assert!(m.ends_with("(as base64))"), "{m}");
        assert!(message("cut.vtu", b"").contains("empty file, not VTK XML"));
    }

    #[test]
    fn not_xml_or_wrong_root() {
        let m = message("a.vtu", b"# vtk DataFile Version 3.0\n");
        assert!(m.ends_with("truncated or corrupt VTK XML (not an XML file (starts with [23 20 76 74], expected '<'))"), "{m}");
        let m = message("a.vtu", b"<?xml version=\"1.0\"?><html><body/></html>");
        assert!(
            m.ends_with("(root element is <html>, expected <VTKFile>)"),
            "{m}"
        );
        let m = message(
            "a.vtu",
            b"<VTKFile type=\"UnstructuredGrid\"><UnstructuredGrid></Piece></VTKFile>",
        );
        assert!(m.contains("XML error at byte"), "{m}");
        let m = message("a.vtu", b"<!-- only a comment -->");
        assert!(m.contains("no <VTKFile> element, not VTK XML"), "{m}");
        let m = message("a.vtu", b"<VTKFile version=\"0.1\"/>");
        assert!(m.contains("<VTKFile> has no type attribute"), "{m}");
        let m = message(
            "a.vtu",
            b"<VTKFile type=\"PolyData\"><PolyData></PolyData></VTKFile>",
        );
        assert!(m.ends_with("a.vtu: no <Piece> in <PolyData>"), "{m}");
    }

    /// 2^40 points claimed in a 5 KB file: refused from the array headers, before anything
    /// is allocated for them, in every encoding.
    #[test]
    fn huge_point_count_is_refused_before_allocating() {
        for (name, needle) in [
            ("ascii.vtu", "big.vtu: piece 0 Points: 120 values, expected 3298534883328 values (1099511627776 points × 3 components)"),
            ("binary.vtu", "big.vtu: piece 0 Points: header says 480 bytes of data, expected 13194139533312 bytes (1099511627776 points × 3 components × 4 bytes)"),
            ("appended_raw_zlib_h64.vtu", "compression header says 2 blocks holding 480 bytes, expected 13194139533312 bytes"),
            ("appended_base64_zlib.vtu", "compression header says 2 blocks holding 480 bytes"),
        ] {
            let s = std::fs::read(fixture(name)).unwrap();
            let s = String::from_utf8_lossy(&s).into_owned();
            // Raw appended bytes are not UTF-8: replace on the bytes instead.
            let mut b = std::fs::read(fixture(name)).unwrap();
            let from = s.find("NumberOfPoints=\"40\"").unwrap();
            b.splice(from..from + 19, b"NumberOfPoints=\"1099511627776\"".iter().copied());
            let t = std::time::Instant::now();
            let m = message("big.vtu", &b);
            assert!(t.elapsed().as_secs_f64() < 0.5);
            assert!(m.contains(needle), "{name}: {m}");
        }
    }

    #[test]
    fn corrupt_base64_is_refused() {
        let s = std::fs::read_to_string(fixture("binary.vtu")).unwrap();
        let at = s.find("Name=\"Points\"").unwrap();
        let at = at + s[at..].find('>').unwrap() + 40;
        let mut b = s.into_bytes();
        b[at] = b'!';
        let m = message("b.vtu", &b);
        assert!(
            m.contains("invalid base64 character 0x21 at character"),
            "{m}"
        );
        // Data after padding within a group.
        let pa = "<DataArray type=\"Float32\" NumberOfComponents=\"3\" format=\"binary\">DA=AAAAA</DataArray>";
        let m = message("b.vtu", &vtu("", 1, pa, ""));
        assert!(m.contains("invalid base64: data after '=' padding"), "{m}");
        // The text ends before the data the header declares.
        let pa = format!(
            "<DataArray type=\"Float32\" NumberOfComponents=\"3\" format=\"binary\">{}</DataArray>",
            &binary(&f32_bytes(&[1.0, 2.0, 3.0]))[..12]
        );
        let m = message("b.vtu", &vtu("", 1, &pa, ""));
        assert!(
            m.contains("piece 0 Points: data: needs 12 bytes, but at most 5 follow (as base64)"),
            "{m}"
        );
    }

    #[test]
    fn corrupt_zlib_is_refused() {
        // Flip bytes in the middle of the first compressed block of the Points array.
        let s = std::fs::read(fixture("binary_zlib.vtu")).unwrap();
        let text = String::from_utf8(s.clone()).unwrap();
        let at = text.find("Name=\"Points\"").unwrap();
        let at = at + text[at..].find('>').unwrap() + 1;
        let body = text[at..].trim_start();
        let start = text.len() - text[at..].len() + (text[at..].len() - body.len());
        // Header: 4 UInt32 for 2 blocks → 20 bytes → 28 base64 characters; then the blocks.
        let mut b = s;
        for k in 0..8 {
            b[start + 40 + k] = if b[start + 40 + k] == b'A' {
                b'B'
            } else {
                b'A'
            };
        }
        let m = message("z.vtu", &b);
        assert!(
            m.contains("truncated or corrupt VTK XML (piece 0 Points: zlib block 0"),
            "{m}"
        );
        // A block that inflates to less than declared (the header lies about its size).
        let data = f32_bytes(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        let good = zlib_binary(&data, 24);
        let pa = |t: &str| {
            format!("<DataArray type=\"Float32\" NumberOfComponents=\"3\" format=\"binary\">{t}</DataArray>")
        };
        let root = "compressor=\"vtkZLibDataCompressor\"";
        assert_eq!(
            parse_particles(Path::new("z.vtu"), &vtu(root, 2, &pa(&good), ""))
                .unwrap()
                .len(),
            2
        );
        // Same data compressed as 24 bytes, but the header says 2 points of Float64 (48 bytes).
        let mut h = [1u32, 48, 0, 0].map(|x| x.to_le_bytes()).concat();
        let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
        std::io::Write::write_all(&mut z, &data).unwrap();
        let c = z.finish().unwrap();
        h[12..16].copy_from_slice(&(c.len() as u32).to_le_bytes());
        let t = b64(&h) + &b64(&c);
        let arr = format!("<DataArray type=\"Float64\" NumberOfComponents=\"3\" format=\"binary\">{t}</DataArray>");
        let m = message("z.vtu", &vtu(root, 2, &arr, ""));
        assert!(
            m.ends_with("piece 0 Points: zlib block 0 inflates to 24 bytes, the header says 48)"),
            "{m}"
        );
        // Not zlib at all.
        let mut h = [1u32, 24, 0, 8].map(|x| x.to_le_bytes()).concat();
        h.extend_from_slice(b"notzlib!");
        let m = message("z.vtu", &vtu(root, 2, &pa(&b64(&h)), ""));
        assert!(m.contains("piece 0 Points: zlib block 0: "), "{m}");
    }

    /// Block headers that claim more than the file can hold are refused before inflating.
    #[test]
    fn block_header_claiming_huge_sizes_is_refused() {
        let root = "compressor=\"vtkZLibDataCompressor\"";
        let arr = |h: &[u32], n: u64| {
            let h: Vec<u8> = h.iter().flat_map(|x| x.to_le_bytes()).collect();
            let pa = format!("<DataArray type=\"Float32\" NumberOfComponents=\"3\" format=\"binary\">{}AAAA</DataArray>", b64(&h));
            vtu(root, n, &pa, "")
        };
        // 1 block of 2^32 - 4 bytes (357913941 points) from 3 compressed bytes.
        let n = (u32::MAX as u64 - 3) / 12;
        let m = message("h.vtu", &arr(&[1, (n * 12) as u32, 0, 3], n));
        assert!(m.contains("compression header: block 0 claims 4294967292 bytes from 3 compressed bytes, more than zlib can inflate to"), "{m}");
        // More blocks than the text can hold sizes for.
        let m = message("h.vtu", &arr(&[u32::MAX, 1, 1], u32::MAX as u64 / 12));
        assert!(m.contains("expected"), "{m}");
        let m = message("h.vtu", &arr(&[1_000_000, 12, 0], 1_000_000));
        assert!(
            m.contains("compression header claims 1000000 blocks, but at most 3 bytes follow"),
            "{m}"
        );
        // Compressed sizes beyond the text.
        let m = message("h.vtu", &arr(&[1, 12, 0, 1 << 30], 1));
        assert!(
            m.contains("compressed blocks of 1073741824 bytes in all, but at most 3 bytes follow"),
            "{m}"
        );
        // Last block larger than a block.
        let m = message("h.vtu", &arr(&[2, 12, 24, 1, 1], 3));
        assert!(
            m.contains("last block size 24 is larger than the block size 12"),
            "{m}"
        );
        // The per-file inflation limit, on a real file (480 + 480 + 320 + 160 bytes).
        let b = std::fs::read(fixture("binary_zlib.vtu")).unwrap();
        let m = parse_with_limit(Path::new("l.vtu"), &b, 1000)
            .unwrap_err()
            .to_string();
        assert!(m.starts_with("l.vtu: VTK XML decoder memory limit exceeded (piece 0 PointData array \"id\": 160 inflated bytes, more than the 40 left of the limit of 1000 inflated bytes per file)"), "{m}");
        assert_eq!(
            parse_with_limit(Path::new("l.vtu"), &b, 1120)
                .unwrap()
                .len(),
            40
        );
    }

    #[test]
    fn array_size_mismatches_are_refused() {
        let pts = ascii_points("0 0 0 1 1 1");
        let vel = |t: &str| {
            format!("<DataArray type=\"Float32\" Name=\"velocity\" NumberOfComponents=\"3\" format=\"ascii\">{t}</DataArray>")
        };
        let m = message("m.vtu", &vtu("", 2, &pts, &vel("1 2 3")));
        assert!(m.ends_with("m.vtu: piece 0 PointData array \"velocity\": 3 values, expected 6 values (2 points × 3 components)"), "{m}");
        let m = message("m.vtu", &vtu("", 2, &pts, &vel("1 2 3 4 5 6 7")));
        assert!(m.contains("7 values, expected 6 values"), "{m}");
        // Binary: 39 velocity tuples for 40 points.
        let v = format!("<DataArray type=\"Float32\" Name=\"velocity\" NumberOfComponents=\"3\" format=\"binary\">{}</DataArray>", binary(&f32_bytes(&[0.0; 117])));
        let p = format!(
            "<DataArray type=\"Float32\" NumberOfComponents=\"3\" format=\"binary\">{}</DataArray>",
            binary(&f32_bytes(&[0.0; 120]))
        );
        let m = message("m.vtu", &vtu("", 40, &p, &v));
        assert!(m.ends_with("piece 0 PointData array \"velocity\": header says 468 bytes of data, expected 480 bytes (40 points × 3 components × 4 bytes)"), "{m}");
        // Ids, zlib.
        let id = format!(
            "<DataArray type=\"Int32\" Name=\"id\" format=\"binary\">{}</DataArray>",
            zlib_binary(&[0u8; 12], 8)
        );
        let p2 = format!(
            "<DataArray type=\"Float32\" NumberOfComponents=\"3\" format=\"binary\">{}</DataArray>",
            zlib_binary(&f32_bytes(&[0.0; 12]), 16)
        );
        let m = message(
            "m.vtu",
            &vtu("compressor=\"vtkZLibDataCompressor\"", 4, &p2, &id),
        );
        assert!(m.ends_with("piece 0 PointData array \"id\": compression header says 2 blocks holding 12 bytes, expected 16 bytes (4 points × 1 components × 4 bytes)"), "{m}");
        // Points with 2 components.
        let p =
            "<DataArray type=\"Float32\" NumberOfComponents=\"2\" format=\"ascii\">0 0</DataArray>";
        assert!(message("m.vtu", &vtu("", 1, p, ""))
            .ends_with("piece 0 Points: DataArray has 2 components, expected 3"));
        // An appended array whose offset is past the data.
        let mut b = vtu("", 1, "<DataArray type=\"Float32\" NumberOfComponents=\"3\" format=\"appended\" offset=\"99\"/>", "");
        let at = b.len() - "</VTKFile>\n".len();
        b.splice(
            at..at,
            b"<AppendedData encoding=\"raw\">_\x0c\x00\x00\x00"
                .iter()
                .copied(),
        );
        let m = message("m.vtu", &b);
        assert!(
            m.contains("piece 0 Points: offset 99 is past the end of the appended data (15 bytes)"),
            "{m}"
        );
        let b = vtu("", 1, "<DataArray type=\"Float32\" NumberOfComponents=\"3\" format=\"appended\" offset=\"0\"/>", "");
        assert!(
            message("m.vtu", &b).contains("format=\"appended\" but the file has no <AppendedData>")
        );
    }

    #[test]
    fn missing_points_are_refused() {
        let b = b"<VTKFile type=\"UnstructuredGrid\"><UnstructuredGrid><Piece NumberOfPoints=\"2\"><PointData/></Piece></UnstructuredGrid></VTKFile>";
        let m = message("p.vtu", b);
        assert!(
            m.ends_with("p.vtu: piece 0: NumberOfPoints=\"2\" but no <Points> DataArray"),
            "{m}"
        );
        let b = b"<VTKFile type=\"UnstructuredGrid\"><UnstructuredGrid><Piece/></UnstructuredGrid></VTKFile>";
        assert!(message("p.vtu", b).contains("<Piece> has no NumberOfPoints attribute"));
        let b = b"<VTKFile type=\"UnstructuredGrid\"><UnstructuredGrid><Piece NumberOfPoints=\"-3\"/></UnstructuredGrid></VTKFile>";
        assert!(message("p.vtu", b)
            .contains("<Piece> NumberOfPoints=\"-3\" is not a non-negative integer"));
        // Zero points need no Points.
        let b = b"<VTKFile type=\"PolyData\"><PolyData><Piece NumberOfPoints=\"0\"/></PolyData></VTKFile>";
        assert!(parse_particles(Path::new("p.vtp"), b).unwrap().is_empty());
    }

    #[test]
    fn unsupported_content_is_named() {
        let b = b"<VTKFile type=\"StructuredGrid\" version=\"0.1\"><StructuredGrid/></VTKFile>";
        let m = message("s.vts", b).replace("s.vts", "");
        assert!(m.contains("unsupported particle file extension"), "{m}");
        let m = message("s.vtu", b);
        assert!(m.ends_with("s.vtu: unsupported VTK XML content (type=\"StructuredGrid\" (only UnstructuredGrid (.vtu) and PolyData (.vtp) are read))"), "{m}");
        let p =
            "<DataArray type=\"Int8\" NumberOfComponents=\"3\" format=\"ascii\">1 2 3</DataArray>";
        let m = message("s.vtu", &vtu("", 1, p, ""));
        assert!(m.ends_with("unsupported VTK XML content (piece 0 Points: DataArray type=\"Int8\" (expected Float32 or Float64))"), "{m}");
        let p = "<DataArray type=\"String\" Name=\"id\" format=\"ascii\">1</DataArray>";
        let m = message("s.vtu", &vtu("", 1, &ascii_points("0 0 0"), p));
        assert!(
            m.contains("piece 0 PointData array \"id\": DataArray type=\"String\""),
            "{m}"
        );
        // A skipped array of any type is fine.
        let p = "<DataArray type=\"String\" Name=\"label\" format=\"ascii\">1</DataArray>";
        assert!(
            parse_particles(Path::new("s.vtu"), &vtu("", 1, &ascii_points("0 0 0"), p)).is_ok()
        );
        for (attrs, needle) in [
            (
                "compressor=\"vtkLZ4DataCompressor\"",
                "compressor=\"vtkLZ4DataCompressor\" (only vtkZLibDataCompressor",
            ),
            (
                "header_type=\"UInt16\"",
                "header_type=\"UInt16\" (expected UInt32 or UInt64)",
            ),
            ("byte_order=\"Middle\"", "byte_order=\"Middle\""),
        ] {
            let m = message("s.vtu", &vtu(attrs, 1, &ascii_points("0 0 0"), ""));
            assert!(
                m.contains(&format!("unsupported VTK XML content ({needle}")),
                "{m}"
            );
        }
        let p =
            "<DataArray type=\"Float32\" NumberOfComponents=\"3\" format=\"hex\">1 2 3</DataArray>";
        assert!(message("s.vtu", &vtu("", 1, p, ""))
            .contains("DataArray format=\"hex\" (expected ascii, binary or appended)"));
    }

    #[test]
    fn non_finite_values_and_bad_ids_name_the_particle() {
        let m = message("n.vtu", &vtu("", 2, &ascii_points("0 0 0 1 nan 2"), ""));
        assert!(
            m.ends_with("n.vtu: particle 1: position is not finite (1, NaN, 2)"),
            "{m}"
        );
        let v = format!("<DataArray type=\"Float32\" Name=\"velocity\" NumberOfComponents=\"3\" format=\"binary\">{}</DataArray>", binary(&f32_bytes(&[0.0, 0.0, f32::INFINITY])));
        let m = message("n.vtu", &vtu("", 1, &ascii_points("0 0 0"), &v));
        assert!(
            m.ends_with("particle 0: velocity is not finite (0, 0, inf)"),
            "{m}"
        );
        let id = "<DataArray type=\"Int64\" Name=\"id\" format=\"ascii\">4 -5</DataArray>";
        let m = message("n.vtu", &vtu("", 2, &ascii_points("0 0 0 1 1 1"), id));
        assert!(m.ends_with("n.vtu: point 1: id -5 is negative"), "{m}");
        let id = "<DataArray type=\"Float32\" Name=\"ids\" format=\"ascii\">4 1.5</DataArray>";
        assert!(
            message("n.vtu", &vtu("", 2, &ascii_points("0 0 0 1 1 1"), id))
                .ends_with("point 1: id 1.5 is not a non-negative whole number below 2^53")
        );
        let id = "<DataArray type=\"UInt8\" Name=\"id\" format=\"ascii\">4 256</DataArray>";
        assert!(
            message("n.vtu", &vtu("", 2, &ascii_points("0 0 0 1 1 1"), id)).ends_with(
                "piece 0 PointData array \"id\": value 1: cannot parse \"256\" as UInt8"
            )
        );
    }

    /// Two pieces must agree on their point-data arrays.
    #[test]
    fn pieces_are_concatenated_and_must_agree() {
        let piece = |n: usize, with_id: bool| {
            let pts: Vec<String> = (0..3 * n).map(|k| k.to_string()).collect();
            let id = if with_id {
                format!(
                    "<DataArray type=\"Int32\" Name=\"id\" format=\"ascii\">{}</DataArray>",
                    (0..n)
                        .map(|k| (k + 10 * n).to_string())
                        .collect::<Vec<_>>()
                        .join(" ")
                )
            } else {
                String::new()
            };
            format!("<Piece NumberOfPoints=\"{n}\"><PointData>{id}</PointData><Points>{}</Points></Piece>", ascii_points(&pts.join(" ")))
        };
        let file = |a: String, b: String| {
            format!("<VTKFile type=\"PolyData\"><PolyData>{a}{b}</PolyData></VTKFile>").into_bytes()
        };
        let f =
            parse_particles(Path::new("two.vtp"), &file(piece(1, true), piece(2, true))).unwrap();
        assert_eq!(
            f.positions,
            vec![[0.0, 1.0, 2.0], [0.0, 1.0, 2.0], [3.0, 4.0, 5.0]]
        );
        assert_eq!(f.ids, Some(vec![10, 20, 21]));
        let m = message("two.vtp", &file(piece(1, true), piece(2, false)));
        assert!(
            m.ends_with("two.vtp: piece 0 has a id array but piece 1 has none"),
            "{m}"
        );
    }

    /// Random byte flips, overwrites, digit changes and truncations of VTK-written files:
    /// every outcome is Ok (with consistent lengths) or a one-line error naming the file.
    #[test]
    fn mutated_files_never_panic() {
        let seeds: Vec<Vec<u8>> = [
            "ascii.vtu",
            "binary_zlib_h64_be.vtu",
            "appended_raw_zlib.vtu",
            "appended_base64.vtu",
            "appended_raw_h64_be.vtu",
            "polydata_binary_zlib.vtp",
        ]
        .iter()
        .map(|n| std::fs::read(fixture(n)).unwrap())
        .collect();
        let mut rng = crate::math::SplitMix64::new(0x9e37_79b9_7f4a_7c15);
        let (mut ok, mut refused) = (0, 0);
        let t = std::time::Instant::now();
        for iter in 0..600 {
            let mut b = seeds[iter % seeds.len()].clone();
            for _ in 0..1 + rng.below(3) {
                match rng.below(5) {
                    0 if !b.is_empty() => {
                        let at = rng.below(b.len());
                        b[at] ^= 1 << rng.below(8);
                    }
                    1 if !b.is_empty() => {
                        let at = rng.below(b.len());
                        b[at] = rng.next_u64() as u8;
                    }
                    2 => {
                        // A digit somewhere becomes another digit (counts, offsets, sizes).
                        let digits: Vec<usize> =
                            (0..b.len()).filter(|&k| b[k].is_ascii_digit()).collect();
                        if !digits.is_empty() {
                            let at = digits[rng.below(digits.len())];
                            b[at] = b'0' + rng.below(10) as u8;
                        }
                    }
                    3 if b.len() >= 4 => {
                        let at = rng.below(b.len() - 3);
                        let w = [0u32, 1, 0x7fff_ffff, 0xffff_ffff, 0x8000_0000, 0xffff];
                        b[at..at + 4].copy_from_slice(&w[rng.below(w.len())].to_le_bytes());
                    }
                    _ => b.truncate(rng.below(b.len() + 1)),
                }
            }
            match parse_particles(Path::new("frame.vtu"), &b) {
                Ok(f) => {
                    ok += 1;
                    assert!(f.len() <= 40, "{} points", f.len());
                    assert!(f.velocities.as_ref().is_none_or(|v| v.len() == f.len()));
                    assert!(f.ids.as_ref().is_none_or(|v| v.len() == f.len()));
                }
                Err(e) => {
                    refused += 1;
                    let m = e.to_string();
                    assert!(m.starts_with("frame.vtu: ") && !m.contains('\n'), "{m:?}");
                }
            }
        }
        assert!(ok > 30 && refused > 200, "{ok} accepted, {refused} refused");
        assert!(t.elapsed().as_secs_f64() < 5.0, "{:?}", t.elapsed());
    }
}
