//! Measurements of the reconstructed velocity reported against the physics: its sampled
//! divergence ([`divergence`], zero for divergence-free bases up to quadrature) and its
//! kinetic energy spectrum ([`spectrum`]), on a regular grid of cell centres.

use rayon::prelude::*;
use serde::Serialize;

use crate::geom::V3;
use crate::math::Real;

/// Sample points of a regular grid: `n` per axis on the first `dim` axes over [lo, hi]
/// (cell centres), z = lo.z... in 2D.
fn grid_points(lo: V3, hi: V3, n: usize, dim: usize) -> (Vec<V3>, V3) {
    let h = V3(std::array::from_fn(|a| (hi[a] - lo[a]) / n as Real));
    let nz = if dim == 3 { n } else { 1 };
    let mut pts = Vec::with_capacity(n * n * nz);
    for k in 0..nz {
        for j in 0..n {
            for i in 0..n {
                let z = if dim == 3 {
                    lo[2] + (k as Real + 0.5) * h[2]
                } else {
                    0.0
                };
                pts.push(V3::new(
                    lo[0] + (i as Real + 0.5) * h[0],
                    lo[1] + (j as Real + 0.5) * h[1],
                    z,
                ));
            }
        }
    }
    (pts, h)
}

/// The sampled divergence of a velocity field.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Divergence {
    pub max_abs: Real,
    pub rms: Real,
    /// RMS |u| over the same samples.
    pub u_rms: Real,
    /// max_abs · L / u_rms with L the smallest box side: ≈ 0 for a divergence-free field.
    pub relative_max: Real,
    pub relative_rms: Real,
}

/// Divergence of `u` by central differences (step `fd`) at the `n`^dim cell centres of the
/// box [lo, hi].
pub fn divergence(
    u: &(dyn Fn(V3) -> V3 + Sync),
    lo: V3,
    hi: V3,
    n: usize,
    dim: usize,
    fd: Real,
) -> Divergence {
    let (pts, _) = grid_points(lo, hi, n.max(1), dim);
    let vals: Vec<(Real, Real)> = pts
        .par_iter()
        .map(|&x| {
            let mut d = 0.0;
            for a in 0..dim {
                let mut e = V3::ZERO;
                e.0[a] = fd;
                d += (u(x + e)[a] - u(x - e)[a]) / (2.0 * fd);
            }
            (d, u(x).norm2())
        })
        .collect();
    let m = vals.len().max(1) as Real;
    let max_abs = vals.iter().map(|v| v.0.abs()).fold(0.0, Real::max);
    let rms = (vals.iter().map(|v| v.0 * v.0).sum::<Real>() / m).sqrt();
    let u_rms = (vals.iter().map(|v| v.1).sum::<Real>() / m).sqrt();
    let l = (0..dim)
        .map(|a| hi[a] - lo[a])
        .fold(Real::INFINITY, Real::min);
    let scale = if u_rms > 0.0 { l / u_rms } else { 0.0 };
    Divergence {
        max_abs,
        rms,
        u_rms,
        relative_max: max_abs * scale,
        relative_rms: rms * scale,
    }
}

/// A shell-averaged kinetic energy spectrum.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Spectrum {
    /// Wavenumber of each shell, radians per scene unit (shell s: |k| ≈ s·2π/L_max).
    pub k: Vec<Real>,
    /// Energy per shell: Σ ½|û(k)|² / N² over the modes of the shell.
    pub e: Vec<Real>,
    /// Least-squares slope of log E against log k over the shells with E > 1e-12·max E (compare
    /// with −5/3); 0 with fewer than two shells.
    pub slope: Real,
}

/// The kinetic energy spectrum of `u` sampled on `n`^dim cell centres of [lo, hi] (FFT per
/// axis, the box taken as periodic), shells 1..=n/2.
pub fn spectrum(u: &(dyn Fn(V3) -> V3 + Sync), lo: V3, hi: V3, n: usize, dim: usize) -> Spectrum {
    use rustfft::num_complex::Complex;
    let n = n.max(2);
    let (pts, _) = grid_points(lo, hi, n, dim);
    let vel: Vec<V3> = pts.par_iter().map(|&x| u(x)).collect();
    let nz = if dim == 3 { n } else { 1 };
    let total = n * n * nz;
    let mut planner = rustfft::FftPlanner::<Real>::new();
    let fft = planner.plan_fft_forward(n);
    let lmax = (0..dim).map(|a| hi[a] - lo[a]).fold(0.0, Real::max);
    let nshell = n / 2;
    let mut e = vec![0.0; nshell + 1];
    for comp in 0..dim {
        let mut data: Vec<Complex<Real>> = vel.iter().map(|v| Complex::new(v[comp], 0.0)).collect();
        // Along x (contiguous rows).
        for row in data.chunks_exact_mut(n) {
            fft.process(row);
        }
        // Along y and z by gathering lines.
        let strides: Vec<(usize, usize)> = if dim == 3 {
            vec![(n, 1), (n * n, 2)]
        } else {
            vec![(n, 1)]
        };
        for &(stride, _) in &strides {
            let mut line = vec![Complex::new(0.0, 0.0); n];
            for base in 0..total {
                // Line starts: indices whose coordinate along this axis is 0.
                if (base / stride) % n != 0 {
                    continue;
                }
                for (t, l) in line.iter_mut().enumerate() {
                    *l = data[base + t * stride];
                }
                fft.process(&mut line);
                for (t, l) in line.iter().enumerate() {
                    data[base + t * stride] = *l;
                }
            }
        }
        let freq = |m: usize| {
            if m <= n / 2 {
                m as Real
            } else {
                m as Real - n as Real
            }
        };
        for (idx, v) in data.iter().enumerate() {
            let (i, j, k) = (idx % n, (idx / n) % n, idx / (n * n));
            let mut kk = 0.0;
            let ms = [freq(i), freq(j), freq(k)];
            for a in 0..dim {
                let f = ms[a] / (hi[a] - lo[a]) * lmax;
                kk += f * f;
            }
            let s = kk.sqrt().round() as usize;
            if (1..=nshell).contains(&s) {
                e[s] += 0.5 * v.norm_sqr() / (total as Real * total as Real);
            }
        }
    }
    let dk = 2.0 * std::f64::consts::PI / lmax;
    let k: Vec<Real> = (1..=nshell).map(|s| s as Real * dk).collect();
    let e: Vec<Real> = e[1..].to_vec();
    let (mut sx, mut sy, mut sxx, mut sxy, mut m) = (0.0, 0.0, 0.0, 0.0, 0.0);
    // Shells below 1e-12 of the peak are round-off, not signal.
    let floor = e.iter().copied().fold(0.0, Real::max) * 1e-12;
    for (kv, ev) in k.iter().zip(&e) {
        if *ev > floor {
            let (x, y) = (kv.ln(), ev.ln());
            sx += x;
            sy += y;
            sxx += x * x;
            sxy += x * y;
            m += 1.0;
        }
    }
    let den = m * sxx - sx * sx;
    let slope = if m >= 2.0 && den.abs() > 0.0 {
        (m * sxy - sx * sy) / den
    } else {
        0.0
    };
    Spectrum { k, e, slope }
}
