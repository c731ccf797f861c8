//! Thin-lens defocus kernels, §4.3.2, Eq. 4.5.
//!
//! A display pixel seen while the eye focuses at `f` diopters is a uniform disk of
//! radius `(φ/2)·|d − f|` radians (tangent-angle units, paraxial). Kernels are
//! rasterised with exact area-weighted coverage of each pixel square by the disk,
//! then normalised to unit sum, as the text prescribes.

use crate::math::Real;

/// A square, odd-sized, centred filter: tap `(dx, dy)` with `|dx|,|dy| ≤ radius`
/// is `data[(dy + radius) * size + (dx + radius)]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Kernel {
    pub radius: usize,
    pub data: Vec<Real>,
}

impl Kernel {
    pub fn delta() -> Self {
        Kernel {
            radius: 0,
            data: vec![1.0],
        }
    }

    pub fn size(&self) -> usize {
        2 * self.radius + 1
    }

    #[inline]
    pub fn tap(&self, dx: isize, dy: isize) -> Real {
        let r = self.radius as isize;
        if dx.abs() > r || dy.abs() > r {
            return 0.0;
        }
        self.data[((dy + r) as usize) * self.size() + (dx + r) as usize]
    }

    pub fn sum(&self) -> Real {
        self.data.iter().sum()
    }

    /// Sum of squared taps: the centre value of `self ∗ self`.
    pub fn energy(&self) -> Real {
        self.data.iter().map(|v| v * v).sum()
    }

    /// `a·self + b·other` on the larger support.
    pub fn combine(&self, a: Real, other: &Kernel, b: Real) -> Kernel {
        let radius = self.radius.max(other.radius);
        let r = radius as isize;
        let size = 2 * radius + 1;
        let mut data = vec![0.0; size * size];
        for dy in -r..=r {
            for dx in -r..=r {
                data[((dy + r) as usize) * size + (dx + r) as usize] =
                    a * self.tap(dx, dy) + b * other.tap(dx, dy);
            }
        }
        Kernel { radius, data }
    }

    /// Full 2-D convolution `self ∗ other` (support radius adds).
    pub fn convolve(&self, other: &Kernel) -> Kernel {
        let radius = self.radius + other.radius;
        let size = 2 * radius + 1;
        let (ra, rb) = (self.radius as isize, other.radius as isize);
        let mut data = vec![0.0; size * size];
        for ay in -ra..=ra {
            for ax in -ra..=ra {
                let va = self.tap(ax, ay);
                if va == 0.0 {
                    continue;
                }
                for by in -rb..=rb {
                    let row = ((ay + by + radius as isize) as usize) * size;
                    for bx in -rb..=rb {
                        data[row + (ax + bx + radius as isize) as usize] += va * other.tap(bx, by);
                    }
                }
            }
        }
        Kernel { radius, data }
    }
}

/// Disk radius in pixels for display `d` and focus `f` (both diopters),
/// pupil diameter `pupil_m` (metres) and pixel pitch `pitch` (tangent units per pixel).
pub fn blur_radius_px(d: Real, f: Real, pupil_m: Real, pitch: Real) -> Real {
    0.5 * pupil_m * (d - f).abs() / pitch
}

/// Area-weighted rasterisation of a uniform disk of radius `r` pixels centred on a
/// pixel centre, normalised to unit sum. `r = 0` (in focus) is the identity.
/// The integer support radius of [`disk_kernel`]`(r)`, without building it: pixel `i` spans
/// `[i − ½, i + ½]` and meets the disk iff `i − ½ < r`.
pub fn disk_support(r: Real) -> usize {
    if r > 0.0 {
        ((r + 0.5).ceil() as usize).saturating_sub(1)
    } else {
        0
    }
}

pub fn disk_kernel(r: Real) -> Kernel {
    assert!(
        r.is_finite() && r >= 0.0,
        "disk radius must be finite and ≥ 0"
    );
    if r <= 0.0 {
        return Kernel::delta();
    }
    let radius = disk_support(r);
    let size = 2 * radius + 1;
    let mut data = vec![0.0; size * size];
    let ri = radius as isize;
    // Evaluate each tap once in canonical octant form so the kernel is exactly
    // symmetric under flips and transposition (its spectrum is then real).
    for dy in -ri..=ri {
        for dx in -ri..=ri {
            let (a, b) = (dx.abs().max(dy.abs()), dx.abs().min(dy.abs()));
            let x0 = a as Real - 0.5;
            let y0 = b as Real - 0.5;
            data[((dy + ri) as usize) * size + (dx + ri) as usize] =
                disk_rect_area(r, x0, x0 + 1.0, y0, y0 + 1.0);
        }
    }
    let total: Real = data.iter().sum();
    for v in &mut data {
        *v /= total;
    }
    Kernel { radius, data }
}

/// Exact area of the disk `x² + y² ≤ r²` inside the rectangle `[x0,x1] × [y0,y1]`.
///
/// The vertical extent of the intersection at abscissa `x` is
/// `min(y1, s(x)) − max(y0, −s(x))` with `s(x) = √(r² − x²)`; between the
/// breakpoints where `s` crosses `|y0|`, `|y1|` the active branches are fixed and
/// the integral has the closed form `G(x) = (x·s(x) + r²·asin(x/r)) / 2`.
pub fn disk_rect_area(r: Real, x0: Real, x1: Real, y0: Real, y1: Real) -> Real {
    let a = x0.max(-r);
    let b = x1.min(r);
    if b <= a || y1 <= y0 {
        return 0.0;
    }
    let s = |x: Real| (r * r - x * x).max(0.0).sqrt();
    let g = |x: Real| 0.5 * (x * s(x) + r * r * (x / r).clamp(-1.0, 1.0).asin());
    let mut cuts = vec![a, b];
    for y in [y0, y1] {
        if y.abs() < r {
            let xc = (r * r - y * y).sqrt();
            for c in [-xc, xc] {
                if c > a && c < b {
                    cuts.push(c);
                }
            }
        }
    }
    cuts.sort_by(|p, q| p.partial_cmp(q).unwrap());
    let mut area = 0.0;
    for w in cuts.windows(2) {
        let (p, q) = (w[0], w[1]);
        if q <= p {
            continue;
        }
        let m = 0.5 * (p + q);
        let sm = s(m);
        let top_is_s = sm < y1;
        let bottom_is_s = -sm > y0;
        let top_val = if top_is_s { sm } else { y1 };
        let bot_val = if bottom_is_s { -sm } else { y0 };
        if top_val <= bot_val {
            continue;
        }
        let top = if top_is_s { g(q) - g(p) } else { y1 * (q - p) };
        let bot = if bottom_is_s {
            -(g(q) - g(p))
        } else {
            y0 * (q - p)
        };
        area += top - bot;
    }
    area.max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn rect_area_matches_disk_area_and_quadrants() {
        for &r in &[0.3, 1.0, 2.7, 7.25] {
            let full = disk_rect_area(r, -10.0, 10.0, -10.0, 10.0);
            assert!((full - PI * r * r).abs() < 1e-12 * r * r, "r={r}");
            let q = disk_rect_area(r, 0.0, 10.0, 0.0, 10.0);
            assert!((q - PI * r * r / 4.0).abs() < 1e-12 * r * r);
        }
        // Square fully inside the disk.
        assert!((disk_rect_area(5.0, -0.5, 0.5, -0.5, 0.5) - 1.0).abs() < 1e-14);
        // Half-plane cut through the centre.
        assert!((disk_rect_area(2.0, -3.0, 0.0, -3.0, 3.0) - 2.0 * PI).abs() < 1e-12);
    }

    #[test]
    fn rect_area_matches_monte_carlo_grid() {
        // Midpoint-rule integration of the indicator on a fine grid.
        let (r, x0, x1, y0, y1) = (1.3, 0.5, 1.5, -0.5, 0.5);
        let n = 2000;
        let mut hits = 0usize;
        for i in 0..n {
            for j in 0..n {
                let x = x0 + (i as Real + 0.5) / n as Real * (x1 - x0);
                let y = y0 + (j as Real + 0.5) / n as Real * (y1 - y0);
                if x * x + y * y <= r * r {
                    hits += 1;
                }
            }
        }
        let mc = hits as Real / (n * n) as Real;
        assert!((disk_rect_area(r, x0, x1, y0, y1) - mc).abs() < 2e-3);
    }

    #[test]
    fn kernels_sum_to_one_with_the_right_radius() {
        for &r in &[0.0, 0.2, 0.5, 0.51, 1.0, 1.49, 2.5, 3.7, 12.0] {
            let k = disk_kernel(r);
            assert!((k.sum() - 1.0).abs() < 1e-13, "r={r}");
            // Support: the outermost row/column on the axis is non-zero and lies
            // within r + ½ of the centre; one pixel further would not meet the disk.
            let ri = k.radius as isize;
            assert!(k.tap(ri, 0) > 0.0, "r={r}");
            assert!((ri as Real) - 0.5 < r || r == 0.0);
            assert!((ri as Real) + 0.5 >= r);
            // Symmetric under flips and transposition (needed: correlation = convolution).
            for dy in -ri..=ri {
                for dx in -ri..=ri {
                    let v = k.tap(dx, dy);
                    assert_eq!(v, k.tap(-dx, dy));
                    assert_eq!(v, k.tap(dx, -dy));
                    assert_eq!(v, k.tap(dy, dx));
                }
            }
            // Interior taps of a large disk all have the same weight 1/(πr²).
            if r > 3.0 {
                assert!((k.tap(0, 0) * PI * r * r - 1.0).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn convolution_of_kernels_preserves_mass_and_symmetry() {
        let a = disk_kernel(1.7);
        let b = disk_kernel(2.2);
        let c = a.convolve(&b);
        assert_eq!(c.radius, a.radius + b.radius);
        assert!((c.sum() - 1.0).abs() < 1e-13);
        let c2 = b.convolve(&a);
        for (x, y) in c.data.iter().zip(&c2.data) {
            assert!((x - y).abs() < 1e-15);
        }
        // The centre of a ∗ a is the energy of a.
        let aa = a.convolve(&a);
        assert!((aa.tap(0, 0) - a.energy()).abs() < 1e-15);
    }
}
