//! Checkpoints: a flat binary record of named f64/u64 arrays and strings, written atomically.
//!
//! Layout (little-endian): magic `ITFXCKP2`, a u64 count of entries, then per entry a u64
//! name length, the UTF-8 name, a u8 kind (0 = f64, 1 = u64, 2 = UTF-8 text), a u64 length
//! (values, or bytes for text) and the values; then a u64 FNV-1a checksum of everything
//! before it, so a corrupted file is refused rather than restored. Floats are stored
//! bit-exactly, so a resumed run continues from the identical state.

use std::collections::BTreeMap;
use std::path::Path;

use super::atomic::write_atomic_bytes;
use super::error::IoError;

const MAGIC: &[u8; 8] = b"ITFXCKP2";
/// The first format (no text entries, no checksum), refused with its own message.
const MAGIC_V1: &[u8; 8] = b"ITFXCKP1";

/// A set of named arrays.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Checkpoint {
    pub floats: BTreeMap<String, Vec<f64>>,
    pub ints: BTreeMap<String, Vec<u64>>,
    pub strings: BTreeMap<String, String>,
}

impl Checkpoint {
    /// Serialises to bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut b = MAGIC.to_vec();
        let count = self.floats.len() + self.ints.len() + self.strings.len();
        b.extend_from_slice(&(count as u64).to_le_bytes());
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
        for (k, v) in &self.strings {
            head(&mut b, k, 2, v.len());
            b.extend_from_slice(v.as_bytes());
        }
        let sum = super::hash::fnv1a(&b);
        b.extend_from_slice(&sum.to_le_bytes());
        b
    }

    /// Parses bytes written by [`Checkpoint::to_bytes`]; the error text says what is wrong.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, String> {
        if bytes.starts_with(MAGIC_V1) {
            return Err(
                "written by an older iterfx (checkpoint format 1); start without it".into(),
            );
        }
        if bytes.len() < MAGIC.len() + 16 || &bytes[..8] != MAGIC {
            return Err(if bytes.len() >= 8 && &bytes[..8] == MAGIC {
                "truncated".into()
            } else {
                "not an iterfx checkpoint".into()
            });
        }
        let (body, sum) = bytes.split_at(bytes.len() - 8);
        let sum = u64::from_le_bytes(sum.try_into().expect("8 bytes"));
        if super::hash::fnv1a(body) != sum {
            return Err("checksum mismatch (truncated or corrupted)".into());
        }
        let bytes = body;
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
            let width = if kind == 2 { 1 } else { 8 };
            let raw = take(len.checked_mul(width).ok_or("truncated")?)?;
            match kind {
                2 => {
                    let text = std::str::from_utf8(raw).map_err(|_| "bad text entry")?;
                    ck.strings.insert(name, text.to_string());
                }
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
                // The name is quoted with escapes: it is only known to be UTF-8.
                _ => return Err(format!("entry {name:?}: unknown kind {kind}")),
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
        Self::parse(path, &bytes)
    }

    /// [`Checkpoint::from_bytes`] with the error naming `path` (the file the bytes came from).
    pub fn parse(path: &Path, bytes: &[u8]) -> Result<Self, IoError> {
        Self::from_bytes(bytes).map_err(|detail| IoError::corrupt(path, "checkpoint", detail))
    }

    /// A float array by name, or an error naming it.
    pub fn f64s(&self, name: &str) -> Result<&[f64], String> {
        self.floats
            .get(name)
            .map(Vec::as_slice)
            .ok_or_else(|| format!("checkpoint lacks {name}"))
    }

    /// A text entry by name, or an error naming it.
    pub fn text(&self, name: &str) -> Result<&str, String> {
        self.strings
            .get(name)
            .map(String::as_str)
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

    /// Found by fuzzing (checkpoint): an entry of unknown kind whose name holds control
    /// characters put them into the message.
    #[test]
    fn unknown_kind_names_the_entry_on_one_line() {
        let name = "pos\u{1}\u{b}\n\0";
        let mut c = Checkpoint::default();
        c.ints.insert(name.into(), vec![1]);
        let mut b = c.to_bytes();
        // magic, entry count, name length, name, then the kind byte.
        let kind_at = 8 + 8 + 8 + name.len();
        assert_eq!(b[kind_at], 1);
        b[kind_at] = 5;
        let n = b.len() - 8;
        let sum = super::super::hash::fnv1a(&b[..n]);
        b[n..].copy_from_slice(&sum.to_le_bytes());
        let p = Path::new("run/checkpoint.bin");
        let m = Checkpoint::parse(p, &b).unwrap_err().to_string();
        assert_eq!(
            m,
            r#"run/checkpoint.bin: truncated or corrupt checkpoint (entry "pos\u{1}\u{b}\n\0": unknown kind 5)"#
        );
    }

    #[test]
    fn round_trip_is_bit_exact_and_truncation_is_reported() {
        let mut c = Checkpoint::default();
        c.floats
            .insert("h".into(), vec![0.1, -0.0, f64::MIN_POSITIVE, 1e300]);
        c.ints.insert("serial".into(), vec![0, u64::MAX, 7]);
        c.strings.insert("run.kind".into(), "upres ✓".into());
        let b = c.to_bytes();
        let d = Checkpoint::from_bytes(&b).unwrap();
        assert_eq!(c, d);
        assert_eq!(d.floats["h"][1].to_bits(), (-0.0f64).to_bits());
        for cut in [3, 12, 30, b.len() - 1] {
            assert!(Checkpoint::from_bytes(&b[..cut]).is_err());
        }
        // Any flipped bit is caught by the checksum.
        for at in [9, 20, b.len() / 2, b.len() - 9] {
            let mut bad = b.clone();
            bad[at] ^= 0x10;
            assert!(Checkpoint::from_bytes(&bad).is_err(), "flip at {at}");
        }
        let mut v1 = b.clone();
        v1[..8].copy_from_slice(MAGIC_V1);
        assert!(Checkpoint::from_bytes(&v1).unwrap_err().contains("older"));
    }
}
