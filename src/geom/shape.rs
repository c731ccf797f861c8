//! Obstacle shapes and domain walls, shared by `upres` (mirrored ghost points near
//! obstacles and walls, §2.3.5 and §2.4.3) and `smoke` (boundaries as signed distance
//! functions, §3.6).
//!
//! Conventions:
//! - An obstacle's signed distance ([`Shape::sdf`]) is negative inside the solid, and
//!   [`Closest::normal`] is the outward unit normal: the gradient of the signed distance,
//!   so `p = point + distance · normal` for every query `p`.
//! - The domain [`Walls`] hold the fluid *inside* their box: their signed distance is
//!   positive inside and their normals point inward, into the fluid (again the gradient).
//! - [`mirror`] reflects a point across the tangent plane at a closest point; the image is
//!   at the same distance on the other side. Near a corner of the walls a point needs up to
//!   seven images ([`Walls::mirror_images`]).
//! - Moving obstacles: a shape is defined in its own frame, and a [`Transform`] (rigid:
//!   rotation then translation) places it in the world ([`PlacedShape`]); the caller changes
//!   the transform per frame, and a mesh's acceleration grid is reused.

use std::ops::Deref;
use std::sync::Arc;

use super::mesh::TriMesh;
use super::vec3::V3;
use crate::math::Real;

/// An axis-aligned bounding box (`min ≤ max` componentwise unless empty).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    pub min: V3,
    pub max: V3,
}

impl Aabb {
    /// The box that contains nothing (`min = +∞`, `max = −∞`).
    pub const EMPTY: Aabb = Aabb {
        min: V3([Real::INFINITY; 3]),
        max: V3([Real::NEG_INFINITY; 3]),
    };

    /// The bounds of `points` ([`Aabb::EMPTY`] for none).
    pub fn from_points(points: impl IntoIterator<Item = V3>) -> Aabb {
        let mut b = Aabb::EMPTY;
        for p in points {
            b.include(p);
        }
        b
    }

    /// Grows the box to contain `p`.
    pub fn include(&mut self, p: V3) {
        self.min = self.min.min(p);
        self.max = self.max.max(p);
    }

    /// The smallest box holding both.
    pub fn union(&self, o: &Aabb) -> Aabb {
        Aabb {
            min: self.min.min(o.min),
            max: self.max.max(o.max),
        }
    }

    /// `max − min`.
    pub fn size(&self) -> V3 {
        self.max - self.min
    }

    /// Midpoint.
    pub fn center(&self) -> V3 {
        (self.min + self.max) * 0.5
    }

    /// The box grown by `d` on every side.
    pub fn expanded(&self, d: Real) -> Aabb {
        let e = V3::new(d, d, d);
        Aabb {
            min: self.min - e,
            max: self.max + e,
        }
    }

    /// Whether `p` is inside or on the boundary.
    pub fn contains(&self, p: V3) -> bool {
        (0..3).all(|i| self.min[i] <= p[i] && p[i] <= self.max[i])
    }

    /// Squared distance from `p` to the box (0 inside).
    pub fn distance2(&self, p: V3) -> Real {
        let mut s = 0.0;
        for i in 0..3 {
            let d = (self.min[i] - p[i]).max(p[i] - self.max[i]).max(0.0);
            s += d * d;
        }
        s
    }
}

/// The result of a closest-point query.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Closest {
    /// The nearest point of the surface.
    pub point: V3,
    /// Unit normal at `point`: outward for obstacles, inward (into the fluid) for [`Walls`].
    /// Always the gradient of the signed distance, so `query = point + distance · normal`.
    pub normal: V3,
    /// Signed distance from the query to the surface (negative inside an obstacle, positive
    /// inside the walls).
    pub distance: Real,
}

impl Closest {
    /// The answer to a query at a NaN point.
    pub const NAN: Closest = Closest {
        point: V3([Real::NAN; 3]),
        normal: V3([Real::NAN; 3]),
        distance: Real::NAN,
    };
}

/// `p` reflected across the tangent plane at `about.point` with normal `about.normal`: the
/// ghost image of §2.3.5. For `about = shape.closest(p)` it is `2·point − p`, at the same
/// distance on the other side of the surface.
pub fn mirror(p: V3, about: &Closest) -> V3 {
    let n = about.normal;
    p - n * (2.0 * (p - about.point).dot(n))
}

/// A rigid motion `x ↦ R·x + t`; `R` should be a rotation (orthonormal, determinant 1) so that
/// distances are preserved ([`Transform::new`] checks it).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transform {
    /// Row-major rotation matrix `R`.
    pub rotation: [[Real; 3]; 3],
    /// Translation `t`, applied after the rotation.
    pub translation: V3,
}

impl Default for Transform {
    fn default() -> Self {
        Transform::IDENTITY
    }
}

impl Transform {
    /// No motion.
    pub const IDENTITY: Transform = Transform {
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        translation: V3::ZERO,
    };

    /// Checks that `rotation` is a rotation (orthonormal rows to 1e-9, determinant +1) and that
    /// everything is finite.
    pub fn new(rotation: [[Real; 3]; 3], translation: V3) -> Result<Transform, String> {
        let t = Transform {
            rotation,
            translation,
        };
        if !rotation.iter().flatten().all(|v| v.is_finite()) || !translation.is_finite() {
            return Err("transform is not finite".to_string());
        }
        if !t.is_rigid(1e-9) {
            return Err(format!(
                "transform rotation {rotation:?} is not a rotation (orthonormal, determinant +1)"
            ));
        }
        Ok(t)
    }

    /// A pure translation.
    pub fn from_translation(t: V3) -> Transform {
        Transform {
            translation: t,
            ..Transform::IDENTITY
        }
    }

    /// Rotation by `angle` radians about `axis` (right-handed, any nonzero length), then
    /// translation.
    pub fn from_axis_angle(axis: V3, angle: Real, translation: V3) -> Result<Transform, String> {
        let k = axis.normalized();
        if k == V3::ZERO || !angle.is_finite() {
            return Err(format!(
                "rotation axis {:?} / angle {angle} is invalid (need a nonzero finite axis)",
                axis.0
            ));
        }
        let (s, c) = angle.sin_cos();
        let [x, y, z] = k.0;
        let t = 1.0 - c;
        let rotation = [
            [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
            [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
            [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
        ];
        Transform::new(rotation, translation)
    }

    /// Rotation about x by `angles[0]`, then about y by `angles[1]`, then about z by
    /// `angles[2]` (radians, fixed axes: `R = Rz·Ry·Rx`), then translation.
    pub fn from_euler_xyz(angles: [Real; 3], translation: V3) -> Result<Transform, String> {
        let axes = [
            V3::new(1.0, 0.0, 0.0),
            V3::new(0.0, 1.0, 0.0),
            V3::new(0.0, 0.0, 1.0),
        ];
        let mut t = Transform::IDENTITY;
        for (axis, angle) in axes.into_iter().zip(angles) {
            t = t.then(&Transform::from_axis_angle(axis, angle, V3::ZERO)?);
        }
        t.translation = translation;
        Transform::new(t.rotation, t.translation)
    }

    /// `R·v` (directions and normals).
    pub fn apply_vector(&self, v: V3) -> V3 {
        let r = &self.rotation;
        V3::new(
            r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
            r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
            r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2],
        )
    }

    /// `R·p + t`.
    pub fn apply(&self, p: V3) -> V3 {
        self.apply_vector(p) + self.translation
    }

    /// `Rᵀ·v` (the inverse rotation).
    pub fn apply_inverse_vector(&self, v: V3) -> V3 {
        let r = &self.rotation;
        V3::new(
            r[0][0] * v[0] + r[1][0] * v[1] + r[2][0] * v[2],
            r[0][1] * v[0] + r[1][1] * v[1] + r[2][1] * v[2],
            r[0][2] * v[0] + r[1][2] * v[1] + r[2][2] * v[2],
        )
    }

    /// `Rᵀ·(p − t)`, the inverse motion.
    pub fn apply_inverse(&self, p: V3) -> V3 {
        self.apply_inverse_vector(p - self.translation)
    }

    /// The inverse motion as a transform.
    pub fn inverse(&self) -> Transform {
        let r = &self.rotation;
        let rotation = [
            [r[0][0], r[1][0], r[2][0]],
            [r[0][1], r[1][1], r[2][1]],
            [r[0][2], r[1][2], r[2][2]],
        ];
        let inv = Transform {
            rotation,
            translation: V3::ZERO,
        };
        Transform {
            rotation,
            translation: -inv.apply_vector(self.translation),
        }
    }

    /// `self` first, then `next`: `x ↦ next(self(x))`.
    pub fn then(&self, next: &Transform) -> Transform {
        let mut rotation = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                rotation[i][j] = (0..3)
                    .map(|k| next.rotation[i][k] * self.rotation[k][j])
                    .sum();
            }
        }
        Transform {
            rotation,
            translation: next.apply(self.translation),
        }
    }

    /// Whether `R` is orthonormal with determinant +1 to within `tol`.
    pub fn is_rigid(&self, tol: Real) -> bool {
        let r = &self.rotation;
        for i in 0..3 {
            for j in 0..3 {
                let d: Real = (0..3).map(|k| r[i][k] * r[j][k]).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                if (d - want).abs() > tol || d.is_nan() {
                    return false;
                }
            }
        }
        let det = V3(r[0]).dot(V3(r[1]).cross(V3(r[2])));
        (det - 1.0).abs() <= tol
    }
}

/// A solid obstacle in its own frame (see [`PlacedShape`] to move it).
#[derive(Clone, Debug)]
pub enum Shape {
    /// A ball.
    Sphere { center: V3, radius: Real },
    /// An axis-aligned box (`min < max`); rotate it with a [`PlacedShape`].
    Box { min: V3, max: V3 },
    /// A triangle mesh (closed meshes have a meaningful inside).
    Mesh(Arc<TriMesh>),
}

impl Shape {
    /// A validated sphere.
    pub fn sphere(center: V3, radius: Real) -> Result<Shape, String> {
        let s = Shape::Sphere { center, radius };
        s.validate()?;
        Ok(s)
    }

    /// A validated axis-aligned box.
    pub fn cuboid(min: V3, max: V3) -> Result<Shape, String> {
        let s = Shape::Box { min, max };
        s.validate()?;
        Ok(s)
    }

    /// Finite parameters, positive radius, `min < max` on every axis.
    pub fn validate(&self) -> Result<(), String> {
        match self {
            Shape::Sphere { center, radius } => {
                if !center.is_finite() {
                    return Err(format!("sphere center {:?} is not finite", center.0));
                }
                if !(*radius > 0.0 && radius.is_finite()) {
                    return Err(format!(
                        "sphere radius must be positive and finite, got {radius}"
                    ));
                }
            }
            Shape::Box { min, max } => {
                if !min.is_finite() || !max.is_finite() {
                    return Err(format!(
                        "box min {:?} / max {:?} is not finite",
                        min.0, max.0
                    ));
                }
                if let Some(i) = (0..3).find(|&i| min[i] >= max[i]) {
                    return Err(format!(
                        "box min {:?} is not below max {:?} along {}",
                        min.0,
                        max.0,
                        ["x", "y", "z"][i]
                    ));
                }
            }
            Shape::Mesh(_) => {}
        }
        Ok(())
    }

    /// Signed distance, negative inside.
    pub fn sdf(&self, p: V3) -> Real {
        match self {
            Shape::Sphere { center, radius } => (p - *center).norm() - radius,
            Shape::Box { min, max } => box_sdf(*min, *max, p),
            Shape::Mesh(m) => m.sdf(p),
        }
    }

    /// Closest surface point, outward unit normal, signed distance.
    pub fn closest(&self, p: V3) -> Closest {
        match self {
            Shape::Sphere { center, radius } => {
                let d = p - *center;
                let r = d.norm();
                let normal = if r > 0.0 && r.is_finite() {
                    d / r
                } else {
                    V3::new(0.0, 0.0, 1.0)
                };
                Closest {
                    point: *center + normal * *radius,
                    normal,
                    distance: r - radius,
                }
            }
            Shape::Box { min, max } => box_closest(*min, *max, p),
            Shape::Mesh(m) => m.closest(p),
        }
    }

    /// [`Self::closest`] when the surface is closer than `max_distance`, else `None`; for a
    /// mesh this searches only nearby cells (ghost points, narrow bands).
    pub fn closest_within(&self, p: V3, max_distance: Real) -> Option<Closest> {
        match self {
            Shape::Mesh(m) => m.closest_within(p, max_distance),
            _ => Some(self.closest(p)).filter(|c| c.distance.abs() < max_distance),
        }
    }

    /// Bounding box.
    pub fn aabb(&self) -> Aabb {
        match self {
            Shape::Sphere { center, radius } => Aabb {
                min: *center,
                max: *center,
            }
            .expanded(*radius),
            Shape::Box { min, max } => Aabb {
                min: *min,
                max: *max,
            },
            Shape::Mesh(m) => m.aabb(),
        }
    }
}

fn box_sdf(min: V3, max: V3, p: V3) -> Real {
    let mut outside = 0.0;
    let mut inside = Real::NEG_INFINITY;
    for i in 0..3 {
        let d = (min[i] - p[i]).max(p[i] - max[i]);
        outside += d.max(0.0) * d.max(0.0);
        inside = inside.max(d);
    }
    if inside > 0.0 {
        outside.sqrt()
    } else {
        inside
    }
}

fn box_closest(min: V3, max: V3, p: V3) -> Closest {
    // Per axis, the (signed) distance beyond the nearer of the two faces.
    let d: [Real; 3] = std::array::from_fn(|i| (min[i] - p[i]).max(p[i] - max[i]));
    if d.iter().any(|&v| v > 0.0) {
        let point = V3(std::array::from_fn(|i| p[i].clamp(min[i], max[i])));
        let diff = p - point;
        let dist = diff.norm();
        return Closest {
            point,
            normal: diff / dist,
            distance: dist,
        };
    }
    // Inside or on the surface: the nearest face (first axis on ties).
    let mut k = 0;
    for i in 1..3 {
        if d[i] > d[k] {
            k = i;
        }
    }
    let upper = p[k] - max[k] >= min[k] - p[k];
    let mut point = p;
    let mut normal = V3::ZERO;
    point.0[k] = if upper { max[k] } else { min[k] };
    normal.0[k] = if upper { 1.0 } else { -1.0 };
    Closest {
        point,
        normal,
        distance: d[k],
    }
}

/// A [`Shape`] placed in the world by a rigid [`Transform`] (shape frame → world).
#[derive(Clone, Debug)]
pub struct PlacedShape {
    pub shape: Shape,
    pub pose: Transform,
}

impl PlacedShape {
    /// `shape` moved by `pose`.
    pub fn new(shape: Shape, pose: Transform) -> PlacedShape {
        PlacedShape { shape, pose }
    }

    /// Signed distance, negative inside.
    pub fn sdf(&self, p: V3) -> Real {
        self.shape.sdf(self.pose.apply_inverse(p))
    }

    /// Closest point, outward normal and signed distance, in world coordinates.
    pub fn closest(&self, p: V3) -> Closest {
        let c = self.shape.closest(self.pose.apply_inverse(p));
        Closest {
            point: self.pose.apply(c.point),
            normal: self.pose.apply_vector(c.normal),
            distance: c.distance,
        }
    }

    /// [`Self::closest`] when the surface is closer than `max_distance`, else `None`.
    pub fn closest_within(&self, p: V3, max_distance: Real) -> Option<Closest> {
        let c = self
            .shape
            .closest_within(self.pose.apply_inverse(p), max_distance)?;
        Some(Closest {
            point: self.pose.apply(c.point),
            normal: self.pose.apply_vector(c.normal),
            distance: c.distance,
        })
    }

    /// World bounding box (exact for spheres, the moved corners' bounds otherwise).
    pub fn aabb(&self) -> Aabb {
        if let Shape::Sphere { center, radius } = &self.shape {
            let c = self.pose.apply(*center);
            return Aabb { min: c, max: c }.expanded(*radius);
        }
        let b = self.shape.aabb();
        Aabb::from_points((0..8).map(|i| {
            self.pose.apply(V3::new(
                if i & 1 == 0 { b.min[0] } else { b.max[0] },
                if i & 2 == 0 { b.min[1] } else { b.max[1] },
                if i & 4 == 0 { b.min[2] } else { b.max[2] },
            ))
        }))
    }
}

/// Which of an axis's two walls.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    /// The wall at `min[axis]` (inward normal `+e_axis`).
    Min,
    /// The wall at `max[axis]` (inward normal `−e_axis`).
    Max,
}

/// One wall plane of the domain box as seen from a point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Wall {
    /// 0, 1, 2 for x, y, z.
    pub axis: usize,
    pub side: Side,
    /// Signed distance from the point to the wall plane, positive on the fluid side.
    pub distance: Real,
    /// The point projected onto the wall plane.
    pub point: V3,
    /// Unit normal into the fluid.
    pub normal: V3,
}

impl Wall {
    /// `p` reflected across this wall's plane.
    pub fn mirror(&self, p: V3) -> V3 {
        let mut q = p;
        let plane = self.point[self.axis];
        q.0[self.axis] = 2.0 * plane - p[self.axis];
        q
    }
}

/// The walls within some distance of a point (at most six): derefs to a slice.
#[derive(Clone, Copy, Debug)]
pub struct NearWalls {
    walls: [Wall; 6],
    len: usize,
}

impl Deref for NearWalls {
    type Target = [Wall];
    fn deref(&self) -> &[Wall] {
        &self.walls[..self.len]
    }
}

/// The domain box: the fluid is inside `[min, max]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Walls {
    pub min: V3,
    pub max: V3,
}

impl Walls {
    /// A validated box (finite, `min < max`).
    pub fn new(min: V3, max: V3) -> Result<Walls, String> {
        let w = Walls { min, max };
        w.validate()?;
        Ok(w)
    }

    /// Finite, `min < max` on every axis.
    pub fn validate(&self) -> Result<(), String> {
        Shape::Box {
            min: self.min,
            max: self.max,
        }
        .validate()
        .map_err(|e| e.replacen("box", "domain", 1))
    }

    /// Signed distance to the box boundary, positive inside (the distance to the nearest
    /// wall), negative outside.
    pub fn sdf(&self, p: V3) -> Real {
        -box_sdf(self.min, self.max, p)
    }

    /// Closest boundary point, inward unit normal, signed distance (positive inside).
    pub fn closest(&self, p: V3) -> Closest {
        let c = box_closest(self.min, self.max, p);
        Closest {
            point: c.point,
            normal: -c.normal,
            distance: -c.distance,
        }
    }

    /// The wall on `axis` and `side` as seen from `p`.
    pub fn wall(&self, p: V3, axis: usize, side: Side) -> Wall {
        let (plane, sign) = match side {
            Side::Min => (self.min[axis], 1.0),
            Side::Max => (self.max[axis], -1.0),
        };
        let mut point = p;
        point.0[axis] = plane;
        let mut normal = V3::ZERO;
        normal.0[axis] = sign;
        Wall {
            axis,
            side,
            distance: sign * (p[axis] - plane),
            point,
            normal,
        }
    }

    /// Every wall whose plane is less than `d` from `p` on the fluid side (or that `p` is
    /// beyond), in the order x-min, x-max, y-min, …: a point near an edge gets two walls, near
    /// a corner three.
    pub fn near(&self, p: V3, d: Real) -> NearWalls {
        let mut out = NearWalls {
            walls: [self.wall(p, 0, Side::Min); 6],
            len: 0,
        };
        for axis in 0..3 {
            for side in [Side::Min, Side::Max] {
                let w = self.wall(p, axis, side);
                if w.distance < d {
                    out.walls[out.len] = w;
                    out.len += 1;
                }
            }
        }
        out
    }

    /// The ghost images of `p` for the walls within `d` (see [`Self::near`]): the reflection
    /// across each near wall, and across every combination of near walls on different axes
    /// (edge and corner images). A point near one wall gets 1 image, near an edge 3, near a
    /// corner 7.
    pub fn mirror_images(&self, p: V3, d: Real) -> Vec<V3> {
        let near = self.near(p, d);
        // Per axis: the coordinate values this axis can take (itself, then each reflection).
        let mut options: [Vec<Real>; 3] = std::array::from_fn(|i| vec![p[i]]);
        for w in near.iter() {
            options[w.axis].push(w.mirror(p)[w.axis]);
        }
        let mut out = Vec::new();
        for (ix, &x) in options[0].iter().enumerate() {
            for (iy, &y) in options[1].iter().enumerate() {
                for (iz, &z) in options[2].iter().enumerate() {
                    if ix + iy + iz > 0 {
                        out.push(V3::new(x, y, z));
                    }
                }
            }
        }
        out
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::geom::mesh::tests::box_mesh;
    use crate::math::SplitMix64;

    /// Random points for the geometry tests, from the crate's seeded generator.
    pub(crate) trait RandomV3 {
        /// Each coordinate uniform in `[lo, hi)`.
        fn v3(&mut self, lo: Real, hi: Real) -> V3;
    }

    impl RandomV3 for SplitMix64 {
        fn v3(&mut self, lo: Real, hi: Real) -> V3 {
            V3::new(self.range(lo, hi), self.range(lo, hi), self.range(lo, hi))
        }
    }

    /// Distance from `p` to the rectangle of the box face `axis = value`: an oracle for the
    /// box that does not use the box code.
    fn face_distance(min: V3, max: V3, axis: usize, value: Real, p: V3) -> Real {
        let mut s = (p[axis] - value).powi(2);
        for i in (0..3).filter(|&i| i != axis) {
            let d = (min[i] - p[i]).max(p[i] - max[i]).max(0.0);
            s += d * d;
        }
        s.sqrt()
    }

    fn check_closest_invariants(c: &Closest, p: V3, sdf_at: impl Fn(V3) -> Real) {
        assert!((c.normal.norm() - 1.0).abs() < 1e-12, "{c:?}");
        assert!(
            (c.point + c.normal * c.distance - p).norm() < 1e-12,
            "{p:?} {c:?}"
        );
        assert!(sdf_at(c.point).abs() < 1e-12, "{c:?}");
        // The ghost image: through the closest point, at the same distance.
        let m = mirror(p, c);
        assert!((m - c.point + (p - c.point)).norm() < 1e-12, "{p:?} {m:?}");
    }

    #[test]
    fn sphere_matches_analytic_values() {
        let center = V3::new(0.3, -0.2, 1.0);
        let s = Shape::sphere(center, 0.7).unwrap();
        let mut rng = SplitMix64::new(1);
        for _ in 0..2000 {
            let p = rng.v3(-2.0, 2.0);
            let r = (p - center).norm();
            assert!((s.sdf(p) - (r - 0.7)).abs() < 1e-15);
            let c = s.closest(p);
            assert_eq!(c.distance, s.sdf(p));
            assert!(((c.point - center).norm() - 0.7).abs() < 1e-15);
            assert!((c.normal - (p - center) / r).norm() < 1e-15);
            check_closest_invariants(&c, p, |q| s.sdf(q));
            // Closer than the radius, the image is on the other side at the same distance.
            if c.distance.abs() < 0.7 {
                assert!((s.sdf(mirror(p, &c)) + c.distance).abs() < 1e-12);
            }
        }
        let c = s.closest(center);
        assert_eq!(c.distance, -0.7);
        assert_eq!(c.normal, V3::new(0.0, 0.0, 1.0));
        assert_eq!(
            s.aabb(),
            Aabb {
                min: center - V3::new(0.7, 0.7, 0.7),
                max: center + V3::new(0.7, 0.7, 0.7)
            }
        );
    }

    #[test]
    fn box_matches_face_distance_oracle() {
        let (min, max) = (V3::new(-1.0, 0.0, 0.5), V3::new(0.5, 2.0, 1.0));
        let b = Shape::cuboid(min, max).unwrap();
        let mut rng = SplitMix64::new(2);
        for _ in 0..4000 {
            let p = rng.v3(-2.0, 3.0);
            let mut unsigned = Real::INFINITY;
            for axis in 0..3 {
                for v in [min[axis], max[axis]] {
                    unsigned = unsigned.min(face_distance(min, max, axis, v, p));
                }
            }
            let inside = (0..3).all(|i| min[i] < p[i] && p[i] < max[i]);
            let want = if inside { -unsigned } else { unsigned };
            assert!((b.sdf(p) - want).abs() < 1e-14, "{p:?}");
            let c = b.closest(p);
            assert!((c.distance - want).abs() < 1e-14);
            check_closest_invariants(&c, p, |q| b.sdf(q));
            // From inside, the image across the nearest face is outside at the same distance.
            if inside {
                assert!((b.sdf(mirror(p, &c)) + c.distance).abs() < 1e-14);
            }
        }
        // On a face, an edge and a corner.
        for p in [
            V3::new(0.5, 1.0, 0.75),
            V3::new(0.5, 2.0, 0.75),
            V3::new(-1.0, 0.0, 0.5),
        ] {
            let c = b.closest(p);
            assert_eq!(c.distance, 0.0);
            assert_eq!(c.point, p);
            assert!((c.normal.norm() - 1.0).abs() < 1e-15);
        }
    }

    #[test]
    fn cube_mesh_equals_box_shape() {
        let (min, max) = (V3::new(-0.5, 0.1, 0.0), V3::new(0.7, 0.9, 2.0));
        let (v, f) = box_mesh(min, max);
        let mesh = Shape::Mesh(Arc::new(TriMesh::new(v, f).unwrap()));
        let b = Shape::cuboid(min, max).unwrap();
        let mut rng = SplitMix64::new(4);
        for _ in 0..2000 {
            let p = rng.v3(-1.5, 3.0);
            assert!((mesh.sdf(p) - b.sdf(p)).abs() < 1e-12, "{p:?}");
            check_closest_invariants(&mesh.closest(p), p, |q| b.sdf(q));
        }
        assert_eq!(mesh.aabb(), b.aabb());
    }

    #[test]
    fn transforms_compose_invert_and_move_shapes() {
        let t = Transform::from_euler_xyz([0.3, -1.1, 2.0], V3::new(1.0, 2.0, -3.0)).unwrap();
        assert!(t.is_rigid(1e-12));
        let mut rng = SplitMix64::new(6);
        for _ in 0..100 {
            let p = rng.v3(-5.0, 5.0);
            assert!((t.apply_inverse(t.apply(p)) - p).norm() < 1e-12);
            assert!((t.inverse().apply(t.apply(p)) - p).norm() < 1e-12);
            let u = Transform::from_axis_angle(rng.v3(-1.0, 1.0), 0.7, p).unwrap();
            assert!((t.then(&u).apply(p) - u.apply(t.apply(p))).norm() < 1e-12);
        }
        assert!(Transform::new(
            [[2.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            V3::ZERO
        )
        .is_err());
        assert!(Transform::new(
            [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            V3::ZERO
        )
        .is_err());
        assert!(Transform::from_axis_angle(V3::ZERO, 1.0, V3::ZERO).is_err());

        // A rotated box: its sdf equals the axis-aligned one at the pulled-back point.
        let local = Shape::cuboid(V3::new(-1.0, -0.5, -0.25), V3::new(1.0, 0.5, 0.25)).unwrap();
        let placed = PlacedShape::new(local.clone(), t);
        let aabb = placed.aabb();
        for _ in 0..500 {
            let p = rng.v3(-3.0, 3.0) + t.translation;
            let c = placed.closest(p);
            assert!((c.distance - local.sdf(t.apply_inverse(p))).abs() < 1e-12);
            assert!((c.distance - placed.sdf(p)).abs() < 1e-15);
            check_closest_invariants(&c, p, |q| placed.sdf(q));
            match placed.closest_within(p, 0.3) {
                Some(w) => assert_eq!(w, c),
                None => assert!(c.distance.abs() >= 0.3),
            }
            if c.distance < 0.0 {
                assert!(aabb.contains(p));
            }
        }
        // A moved sphere keeps an exact box.
        let s = PlacedShape::new(Shape::sphere(V3::ZERO, 1.0).unwrap(), t);
        assert_eq!(s.aabb().center(), t.translation);
    }

    #[test]
    fn walls_distance_closest_and_corner_images() {
        let w = Walls::new(V3::ZERO, V3::new(1.0, 2.0, 3.0)).unwrap();
        let mut rng = SplitMix64::new(7);
        for _ in 0..1000 {
            let p = rng.v3(-0.5, 3.5);
            let c = w.closest(p);
            assert_eq!(c.distance, w.sdf(p));
            check_closest_invariants(&c, p, |q| w.sdf(q));
            if (0..3).all(|i| 0.0 < p[i] && p[i] < w.max[i]) {
                let nearest = (0..3)
                    .map(|i| p[i].min(w.max[i] - p[i]))
                    .fold(Real::INFINITY, Real::min);
                assert!((c.distance - nearest).abs() < 1e-15);
                // Inward normal: stepping along it goes deeper.
                assert!(w.sdf(p + c.normal * 1e-3) > c.distance);
            }
        }
        // Near the corner (0, 0, 3): three walls, seven images, all outside, same distances.
        let p = V3::new(0.1, 0.05, 2.8);
        let near = w.near(p, 0.25);
        assert_eq!(near.len(), 3);
        let got: Vec<(usize, Side)> = near.iter().map(|n| (n.axis, n.side)).collect();
        assert_eq!(got, vec![(0, Side::Min), (1, Side::Min), (2, Side::Max)]);
        for n in near.iter() {
            let m = n.mirror(p);
            let back = w.wall(m, n.axis, n.side);
            assert!((back.distance + n.distance).abs() < 1e-15);
        }
        let images = w.mirror_images(p, 0.25);
        assert_eq!(images.len(), 7);
        assert!(images
            .iter()
            .any(|q| (*q - V3::new(-0.1, -0.05, 3.2)).norm() < 1e-12));
        for q in &images {
            assert!(w.sdf(*q) < 0.0, "{q:?}");
        }
        assert_eq!(w.mirror_images(V3::new(0.1, 1.0, 1.5), 0.25).len(), 1);
        assert_eq!(w.mirror_images(V3::new(0.1, 1.9, 1.5), 0.25).len(), 3);
        assert!(w.mirror_images(V3::new(0.5, 1.0, 1.5), 0.25).is_empty());
        assert!(Walls::new(V3::ZERO, V3::new(1.0, 0.0, 1.0)).is_err());
    }

    #[test]
    fn invalid_shapes_are_errors() {
        assert!(Shape::sphere(V3::ZERO, 0.0).is_err());
        assert!(Shape::sphere(V3::ZERO, Real::NAN).is_err());
        assert!(Shape::sphere(V3::new(Real::INFINITY, 0.0, 0.0), 1.0).is_err());
        let e = Shape::cuboid(V3::ZERO, V3::new(1.0, 1.0, -1.0)).unwrap_err();
        assert!(e.contains("along z"), "{e}");
    }
}
