//! Obstacle triangle meshes from OBJ and PLY files: [`read_mesh`] (by extension).
//!
//! What is read:
//!
//! - **OBJ** (text, `.obj`): `v x y z` (values after the third, such as `w` or vertex
//!   colours, are ignored) and `f` with three or more vertex references in any of the forms
//!   `i`, `i/t`, `i//n`, `i/t/n` (only `i` is used). Positive indices are 1-based and may
//!   refer to vertices defined later in the file; negative indices count back from the last
//!   vertex defined so far (`-1` is the latest). Polygons are fan-triangulated from their
//!   first vertex (exact for the convex polygons exporters write). `#` starts a comment;
//!   every other statement (`vt`, `vn`, `o`, `g`, `s`, `usemtl`, `mtllib`, `l`, `p`, …) is
//!   ignored. Line continuations (`\`) are not supported.
//! - **PLY** (`.ply`, ASCII or binary, read with `ply-rs-bw`): element `vertex` with `x, y,
//!   z` (`float` or `double`) and element `face` with a list property `vertex_indices` (or
//!   `vertex_index`) of any integer types; polygons are fan-triangulated. Other properties and
//!   elements are ignored. As for particle files, element counts are checked against the file
//!   size before anything is allocated, so a lying header is refused.
//!
//! Every error names the file and, where there is one, the line (OBJ) or the face/vertex
//! (PLY): an index out of range, a face with fewer than three vertices, a NaN vertex, a file
//! with no faces, an unreadable or truncated file. Orientation and closedness are left to
//! [`TriMesh`] (callers warn when [`TriMesh::is_closed`] is false).

use std::fs::File;
use std::io::{BufRead, BufReader, Seek};
use std::path::Path;

use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{Header, PropertyAccess, PropertyAccessResult, PropertyType, ScalarType};

use super::error::{one_line, IoError};
use super::guard::no_panic;
use super::ply::{check_counts_fit, describe, Skip};
use crate::geom::{TriMesh, V3};
use crate::math::Real;

/// Vertices and triangles as read, before [`TriMesh::new`].
pub type MeshData = (Vec<V3>, Vec<[u32; 3]>);

/// Reads an obstacle mesh, choosing the format by extension (`.obj`, `.ply`;
/// case-insensitive). See the module docs for what is accepted.
pub fn read_mesh(path: &Path) -> Result<TriMesh, IoError> {
    let (vertices, triangles) = match mesh_format(path)? {
        MeshFormat::Obj => {
            let bytes = std::fs::read(path).map_err(|e| IoError::read(path, "read", e))?;
            parse_obj(path, &bytes)?
        }
        MeshFormat::Ply => {
            let file = File::open(path).map_err(|e| IoError::read(path, "open", e))?;
            let file_len = file
                .metadata()
                .map_err(|e| IoError::read(path, "stat", e))?
                .len();
            read_ply_mesh_data(path, BufReader::new(file), file_len)?
        }
    };
    TriMesh::new(vertices, triangles).map_err(|e| invalid(path, e.to_string()))
}

/// [`read_mesh`] on the bytes of a mesh file already in memory: the format is chosen by
/// `path`'s extension, and `path` names the file in errors.
pub fn parse_mesh(path: &Path, bytes: &[u8]) -> Result<TriMesh, IoError> {
    let (vertices, triangles) = match mesh_format(path)? {
        MeshFormat::Obj => parse_obj(path, bytes)?,
        MeshFormat::Ply => {
            read_ply_mesh_data(path, std::io::Cursor::new(bytes), bytes.len() as u64)?
        }
    };
    TriMesh::new(vertices, triangles).map_err(|e| invalid(path, e.to_string()))
}

enum MeshFormat {
    Obj,
    Ply,
}

fn mesh_format(path: &Path) -> Result<MeshFormat, IoError> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .unwrap_or_default();
    match ext.as_str() {
        "obj" => Ok(MeshFormat::Obj),
        "ply" => Ok(MeshFormat::Ply),
        _ => {
            let shown = if ext.is_empty() {
                "(none)".to_string()
            } else {
                format!("\".{}\"", one_line(&ext))
            };
            Err(invalid(
                path,
                format!("unsupported mesh file extension {shown} (expected .obj or .ply)"),
            ))
        }
    }
}

fn invalid(path: &Path, detail: String) -> IoError {
    IoError::Invalid {
        path: path.to_path_buf(),
        detail,
    }
}

/// Parses OBJ text (`path` only names the file in errors).
pub fn parse_obj(path: &Path, bytes: &[u8]) -> Result<MeshData, IoError> {
    let mut vertices: Vec<V3> = Vec::new();
    let mut triangles: Vec<[u32; 3]> = Vec::new();
    // Positive indices beyond the vertices read so far: (line, 0-based index), checked at
    // the end (forward references are legal).
    let mut forward: Vec<(usize, u64)> = Vec::new();
    let mut polygon: Vec<u32> = Vec::new();
    for (line_index, raw) in bytes.split(|&b| b == b'\n').enumerate() {
        let line_no = line_index + 1;
        let data = raw.split(|&b| b == b'#').next().unwrap_or(&[]);
        let mut words = data
            .split(|b| b.is_ascii_whitespace())
            .filter(|w| !w.is_empty());
        let Some(keyword) = words.next() else {
            continue;
        };
        let at_line = |detail: String| invalid(path, format!("line {line_no}: {detail}"));
        match keyword {
            b"v" => {
                let mut xyz = [0.0 as Real; 3];
                for (i, slot) in xyz.iter_mut().enumerate() {
                    let Some(w) = words.next() else {
                        return Err(at_line(format!("vertex needs 3 coordinates, found {i}")));
                    };
                    *slot = parse_number(w)
                        .ok_or_else(|| at_line(format!("cannot parse {} as a number", shown(w))))?;
                }
                if !xyz.iter().all(|c| c.is_finite()) {
                    return Err(at_line(format!(
                        "vertex {} is not finite ({}, {}, {})",
                        vertices.len() + 1,
                        xyz[0],
                        xyz[1],
                        xyz[2]
                    )));
                }
                vertices.push(V3(xyz));
            }
            b"f" => {
                polygon.clear();
                for w in words {
                    let index_text = w.split(|&b| b == b'/').next().unwrap_or(&[]);
                    let index = std::str::from_utf8(index_text)
                        .ok()
                        .and_then(|s| s.parse::<i64>().ok())
                        .ok_or_else(|| {
                            at_line(format!("cannot parse {} as a vertex index", shown(w)))
                        })?;
                    let resolved: i128 = match index {
                        0 => {
                            return Err(at_line(
                                "face index 0 (OBJ indices start at 1)".to_string(),
                            ))
                        }
                        i if i < 0 => vertices.len() as i128 + i as i128,
                        i => i as i128 - 1,
                    };
                    if resolved < 0 {
                        return Err(at_line(format!(
                            "relative face index {index} refers before the first vertex \
                             ({} vertices so far)",
                            vertices.len()
                        )));
                    }
                    let Ok(resolved) = u32::try_from(resolved) else {
                        return Err(at_line(format!("face index {index} is too large")));
                    };
                    if resolved as usize >= vertices.len() {
                        forward.push((line_no, resolved.into()));
                    }
                    polygon.push(resolved);
                }
                if polygon.len() < 3 {
                    return Err(at_line(format!(
                        "face has {} vertices (need at least 3)",
                        polygon.len()
                    )));
                }
                for k in 1..polygon.len() - 1 {
                    triangles.push([polygon[0], polygon[k], polygon[k + 1]]);
                }
            }
            _ => {}
        }
    }
    if let Some(&(line, index)) = forward.iter().find(|(_, i)| *i as usize >= vertices.len()) {
        return Err(invalid(
            path,
            format!(
                "line {line}: face index {} out of range (the file has {} vertices)",
                index + 1,
                vertices.len()
            ),
        ));
    }
    if triangles.is_empty() {
        return Err(invalid(
            path,
            format!("no faces ({} vertices)", vertices.len()),
        ));
    }
    Ok((vertices, triangles))
}

fn parse_number(w: &[u8]) -> Option<Real> {
    std::str::from_utf8(w).ok()?.parse::<Real>().ok()
}

/// A word from the file, quoted, on one line and at most 40 characters.
fn shown(w: &[u8]) -> String {
    let text = String::from_utf8_lossy(w);
    let cut: String = text.chars().take(40).collect();
    let more = if text.chars().count() > 40 { "…" } else { "" };
    format!("\"{}{more}\"", one_line(&cut))
}

const PLY: &str = "PLY";

/// Reads the `vertex` and `face` elements of a PLY mesh: `file_len` bytes in `input`.
fn read_ply_mesh_data<R: BufRead + Seek>(
    path: &Path,
    input: R,
    file_len: u64,
) -> Result<MeshData, IoError> {
    let mut reader = Reader::new(input);
    let header = no_panic(path, "PLY", "parser", || {
        Parser::<Skip>::new().read_header(&mut reader)
    })?
    .map_err(|e| IoError::corrupt(path, PLY, format!("header: {e}")))?;
    let header_len = reader
        .get_mut()
        .stream_position()
        .map_err(|e| IoError::read(path, "read", e))?;
    let face_list = check_mesh_header(path, &header)?;
    check_counts_fit(
        path,
        &header,
        file_len.saturating_sub(header_len),
        &["vertex", "face"],
    )?;

    let mut vertices: Option<Vec<V3>> = None;
    let mut faces: Option<Vec<PlyFace>> = None;
    for (name, def) in &header.elements {
        if vertices.is_some() && faces.is_some() {
            break;
        }
        match name.as_str() {
            "vertex" => {
                let v = no_panic(path, "PLY", "parser", || {
                    Parser::<PlyVertex>::new().read_payload_for_element(&mut reader, def, &header)
                })?
                .map_err(|e| IoError::corrupt(path, PLY, format!("element vertex: {e}")))?;
                vertices = Some(v.into_iter().map(|v| V3(v.xyz)).collect());
            }
            "face" => {
                let parser = Parser::<PlyFace>::new();
                let f = no_panic(path, "PLY", "parser", || {
                    parser.read_payload_for_element(&mut reader, def, &header)
                })?
                .map_err(|e| IoError::corrupt(path, PLY, format!("element face: {e}")))?;
                faces = Some(f);
            }
            _ => {
                no_panic(path, "PLY", "parser", || {
                    Parser::<Skip>::new().read_payload_for_element(&mut reader, def, &header)
                })?
                .map_err(|e| IoError::corrupt(path, PLY, format!("element {name}: {e}")))?;
            }
        }
    }
    // check_mesh_header found both elements, so both were read.
    let vertices = vertices.unwrap_or_default();
    let faces = faces.unwrap_or_default();
    if let Some(i) = vertices.iter().position(|v| !v.is_finite()) {
        let v = vertices[i];
        return Err(invalid(
            path,
            format!("vertex {i}: not finite ({}, {}, {})", v[0], v[1], v[2]),
        ));
    }
    let mut triangles = Vec::with_capacity(faces.len());
    for (f, face) in faces.iter().enumerate() {
        if face.indices.len() < 3 {
            return Err(invalid(
                path,
                format!(
                    "face {f}: {} has {} vertices (need at least 3)",
                    face_list,
                    face.indices.len()
                ),
            ));
        }
        let mut resolved = Vec::with_capacity(face.indices.len());
        for &i in &face.indices {
            match u32::try_from(i) {
                Ok(u) if (u as usize) < vertices.len() => resolved.push(u),
                _ => {
                    return Err(invalid(
                        path,
                        format!(
                            "face {f}: vertex index {i} out of range ({} vertices)",
                            vertices.len()
                        ),
                    ))
                }
            }
        }
        for k in 1..resolved.len() - 1 {
            triangles.push([resolved[0], resolved[k], resolved[k + 1]]);
        }
    }
    if triangles.is_empty() {
        return Err(invalid(
            path,
            format!("no faces ({} vertices)", vertices.len()),
        ));
    }
    Ok((vertices, triangles))
}

/// Checks the vertex coordinates and the face list; returns the face list's name.
fn check_mesh_header(path: &Path, header: &Header) -> Result<&'static str, IoError> {
    let names = || {
        let n: Vec<&str> = header.elements.keys().map(String::as_str).collect();
        if n.is_empty() {
            "none".to_string()
        } else {
            n.join(", ")
        }
    };
    let Some(vertex) = header.elements.get("vertex") else {
        return Err(invalid(
            path,
            format!("no vertex element (found: {})", names()),
        ));
    };
    for axis in ["x", "y", "z"] {
        match vertex.properties.get(axis).map(|p| &p.data_type) {
            Some(PropertyType::Scalar(ScalarType::Float | ScalarType::Double)) => {}
            None => {
                return Err(invalid(
                    path,
                    format!("vertex element has no property {axis} (required: x, y, z)"),
                ))
            }
            Some(t) => {
                return Err(invalid(
                    path,
                    format!(
                        "vertex property {axis} has type {}, expected float or double",
                        describe(t)
                    ),
                ))
            }
        }
    }
    let Some(face) = header.elements.get("face") else {
        return Err(invalid(
            path,
            format!("no face element (found: {}); a mesh needs faces", names()),
        ));
    };
    for name in ["vertex_indices", "vertex_index"] {
        match face.properties.get(name).map(|p| &p.data_type) {
            None => continue,
            Some(PropertyType::List(_, s))
                if !matches!(s, ScalarType::Float | ScalarType::Double) =>
            {
                return Ok(if name == "vertex_indices" {
                    "vertex_indices"
                } else {
                    "vertex_index"
                })
            }
            Some(t) => {
                return Err(invalid(
                    path,
                    format!(
                        "face property {name} has type {}, expected a list of integers",
                        describe(t)
                    ),
                ))
            }
        }
    }
    Err(invalid(
        path,
        "face element has no list property vertex_indices (or vertex_index)".to_string(),
    ))
}

/// A vertex position (other properties ignored).
#[derive(Default)]
struct PlyVertex {
    xyz: [Real; 3],
}

impl PlyVertex {
    fn set(&mut self, name: &str, v: Real) -> PropertyAccessResult {
        let i = match name {
            "x" => 0,
            "y" => 1,
            "z" => 2,
            _ => return PropertyAccessResult::Ignored,
        };
        self.xyz[i] = v;
        PropertyAccessResult::Set
    }
}

impl PropertyAccess for PlyVertex {
    fn new() -> Self {
        PlyVertex::default()
    }
    fn set_float(&mut self, name: &str, value: f32) -> PropertyAccessResult {
        self.set(name, Real::from(value))
    }
    fn set_double(&mut self, name: &str, value: f64) -> PropertyAccessResult {
        self.set(name, value)
    }
}

/// A face's vertex list (other properties ignored).
#[derive(Default)]
struct PlyFace {
    indices: Vec<i64>,
}

impl PlyFace {
    fn set<T: Into<i64>>(&mut self, name: &str, v: Vec<T>) -> PropertyAccessResult {
        if name == "vertex_indices" || name == "vertex_index" {
            // The first of the two names wins if a file has both.
            if self.indices.is_empty() {
                self.indices = v.into_iter().map(Into::into).collect();
            }
            PropertyAccessResult::Set
        } else {
            PropertyAccessResult::Ignored
        }
    }
}

impl PropertyAccess for PlyFace {
    fn new() -> Self {
        PlyFace::default()
    }
    fn set_list_char(&mut self, name: &str, v: Vec<i8>) -> PropertyAccessResult {
        self.set(name, v)
    }
    fn set_list_uchar(&mut self, name: &str, v: Vec<u8>) -> PropertyAccessResult {
        self.set(name, v)
    }
    fn set_list_short(&mut self, name: &str, v: Vec<i16>) -> PropertyAccessResult {
        self.set(name, v)
    }
    fn set_list_ushort(&mut self, name: &str, v: Vec<u16>) -> PropertyAccessResult {
        self.set(name, v)
    }
    fn set_list_int(&mut self, name: &str, v: Vec<i32>) -> PropertyAccessResult {
        self.set(name, v)
    }
    fn set_list_uint(&mut self, name: &str, v: Vec<u32>) -> PropertyAccessResult {
        self.set(name, v)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::geom::shape::tests::RandomV3;
    use crate::geom::Shape;
    use crate::math::SplitMix64;
    use std::path::PathBuf;
    use std::sync::Arc;

    const CUBE_OBJ: &str = "# unit cube, quads, mixed index forms\n\
mtllib cube.mtl\no cube\n\
v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nv 0 0 1\nv 1 0 1\nv 0 1 1\nv 1 1 1 # last\n\
vt 0 0\nvn 0 0 1\ns off\n\
f 1/1/1 3/1/1 4/1/1 2/1/1\n\
f 5//1 6//1 8//1 7//1\n\
f 1/1 2/1 6/1 5/1\n\
f -6 -2 -1 -5\n\
\n\
f 1 5 7 3\n\
f 2 4 8 6\n";

    fn write(dir: &tempfile::TempDir, name: &str, bytes: &[u8]) -> PathBuf {
        let p = dir.path().join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    }

    fn err(path: &Path) -> String {
        let m = read_mesh(path).unwrap_err().to_string();
        assert!(m.starts_with(&path.display().to_string()), "{m}");
        assert!(!m.contains('\n'), "{m:?}");
        m
    }

    #[test]
    fn obj_cube_equals_box_shape() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(&dir, "cube.OBJ", CUBE_OBJ.as_bytes());
        let mesh = read_mesh(&p).unwrap();
        assert_eq!(mesh.vertices().len(), 8);
        assert_eq!(mesh.triangles().len(), 12);
        assert!(mesh.is_closed() && !mesh.orientation_flipped());
        assert!((mesh.volume() - 1.0).abs() < 1e-15);
        let m = Shape::Mesh(Arc::new(mesh));
        let b = Shape::cuboid(V3::ZERO, V3::new(1.0, 1.0, 1.0)).unwrap();
        let mut rng = SplitMix64::new(17);
        for _ in 0..2000 {
            let q = rng.v3(-1.0, 2.0);
            assert!((m.sdf(q) - b.sdf(q)).abs() < 1e-12, "{q:?}");
        }
    }

    #[test]
    fn obj_cube_with_one_face_removed_is_open() {
        let dir = tempfile::tempdir().unwrap();
        let text = CUBE_OBJ.replace("f 2 4 8 6\n", "");
        let p = write(&dir, "open.obj", text.as_bytes());
        let mesh = read_mesh(&p).unwrap();
        assert!(!mesh.is_closed());
        assert_eq!(mesh.topology().boundary_edges, 4);
    }

    #[test]
    fn obj_forward_references_and_fans() {
        let dir = tempfile::tempdir().unwrap();
        // Faces before their vertices; a pentagon becomes three triangles.
        let p = write(
            &dir,
            "fwd.obj",
            b"f 1 2 3 4 5\nv 0 0 0\nv 1 0 0\nv 1.5 1 0\nv 0.5 2 0\nv -0.5 1 0\n",
        );
        let mesh = read_mesh(&p).unwrap();
        assert_eq!(mesh.triangles(), &[[0, 1, 2], [0, 2, 3], [0, 3, 4]]);
    }

    #[test]
    fn obj_errors_name_the_line() {
        let dir = tempfile::tempdir().unwrap();
        let cases: &[(&[u8], &str)] = &[
            (
                b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n",
                "line 4: face index 9 out of range (the file has 3 vertices)",
            ),
            (
                b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n",
                "line 4: face has 2 vertices (need at least 3)",
            ),
            (
                b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n",
                "line 4: face index 0 (OBJ indices start at 1)",
            ),
            (
                b"v 0 0 0\nv 1 0 0\nf -3 -2 -1\n",
                "line 3: relative face index -3 refers before the first vertex (2 vertices so far)",
            ),
            (
                b"v 0 0 0\nv 1 nan 0\n",
                "line 2: vertex 2 is not finite (1, NaN, 0)",
            ),
            (
                b"v 0 0 0\nv 1 0\n",
                "line 2: vertex needs 3 coordinates, found 2",
            ),
            (b"v 0 0 zero\n", "line 1: cannot parse \"zero\" as a number"),
            (
                b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x/1\n",
                "line 4: cannot parse \"x/1\" as a vertex index",
            ),
            (
                b"# only vertices\nv 0 0 0\nv 1 0 0\n",
                "no faces (2 vertices)",
            ),
            (b"", "no faces (0 vertices)"),
        ];
        for (i, (text, want)) in cases.iter().enumerate() {
            let p = write(&dir, &format!("e{i}.obj"), text);
            let m = err(&p);
            assert!(m.ends_with(want), "{m} / {want}");
        }
        // Non-UTF-8 bytes in comments and ignored statements are fine.
        let p = write(
            &dir,
            "latin1.obj",
            b"# caf\xe9\nusemtl \xff\xfe\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
        );
        assert_eq!(read_mesh(&p).unwrap().triangles().len(), 1);
        // Missing file, unsupported extension.
        assert!(matches!(
            read_mesh(&dir.path().join("nope.obj")),
            Err(IoError::NotFound { .. })
        ));
        let p = write(&dir, "mesh.stl", b"solid\n");
        assert!(err(&p).contains("unsupported mesh file extension \".stl\""));
    }

    /// A hand-written PLY mesh: the unit cube, quads as `list uchar int vertex_indices`
    /// (binary little endian or ASCII), with an extra vertex property and element.
    fn cube_ply(ascii: bool, face_count: Option<u64>, quads: &[[i32; 4]]) -> Vec<u8> {
        let format = if ascii {
            "ascii"
        } else {
            "binary_little_endian"
        };
        let mut out = format!(
            "ply\nformat {format} 1.0\ncomment cube\nelement vertex 8\nproperty double x\n\
property double y\nproperty double z\nproperty uchar red\nelement face {}\n\
property list uchar int vertex_indices\nproperty uchar flags\nelement edge 0\n\
property int vertex1\nend_header\n",
            face_count.unwrap_or(quads.len() as u64)
        )
        .into_bytes();
        for i in 0..8 {
            let xyz = [(i & 1) as f64, ((i >> 1) & 1) as f64, ((i >> 2) & 1) as f64];
            if ascii {
                out.extend(format!("{} {} {} 7\n", xyz[0], xyz[1], xyz[2]).bytes());
            } else {
                for c in xyz {
                    out.extend(c.to_le_bytes());
                }
                out.push(7);
            }
        }
        for q in quads {
            if ascii {
                out.extend(format!("4 {} {} {} {} 0\n", q[0], q[1], q[2], q[3]).bytes());
            } else {
                out.push(4);
                for i in q {
                    out.extend(i.to_le_bytes());
                }
                out.push(0);
            }
        }
        out
    }

    /// The unit cube's faces as quads of vertex indices (vertex k has bits (x, y, z)),
    /// counter-clockwise seen from outside.
    pub(crate) const QUADS: [[i32; 4]; 6] = [
        [0, 2, 3, 1],
        [4, 5, 7, 6],
        [0, 1, 5, 4],
        [2, 6, 7, 3],
        [0, 4, 6, 2],
        [1, 3, 7, 5],
    ];

    #[test]
    fn ply_cube_binary_and_ascii() {
        let dir = tempfile::tempdir().unwrap();
        let b = Shape::cuboid(V3::ZERO, V3::new(1.0, 1.0, 1.0)).unwrap();
        for ascii in [false, true] {
            let p = write(&dir, "cube.ply", &cube_ply(ascii, None, &QUADS));
            let mesh = read_mesh(&p).unwrap();
            assert_eq!(mesh.triangles().len(), 12);
            assert!(mesh.is_closed());
            let m = Shape::Mesh(Arc::new(mesh));
            let mut rng = SplitMix64::new(19);
            for _ in 0..300 {
                let q = rng.v3(-1.0, 2.0);
                assert!((m.sdf(q) - b.sdf(q)).abs() < 1e-12);
            }
        }
        // vertex_index spelling, uint indices, face element before vertex.
        let text = "ply\nformat ascii 1.0\nelement face 1\nproperty list uchar uint vertex_index\n\
element vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n\
3 0 1 2\n0 0 0\n1 0 0\n0 1 0\n";
        let p = write(&dir, "tri.ply", text.as_bytes());
        assert_eq!(read_mesh(&p).unwrap().triangles(), &[[0, 1, 2]]);
    }

    #[test]
    fn ply_errors_name_the_face_or_vertex() {
        let dir = tempfile::tempdir().unwrap();
        let mut bad = QUADS;
        bad[3][2] = 8;
        let p = write(&dir, "a.ply", &cube_ply(false, None, &bad));
        assert!(err(&p).ends_with("face 3: vertex index 8 out of range (8 vertices)"));
        bad[3][2] = -1;
        let p = write(&dir, "b.ply", &cube_ply(true, None, &bad));
        assert!(err(&p).ends_with("face 3: vertex index -1 out of range (8 vertices)"));

        // NaN in binary (the ASCII grammar of ply-rs has no NaN): vertex 1's y.
        let mut bytes = cube_ply(false, None, &QUADS);
        let at = bytes
            .windows(11)
            .position(|w| w == b"end_header\n")
            .unwrap()
            + 11;
        let y1 = at + 25 + 8;
        bytes[y1..y1 + 8].copy_from_slice(&f64::NAN.to_le_bytes());
        let p = write(&dir, "nan.ply", &bytes);
        let m = err(&p);
        assert!(m.ends_with("vertex 1: not finite (1, NaN, 0)"), "{m}");

        let text = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n\
0 0 0\n1 0 0\n0 1 0\n2 0 1\n";
        let p = write(&dir, "two.ply", text.as_bytes());
        assert!(err(&p).ends_with("face 0: vertex_indices has 2 vertices (need at least 3)"));

        let text = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
property float z\nend_header\n0 0 0\n";
        let p = write(&dir, "cloud.ply", text.as_bytes());
        assert!(err(&p).contains("no face element (found: vertex)"));

        let text = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
property float z\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n\
0 0 0\n1 0 0\n0 1 0\n";
        let p = write(&dir, "nofaces.ply", text.as_bytes());
        assert!(err(&p).ends_with("no faces (3 vertices)"));

        let text = "ply\nformat ascii 1.0\nelement vertex 1\nproperty int x\nproperty float y\n\
property float z\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n";
        let p = write(&dir, "int.ply", text.as_bytes());
        assert!(err(&p).contains("vertex property x has type int"));

        // A lying face count, refused before reading.
        let p = write(
            &dir,
            "huge.ply",
            &cube_ply(false, Some(1_000_000_000_000), &QUADS),
        );
        let m = err(&p);
        assert!(m.contains("claims 1000000000000 face elements"), "{m}");
        // Truncated binary payload.
        let bytes = cube_ply(false, None, &QUADS);
        let p = write(&dir, "cut.ply", &bytes[..bytes.len() - 10]);
        assert!(err(&p).contains("truncated or corrupt PLY"));
        // Garbage.
        let p = write(&dir, "junk.ply", b"not a ply\n");
        assert!(err(&p).contains("truncated or corrupt PLY"));
    }
}
