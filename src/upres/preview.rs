//! Preview render: points splatted as small discs with a depth buffer, orthographic view
//! from the front and above (+y up, camera tilted 30° down), coloured by a signed value (wave
//! height: blue troughs, white crests) and lit by the normals of the surface the points show:
//! screen-space normals from the depth buffer smoothed over a disc radius (the depth
//! smoothing of screen-space fluid rendering), so the displaced surface's waves catch the
//! light, not only the undisplaced normals. The coarse particles render as lit spheres
//! ([`render_spheres`]): each disc carries its sphere's analytic normal and depth, so the
//! picture needs no depth smoothing pass. Pure raster output; the CLI writes it as PNG.

use crate::geom::V3;
use crate::math::Real;
use crate::raster::{weighted_blur, Image, Plane};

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

/// The light of both renders, in view axes (right, up, towards the camera).
const LIGHT: V3 = V3([0.0, 0.6, 0.8]);

/// The orthographic camera of a [`View`]: screen position (pixels, rows running down) and
/// depth (towards the camera) of a world point, and a world radius in pixels.
struct Camera {
    axes: (V3, V3, V3),
    centre: V3,
    half: Real,
    px: Real,
}

impl Camera {
    fn new(view: &View) -> Self {
        let half = (view.hi - view.lo).norm() * 0.5;
        Camera {
            axes: View::basis(),
            centre: (view.lo + view.hi) * 0.5,
            half,
            px: view.size as Real / (2.0 * half.max(1e-300)),
        }
    }

    /// (column, row, depth) of `x`.
    fn project(&self, x: V3) -> (Real, Real, Real) {
        let (right, up, back) = self.axes;
        let d = x - self.centre;
        (
            (d.dot(right) + self.half) * self.px,
            (self.half - d.dot(up)) * self.px,
            d.dot(back),
        )
    }

    /// A disc radius in pixels, at least 0.75 so that every point covers a pixel.
    fn radius_px(&self, radius: Real) -> Real {
        (radius * self.px).max(0.75)
    }
}

/// Renders `points` coloured by `value[i]` scaled by `scale` (|value| = scale is full
/// colour), discs of `radius` in world units, lit by screen-space normals.
pub fn render(points: &[V3], value: &[Real], scale: Real, radius: Real, view: &View) -> Image {
    let cam = Camera::new(view);
    let (n, px) = (view.size, cam.px);
    let mut depth = vec![Real::NEG_INFINITY; n * n];
    // The background, overwritten by the splats' colours, then lit where covered.
    let background = Plane {
        width: n,
        height: n,
        data: vec![0.08; n * n],
    };
    let mut rgb = [background.clone(), background.clone(), background];
    let rpx = cam.radius_px(radius);
    // Splat: per pixel the nearest point's depth and colour; the covered rows' range.
    let (mut row0, mut row1) = (n, 0);
    for (i, &x) in points.iter().enumerate() {
        let (cx, cy, w) = cam.project(x);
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
        if y0 <= y1 {
            (row0, row1) = (row0.min(y0), row1.max(y1));
        }
        for y in y0..=y1 {
            let dy = y as Real + 0.5 - cy;
            for xx in x0..=x1 {
                let dx = xx as Real + 0.5 - cx;
                if dx * dx + dy * dy > rpx * rpx {
                    continue;
                }
                let k = y * n + xx;
                if w > depth[k] {
                    depth[k] = w;
                    for ch in 0..3 {
                        rgb[ch].data[k] = col[ch];
                    }
                }
            }
        }
    }
    // Screen-space normals: depth smoothed over the covered pixels, central differences
    // (one-sided at a silhouette), n = (−∂w/∂u, −∂w/∂v, 1) normalised in view axes.
    let covered = Plane {
        width: n,
        height: n,
        data: depth
            .iter()
            .map(|&d| if d.is_finite() { 1.0 } else { 0.0 })
            .collect(),
    };
    let raw = Plane {
        width: n,
        height: n,
        data: depth
            .iter()
            .map(|&d| if d.is_finite() { d } else { 0.0 })
            .collect(),
    };
    // Over a disc radius, at most 2 px (enough to bridge the discs' steps, and cheap).
    let smooth = weighted_blur(&raw, &covered, rpx.min(2.0));
    let slope = |k: usize, a: usize, b: usize, steps: Real| {
        (smooth.data[a] - smooth.data[b]) * px / steps.max(1.0)
            * (covered.data[k] > 0.0) as u8 as Real
    };
    for y in row0..=row1.min(n - 1) {
        for x in 0..n {
            let k = y * n + x;
            if covered.data[k] == 0.0 {
                continue;
            }
            let pick = |ok: bool, j: usize| if ok && covered.data[j] > 0.0 { j } else { k };
            let (l, r) = (pick(x > 0, k.wrapping_sub(1)), pick(x + 1 < n, k + 1));
            let (t, b) = (pick(y > 0, k.wrapping_sub(n)), pick(y + 1 < n, k + n));
            let du = slope(k, r, l, ((r != k) as u8 + (l != k) as u8) as Real);
            // Image rows run down, v runs up.
            let dv = slope(k, t, b, ((t != k) as u8 + (b != k) as u8) as Real);
            let nrm = V3::new(-du, -dv, 1.0).normalized();
            let lambert = 0.25 + 0.75 * nrm.dot(LIGHT).max(0.0);
            for ch in 0..3 {
                rgb[ch].data[k] = (rgb[ch].data[k] * lambert).clamp(0.0, 1.0);
            }
        }
    }
    let [r, g, b] = rgb;
    Image::from_planes(vec![r, g, b])
}

/// Renders `points` as spheres of `radius` in world units, one colour, each pixel lit by its
/// sphere's normal (Lambert, the light of [`render`]) and depth-tested against the sphere's
/// front: the look of a particle viewer, at the cost of the flat splat (one square root per
/// covered pixel, no second pass).
///
/// The splat is memory-bound (tens of thousands of discs at random places in a 512² image),
/// so it keeps one interleaved `(depth, light)` pair of `f32` per pixel (2 MB at 512², a
/// quarter of four `f64` planes) and visits the discs band by band down the image (bands of
/// 16 rows, whose pixels stay in cache); the colour planes are filled in one pass at the end.
/// The visiting order is a total order on the points, so the image depends on nothing but
/// the input.
pub fn render_spheres(points: &[V3], radius: Real, view: &View) -> Image {
    let cam = Camera::new(view);
    let n = view.size;
    let rpx = cam.radius_px(radius);
    let inv = 1.0 / rpx;
    let screen: Vec<(Real, Real, Real)> = points.iter().map(|&x| cam.project(x)).collect();
    // Band by band down the image (the band of a disc's top row, 16 rows each), nearest
    // first within a band so that most hidden pixels fail the cheap bound (the sphere's
    // nearest point) before the square root; by index on ties, so the order is total.
    let mut order: Vec<(u32, Real, u32)> = screen
        .iter()
        .enumerate()
        .map(|(i, &(_, cy, w))| ((cy - rpx).floor().max(0.0) as u32 / 16, -w, i as u32))
        .collect();
    order.sort_unstable_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)).then(a.2.cmp(&b.2)));
    let mut buf = vec![(f32::NEG_INFINITY, 0f32); n * n];
    let (ly, lz) = (LIGHT.0[1] as f32, LIGHT.0[2] as f32);
    for &(_, _, i) in &order {
        let (cx, cy, w) = screen[i as usize];
        let nearest = (w + radius) as f32;
        let (y0, y1) = (
            (cy - rpx).floor().max(0.0) as usize,
            (cy + rpx).ceil().min(n as Real - 1.0).max(0.0) as usize,
        );
        for y in y0..=y1 {
            // Image rows run down, v runs up. The row's span of the disc, exactly.
            let ny = (cy - (y as Real + 0.5)) * inv;
            let span = 1.0 - ny * ny;
            if span < 0.0 {
                continue;
            }
            let hw = span.sqrt() * rpx;
            let x0 = (cx - hw - 0.5).ceil().max(0.0);
            let x1 = (cx + hw - 0.5).floor().min(n as Real - 1.0);
            if x1 < x0 {
                continue;
            }
            let (x0, x1) = (x0 as usize, x1 as usize);
            let row = &mut buf[y * n + x0..=y * n + x1];
            let (nyf, spanf, invf) = (ny as f32, span as f32, inv as f32);
            let mut nx = ((x0 as Real + 0.5 - cx) * inv) as f32;
            for cell in row {
                if nearest > cell.0 {
                    let nz = (spanf - nx * nx).max(0.0).sqrt();
                    let front = w as f32 + radius as f32 * nz;
                    if front > cell.0 {
                        let lambert = 0.25 + 0.75 * (nyf * ly + nz * lz).max(0.0);
                        *cell = (front, lambert);
                    }
                }
                nx += invf;
            }
        }
    }
    let base = [0.25, 0.45, 0.75];
    let planes = base.map(|b| Plane {
        width: n,
        height: n,
        data: buf
            .iter()
            .map(|&(d, l)| {
                if d == f32::NEG_INFINITY {
                    0.08
                } else {
                    b * l as Real
                }
            })
            .collect(),
    });
    Image::from_planes(planes.into())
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
        let img = render(&pts, &[-1.0, 1.0], 1.0, 0.1, &view);
        let k = 32 * 64 + 32;
        let lum = |img: &Image| img.channels.iter().map(|p| p.data[k]).sum::<Real>();
        let crest = lum(&img);
        let img2 = render(&pts, &[1.0, -1.0], 1.0, 0.1, &view);
        assert!(crest > lum(&img2));
        // Background away from the points is untouched.
        assert_eq!(img.channels[0].data[0], 0.08);
    }

    /// A sphere is lit by its own normal: brightest (the base colour, Lambert 1) where the
    /// normal meets the light, above the centre; the lower rim at the ambient floor; its
    /// silhouette the projected radius; and a sphere in front hides one behind it, also where
    /// the one behind is nearer at the other's rim than a flat splat would be.
    #[test]
    fn spheres_are_lit_by_their_normals_and_depth_tested_by_their_fronts() {
        let view = View {
            lo: V3::new(-1.0, -1.0, -1.0),
            hi: V3::new(1.0, 1.0, 1.0),
            size: 256,
        };
        let (_, up, back) = View::basis();
        let r = 0.2;
        let img = render_spheres(&[V3::ZERO], r, &view);
        let px = 256.0 / (2.0 * 3f64.sqrt());
        let lum = |img: &Image, y: usize, x: usize| -> Real {
            img.channels.iter().map(|p| p.data[y * 256 + x]).sum()
        };
        let base: Real = 0.25 + 0.45 + 0.75;
        // The light (0, 0.6, 0.8) is the normal at 0.6 r above the centre.
        let y_lit = (128.0 - 0.6 * r * px) as usize;
        assert!((lum(&img, y_lit, 128) - base).abs() < 0.01 * base);
        // Low on the disc the normal faces away: ambient only.
        let y_low = (128.0 + 0.9 * r * px) as usize;
        assert!((lum(&img, y_low, 128) - 0.25 * base).abs() < 0.01 * base);
        // The silhouette: covered inside r, background outside.
        let rim = (r * px) as usize;
        assert!(lum(&img, 128, 128 + rim - 2) > 0.25 * base - 1e-12);
        assert_eq!(img.channels[0].data[128 * 256 + 128 + rim + 2], 0.08);
        // Occlusion: a sphere half a radius towards the camera hides the centre of one
        // behind it (both in the same place on screen): the front one's light wins.
        let far = V3::ZERO - back * 0.1;
        let near = V3::ZERO + back * 0.1 + up * 0.05;
        let both = render_spheres(&[far, near], r, &view);
        let alone = render_spheres(&[near], r, &view);
        let k = y_lit * 256 + 128;
        assert_eq!(both.channels[1].data[k], alone.channels[1].data[k]);
        // Order does not matter.
        let swapped = render_spheres(&[near, far], r, &view);
        assert_eq!(both.channels, swapped.channels);
    }

    /// The light follows the displaced surface: a flat sheet of points renders one shade
    /// away from its rim (to 1 %), the same sheet displaced by a wave renders brighter and darker
    /// bands (slopes towards and away from the light) with the wave's period, and a sheet
    /// tilted towards the light is brighter than one tilted away.
    #[test]
    fn waves_on_a_sheet_catch_the_light_and_a_flat_sheet_does_not() {
        let view = View {
            lo: V3::new(-1.0, -1.0, -1.0),
            hi: V3::new(1.0, 1.0, 1.0),
            size: 256,
        };
        let sheet = |height: &dyn Fn(Real, Real) -> Real| {
            let mut pts = Vec::new();
            for i in 0..200 {
                for j in 0..200 {
                    let (x, z) = (
                        -0.8 + 1.6 * i as Real / 199.0,
                        -0.8 + 1.6 * j as Real / 199.0,
                    );
                    pts.push(V3::new(x, height(x, z), z));
                }
            }
            render(&pts, &[], 1.0, 0.012, &view)
        };
        // Luminance along the image column through the centre, inside the sheet (rows
        // 99–157 show it) and away from its rim.
        let column = |img: &Image| -> Vec<Real> {
            (108..148)
                .map(|y| {
                    img.channels
                        .iter()
                        .map(|p| p.data[y * 256 + 128])
                        .sum::<Real>()
                })
                .collect()
        };
        let spread = |v: &[Real]| {
            let m = v.iter().sum::<Real>() / v.len() as Real;
            (v.iter().map(|x| (x - m).powi(2)).sum::<Real>() / v.len() as Real).sqrt()
        };
        // Flat: one shade up to the depth buffer's quantisation (measured 0.2 % of the mean).
        let flat = column(&sheet(&|_, _| 0.0));
        let flat_mean = flat.iter().sum::<Real>() / flat.len() as Real;
        assert!(
            spread(&flat) < 0.01 * flat_mean,
            "flat sheet spread {}",
            spread(&flat)
        );
        // A wave along z (towards the camera, so its slopes face towards and away from the
        // light) of wavelength 0.4.
        let waved = column(&sheet(&|_, z| {
            0.02 * (z * std::f64::consts::TAU / 0.4).sin()
        }));
        let mean = waved.iter().sum::<Real>() / waved.len() as Real;
        eprintln!(
            "flat spread {:.4}, waved spread {:.4}, mean {mean:.3}",
            spread(&flat),
            spread(&waved)
        );
        // Measured: 5.5 % of the mean, 25× the flat sheet's.
        assert!(
            spread(&waved) > 0.03 * mean && spread(&waved) > 10.0 * spread(&flat),
            "waved sheet spread {} of {mean}",
            spread(&waved)
        );
        // Period on screen: z maps onto v with sin 30°, and the view puts 2·√3 units onto
        // 256 px.
        let period = 0.4 * 0.5 * 256.0 / (2.0 * 3f64.sqrt());
        let crossings = waved
            .windows(2)
            .filter(|w| (w[0] - mean) * (w[1] - mean) < 0.0)
            .count();
        let expected = 2.0 * waved.len() as Real / period;
        assert!(
            (crossings as Real - expected).abs() <= 2.0,
            "{crossings} crossings, expected about {expected:.1}"
        );
        // The light comes from above and behind the camera: a sheet rising towards the
        // back (facing up and towards the camera) is brighter than one falling away.
        let lum = |img: &Image| column(img).iter().sum::<Real>();
        let towards = lum(&sheet(&|_, z| -0.3 * z));
        let away = lum(&sheet(&|_, z| 0.6 * z));
        assert!(towards > away, "{towards} vs {away}");
    }
}
