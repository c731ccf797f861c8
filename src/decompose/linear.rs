//! Linear blending (Akeley et al. 2004), the depth-based baseline of §4.2.2 / §4.6.2:
//! each pixel's radiance is split between the two display planes nearest to its
//! depth, in proportion to dioptric distance; depths outside the display range go
//! wholly to the nearest plane.

use crate::math::Real;
use crate::raster::Plane;

/// Weights of the display planes for one depth (diopters).
pub fn weights(displays: &[Real], depth: Real) -> Vec<Real> {
    let d = displays.len();
    let mut w = vec![0.0; d];
    if depth <= displays[0] {
        w[0] = 1.0;
    } else if depth >= displays[d - 1] {
        w[d - 1] = 1.0;
    } else {
        let i = displays
            .windows(2)
            .position(|p| depth >= p[0] && depth < p[1])
            .unwrap_or(d - 2);
        let t = (depth - displays[i]) / (displays[i + 1] - displays[i]);
        w[i] = 1.0 - t;
        w[i + 1] = t;
    }
    w
}

/// Display images from an all-in-focus image and its depth map in diopters.
pub fn blend(displays: &[Real], color: &Plane, depth_diopters: &Plane) -> Vec<Plane> {
    let mut out: Vec<Plane> = displays
        .iter()
        .map(|_| Plane::zeros(color.width, color.height))
        .collect();
    for k in 0..color.len() {
        let w = weights(displays, depth_diopters.data[k]);
        for (o, wi) in out.iter_mut().zip(w) {
            o.data[k] = (wi * color.data[k]).clamp(0.0, 1.0);
        }
    }
    out
}
