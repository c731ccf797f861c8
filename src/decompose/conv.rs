//! Direct (spatial) evaluation of the image convolutions of §4.3.2 / §4.4.3.
//!
//! `out(p) += s · Σ_q k(q) · src(p − q)` over a rectangular output domain, with the
//! source zero outside its extent. Rows are independent, each a fixed sequence of
//! contiguous multiply-adds, so the result is identical for any thread count.

use super::kernels::Kernel;
use crate::math::Real;
use crate::raster::Plane;
use rayon::prelude::*;

/// Accumulate `scale · (k ∗ src)` into `out`.
///
/// `src` pixel `(i, j)` sits at domain coordinate `(i − sx, j − sy)`; `out` covers
/// domain `[0, out.width) × [0, out.height)`. Source samples outside `src` are zero.
pub fn conv_accumulate(
    src: &Plane,
    sx: usize,
    sy: usize,
    k: &Kernel,
    scale: Real,
    out: &mut Plane,
) {
    let r = k.radius as isize;
    let (sw, sh) = (src.width as isize, src.height as isize);
    let ow = out.width;
    let size = k.size();
    out.data
        .par_chunks_mut(ow)
        .enumerate()
        .for_each(|(y, orow)| {
            let y = y as isize;
            for dy in -r..=r {
                // Source row for this kernel row: domain y − dy → src row y − dy + sy.
                let syy = y - dy + sy as isize;
                if syy < 0 || syy >= sh {
                    continue;
                }
                let srow = &src.data[(syy as usize) * src.width..(syy as usize + 1) * src.width];
                let krow = &k.data[((dy + r) as usize) * size..((dy + r) as usize + 1) * size];
                for dx in -r..=r {
                    let c = krow[(dx + r) as usize] * scale;
                    if c == 0.0 {
                        continue;
                    }
                    // out[x] += c · src[x − dx + sx] for x with 0 ≤ x − dx + sx < sw.
                    let off = sx as isize - dx;
                    let x0 = (-off).max(0);
                    let x1 = (sw - off).min(ow as isize);
                    if x1 <= x0 {
                        continue;
                    }
                    let o = &mut orow[x0 as usize..x1 as usize];
                    let s = &srow[(x0 + off) as usize..(x1 + off) as usize];
                    for (a, b) in o.iter_mut().zip(s) {
                        *a += c * b;
                    }
                }
            }
        });
}

/// `k ∗ src` on src's own grid (zero outside).
pub fn convolve(src: &Plane, k: &Kernel) -> Plane {
    let mut out = Plane::zeros(src.width, src.height);
    conv_accumulate(src, 0, 0, k, 1.0, &mut out);
    out
}

/// `k ∗ src` on src's grid (zero outside), by direct summation for small kernels
/// and by FFT on a non-wrapping torus for large ones.
pub fn convolve_auto(src: &Plane, k: &Kernel) -> Plane {
    let taps = (k.size() * k.size()) as f64;
    let (mw, mh) = (
        crate::fft2::good_size(src.width + k.radius),
        crate::fft2::good_size(src.height + k.radius),
    );
    let n = (mw * mh) as f64;
    if taps * (src.width * src.height) as f64 <= 2.0 * 2.5 * n * n.log2() + n {
        return convolve(src, k);
    }
    let plan = crate::fft2::Fft2::new(mw, mh);
    let ks = plan.kernel_spectrum(k);
    let mut spec = plan.zero_spectrum();
    plan.forward(src, 0, 0, &mut spec);
    spec.par_iter_mut()
        .zip(ks.par_iter())
        .for_each(|(c, v)| *c *= *v);
    let mut out = Plane::zeros(src.width, src.height);
    plan.inverse(&mut spec, &mut out, 0, 0);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::decompose::kernels::disk_kernel;

    #[test]
    fn matches_brute_force_with_offsets() {
        let src = Plane::from_fn(11, 7, |x, y| {
            ((x * 7 + y * 3) % 5) as Real + 0.25 * x as Real
        });
        let k = disk_kernel(1.8);
        let (sx, sy) = (2usize, 1usize);
        let mut out = Plane::zeros(8, 6);
        conv_accumulate(&src, sx, sy, &k, 0.5, &mut out);
        let r = k.radius as isize;
        for y in 0..6isize {
            for x in 0..8isize {
                let mut acc = 0.0;
                for dy in -r..=r {
                    for dx in -r..=r {
                        let (i, j) = (x - dx + sx as isize, y - dy + sy as isize);
                        if i >= 0 && j >= 0 && i < 11 && j < 7 {
                            acc += k.tap(dx, dy) * src.at(i as usize, j as usize);
                        }
                    }
                }
                assert!((0.5 * acc - out.at(x as usize, y as usize)).abs() < 1e-13);
            }
        }
    }
}
