//! FNV-1a 64: the one content hash of checksums and fingerprints (not cryptographic; it
//! tells a changed file or a flipped bit from the original, nothing more).

use std::io::Read;
use std::path::Path;

use super::error::IoError;

/// FNV-1a 64, streamed.
#[derive(Clone, Copy, Debug)]
pub struct Fnv(pub u64);

impl Default for Fnv {
    fn default() -> Self {
        Fnv(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv {
    pub fn add(&mut self, bytes: &[u8]) {
        for b in bytes {
            self.0 = (self.0 ^ *b as u64).wrapping_mul(0x0100_0000_01b3);
        }
    }
}

/// FNV-1a 64 of `bytes`.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h = Fnv::default();
    h.add(bytes);
    h.0
}

/// Size and FNV-1a of a file, read in 1 MiB blocks (memory does not grow with the file).
pub fn hash_file(path: &Path) -> Result<(u64, u64), IoError> {
    let mut f = std::fs::File::open(path).map_err(|e| IoError::read(path, "open", e))?;
    let mut buf = vec![0u8; 1 << 20];
    let (mut size, mut h) = (0u64, Fnv::default());
    loop {
        let n = f
            .read(&mut buf)
            .map_err(|e| IoError::read(path, "read", e))?;
        if n == 0 {
            return Ok((size, h.0));
        }
        size += n as u64;
        h.add(&buf[..n]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_values_and_streaming_equals_one_shot() {
        // Published FNV-1a 64 test vectors.
        assert_eq!(fnv1a(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a(b"foobar"), 0x8594_4171_f739_67e8);
        let mut h = Fnv::default();
        h.add(b"foo");
        h.add(b"bar");
        assert_eq!(h.0, fnv1a(b"foobar"));
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x");
        std::fs::write(&p, b"foobar").unwrap();
        assert_eq!(hash_file(&p).unwrap(), (6, fnv1a(b"foobar")));
    }
}
