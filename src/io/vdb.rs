//! OpenVDB output: sparse float and vec3 volumes as `.vdb` files, written by hand (no
//! maintained Rust crate writes VDB). The files are OpenVDB file format version 224 (as
//! OpenVDB 6 and later write it; OpenVDB 10 reads it), the volumes Blender's volume
//! object, Houdini's File SOP and the OpenVDB tools load.
//!
//! The layout, learnt from OpenVDB's `io/Archive.cc`, `io/GridDescriptor.cc`,
//! `io/Compression.h`, `tree/RootNode.h`, `InternalNode.h`, `LeafNode.h` and
//! `math/Maps.h` (all numbers little-endian; a string is a uint32 length and its bytes; a
//! metadata map is a uint32 count, then per entry its name, its type name, a uint32 value
//! size and the value):
//!
//! - header: int64 magic `0x56444220`, uint32 file version 224, uint32 library major and
//!   minor version (10, 0: the release whose format this follows), the byte 1 (grid offsets
//!   present) and a 36-character ASCII UUID. OpenVDB draws the UUID at random; here it is
//!   derived from the content, so the same grids always give the same bytes.
//! - file metadata: `creator` (string).
//! - int32 grid count, then per grid:
//!   - descriptor: unique name, tree type (`Tree_float_5_4_3` or `Tree_vec3s_5_4_3`),
//!     instance parent (empty), then three int64 file offsets: where the grid starts (right
//!     after them), where its buffers start, where it ends;
//!   - uint32 compression flags: `0x2` (active mask only). Values are stored uncompressed,
//!     only the active ones: inactive values are the background 0. No zlib, no Blosc
//!     (OpenVDB itself does not zip fog volumes either);
//!   - grid metadata: `class` (`fog volume` or `unknown`), `name`, `file_bbox_min`,
//!     `file_bbox_max` (vec3i, the active voxels' bounds; absent for an empty grid) and
//!     `file_voxel_count` (int64);
//!   - transform: `UniformScaleTranslateMap`, six Vec3d (translation, scale, voxel size,
//!     1/scale, 1/scale², 1/(2·scale)). Index (i, j, k) maps to world
//!     origin + voxel_size · (i, j, k): voxel centres are at integer index coordinates;
//!   - topology: int32 buffer count 1, the background value, the root's tile count (0) and
//!     child count, then per child its origin (3 × int32) and the 32³ internal node: child
//!     mask, value mask (empty), the byte 0 (no inactive value other than the background,
//!     so no values follow), then its 16³ children the same way, each followed by its 8³
//!     leaves' value masks;
//!   - buffers: per leaf, in the same order, its value mask, the byte 0 and its active
//!     values (float32, or three float32 per vec3s).
//!
//! A node mask is an array of uint64 words, bit n for the n-th child or voxel with x
//! slowest and z fastest: `(x&7)<<6 | (y&7)<<3 | z&7` in a leaf, `((x&127)>>3)<<8 |
//! ((y&127)>>3)<<4 | (z&127)>>3` in a 16³ node, `((x&4095)>>7)<<10 | ((y&4095)>>7)<<5 |
//! (z&4095)>>7` in a 32³ node; the root keys its children by `x & !4095` (per axis),
//! ordered by x, then y, then z. Sparse: only leaves that hold an active voxel are
//! written, and no tiles. Bounded: a grid of more than [`MAX_ACTIVE_VOXELS`] active voxels
//! is refused before anything is built.

use std::path::Path;

use super::atomic::write_atomic_bytes;
use super::error::IoError;
use super::hash::Fnv;

/// Most active voxels one grid may have (2²⁶; a vec3s grid of that size is ≈ 1 GiB).
pub const MAX_ACTIVE_VOXELS: usize = 1 << 26;

/// The file format version written (`OPENVDB_FILE_VERSION_MULTIPASS_IO`).
pub const FILE_VERSION: u32 = 224;

/// The OpenVDB library version recorded in the header (informational for readers).
const LIBRARY_VERSION: [u32; 2] = [10, 0];

const MAGIC: i64 = 0x5644_4220;

/// `io::COMPRESS_ACTIVE_MASK`.
const COMPRESS_ACTIVE_MASK: u32 = 0x2;

/// Per-node indicator `NO_MASK_OR_INACTIVE_VALS`: every inactive value is the background.
const NO_MASK_OR_INACTIVE_VALS: u8 = 0;

/// Words of the node masks: 8³, 16³ and 32³ bits.
const LEAF_WORDS: usize = 8;
const LOWER_WORDS: usize = 64;
const UPPER_WORDS: usize = 512;

/// The index-to-world map of a grid: a uniform scale and a translation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transform {
    /// Edge length of a voxel (world units, > 0).
    pub voxel_size: f64,
    /// World position of the centre of voxel (0, 0, 0).
    pub origin: [f64; 3],
}

impl Transform {
    /// World position of the centre of voxel `ijk`.
    pub fn index_to_world(&self, ijk: [i32; 3]) -> [f64; 3] {
        std::array::from_fn(|a| self.origin[a] + ijk[a] as f64 * self.voxel_size)
    }
}

/// The grid's `class` metadata: how applications interpret the values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GridClass {
    Unknown,
    /// A density volume: values ≥ 0, background 0 (what renderers show as smoke).
    FogVolume,
}

impl GridClass {
    fn name(self) -> &'static str {
        match self {
            GridClass::Unknown => "unknown",
            GridClass::FogVolume => "fog volume",
        }
    }
}

/// The values of a grid, one per voxel of [`Grid::coords`].
#[derive(Clone, Copy, Debug)]
pub enum Values<'a> {
    /// A `FloatGrid` (`Tree_float_5_4_3`).
    Float(&'a [f32]),
    /// A `Vec3SGrid` (`Tree_vec3s_5_4_3`).
    Vec3(&'a [[f32; 3]]),
}

impl Values<'_> {
    pub fn len(&self) -> usize {
        match self {
            Values::Float(v) => v.len(),
            Values::Vec3(v) => v.len(),
        }
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// One grid to write: its name, class, transform and active voxels (distinct index
/// coordinates and their values). Every other voxel is inactive with value 0.
#[derive(Clone, Copy, Debug)]
pub struct Grid<'a> {
    pub name: &'a str,
    pub class: GridClass,
    pub transform: Transform,
    pub coords: &'a [[i32; 3]],
    pub values: Values<'a>,
}

/// Writes `grids` to `path` as a VDB file (atomically). A grid with an empty, repeated or
/// non-printable name, a bad transform, a voxel given twice, a non-finite value or more
/// than [`MAX_ACTIVE_VOXELS`] voxels is an error naming the file and the grid; nothing is
/// written then.
pub fn write_vdb(path: &Path, grids: &[Grid], creator: &str) -> Result<(), IoError> {
    let bytes = encode(grids, creator).map_err(|detail| IoError::Invalid {
        path: path.to_path_buf(),
        detail,
    })?;
    write_atomic_bytes(path, &bytes)
}

/// The bytes of the VDB file of `grids` (see [`write_vdb`]); errors are one-line messages.
pub fn encode(grids: &[Grid], creator: &str) -> Result<Vec<u8>, String> {
    encode_capped(grids, creator, MAX_ACTIVE_VOXELS)
}

fn encode_capped(grids: &[Grid], creator: &str, cap: usize) -> Result<Vec<u8>, String> {
    for (n, g) in grids.iter().enumerate() {
        if g.name.is_empty() || g.name.chars().any(char::is_control) {
            return Err(format!(
                "grid {n}: name {:?} must be non-empty printable text",
                g.name
            ));
        }
        if grids[..n].iter().any(|o| o.name == g.name) {
            return Err(format!("grid {}: the name is used twice", g.name));
        }
    }
    let bodies: Vec<GridBytes> = grids
        .iter()
        .map(|g| grid_bytes(g, cap).map_err(|e| format!("grid {}: {e}", g.name)))
        .collect::<Result<_, _>>()?;

    let mut out = Vec::new();
    put_i64(&mut out, MAGIC);
    put_u32(&mut out, FILE_VERSION);
    put_u32(&mut out, LIBRARY_VERSION[0]);
    put_u32(&mut out, LIBRARY_VERSION[1]);
    out.push(1); // grid offsets present
    out.extend_from_slice(uuid(&bodies, creator).as_bytes());
    put_u32(&mut out, 1);
    put_string_meta(&mut out, "creator", creator);
    put_i32(&mut out, grids.len() as i32);
    for (g, b) in grids.iter().zip(&bodies) {
        put_string(&mut out, g.name);
        put_string(&mut out, b.tree_type);
        put_string(&mut out, ""); // not an instance
        let grid_pos = out.len() + 24;
        let block_pos = grid_pos + b.head.len();
        let end_pos = block_pos + b.buffers.len();
        for p in [grid_pos, block_pos, end_pos] {
            put_i64(&mut out, p as i64);
        }
        out.extend_from_slice(&b.head);
        out.extend_from_slice(&b.buffers);
    }
    Ok(out)
}

/// A grid's bytes after its descriptor: compression, metadata, transform and topology
/// (`head`), then the leaf buffers.
struct GridBytes {
    tree_type: &'static str,
    head: Vec<u8>,
    buffers: Vec<u8>,
}

/// What the writer needs of a voxel value type.
trait Voxel: Copy {
    const TREE_TYPE: &'static str;
    const ZERO: Self;
    fn put(&self, out: &mut Vec<u8>);
    fn is_finite(&self) -> bool;
}

impl Voxel for f32 {
    const TREE_TYPE: &'static str = "Tree_float_5_4_3";
    const ZERO: f32 = 0.0;
    fn put(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
    fn is_finite(&self) -> bool {
        f32::is_finite(*self)
    }
}

impl Voxel for [f32; 3] {
    const TREE_TYPE: &'static str = "Tree_vec3s_5_4_3";
    const ZERO: [f32; 3] = [0.0; 3];
    fn put(&self, out: &mut Vec<u8>) {
        for v in self {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    fn is_finite(&self) -> bool {
        self.iter().all(|v| v.is_finite())
    }
}

fn grid_bytes(g: &Grid, cap: usize) -> Result<GridBytes, String> {
    let t = &g.transform;
    if !(t.voxel_size.is_finite() && t.voxel_size > 0.0) {
        return Err(format!(
            "voxel size must be positive and finite, got {}",
            t.voxel_size
        ));
    }
    if !t.origin.iter().all(|v| v.is_finite()) {
        return Err(format!("origin must be finite, got {:?}", t.origin));
    }
    if g.coords.len() > cap {
        return Err(format!(
            "{} active voxels, more than the limit of {cap}",
            g.coords.len()
        ));
    }
    if g.values.len() != g.coords.len() {
        return Err(format!(
            "{} values for {} voxels",
            g.values.len(),
            g.coords.len()
        ));
    }
    match g.values {
        Values::Float(v) => tree_bytes(g, v),
        Values::Vec3(v) => tree_bytes(g, v),
    }
}

fn tree_bytes<T: Voxel>(g: &Grid, values: &[T]) -> Result<GridBytes, String> {
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        return Err(format!("non-finite value at voxel {:?}", g.coords[i]));
    }
    let tree = Tree::build(g.coords)?;
    let mut head = Vec::new();
    put_u32(&mut head, COMPRESS_ACTIVE_MASK);
    put_grid_meta(&mut head, g);
    put_transform(&mut head, &g.transform);
    put_topology::<T>(&mut head, &tree);
    let mut buffers = Vec::with_capacity(g.coords.len() * (std::mem::size_of::<T>() + 1));
    for leaf in tree.leaves() {
        put_mask(&mut buffers, &leaf.mask);
        buffers.push(NO_MASK_OR_INACTIVE_VALS);
        for &i in &leaf.voxels {
            values[i].put(&mut buffers);
        }
    }
    Ok(GridBytes {
        tree_type: T::TREE_TYPE,
        head,
        buffers,
    })
}

/// The 5-4-3 tree of a voxel set: root children (32³ nodes, by origin), their 16³
/// children, their 8³ leaves, each in mask-bit order.
#[derive(Debug)]
struct Tree {
    uppers: Vec<Upper>,
}

#[derive(Debug)]
struct Upper {
    origin: [i32; 3],
    lowers: Vec<Lower>,
}

#[derive(Debug)]
struct Lower {
    /// Bit of this node in its parent's child mask.
    slot: u32,
    leaves: Vec<Leaf>,
}

#[derive(Debug)]
struct Leaf {
    slot: u32,
    mask: [u64; LEAF_WORDS],
    /// Indices of the voxels (into the input), in mask-bit order.
    voxels: Vec<usize>,
}

/// Where a voxel sits: the root key (its 32³ node's origin), the slot of its 16³ node
/// there, of its leaf in that, and its bit in the leaf.
type Place = ([i32; 3], u32, u32, u32);

/// The [`Place`] of voxel `c`.
fn place(c: [i32; 3]) -> Place {
    let slot = |mask: i32, shift: u32, log2: u32| -> u32 {
        let [x, y, z] = c.map(|v| ((v & mask) >> shift) as u32);
        (x << (2 * log2)) | (y << log2) | z
    };
    (
        c.map(|v| v & !4095),
        slot(4095, 7, 5),
        slot(127, 3, 4),
        slot(7, 0, 3),
    )
}

impl Tree {
    /// The tree of `coords`, or an error naming a voxel given twice.
    fn build(coords: &[[i32; 3]]) -> Result<Tree, String> {
        let mut keyed: Vec<(Place, usize)> = coords
            .iter()
            .enumerate()
            .map(|(i, &c)| (place(c), i))
            .collect();
        keyed.sort_unstable();
        if let Some(w) = keyed.windows(2).find(|w| w[0].0 == w[1].0) {
            return Err(format!("voxel {:?} is given twice", coords[w[0].1]));
        }
        let mut uppers: Vec<Upper> = Vec::new();
        for ((origin, lower, leaf, bit), i) in keyed {
            if uppers.last().is_none_or(|u| u.origin != origin) {
                uppers.push(Upper {
                    origin,
                    lowers: Vec::new(),
                });
            }
            let u = uppers.last_mut().expect("pushed above");
            if u.lowers.last().is_none_or(|l| l.slot != lower) {
                u.lowers.push(Lower {
                    slot: lower,
                    leaves: Vec::new(),
                });
            }
            let l = u.lowers.last_mut().expect("pushed above");
            if l.leaves.last().is_none_or(|f| f.slot != leaf) {
                l.leaves.push(Leaf {
                    slot: leaf,
                    mask: [0; LEAF_WORDS],
                    voxels: Vec::new(),
                });
            }
            let f = l.leaves.last_mut().expect("pushed above");
            f.mask[(bit / 64) as usize] |= 1 << (bit % 64);
            f.voxels.push(i);
        }
        Ok(Tree { uppers })
    }

    fn leaves(&self) -> impl Iterator<Item = &Leaf> {
        self.uppers
            .iter()
            .flat_map(|u| u.lowers.iter().flat_map(|l| l.leaves.iter()))
    }
}

/// A mask of `N` words with the bits `slots` set.
fn mask_of<const N: usize>(slots: impl Iterator<Item = u32>) -> [u64; N] {
    let mut m = [0u64; N];
    for s in slots {
        m[(s / 64) as usize] |= 1 << (s % 64);
    }
    m
}

fn put_topology<T: Voxel>(out: &mut Vec<u8>, tree: &Tree) {
    put_i32(out, 1); // buffer count
    T::ZERO.put(out); // background
    put_u32(out, 0); // tiles
    put_u32(out, tree.uppers.len() as u32);
    for u in &tree.uppers {
        for v in u.origin {
            put_i32(out, v);
        }
        put_mask(
            out,
            &mask_of::<UPPER_WORDS>(u.lowers.iter().map(|l| l.slot)),
        );
        put_mask(out, &[0; UPPER_WORDS]); // no active tiles
        out.push(NO_MASK_OR_INACTIVE_VALS); // and so no values
        for l in &u.lowers {
            put_mask(
                out,
                &mask_of::<LOWER_WORDS>(l.leaves.iter().map(|f| f.slot)),
            );
            put_mask(out, &[0; LOWER_WORDS]);
            out.push(NO_MASK_OR_INACTIVE_VALS);
            for f in &l.leaves {
                put_mask(out, &f.mask);
            }
        }
    }
}

fn put_grid_meta(out: &mut Vec<u8>, g: &Grid) {
    let bounds = (!g.coords.is_empty()).then(|| {
        let mut lo = [i32::MAX; 3];
        let mut hi = [i32::MIN; 3];
        for c in g.coords {
            for a in 0..3 {
                lo[a] = lo[a].min(c[a]);
                hi[a] = hi[a].max(c[a]);
            }
        }
        (lo, hi)
    });
    // Entries in name order, as OpenVDB's map keeps them.
    put_u32(out, if bounds.is_some() { 5 } else { 3 });
    put_string_meta(out, "class", g.class.name());
    if let Some((lo, hi)) = bounds {
        put_vec3i_meta(out, "file_bbox_max", hi);
        put_vec3i_meta(out, "file_bbox_min", lo);
    }
    put_string(out, "file_voxel_count");
    put_string(out, "int64");
    put_u32(out, 8);
    put_i64(out, g.coords.len() as i64);
    put_string_meta(out, "name", g.name);
}

fn put_transform(out: &mut Vec<u8>, t: &Transform) {
    let s = t.voxel_size;
    put_string(out, "UniformScaleTranslateMap");
    for v in [
        t.origin,
        [s; 3],
        [s; 3],
        [1.0 / s; 3],
        [1.0 / (s * s); 3],
        [0.5 / s; 3],
    ] {
        for x in v {
            out.extend_from_slice(&x.to_le_bytes());
        }
    }
}

/// A UUID-shaped string (8-4-4-4-12 hex digits) from the FNV-1a of the grids' bytes.
fn uuid(bodies: &[GridBytes], creator: &str) -> String {
    let mut h = [Fnv::default(), Fnv::default()];
    h[1].add(b"iterfx vdb");
    for f in &mut h {
        f.add(creator.as_bytes());
        for b in bodies {
            f.add(b.tree_type.as_bytes());
            f.add(&b.head);
            f.add(&b.buffers);
        }
    }
    let hex = format!("{:016X}{:016X}", h[0].0, h[1].0);
    format!(
        "{}-{}-{}-{}-{}",
        &hex[..8],
        &hex[8..12],
        &hex[12..16],
        &hex[16..20],
        &hex[20..]
    )
}

fn put_mask(out: &mut Vec<u8>, words: &[u64]) {
    for w in words {
        out.extend_from_slice(&w.to_le_bytes());
    }
}

fn put_u32(out: &mut Vec<u8>, v: u32) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn put_i32(out: &mut Vec<u8>, v: i32) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn put_i64(out: &mut Vec<u8>, v: i64) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn put_string(out: &mut Vec<u8>, s: &str) {
    put_u32(out, s.len() as u32);
    out.extend_from_slice(s.as_bytes());
}

fn put_string_meta(out: &mut Vec<u8>, name: &str, value: &str) {
    put_string(out, name);
    put_string(out, "string");
    put_string(out, value);
}

fn put_vec3i_meta(out: &mut Vec<u8>, name: &str, v: [i32; 3]) {
    put_string(out, name);
    put_string(out, "vec3i");
    put_u32(out, 12);
    for x in v {
        put_i32(out, x);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::SplitMix64;
    use std::collections::BTreeMap;

    /// A minimal reader of what [`encode`] writes (and nothing else): it walks the header,
    /// the descriptors with their offsets, metadata, transform, topology and buffers, and
    /// checks every structural invariant on the way.
    struct Cursor<'a> {
        b: &'a [u8],
        at: usize,
    }

    impl<'a> Cursor<'a> {
        fn take(&mut self, n: usize) -> &'a [u8] {
            let s = &self.b[self.at..self.at + n];
            self.at += n;
            s
        }
        fn u8(&mut self) -> u8 {
            self.take(1)[0]
        }
        fn u32(&mut self) -> u32 {
            u32::from_le_bytes(self.take(4).try_into().unwrap())
        }
        fn i32(&mut self) -> i32 {
            i32::from_le_bytes(self.take(4).try_into().unwrap())
        }
        fn i64(&mut self) -> i64 {
            i64::from_le_bytes(self.take(8).try_into().unwrap())
        }
        fn f32(&mut self) -> f32 {
            f32::from_le_bytes(self.take(4).try_into().unwrap())
        }
        fn f64(&mut self) -> f64 {
            f64::from_le_bytes(self.take(8).try_into().unwrap())
        }
        fn string(&mut self) -> String {
            let n = self.u32() as usize;
            String::from_utf8(self.take(n).to_vec()).unwrap()
        }
        fn mask(&mut self, words: usize) -> Vec<u64> {
            (0..words)
                .map(|_| u64::from_le_bytes(self.take(8).try_into().unwrap()))
                .collect()
        }
        fn meta(&mut self) -> Meta {
            let n = self.u32();
            (0..n)
                .map(|_| {
                    let name = self.string();
                    let ty = self.string();
                    let size = self.u32() as usize;
                    (name, (ty, self.take(size).to_vec()))
                })
                .collect()
        }
    }

    fn bits(mask: &[u64]) -> Vec<u32> {
        (0..mask.len() as u32 * 64)
            .filter(|&b| mask[(b / 64) as usize] >> (b % 64) & 1 == 1)
            .collect()
    }

    /// One grid as read back.
    #[derive(Debug)]
    struct ReadGrid {
        name: String,
        tree_type: String,
        meta: Meta,
        /// The six Vec3d of the map.
        map: Vec<[f64; 3]>,
        /// Voxel → its components.
        voxels: BTreeMap<[i32; 3], Vec<f32>>,
        /// Leaves per 16³ node per 32³ node (origins of the 32³ nodes).
        shape: Vec<([i32; 3], Vec<usize>)>,
    }

    /// Metadata as name → (type, value bytes).
    type Meta = BTreeMap<String, (String, Vec<u8>)>;

    /// The UUID, the file metadata and the grids of `bytes`.
    fn read(bytes: &[u8]) -> (String, Meta, Vec<ReadGrid>) {
        let mut c = Cursor { b: bytes, at: 0 };
        assert_eq!(c.i64(), 0x5644_4220);
        assert_eq!(c.u32(), 224);
        assert_eq!((c.u32(), c.u32()), (10, 0));
        assert_eq!(c.u8(), 1);
        let uuid = String::from_utf8(c.take(36).to_vec()).unwrap();
        let file_meta = c.meta();
        let n = c.i32();
        let mut grids = Vec::new();
        for _ in 0..n {
            let name = c.string();
            let tree_type = c.string();
            assert_eq!(c.string(), "");
            let (grid_pos, block_pos, end_pos) = (c.i64(), c.i64(), c.i64());
            assert_eq!(grid_pos as usize, c.at);
            let comps = if tree_type == "Tree_float_5_4_3" {
                1
            } else {
                3
            };
            assert_eq!(c.u32(), COMPRESS_ACTIVE_MASK);
            let meta = c.meta();
            assert_eq!(c.string(), "UniformScaleTranslateMap");
            let map: Vec<[f64; 3]> = (0..6).map(|_| [c.f64(), c.f64(), c.f64()]).collect();
            assert_eq!(c.i32(), 1);
            assert!((0..comps).all(|_| c.f32() == 0.0), "background 0");
            assert_eq!(c.u32(), 0, "no tiles");
            let nroot = c.u32();
            let mut shape = Vec::new();
            let mut leaf_origins = Vec::new();
            for _ in 0..nroot {
                let o = [c.i32(), c.i32(), c.i32()];
                assert!(o.iter().all(|v| v % 4096 == 0), "{o:?}");
                let child = c.mask(UPPER_WORDS);
                assert!(c.mask(UPPER_WORDS).iter().all(|&w| w == 0));
                assert_eq!(c.u8(), 0);
                let mut per_lower = Vec::new();
                for s2 in bits(&child) {
                    let o2 = [
                        o[0] + ((s2 >> 10) & 31) as i32 * 128,
                        o[1] + ((s2 >> 5) & 31) as i32 * 128,
                        o[2] + (s2 & 31) as i32 * 128,
                    ];
                    let child1 = c.mask(LOWER_WORDS);
                    assert!(c.mask(LOWER_WORDS).iter().all(|&w| w == 0));
                    assert_eq!(c.u8(), 0);
                    let leaves = bits(&child1);
                    per_lower.push(leaves.len());
                    for s1 in leaves {
                        let o1 = [
                            o2[0] + ((s1 >> 8) & 15) as i32 * 8,
                            o2[1] + ((s1 >> 4) & 15) as i32 * 8,
                            o2[2] + (s1 & 15) as i32 * 8,
                        ];
                        leaf_origins.push((o1, c.mask(LEAF_WORDS)));
                    }
                }
                shape.push((o, per_lower));
            }
            assert_eq!(block_pos as usize, c.at);
            let mut voxels = BTreeMap::new();
            for (o, topo_mask) in leaf_origins {
                let mask = c.mask(LEAF_WORDS);
                assert_eq!(mask, topo_mask, "buffer mask = topology mask");
                assert_eq!(c.u8(), 0);
                for b in bits(&mask) {
                    let v = [
                        o[0] + (b >> 6) as i32,
                        o[1] + ((b >> 3) & 7) as i32,
                        o[2] + (b & 7) as i32,
                    ];
                    voxels.insert(v, (0..comps).map(|_| c.f32()).collect());
                }
            }
            assert_eq!(end_pos as usize, c.at);
            grids.push(ReadGrid {
                name,
                tree_type,
                meta,
                map,
                voxels,
                shape,
            });
        }
        assert_eq!(c.at, bytes.len(), "nothing after the last grid");
        (uuid, file_meta, grids)
    }

    fn grid<'a>(name: &'a str, coords: &'a [[i32; 3]], values: Values<'a>) -> Grid<'a> {
        Grid {
            name,
            class: GridClass::FogVolume,
            transform: Transform {
                voxel_size: 0.25,
                origin: [1.0, -2.0, 0.125],
            },
            coords,
            values,
        }
    }

    #[test]
    fn masks_and_node_origins_of_a_known_voxel_set() {
        // (0,0,0) and (7,7,7): first and last bit of leaf (0,0,0); (8,0,0): the next leaf
        // along x, slot 1<<8 of the 16³ node; (0,0,128): the next 16³ node along z, slot 1 of
        // the 32³ node at the origin; (-1,0,0): the 32³ node at (-4096,0,0), its last 16³
        // slot along x, that one's last leaf along x, the leaf's last x bit; (4096,5,9) a
        // third root child.
        let coords = [
            [7, 7, 7],
            [0, 0, 0],
            [8, 0, 0],
            [0, 0, 128],
            [-1, 0, 0],
            [4096, 5, 9],
        ];
        let t = Tree::build(&coords).unwrap();
        let origins: Vec<[i32; 3]> = t.uppers.iter().map(|u| u.origin).collect();
        assert_eq!(origins, [[-4096, 0, 0], [0, 0, 0], [4096, 0, 0]]);
        let neg = &t.uppers[0];
        assert_eq!(neg.lowers.len(), 1);
        assert_eq!(neg.lowers[0].slot, 31 << 10);
        assert_eq!(neg.lowers[0].leaves[0].slot, 15 << 8);
        assert_eq!(bits(&neg.lowers[0].leaves[0].mask), [7 << 6]);
        let zero = &t.uppers[1];
        let slots: Vec<u32> = zero.lowers.iter().map(|l| l.slot).collect();
        assert_eq!(slots, [0, 1]);
        let leaves = &zero.lowers[0].leaves;
        assert_eq!(
            leaves.iter().map(|f| f.slot).collect::<Vec<_>>(),
            [0, 1 << 8]
        );
        assert_eq!(bits(&leaves[0].mask), [0, 511]);
        assert_eq!(leaves[0].voxels, [1, 0], "mask-bit order, not input order");
        assert_eq!(bits(&leaves[1].mask), [0]);
        assert_eq!(bits(&zero.lowers[1].leaves[0].mask), [0]);
        let far = &t.uppers[2].lowers[0].leaves[0];
        assert_eq!((t.uppers[2].lowers[0].slot, far.slot), (0, 1));
        assert_eq!(bits(&far.mask), [(5 << 3) | 1]);
        // The mask helper sets the same bits.
        assert_eq!(
            bits(&mask_of::<LOWER_WORDS>([0, 63, 64, 4095].into_iter())),
            [0, 63, 64, 4095]
        );
    }

    #[test]
    fn a_small_grid_pair_reads_back_value_by_value() {
        let coords = [[0, 0, 0], [1, 2, 3], [-9, 130, 5000], [7, -1, -4097]];
        let density = [0.5f32, 1.0, 2.25, 0.0];
        let vel = [
            [1.0f32, 2.0, 3.0],
            [-1.0, 0.5, 0.0],
            [0.0, 0.0, 1e-3],
            [4.0, 5.0, 6.0],
        ];
        let mut v = grid("v", &coords, Values::Vec3(&vel));
        v.class = GridClass::Unknown;
        let grids = [grid("density", &coords, Values::Float(&density)), v];
        let bytes = encode(&grids, "iterfx test").unwrap();
        let (uuid, file_meta, back) = read(&bytes);
        assert_eq!(uuid.len(), 36);
        assert_eq!(uuid.matches('-').count(), 4);
        assert_eq!(
            file_meta["creator"],
            ("string".into(), b"iterfx test".to_vec())
        );
        assert_eq!(back.len(), 2);
        let (d, v) = (&back[0], &back[1]);
        assert_eq!(
            (d.name.as_str(), d.tree_type.as_str()),
            ("density", "Tree_float_5_4_3")
        );
        assert_eq!(
            (v.name.as_str(), v.tree_type.as_str()),
            ("v", "Tree_vec3s_5_4_3")
        );
        assert_eq!(d.meta["class"].1, b"fog volume");
        assert_eq!(v.meta["class"].1, b"unknown");
        assert_eq!(d.meta["name"].1, b"density");
        let count = &d.meta["file_voxel_count"];
        assert_eq!(
            (count.0.as_str(), count.1.as_slice()),
            ("int64", &4i64.to_le_bytes()[..])
        );
        let lo: Vec<u8> = [-9i32, -1, -4097]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let hi: Vec<u8> = [7i32, 130, 5000]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        assert_eq!(d.meta["file_bbox_min"], ("vec3i".into(), lo));
        assert_eq!(d.meta["file_bbox_max"], ("vec3i".into(), hi));
        assert_eq!(
            d.map,
            [
                [1.0, -2.0, 0.125],
                [0.25; 3],
                [0.25; 3],
                [4.0; 3],
                [16.0; 3],
                [2.0; 3]
            ]
        );
        for (i, c) in coords.iter().enumerate() {
            assert_eq!(d.voxels[c], [density[i]], "{c:?}");
            assert_eq!(v.voxels[c], vel[i], "{c:?}");
        }
        assert_eq!(d.voxels.len(), 4);
        // Four voxels in four different 32³ nodes (x, y or z beyond 4095 or below 0) but the
        // first two: three root children.
        assert_eq!(d.shape.len(), 3);
        assert_eq!(
            grids[0].transform.index_to_world([2, -4, 8]),
            [1.5, -3.0, 2.125]
        );
        // The same grids give the same bytes (the UUID is content-derived); other values a
        // different UUID.
        assert_eq!(encode(&grids, "iterfx test").unwrap(), bytes);
        let other = [grid(
            "density",
            &coords,
            Values::Float(&[0.5, 1.0, 2.25, 1.0]),
        )];
        assert_ne!(read(&encode(&other, "iterfx test").unwrap()).0, uuid);
    }

    #[test]
    fn random_sparse_sets_round_trip_and_only_occupied_leaves_are_written() {
        let mut rng = SplitMix64::new(7);
        for case in 0..20 {
            let n = 1 + (rng.next_u64() % 3000) as usize;
            // Clustered around a few centres, some far apart (several root children).
            let mut map = BTreeMap::new();
            let centres: Vec<[i32; 3]> = (0..3)
                .map(|_| std::array::from_fn(|_| (rng.next_u64() % 20000) as i32 - 10000))
                .collect();
            while map.len() < n {
                let c = centres[(rng.next_u64() % 3) as usize];
                let p: [i32; 3] = std::array::from_fn(|a| c[a] + (rng.next_u64() % 64) as i32 - 32);
                map.insert(p, (rng.next_u64() % 1000) as f32 / 7.0);
            }
            let coords: Vec<[i32; 3]> = map.keys().rev().copied().collect();
            let values: Vec<f32> = map.values().rev().copied().collect();
            let bytes = encode(&[grid("density", &coords, Values::Float(&values))], "t").unwrap();
            let (_, _, back) = read(&bytes);
            let got: BTreeMap<[i32; 3], f32> =
                back[0].voxels.iter().map(|(k, v)| (*k, v[0])).collect();
            assert_eq!(got, map, "case {case}");
            let leaves: std::collections::BTreeSet<[i32; 3]> =
                map.keys().map(|c| c.map(|v| v & !7)).collect();
            let written: usize = back[0].shape.iter().flat_map(|s| s.1.iter()).sum();
            assert_eq!(written, leaves.len(), "case {case}");
            // Header, 2 grid-level sizes, then per leaf 64 + 1 bytes of buffer mask and
            // indicator plus 4 per voxel, and 64 bytes of topology mask.
            let roots = back[0].shape.len();
            let lowers: usize = back[0].shape.iter().map(|s| s.1.len()).sum();
            let tree = 4 + 4 + 8 + roots * (12 + 2 * 4096 + 1) + lowers * (2 * 512 + 1);
            let per_leaf = 64 + 64 + 1;
            let meta_end = bytes.len() - 4 * n - per_leaf * leaves.len() - tree;
            assert!(
                meta_end < 600,
                "case {case}: {meta_end} bytes of header and metadata"
            );
        }
    }

    #[test]
    fn an_empty_grid_is_a_valid_file_without_bounds() {
        let bytes = encode(&[grid("density", &[], Values::Float(&[]))], "t").unwrap();
        let (_, _, back) = read(&bytes);
        assert!(back[0].voxels.is_empty() && back[0].shape.is_empty());
        assert!(!back[0].meta.contains_key("file_bbox_min"));
        assert_eq!(back[0].meta["file_voxel_count"].1, 0i64.to_le_bytes());
    }

    #[test]
    fn bad_grids_are_one_line_errors_and_write_no_file() {
        let c = [[0, 0, 0], [1, 0, 0]];
        let f = [1.0f32, 2.0];
        let ok = grid("density", &c, Values::Float(&f));
        let mut bad_size = ok;
        bad_size.transform.voxel_size = 0.0;
        let mut nan_size = ok;
        nan_size.transform.voxel_size = f64::NAN;
        let mut bad_origin = ok;
        bad_origin.transform.origin[1] = f64::INFINITY;
        let cases: Vec<(Vec<Grid>, &str)> = vec![
            (vec![bad_size], "grid density: voxel size must be positive"),
            (
                vec![nan_size],
                "voxel size must be positive and finite, got NaN",
            ),
            (vec![bad_origin], "origin must be finite"),
            (
                vec![grid("d", &[[0, 0, 0], [0, 0, 0]], Values::Float(&f))],
                "grid d: voxel [0, 0, 0] is given twice",
            ),
            (
                vec![grid("d", &c, Values::Float(&[1.0]))],
                "grid d: 1 values for 2 voxels",
            ),
            (
                vec![grid("d", &c, Values::Float(&[1.0, f32::NAN]))],
                "non-finite value at voxel [1, 0, 0]",
            ),
            (
                vec![grid(
                    "v",
                    &c,
                    Values::Vec3(&[[0.0; 3], [0.0, f32::INFINITY, 0.0]]),
                )],
                "grid v: non-finite value at voxel [1, 0, 0]",
            ),
            (vec![ok, ok], "grid density: the name is used twice"),
            (vec![grid("", &c, Values::Float(&f))], "must be non-empty"),
            (vec![grid("a\nb", &c, Values::Float(&f))], "printable"),
        ];
        let dir = tempfile::tempdir().unwrap();
        for (grids, needle) in cases {
            let p = dir.path().join("out.vdb");
            let e = write_vdb(&p, &grids, "t").unwrap_err().to_string();
            assert!(
                e.contains(needle) && e.contains("out.vdb"),
                "{e} (wanted {needle})"
            );
            assert_eq!(e.lines().count(), 1, "{e}");
            assert!(!p.exists(), "{needle}");
        }
        // The voxel cap is checked before any tree is built.
        let e = encode_capped(&[ok], "t", 1).unwrap_err();
        assert_eq!(e, "grid density: 2 active voxels, more than the limit of 1");
        assert!(encode_capped(&[ok], "t", 2).is_ok());
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            0,
            "no temporary file left"
        );
    }
}
