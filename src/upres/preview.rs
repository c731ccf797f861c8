//! Preview render: points splatted as small discs with a depth buffer, orthographic view
//! from the front and above (+y up, camera tilted 30° down), shaded by a headlight on the
//! normals and coloured by a signed value (wave height: blue troughs, white crests).
//! Pure raster output; the CLI writes it as PNG.

use crate::geom::V3;
use crate::math::Real;
use crate::raster::{Image, Plane};

/// View framing: the box `[lo, hi]` is fitted into the image.
#[derive(Clone, Copy, Debug)]
pub struct View {
    pub lo: V3,
    pub hi: V3,
    pub size: usize,
}

impl View {
    fn basis() -> (V3, V3, V3) {
        let t: Real = 30f64.to_radians();
        // Right, up and toward-camera axes of the tilted view.
        let right = V3::new(1.0, 0.0, 0.0);
        let up = V3::new(0.0, t.cos(), -t.sin());
        let back = V3::new(0.0, t.sin(), t.cos());
        (right, up, back)
    }
}

/// Renders `points` with `normals` (zero: flat shading) and `value[i]` scaled by `scale`
/// (|value| = scale is full colour), discs of `radius` in world units.
pub fn render(
    points: &[V3],
    normals: &[V3],
    value: &[Real],
    scale: Real,
    radius: Real,
    view: &View,
) -> Image {
    let (right, up, back) = View::basis();
    let c = (view.lo + view.hi) * 0.5;
    let half = (view.hi - view.lo).norm() * 0.5;
    let n = view.size;
    let px = n as Real / (2.0 * half.max(1e-300));
    let mut depth = vec![Real::NEG_INFINITY; n * n];
    let mut rgb = [Plane::zeros(n, n), Plane::zeros(n, n), Plane::zeros(n, n)];
    for p in rgb.iter_mut() {
        p.data.iter_mut().for_each(|v| *v = 0.08);
    }
    let rpx = (radius * px).max(0.75);
    let light = (back * 0.8 + up * 0.6).normalized();
    for (i, &x) in points.iter().enumerate() {
        let d = x - c;
        let (u, v, w) = (d.dot(right), d.dot(up), d.dot(back));
        let cx = (u + half) * px;
        let cy = (half - v) * px;
        let nrm = normals.get(i).copied().unwrap_or(V3::ZERO);
        let lambert = if nrm == V3::ZERO {
            0.8
        } else {
            0.25 + 0.75 * nrm.dot(light).abs()
        };
        let s = (value.get(i).copied().unwrap_or(0.0) / scale.max(1e-300)).clamp(-1.0, 1.0);
        let base = [0.25, 0.45, 0.75];
        let col = if s >= 0.0 {
            [
                base[0] + (1.0 - base[0]) * s,
                base[1] + (1.0 - base[1]) * s,
                base[2] + (1.0 - base[2]) * s,
            ]
        } else {
            [
                base[0] * (1.0 + s),
                base[1] * (1.0 + 0.5 * s),
                base[2] * (1.0 + 0.3 * s),
            ]
        };
        let (x0, x1) = (
            (cx - rpx).floor().max(0.0) as usize,
            (cx + rpx).ceil().min(n as Real - 1.0).max(0.0) as usize,
        );
        let (y0, y1) = (
            (cy - rpx).floor().max(0.0) as usize,
            (cy + rpx).ceil().min(n as Real - 1.0).max(0.0) as usize,
        );
        for y in y0..=y1 {
            for xx in x0..=x1 {
                let (dx, dy) = (xx as Real + 0.5 - cx, y as Real + 0.5 - cy);
                if dx * dx + dy * dy > rpx * rpx {
                    continue;
                }
                let k = y * n + xx;
                if w > depth[k] {
                    depth[k] = w;
                    for ch in 0..3 {
                        rgb[ch].data[k] = (col[ch] * lambert).clamp(0.0, 1.0);
                    }
                }
            }
        }
    }
    let [r, g, b] = rgb;
    Image::from_planes(vec![r, g, b])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearer_points_win_and_crests_are_brighter_than_troughs() {
        let view = View {
            lo: V3::new(-1.0, -1.0, -1.0),
            hi: V3::new(1.0, 1.0, 1.0),
            size: 64,
        };
        // Two points on the same ray toward the camera: the nearer (crest) must show.
        let (_, _, back) = View::basis();
        let pts = [V3::ZERO - back * 0.5, V3::ZERO + back * 0.5];
        let img = render(&pts, &[V3::ZERO; 2], &[-1.0, 1.0], 1.0, 0.1, &view);
        let k = 32 * 64 + 32;
        let lum = |img: &Image| img.channels.iter().map(|p| p.data[k]).sum::<Real>();
        let crest = lum(&img);
        let img2 = render(&pts, &[V3::ZERO; 2], &[1.0, -1.0], 1.0, 0.1, &view);
        assert!(crest > lum(&img2));
        // Background away from the points is untouched.
        assert_eq!(img.channels[0].data[0], 0.08);
    }
}
