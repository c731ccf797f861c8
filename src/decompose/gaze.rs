//! Eye-tracker deformation, thesis §4.4.1, Eqs. 4.10–4.11.
//!
//! The decomposition is computed for a virtual camera at the tracked eye position
//! `o` (metres, relative to the nominal eye at the origin) looking along the unit
//! gaze `g` (nominal `g = (0, 0, 1)`). Each decomposed image must then be warped
//! onto its physical display, which the offset camera sees shifted and tilted.
//! This module computes that warp as a homography from physical to decomposed
//! normalised pixel coordinates (Eq. 4.10) and applies it to images.
//!
//! # Conventions
//!
//! World frame: `x` right, `y` up, `z` forward along the optical axis. Display `i`
//! is the plane `z = 1/d_i`, with `d_i ≥ 0` in diopters (`d_i = 0` is optical
//! infinity). A physical display of half-angle tangents `t = (t_x, t_y)` maps the
//! normalised pixel `n ∈ [−1, 1]²` to `P = (n_x t_x/d, n_y t_y/d, 1/d)`. The
//! virtual camera has no roll:
//!
//! ```text
//! s = sqrt(1 − g_y²)
//! u = (g_z, 0, −g_x) / s                        (right)
//! v = (−g_x g_y, 1 − g_y², −g_y g_z) / s        (up;  u × v = g)
//! ```
//!
//! and sees `w = P − o` at decomposed coordinates
//! `n'_x = (w·u) / (t_x (w·g))`, `n'_y = (w·v) / (t_y (w·g))`, i.e. where the ray
//! from `o` through `P` meets its virtual image plane `{X : (X − o)·g = 1}`.
//!
//! # Derivation
//!
//! Numerators and denominator are linear in `w`, so any positive rescaling of `w`
//! cancels. Multiplying by `d` gives a point that stays finite at `d = 0`:
//!
//! ```text
//! d·w = (t_x n_x − d o_x,  t_y n_y − d o_y,  1 − d o_z)
//! ```
//!
//! and therefore the 3×3 homography acting on `(n_x, n_y, 1)`
//!
//! ```text
//!      ⎡ g_z/s                  0      (−g_x − d (g_z o_x − g_x o_z)) / (s t_x)                       ⎤
//! H =  ⎢ −g_x g_y t_x/(s t_y)   s      (−g_y g_z − d (−g_x g_y o_x + s² o_y − g_y g_z o_z)) / (s t_y) ⎥
//!      ⎣ g_x t_x                g_y t_y  g_z − d (o·g)                                                ⎦
//! ```
//!
//! whose last row is `d (w·g)`: a physical point is in front of the eye exactly
//! when that homogeneous `w` is positive ([`Homography::apply`] returns `None`
//! otherwise). Setting `o = 0, g = (0, 0, 1)` gives exactly the identity matrix.
//! With pure rotation (`o = 0`) every `d` term vanishes and all displays share one
//! warp; a lateral eye offset with nominal gaze shifts display `d` by
//! `−o_{x,y} d / t_{x,y}` (parallax grows with the display's diopters).
//!
//! # Comparison with the printed Eq. 4.11
//!
//! Writing `D = 1/d` for the display distance in metres and multiplying the rows
//! of `H` by `s D t_x`, `s D t_y` (numerators) and `s D t_{x,y}` (denominator)
//! gives exactly the printed structure `(M1 n + v1) / (M2 n + v2)`, with the
//! printed `d` being the display *distance in metres* (the text never defines it;
//! it cannot represent optical infinity). Comparing term by term (see the test
//! `printed_eq_4_11_vs_derivation`):
//!
//! * `M1` and the `o_x`, `o_y` terms of `v1` agree literally.
//! * In `v1` the printed `(d + o_z)` factors read `(o_z − d)` here.
//! * `M2` has the opposite sign, and so does `o·g` in `v2` (printed
//!   `d g_z + o·g`, here `d g_z − o·g`).
//! * `v1_y` has an unbalanced parenthesis — the only plain typo.
//!
//! These sign differences are a convention, not errors: the printed equation is
//! exactly this derivation in an OpenGL-style frame (displays at `z = −d`, `g` the
//! camera's backward `+z` axis), i.e. it equals [`display_to_decomposed`] after
//! substituting `g → (−g_x, −g_y, g_z)` and `o → (o_x, o_y, −o_z)`. Read
//! literally with this crate's `+z`-forward conventions it agrees only for
//! lateral eye offsets with nominal gaze; it mirrors gaze rotations and inverts
//! the effect of `o_z`. [`paper_eq_4_11`] keeps the printed form for that test.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::math::Real;
use crate::raster::Plane;

/// Tracked eye pose relative to the nominal eye assumed by the display design.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EyePose {
    /// Pupil position in metres (nominal eye at the origin).
    pub offset_m: [Real; 3],
    /// Gaze direction (normalised internally; nominal `(0, 0, 1)`).
    pub gaze: [Real; 3],
}

impl EyePose {
    /// The pose assumed by the display design: eye at the origin, looking down `+z`.
    pub fn nominal() -> Self {
        EyePose {
            offset_m: [0.0; 3],
            gaze: [0.0, 0.0, 1.0],
        }
    }

    /// Checks that the pose defines a valid no-roll camera looking toward the displays.
    pub fn validate(&self) -> Result<(), String> {
        if !self.offset_m.iter().all(|c| c.is_finite()) {
            return Err(format!("eye offset {:?} is not finite", self.offset_m));
        }
        if !self.gaze.iter().all(|c| c.is_finite()) {
            return Err(format!("gaze {:?} is not finite", self.gaze));
        }
        let len = norm(self.gaze);
        if !(len > 0.0 && len.is_finite()) {
            return Err(format!("gaze {:?} has no direction", self.gaze));
        }
        let g = unit_gaze(self);
        if g[2] <= 0.0 {
            return Err(format!(
                "gaze {:?} does not point toward the displays (g_z ≤ 0)",
                self.gaze
            ));
        }
        if !(g[1].abs() < 1.0 && g[0] * g[0] + g[2] * g[2] > 0.0) {
            return Err(format!(
                "gaze {:?} is vertical (|g_y| = 1): camera roll undefined",
                self.gaze
            ));
        }
        Ok(())
    }
}

impl Default for EyePose {
    fn default() -> Self {
        Self::nominal()
    }
}

/// A planar homography acting on homogeneous normalised coordinates `(n_x, n_y, 1)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Homography(pub [[Real; 3]; 3]);

impl Homography {
    pub fn identity() -> Self {
        Homography([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    }

    /// Maps `n`; `None` when the homogeneous `w` is not positive (the point is
    /// behind the eye) or not a number.
    #[inline]
    pub fn apply(&self, n: [Real; 2]) -> Option<[Real; 2]> {
        let m = &self.0;
        let w = m[2][0] * n[0] + m[2][1] * n[1] + m[2][2];
        if !is_positive(w) {
            return None;
        }
        let x = m[0][0] * n[0] + m[0][1] * n[1] + m[0][2];
        let y = m[1][0] * n[0] + m[1][1] * n[1] + m[1][2];
        Some([x / w, y / w])
    }
}

/// Half-angle tangents `(t_x, t_y)` of a display with horizontal field of view
/// `fov_x_deg` and square pixels: `t_y = t_x · height / width`.
pub fn tan_half_fov(fov_x_deg: Real, width: usize, height: usize) -> [Real; 2] {
    let tx = (0.5 * fov_x_deg.to_radians()).tan();
    [tx, tx * height as Real / width as Real]
}

/// Closed-form homography (module docs) from physical normalised pixel
/// coordinates of the display at `display_diopters` (`0` = infinity) to the
/// decomposed image of the camera at `pose`. The gaze is normalised here; call
/// [`EyePose::validate`] first (an invalid gaze yields non-finite entries).
/// A negative `display_diopters` (virtual image behind the eye) is handled by
/// flipping the overall sign so that `w > 0` still means "in front of the eye".
pub fn display_to_decomposed(
    pose: &EyePose,
    display_diopters: Real,
    tan_half_fov: [Real; 2],
) -> Homography {
    let [gx, gy, gz] = unit_gaze(pose);
    let [ox, oy, oz] = pose.offset_m;
    let [tx, ty] = tan_half_fov;
    let d = display_diopters;
    let s2 = gx * gx + gz * gz; // = 1 − g_y²
    let s = s2.sqrt();
    let og = ox * gx + oy * gy + oz * gz;
    let mut m = [
        [gz / s, 0.0, (-gx - d * (gz * ox - gx * oz)) / (s * tx)],
        [
            -gx * gy * tx / (s * ty),
            s,
            (-gy * gz - d * (-gx * gy * ox + s2 * oy - gy * gz * oz)) / (s * ty),
        ],
        [gx * tx, gy * ty, gz - d * og],
    ];
    if d < 0.0 {
        for row in m.iter_mut() {
            for e in row.iter_mut() {
                *e = -*e;
            }
        }
    }
    Homography(m)
}

/// `(M1, v1, M2, v2)` of the printed Eq. 4.11.
#[doc(hidden)]
pub type PrintedEq411 = ([[Real; 2]; 2], [Real; 2], [[Real; 2]; 2], [Real; 2]);

/// The printed Eq. 4.11, literally: `(M1, v1, M2, v2)` such that Eq. 4.10 maps
/// `n` to `(M1 n + v1) / (M2 n + v2)` componentwise. `d` is read as the display
/// distance in metres, `g` the normalised `pose.gaze`, `o = pose.offset_m`.
/// Kept only to document how it differs from [`display_to_decomposed`].
#[doc(hidden)]
pub fn paper_eq_4_11(pose: &EyePose, d: Real, t: [Real; 2]) -> PrintedEq411 {
    let [gx, gy, gz] = unit_gaze(pose);
    let [ox, oy, oz] = pose.offset_m;
    let [tx, ty] = t;
    let r = (1.0 - gy * gy).sqrt();
    let og = ox * gx + oy * gy + oz * gz;
    let m1 = [
        [d * gz * tx, 0.0],
        [-d * gx * gy * tx, d * ty * (1.0 - gy * gy)],
    ];
    let m2 = [
        [-tx * tx * r * d * gx, -tx * ty * r * d * gy],
        [-ty * tx * r * d * gx, -ty * ty * r * d * gy],
    ];
    let v1 = [
        (d + oz) * gx - gz * ox,
        gx * gy * ox - oy * (1.0 - gy * gy) + (d + oz) * gy * gz,
    ];
    let v2 = [tx * r * (d * gz + og), ty * r * (d * gz + og)];
    (m1, v1, m2, v2)
}

/// Explicit geometric oracle for [`display_to_decomposed`]: builds the physical
/// point (or, at `d = 0`, the direction to it), casts the ray from the eye through
/// it, intersects the virtual image plane at distance 1 along the gaze, and
/// expresses the hit in the camera basis (built by cross products) divided by `t`.
/// `None` if the ray does not reach that plane (the point is behind the eye).
pub fn ray_plane_reference(
    pose: &EyePose,
    display_diopters: Real,
    t: [Real; 2],
    n: [Real; 2],
) -> Option<[Real; 2]> {
    let g = unit_gaze(pose);
    let o = pose.offset_m;
    let right = normalize(cross([0.0, 1.0, 0.0], g));
    let up = cross(g, right);
    let dir = if display_diopters == 0.0 {
        // Point at infinity: every ray toward it has this direction.
        [n[0] * t[0], n[1] * t[1], 1.0]
    } else {
        let z = 1.0 / display_diopters;
        let p = [n[0] * t[0] * z, n[1] * t[1] * z, z];
        sub(p, o)
    };
    // o + λ·dir on {X : (X − o)·g = 1}.
    let along = dot(dir, g);
    if !is_positive(along) {
        return None;
    }
    let lambda = 1.0 / along;
    let hit = [
        o[0] + lambda * dir[0],
        o[1] + lambda * dir[1],
        o[2] + lambda * dir[2],
    ];
    let rel = sub(hit, o);
    Some([dot(rel, right) / t[0], dot(rel, up) / t[1]])
}

/// Warps a decomposed image onto its physical display: output pixel `(x, y)`
/// (centre `n_x = 2(x + ½)/W − 1`, `n_y = 1 − 2(y + ½)/H`, row 0 at the top) takes
/// the bilinear sample of `src` at `h(n)`. Samples outside the source extent
/// `[−1, 1]²` (or behind the eye) are black; inside it the outer half pixel
/// clamps to the edge. Coordinates within 1e-9 px of a pixel centre snap to it,
/// so the nominal pose (and any whole-pixel shift) copies samples bit-exactly.
pub fn warp_display(src: &Plane, h: &Homography) -> Plane {
    let (w, ht) = (src.width, src.height);
    let mut out = Plane::zeros(w, ht);
    if w == 0 || ht == 0 {
        return out;
    }
    let (wf, hf) = (w as Real, ht as Real);
    out.data.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let ny = 1.0 - 2.0 * (y as Real + 0.5) / hf;
        for (x, px) in row.iter_mut().enumerate() {
            let nx = 2.0 * (x as Real + 0.5) / wf - 1.0;
            *px = match h.apply([nx, ny]) {
                Some([mx, my]) => {
                    let xs = 0.5 * (mx + 1.0) * wf - 0.5;
                    let ys = 0.5 * (1.0 - my) * hf - 0.5;
                    sample_bilinear(src, xs, ys)
                }
                None => 0.0,
            };
        }
    });
    out
}

/// Bilinear sample at pixel coordinates `(xs, ys)` (pixel centres at integers);
/// 0 outside `[−½, W − ½] × [−½, H − ½]`.
#[inline]
fn sample_bilinear(src: &Plane, xs: Real, ys: Real) -> Real {
    let (wf, hf) = (src.width as Real, src.height as Real);
    if !(xs >= -0.5 && xs <= wf - 0.5 && ys >= -0.5 && ys <= hf - 0.5) {
        return 0.0;
    }
    let xs = snap(xs).clamp(0.0, wf - 1.0);
    let ys = snap(ys).clamp(0.0, hf - 1.0);
    let (x0, y0) = (xs.floor() as usize, ys.floor() as usize);
    let (fx, fy) = (xs - x0 as Real, ys - y0 as Real);
    let x1 = (x0 + 1).min(src.width - 1);
    let y1 = (y0 + 1).min(src.height - 1);
    let (a, b) = (src.at(x0, y0), src.at(x1, y0));
    let (c, e) = (src.at(x0, y1), src.at(x1, y1));
    let top = a + fx * (b - a);
    let bottom = c + fx * (e - c);
    top + fy * (bottom - top)
}

const SNAP_PX: Real = 1e-9;

#[inline]
fn snap(v: Real) -> Real {
    let r = v.round();
    if (v - r).abs() < SNAP_PX {
        r
    } else {
        v
    }
}

/// `x > 0`, false for NaN.
#[inline]
fn is_positive(x: Real) -> bool {
    x > 0.0
}

fn unit_gaze(pose: &EyePose) -> [Real; 3] {
    normalize(pose.gaze)
}

fn norm(a: [Real; 3]) -> Real {
    dot(a, a).sqrt()
}

fn normalize(a: [Real; 3]) -> [Real; 3] {
    let l = norm(a);
    [a[0] / l, a[1] / l, a[2] / l]
}

fn dot(a: [Real; 3], b: [Real; 3]) -> Real {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn sub(a: [Real; 3], b: [Real; 3]) -> [Real; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: [Real; 3], b: [Real; 3]) -> [Real; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::SplitMix64;

    const T: [Real; 2] = [0.7, 0.45];

    fn random_pose(rng: &mut SplitMix64) -> EyePose {
        // Offsets up to ±2 cm, gaze within about ±30° of the axis.
        let offset_m = [
            rng.range(-0.02, 0.02),
            rng.range(-0.02, 0.02),
            rng.range(-0.02, 0.02),
        ];
        let gaze = [
            rng.range(-0.6, 0.6),
            rng.range(-0.6, 0.6),
            rng.range(0.8, 1.2),
        ];
        let pose = EyePose { offset_m, gaze };
        pose.validate().unwrap();
        pose
    }

    fn random_image(rng: &mut SplitMix64, w: usize, h: usize) -> Plane {
        let data = (0..w * h).map(|_| rng.uniform()).collect();
        Plane {
            width: w,
            height: h,
            data,
        }
    }

    fn close(a: [Real; 2], b: [Real; 2], tol: Real) -> bool {
        (a[0] - b[0]).abs() <= tol && (a[1] - b[1]).abs() <= tol
    }

    /// Eq. 4.10 evaluated with the printed matrices.
    fn paper_apply(p: PrintedEq411, n: [Real; 2]) -> [Real; 2] {
        let (m1, v1, m2, v2) = p;
        let f = |i: usize| {
            (m1[i][0] * n[0] + m1[i][1] * n[1] + v1[i])
                / (m2[i][0] * n[0] + m2[i][1] * n[1] + v2[i])
        };
        [f(0), f(1)]
    }

    #[test]
    fn closed_form_matches_ray_plane_reference() {
        let mut rng = SplitMix64::new(0x5eed_1234);
        let (mut hits, mut total) = (0usize, 0usize);
        for _ in 0..500 {
            let pose = random_pose(&mut rng);
            let t = [rng.range(0.3, 1.2), rng.range(0.3, 1.2)];
            for d in [0.0, 0.5, rng.range(0.5, 3.0), 3.0] {
                let h = display_to_decomposed(&pose, d, t);
                for _ in 0..8 {
                    let n = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)];
                    total += 1;
                    match (h.apply(n), ray_plane_reference(&pose, d, t, n)) {
                        (Some(a), Some(b)) => {
                            // Absolute 1e-12 on O(1) coordinates; relative near grazing rays.
                            let tol = 1e-12 * b[0].abs().max(b[1].abs()).max(1.0);
                            assert!(
                                close(a, b, tol),
                                "pose {pose:?} d {d} n {n:?}: {a:?} vs {b:?}"
                            );
                            hits += 1;
                        }
                        (None, None) => {}
                        (a, b) => panic!("pose {pose:?} d {d} n {n:?}: {a:?} vs {b:?}"),
                    }
                }
            }
        }
        assert!(
            hits * 10 > total * 9,
            "{hits} of {total} in front of the eye"
        );
    }

    #[test]
    fn behind_the_eye_is_none_in_both() {
        // Eye 1.5 m forward, past a display at 1 m: the whole display is behind it.
        let pose = EyePose {
            offset_m: [0.0, 0.0, 1.5],
            gaze: [0.0, 0.0, 1.0],
        };
        let h = display_to_decomposed(&pose, 1.0, T);
        assert_eq!(h.apply([0.3, -0.2]), None);
        assert_eq!(ray_plane_reference(&pose, 1.0, T, [0.3, -0.2]), None);
        // Gaze 80° to the right: the far-left edge of an infinite display is behind.
        let g = [80f64.to_radians().sin(), 0.0, 80f64.to_radians().cos()];
        let pose = EyePose {
            offset_m: [0.0; 3],
            gaze: g,
        };
        let h = display_to_decomposed(&pose, 0.0, [1.0, 1.0]);
        assert_eq!(h.apply([-1.0, 0.0]), None);
        assert_eq!(
            ray_plane_reference(&pose, 0.0, [1.0, 1.0], [-1.0, 0.0]),
            None
        );
        assert!(h.apply([1.0, 0.0]).is_some());
    }

    #[test]
    fn identity_pose_is_identity_mapping_and_warp() {
        let pose = EyePose::nominal();
        for d in [0.0, 0.5, 1.7, 3.0] {
            let h = display_to_decomposed(&pose, d, T);
            for (i, row) in h.0.iter().enumerate() {
                for (j, &e) in row.iter().enumerate() {
                    assert_eq!(e, if i == j { 1.0 } else { 0.0 }, "H[{i}][{j}] at d = {d}");
                }
            }
            let mut rng = SplitMix64::new(7);
            for _ in 0..100 {
                let n = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)];
                assert_eq!(h.apply(n), Some(n));
            }
        }
        let mut rng = SplitMix64::new(42);
        for (w, ht) in [(37, 23), (64, 48), (1, 5), (5, 1)] {
            let img = random_image(&mut rng, w, ht);
            let t = tan_half_fov(60.0, w, ht);
            let out = warp_display(&img, &display_to_decomposed(&pose, 1.0, t));
            assert_eq!(out, img, "{w}x{ht}");
        }
    }

    #[test]
    fn eye_translation_gives_parallax_proportional_to_diopters() {
        let delta = 0.003;
        let mut shifts = Vec::new();
        for d in [0.0, 0.5, 1.0, 2.0, 3.0] {
            let pose = EyePose {
                offset_m: [delta, 0.0, 0.0],
                gaze: [0.0, 0.0, 1.0],
            };
            let h = display_to_decomposed(&pose, d, T);
            let expect = -delta * d / T[0];
            for n in [[0.0, 0.0], [0.9, -0.4], [-1.0, 1.0]] {
                let m = h.apply(n).unwrap();
                assert!(close(m, [n[0] + expect, n[1]], 1e-15), "d {d}: {m:?}");
            }
            shifts.push(h.apply([0.0, 0.0]).unwrap()[0]);
            // Vertical offset shifts n_y by −δ d / t_y.
            let pose = EyePose {
                offset_m: [0.0, delta, 0.0],
                gaze: [0.0, 0.0, 1.0],
            };
            let m = display_to_decomposed(&pose, d, T)
                .apply([0.2, 0.1])
                .unwrap();
            assert!(close(m, [0.2, 0.1 - delta * d / T[1]], 1e-15));
        }
        assert_eq!(shifts[0], 0.0, "infinity has no parallax");
        assert!(
            shifts.windows(2).all(|p| p[1] < p[0]),
            "parallax grows with d: {shifts:?}"
        );
    }

    #[test]
    fn rotation_only_is_independent_of_display_depth() {
        let mut rng = SplitMix64::new(99);
        for _ in 0..100 {
            let mut pose = random_pose(&mut rng);
            pose.offset_m = [0.0; 3];
            let h0 = display_to_decomposed(&pose, 0.0, T);
            for d in [0.5, 1.0, 3.0] {
                assert_eq!(display_to_decomposed(&pose, d, T), h0);
            }
        }
        // Looking to the right moves what is straight ahead to the left of the image,
        // looking up moves it down.
        let pose = EyePose {
            offset_m: [0.0; 3],
            gaze: [0.2, 0.1, 1.0],
        };
        let m = display_to_decomposed(&pose, 1.0, T)
            .apply([0.0, 0.0])
            .unwrap();
        assert!(m[0] < 0.0 && m[1] < 0.0, "{m:?}");
    }

    #[test]
    fn printed_eq_4_11_vs_derivation() {
        let mut rng = SplitMix64::new(2018);
        for _ in 0..200 {
            let pose = random_pose(&mut rng);
            let dpt = rng.range(0.5, 3.0);
            let dm = 1.0 / dpt;
            let (m1, v1, m2, v2) = paper_eq_4_11(&pose, dm, T);
            let h = display_to_decomposed(&pose, dpt, T).0;
            let [gx, gy, gz] = unit_gaze(&pose);
            let o = pose.offset_m;
            let s = (1.0 - gy * gy).sqrt();
            let og = dot(o, [gx, gy, gz]);
            // Rescale H to the printed normalisation (see module docs).
            let num = [s * dm * T[0], s * dm * T[1]];
            for i in 0..2 {
                let a = num[i];
                // M1 agrees literally.
                assert!(
                    (m1[i][0] - a * h[i][0]).abs() < 1e-12
                        && (m1[i][1] - a * h[i][1]).abs() < 1e-12
                );
                // M2 has the opposite sign.
                assert!(
                    (m2[i][0] + a * h[2][0]).abs() < 1e-12
                        && (m2[i][1] + a * h[2][1]).abs() < 1e-12
                );
            }
            // v1: printed (d + o_z) where the derivation has (o_z − d).
            assert!((v1[0] - num[0] * h[0][2] - 2.0 * dm * gx).abs() < 1e-12);
            assert!((v1[1] - num[1] * h[1][2] - 2.0 * dm * gy * gz).abs() < 1e-12);
            // v2: d g_z agrees, o·g has the opposite sign.
            assert!((v2[0] - num[0] * h[2][2] - 2.0 * T[0] * s * og).abs() < 1e-12);
            assert!((v2[1] - num[1] * h[2][2] - 2.0 * T[1] * s * og).abs() < 1e-12);

            // Exact match in an OpenGL-style frame: g → (−g_x, −g_y, g_z), o → (o_x, o_y, −o_z).
            let gl = EyePose {
                offset_m: [o[0], o[1], -o[2]],
                gaze: [-gx, -gy, gz],
            };
            let printed = paper_eq_4_11(&gl, dm, T);
            let hh = display_to_decomposed(&pose, dpt, T);
            let n = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)];
            assert!(close(paper_apply(printed, n), hh.apply(n).unwrap(), 1e-12));

            // Read literally, with o = 0 it mirrors the gaze rotation.
            let rot = EyePose {
                offset_m: [0.0; 3],
                gaze: pose.gaze,
            };
            let mirrored = EyePose {
                offset_m: [0.0; 3],
                gaze: [-gx, -gy, gz],
            };
            let lit = paper_apply(paper_eq_4_11(&rot, dm, T), n);
            assert!(close(
                lit,
                display_to_decomposed(&mirrored, dpt, T).apply(n).unwrap(),
                1e-12
            ));
            assert!(!close(
                lit,
                display_to_decomposed(&rot, dpt, T).apply(n).unwrap(),
                1e-6
            ));
        }

        // Nominal gaze with lateral offsets: the literal reading agrees.
        let pose = EyePose {
            offset_m: [0.004, -0.003, 0.0],
            gaze: [0.0, 0.0, 1.0],
        };
        let h = display_to_decomposed(&pose, 2.0, T);
        for n in [[0.0, 0.0], [0.5, -0.7]] {
            assert!(close(
                paper_apply(paper_eq_4_11(&pose, 0.5, T), n),
                h.apply(n).unwrap(),
                1e-14
            ));
        }
        // o = 0, nominal gaze: both are the identity.
        let id = paper_apply(paper_eq_4_11(&EyePose::nominal(), 0.5, T), [0.3, 0.6]);
        assert!(close(id, [0.3, 0.6], 1e-15));
        // Moving the eye 5 cm toward a display at 0.5 m magnifies it by 0.5/0.45 here;
        // the literal reading shrinks it to 0.5/0.55.
        let pose = EyePose {
            offset_m: [0.0, 0.0, 0.05],
            gaze: [0.0, 0.0, 1.0],
        };
        let ours = display_to_decomposed(&pose, 2.0, T)
            .apply([0.4, 0.0])
            .unwrap()[0];
        let lit = paper_apply(paper_eq_4_11(&pose, 0.5, T), [0.4, 0.0])[0];
        assert!((ours - 0.4 * 0.5 / 0.45).abs() < 1e-14);
        assert!((lit - 0.4 * 0.5 / 0.55).abs() < 1e-14);
    }

    #[test]
    fn warp_of_constant_under_small_shift() {
        let (w, ht) = (40, 30);
        let c = 0.625;
        let img = Plane::from_fn(w, ht, |_, _| c);
        let t = tan_half_fov(50.0, w, ht);
        let d = 2.0;
        // Shift the source by +2.3 px: output x samples source x − 2.3.
        let shift_px = 2.3;
        let delta = shift_px * 2.0 * t[0] / (w as Real * d);
        let pose = EyePose {
            offset_m: [delta, 0.0, 0.0],
            gaze: [0.0, 0.0, 1.0],
        };
        let out = warp_display(&img, &display_to_decomposed(&pose, d, t));
        for y in 0..ht {
            for x in 0..w {
                let expect = if x < 2 { 0.0 } else { c };
                assert_eq!(out.at(x, y), expect, "({x}, {y})");
            }
        }
        // A whole-pixel shift moves a random image exactly.
        let mut rng = SplitMix64::new(3);
        let img = random_image(&mut rng, w, ht);
        let delta = -3.0 * 2.0 * t[0] / (w as Real * d);
        let pose = EyePose {
            offset_m: [delta, 0.0, 0.0],
            gaze: [0.0, 0.0, 1.0],
        };
        let out = warp_display(&img, &display_to_decomposed(&pose, d, t));
        for y in 0..ht {
            for x in 0..w {
                let expect = if x + 3 < w { img.at(x + 3, y) } else { 0.0 };
                assert_eq!(out.at(x, y), expect, "({x}, {y})");
            }
        }
    }

    #[test]
    fn validate_and_helpers() {
        assert!(EyePose::nominal().validate().is_ok());
        let bad = |offset_m, gaze| EyePose { offset_m, gaze }.validate().is_err();
        assert!(bad([0.0; 3], [0.0; 3]));
        assert!(bad([0.0; 3], [0.0, 0.0, -1.0]));
        assert!(bad([0.0; 3], [1.0, 0.0, 0.0]));
        assert!(bad([0.0; 3], [0.0, 1.0, 0.0]));
        assert!(bad([0.0; 3], [Real::NAN, 0.0, 1.0]));
        assert!(bad([Real::INFINITY, 0.0, 0.0], [0.0, 0.0, 1.0]));
        assert!(!bad([0.01, 0.0, -0.02], [0.0, 0.0, 5.0]));
        let t = tan_half_fov(90.0, 200, 100);
        assert!((t[0] - 1.0).abs() < 1e-15 && (t[1] - 0.5).abs() < 1e-15);
        let p = EyePose {
            offset_m: [0.001, 0.0, 0.0],
            gaze: [0.1, 0.0, 1.0],
        };
        let back: EyePose = serde_json::from_str(&serde_json::to_string(&p).unwrap()).unwrap();
        assert_eq!(back, p);
        // Negative diopters (virtual image behind the eye) keep w > 0 meaning "in front".
        let h = display_to_decomposed(&EyePose::nominal(), -1.0, T);
        assert_eq!(h.apply([0.2, 0.3]), None);
    }
}
