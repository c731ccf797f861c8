//! Error against a ground-truth focal stack, §4.6.1–4.6.2: RMSE per slice after
//! removing a border band, averaged over the slices.

use crate::math::{det_sum, Real};
use crate::raster::Plane;

/// RMSE between `a` and `b` over all channels, ignoring `border` pixels on each side.
/// An image too small to keep any pixel is compared whole.
pub fn rmse(a: &[Plane], b: &[Plane], border: usize) -> Real {
    let (w, h) = (a[0].width, a[0].height);
    let border = if 2 * border >= w.min(h) { 0 } else { border };
    let (x0, x1, y0, y1) = (border, w - border, border, h - border);
    let mut sum = 0.0;
    let mut n = 0usize;
    for (pa, pb) in a.iter().zip(b) {
        sum += det_sum(y1 - y0, |j| {
            let y = y0 + j;
            let mut s = 0.0;
            for x in x0..x1 {
                let d = pa.data[y * w + x] - pb.data[y * w + x];
                s += d * d;
            }
            s
        });
        n += (x1 - x0) * (y1 - y0);
    }
    (sum / n.max(1) as Real).sqrt()
}
