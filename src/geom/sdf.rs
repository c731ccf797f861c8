//! Signed distance functions for the smoke boundaries (thesis §3.6: "we represent
//! boundaries and obstacles with signed distance functions").
//!
//! One convention for every [`Sdf`]: the distance is **negative inside the solid** and
//! positive in the fluid, and [`Sdf::gradient`] is the unit gradient, pointing out of the
//! solid (into the fluid).
//! - An obstacle ([`Shape`], [`PlacedShape`]) is the solid: negative inside it.
//! - The domain walls ([`Walls`]) hold the fluid inside their box, so their solid is the
//!   outside of the box: positive inside, gradient pointing inward.
//! - [`FluidDomain`] (inside the walls minus the obstacles) is the SDF of the union of those
//!   solids, `min(walls, obstacles)`: positive inside the fluid. This is the function the
//!   basis deformation of §3.6.1 reads (a corner with a negative value is "in the
//!   obstacle").
//!
//! Spheres and boxes are exact and analytic; triangle meshes use [`TriMesh`]'s exact
//! closest point with its uniform grid of triangle lists (the coarse acceleration grid of
//! the thesis) and pseudonormal sign. A separate cached distance grid was not added: the
//! triangle-list grid already answers band queries in a few cell visits, and an
//! interpolated distance grid would break the exactness the deformation tests rely on.
//! A union's `min` is exact outside the solids and a lower bound of the distance to the
//! exit inside overlapping solids (enough for the sphere tracing in §3.6.1).
//!
//! Moving obstacles: [`KeyframedObstacle::at`] places a shape at time t from keyframed
//! translations (piecewise linear), so the coupling of §3.6.2 can evaluate SDF^{t−1} and
//! SDF^t.

// `!(a < b)` is deliberate throughout: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::fmt::Debug;
use std::sync::Arc;

use super::mesh::TriMesh;
use super::shape::{PlacedShape, Shape, Transform, Walls};
use super::vec3::V3;
use crate::math::Real;

/// Step of the central-difference gradient ([`fd_gradient`]) used where no analytic gradient
/// exists.
pub const FD_STEP: Real = 1e-6;

/// A signed distance function: negative inside the solid, unit gradient out of the solid.
pub trait Sdf: Send + Sync + Debug {
    /// Signed distance at `p` (NaN in, NaN out).
    fn distance(&self, p: V3) -> Real;
    /// Unit gradient of [`Self::distance`] at `p` (zero where undefined, e.g. an empty
    /// union). The default is central differences, normalised.
    fn gradient(&self, p: V3) -> V3 {
        fd_gradient(|q| self.distance(q), p, FD_STEP)
    }
}

/// Normalised central-difference gradient of `f` at `p` with step `h` (zero when the
/// differences vanish or are not finite).
pub fn fd_gradient(f: impl Fn(V3) -> Real, p: V3, h: Real) -> V3 {
    let mut g = V3::ZERO;
    for a in 0..3 {
        let mut e = V3::ZERO;
        e.0[a] = h;
        g.0[a] = (f(p + e) - f(p - e)) / (2.0 * h);
    }
    if g.is_finite() {
        g.normalized()
    } else {
        V3::ZERO
    }
}

impl Sdf for Shape {
    fn distance(&self, p: V3) -> Real {
        self.sdf(p)
    }
    /// Analytic: the outward normal of the closest point (sphere, box; mesh pseudonormal).
    fn gradient(&self, p: V3) -> V3 {
        self.closest(p).normal
    }
}

impl Sdf for PlacedShape {
    fn distance(&self, p: V3) -> Real {
        self.sdf(p)
    }
    fn gradient(&self, p: V3) -> V3 {
        self.closest(p).normal
    }
}

/// The mesh alone (sign meaningful only for closed meshes, [`TriMesh::is_closed`]).
impl Sdf for TriMesh {
    fn distance(&self, p: V3) -> Real {
        self.sdf(p)
    }
    fn gradient(&self, p: V3) -> V3 {
        self.closest(p).normal
    }
}

/// The walls: positive inside the box (the solid is outside), gradient inward.
impl Sdf for Walls {
    fn distance(&self, p: V3) -> Real {
        -box_sdf_dims(self.min, self.max, p, 3).0
    }
    fn gradient(&self, p: V3) -> V3 {
        -box_sdf_dims(self.min, self.max, p, 3).1
    }
}

/// Exact signed distance of the box `[min, max]` restricted to the first `dims` axes
/// (`dims = 2`: an infinite prism along z), negative inside, with its unit outward gradient.
pub fn box_sdf_dims(min: V3, max: V3, p: V3, dims: usize) -> (Real, V3) {
    let dims = dims.clamp(1, 3);
    let mut q = [0.0; 3];
    let mut sign = [0.0; 3];
    for a in 0..dims {
        let (lo, hi) = (min[a] - p[a], p[a] - max[a]);
        if lo >= hi {
            q[a] = lo;
            sign[a] = -1.0;
        } else {
            q[a] = hi;
            sign[a] = 1.0;
        }
    }
    let outside2: Real = (0..dims).map(|a| q[a].max(0.0).powi(2)).sum();
    if outside2 > 0.0 {
        let d = outside2.sqrt();
        let mut g = V3::ZERO;
        for a in 0..dims {
            g.0[a] = sign[a] * q[a].max(0.0) / d;
        }
        return (d, g);
    }
    let mut best = 0;
    for a in 1..dims {
        if q[a] > q[best] {
            best = a;
        }
    }
    let mut g = V3::ZERO;
    g.0[best] = sign[best];
    if !p.is_finite() {
        return (Real::NAN, V3([Real::NAN; 3]));
    }
    (q[best], g)
}

/// The union of solids: `min` of the members' distances, gradient of the nearest member.
/// An empty union is no solid at all: distance +∞, gradient zero.
#[derive(Clone, Debug, Default)]
pub struct Union {
    pub members: Vec<Arc<dyn Sdf>>,
}

impl Union {
    pub fn new(members: Vec<Arc<dyn Sdf>>) -> Union {
        Union { members }
    }

    /// The member with the smallest distance at `p` and that distance.
    fn nearest(&self, p: V3) -> Option<(usize, Real)> {
        let mut best: Option<(usize, Real)> = None;
        for (i, m) in self.members.iter().enumerate() {
            let d = m.distance(p);
            if d.is_nan() {
                return None;
            }
            if best.is_none_or(|(_, b)| d < b) {
                best = Some((i, d));
            }
        }
        best
    }
}

impl Sdf for Union {
    fn distance(&self, p: V3) -> Real {
        if !p.is_finite() {
            return Real::NAN;
        }
        match self.nearest(p) {
            Some((_, d)) => d,
            None if self.members.is_empty() => Real::INFINITY,
            None => Real::NAN,
        }
    }
    fn gradient(&self, p: V3) -> V3 {
        match self.nearest(p) {
            Some((i, _)) => self.members[i].gradient(p),
            None => V3::ZERO,
        }
    }
}

/// The fluid domain of a scene: inside the walls' box minus the obstacles. Its distance is
/// positive in the fluid and negative in the solid (outside the box or inside an
/// obstacle), its gradient points into the fluid: `min(walls, obstacles)`.
///
/// With `dims = 2` the walls bound x and y only (the 2D scenes live in the plane z = 0 and
/// the box's z extent is ignored); obstacles are always evaluated in 3D (a sphere centred
/// at z = 0 cuts the plane in its great circle).
#[derive(Clone, Debug)]
pub struct FluidDomain {
    /// The box holding the fluid; `None`: unbounded.
    pub walls: Option<Walls>,
    pub obstacles: Union,
    /// 2 or 3 (anything else is read as 3).
    pub dims: usize,
}

impl FluidDomain {
    pub fn new(walls: Option<Walls>, obstacles: Vec<Arc<dyn Sdf>>, dims: usize) -> FluidDomain {
        FluidDomain {
            walls,
            obstacles: Union::new(obstacles),
            dims: if dims == 2 { 2 } else { 3 },
        }
    }

    fn walls_eval(&self, p: V3) -> Option<(Real, V3)> {
        self.walls.map(|w| {
            let (d, g) = box_sdf_dims(w.min, w.max, p, self.dims);
            (-d, -g)
        })
    }
}

impl Sdf for FluidDomain {
    fn distance(&self, p: V3) -> Real {
        let o = self.obstacles.distance(p);
        match self.walls_eval(p) {
            Some((w, _)) if w.is_nan() || o.is_nan() => Real::NAN,
            Some((w, _)) => w.min(o),
            None => o,
        }
    }
    fn gradient(&self, p: V3) -> V3 {
        let o = self.obstacles.distance(p);
        match self.walls_eval(p) {
            Some((w, g)) if !(o < w) => g,
            _ => self.obstacles.gradient(p),
        }
    }
}

/// A rigid obstacle moving along keyframed translations (linear interpolation between keys,
/// held constant before the first and after the last); its rotation is fixed.
#[derive(Clone, Debug)]
pub struct KeyframedObstacle {
    pub shape: Shape,
    /// Rotation (and base translation, added to the keyed ones) of the shape frame.
    pub base: Transform,
    /// (time, translation), strictly increasing times.
    keys: Vec<(Real, V3)>,
}

impl KeyframedObstacle {
    /// Checks: at least one key, finite values, strictly increasing times.
    pub fn new(
        shape: Shape,
        base: Transform,
        keys: Vec<(Real, V3)>,
    ) -> Result<KeyframedObstacle, String> {
        if keys.is_empty() {
            return Err("a keyframed obstacle needs at least one key".to_string());
        }
        for (i, (t, x)) in keys.iter().enumerate() {
            if !t.is_finite() || !x.is_finite() {
                return Err(format!("obstacle key {i} is not finite ({t}, {:?})", x.0));
            }
            if i > 0 && *t <= keys[i - 1].0 {
                return Err(format!(
                    "obstacle key times must increase strictly (key {i}: {t} after {})",
                    keys[i - 1].0
                ));
            }
        }
        Ok(KeyframedObstacle { shape, base, keys })
    }

    pub fn keys(&self) -> &[(Real, V3)] {
        &self.keys
    }

    /// Keyed translation at time `t` (piecewise linear, clamped; NaN time: the first key).
    pub fn translation(&self, t: Real) -> V3 {
        let k = &self.keys;
        let first = k[0];
        let last = k[k.len() - 1];
        if t.is_nan() || t <= first.0 {
            return first.1;
        }
        if t >= last.0 {
            return last.1;
        }
        let j = k.partition_point(|(tk, _)| *tk <= t).clamp(1, k.len() - 1);
        let ((t0, x0), (t1, x1)) = (k[j - 1], k[j]);
        let a = (t - t0) / (t1 - t0);
        x0 + (x1 - x0) * a
    }

    /// Velocity of the keyed path at `t` (the slope of the segment holding `t`; zero outside
    /// the keyed range).
    pub fn velocity(&self, t: Real) -> V3 {
        let k = &self.keys;
        if k.len() < 2 || t.is_nan() || t < k[0].0 || t >= k[k.len() - 1].0 {
            return V3::ZERO;
        }
        let j = k.partition_point(|(tk, _)| *tk <= t).clamp(1, k.len() - 1);
        (k[j].1 - k[j - 1].1) / (k[j].0 - k[j - 1].0)
    }

    /// The shape placed at time `t`: `base` then the keyed translation.
    pub fn at(&self, t: Real) -> PlacedShape {
        let mut pose = self.base;
        pose.translation += self.translation(t);
        PlacedShape::new(self.shape.clone(), pose)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::mesh::tests::box_mesh;
    use crate::geom::shape::tests::RandomV3;
    use crate::math::SplitMix64;

    fn check_unit_gradient(s: &dyn Sdf, p: V3, tol: Real) {
        let g = s.gradient(p);
        assert!((g.norm() - 1.0).abs() < 1e-12, "{p:?} {g:?}");
        let fd = fd_gradient(|q| s.distance(q), p, 1e-6);
        assert!((g - fd).norm() < tol, "{p:?} {g:?} {fd:?}");
    }

    #[test]
    fn sdf_sphere_values_sign_and_gradient() {
        let c = V3::new(0.2, -0.1, 0.3);
        let s = Shape::sphere(c, 0.5).unwrap();
        let mut rng = SplitMix64::new(11);
        for _ in 0..1000 {
            let p = rng.v3(-1.5, 1.5);
            let r = (p - c).norm();
            assert!((s.distance(p) - (r - 0.5)).abs() < 1e-15);
            assert_eq!(s.distance(p) < 0.0, r < 0.5);
            assert!((s.gradient(p) - (p - c) / r).norm() < 1e-14);
            check_unit_gradient(&s, p, 1e-7);
        }
    }

    #[test]
    fn sdf_box_exact_and_closed_cube_mesh_matches_to_1e9() {
        let (min, max) = (V3::new(-0.4, -0.2, 0.1), V3::new(0.6, 0.5, 0.9));
        let b = Shape::cuboid(min, max).unwrap();
        let (v, f) = box_mesh(min, max);
        let mesh = TriMesh::new(v, f).unwrap();
        assert!(mesh.is_closed());
        let ms = Shape::Mesh(Arc::new(mesh.clone()));
        let mut rng = SplitMix64::new(12);
        let mut worst: Real = 0.0;
        for _ in 0..3000 {
            let p = rng.v3(-1.2, 1.6);
            let (d, g) = box_sdf_dims(min, max, p, 3);
            assert!((b.distance(p) - d).abs() < 1e-14, "{p:?}");
            let inside = (0..3).all(|a| min[a] < p[a] && p[a] < max[a]);
            assert_eq!(d < 0.0, inside);
            // Away from the medial ridges the gradients agree (where faces tie they may differ).
            let fd = fd_gradient(|q| box_sdf_dims(min, max, q, 3).0, p, 1e-7);
            if (g - fd).norm() < 1e-3 {
                assert!((b.gradient(p) - g).norm() < 1e-12, "{p:?}");
                assert!((mesh.gradient(p) - g).norm() < 1e-9, "{p:?}");
            }
            assert!((g.norm() - 1.0).abs() < 1e-12);
            worst = worst.max((mesh.distance(p) - d).abs());
            assert!((ms.distance(p) - d).abs() < 1e-9);
            assert!((ms.gradient(p).norm() - 1.0).abs() < 1e-12);
        }
        assert!(worst < 1e-9, "{worst}");
    }

    #[test]
    fn sdf_placed_shape_and_walls() {
        let t = Transform::from_axis_angle(V3::new(1.0, 2.0, 0.5), 0.8, V3::new(1.0, 0.0, 0.0))
            .unwrap();
        let local = Shape::cuboid(V3::new(-0.5, -0.3, -0.2), V3::new(0.5, 0.3, 0.2)).unwrap();
        let placed = PlacedShape::new(local.clone(), t);
        let w = Walls::new(V3::ZERO, V3::new(2.0, 1.0, 1.5)).unwrap();
        let mut rng = SplitMix64::new(13);
        for _ in 0..500 {
            let p = rng.v3(-1.0, 2.5);
            assert!((placed.distance(p) - local.distance(t.apply_inverse(p))).abs() < 1e-12);
            let g = placed.gradient(p);
            assert!((g - t.apply_vector(local.gradient(t.apply_inverse(p)))).norm() < 1e-12);
            // Walls: positive inside the box, matches the shape module, inward gradient.
            assert!((w.distance(p) - w.sdf(p)).abs() < 1e-14);
            assert_eq!(w.distance(p) > 0.0, w.min.max(p) == p && w.max.min(p) == p);
            assert!(
                (w.gradient(p) - w.closest(p).normal).norm() < 1e-12 || {
                    // ties between walls: both are unit and the distance grows along them
                    w.distance(p + w.gradient(p) * 1e-6) > w.distance(p)
                }
            );
        }
    }

    #[test]
    fn union_and_fluid_domain_signs() {
        let a: Arc<dyn Sdf> = Arc::new(Shape::sphere(V3::new(0.3, 0.5, 0.0), 0.2).unwrap());
        let b: Arc<dyn Sdf> = Arc::new(Shape::sphere(V3::new(0.7, 0.5, 0.0), 0.15).unwrap());
        let u = Union::new(vec![a.clone(), b.clone()]);
        let walls = Walls::new(V3::new(0.0, 0.0, -0.5), V3::new(1.0, 1.0, 0.5)).unwrap();
        let dom3 = FluidDomain::new(Some(walls), vec![a.clone(), b.clone()], 3);
        let dom2 = FluidDomain::new(Some(walls), vec![a.clone(), b.clone()], 2);
        let mut rng = SplitMix64::new(14);
        for _ in 0..2000 {
            let p = rng.v3(-0.3, 1.3);
            let (da, db) = (a.distance(p), b.distance(p));
            assert_eq!(u.distance(p), da.min(db));
            assert_eq!(u.distance(p) < 0.0, da < 0.0 || db < 0.0);
            let in_box = (0..3).all(|i| walls.min[i] < p[i] && p[i] < walls.max[i]);
            let in_fluid = in_box && da > 0.0 && db > 0.0;
            assert_eq!(dom3.distance(p) > 0.0, in_fluid, "{p:?}");
            let g = dom3.gradient(p);
            assert!((g.norm() - 1.0).abs() < 1e-12);
            // The gradient points into the fluid.
            assert!(dom3.distance(p + g * 1e-7) > dom3.distance(p) - 1e-12);
            // 2D: the z walls do not count.
            let q = V3::new(p[0], p[1], 0.0);
            let in_fluid2 = (0..2).all(|i| 0.0 < q[i] && q[i] < 1.0)
                && a.distance(q) > 0.0
                && b.distance(q) > 0.0;
            assert_eq!(dom2.distance(q) > 0.0, in_fluid2);
            assert_eq!(dom2.gradient(q)[2], 0.0);
        }
        // Exact distance at a known point: midway between the spheres and far from walls.
        let m = V3::new(0.5, 0.5, 0.0);
        assert!((dom3.distance(m) - 0.0).abs() < 1e-15);
        assert!((dom3.distance(V3::new(0.5, 0.1, 0.0)) - 0.1).abs() < 1e-15);
        assert_eq!(Union::default().distance(m), Real::INFINITY);
        assert_eq!(Union::default().gradient(m), V3::ZERO);
        assert!(dom3.distance(V3([Real::NAN; 3])).is_nan());
    }

    #[test]
    fn keyframe_interpolation() {
        let s = Shape::sphere(V3::ZERO, 0.25).unwrap();
        let o = KeyframedObstacle::new(
            s.clone(),
            Transform::from_translation(V3::new(0.0, 1.0, 0.0)),
            vec![
                (0.0, V3::ZERO),
                (1.0, V3::new(1.0, 0.0, 0.0)),
                (3.0, V3::new(1.0, -2.0, 0.0)),
            ],
        )
        .unwrap();
        assert_eq!(o.translation(-1.0), V3::ZERO);
        assert_eq!(o.translation(0.25), V3::new(0.25, 0.0, 0.0));
        assert_eq!(o.translation(1.0), V3::new(1.0, 0.0, 0.0));
        assert_eq!(o.translation(2.0), V3::new(1.0, -1.0, 0.0));
        assert_eq!(o.translation(9.0), V3::new(1.0, -2.0, 0.0));
        assert_eq!(o.velocity(0.5), V3::new(1.0, 0.0, 0.0));
        assert_eq!(o.velocity(2.5), V3::new(0.0, -1.0, 0.0));
        assert_eq!(o.velocity(5.0), V3::ZERO);
        let p = o.at(2.0);
        // Centre at base (0, 1, 0) + (1, −1, 0).
        assert!((p.distance(V3::new(1.0, 0.0, 0.0)) + 0.25).abs() < 1e-15);
        assert!(o.translation(Real::NAN).is_finite());
        assert!(KeyframedObstacle::new(s.clone(), Transform::IDENTITY, vec![]).is_err());
        assert!(KeyframedObstacle::new(
            s.clone(),
            Transform::IDENTITY,
            vec![(1.0, V3::ZERO), (1.0, V3::ZERO)]
        )
        .is_err());
        assert!(
            KeyframedObstacle::new(s, Transform::IDENTITY, vec![(Real::NAN, V3::ZERO)]).is_err()
        );
    }
}
