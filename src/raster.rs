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
