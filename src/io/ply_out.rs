//! Point-set PLY output: one `vertex` element with float properties, binary little-endian
//! (default) or ASCII, written atomically.

use std::path::Path;

use super::atomic::write_atomic;
use super::error::IoError;
use crate::math::Real;

/// A named per-vertex column (stored as 32-bit float).
pub struct Column<'a> {
    pub name: &'a str,
    pub values: &'a [Real],
}

/// Writes the columns (all the same length) as `element vertex` with `property float NAME`.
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
            writeln!(w, "property float {}", c.name)?;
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
                    line.push_str(&format!("{}", c.values[i] as f32));
                }
                line.push('\n');
                w.write_all(line.as_bytes())?;
            }
        } else {
            let mut buf = Vec::with_capacity(4 * columns.len() * n.min(1 << 16));
            for i in 0..n {
                for c in columns {
                    buf.extend_from_slice(&(c.values[i] as f32).to_le_bytes());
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
                Column {
                    name: "x",
                    values: &x,
                },
                Column {
                    name: "y",
                    values: &y,
                },
                Column {
                    name: "z",
                    values: &z,
                },
                Column {
                    name: "wave",
                    values: &wave,
                },
            ];
            write_points(&p, &cols, ascii, "iterfx test").unwrap();
            let f = read_particles(&p).unwrap();
            assert_eq!(
                f.positions,
                vec![[0.5, 1.0, 0.0], [-1.25, 2.0, 0.125], [3.0, 3.0, -7.5]]
            );
        }
    }
}
