//! Scalar type and deterministic reductions shared by every solver.
//!
//! Results must not depend on the number of threads, so every floating-point sum
//! over a large array goes through [`det_sum`]: fixed-size chunks are summed in
//! parallel, then the partial sums are folded in order.

use rayon::prelude::*;

/// The one floating-point type of the solvers.
pub type Real = f64;

/// Chunk length for deterministic parallel reductions (independent of thread count).
pub const REDUCE_CHUNK: usize = 4096;

/// Sum of `f(i)` for `i in 0..n`, identical for any rayon pool size.
pub fn det_sum<F>(n: usize, f: F) -> Real
where
    F: Fn(usize) -> Real + Sync,
{
    let chunks = n.div_ceil(REDUCE_CHUNK);
    let partials: Vec<Real> = (0..chunks)
        .into_par_iter()
        .map(|c| {
            let lo = c * REDUCE_CHUNK;
            let hi = (lo + REDUCE_CHUNK).min(n);
            let mut s = 0.0;
            for i in lo..hi {
                s += f(i);
            }
            s
        })
        .collect();
    partials.iter().sum()
}

/// Deterministic dot product.
pub fn dot(a: &[Real], b: &[Real]) -> Real {
    debug_assert_eq!(a.len(), b.len());
    det_sum(a.len(), |i| a[i] * b[i])
}

/// A small deterministic random generator (SplitMix64): the same seed gives the same
/// sequence on every machine and thread count, and streams for different keys are independent.
#[derive(Clone, Debug)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator seeded by `seed`.
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }

    /// A generator for item `key` of stream `seed` (e.g. one per particle), so parallel
    /// loops draw the same numbers whatever the schedule.
    pub fn keyed(seed: u64, key: u64) -> Self {
        let mut g = SplitMix64(seed ^ key.wrapping_mul(0xD1B5_4A32_D192_ED03));
        g.next_u64();
        g
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> Real {
        (self.next_u64() >> 11) as Real / (1u64 << 53) as Real
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: Real, hi: Real) -> Real {
        lo + (hi - lo) * self.uniform()
    }

    /// An index in `0..n` (`0` when `n` is 0; the modulo bias is irrelevant for tests).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn det_sum_is_thread_count_independent() {
        let v: Vec<Real> = (0..100_003)
            .map(|i| ((i as Real) * 0.37).sin() * 1e-3)
            .collect();
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let four = rayon::ThreadPoolBuilder::new()
            .num_threads(4)
            .build()
            .unwrap();
        let a = one.install(|| det_sum(v.len(), |i| v[i]));
        let b = four.install(|| det_sum(v.len(), |i| v[i]));
        assert_eq!(a.to_bits(), b.to_bits());
        let naive: Real = v.iter().sum();
        assert!((a - naive).abs() < 1e-12);
    }
}
