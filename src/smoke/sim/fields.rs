//! User force fields of a smoke scene (`forces.fields`): a curl-noise turbulence, a vortex
//! and an attractor/repeller. Beyond the thesis, whose only force is buoyancy (§3.5.2).
//!
//! Every field is a force per particle, in the units of `forces.buoyancy`, evaluated at the
//! smoke particles and projected onto the active bases with buoyancy in one solve (step 3
//! of [`crate::smoke::sim`]): the smoke carries the force, as in the thesis' buoyancy, so a field
//! acts where there is smoke and a radial field (an attractor) moves the smoke even though
//! a curl-free force on a uniform incompressible fluid would do nothing.
//!
//! * **noise**: f = a·N·∇×A(x/s, t·speed), A a vector of three seeded value-noise
//!   potentials (quintic interpolation, so ∇×A is C¹ and exactly divergence-free); in 2D only
//!   A_z, f = a·N·(∂ψ/∂y, −∂ψ/∂x). N normalises the root-mean-square |f| to the amplitude a (in 2D and 3D).
//!   `octaves` > 1 adds octaves at half the scale and half the amplitude each.
//! * **vortex**: f = S·q·e^{(1−q²)/2}·t̂ with q = d/R, d the distance from the axis through
//!   the centre and t̂ = â × r̂ (counter-clockwise about the axis for S > 0): zero on the
//!   axis, S at d = R, decaying as a Gaussian beyond. Divergence-free.
//! * **attractor**: f = S·(c − x)/R·(1 − q²)² for q = |x − c|/R < 1, else 0: pulls towards
//!   the centre for S > 0, pushes away for S < 0, smooth at the rim, zero outside R.
//!
//! A field whose amplitude or strength is 0 is skipped, so it leaves the output bit-identical
//! to a scene without it.

use serde::{Deserialize, Serialize};

use crate::geom::V3;
use crate::math::Real;

/// One entry of `forces.fields`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "lowercase", deny_unknown_fields)]
pub enum Field {
    /// Divergence-free curl-noise turbulence.
    Noise {
        /// Root-mean-square force per particle.
        amplitude: Real,
        /// Feature size (scene units): the lattice spacing of the noise potential.
        scale: Real,
        /// Seed of the noise (default 0).
        #[serde(default)]
        seed: u64,
        /// Noise time per second (default 0: a steady field).
        #[serde(default)]
        speed: Real,
        /// Octaves (1..=8, default 1).
        #[serde(default = "one")]
        octaves: u32,
    },
    /// A swirl about an axis.
    Vortex {
        center: Vec<Real>,
        /// Axis direction (default +z, the only axis a 2D scene accepts).
        #[serde(default = "z_axis")]
        axis: Vec<Real>,
        /// Tangential force per particle at distance `radius` (> 0: counter-clockwise about
        /// the axis).
        strength: Real,
        radius: Real,
    },
    /// A radial pull (strength > 0) or push (< 0) inside a ball.
    Attractor {
        center: Vec<Real>,
        /// Force per particle at half the radius is 0.28·strength (see the module doc).
        strength: Real,
        radius: Real,
    },
}

fn one() -> u32 {
    1
}

fn z_axis() -> Vec<Real> {
    vec![0.0, 0.0, 1.0]
}

/// Largest `octaves` of a noise field.
pub const MAX_OCTAVES: u32 = 8;

/// A field ready to evaluate (vectors parsed, axis normalised).
#[derive(Clone, Debug)]
pub enum Ready {
    Noise {
        amplitude: Real,
        inv_scale: Real,
        seed: u64,
        speed: Real,
        octaves: u32,
        planar: bool,
    },
    Vortex {
        center: V3,
        axis: V3,
        strength: Real,
        radius: Real,
    },
    Attractor {
        center: V3,
        strength: Real,
        radius: Real,
    },
}

impl Field {
    /// What is wrong with the field in a `dimension`-D scene (messages name the key, the
    /// caller prefixes `forces.fields[k]`).
    pub fn problems(&self, dimension: usize) -> Vec<String> {
        let mut p = Vec::new();
        let finite = |p: &mut Vec<String>, key: &str, v: Real| {
            if !v.is_finite() {
                p.push(format!("{key} must be finite, got {v}"));
            }
        };
        let positive = |p: &mut Vec<String>, key: &str, v: Real| {
            if !(v.is_finite() && v > 0.0) {
                p.push(format!("{key} must be positive, got {v}"));
            }
        };
        match self {
            Field::Noise {
                amplitude,
                scale,
                speed,
                octaves,
                ..
            } => {
                finite(&mut p, "amplitude", *amplitude);
                positive(&mut p, "scale", *scale);
                finite(&mut p, "speed", *speed);
                if !(1..=MAX_OCTAVES).contains(octaves) {
                    p.push(format!(
                        "octaves must be in 1..={MAX_OCTAVES}, got {octaves}"
                    ));
                }
            }
            Field::Vortex {
                center,
                axis,
                strength,
                radius,
            } => {
                if let Err(e) = crate::smoke::sim::scene::v3(center, "center") {
                    p.push(e);
                }
                match crate::smoke::sim::scene::v3(axis, "axis") {
                    Err(e) => p.push(e),
                    Ok(a) if a.norm() == 0.0 => p.push("axis must not be zero".into()),
                    Ok(a) if dimension == 2 && (a[0] != 0.0 || a[1] != 0.0) => p.push(format!(
                        "axis must be along z in a 2D scene, got [{}, {}, {}]",
                        a[0], a[1], a[2]
                    )),
                    Ok(_) => {}
                }
                finite(&mut p, "strength", *strength);
                positive(&mut p, "radius", *radius);
            }
            Field::Attractor {
                center,
                strength,
                radius,
            } => {
                if let Err(e) = crate::smoke::sim::scene::v3(center, "center") {
                    p.push(e);
                }
                finite(&mut p, "strength", *strength);
                positive(&mut p, "radius", *radius);
            }
        }
        p
    }

    /// The field ready to evaluate, or `None` when it is off (amplitude or strength 0).
    /// The field must be valid ([`Field::problems`] empty).
    pub fn ready(&self, dimension: usize) -> Option<Ready> {
        let vec = |v: &[Real]| crate::smoke::sim::scene::v3(v, "").unwrap_or(V3::ZERO);
        match self {
            Field::Noise {
                amplitude,
                scale,
                seed,
                speed,
                octaves,
            } => (*amplitude != 0.0).then(|| Ready::Noise {
                amplitude: *amplitude,
                inv_scale: 1.0 / scale,
                seed: *seed,
                speed: *speed,
                octaves: *octaves,
                planar: dimension == 2,
            }),
            Field::Vortex {
                center,
                axis,
                strength,
                radius,
            } => (*strength != 0.0).then(|| {
                let a = vec(axis);
                Ready::Vortex {
                    center: vec(center),
                    axis: a / a.norm(),
                    strength: *strength,
                    radius: *radius,
                }
            }),
            Field::Attractor {
                center,
                strength,
                radius,
            } => (*strength != 0.0).then(|| Ready::Attractor {
                center: vec(center),
                strength: *strength,
                radius: *radius,
            }),
        }
    }
}

impl Ready {
    /// The force per particle at `x`, time `t`.
    pub fn at(&self, x: V3, t: Real) -> V3 {
        match *self {
            Ready::Noise {
                amplitude,
                inv_scale,
                seed,
                speed,
                octaves,
                planar,
            } => {
                let mut f = V3::ZERO;
                let mut a = amplitude * if planar { NORM_2D } else { NORM_3D };
                let mut k = inv_scale;
                for o in 0..octaves {
                    let s = seed.wrapping_add((o as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
                    f += curl_noise(x * k, t * speed, s, planar) * a;
                    a *= 0.5;
                    k *= 2.0;
                }
                f
            }
            Ready::Vortex {
                center,
                axis,
                strength,
                radius,
            } => {
                let r = x - center;
                let perp = r - axis * r.dot(axis);
                let q = perp.norm() / radius;
                // t̂·q = â × r_⊥ / R, so q·e^{(1−q²)/2}·t̂ needs no division by d.
                axis.cross(perp) * (strength / radius * (0.5 * (1.0 - q * q)).exp())
            }
            Ready::Attractor {
                center,
                strength,
                radius,
            } => {
                let r = center - x;
                let q2 = r.dot(r) / (radius * radius);
                if q2 >= 1.0 {
                    V3::ZERO
                } else {
                    r * (strength / radius * (1.0 - q2) * (1.0 - q2))
                }
            }
        }
    }
}

/// 1 / the root-mean-square |∇×A| of one octave of [`curl_noise`] in 3D and in 2D (one
/// potential), measured over 2·10⁵ points; `noise_is_normalised_divergence_free_and_seeded`
/// checks both to 2 %.
const NORM_3D: Real = 1.0 / 1.867;
const NORM_2D: Real = 1.0 / 1.211;

/// ∇×A at u (noise units) for noise time τ: A = (A_x, A_y, A_z) in 3D, (0, 0, ψ) in 2D.
fn curl_noise(u: V3, tau: Real, seed: u64, planar: bool) -> V3 {
    if planar {
        let g = value_noise_grad(V3::new(u[0], u[1], 0.0), tau, seed ^ 0x3);
        V3::new(g[1], -g[0], 0.0)
    } else {
        let gx = value_noise_grad(u, tau, seed ^ 0x1);
        let gy = value_noise_grad(u, tau, seed ^ 0x2);
        let gz = value_noise_grad(u, tau, seed ^ 0x3);
        V3::new(gz[1] - gy[2], gx[2] - gz[0], gy[0] - gx[1])
    }
}

/// Quintic fade 6t⁵ − 15t⁴ + 10t³ and its derivative.
fn fade(t: Real) -> (Real, Real) {
    let t2 = t * t;
    (
        t2 * t * (t * (6.0 * t - 15.0) + 10.0),
        30.0 * t2 * (t * (t - 2.0) + 1.0),
    )
}

/// Lattice value in [−1, 1] at integer corner (i, j, k, l) of stream `seed`.
fn lattice(i: i64, j: i64, k: i64, l: i64, seed: u64) -> Real {
    let mut h = seed ^ 0xA076_1D64_78BD_642F;
    for c in [i, j, k, l] {
        h = (h ^ c as u64).wrapping_mul(0xE703_7ED1_A0B4_28DB);
        h ^= h >> 29;
    }
    h = h.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    h ^= h >> 32;
    (h >> 11) as Real / (1u64 << 52) as Real - 1.0
}

/// The spatial gradient of 4D value noise n(u, τ) (quintic interpolation of lattice values).
fn value_noise_grad(u: V3, tau: Real, seed: u64) -> V3 {
    let fl = [u[0].floor(), u[1].floor(), u[2].floor(), tau.floor()];
    let f = [u[0] - fl[0], u[1] - fl[1], u[2] - fl[2], tau - fl[3]];
    let w = [fade(f[0]), fade(f[1]), fade(f[2]), fade(f[3])];
    let base = fl.map(|v| v as i64);
    let mut g = [0.0; 3];
    for corner in 0..16u32 {
        let bit = |a: u32| (corner >> a) & 1;
        let v = lattice(
            base[0] + bit(0) as i64,
            base[1] + bit(1) as i64,
            base[2] + bit(2) as i64,
            base[3] + bit(3) as i64,
            seed,
        );
        // Weight per axis (value, derivative) for this corner: w or 1 − w.
        let per = |a: usize| {
            let (s, ds) = w[a];
            if bit(a as u32) == 1 {
                (s, ds)
            } else {
                (1.0 - s, -ds)
            }
        };
        let (p0, p1, p2, p3) = (per(0), per(1), per(2), per(3));
        g[0] += v * p0.1 * p1.0 * p2.0 * p3.0;
        g[1] += v * p0.0 * p1.1 * p2.0 * p3.0;
        g[2] += v * p0.0 * p1.0 * p2.1 * p3.0;
    }
    V3::new(g[0], g[1], g[2])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::SplitMix64;

    fn noise(dim: usize, seed: u64, speed: Real, octaves: u32) -> Ready {
        Field::Noise {
            amplitude: 2.0,
            scale: 0.5,
            seed,
            speed,
            octaves,
        }
        .ready(dim)
        .unwrap()
    }

    fn axis_step(a: usize, h: Real) -> V3 {
        let mut e = [0.0; 3];
        e[a] = h;
        V3::from(e)
    }

    fn rms(f: &Ready, dim: usize, n: usize) -> Real {
        let mut g = SplitMix64::new(7);
        let mut s = 0.0;
        for _ in 0..n {
            let mut x = V3::new(g.uniform() * 20.0, g.uniform() * 20.0, g.uniform() * 20.0);
            if dim == 2 {
                x = V3::new(x[0], x[1], 0.0);
            }
            let v = f.at(x, 0.0);
            s += v.dot(v);
        }
        (s / n as Real).sqrt()
    }

    /// The noise has the amplitude as its root-mean-square magnitude in 2D and 3D, zero
    /// divergence (central differences, relative to |∇f|), depends on the seed, and changes
    /// over time only when speed ≠ 0.
    #[test]
    fn noise_is_normalised_divergence_free_and_seeded() {
        for dim in [2, 3] {
            let f = noise(dim, 1, 0.0, 1);
            let r = rms(&f, dim, 200_000);
            assert!((r / 2.0 - 1.0).abs() < 0.02, "{dim}D rms {r}");
        }
        let f = noise(3, 1, 0.0, 1);
        let h = 1e-5;
        let mut g = SplitMix64::new(3);
        for _ in 0..200 {
            let x = V3::new(g.uniform() * 5.0, g.uniform() * 5.0, g.uniform() * 5.0);
            let mut div = 0.0;
            let mut grad = 0.0;
            for a in 0..3 {
                let e = axis_step(a, h);
                let d = (f.at(x + e, 0.0) - f.at(x - e, 0.0)) / (2.0 * h);
                div += d[a];
                grad += d.norm();
            }
            assert!(div.abs() < 1e-5 * grad.max(1.0), "div {div} at {x:?}");
        }
        let x = V3::new(0.3, 0.7, 0.1);
        assert_eq!(f.at(x, 0.0), noise(3, 1, 0.0, 1).at(x, 0.0));
        assert_ne!(f.at(x, 0.0), noise(3, 2, 0.0, 1).at(x, 0.0));
        assert_eq!(f.at(x, 0.0), f.at(x, 5.0), "steady field changed over time");
        let moving = noise(3, 1, 1.0, 1);
        assert_ne!(moving.at(x, 0.0), moving.at(x, 0.5));
        assert_eq!(moving.at(x, 0.0), f.at(x, 0.0));
        // Octaves add finer detail: the field differs, with a comparable magnitude.
        let oct = noise(3, 1, 0.0, 3);
        let r = rms(&oct, 3, 50_000);
        assert!(r > 2.0 && r < 2.6, "3 octaves rms {r}");
        assert_eq!(noise(2, 1, 0.0, 1).at(x, 0.0)[2], 0.0);
    }

    /// The vortex is tangential, counter-clockwise about +z for positive strength, equal to
    /// the strength at the radius and zero on the axis, and divergence-free.
    #[test]
    fn vortex_turns_counter_clockwise_with_its_strength_at_the_radius() {
        let v = Field::Vortex {
            center: vec![1.0, 1.0, 0.0],
            axis: vec![0.0, 0.0, 2.0],
            strength: 3.0,
            radius: 0.5,
        }
        .ready(3)
        .unwrap();
        let f = v.at(V3::new(1.5, 1.0, 0.7), 0.0);
        assert!((f - V3::new(0.0, 3.0, 0.0)).norm() < 1e-12, "{f:?}");
        let f = v.at(V3::new(1.0, 0.5, 0.0), 0.0);
        assert!((f - V3::new(3.0, 0.0, 0.0)).norm() < 1e-12, "{f:?}");
        assert_eq!(v.at(V3::new(1.0, 1.0, 4.0), 0.0), V3::ZERO);
        let far = v.at(V3::new(3.0, 1.0, 0.0), 0.0).norm();
        assert!(far < 3.0 * 0.01, "{far}");
        // Radial component zero everywhere.
        let x = V3::new(1.3, 0.6, 0.2);
        let r = x - V3::new(1.0, 1.0, 0.2);
        assert!(v.at(x, 0.0).dot(r).abs() < 1e-12);
        let h = 1e-6;
        let div: Real = (0..3)
            .map(|a| {
                let e = axis_step(a, h);
                (v.at(x + e, 0.0)[a] - v.at(x - e, 0.0)[a]) / (2.0 * h)
            })
            .sum();
        assert!(div.abs() < 1e-6, "div {div}");
    }

    /// The attractor points at its centre (repeller away), vanishes outside its radius and
    /// has its documented magnitude at half the radius.
    #[test]
    fn attractor_pulls_inside_its_radius_and_a_repeller_pushes() {
        let field = |s: Real| {
            Field::Attractor {
                center: vec![0.0, 0.0],
                strength: s,
                radius: 2.0,
            }
            .ready(2)
            .unwrap()
        };
        let a = field(1.0).at(V3::new(1.0, 0.0, 0.0), 0.0);
        assert!((a - V3::new(-0.28125, 0.0, 0.0)).norm() < 1e-12, "{a:?}");
        let r = field(-1.0).at(V3::new(0.0, 1.0, 0.0), 0.0);
        assert!(r[1] > 0.0 && r[0] == 0.0);
        assert_eq!(field(1.0).at(V3::new(2.0, 0.1, 0.0), 0.0), V3::ZERO);
        assert_eq!(field(1.0).at(V3::ZERO, 0.0), V3::ZERO);
    }

    /// Bad parameters are named; zero strength turns a field off.
    #[test]
    fn bad_parameters_are_named_and_zero_turns_a_field_off() {
        let v = Field::Vortex {
            center: vec![0.0, Real::NAN],
            axis: vec![1.0, 0.0, 0.0],
            strength: Real::INFINITY,
            radius: 0.0,
        };
        let p = v.problems(2).join("; ");
        for want in [
            "center: not finite",
            "along z",
            "strength must be finite",
            "radius must be positive",
        ] {
            assert!(p.contains(want), "{want} not in {p}");
        }
        let n = Field::Noise {
            amplitude: 1.0,
            scale: -1.0,
            seed: 0,
            speed: Real::NAN,
            octaves: 9,
        };
        assert_eq!(n.problems(3).len(), 3, "{:?}", n.problems(3));
        let off = Field::Attractor {
            center: vec![0.0, 0.0],
            strength: 0.0,
            radius: 1.0,
        };
        assert!(off.problems(2).is_empty());
        assert!(off.ready(2).is_none());
    }
}
