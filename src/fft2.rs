//! Real 2-D FFTs on a torus, for convolutions with small symmetric kernels.
//!
//! Rows are transformed real-to-complex (`realfft`), then columns complex
//! (`rustfft`). Spectra are kept in the transposed layout (`wc` rows of `mh`
//! samples, `wc = mw/2 + 1`) because they are only multiplied pointwise and
//! transformed back, so the second transpose is never needed. Images smaller
//! than the torus are placed with a cyclic offset and zero elsewhere; rows that
//! are entirely zero are skipped in the row pass. Every transform is a fixed
//! sequence of operations per row or column, so results do not depend on the
//! number of threads.

use crate::math::Real;
use crate::raster::Plane;
use rayon::prelude::*;
use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};
use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};
use std::sync::Arc;

pub type C64 = Complex<Real>;

/// Rows handled per parallel task (fixed, so the work split is thread-count independent).
const BLOCK: usize = 8;

/// Smallest `m ≥ n` whose prime factors are 2, 3 and 5 (fast mixed-radix sizes).
pub fn good_size(n: usize) -> usize {
    let mut m = n.max(1);
    loop {
        let mut k = m;
        for p in [2, 3, 5] {
            while k.is_multiple_of(p) {
                k /= p;
            }
        }
        if k == 1 {
            return m;
        }
        m += 1;
    }
}

/// Plans for one torus size.
pub struct Fft2 {
    pub mw: usize,
    pub mh: usize,
    pub wc: usize,
    r2c: Arc<dyn RealToComplex<Real>>,
    c2r: Arc<dyn ComplexToReal<Real>>,
    col_fwd: Arc<dyn Fft<Real>>,
    col_inv: Arc<dyn Fft<Real>>,
    /// Reused row-spectrum buffers (avoids page-faulting fresh memory every call).
    pool: std::sync::Mutex<Vec<Vec<C64>>>,
}

impl std::fmt::Debug for Fft2 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Fft2({}x{})", self.mw, self.mh)
    }
}

fn wrap(i: isize, m: usize) -> usize {
    i.rem_euclid(m as isize) as usize
}

impl Fft2 {
    pub fn new(mw: usize, mh: usize) -> Self {
        let mut rp = RealFftPlanner::<Real>::new();
        let mut cp = FftPlanner::<Real>::new();
        Fft2 {
            mw,
            mh,
            wc: mw / 2 + 1,
            r2c: rp.plan_fft_forward(mw),
            c2r: rp.plan_fft_inverse(mw),
            col_fwd: cp.plan_fft_forward(mh),
            col_inv: cp.plan_fft_inverse(mh),
            pool: std::sync::Mutex::new(Vec::new()),
        }
    }

    /// Number of complex samples in a spectrum.
    pub fn spectrum_len(&self) -> usize {
        self.wc * self.mh
    }

    pub fn zero_spectrum(&self) -> Vec<C64> {
        vec![C64::new(0.0, 0.0); self.spectrum_len()]
    }

    /// Spectrum of `src` placed on the torus so that pixel `(x, y)` sits at
    /// `((x − ox) mod mw, (y − oy) mod mh)`; the rest of the torus is zero.
    pub fn forward(&self, src: &Plane, ox: isize, oy: isize, out: &mut [C64]) {
        assert!(src.width <= self.mw && src.height <= self.mh);
        assert_eq!(out.len(), self.spectrum_len());
        let (mw, mh, wc) = (self.mw, self.mh, self.wc);
        // Row pass over the source rows only.
        let mut rows = self
            .pool
            .lock()
            .map(|mut p| p.pop())
            .ok()
            .flatten()
            .unwrap_or_default();
        rows.resize(src.height * wc, C64::new(0.0, 0.0));
        rows.par_chunks_mut(wc * BLOCK)
            .enumerate()
            .for_each(|(b, chunk)| {
                let mut line = vec![0.0; mw];
                let mut scratch = self.r2c.make_scratch_vec();
                for (k, spec) in chunk.chunks_mut(wc).enumerate() {
                    let y = b * BLOCK + k;
                    line.iter_mut().for_each(|v| *v = 0.0);
                    let row = &src.data[y * src.width..(y + 1) * src.width];
                    for (x, &v) in row.iter().enumerate() {
                        line[wrap(x as isize - ox, mw)] = v;
                    }
                    self.r2c
                        .process_with_scratch(&mut line, spec, &mut scratch)
                        .expect("r2c sizes are fixed by the plan");
                }
            });
        // Transpose into `wc` rows of `mh`, then column transforms.
        let height = src.height;
        out.par_chunks_mut(mh * BLOCK)
            .enumerate()
            .for_each(|(b, chunk)| {
                chunk.iter_mut().for_each(|v| *v = C64::new(0.0, 0.0));
                let kx0 = b * BLOCK;
                let nk = chunk.len() / mh;
                for y in 0..height {
                    let ty = wrap(y as isize - oy, mh);
                    let src_row = &rows[y * wc + kx0..y * wc + kx0 + nk];
                    for (k, &v) in src_row.iter().enumerate() {
                        chunk[k * mh + ty] = v;
                    }
                }
                let mut scratch = vec![C64::new(0.0, 0.0); self.col_fwd.get_inplace_scratch_len()];
                self.col_fwd.process_with_scratch(chunk, &mut scratch);
            });
    }

    /// Inverse of [`forward`](Self::forward): fills `out` (any size ≤ the torus) with the
    /// torus samples at `((x − ox) mod mw, (y − oy) mod mh)`, normalised. `spec` is
    /// used as scratch and left in an unspecified state.
    pub fn inverse(&self, spec: &mut [C64], out: &mut Plane, ox: isize, oy: isize) {
        assert!(out.width <= self.mw && out.height <= self.mh);
        assert_eq!(spec.len(), self.spectrum_len());
        let (mw, mh, wc) = (self.mw, self.mh, self.wc);
        spec.par_chunks_mut(mh * BLOCK).for_each(|chunk| {
            let mut scratch = vec![C64::new(0.0, 0.0); self.col_inv.get_inplace_scratch_len()];
            self.col_inv.process_with_scratch(chunk, &mut scratch);
        });
        let scale = 1.0 / (mw * mh) as Real;
        let width = out.width;
        let spec: &[C64] = spec;
        out.data
            .par_chunks_mut(width * BLOCK)
            .enumerate()
            .for_each(|(b, chunk)| {
                let mut line = vec![C64::new(0.0, 0.0); wc];
                let mut real = vec![0.0; mw];
                let mut scratch = self.c2r.make_scratch_vec();
                for (k, orow) in chunk.chunks_mut(width).enumerate() {
                    let y = b * BLOCK + k;
                    let ty = wrap(y as isize - oy, mh);
                    for (kx, v) in line.iter_mut().enumerate() {
                        *v = spec[kx * mh + ty];
                    }
                    line[0].im = 0.0;
                    if mw % 2 == 0 {
                        line[wc - 1].im = 0.0;
                    }
                    self.c2r
                        .process_with_scratch(&mut line, &mut real, &mut scratch)
                        .expect("c2r sizes are fixed by the plan");
                    for (x, o) in orow.iter_mut().enumerate() {
                        *o = real[wrap(x as isize - ox, mw)] * scale;
                    }
                }
            });
    }

    /// Real spectrum of a centred symmetric kernel (its imaginary part vanishes).
    pub fn kernel_spectrum(&self, k: &crate::decompose::kernels::Kernel) -> Vec<Real> {
        let size = k.size();
        let plane = Plane {
            width: size,
            height: size,
            data: k.data.clone(),
        };
        let mut spec = self.zero_spectrum();
        self.forward(&plane, k.radius as isize, k.radius as isize, &mut spec);
        spec.iter().map(|c| c.re).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::decompose::kernels::disk_kernel;
    use crate::math::SplitMix64;

    #[test]
    fn good_sizes() {
        assert_eq!(good_size(512), 512);
        assert_eq!(good_size(519), 540);
        assert_eq!(good_size(7), 8);
        assert_eq!(good_size(1), 1);
    }

    #[test]
    fn round_trip_with_offsets() {
        let mut rng = SplitMix64::new(7);
        let p = Plane {
            width: 13,
            height: 9,
            data: (0..13 * 9).map(|_| rng.uniform()).collect(),
        };
        let f = Fft2::new(20, 15);
        let mut spec = f.zero_spectrum();
        f.forward(&p, -3, 4, &mut spec);
        let mut back = Plane::zeros(13, 9);
        f.inverse(&mut spec, &mut back, -3, 4);
        for (a, b) in p.data.iter().zip(&back.data) {
            assert!((a - b).abs() < 1e-14);
        }
    }

    #[test]
    fn fft_convolution_matches_direct_linear_convolution() {
        let mut rng = SplitMix64::new(11);
        let (w, h) = (17, 12);
        let img = Plane {
            width: w,
            height: h,
            data: (0..w * h).map(|_| rng.uniform()).collect(),
        };
        let k = disk_kernel(2.6);
        let r = k.radius;
        let f = Fft2::new(good_size(w + r), good_size(h + r));
        let ks = f.kernel_spectrum(&k);
        let mut spec = f.zero_spectrum();
        f.forward(&img, 0, 0, &mut spec);
        for (c, &kv) in spec.iter_mut().zip(&ks) {
            *c *= kv;
        }
        let mut out = Plane::zeros(w, h);
        f.inverse(&mut spec, &mut out, 0, 0);
        for y in 0..h as isize {
            for x in 0..w as isize {
                let mut acc = 0.0;
                for dy in -(r as isize)..=r as isize {
                    for dx in -(r as isize)..=r as isize {
                        let (sx, sy) = (x - dx, y - dy);
                        if sx >= 0 && sy >= 0 && sx < w as isize && sy < h as isize {
                            acc += k.tap(dx, dy) * img.at(sx as usize, sy as usize);
                        }
                    }
                }
                assert!((acc - out.at(x as usize, y as usize)).abs() < 1e-13);
            }
        }
    }
}

/// Row-spectrum buffers reused by [`Fft2::apply_operator`].
#[derive(Default)]
pub struct OperatorWork {
    rows: Vec<Vec<C64>>,
}

/// A raw pointer that tasks use to write disjoint column stripes of a row-major buffer.
#[derive(Clone, Copy)]
struct StripePtr(*mut C64);
unsafe impl Send for StripePtr {}
unsafe impl Sync for StripePtr {}

impl Fft2 {
    /// `out_i = F⁻¹( b_i + Σ_j M_ij · F(x_j) )` for `D` images at once, with the
    /// real `D × D` matrix `M` given per frequency (`m[k·D² + i·D + j]`, `k` in
    /// spectrum order) and `b_i` spectra (or none). The column transforms, the
    /// per-frequency mixing and the inverse column transforms run block by block
    /// while the block is in cache; spectra never go to memory in full.
    pub fn apply_operator(
        &self,
        x: &[&Plane],
        m: &[Real],
        b: Option<&[Vec<C64>]>,
        out: &mut [Plane],
        work: &mut OperatorWork,
    ) {
        let d = x.len();
        let (mw, mh, wc) = (self.mw, self.mh, self.wc);
        let h_in = x[0].height;
        let h_out = out[0].height;
        let h_rows = h_in.max(h_out);
        assert_eq!(m.len(), self.spectrum_len() * d * d);
        work.rows.resize_with(d, Vec::new);
        // Row pass: real-to-complex on the input rows; rows beyond the input are zero.
        for (j, xj) in x.iter().enumerate() {
            let rows = &mut work.rows[j];
            rows.resize(h_rows * wc, C64::new(0.0, 0.0));
            rows.par_chunks_mut(wc * BLOCK)
                .enumerate()
                .for_each(|(bi, chunk)| {
                    let mut line = vec![0.0; mw];
                    let mut scratch = self.r2c.make_scratch_vec();
                    for (k, spec) in chunk.chunks_mut(wc).enumerate() {
                        let y = bi * BLOCK + k;
                        if y >= xj.height {
                            spec.iter_mut().for_each(|v| *v = C64::new(0.0, 0.0));
                            continue;
                        }
                        line[..xj.width]
                            .copy_from_slice(&xj.data[y * xj.width..(y + 1) * xj.width]);
                        line[xj.width..].iter_mut().for_each(|v| *v = 0.0);
                        self.r2c
                            .process_with_scratch(&mut line, spec, &mut scratch)
                            .expect("fixed plan sizes");
                    }
                });
        }
        // Column blocks: gather, forward FFT, mix, inverse FFT, scatter back in place.
        let ptrs: Vec<StripePtr> = work
            .rows
            .iter_mut()
            .map(|r| StripePtr(r.as_mut_ptr()))
            .collect();
        let blocks = wc.div_ceil(BLOCK);
        (0..blocks).into_par_iter().for_each(|bi| {
            let kx0 = bi * BLOCK;
            let nk = BLOCK.min(wc - kx0);
            let mut cols: Vec<Vec<C64>> =
                (0..d).map(|_| vec![C64::new(0.0, 0.0); nk * mh]).collect();
            let mut mixed: Vec<Vec<C64>> =
                (0..d).map(|_| vec![C64::new(0.0, 0.0); nk * mh]).collect();
            let mut scratch = vec![
                C64::new(0.0, 0.0);
                self.col_fwd
                    .get_inplace_scratch_len()
                    .max(self.col_inv.get_inplace_scratch_len())
            ];
            for j in 0..d {
                let p = ptrs[j].0;
                for y in 0..h_in {
                    for k in 0..nk {
                        // SAFETY: this task alone touches columns kx0..kx0+nk of every row.
                        cols[j][k * mh + y] = unsafe { *p.add(y * wc + kx0 + k) };
                    }
                }
                self.col_fwd
                    .process_with_scratch(&mut cols[j], &mut scratch);
            }
            for k in 0..nk {
                for ty in 0..mh {
                    let s = (kx0 + k) * mh + ty;
                    let mk = &m[s * d * d..(s + 1) * d * d];
                    for i in 0..d {
                        let mut acc = match b {
                            Some(b) => b[i][s],
                            None => C64::new(0.0, 0.0),
                        };
                        for j in 0..d {
                            acc += cols[j][k * mh + ty] * mk[i * d + j];
                        }
                        mixed[i][k * mh + ty] = acc;
                    }
                }
            }
            for i in 0..d {
                self.col_inv
                    .process_with_scratch(&mut mixed[i], &mut scratch);
                let p = ptrs[i].0;
                for y in 0..h_out {
                    for k in 0..nk {
                        // SAFETY: as above; inputs of this stripe were read before.
                        unsafe { *p.add(y * wc + kx0 + k) = mixed[i][k * mh + y] };
                    }
                }
            }
        });
        // Row pass back: complex-to-real on the output rows.
        let scale = 1.0 / (mw * mh) as Real;
        for (i, oi) in out.iter_mut().enumerate() {
            let rows = &work.rows[i];
            let width = oi.width;
            oi.data
                .par_chunks_mut(width * BLOCK)
                .enumerate()
                .for_each(|(bi, chunk)| {
                    let mut line = vec![C64::new(0.0, 0.0); wc];
                    let mut real = vec![0.0; mw];
                    let mut scratch = self.c2r.make_scratch_vec();
                    for (k, orow) in chunk.chunks_mut(width).enumerate() {
                        let y = bi * BLOCK + k;
                        line.copy_from_slice(&rows[y * wc..(y + 1) * wc]);
                        line[0].im = 0.0;
                        if mw % 2 == 0 {
                            line[wc - 1].im = 0.0;
                        }
                        self.c2r
                            .process_with_scratch(&mut line, &mut real, &mut scratch)
                            .expect("fixed plan sizes");
                        for (o, r) in orow.iter_mut().zip(&real) {
                            *o = r * scale;
                        }
                    }
                });
        }
    }
}
