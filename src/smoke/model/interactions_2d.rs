//! Interaction coefficients and their reuse, thesis §3.5.4 with Table 3.2: for a basis
//! pair (i, j) the Gram entry (BᵀB)_ij = ⟨b_i, b_j⟩ (§3.5.1), the transport coefficient
//! t_ij = ∫_{S_i} b_j / |S_i| (Eq. 3.21) and the 2D rotation coefficient
//! r_ij = ∫_{S_i} (x − c_i) × b_j / ‖x − c_i‖² / |S_i| (Eq. 3.24 with the scalar 2D cross
//! product; unused by the 2D dynamics, which ignore rotation as the thesis does).
//!
//! A pair is normalised by m = gcd of all frequency components (= min(k) for power-of-two
//! layers), so its frequencies become k/m and its offset m (c_j − c_i), and looked up in a
//! dictionary keyed by (k_i/m, k_j/m, offset); misses are computed by quadrature and
//! inserted. The value is scaled back by m^α with α = 0 for BᵀB, 1 for t (Table 3.2, 2D)
//! and 2 for the 2D r (derived the same way from Eq. 3.15; Table 3.2 gives only the 3D
//! value 5/2). [`Interactions`] is the per-basis cache: every overlapping pair of a
//! lattice, looked up once. The dictionary saves to and loads from the versioned, checksummed
//! format of [`crate::smoke::model::dictionary_file`] (`iterfx smoke --dictionary FILE`).

use crate::math::Real;
use crate::smoke::basis::tabulated::{gauss_legendre, Placed2, Template2, TemplateError};
use crate::smoke::model::dictionary_file::{self, FileError, Params, Value};
use crate::smoke::model::lattice_2d::Lattice;
use rayon::prelude::*;
use std::collections::{BTreeMap, BTreeSet};
use std::io::{Read, Write};

/// Offsets are keyed in units of 2^−OFFSET_BITS (lattice offsets are dyadic, so exact).
pub const OFFSET_BITS: i32 = 32;
/// Gauss–Legendre points per cell and axis for t and r.
const GAUSS: usize = 6;
/// Bump when the templates or the quadrature change the stored values (file parameter).
pub const REVISION: u64 = 1;
/// Largest entry count accepted on load.
const MAX_ENTRIES: u64 = 1 << 26;

/// Dictionary key: normalised frequencies of the pair and the normalised offset.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Key {
    pub ki: [u32; 2],
    pub kj: [u32; 2],
    /// m (c_j − c_i) in units of 2^−OFFSET_BITS.
    pub offset: [i64; 2],
}

/// The interaction coefficients of one pair (at the pair's own scale once rescaled).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Coeffs {
    /// (BᵀB)_ij.
    pub gram: Real,
    /// t_ij (Eq. 3.21).
    pub t: [Real; 2],
    /// r_ij, 2D scalar form of Eq. 3.24.
    pub r: Real,
}

/// Table 3.2 exponents (2D).
pub const ALPHA_GRAM: i32 = 0;
pub const ALPHA_T: i32 = 1;
pub const ALPHA_R: i32 = 2;

impl Coeffs {
    /// Rescale normalised coefficients to a pair at scale m (Table 3.2).
    pub fn rescaled(self, m: Real) -> Coeffs {
        Coeffs {
            gram: self.gram * m.powi(ALPHA_GRAM),
            t: self.t.map(|v| v * m.powi(ALPHA_T)),
            r: self.r * m.powi(ALPHA_R),
        }
    }
}

/// Problems of the dictionary.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DictionaryError {
    #[error("offset {0:?} is not a multiple of 2^-{OFFSET_BITS} (not a lattice offset)")]
    NotDyadic([Real; 2]),
    #[error("bad frequency {0:?}")]
    BadFrequency([u32; 2]),
    #[error(transparent)]
    File(#[from] FileError),
    #[error("dictionary was built with {file} template cells, this run uses {run}")]
    CellsMismatch { file: usize, run: usize },
    #[error(transparent)]
    Template(#[from] TemplateError),
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

fn gcd(a: u32, b: u32) -> u32 {
    crate::smoke::basis::analytic::gcd(a, b)
}

/// Normalise a pair: (key, m) for frequencies k_i, k_j and offset c_j − c_i.
pub fn normalise(
    ki: [u32; 2],
    kj: [u32; 2],
    offset: [Real; 2],
) -> Result<(Key, u32), DictionaryError> {
    for k in [ki, kj] {
        if k[0] == 0 || k[1] == 0 {
            return Err(DictionaryError::BadFrequency(k));
        }
    }
    let m = gcd(gcd(ki[0], ki[1]), gcd(kj[0], kj[1]));
    let q = (2.0 as Real).powi(OFFSET_BITS);
    let mut off = [0i64; 2];
    for a in 0..2 {
        let v = offset[a] * m as Real * q;
        let r = v.round();
        if !r.is_finite() || r.abs() >= 9e15 || (v - r).abs() > 1e-3 {
            return Err(DictionaryError::NotDyadic(offset));
        }
        off[a] = r as i64;
    }
    let key = Key {
        ki: ki.map(|v| v / m),
        kj: kj.map(|v| v / m),
        offset: off,
    };
    Ok((key, m))
}

/// The dictionary of normalised interaction coefficients, with its own templates.
#[derive(Clone, Debug)]
pub struct Dictionary {
    cells: usize,
    entries: BTreeMap<Key, Coeffs>,
    templates: BTreeMap<[u32; 2], Template2>,
    /// Lookups answered from the dictionary / computed.
    pub hits: usize,
    pub misses: usize,
}

/// Quadrature over the intersection of two placed supports (optionally clipped to a box),
/// with break lines of both template grids and of `extra` points, of `f(x)`.
pub fn integrate_pair<const N: usize>(
    a: &Placed2,
    b: &Placed2,
    extra: [Real; 2],
    f: impl Fn([Real; 2]) -> [Real; N],
) -> [Real; N] {
    let mut breaks: [Vec<Real>; 2] = [Vec::new(), Vec::new()];
    for axis in 0..2 {
        let (alo, ahi) = a.support(axis);
        let (blo, bhi) = b.support(axis);
        let (lo, hi) = (alo.max(blo), ahi.min(bhi));
        if hi <= lo {
            return [0.0; N];
        }
        let tol = 1e-12 * (ahi - alo).max(bhi - blo);
        let mut v = vec![lo, hi, extra[axis]];
        for p in [a, b] {
            let (plo, phi) = p.support(axis);
            let n = p.template.cells();
            v.extend((0..=n).map(|i| plo + (phi - plo) * i as Real / n as Real));
        }
        v.retain(|&x| x >= lo && x <= hi);
        v.sort_by(Real::total_cmp);
        v.dedup_by(|x, y| (*x - *y).abs() <= tol);
        breaks[axis] = v;
    }
    let g = gauss_legendre(GAUSS);
    let mut sum = [0.0; N];
    for wy in breaks[1].windows(2) {
        let (my, ry) = (0.5 * (wy[0] + wy[1]), 0.5 * (wy[1] - wy[0]));
        for wx in breaks[0].windows(2) {
            let (mx, rx) = (0.5 * (wx[0] + wx[1]), 0.5 * (wx[1] - wx[0]));
            let mut cell = [0.0; N];
            for (gy, wgy) in &g {
                for (gx, wgx) in &g {
                    let v = f([mx + rx * gx, my + ry * gy]);
                    for n in 0..N {
                        cell[n] += wgx * wgy * v[n];
                    }
                }
            }
            for n in 0..N {
                sum[n] += cell[n] * rx * ry;
            }
        }
    }
    sum
}

/// The coefficients of two placed bases by direct quadrature (i at `a`, j at `b`): one
/// pass over the sub-rectangles of both grids inside S_i ∩ S_j (b_j vanishes elsewhere).
pub fn direct(a: &Placed2, b: &Placed2) -> Coeffs {
    let c = a.centre;
    let area = {
        let (x0, x1) = a.support(0);
        let (y0, y1) = a.support(1);
        (x1 - x0) * (y1 - y0)
    };
    let [gram, tx, ty, r] = integrate_pair(a, b, c, |x| {
        let u = a.velocity(x);
        let v = b.velocity(x);
        let d = [x[0] - c[0], x[1] - c[1]];
        let rr = d[0] * d[0] + d[1] * d[1];
        let cross = if rr > 0.0 {
            (d[0] * v[1] - d[1] * v[0]) / rr
        } else {
            0.0
        };
        [u[0] * v[0] + u[1] * v[1], v[0], v[1], cross]
    });
    Coeffs {
        gram,
        t: [tx / area, ty / area],
        r: r / area,
    }
}

impl Dictionary {
    /// An empty dictionary for templates tabulated with `cells` cells.
    pub fn new(cells: usize) -> Dictionary {
        Dictionary {
            cells,
            entries: BTreeMap::new(),
            templates: BTreeMap::new(),
            hits: 0,
            misses: 0,
        }
    }
    pub fn cells(&self) -> usize {
        self.cells
    }
    pub fn len(&self) -> usize {
        self.entries.len()
    }
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }
    pub fn entries(&self) -> impl Iterator<Item = (&Key, &Coeffs)> {
        self.entries.iter()
    }

    fn ensure_template(&mut self, k: [u32; 2]) -> Result<(), DictionaryError> {
        let (kh, _) = crate::smoke::basis::analytic::split_frequency(k)
            .ok_or(DictionaryError::BadFrequency(k))?;
        if !self.templates.contains_key(&kh) {
            self.templates
                .insert(kh, Template2::derive(kh, self.cells)?);
        }
        Ok(())
    }

    fn placed(&self, k: [u32; 2], centre: [Real; 2]) -> Placed2<'_> {
        let (kh, m) = crate::smoke::basis::analytic::split_frequency(k).expect("checked frequency");
        Placed2::new(&self.templates[&kh], m as Real, centre)
    }

    /// Compute the normalised coefficients of a key (no insertion).
    fn compute(&self, key: &Key) -> Coeffs {
        let q = (2.0 as Real).powi(-OFFSET_BITS);
        let d = [key.offset[0] as Real * q, key.offset[1] as Real * q];
        let a = self.placed(key.ki, [0.0, 0.0]);
        let b = self.placed(key.kj, d);
        direct(&a, &b)
    }

    /// Compute every missing key (in parallel; the values do not depend on the order).
    pub fn fill(&mut self, keys: &BTreeSet<Key>) -> Result<(), DictionaryError> {
        let missing: Vec<Key> = keys
            .iter()
            .filter(|k| !self.entries.contains_key(k))
            .copied()
            .collect();
        for k in &missing {
            self.ensure_template(k.ki)?;
            self.ensure_template(k.kj)?;
        }
        let this = &*self;
        let values: Vec<Coeffs> = missing.par_iter().map(|k| this.compute(k)).collect();
        self.misses += missing.len();
        self.hits += keys.len() - missing.len();
        self.entries.extend(missing.into_iter().zip(values));
        Ok(())
    }

    /// Coefficients of a pair (k_i at c_i, k_j at c_j), computing them if needed.
    pub fn get(
        &mut self,
        ki: [u32; 2],
        ci: [Real; 2],
        kj: [u32; 2],
        cj: [Real; 2],
    ) -> Result<Coeffs, DictionaryError> {
        let (key, m) = normalise(ki, kj, [cj[0] - ci[0], cj[1] - ci[1]])?;
        if let Some(c) = self.entries.get(&key) {
            self.hits += 1;
            return Ok(c.rescaled(m as Real));
        }
        self.fill(&BTreeSet::from([key]))?;
        Ok(self.entries[&key].rescaled(m as Real))
    }

    /// What the stored values depend on besides their keys (see [`crate::smoke::model::dictionary_file`]).
    pub fn file_params(cells: usize) -> Params {
        vec![
            ("revision", Value::Int(REVISION)),
            ("cells", Value::Int(cells as u64)),
            ("gauss_points", Value::Int(GAUSS as u64)),
            ("offset_bits", Value::Int(OFFSET_BITS as u64)),
        ]
    }

    /// Write the dictionary in the format of [`crate::smoke::model::dictionary_file`] (dimension 2); the payload
    /// is the entry count (u64) and per entry, in key order, k_i, k_j (4 × u32), the offset
    /// (2 × i64) and (BᵀB, t_x, t_y, r) (4 × f64): 64 bytes.
    pub fn save(&self, w: &mut impl Write) -> Result<(), DictionaryError> {
        let mut buf = Vec::with_capacity(8 + self.entries.len() * 64);
        buf.extend_from_slice(&(self.entries.len() as u64).to_le_bytes());
        for (k, c) in &self.entries {
            for v in k.ki.iter().chain(&k.kj) {
                buf.extend_from_slice(&v.to_le_bytes());
            }
            for v in k.offset {
                buf.extend_from_slice(&v.to_le_bytes());
            }
            for v in [c.gram, c.t[0], c.t[1], c.r] {
                buf.extend_from_slice(&v.to_le_bytes());
            }
        }
        dictionary_file::write(w, 2, &Self::file_params(self.cells), &buf)?;
        Ok(())
    }

    /// Read a dictionary written by [`Dictionary::save`] for templates of `cells` cells; a
    /// file of other parameters, a truncated or corrupt one is an error, never a panic.
    pub fn load(r: &mut impl Read, cells: usize) -> Result<Dictionary, DictionaryError> {
        let p = dictionary_file::read(r, 2, &Self::file_params(cells))?;
        let bad = |m: String| DictionaryError::File(FileError::Corrupt(m));
        if p.len() < 8 {
            return Err(bad("no entry count".into()));
        }
        let n = dictionary_file::u64_at(&p, 0);
        if n > MAX_ENTRIES || (p.len() as u64 - 8) != n * 64 {
            return Err(bad(format!("{n} entries in {} payload bytes", p.len())));
        }
        let mut d = Dictionary::new(cells);
        for (e, rec) in p[8..].chunks_exact(64).enumerate() {
            let u = |o: usize| u32::from_le_bytes([rec[o], rec[o + 1], rec[o + 2], rec[o + 3]]);
            let key = Key {
                ki: [u(0), u(4)],
                kj: [u(8), u(12)],
                offset: [
                    dictionary_file::u64_at(rec, 16) as i64,
                    dictionary_file::u64_at(rec, 24) as i64,
                ],
            };
            if key.ki.contains(&0) || key.kj.contains(&0) {
                return Err(bad(format!("entry {e}: zero frequency")));
            }
            let f = |o: usize| f64::from_bits(dictionary_file::u64_at(rec, o));
            let c = Coeffs {
                gram: f(32),
                t: [f(40), f(48)],
                r: f(56),
            };
            if ![c.gram, c.t[0], c.t[1], c.r].iter().all(|v| v.is_finite()) {
                return Err(bad(format!("entry {e}: non-finite value")));
            }
            if d.entries.insert(key, c).is_some() {
                return Err(bad(format!("entry {e}: duplicate key")));
            }
        }
        Ok(d)
    }
}

/// One cached interaction of basis i with basis j.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Entry {
    pub j: usize,
    /// Coefficients rescaled to the pair; `gram` is exactly 0 for the structurally
    /// orthogonal same-layer pairs of one colour group (j ≠ i).
    pub c: Coeffs,
}

/// Per-basis cache of all interactions of a lattice (§3.5.4).
#[derive(Clone, Debug)]
pub struct Interactions {
    /// Row i: every basis overlapping b_i (all layers, i included), sorted by j.
    pub rows: Vec<Vec<Entry>>,
    /// Position of the diagonal entry in each row.
    pub diag: Vec<usize>,
}

impl Interactions {
    /// Look up (computing missing keys) every overlapping pair of the lattice.
    pub fn build(
        lattice: &Lattice,
        dict: &mut Dictionary,
    ) -> Result<Interactions, DictionaryError> {
        if dict.cells() != lattice.spec().cells {
            return Err(DictionaryError::CellsMismatch {
                file: dict.cells(),
                run: lattice.spec().cells,
            });
        }
        let n = lattice.len();
        let neigh: Vec<Vec<(usize, Key, u32)>> = (0..n)
            .into_par_iter()
            .map(|i| {
                let (li, _) = lattice.locate(i);
                let ki = lattice.layers()[li].k;
                let ci = lattice.centre(i);
                lattice
                    .overlapping(i)
                    .into_iter()
                    .map(|j| {
                        let (lj, _) = lattice.locate(j);
                        let cj = lattice.centre(j);
                        let kj = lattice.layers()[lj].k;
                        normalise(ki, kj, [cj[0] - ci[0], cj[1] - ci[1]]).map(|(k, m)| (j, k, m))
                    })
                    .collect::<Result<Vec<_>, _>>()
            })
            .collect::<Result<Vec<_>, _>>()?;
        let keys: BTreeSet<Key> = neigh.iter().flatten().map(|(_, k, _)| *k).collect();
        dict.fill(&keys)?;
        let tiling = lattice.tiling();
        let d = &*dict;
        let rows: Vec<Vec<Entry>> = neigh
            .par_iter()
            .enumerate()
            .map(|(i, row)| {
                let (li, ii) = lattice.locate(i);
                row.iter()
                    .map(|&(j, key, m)| {
                        let mut c = d.entries[&key].rescaled(m as Real);
                        let (lj, ij) = lattice.locate(j);
                        if j != i && li == lj && tiling.colour(ii) == tiling.colour(ij) {
                            c.gram = 0.0;
                        }
                        Entry { j, c }
                    })
                    .collect()
            })
            .collect();
        let diag = rows
            .iter()
            .enumerate()
            .map(|(i, r)| r.iter().position(|e| e.j == i).unwrap_or(0))
            .collect();
        Ok(Interactions { rows, diag })
    }

    /// (BᵀB)_ii.
    pub fn gram_diag(&self, i: usize) -> Real {
        self.rows[i][self.diag[i]].c.gram
    }
    /// The cached coefficients of (i, j), if they overlap.
    pub fn get(&self, i: usize, j: usize) -> Option<&Coeffs> {
        let r = &self.rows[i];
        r.binary_search_by_key(&j, |e| e.j).ok().map(|p| &r[p].c)
    }
}

/// Shared test fixture: a two-layer φ = 1/4 lattice on [0, 2] × [0, 1.5] (15 + 96 bases)
/// with 16-cell templates, its dictionary and its interactions, built once per process.
#[cfg(test)]
pub(crate) fn fixture() -> &'static (Lattice, Dictionary, Interactions) {
    use crate::smoke::model::lattice_2d::LatticeSpec;
    static F: std::sync::OnceLock<(Lattice, Dictionary, Interactions)> = std::sync::OnceLock::new();
    F.get_or_init(|| {
        let lat = Lattice::new(LatticeSpec {
            lo: [0.0, 0.0],
            hi: [2.0, 1.5],
            levels: 2,
            cells: 16,
            ..LatticeSpec::default()
        })
        .expect("fixture lattice");
        let mut dict = Dictionary::new(16);
        let inter = Interactions::build(&lat, &mut dict).expect("fixture interactions");
        (lat, dict, inter)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smoke_dictionary_matches_direct_quadrature_and_round_trips() {
        let (lat, dict, inter) = fixture();
        let mut dict = dict.clone();
        let pairs = inter.rows.iter().map(Vec::len).sum::<usize>();
        eprintln!(
            "bases {} pairs {} dictionary keys {} (misses {})",
            lat.len(),
            pairs,
            dict.len(),
            dict.misses
        );
        assert!(
            dict.len() < pairs / 4,
            "the dictionary must reuse coefficients"
        );
        // Direct quadrature at the pair's own scale vs dictionary × m^α (Table 3.2).
        let mut worst = [0.0 as Real; 4];
        let mut checked = 0;
        let mut worst_zero: Real = 0.0;
        for i in (0..lat.len()).step_by(7) {
            let (li, _) = lat.locate(i);
            let la = &lat.layers()[li];
            let a = Placed2::new(
                &lat.templates()[la.template],
                la.scale as Real,
                lat.centre(i),
            );
            for e in inter.rows[i].iter().step_by(5) {
                let (lj, _) = lat.locate(e.j);
                let lb = &lat.layers()[lj];
                let b = Placed2::new(
                    &lat.templates()[lb.template],
                    lb.scale as Real,
                    lat.centre(e.j),
                );
                let dc = direct(&a, &b);
                let got = e.c;
                let structural = e.j != i && li == lj && got.gram == 0.0;
                let pairs = [
                    (if structural { 0.0 } else { dc.gram }, got.gram, 1.0),
                    (dc.t[0], got.t[0], la.k[0] as Real),
                    (dc.t[1], got.t[1], la.k[0] as Real),
                    (dc.r, got.r, (la.k[0] * la.k[0]) as Real),
                ];
                for (n, (want, have, scale)) in pairs.iter().enumerate() {
                    worst[n] = worst[n].max((want - have).abs() / scale);
                }
                if structural {
                    // Orthogonal by construction; 16-cell tabulation leaves ~1e-7.
                    worst_zero = worst_zero.max(dc.gram.abs());
                }
                checked += 1;
            }
        }
        eprintln!("checked {checked} pairs, max |dict − direct| (gram, tx, ty, r) = {worst:?}");
        eprintln!("largest quadrature value of a structural zero: {worst_zero:.2e}");
        assert!(worst.iter().all(|w| *w < 1e-12), "{worst:?}");
        assert!(worst_zero < 1e-5);
        // Scaling of Table 3.2 in isolation: pair (2,2)-(2,2) from the (1,1) entry.
        let c1 = dict.get([1, 1], [0.0, 0.0], [1, 1], [0.25, 0.25]).unwrap();
        let c2 = dict
            .get([2, 2], [3.0, 1.0], [2, 2], [3.125, 1.125])
            .unwrap();
        assert_eq!(c2.gram, c1.gram);
        assert_eq!(c2.t, [2.0 * c1.t[0], 2.0 * c1.t[1]]);
        // Save and reload.
        let mut bytes = Vec::new();
        dict.save(&mut bytes).unwrap();
        let back = Dictionary::load(&mut bytes.as_slice(), 16).unwrap();
        assert_eq!(back.len(), dict.len());
        assert!(back.entries().zip(dict.entries()).all(|(a, b)| a == b));
        let mut d2 = back;
        let inter2 = Interactions::build(lat, &mut d2).unwrap();
        assert_eq!(d2.misses, 0, "a reloaded dictionary answers every lookup");
        assert!(inter2.rows == inter.rows);
        // Broken inputs are errors, not panics.
        assert!(Dictionary::load(&mut &bytes[..30], 16).is_err());
        assert!(Dictionary::load(&mut &bytes[..], 64).is_err());
        assert!(Dictionary::load(&mut &b"garbage-garbage-garbage-"[..], 16).is_err());
        assert!(normalise([1, 1], [1, 1], [0.1, 0.0]).is_err());
    }
}
