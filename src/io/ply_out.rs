//! Point-set PLY output: one `vertex` element with typed columns (`float`, `double`, `int`,
//! `uint`), binary little-endian (default) or ASCII, written atomically. The one PLY writer
//! of the crate (upres surfaces, smoke particles).

use std::fmt::Write as _;
use std::path::Path;

use super::atomic::write_atomic;
use super::error::IoError;
use crate::math::Real;

/// The values of one column and the PLY type they are stored as.
#[derive(Clone, Copy, Debug)]
pub enum Values<'a> {
    /// `float`: reals rounded to 32 bits.
    Float(&'a [Real]),
    /// `double`.
    Double(&'a [Real]),
    /// `int` (32-bit signed).
    Int(&'a [i32]),
    /// `uint` (32-bit unsigned).
    UInt(&'a [u32]),
}

impl Values<'_> {
    pub fn len(&self) -> usize {
        match self {
            Values::Float(v) | Values::Double(v) => v.len(),
            Values::Int(v) => v.len(),
            Values::UInt(v) => v.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The PLY property type.
    fn ply_type(&self) -> &'static str {
        match self {
            Values::Float(_) => "float",
            Values::Double(_) => "double",
            Values::Int(_) => "int",
            Values::UInt(_) => "uint",
        }
    }

    /// Value `i`, little-endian.
    fn push_le(&self, i: usize, buf: &mut Vec<u8>) {
        match self {
            Values::Float(v) => buf.extend_from_slice(&(v[i] as f32).to_le_bytes()),
            Values::Double(v) => buf.extend_from_slice(&v[i].to_le_bytes()),
            Values::Int(v) => buf.extend_from_slice(&v[i].to_le_bytes()),
            Values::UInt(v) => buf.extend_from_slice(&v[i].to_le_bytes()),
        }
    }

    /// Value `i` as ASCII PLY text (the shortest text that reads back to the stored value).
    fn push_ascii(&self, i: usize, line: &mut String) {
        // Writing to a String cannot fail.
        let _ = match self {
            Values::Float(v) => write!(line, "{}", v[i] as f32),
            Values::Double(v) => write!(line, "{}", v[i]),
            Values::Int(v) => write!(line, "{}", v[i]),
            Values::UInt(v) => write!(line, "{}", v[i]),
        };
    }
}

/// A named per-vertex column.
#[derive(Clone, Copy, Debug)]
pub struct Column<'a> {
    pub name: &'a str,
    pub values: Values<'a>,
}

impl<'a> Column<'a> {
    /// A `float` column.
    pub fn float(name: &'a str, values: &'a [Real]) -> Self {
        Column {
            name,
            values: Values::Float(values),
        }
    }

    /// A `uint` column.
    pub fn uint(name: &'a str, values: &'a [u32]) -> Self {
        Column {
            name,
            values: Values::UInt(values),
        }
    }
}

/// Writes the columns (all the same length) as `element vertex` with `property TYPE NAME`,
/// one `comment` line per line of `comment`.
pub fn write_points(
    path: &Path,
    columns: &[Column],
    ascii: bool,
    comment: &str,
) -> Result<(), IoError> {
    let n = columns.first().map_or(0, |c| c.values.len());
    debug_assert!(columns.iter().all(|c| c.values.len() == n));
    write_atomic(path, |w| {
        let fmt = if ascii {
            "ascii"
        } else {
            "binary_little_endian"
        };
        write!(w, "ply\nformat {fmt} 1.0\n")?;
        for line in comment.lines() {
            writeln!(w, "comment {line}")?;
        }
        writeln!(w, "element vertex {n}")?;
        for c in columns {
            writeln!(w, "property {} {}", c.values.ply_type(), c.name)?;
        }
        writeln!(w, "end_header")?;
        if ascii {
            let mut line = String::new();
            for i in 0..n {
                line.clear();
                for (k, c) in columns.iter().enumerate() {
                    if k > 0 {
                        line.push(' ');
                    }
                    c.values.push_ascii(i, &mut line);
                }
                line.push('\n');
                w.write_all(line.as_bytes())?;
            }
        } else {
            let mut buf = Vec::with_capacity(8 * columns.len() * n.min(1 << 16));
            for i in 0..n {
                for c in columns {
                    c.values.push_le(i, &mut buf);
                }
                if buf.len() >= 1 << 20 {
                    w.write_all(&buf)?;
                    buf.clear();
                }
            }
            w.write_all(&buf)?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::particles::read_particles;

    #[test]
    fn binary_and_ascii_outputs_read_back_through_the_particle_reader() {
        let dir = tempfile::tempdir().unwrap();
        let x = [0.5, -1.25, 3.0];
        let y = [1.0, 2.0, 3.0];
        let z = [0.0, 0.125, -7.5];
        let wave = [0.1, 0.2, 0.3];
        for ascii in [false, true] {
            let p = dir.path().join(if ascii { "a.ply" } else { "b.ply" });
            let cols = [
                Column::float("x", &x),
                Column::float("y", &y),
                Column::float("z", &z),
                Column::float("wave", &wave),
            ];
            write_points(&p, &cols, ascii, "iterfx test").unwrap();
            let f = read_particles(&p).unwrap();
            assert_eq!(
                f.positions,
                vec![[0.5, 1.0, 0.0], [-1.25, 2.0, 0.125], [3.0, 3.0, -7.5]]
            );
        }
    }

    /// The bytes of the writers this one replaced (upres surfaces: float columns; smoke
    /// particles: float x, y, z, uint id, float age), spelled out by hand.
    #[test]
    fn bytes_equal_the_former_writers() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("p.ply");
        let (x, y, z, age) = ([0.5, -1.25], [1.0, 0.1], [0.0, 3.0], [2.0, 0.75]);
        let id = [7u32, 4_000_000_000];
        let cols = [
            Column::float("x", &x),
            Column::float("y", &y),
            Column::float("z", &z),
            Column::uint("id", &id),
            Column::float("age", &age),
        ];
        let head = "element vertex 2\nproperty float x\nproperty float y\nproperty float z\n\
                    property uint id\nproperty float age\nend_header\n";
        write_points(&p, &cols, false, "iterfx smoke frame 3 t=0.125").unwrap();
        let mut want = format!(
            "ply\nformat binary_little_endian 1.0\ncomment iterfx smoke frame 3 t=0.125\n{head}"
        )
        .into_bytes();
        for i in 0..2 {
            for v in [x[i] as f32, y[i] as f32, z[i] as f32] {
                want.extend_from_slice(&v.to_le_bytes());
            }
            want.extend_from_slice(&id[i].to_le_bytes());
            want.extend_from_slice(&(age[i] as f32).to_le_bytes());
        }
        assert_eq!(std::fs::read(&p).unwrap(), want);
        write_points(&p, &cols, true, "two\nlines").unwrap();
        let want = format!(
            "ply\nformat ascii 1.0\ncomment two\ncomment lines\n{head}\
             0.5 1 0 7 2\n-1.25 0.1 3 4000000000 0.75\n"
        );
        assert_eq!(std::fs::read_to_string(&p).unwrap(), want);
    }

    /// `double` and `int` columns keep their values: read back through the PLY reader.
    #[test]
    fn typed_columns_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let x = [0.1, 1.0 / 3.0, -2.5e-9];
        let y = [1.0, 2.0, 3.0];
        let id = [5, 0, 2_000_000_000];
        for ascii in [false, true] {
            let p = dir.path().join("t.ply");
            let cols = [
                Column {
                    name: "x",
                    values: Values::Double(&x),
                },
                Column::float("y", &y),
                Column::float("z", &y),
                Column {
                    name: "id",
                    values: Values::Int(&id),
                },
            ];
            write_points(&p, &cols, ascii, "").unwrap();
            let f = read_particles(&p).unwrap();
            let got: Vec<Real> = f.positions.iter().map(|p| p[0]).collect();
            assert_eq!(got, x, "ascii {ascii}");
            assert_eq!(f.ids, Some(vec![5, 0, 2_000_000_000]));
        }
    }
}
