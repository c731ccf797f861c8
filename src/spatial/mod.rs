//! Neighbour search for the particle solvers.
//!
//! [`grid::Grid`] answers fixed-radius queries on a uniform grid of cells (the hashing
//! structure of thesis §2.5). [`Neighbours`] stores the result for a whole point set in
//! compressed rows, with a weight per pair, so each solver stage walks flat arrays.
//! [`knn::KdTree`] wraps kiddo's kd-tree behind the same query (k-NN, sparse sets, and the
//! grid-vs-tree comparison of `iterfx-bench upres`).

pub mod grid;
pub mod knn;

pub use grid::Grid;
pub use knn::KdTree;

use crate::math::Real;

/// Neighbour lists of a point set in compressed-row form: the neighbours of point `i` are
/// `index[start[i]..start[i + 1]]`, each with its `weight` (meaning set by the builder).
/// The order within a row is fixed by the builder (increasing index, or the visiting order
/// of a grid over the same points), never by how the work was split between threads.
#[derive(Clone, Debug, Default)]
pub struct Neighbours {
    /// Row offsets, `len() == points + 1`.
    pub start: Vec<usize>,
    /// Neighbour point indices.
    pub index: Vec<u32>,
    /// One weight per neighbour entry.
    pub weight: Vec<Real>,
}

impl Neighbours {
    /// Number of rows (points).
    pub fn len(&self) -> usize {
        self.start.len().saturating_sub(1)
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The `(neighbour, weight)` pairs of row `i`.
    pub fn row(&self, i: usize) -> impl Iterator<Item = (usize, Real)> + '_ {
        let r = self.start[i]..self.start[i + 1];
        self.index[r.clone()]
            .iter()
            .zip(&self.weight[r])
            .map(|(&j, &w)| (j as usize, w))
    }

    /// Number of neighbours of row `i`.
    pub fn count(&self, i: usize) -> usize {
        self.start[i + 1] - self.start[i]
    }

    /// Builds rows from per-row lists (each sorted by index).
    pub fn from_rows(rows: Vec<Vec<(u32, Real)>>) -> Self {
        let mut start = Vec::with_capacity(rows.len() + 1);
        let total: usize = rows.iter().map(Vec::len).sum();
        let mut index = Vec::with_capacity(total);
        let mut weight = Vec::with_capacity(total);
        start.push(0);
        for row in rows {
            for (j, w) in row {
                index.push(j);
                weight.push(w);
            }
            start.push(index.len());
        }
        Neighbours {
            start,
            index,
            weight,
        }
    }
}

/// A per-item value computed on first use, safe to fill from parallel loops: the value is a
/// pure function of the item, so concurrent first uses store identical bits and results do
/// not depend on scheduling. Used where only the items near the surface are ever needed
/// (coarse-particle densities), so work follows the surface, not the whole liquid volume.
#[derive(Debug)]
pub struct Lazy {
    bits: Vec<std::sync::atomic::AtomicU64>,
}

/// Bit pattern marking an empty slot (a NaN no computation produces here).
const EMPTY: u64 = 0x7ff8_dead_beef_0001;

impl Lazy {
    /// `n` empty slots.
    pub fn new(n: usize) -> Self {
        Lazy {
            bits: (0..n)
                .map(|_| std::sync::atomic::AtomicU64::new(EMPTY))
                .collect(),
        }
    }

    /// The value of item `k`, computing it with `f` the first time.
    pub fn get(&self, k: usize, f: impl FnOnce() -> Real) -> Real {
        use std::sync::atomic::Ordering::Relaxed;
        let b = self.bits[k].load(Relaxed);
        if b != EMPTY {
            return Real::from_bits(b);
        }
        let v = f();
        self.bits[k].store(v.to_bits(), Relaxed);
        v
    }
}

impl Clone for Lazy {
    fn clone(&self) -> Self {
        use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
        Lazy {
            bits: self
                .bits
                .iter()
                .map(|b| AtomicU64::new(b.load(Relaxed)))
                .collect(),
        }
    }
}
