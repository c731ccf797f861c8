//! PLY particle input (read with `ply-rs-bw` through a typed [`PropertyAccess`] struct).
//!
//! What is read: the `vertex` element of an `ascii`, `binary_little_endian` or
//! `binary_big_endian` 1.0 file, with
//!
//! - `x, y, z` — required, `float` or `double` (also spelled `float32`/`float64`);
//! - `vx, vy, vz` — optional, all three or none, `float` or `double`;
//! - `id` — optional, any integer type (`char` … `uint`), must be non-negative.
//!
//! Other vertex properties (scalars or lists, any type) are ignored, and so are other
//! elements (those before `vertex` are parsed and dropped; those after are not read).
//!
//! A lying header is harmless: before any payload is read, the element counts are checked
//! against the bytes that follow the header (each binary vertex needs at least the sum of its
//! scalar sizes, each ASCII vertex at least two bytes per property), so a header that claims
//! 10¹² vertices in a small file is refused without allocating for the claim.

use std::fs::File;
use std::io::{BufRead, BufReader, Seek};
use std::path::Path;

use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{
    ElementDef, Encoding, Header, PropertyAccess, PropertyAccessResult, PropertyType, ScalarType,
};

use super::error::IoError;
use super::guard::{check_fits, no_panic};
use super::particles::ParticleFrame;
use crate::math::Real;

const FORMAT: &str = "PLY";

/// Reads the `vertex` element of a PLY file as a particle frame (see the module docs).
///
/// Does not check finiteness; [`crate::io::particles::read_particles`] does.
pub fn read_ply_particles(path: &Path) -> Result<ParticleFrame, IoError> {
    let file = File::open(path).map_err(|e| IoError::read(path, "open", e))?;
    let file_len = file
        .metadata()
        .map_err(|e| IoError::read(path, "stat", e))?
        .len();
    read_ply_particles_from(path, BufReader::new(file), file_len)
}

/// [`read_ply_particles`] on the bytes of a PLY file already in memory (`path` only names
/// the file in errors).
pub fn parse_ply_particles(path: &Path, bytes: &[u8]) -> Result<ParticleFrame, IoError> {
    read_ply_particles_from(path, std::io::Cursor::new(bytes), bytes.len() as u64)
}

/// The reader behind both entry points: `file_len` bytes in `input`.
fn read_ply_particles_from<R: BufRead + Seek>(
    path: &Path,
    input: R,
    file_len: u64,
) -> Result<ParticleFrame, IoError> {
    let mut reader = Reader::new(input);

    let header = no_panic(path, FORMAT, "parser", || {
        Parser::<Skip>::new().read_header(&mut reader)
    })?
    .map_err(|e| IoError::corrupt(path, FORMAT, format!("header: {e}")))?;
    let header_len = reader
        .get_mut()
        .stream_position()
        .map_err(|e| IoError::read(path, "read", e))?;
    let layout = check_vertex_properties(path, &header)?;
    check_counts_fit(
        path,
        &header,
        file_len.saturating_sub(header_len),
        &["vertex"],
    )?;

    for (name, def) in &header.elements {
        if name == "vertex" {
            let vertices = no_panic(path, FORMAT, "parser", || {
                Parser::<Vertex>::new().read_payload_for_element(&mut reader, def, &header)
            })?
            .map_err(|e| IoError::corrupt(path, FORMAT, e))?;
            return to_frame(path, &layout, vertices);
        }
        no_panic(path, FORMAT, "parser", || {
            Parser::<Skip>::new().read_payload_for_element(&mut reader, def, &header)
        })?
        .map_err(|e| IoError::corrupt(path, FORMAT, format!("element {name}: {e}")))?;
    }
    // check_vertex_properties found a vertex element, so this is not reached.
    Err(IoError::Invalid {
        path: path.to_path_buf(),
        detail: "no vertex element".to_string(),
    })
}

/// Which optional vertex attributes the header declares.
struct Layout {
    velocity: bool,
    id: bool,
    age: bool,
}

/// Checks that `vertex` exists with float/double `x, y, z` (and well-typed optional
/// attributes).
fn check_vertex_properties(path: &Path, header: &Header) -> Result<Layout, IoError> {
    let invalid = |detail: String| IoError::Invalid {
        path: path.to_path_buf(),
        detail,
    };
    let Some(vertex) = header.elements.get("vertex") else {
        let names: Vec<&str> = header.elements.keys().map(String::as_str).collect();
        return Err(invalid(format!(
            "no vertex element (found: {})",
            if names.is_empty() {
                "none".to_string()
            } else {
                names.join(", ")
            }
        )));
    };
    let float = |name: &str| -> Result<bool, IoError> {
        match vertex.properties.get(name).map(|p| &p.data_type) {
            None => Ok(false),
            Some(PropertyType::Scalar(ScalarType::Float | ScalarType::Double)) => Ok(true),
            Some(t) => Err(invalid(format!(
                "vertex property {name} has type {}, expected float or double",
                describe(t)
            ))),
        }
    };
    for axis in ["x", "y", "z"] {
        if !float(axis)? {
            return Err(invalid(format!(
                "vertex element has no property {axis} (required: x, y, z)"
            )));
        }
    }
    let v = [float("vx")?, float("vy")?, float("vz")?];
    if v.iter().any(|&b| b) && !v.iter().all(|&b| b) {
        let missing: Vec<&str> = ["vx", "vy", "vz"]
            .iter()
            .zip(v)
            .filter(|(_, has)| !has)
            .map(|(n, _)| *n)
            .collect();
        return Err(invalid(format!(
            "vertex velocity is incomplete: no property {} (need all of vx, vy, vz or none)",
            missing.join(", ")
        )));
    }
    let id = match vertex.properties.get("id").map(|p| &p.data_type) {
        None => false,
        Some(PropertyType::Scalar(s)) if !matches!(s, ScalarType::Float | ScalarType::Double) => {
            true
        }
        Some(t) => {
            return Err(invalid(format!(
                "vertex property id has type {}, expected an integer type",
                describe(t)
            )))
        }
    };
    Ok(Layout {
        velocity: v[0],
        id,
        // Kept when floating-point (smoke's caches); another type is ignored as before.
        age: matches!(
            vertex.properties.get("age").map(|p| &p.data_type),
            Some(PropertyType::Scalar(ScalarType::Float | ScalarType::Double))
        ),
    })
}

pub(crate) fn describe(t: &PropertyType) -> String {
    match t {
        PropertyType::Scalar(s) => scalar_name(s).to_string(),
        PropertyType::List(i, s) => format!("list {} {}", scalar_name(i), scalar_name(s)),
    }
}

fn scalar_name(s: &ScalarType) -> &'static str {
    match s {
        ScalarType::Char => "char",
        ScalarType::UChar => "uchar",
        ScalarType::Short => "short",
        ScalarType::UShort => "ushort",
        ScalarType::Int => "int",
        ScalarType::UInt => "uint",
        ScalarType::Float => "float",
        ScalarType::Double => "double",
    }
}

fn scalar_size(s: &ScalarType) -> u64 {
    match s {
        ScalarType::Char | ScalarType::UChar => 1,
        ScalarType::Short | ScalarType::UShort => 2,
        ScalarType::Int | ScalarType::UInt | ScalarType::Float => 4,
        ScalarType::Double => 8,
    }
}

/// Fewest payload bytes one element of `def` can take.
pub(crate) fn min_element_bytes(def: &ElementDef, encoding: Encoding) -> u64 {
    match encoding {
        // Each value needs a digit and a separator (space or the final newline).
        Encoding::Ascii => 2 * def.properties.len() as u64,
        Encoding::BinaryBigEndian | Encoding::BinaryLittleEndian => def
            .properties
            .values()
            .map(|p| match &p.data_type {
                PropertyType::Scalar(s) => scalar_size(s),
                PropertyType::List(count, _) => scalar_size(count),
            })
            .sum(),
    }
}

/// The most elements of an element type without properties (they take no bytes, so the
/// file size cannot bound their count, and reading them is a loop over the count).
pub(crate) const MAX_EMPTY_ELEMENTS: u64 = 1 << 16;

/// Refuses headers whose element counts, up to and including every element named in
/// `needed_elements` (the reader stops there), cannot fit in the `available` bytes after
/// the header (the file is truncated, or the header lies), and elements without properties
/// that claim more than [`MAX_EMPTY_ELEMENTS`].
pub(crate) fn check_counts_fit(
    path: &Path,
    header: &Header,
    available: u64,
    needed_elements: &[&str],
) -> Result<(), IoError> {
    let mut needed: u128 = 0;
    let mut seen = 0;
    for (name, def) in &header.elements {
        let each = min_element_bytes(def, header.encoding);
        if each == 0 && def.count as u64 > MAX_EMPTY_ELEMENTS {
            return Err(IoError::corrupt(
                path,
                FORMAT,
                format!(
                    "element {name} has no properties but claims {} elements (at most {MAX_EMPTY_ELEMENTS})",
                    def.count
                ),
            ));
        }
        needed += def.count as u128 * each as u128;
        check_fits(
            path,
            FORMAT,
            needed,
            available as u128,
            |needed, available| {
                format!(
                    "header claims {} {name} elements (at least {needed} bytes), \
                 but only {available} bytes follow the header",
                    def.count
                )
            },
        )?;
        if needed_elements.contains(&name.as_str()) {
            seen += 1;
            if seen == needed_elements.len() {
                break;
            }
        }
    }
    Ok(())
}

fn to_frame(path: &Path, layout: &Layout, vertices: Vec<Vertex>) -> Result<ParticleFrame, IoError> {
    let positions = vertices.iter().map(|v| [v.x, v.y, v.z]).collect();
    let velocities = layout
        .velocity
        .then(|| vertices.iter().map(|v| [v.vx, v.vy, v.vz]).collect());
    let ids = if layout.id {
        let mut ids = Vec::with_capacity(vertices.len());
        for (i, v) in vertices.iter().enumerate() {
            let id = u64::try_from(v.id).map_err(|_| IoError::Invalid {
                path: path.to_path_buf(),
                detail: format!("particle {i}: id {} is negative", v.id),
            })?;
            ids.push(id);
        }
        Some(ids)
    } else {
        None
    };
    let ages = layout.age.then(|| vertices.iter().map(|v| v.age).collect());
    Ok(ParticleFrame {
        positions,
        velocities,
        ids,
        ages,
    })
}

/// An element we do not need: every property is ignored.
pub(crate) struct Skip;

impl PropertyAccess for Skip {
    fn new() -> Self {
        Skip
    }
}

/// One vertex as read; absent attributes keep their zero defaults (the [`Layout`] says which
/// are real).
#[derive(Default)]
struct Vertex {
    x: Real,
    y: Real,
    z: Real,
    vx: Real,
    vy: Real,
    vz: Real,
    age: Real,
    id: i64,
}

impl Vertex {
    fn set_real(&mut self, name: &str, value: Real) -> PropertyAccessResult {
        let slot = match name {
            "x" => &mut self.x,
            "y" => &mut self.y,
            "z" => &mut self.z,
            "vx" => &mut self.vx,
            "vy" => &mut self.vy,
            "vz" => &mut self.vz,
            "age" => &mut self.age,
            _ => return PropertyAccessResult::Ignored,
        };
        *slot = value;
        PropertyAccessResult::Set
    }

    fn set_id(&mut self, name: &str, value: i64) -> PropertyAccessResult {
        if name == "id" {
            self.id = value;
            PropertyAccessResult::Set
        } else {
            PropertyAccessResult::Ignored
        }
    }
}

impl PropertyAccess for Vertex {
    fn new() -> Self {
        Vertex::default()
    }
    fn set_float(&mut self, name: &str, value: f32) -> PropertyAccessResult {
        self.set_real(name, Real::from(value))
    }
    fn set_double(&mut self, name: &str, value: f64) -> PropertyAccessResult {
        self.set_real(name, value)
    }
    fn set_char(&mut self, name: &str, value: i8) -> PropertyAccessResult {
        self.set_id(name, value.into())
    }
    fn set_uchar(&mut self, name: &str, value: u8) -> PropertyAccessResult {
        self.set_id(name, value.into())
    }
    fn set_short(&mut self, name: &str, value: i16) -> PropertyAccessResult {
        self.set_id(name, value.into())
    }
    fn set_ushort(&mut self, name: &str, value: u16) -> PropertyAccessResult {
        self.set_id(name, value.into())
    }
    fn set_int(&mut self, name: &str, value: i32) -> PropertyAccessResult {
        self.set_id(name, value.into())
    }
    fn set_uint(&mut self, name: &str, value: u32) -> PropertyAccessResult {
        self.set_id(name, value.into())
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::io::particles::read_particles;
    use std::path::PathBuf;

    #[derive(Clone, Copy, PartialEq)]
    pub(crate) enum Enc {
        Ascii,
        Le,
        Be,
    }

    /// Writes a PLY file by hand (not with ply-rs): one `vertex` element whose properties are
    /// `props` (PLY type name, property name) and whose rows are `rows` (one value per
    /// property, converted to the property's type).
    pub(crate) fn write_test_ply(
        path: &Path,
        enc: Enc,
        props: &[(&str, &str)],
        rows: &[Vec<f64>],
        claimed_count: Option<u64>,
    ) {
        let format = match enc {
            Enc::Ascii => "ascii",
            Enc::Le => "binary_little_endian",
            Enc::Be => "binary_big_endian",
        };
        let mut out = format!(
            "ply\nformat {format} 1.0\ncomment written by hand\nelement vertex {}\n",
            claimed_count.unwrap_or(rows.len() as u64)
        );
        for (ty, name) in props {
            out.push_str(&format!("property {ty} {name}\n"));
        }
        out.push_str("end_header\n");
        let mut bytes = out.into_bytes();
        for row in rows {
            assert_eq!(row.len(), props.len());
            if enc == Enc::Ascii {
                let words: Vec<String> = row.iter().map(|v| format!("{v}")).collect();
                bytes.extend_from_slice(words.join(" ").as_bytes());
                bytes.push(b'\n');
                continue;
            }
            for ((ty, _), &v) in props.iter().zip(row) {
                let le = enc == Enc::Le;
                macro_rules! put {
                    ($t:ty) => {{
                        let x = v as $t;
                        bytes.extend_from_slice(&if le {
                            x.to_le_bytes()
                        } else {
                            x.to_be_bytes()
                        });
                    }};
                }
                match *ty {
                    "float" => put!(f32),
                    "double" => put!(f64),
                    "char" => put!(i8),
                    "uchar" => put!(u8),
                    "short" => put!(i16),
                    "ushort" => put!(u16),
                    "int" => put!(i32),
                    "uint" => put!(u32),
                    other => panic!("test writer: unknown type {other}"),
                }
            }
        }
        std::fs::write(path, bytes).unwrap();
    }

    fn sample_rows(with_vel: bool, with_id: bool, extra: bool) -> Vec<Vec<f64>> {
        (0..5)
            .map(|i| {
                let f = i as f64;
                let mut r = vec![0.25 * f, -1.5 + f, 1e3 + 0.125 * f];
                if extra {
                    r.push(7.0 + f);
                }
                if with_vel {
                    r.extend([0.5 * f, -0.25, 2.0]);
                }
                if with_id {
                    r.push(100.0 + 3.0 * f);
                }
                r
            })
            .collect()
    }

    fn props(ty: &str, with_vel: bool, with_id: bool, extra: bool) -> Vec<(String, String)> {
        let mut p: Vec<(String, String)> = ["x", "y", "z"]
            .iter()
            .map(|n| (ty.to_string(), n.to_string()))
            .collect();
        if extra {
            p.push(("uchar".into(), "red".into()));
        }
        if with_vel {
            for n in ["vx", "vy", "vz"] {
                p.push((ty.into(), n.into()));
            }
        }
        if with_id {
            p.push(("uint".into(), "id".into()));
        }
        p
    }

    fn write_case(
        path: &Path,
        enc: Enc,
        ty: &str,
        with_vel: bool,
        with_id: bool,
        extra: bool,
    ) -> Vec<Vec<f64>> {
        let p = props(ty, with_vel, with_id, extra);
        let refs: Vec<(&str, &str)> = p.iter().map(|(a, b)| (a.as_str(), b.as_str())).collect();
        let rows = sample_rows(with_vel, with_id, extra);
        write_test_ply(path, enc, &refs, &rows, None);
        rows
    }

    fn tmp(dir: &tempfile::TempDir, name: &str) -> PathBuf {
        dir.path().join(name)
    }

    #[test]
    fn round_trip_all_encodings_types_and_attributes() {
        let dir = tempfile::tempdir().unwrap();
        for enc in [Enc::Ascii, Enc::Le, Enc::Be] {
            for ty in ["float", "double"] {
                for with_vel in [false, true] {
                    for with_id in [false, true] {
                        for extra in [false, true] {
                            let path = tmp(&dir, "f.ply");
                            let rows = write_case(&path, enc, ty, with_vel, with_id, extra);
                            let f = read_particles(&path).unwrap();
                            let pos: Vec<[f64; 3]> =
                                rows.iter().map(|r| [r[0], r[1], r[2]]).collect();
                            assert_eq!(f.positions, pos, "{ty} vel={with_vel} id={with_id}");
                            let off = 3 + usize::from(extra);
                            if with_vel {
                                let v: Vec<[f64; 3]> = rows
                                    .iter()
                                    .map(|r| [r[off], r[off + 1], r[off + 2]])
                                    .collect();
                                assert_eq!(f.velocities, Some(v));
                            } else {
                                assert_eq!(f.velocities, None);
                            }
                            if with_id {
                                let ids: Vec<u64> =
                                    rows.iter().map(|r| *r.last().unwrap() as u64).collect();
                                assert_eq!(f.ids, Some(ids));
                            } else {
                                assert_eq!(f.ids, None);
                            }
                        }
                    }
                }
            }
        }
    }

    /// `age` (smoke's caches) is kept when floating-point, in every encoding; an integer
    /// `age` from another tool is ignored as before, not an error.
    #[test]
    fn float_age_is_kept_and_integer_age_ignored() {
        let dir = tempfile::tempdir().unwrap();
        let path = tmp(&dir, "a.ply");
        let rows = [vec![0.0, 1.0, 2.0, 0.375], vec![3.0, 4.0, 5.0, 12.5]];
        for enc in [Enc::Ascii, Enc::Le, Enc::Be] {
            for ty in ["float", "double"] {
                let p = [("float", "x"), ("float", "y"), ("float", "z"), (ty, "age")];
                write_test_ply(&path, enc, &p, &rows, None);
                assert_eq!(read_particles(&path).unwrap().ages, Some(vec![0.375, 12.5]));
            }
            let p = [
                ("float", "x"),
                ("float", "y"),
                ("float", "z"),
                ("int", "age"),
            ];
            write_test_ply(&path, enc, &p, &[vec![0.0, 1.0, 2.0, 7.0]], None);
            let f = read_particles(&path).unwrap();
            assert_eq!((f.len(), f.ages), (1, None));
        }
    }

    /// A NaN or infinite age is refused with the particle named, like a position.
    #[test]
    fn non_finite_age_names_the_particle() {
        let dir = tempfile::tempdir().unwrap();
        let path = tmp(&dir, "age.ply");
        let p = [
            ("float", "x"),
            ("float", "y"),
            ("float", "z"),
            ("float", "age"),
        ];
        for (bad, shown) in [(f64::NAN, "NaN"), (f64::NEG_INFINITY, "-inf")] {
            let rows = [vec![0.0, 1.0, 2.0, 0.5], vec![3.0, 4.0, 5.0, bad]];
            for enc in [Enc::Le, Enc::Be] {
                write_test_ply(&path, enc, &p, &rows, None);
                let e = read_particles(&path).unwrap_err().to_string();
                let want = format!(
                    "{}: particle 1: age is not finite ({shown})",
                    path.display()
                );
                assert_eq!(e, want);
            }
        }
    }

    #[test]
    fn double_precision_is_kept() {
        let dir = tempfile::tempdir().unwrap();
        let path = tmp(&dir, "d.ply");
        let x = 0.1f64 + 1e-12;
        write_test_ply(
            &path,
            Enc::Le,
            &[("double", "x"), ("double", "y"), ("double", "z")],
            &[vec![x, 2.0, 3.0]],
            None,
        );
        assert_eq!(
            read_particles(&path).unwrap().positions,
            vec![[x, 2.0, 3.0]]
        );
    }

    #[test]
    fn missing_z_names_z() {
        let dir = tempfile::tempdir().unwrap();
        let path = tmp(&dir, "noz.ply");
        write_test_ply(
            &path,
            Enc::Le,
            &[("float", "x"), ("float", "y"), ("float", "w")],
            &[vec![1.0, 2.0, 3.0]],
            None,
        );
        let e = read_particles(&path).unwrap_err();
        let m = e.to_string();
        assert!(matches!(e, IoError::Invalid { .. }));
        assert!(m.starts_with(&path.display().to_string()), "{m}");
        assert!(m.contains("no property z"), "{m}");
    }

    #[test]
    fn wrong_types_and_partial_velocity_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let path = tmp(&dir, "t.ply");
        write_test_ply(
            &path,
            Enc::Ascii,
            &[("int", "x"), ("float", "y"), ("float", "z")],
            &[vec![1.0, 2.0, 3.0]],
            None,
        );
        let m = read_particles(&path).unwrap_err().to_string();
        assert!(m.contains("vertex property x has type int"), "{m}");

        write_test_ply(
            &path,
            Enc::Ascii,
            &[
                ("float", "x"),
                ("float", "y"),
                ("float", "z"),
                ("float", "vx"),
            ],
            &[vec![1.0, 2.0, 3.0, 4.0]],
            None,
        );
        let m = read_particles(&path).unwrap_err().to_string();
        assert!(m.contains("no property vy, vz"), "{m}");

        write_test_ply(
            &path,
            Enc::Le,
            &[
                ("float", "x"),
                ("float", "y"),
                ("float", "z"),
                ("int", "id"),
            ],
            &[vec![1.0, 2.0, 3.0, 4.0], vec![1.0, 2.0, 3.0, -4.0]],
            None,
        );
        let m = read_particles(&path).unwrap_err().to_string();
        assert!(m.ends_with("particle 1: id -4 is negative"), "{m}");
    }

    #[test]
    fn huge_claimed_count_is_refused_before_reading() {
        let dir = tempfile::tempdir().unwrap();
        let path = tmp(&dir, "huge.ply");
        let p3 = [("float", "x"), ("float", "y"), ("float", "z")];
        for enc in [Enc::Le, Enc::Ascii] {
            write_test_ply(
                &path,
                enc,
                &p3,
                &sample_rows(false, false, false),
                Some(1_000_000_000_000),
            );
            let t = std::time::Instant::now();
            let e = read_particles(&path).unwrap_err();
            assert!(t.elapsed().as_secs_f64() < 1.0);
            let m = e.to_string();
            assert!(matches!(e, IoError::Corrupt { .. }), "{m}");
            assert!(m.starts_with(&path.display().to_string()), "{m}");
            assert!(m.contains("claims 1000000000000 vertex elements"), "{m}");
        }
    }

    #[test]
    fn truncated_binary_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = tmp(&dir, "cut.ply");
        write_case(&path, Enc::Le, "float", true, true, false);
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 3]).unwrap();
        let m = read_particles(&path).unwrap_err().to_string();
        assert!(m.starts_with(&path.display().to_string()), "{m}");
        assert!(m.contains("truncated or corrupt PLY"), "{m}");
        assert!(!m.contains('\n'), "{m:?}");
    }

    #[test]
    fn truncated_with_trailing_list_element_is_an_error() {
        // A list property makes the size check a lower bound only; ply-rs must catch the rest.
        let dir = tempfile::tempdir().unwrap();
        let path = tmp(&dir, "list.ply");
        let mut bytes = b"ply\nformat binary_little_endian 1.0\nelement vertex 2\n\
property float x\nproperty float y\nproperty float z\nproperty list uchar int extra\nend_header\n"
            .to_vec();
        for v in [1.0f32, 2.0, 3.0] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        bytes.push(2);
        bytes.extend_from_slice(&7i32.to_le_bytes());
        bytes.extend_from_slice(&8i32.to_le_bytes());
        let whole = bytes.clone();
        for v in [4.0f32, 5.0, 6.0] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        bytes.push(3);
        bytes.extend_from_slice(&9i32.to_le_bytes());
        std::fs::write(&path, &bytes).unwrap();
        let m = read_particles(&path).unwrap_err().to_string();
        assert!(m.starts_with(&path.display().to_string()), "{m}");
        assert!(m.contains("truncated or corrupt PLY"), "{m}");

        // The complete first vertex with the list reads fine.
        let mut ok = whole;
        let at = ok.windows(9).position(|w| w == b"vertex 2\n").unwrap();
        ok[at + 7] = b'1';
        std::fs::write(&path, &ok).unwrap();
        let f = read_particles(&path).unwrap();
        assert_eq!(f.positions, vec![[1.0, 2.0, 3.0]]);
    }

    #[test]
    fn nan_position_names_the_particle() {
        let dir = tempfile::tempdir().unwrap();
        let path = tmp(&dir, "nan.ply");
        let mut rows: Vec<Vec<f64>> = (0..20).map(|i| vec![i as f64, 0.0, 1.0]).collect();
        rows[17][0] = f64::NAN;
        for enc in [Enc::Le, Enc::Be] {
            write_test_ply(
                &path,
                enc,
                &[("float", "x"), ("float", "y"), ("float", "z")],
                &rows,
                None,
            );
            let e = read_particles(&path).unwrap_err();
            assert_eq!(
                e.to_string(),
                format!(
                    "{}: particle 17: position is not finite (NaN, 0, 1)",
                    path.display()
                )
            );
        }
    }

    #[test]
    fn empty_frame_and_other_elements() {
        let dir = tempfile::tempdir().unwrap();
        let path = tmp(&dir, "empty.ply");
        write_test_ply(
            &path,
            Enc::Le,
            &[("float", "x"), ("float", "y"), ("float", "z")],
            &[],
            None,
        );
        let f = read_particles(&path).unwrap();
        assert!(f.is_empty() && f.velocities.is_none() && f.ids.is_none());

        // An element before `vertex` is skipped; a face element after it is never read.
        let text = "ply\nformat ascii 1.0\nelement camera 1\nproperty float fov\n\
element vertex 2\nproperty double x\nproperty double y\nproperty double z\n\
element face 1\nproperty list uchar int vertex_indices\nend_header\n\
45\n1 2 3\n4 5 6\n3 0 1 1\n";
        std::fs::write(&path, text).unwrap();
        let f = read_particles(&path).unwrap();
        assert_eq!(f.positions, vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);

        // No vertex element at all.
        std::fs::write(
            &path,
            "ply\nformat ascii 1.0\nelement face 0\nproperty float a\nend_header\n",
        )
        .unwrap();
        let m = read_particles(&path).unwrap_err().to_string();
        assert!(m.contains("no vertex element (found: face)"), "{m}");
    }

    #[test]
    fn garbage_is_corrupt_not_a_panic() {
        let dir = tempfile::tempdir().unwrap();
        let path = tmp(&dir, "junk.ply");
        for junk in [
            &b""[..],
            b"not a ply\n",
            b"ply\nformat ascii 1.0\nelement vertex",
            b"\xff\xfe\x00",
        ] {
            std::fs::write(&path, junk).unwrap();
            let e = read_particles(&path).unwrap_err();
            let m = e.to_string();
            assert!(matches!(e, IoError::Corrupt { .. }), "{m}");
            assert!(!m.contains('\n'), "{m:?}");
        }
    }
}
