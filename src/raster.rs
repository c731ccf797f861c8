//! Single-channel raster images (row-major, `Real` samples) used by `io` and the solvers.

use crate::math::Real;

/// One channel of an image, row-major: sample `(x, y)` is `data[y * width + x]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Plane {
    pub width: usize,
    pub height: usize,
    pub data: Vec<Real>,
}

impl Plane {
    pub fn zeros(width: usize, height: usize) -> Self {
        Plane {
            width,
            height,
            data: vec![0.0; width * height],
        }
    }

    pub fn from_fn(width: usize, height: usize, f: impl Fn(usize, usize) -> Real) -> Self {
        let mut data = Vec::with_capacity(width * height);
        for y in 0..height {
            for x in 0..width {
                data.push(f(x, y));
            }
        }
        Plane {
            width,
            height,
            data,
        }
    }

    #[inline]
    pub fn at(&self, x: usize, y: usize) -> Real {
        self.data[y * self.width + x]
    }

    #[inline]
    pub fn at_mut(&mut self, x: usize, y: usize) -> &mut Real {
        &mut self.data[y * self.width + x]
    }

    pub fn len(&self) -> usize {
        self.data.len()
    }

    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// A copy with `pad` pixels of `value` added on every side.
    pub fn padded(&self, pad: usize, value: Real) -> Plane {
        let w = self.width + 2 * pad;
        let h = self.height + 2 * pad;
        let mut out = Plane {
            width: w,
            height: h,
            data: vec![value; w * h],
        };
        for y in 0..self.height {
            let src = &self.data[y * self.width..(y + 1) * self.width];
            out.data[(y + pad) * w + pad..(y + pad) * w + pad + self.width].copy_from_slice(src);
        }
        out
    }

    /// The `width × height` window whose top-left corner is `(x0, y0)`.
    pub fn crop(&self, x0: usize, y0: usize, width: usize, height: usize) -> Plane {
        assert!(x0 + width <= self.width && y0 + height <= self.height);
        let mut data = Vec::with_capacity(width * height);
        for y in y0..y0 + height {
            data.extend_from_slice(&self.data[y * self.width + x0..y * self.width + x0 + width]);
        }
        Plane {
            width,
            height,
            data,
        }
    }
}

/// Gaussian blur of `values` weighted by `weights` (σ in pixels, truncated at 3σ, separable):
/// Σ w·v·g / Σ w·g at every pixel, 0 where no weight reaches; with all weights 1 it is a
/// plain blur that renormalises at the borders. Used by the previews (soft smoke splats,
/// smoothed depth for screen-space normals).
///
/// Only the window that the weights reach (their bounding box grown by 3σ) is computed; the
/// numerator and denominator are blurred in the same passes, the vertical one a row at a time
/// (whole rows scaled and summed, which vectorises). Every pixel's sum adds its taps in the
/// same order whatever the window, so the bits do not depend on it. Sequential: the previews
/// run in the output thread, which must not queue behind the solver on the rayon pool.
pub fn weighted_blur(values: &Plane, weights: &Plane, sigma: Real) -> Plane {
    let (w, h) = (values.width, values.height);
    let mut out = Plane::zeros(w, h);
    let r = (3.0 * sigma).ceil().max(0.0) as usize;
    let g: Vec<Real> = (0..=r)
        .map(|k| (-0.5 * (k as Real / sigma.max(1e-9)).powi(2)).exp())
        .collect();
    // The bounding box of the non-zero weights, grown by r and clamped.
    let (mut x0, mut x1, mut y0, mut y1) = (usize::MAX, 0, usize::MAX, 0);
    for (y, row) in weights.data.chunks(w.max(1)).enumerate() {
        if let Some(a) = row.iter().position(|&m| m != 0.0) {
            let b = row.iter().rposition(|&m| m != 0.0).unwrap_or(a);
            (x0, x1, y0, y1) = (x0.min(a), x1.max(b), y0.min(y), y1.max(y));
        }
    }
    if x0 == usize::MAX {
        return out;
    }
    let (x0, x1) = (x0.saturating_sub(r), (x1 + r).min(w - 1));
    let (y0, y1) = (y0.saturating_sub(r), (y1 + r).min(h - 1));
    let (cw, ch) = (x1 - x0 + 1, y1 - y0 + 1);
    // Horizontal pass over the window's rows: [w·v | w] per row.
    let mut horiz = vec![0.0; 2 * cw * ch];
    horiz.chunks_mut(2 * cw).enumerate().for_each(|(j, row)| {
        let k0 = (y0 + j) * w + x0;
        let (m, v) = (&weights.data[k0..k0 + cw], &values.data[k0..k0 + cw]);
        let (num, den) = row.split_at_mut(cw);
        for x in 0..cw {
            let (mut a, mut b) = (v[x] * m[x] * g[0], m[x] * g[0]);
            for (k, &gk) in g.iter().enumerate().skip(1) {
                if x >= k {
                    a += v[x - k] * m[x - k] * gk;
                    b += m[x - k] * gk;
                }
                if x + k < cw {
                    a += v[x + k] * m[x + k] * gk;
                    b += m[x + k] * gk;
                }
            }
            num[x] = a;
            den[x] = b;
        }
    });
    // Vertical pass, a row at a time, then the ratio.
    out.data[y0 * w..(y1 + 1) * w]
        .chunks_mut(w)
        .enumerate()
        .for_each(|(j, row)| {
            let src = |i: usize| &horiz[2 * cw * i..2 * cw * (i + 1)];
            let mut acc: Vec<Real> = src(j).iter().map(|&s| s * g[0]).collect();
            for (k, &gk) in g.iter().enumerate().skip(1) {
                if j >= k {
                    acc.iter_mut()
                        .zip(src(j - k))
                        .for_each(|(a, &s)| *a += s * gk);
                }
                if j + k < ch {
                    acc.iter_mut()
                        .zip(src(j + k))
                        .for_each(|(a, &s)| *a += s * gk);
                }
            }
            let (num, den) = acc.split_at(cw);
            for ((o, &a), &b) in row[x0..=x1].iter_mut().zip(num).zip(den) {
                *o = if b > 1e-12 { a / b } else { 0.0 };
            }
        });
    out
}

/// A multi-channel image: one [`Plane`] per channel, all the same size.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub width: usize,
    pub height: usize,
    pub channels: Vec<Plane>,
}

impl Image {
    pub fn from_planes(channels: Vec<Plane>) -> Self {
        let (width, height) = channels
            .first()
            .map(|p| (p.width, p.height))
            .unwrap_or((0, 0));
        debug_assert!(channels
            .iter()
            .all(|p| p.width == width && p.height == height));
        Image {
            width,
            height,
            channels,
        }
    }

    pub fn gray(plane: Plane) -> Self {
        Image::from_planes(vec![plane])
    }

    pub fn num_channels(&self) -> usize {
        self.channels.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// With unit weights the blur of an impulse is the separable normalised Gaussian
    /// g(i)·g(j)/(Σg)² (away from the borders), a constant stays constant everywhere (the
    /// border renormalisation), and zero weights give the weighted mean of the rest.
    #[test]
    fn weighted_blur_is_the_normalised_gaussian_and_ignores_unweighted_pixels() {
        let (n, sigma) = (21, 1.5);
        let ones = Plane::from_fn(n, n, |_, _| 1.0);
        let impulse = Plane::from_fn(n, n, |x, y| (x == 10 && y == 10) as u8 as Real);
        let b = weighted_blur(&impulse, &ones, sigma);
        let g = |k: i64| (-0.5 * (k as Real / sigma).powi(2)).exp();
        let sum: Real = (-5..=5).map(g).sum();
        for (x, y) in [(10, 10), (11, 10), (12, 13), (14, 10)] {
            let want = g(x as i64 - 10) * g(y as i64 - 10) / (sum * sum);
            assert!(
                (b.at(x, y) - want).abs() < 1e-15,
                "({x}, {y}): {} vs {want}",
                b.at(x, y)
            );
        }
        assert_eq!(b.at(10, 16), 0.0, "beyond 3σ");
        let c = weighted_blur(&Plane::from_fn(n, n, |_, _| 0.7), &ones, sigma);
        assert!(c.data.iter().all(|v| (v - 0.7).abs() < 1e-15));
        // Left half weighted 0 and holding garbage: the right half's value everywhere it
        // reaches, 0 where no weight reaches.
        let half = Plane::from_fn(n, n, |x, _| (x >= 10) as u8 as Real);
        let vals = Plane::from_fn(n, n, |x, _| if x >= 10 { 2.0 } else { 1e9 });
        let h = weighted_blur(&vals, &half, sigma);
        assert!((h.at(8, 5) - 2.0).abs() < 1e-12);
        assert_eq!(h.at(0, 5), 0.0);
    }

    /// The blur computes only the window the weights reach: a blob of weights touching the
    /// left border of a wide image gives, everywhere, the direct double sum
    /// Σ w·v·g(dx)g(dy) / Σ w·g(dx)g(dy) over the whole image (0 beyond 3σ of any weight).
    #[test]
    fn weighted_blur_window_matches_the_direct_sum() {
        let (w, h, sigma) = (40, 23, 1.3);
        let weight = |x: usize, y: usize| {
            if x < 6 && (4..11).contains(&y) {
                ((x * 7 + y * 3) % 5) as Real / 4.0
            } else {
                0.0
            }
        };
        let m = Plane::from_fn(w, h, weight);
        let v = Plane::from_fn(w, h, |x, y| (x as Real * 0.3).sin() + y as Real * 0.1);
        let b = weighted_blur(&v, &m, sigma);
        let r = (3.0 * sigma).ceil() as i64;
        let g = |k: i64| {
            if k.abs() > r {
                0.0
            } else {
                (-0.5 * (k as Real / sigma).powi(2)).exp()
            }
        };
        for y in 0..h {
            for x in 0..w {
                let (mut num, mut den) = (0.0, 0.0);
                for j in 0..h {
                    for i in 0..w {
                        let k = g(i as i64 - x as i64) * g(j as i64 - y as i64) * m.at(i, j);
                        num += k * v.at(i, j);
                        den += k;
                    }
                }
                let want = if den > 1e-12 { num / den } else { 0.0 };
                assert!(
                    (b.at(x, y) - want).abs() < 1e-12,
                    "({x}, {y}): {} vs {want}",
                    b.at(x, y)
                );
            }
        }
        assert_eq!(b.at(12, 7), 0.0, "beyond the window");
        assert!(b.at(8, 7) != 0.0, "inside the window");
    }
}
