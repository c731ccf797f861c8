//! Focal stack synthesis from RGB-D with occlusion-aware thin-lens defocus
//! (the thesis renders with 64 pupil samples, §4.4.3). We composite depth
//! layers back to front, each blurred with the same disk kernels as the solver
//! (Eq. 4.5): `out ← out·(1 − K∗α_l) + K∗(α_l·c)`. A single fronto-parallel plane is
//! therefore exactly the disk-blurred image, and occluders' blurred edges cover
//! what is behind them.

use super::conv::convolve_auto;
use super::kernels::{blur_radius_px, disk_kernel};
use crate::math::Real;
use crate::raster::Plane;

/// A depth layer: its depth (diopters) and the pixels that belong to it.
struct Layer {
    depth: Real,
    mask: Plane,
}

/// Split a depth map (diopters) into at most `max_layers` layers: exact distinct
/// values when there are few, otherwise uniform bins at their mean depth.
fn layers(depth: &Plane, max_layers: usize) -> Vec<Layer> {
    let mut values: Vec<Real> = depth.data.clone();
    values.sort_by(|a, b| a.partial_cmp(b).unwrap());
    values.dedup();
    let assign: Vec<usize>;
    let mut depths: Vec<Real>;
    if values.len() <= max_layers.max(1) {
        depths = values.clone();
        assign = depth
            .data
            .iter()
            .map(|v| {
                values
                    .binary_search_by(|p| p.partial_cmp(v).unwrap())
                    .unwrap()
            })
            .collect();
    } else {
        let (lo, hi) = (values[0], *values.last().unwrap());
        let n = max_layers.max(1);
        assign = depth
            .data
            .iter()
            .map(|v| (((v - lo) / (hi - lo) * n as Real) as usize).min(n - 1))
            .collect();
        let mut sum = vec![0.0; n];
        let mut cnt = vec![0usize; n];
        for (a, v) in assign.iter().zip(&depth.data) {
            sum[*a] += v;
            cnt[*a] += 1;
        }
        depths = (0..n)
            .map(|i| {
                if cnt[i] > 0 {
                    sum[i] / cnt[i] as Real
                } else {
                    Real::NAN
                }
            })
            .collect();
        let _ = &mut depths;
    }
    let mut out: Vec<Layer> = depths
        .iter()
        .map(|&d| Layer {
            depth: d,
            mask: Plane::zeros(depth.width, depth.height),
        })
        .collect();
    for (k, a) in assign.iter().enumerate() {
        out[*a].mask.data[k] = 1.0;
    }
    out.retain(|l| l.depth.is_finite());
    // Far (small diopters) first: back-to-front compositing order.
    out.sort_by(|a, b| a.depth.partial_cmp(&b.depth).unwrap());
    out
}

/// Focal slices at `foci` (diopters) of the scene `channels` with per-pixel depth in
/// diopters, for pupil diameter `pupil_m` (metres) and pixel pitch `pitch`
/// (tangent units). Returns `[focus][channel]`.
pub fn focal_stack(
    channels: &[Plane],
    depth_diopters: &Plane,
    pupil_m: Real,
    pitch: Real,
    foci: &[Real],
    max_layers: usize,
) -> Vec<Vec<Plane>> {
    let (w, h) = (depth_diopters.width, depth_diopters.height);
    let layers = layers(depth_diopters, max_layers);
    foci.iter()
        .map(|&f| {
            let mut out: Vec<Plane> = channels.iter().map(|_| Plane::zeros(w, h)).collect();
            for layer in &layers {
                let k = disk_kernel(blur_radius_px(layer.depth, f, pupil_m, pitch));
                let alpha = convolve_auto(&layer.mask, &k);
                for (o, c) in out.iter_mut().zip(channels) {
                    let pre = Plane {
                        data: c
                            .data
                            .iter()
                            .zip(&layer.mask.data)
                            .map(|(a, m)| a * m)
                            .collect(),
                        ..c.clone()
                    };
                    let blurred = convolve_auto(&pre, &k);
                    for ((ov, av), bv) in o.data.iter_mut().zip(&alpha.data).zip(&blurred.data) {
                        *ov = *ov * (1.0 - av) + bv;
                    }
                }
            }
            out
        })
        .collect()
}
