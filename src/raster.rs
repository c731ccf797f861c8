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
pub fn weighted_blur(values: &Plane, weights: &Plane, sigma: Real) -> Plane {
    let (w, h) = (values.width, values.height);
    let r = (3.0 * sigma).ceil().max(0.0) as usize;
    let g: Vec<Real> = (0..=r)
        .map(|k| (-0.5 * (k as Real / sigma.max(1e-9)).powi(2)).exp())
        .collect();
    // Each output pixel is its own sum (rows in parallel, the same bits at any thread count).
    let pass = |src: &[Real], horizontal: bool| {
        use rayon::prelude::*;
        let mut out = vec![0.0; w * h];
        out.par_chunks_mut(w.max(1))
            .enumerate()
            .for_each(|(y, row)| {
                for (x, o) in row.iter_mut().enumerate() {
                    let (i, n) = if horizontal { (x, w) } else { (y, h) };
                    let at = |j: usize| if horizontal { y * w + j } else { j * w + x };
                    let mut acc = src[at(i)] * g[0];
                    for (k, &gk) in g.iter().enumerate().skip(1) {
                        if i >= k {
                            acc += src[at(i - k)] * gk;
                        }
                        if i + k < n {
                            acc += src[at(i + k)] * gk;
                        }
                    }
                    *o = acc;
                }
            });
        out
    };
    let wv: Vec<Real> = values
        .data
        .iter()
        .zip(&weights.data)
        .map(|(v, m)| v * m)
        .collect();
    let num = pass(&pass(&wv, true), false);
    let den = pass(&pass(&weights.data, true), false);
    Plane {
        width: w,
        height: h,
        data: num
            .iter()
            .zip(&den)
            .map(|(&a, &b)| if b > 1e-12 { a / b } else { 0.0 })
            .collect(),
    }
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
}
