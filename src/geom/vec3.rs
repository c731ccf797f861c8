//! A small 3-vector of [`Real`] for the particle and surface solvers.

use std::ops::{Add, AddAssign, Div, Index, Mul, Neg, Sub, SubAssign};

use crate::math::Real;

/// A point or direction in 3D.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct V3(pub [Real; 3]);

impl V3 {
    /// The zero vector.
    pub const ZERO: V3 = V3([0.0; 3]);

    /// Builds a vector from its components.
    pub const fn new(x: Real, y: Real, z: Real) -> Self {
        V3([x, y, z])
    }

    /// The x component.
    pub fn x(self) -> Real {
        self.0[0]
    }

    /// The y component.
    pub fn y(self) -> Real {
        self.0[1]
    }

    /// The z component.
    pub fn z(self) -> Real {
        self.0[2]
    }

    /// Dot product.
    pub fn dot(self, o: V3) -> Real {
        self.0[0] * o.0[0] + self.0[1] * o.0[1] + self.0[2] * o.0[2]
    }

    /// Cross product.
    pub fn cross(self, o: V3) -> V3 {
        let [a, b, c] = self.0;
        let [d, e, f] = o.0;
        V3([b * f - c * e, c * d - a * f, a * e - b * d])
    }

    /// Squared Euclidean length.
    pub fn norm2(self) -> Real {
        self.dot(self)
    }

    /// Euclidean length.
    pub fn norm(self) -> Real {
        self.norm2().sqrt()
    }

    /// Unit vector in the same direction, or zero for a (near-)zero vector.
    pub fn normalized(self) -> V3 {
        let n = self.norm();
        if n > 1e-300 {
            self * (1.0 / n)
        } else {
            V3::ZERO
        }
    }

    /// Whether every component is finite.
    pub fn is_finite(self) -> bool {
        self.0.iter().all(|v| v.is_finite())
    }

    /// Component-wise minimum.
    pub fn min(self, o: V3) -> V3 {
        V3([
            self.0[0].min(o.0[0]),
            self.0[1].min(o.0[1]),
            self.0[2].min(o.0[2]),
        ])
    }

    /// Component-wise maximum.
    pub fn max(self, o: V3) -> V3 {
        V3([
            self.0[0].max(o.0[0]),
            self.0[1].max(o.0[1]),
            self.0[2].max(o.0[2]),
        ])
    }

    /// Two unit vectors that complete `self` (assumed unit) to a right-handed orthonormal frame.
    pub fn tangent_frame(self) -> (V3, V3) {
        let a = if self.0[0].abs() < 0.9 {
            V3::new(1.0, 0.0, 0.0)
        } else {
            V3::new(0.0, 1.0, 0.0)
        };
        let t1 = (a - self * self.dot(a)).normalized();
        let t2 = self.cross(t1);
        (t1, t2)
    }
}

impl From<[Real; 3]> for V3 {
    fn from(a: [Real; 3]) -> Self {
        V3(a)
    }
}

impl Index<usize> for V3 {
    type Output = Real;
    fn index(&self, i: usize) -> &Real {
        &self.0[i]
    }
}

impl Add for V3 {
    type Output = V3;
    fn add(self, o: V3) -> V3 {
        V3([self.0[0] + o.0[0], self.0[1] + o.0[1], self.0[2] + o.0[2]])
    }
}

impl Sub for V3 {
    type Output = V3;
    fn sub(self, o: V3) -> V3 {
        V3([self.0[0] - o.0[0], self.0[1] - o.0[1], self.0[2] - o.0[2]])
    }
}

impl Neg for V3 {
    type Output = V3;
    fn neg(self) -> V3 {
        V3([-self.0[0], -self.0[1], -self.0[2]])
    }
}

impl Mul<Real> for V3 {
    type Output = V3;
    fn mul(self, s: Real) -> V3 {
        V3([self.0[0] * s, self.0[1] * s, self.0[2] * s])
    }
}

impl Mul<V3> for Real {
    type Output = V3;
    fn mul(self, v: V3) -> V3 {
        v * self
    }
}

impl Div<Real> for V3 {
    type Output = V3;
    fn div(self, s: Real) -> V3 {
        self * (1.0 / s)
    }
}

impl AddAssign for V3 {
    fn add_assign(&mut self, o: V3) {
        *self = *self + o;
    }
}

impl SubAssign for V3 {
    fn sub_assign(&mut self, o: V3) {
        *self = *self - o;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cross_is_orthogonal_and_right_handed() {
        let x = V3::new(1.0, 0.0, 0.0);
        let y = V3::new(0.0, 1.0, 0.0);
        assert_eq!(x.cross(y), V3::new(0.0, 0.0, 1.0));
        let a = V3::new(0.3, -1.2, 2.0);
        let b = V3::new(-0.7, 0.4, 0.1);
        let c = a.cross(b);
        assert!(c.dot(a).abs() < 1e-14 && c.dot(b).abs() < 1e-14);
    }

    #[test]
    fn tangent_frame_is_orthonormal_right_handed() {
        for n in [
            V3::new(0.0, 0.0, 1.0),
            V3::new(1.0, 0.0, 0.0),
            V3::new(0.3, -0.5, 0.8).normalized(),
        ] {
            let (t1, t2) = n.tangent_frame();
            assert!((t1.norm() - 1.0).abs() < 1e-14 && (t2.norm() - 1.0).abs() < 1e-14);
            assert!(t1.dot(n).abs() < 1e-14 && t2.dot(n).abs() < 1e-14 && t1.dot(t2).abs() < 1e-14);
            assert!((t1.cross(t2) - n).norm() < 1e-14);
        }
    }
}
