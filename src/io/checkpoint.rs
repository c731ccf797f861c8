//! Checkpoints: a flat binary record of named f64/u64 arrays, written atomically.
//!
//! Layout (little-endian): magic `ITFXCKP1`, a u64 count of entries, then per entry a u64
//! name length, the UTF-8 name, a u8 kind (0 = f64, 1 = u64), a u64 length and the values.
//! Floats are stored bit-exactly, so a resumed run continues from the identical state.

use std::collections::BTreeMap;
use std::path::Path;

use super::atomic::write_atomic_bytes;
use super::error::IoError;

const MAGIC: &[u8; 8] = b"ITFXCKP1";

/// A set of named arrays.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Checkpoint {
    pub floats: BTreeMap<String, Vec<f64>>,
    pub ints: BTreeMap<String, Vec<u64>>,
}

impl Checkpoint {
    /// Serialises to bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut b = MAGIC.to_vec();
        b.extend_from_slice(&((self.floats.len() + self.ints.len()) as u64).to_le_bytes());
        let head = |b: &mut Vec<u8>, name: &str, kind: u8, len: usize| {
            b.extend_from_slice(&(name.len() as u64).to_le_bytes());
            b.extend_from_slice(name.as_bytes());
            b.push(kind);
            b.extend_from_slice(&(len as u64).to_le_bytes());
        };
        for (k, v) in &self.floats {
            head(&mut b, k, 0, v.len());
            v.iter().for_each(|x| b.extend_from_slice(&x.to_le_bytes()));
        }
        for (k, v) in &self.ints {
            head(&mut b, k, 1, v.len());
            v.iter().for_each(|x| b.extend_from_slice(&x.to_le_bytes()));
        }
        b
    }

    /// Parses bytes written by [`Checkpoint::to_bytes`]; the error text says what is wrong.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, String> {
        let mut at = 0usize;
        let mut take = |n: usize| -> Result<&[u8], String> {
            let end = at
                .checked_add(n)
                .filter(|&e| e <= bytes.len())
                .ok_or("truncated")?;
            let s = &bytes[at..end];
            at = end;
            Ok(s)
        };
        if take(8)? != MAGIC {
            return Err("not an iterfx checkpoint".into());
        }
        let u64_of = |s: &[u8]| u64::from_le_bytes(s.try_into().unwrap());
        let count = u64_of(take(8)?);
        let mut ck = Checkpoint::default();
        for _ in 0..count {
            let nlen = u64_of(take(8)?) as usize;
            let name = std::str::from_utf8(take(nlen)?)
                .map_err(|_| "bad entry name")?
                .to_string();
            let kind = take(1)?[0];
            let len = u64_of(take(8)?) as usize;
            let raw = take(len.checked_mul(8).ok_or("truncated")?)?;
            match kind {
                0 => {
                    ck.floats.insert(
                        name,
                        raw.chunks_exact(8)
                            .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
                            .collect(),
                    );
                }
                1 => {
                    ck.ints
                        .insert(name, raw.chunks_exact(8).map(u64_of).collect());
                }
                _ => return Err(format!("entry {name}: unknown kind {kind}")),
            }
        }
        Ok(ck)
    }

    /// Writes atomically.
    pub fn write(&self, path: &Path) -> Result<(), IoError> {
        write_atomic_bytes(path, &self.to_bytes())
    }

    /// Reads a checkpoint file.
    pub fn read(path: &Path) -> Result<Self, IoError> {
        let bytes = std::fs::read(path).map_err(|e| IoError::read(path, "read", e))?;
        Self::from_bytes(&bytes).map_err(|detail| IoError::Corrupt {
            path: path.to_path_buf(),
            format: "checkpoint",
            detail,
        })
    }

    /// A float array by name, or an error naming it.
    pub fn f64s(&self, name: &str) -> Result<&[f64], String> {
        self.floats
            .get(name)
            .map(Vec::as_slice)
            .ok_or_else(|| format!("checkpoint lacks {name}"))
    }

    /// An integer array by name, or an error naming it.
    pub fn u64s(&self, name: &str) -> Result<&[u64], String> {
        self.ints
            .get(name)
            .map(Vec::as_slice)
            .ok_or_else(|| format!("checkpoint lacks {name}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_is_bit_exact_and_truncation_is_reported() {
        let mut c = Checkpoint::default();
        c.floats
            .insert("h".into(), vec![0.1, -0.0, f64::MIN_POSITIVE, 1e300]);
        c.ints.insert("serial".into(), vec![0, u64::MAX, 7]);
        let b = c.to_bytes();
        let d = Checkpoint::from_bytes(&b).unwrap();
        assert_eq!(c, d);
        assert_eq!(d.floats["h"][1].to_bits(), (-0.0f64).to_bits());
        for cut in [3, 12, b.len() - 1] {
            assert!(Checkpoint::from_bytes(&b[..cut]).is_err());
        }
    }
}
