//! Image differences for `iterfx diff`: RMSE, PSNR and the largest absolute difference
//! over every sample of every channel.
//!
//! Samples are the values [`crate::io::image::read_image`] returns: PNG code values
//! normalised to [0, 1] (`v / 255`, `v / 65535`), EXR samples as stored. Over the N = width
//! × height × channels samples,
//!
//! - RMSE = √((1/N) Σ (a − b)²),
//! - PSNR = 20 log₁₀(1 / RMSE) dB (peak 1.0; ∞ for equal images),
//! - max_abs = max |a − b|.
//!
//! Two NaN samples at the same place are equal; a NaN against a number, or two different
//! infinities, are infinitely far apart. Images of different sizes or channel counts are
//! not compared (a difference whatever the tolerances).

use crate::math::{det_sum, Real};
use crate::raster::Image;

/// The comparison of two images.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageMetrics {
    /// (width, height, channels) of each image.
    pub shape_a: (usize, usize, usize),
    pub shape_b: (usize, usize, usize),
    /// `None` when the shapes differ.
    pub values: Option<ImageValues>,
}

/// The metrics of two images of one shape.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImageValues {
    pub rmse: Real,
    /// In dB; `Real::INFINITY` for equal images.
    pub psnr: Real,
    pub max_abs: Real,
}

/// Compares two images (see the module docs).
pub fn compare(a: &Image, b: &Image) -> ImageMetrics {
    let shape = |i: &Image| (i.width, i.height, i.num_channels());
    let (shape_a, shape_b) = (shape(a), shape(b));
    let values = (shape_a == shape_b).then(|| values(a, b));
    ImageMetrics {
        shape_a,
        shape_b,
        values,
    }
}

fn values(a: &Image, b: &Image) -> ImageValues {
    let plane = a.width * a.height;
    let n = plane * a.num_channels();
    let diff = |i: usize| {
        let (c, k) = (i / plane, i % plane);
        sample_difference(a.channels[c].data[k], b.channels[c].data[k])
    };
    if n == 0 {
        return ImageValues {
            rmse: 0.0,
            psnr: Real::INFINITY,
            max_abs: 0.0,
        };
    }
    let mse = det_sum(n, |i| {
        let d = diff(i);
        d * d
    }) / n as Real;
    let max_abs = (0..n).map(diff).fold(0.0, Real::max);
    ImageValues {
        rmse: mse.sqrt(),
        psnr: psnr_of_mse(mse),
        max_abs,
    }
}

/// |a − b|, with equal NaNs and equal infinities at 0 and any other non-finite pair at ∞.
fn sample_difference(a: Real, b: Real) -> Real {
    if a == b || (a.is_nan() && b.is_nan()) {
        0.0
    } else {
        let d = (a - b).abs();
        if d.is_nan() {
            Real::INFINITY
        } else {
            d
        }
    }
}

/// PSNR in dB at peak 1: −10 log₁₀(MSE), ∞ when MSE is 0.
pub fn psnr_of_mse(mse: Real) -> Real {
    if mse == 0.0 {
        Real::INFINITY
    } else {
        -10.0 * mse.log10()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::raster::Plane;

    fn rgb(w: usize, h: usize, f: impl Fn(usize, usize, usize) -> Real) -> Image {
        Image::from_planes(
            (0..3)
                .map(|c| Plane::from_fn(w, h, |x, y| f(c, x, y)))
                .collect(),
        )
    }

    #[test]
    fn equal_images() {
        let a = rgb(7, 5, |c, x, y| (c + x * y) as Real / 40.0);
        let v = compare(&a, &a).values.unwrap();
        assert_eq!((v.rmse, v.psnr, v.max_abs), (0.0, Real::INFINITY, 0.0));
    }

    /// One sample off by 0.1 in 3·10·10 samples: RMSE = 0.1/√300, PSNR = 20·log₁₀(√300/0.1).
    #[test]
    fn one_changed_sample() {
        let a = rgb(10, 10, |_, _, _| 0.5);
        let mut b = a.clone();
        *b.channels[2].at_mut(3, 4) += 0.1;
        let v = compare(&a, &b).values.unwrap();
        let d = (0.5 + 0.1) - 0.5;
        let rmse = d / 300.0f64.sqrt();
        assert!((v.rmse - rmse).abs() < 1e-15, "{}", v.rmse);
        assert!(
            (v.psnr - 20.0 * (1.0 / rmse).log10()).abs() < 1e-9,
            "{}",
            v.psnr
        );
        assert_eq!(v.max_abs, d);
    }

    /// Every sample off by e: RMSE = max_abs = e, PSNR = −20 log₁₀ e (100 dB at 1e-5).
    #[test]
    fn uniform_offset() {
        let a = rgb(16, 8, |c, x, y| ((c * 31 + x * 7 + y) % 13) as Real / 13.0);
        let b = rgb(16, 8, |c, x, y| {
            ((c * 31 + x * 7 + y) % 13) as Real / 13.0 + 1e-5
        });
        let v = compare(&a, &b).values.unwrap();
        assert!((v.rmse - 1e-5).abs() < 1e-15);
        assert!((v.max_abs - 1e-5).abs() < 1e-15);
        assert!((v.psnr - 100.0).abs() < 1e-6, "{}", v.psnr);
    }

    #[test]
    fn shapes_and_non_finite_samples() {
        let a = rgb(4, 4, |_, _, _| 0.0);
        let gray = Image::gray(Plane::zeros(4, 4));
        let m = compare(&a, &gray);
        assert_eq!((m.shape_a, m.shape_b), ((4, 4, 3), (4, 4, 1)));
        assert!(m.values.is_none());
        assert!(compare(&a, &rgb(4, 3, |_, _, _| 0.0)).values.is_none());

        let nan = Image::gray(Plane::from_fn(
            2,
            1,
            |x, _| if x == 0 { Real::NAN } else { 1.0 },
        ));
        assert_eq!(compare(&nan, &nan).values.unwrap().rmse, 0.0);
        let one = Image::gray(Plane::from_fn(2, 1, |_, _| 1.0));
        let v = compare(&nan, &one).values.unwrap();
        assert_eq!(
            (v.rmse, v.max_abs, v.psnr),
            (Real::INFINITY, Real::INFINITY, -Real::INFINITY)
        );
    }
}
