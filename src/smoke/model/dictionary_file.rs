//! The file container of the interaction dictionaries (§3.5.4): the 2D [`Dictionary`] and
//! the 3D [`Dictionary3`] save to and load from one versioned little-endian format.
//!
//! | bytes | field |
//! |---|---|
//! | 8 | magic `IFXIDICT` |
//! | 4 | format version (u32, [`VERSION`]) |
//! | 4 | dimension (u32: 2 or 3) |
//! | 4 | parameter count P (u32, ≤ [`MAX_PARAMS`]) |
//! | 24 P | parameters: name (16 bytes ASCII, NUL-padded) and value (u64: integers as is, reals as f64 bits, booleans 0/1) |
//! | 8 | payload length L in bytes (u64, ≤ [`MAX_PAYLOAD`]) |
//! | L | payload (entries, see the two dictionaries) |
//! | 8 | FNV-1a 64 of every preceding byte |
//!
//! The parameters are everything the stored values depend on besides their keys (template
//! cells and quadrature rules in 2D; φ, layer offsets, quadrature rules and a hash of the
//! basis expansion in 3D, plus a code revision in both). A file is accepted only when its
//! parameters equal those of the run; otherwise [`FileError::Mismatch`] names the first
//! differing one. Reading never allocates more than the bytes actually present, checks the
//! length fields and the checksum before interpreting the payload, and never panics.
//!
//! [`Dictionary`]: crate::smoke::model::interactions_2d::Dictionary
//! [`Dictionary3`]: crate::smoke::model::interactions_3d::Dictionary3

use crate::math::Real;
use std::io::{Read, Write};

/// File magic.
pub const MAGIC: &[u8; 8] = b"IFXIDICT";
/// Format version written and accepted.
pub const VERSION: u32 = 1;
/// Most parameters accepted in a header.
pub const MAX_PARAMS: u32 = 64;
/// Largest payload accepted (bytes).
pub const MAX_PAYLOAD: u64 = 1 << 32;

/// A parameter value, with how to print it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Value {
    Int(u64),
    Real(Real),
    Bool(bool),
    Hash(u64),
}

impl Value {
    fn bits(self) -> u64 {
        match self {
            Value::Int(v) | Value::Hash(v) => v,
            Value::Real(v) => v.to_bits(),
            Value::Bool(b) => b as u64,
        }
    }
    /// `bits` read back as the same kind as `self`, for messages.
    fn show_as(self, bits: u64) -> String {
        match self {
            Value::Int(_) => bits.to_string(),
            Value::Real(_) => format!("{}", Real::from_bits(bits)),
            Value::Bool(_) => match bits {
                0 => "false".into(),
                1 => "true".into(),
                v => format!("{v} (not a boolean)"),
            },
            Value::Hash(_) => format!("{bits:016x}"),
        }
    }
}

impl std::fmt::Display for Value {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.show_as(self.bits()))
    }
}

/// Named parameters of a dictionary, in file order.
pub type Params = Vec<(&'static str, Value)>;

/// Problems reading or writing a dictionary file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FileError {
    #[error("not an iterfx interaction dictionary (bad magic)")]
    Magic,
    #[error("dictionary format version {file}, this build reads version {VERSION}")]
    Version { file: u32 },
    #[error("dictionary is for {file}D scenes, this scene is {run}D")]
    Dimension { file: u32, run: u32 },
    #[error("dictionary was built with {name} = {file}, this scene needs {name} = {run}")]
    Mismatch {
        name: String,
        file: String,
        run: String,
    },
    #[error("truncated dictionary: {0}")]
    Truncated(String),
    #[error("corrupt dictionary: {0}")]
    Corrupt(String),
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

use crate::io::hash::Fnv;

fn name_bytes(name: &str) -> [u8; 16] {
    let mut b = [0u8; 16];
    for (d, s) in b.iter_mut().zip(name.bytes()) {
        *d = s;
    }
    b
}

/// Writes a complete file: header with `params`, `payload`, checksum.
pub fn write(w: &mut dyn Write, dim: u32, params: &Params, payload: &[u8]) -> std::io::Result<()> {
    let mut head = Vec::with_capacity(32 + 24 * params.len());
    head.extend_from_slice(MAGIC);
    head.extend_from_slice(&VERSION.to_le_bytes());
    head.extend_from_slice(&dim.to_le_bytes());
    head.extend_from_slice(&(params.len() as u32).to_le_bytes());
    for (name, v) in params {
        head.extend_from_slice(&name_bytes(name));
        head.extend_from_slice(&v.bits().to_le_bytes());
    }
    head.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    let mut h = Fnv::default();
    h.add(&head);
    h.add(payload);
    w.write_all(&head)?;
    w.write_all(payload)?;
    w.write_all(&h.0.to_le_bytes())?;
    w.flush()
}

fn read_n(r: &mut dyn Read, n: u64, what: &str, h: &mut Fnv) -> Result<Vec<u8>, FileError> {
    let mut buf = Vec::new();
    // `take` + `read_to_end` grows with the bytes present: a huge length field in a short
    // file cannot make us allocate it.
    r.take(n).read_to_end(&mut buf)?;
    if (buf.len() as u64) < n {
        return Err(FileError::Truncated(format!(
            "{what}: {} of {n} bytes",
            buf.len()
        )));
    }
    h.add(&buf);
    Ok(buf)
}

fn u32_at(b: &[u8], o: usize) -> u32 {
    u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]])
}

/// Little-endian u64 at `o` (callers check the length).
pub fn u64_at(b: &[u8], o: usize) -> u64 {
    u64::from_le_bytes(std::array::from_fn(|i| b[o + i]))
}

/// Reads a file written by [`write`] for dimension `dim` whose parameters must equal
/// `params`; returns the payload.
pub fn read(r: &mut dyn Read, dim: u32, params: &Params) -> Result<Vec<u8>, FileError> {
    let mut h = Fnv::default();
    let head = read_n(r, 20, "header", &mut h)?;
    if &head[..8] != MAGIC {
        return Err(FileError::Magic);
    }
    let version = u32_at(&head, 8);
    if version != VERSION {
        return Err(FileError::Version { file: version });
    }
    let file_dim = u32_at(&head, 12);
    let np = u32_at(&head, 16);
    if np > MAX_PARAMS {
        return Err(FileError::Corrupt(format!("{np} parameters")));
    }
    let pbytes = read_n(r, 24 * np as u64 + 8, "parameters", &mut h)?;
    let plen = u64_at(&pbytes, 24 * np as usize);
    if plen > MAX_PAYLOAD {
        return Err(FileError::Corrupt(format!("payload of {plen} bytes")));
    }
    let payload = read_n(r, plen, "entries", &mut h)?;
    let sum = read_n(r, 8, "checksum", &mut Fnv::default())?;
    if u64_at(&sum, 0) != h.0 {
        return Err(FileError::Corrupt("checksum mismatch".into()));
    }
    let mut rest = [0u8; 1];
    if r.read(&mut rest)? != 0 {
        return Err(FileError::Corrupt("bytes after the checksum".into()));
    }
    // The file is intact: now compare what it was built for.
    if file_dim != dim {
        return Err(FileError::Dimension {
            file: file_dim,
            run: dim,
        });
    }
    let mut got: Vec<(String, u64)> = Vec::with_capacity(np as usize);
    for p in 0..np as usize {
        let n = &pbytes[24 * p..24 * p + 16];
        let end = n.iter().position(|&b| b == 0).unwrap_or(16);
        got.push((
            String::from_utf8_lossy(&n[..end]).into_owned(),
            u64_at(&pbytes, 24 * p + 16),
        ));
    }
    for (name, v) in params {
        match got.iter().find(|(n, _)| n == name) {
            Some((_, bits)) if *bits == v.bits() => {}
            Some((_, bits)) => {
                return Err(FileError::Mismatch {
                    name: name.to_string(),
                    file: v.show_as(*bits),
                    run: v.to_string(),
                })
            }
            None => {
                return Err(FileError::Mismatch {
                    name: name.to_string(),
                    file: "(absent)".into(),
                    run: v.to_string(),
                })
            }
        }
    }
    if let Some((n, _)) = got
        .iter()
        .find(|(n, _)| !params.iter().any(|(p, _)| p == n))
    {
        return Err(FileError::Mismatch {
            name: n.clone(),
            file: "(set)".into(),
            run: "(unknown to this build)".into(),
        });
    }
    Ok(payload)
}

/// FNV-1a 64 of reals' bits (parameter hashes).
pub fn hash_reals(v: impl IntoIterator<Item = Real>) -> u64 {
    let mut h = Fnv::default();
    for x in v {
        h.add(&x.to_bits().to_le_bytes());
    }
    h.0
}
