//! The baseline of Narain et al. 2015 as the thesis describes and re-implements it
//! (§4.3.2, §4.6.1): projected gradient on the same objective, with the gradient
//! evaluated in the Fourier domain and the box constraint applied in the primal
//! domain — two FFTs per display per iteration. Black padding would change the
//! frequency content, so the images are extended periodically with replicated edge
//! pixels fading smoothly to zero across a band, as their paper describes.
//! Implemented with the same FFT code and threads as our Jacobi, for an honest
//! equal-time comparison.

use super::geometry::Geometry;
use super::solve_log::{SolveLog, StopReason};
use super::system::{periodic_focal_system, retarget_periodic, NormalSystem, Workspace};
use crate::fft2::good_size;
use crate::math::Real;
use crate::raster::Plane;

/// Edge-replicated periodic extension of `src` to `mw × mh`, the image at the
/// origin, with a raised-cosine fade to zero in the middle of the gap.
pub fn extend_periodic(src: &Plane, mw: usize, mh: usize) -> Plane {
    let (w, h) = (src.width, src.height);
    let fade = |pos: usize, n: usize, m: usize| -> (usize, Real) {
        // Returns (source index, weight) for torus coordinate `pos` on an axis of
        // image length n and torus length m.
        if pos < n {
            return (pos, 1.0);
        }
        let gap = (m - n) as Real;
        let after = (pos - n) as Real + 1.0; // distance past the far edge
        let before = (m - pos) as Real; // distance before the near edge (wrapping)
        let (idx, dist) = if after <= before {
            (n - 1, after)
        } else {
            (0, before)
        };
        let t = (dist / (0.5 * gap + 0.5)).min(1.0);
        (idx, 0.5 * (1.0 + (std::f64::consts::PI * t).cos()))
    };
    let mut out = Plane::zeros(mw, mh);
    for y in 0..mh {
        let (sy, wy) = fade(y, h, mh);
        for x in 0..mw {
            let (sx, wx) = fade(x, w, mw);
            out.data[y * mw + x] = src.at(sx, sy) * wx * wy;
        }
    }
    out
}

/// Torus size for the baseline: a fade band of twice the largest kernel support.
pub fn torus(geom: &Geometry) -> (usize, usize) {
    let band = 2 * geom.pad() + 2;
    (
        good_size(geom.width + 2 * band),
        good_size(geom.height + 2 * band),
    )
}

/// The operator for the baseline (built once per geometry).
pub fn system(geom: &Geometry, stack: &[Plane]) -> NormalSystem {
    let (mw, mh) = torus(geom);
    periodic_focal_system(geom, stack, mw, mh, extend_periodic)
}

/// Retarget to a new stack (same geometry).
pub fn retarget(sys: &NormalSystem, stack: &[Plane]) -> NormalSystem {
    retarget_periodic(sys, stack, extend_periodic)
}

/// Projected gradient `x ← clamp(x + (1/L)(r̄ − C̄x))`, `L` the Lipschitz bound of C̄.
/// Returns the display images cropped to the original size.
pub fn solve(
    sys: &NormalSystem,
    width: usize,
    height: usize,
    iterations: usize,
    tolerance: Real,
    log: &mut SolveLog,
) -> Vec<Plane> {
    let d = sys.displays;
    let step = 1.0 / sys.lipschitz_bound();
    log.alpha = Some(step);
    let mut x: Vec<Plane> = (0..d)
        .map(|_| Plane::zeros(sys.width, sys.height))
        .collect();
    let mut g = x.clone();
    let mut ws = Workspace::default();
    let n = (x[0].len() * d) as Real;
    for _ in 0..iterations {
        sys.residual(&x, &mut g, &mut ws);
        if log.push_objective(sys.objective(&x, &g)) {
            log.stop_reason = StopReason::Diverged;
            break;
        }
        let mut sq = 0.0;
        for i in 0..d {
            sq += super::jacobi::step_and_clamp(&mut x[i].data, &g[i].data, step);
        }
        if log.record_step((sq / n).sqrt(), tolerance) {
            break;
        }
    }
    x.iter().map(|p| p.crop(0, 0, width, height)).collect()
}
