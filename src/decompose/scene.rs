//! The embedded default scene: a layered RGB-D image with occlusions, made
//! procedurally so it needs no file. A textured far wall behind the far display,
//! a striped panel at mid depth, and near discs and a bar that occlude both.

use crate::math::Real;
use crate::raster::Plane;

/// `(rgb channels in linear light, depth in diopters)` at `width × height`.
/// Depths: wall 0.45 D, panel 1.0 D, ring 1.45 D, discs 1.85 D.
pub fn layered(width: usize, height: usize) -> (Vec<Plane>, Plane) {
    let mut rgb: Vec<Plane> = (0..3).map(|_| Plane::zeros(width, height)).collect();
    let mut depth = Plane::zeros(width, height);
    let (fw, fh) = (width as Real, height as Real);
    for y in 0..height {
        for x in 0..width {
            let u = (x as Real + 0.5) / fw;
            let v = (y as Real + 0.5) / fh;
            // Far wall: a checkerboard with fine sinusoidal texture.
            let check = (((u * 8.0).floor() + (v * 8.0).floor()) as i64 % 2) as Real;
            let tex = 0.5 + 0.5 * (40.0 * u + 13.0 * v).sin() * (31.0 * v).cos();
            let mut c = [
                0.15 + 0.5 * check * tex,
                0.2 + 0.3 * tex,
                0.35 + 0.3 * (1.0 - check),
            ];
            let mut z = 0.45;
            // Mid panel: vertical stripes.
            if (0.12..0.62).contains(&u) && (0.18..0.78).contains(&v) {
                let s = ((u * 60.0).sin() > 0.0) as i32 as Real;
                c = [0.8 * s + 0.1, 0.55 * s + 0.1, 0.1];
                z = 1.0;
            }
            // Ring.
            let (dx, dy) = (u - 0.62, v - 0.42);
            let rr = (dx * dx + dy * dy).sqrt();
            if (0.13..0.2).contains(&rr) {
                c = [
                    0.1,
                    0.75,
                    0.3 + 0.4 * ((dy.atan2(dx) * 6.0).sin() > 0.0) as i32 as Real,
                ];
                z = 1.45;
            }
            // Near discs and bar.
            for (cx, cy, rad) in [(0.3, 0.7, 0.09), (0.75, 0.78, 0.07)] {
                let (ex, ey) = (u - cx, v - cy);
                if ex * ex + ey * ey < rad * rad {
                    let g = 0.5 + 0.5 * ((ex * 90.0).sin() * (ey * 90.0).sin());
                    c = [0.95 * g, 0.9 * g, 0.9];
                    z = 1.85;
                }
            }
            if (0.05..0.95).contains(&u) && (0.06..0.1).contains(&v) {
                c = [0.9, 0.2, 0.2];
                z = 1.85;
            }
            for k in 0..3 {
                *rgb[k].at_mut(x, y) = c[k].clamp(0.0, 1.0);
            }
            *depth.at_mut(x, y) = z;
        }
    }
    (rgb, depth)
}
