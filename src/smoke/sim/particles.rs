//! Passive smoke particles, thesis §3.5 ("particle adv." of Table 3.3) and §3.7: emitters
//! (sphere or box, a rate in particles per second over a time window), advection in the
//! reconstructed velocity by RK2 (midpoint) or RK3 (Kutta), removal of particles that leave
//! the domain, and push-out of particles found inside obstacles along the SDF gradient.
//!
//! Emission is deterministic and stateless: emitter e has emitted ⌊rate·(min(t, end) −
//! start)⁺⌋ particles by time t, and particle n of emitter e is placed by a SplitMix64
//! stream keyed by (seed, e, n), so a resumed run and any thread count emit the same
//! particles. Ids increase in emission order.

use rayon::prelude::*;

use crate::geom::V3;
use crate::math::{Real, SplitMix64};
use crate::smoke::sim::scene::{v3, Method, Scene, SceneObstacle, SourceShape};

/// The particle set (structure of arrays, emission order).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Particles {
    pub pos: Vec<V3>,
    pub id: Vec<u64>,
    /// Seconds since emission.
    pub age: Vec<Real>,
}

impl Particles {
    pub fn len(&self) -> usize {
        self.pos.len()
    }
    pub fn is_empty(&self) -> bool {
        self.pos.is_empty()
    }
    /// Keeps the particles for which `keep(i)` holds, preserving order.
    pub fn retain(&mut self, keep: &[bool]) {
        let mut k = 0;
        for i in 0..self.pos.len() {
            if keep[i] {
                self.pos[k] = self.pos[i];
                self.id[k] = self.id[i];
                self.age[k] = self.age[i];
                k += 1;
            }
        }
        self.pos.truncate(k);
        self.id.truncate(k);
        self.age.truncate(k);
    }
}

/// A resolved emitter.
#[derive(Clone, Debug, PartialEq)]
pub struct Emitter {
    pub shape: SourceShape,
    /// Sphere centre / box lower corner.
    pub a: V3,
    /// Sphere (r, r, r) / box upper corner.
    pub b: V3,
    pub rate: Real,
    pub velocity: V3,
    pub start: Real,
    pub end: Real,
    /// 2 or 3: a 2D emitter places particles at z = 0 (a sphere is a disc).
    pub dim: usize,
}

impl Emitter {
    /// The scene's emitters (the scene must be valid).
    pub fn from_scene(scene: &Scene) -> Vec<Emitter> {
        scene
            .sources
            .iter()
            .map(|s| {
                let g =
                    |v: &Option<Vec<Real>>| v3(v.as_deref().unwrap_or(&[]), "").unwrap_or(V3::ZERO);
                let (a, b) = match s.shape {
                    SourceShape::Sphere => {
                        let r = s.radius.unwrap_or(0.0);
                        (g(&s.center), V3::new(r, r, r))
                    }
                    SourceShape::Box => (g(&s.min), g(&s.max)),
                };
                Emitter {
                    shape: s.shape,
                    a,
                    b,
                    rate: s.rate,
                    velocity: v3(&s.velocity, "").unwrap_or(V3::ZERO),
                    start: s.start,
                    end: s.end.unwrap_or(Real::INFINITY),
                    dim: scene.dimension,
                }
            })
            .collect()
    }

    /// Particles emitted by time t.
    pub fn count_by(&self, t: Real) -> u64 {
        let span = (t.min(self.end) - self.start).max(0.0);
        (self.rate * span + 1e-9).floor() as u64
    }

    /// Volume (area in 2D) of the source.
    pub fn volume(&self) -> Real {
        match (self.shape, self.dim) {
            (SourceShape::Sphere, 2) => std::f64::consts::PI * self.b[0] * self.b[0],
            (SourceShape::Sphere, _) => 4.0 / 3.0 * std::f64::consts::PI * self.b[0].powi(3),
            (SourceShape::Box, d) => (0..d).map(|a| self.b[a] - self.a[a]).product(),
        }
    }

    /// Whether x is inside the source.
    pub fn contains(&self, x: V3) -> bool {
        match self.shape {
            SourceShape::Sphere => {
                let d = x - self.a;
                let d = if self.dim == 2 {
                    V3::new(d[0], d[1], 0.0)
                } else {
                    d
                };
                d.norm() <= self.b[0]
            }
            SourceShape::Box => (0..self.dim).all(|i| x[i] >= self.a[i] && x[i] <= self.b[i]),
        }
    }

    /// Position of particle n of emitter e (rejection sampling in the bounding box).
    pub fn sample(&self, seed: u64, e: usize, n: u64) -> V3 {
        let key = (e as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ n;
        let mut g = SplitMix64::keyed(seed ^ 0x005E_ED0F_5A0E, key);
        let (lo, hi) = match self.shape {
            SourceShape::Sphere => (self.a - self.b, self.a + self.b),
            SourceShape::Box => (self.a, self.b),
        };
        let mut p = self.a;
        for _ in 0..64 {
            let mut q = V3::ZERO;
            for i in 0..self.dim {
                q.0[i] = lo[i] + (hi[i] - lo[i]) * g.uniform();
            }
            if self.contains(q) {
                return q;
            }
            p = q;
        }
        // 64 rejections in a row (probability < 1e-20): the last draw projected onto the
        // sphere keeps the result deterministic and inside.
        if self.shape == SourceShape::Sphere {
            let d = p - self.a;
            let n = d.norm();
            if n > 0.0 {
                return self.a + d * (self.b[0] / n * 0.999);
            }
        }
        self.a
    }
}

/// Emits the particles of the substep (t0, t1]: appends them (ids from `next_id`), ages
/// them by the part of the substep after their emission time, and returns per emitter how
/// many were emitted.
pub fn emit(
    emitters: &[Emitter],
    seed: u64,
    t0: Real,
    t1: Real,
    next_id: &mut u64,
    p: &mut Particles,
) -> Vec<u64> {
    let mut counts = Vec::with_capacity(emitters.len());
    for (e, em) in emitters.iter().enumerate() {
        let (n0, n1) = (em.count_by(t0), em.count_by(t1));
        for n in n0..n1 {
            p.pos.push(em.sample(seed, e, n));
            p.id.push(*next_id);
            // Emission time of particle n: start + (n + 1)/rate.
            let te = em.start + (n + 1) as Real / em.rate;
            p.age.push((t1 - te).clamp(0.0, t1 - t0));
            *next_id += 1;
        }
        counts.push(n1 - n0);
    }
    counts
}

/// One RK step of dx/dt = u(x).
pub fn rk_step(x: V3, dt: Real, method: Method, u: &(dyn Fn(V3) -> V3 + Sync)) -> V3 {
    match method {
        Method::Rk2 => {
            let k1 = u(x);
            let k2 = u(x + k1 * (0.5 * dt));
            x + k2 * dt
        }
        Method::Rk3 => {
            let k1 = u(x);
            let k2 = u(x + k1 * (0.5 * dt));
            let k3 = u(x + (k2 * 2.0 - k1) * dt);
            x + (k1 + k2 * 4.0 + k3) * (dt / 6.0)
        }
    }
}

/// Advects every particle by one step in parallel (element-wise: thread-count independent).
pub fn advect(pos: &mut [V3], dt: Real, method: Method, u: &(dyn Fn(V3) -> V3 + Sync)) {
    pos.par_iter_mut()
        .for_each(|x| *x = rk_step(*x, dt, method, u));
}

/// Pushes particles inside any obstacle out to its surface (along the outward normal of the
/// closest point, a hair outside); returns how many were inside.
pub fn push_out(pos: &mut [V3], obstacles: &[crate::geom::PlacedShape], dim: usize) -> usize {
    if obstacles.is_empty() {
        return 0;
    }
    pos.par_iter_mut()
        .map(|x| {
            let mut inside = false;
            for o in obstacles {
                if o.sdf(*x) < 0.0 {
                    inside = true;
                    let c = o.closest(*x);
                    let mut n = c.normal;
                    if dim == 2 {
                        n.0[2] = 0.0;
                    }
                    let mut q = c.point + n * 1e-9;
                    if dim == 2 {
                        q.0[2] = x[2];
                    }
                    *x = q;
                }
            }
            inside as usize
        })
        .sum()
}

/// The obstacles placed at time t.
pub fn obstacles_at(obstacles: &[SceneObstacle], t: Real) -> Vec<crate::geom::PlacedShape> {
    obstacles.iter().map(|o| o.at(t)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Solid rotation about (0.5, 0.5) with ω = 1.
    fn rot(x: V3) -> V3 {
        V3::new(-(x[1] - 0.5), x[0] - 0.5, 0.0)
    }

    fn error_after(method: Method, steps: usize) -> (Real, Real) {
        let t = 2.0;
        let dt = t / steps as Real;
        let mut x = V3::new(0.8, 0.5, 0.0);
        for _ in 0..steps {
            x = rk_step(x, dt, method, &rot);
        }
        let exact = V3::new(0.5 + 0.3 * t.cos(), 0.5 + 0.3 * t.sin(), 0.0);
        let r = (x - V3::new(0.5, 0.5, 0.0)).norm();
        ((x - exact).norm(), (r - 0.3).abs())
    }

    #[test]
    fn rk2_and_rk3_converge_at_their_order_in_solid_rotation() {
        for (m, order) in [(Method::Rk2, 4.0), (Method::Rk3, 8.0)] {
            let (e1, r1) = error_after(m, 40);
            let (e2, r2) = error_after(m, 80);
            let ratio = e1 / e2;
            assert!((ratio / order - 1.0).abs() < 0.1, "{m:?}: ratio {ratio}");
            // The radius is kept to within the position error.
            assert!(r1 <= e1 && r2 < 1e-3, "{m:?}: radius error {r1} {r2}");
        }
        // RK3 beats RK2 at the same step.
        assert!(error_after(Method::Rk3, 40).0 < 0.1 * error_after(Method::Rk2, 40).0);
    }

    #[test]
    fn emitter_rate_gives_the_expected_count_inside_the_source() {
        let scene = Scene::parse(
            r#"{"sources": [{"shape": "sphere", "center": [0.5, 0.3, 0.5], "radius": 0.1,
                 "rate": 250, "start": 0.1, "end": 0.9}]}"#,
            "s",
        )
        .unwrap();
        let em = Emitter::from_scene(&scene);
        let mut p = Particles::default();
        let mut id = 0;
        let mut total = 0;
        for s in 0..100 {
            let c = emit(
                &em,
                7,
                s as Real * 0.01,
                (s + 1) as Real * 0.01,
                &mut id,
                &mut p,
            );
            total += c[0];
        }
        // 250/s over 0.8 s.
        assert_eq!(total, 200);
        assert_eq!(p.len(), 200);
        assert!(p.id.windows(2).all(|w| w[1] == w[0] + 1));
        assert!(p.pos.iter().all(|&x| em[0].contains(x)));
        assert!(p.age.iter().all(|&a| (0.0..=0.01).contains(&a)));
        // Deterministic positions.
        assert_eq!(em[0].sample(7, 0, 5), p.pos[5]);
    }

    #[test]
    fn particle_inside_sphere_is_pushed_to_its_surface() {
        let s = crate::geom::PlacedShape::new(
            crate::geom::Shape::sphere(V3::new(0.5, 0.5, 0.5), 0.2).unwrap(),
            crate::geom::Transform::IDENTITY,
        );
        let mut pos = vec![V3::new(0.55, 0.5, 0.5), V3::new(0.9, 0.5, 0.5)];
        assert_eq!(push_out(&mut pos, std::slice::from_ref(&s), 3), 1);
        assert!(s.sdf(pos[0]) >= 0.0 && s.sdf(pos[0]) < 1e-8);
        assert!((pos[0][0] - 0.7).abs() < 1e-8);
        assert_eq!(pos[1], V3::new(0.9, 0.5, 0.5));
    }
}
