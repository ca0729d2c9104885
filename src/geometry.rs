//! Geometry shared by every layer: the precision alias, meshes, frames of points,
//! bounding boxes and rigid transforms.
//!
//! Precision is decided once here ([`Real`] = `f64`): the EM accumulates sums over
//! thousands of weighted pairs and compares log-likelihoods to 1e-4 relative, which
//! `f32` cannot carry.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Scalar type of every computation.
pub type Real = f64;
/// A 3D point or vector.
pub type Vec3 = Vector3<Real>;
/// A 3×3 matrix (rotations, covariances).
pub type Mat3 = Matrix3<Real>;

/// A reference mesh: vertex positions and triangles (indices into `vertices`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Mesh {
    /// Vertex positions `X_v` in the reference pose.
    pub vertices: Vec<Vec3>,
    /// Triangles as vertex indices, counter-clockwise.
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    /// Axis-aligned bounding box of the vertices.
    pub fn bbox(&self) -> Aabb {
        Aabb::from_points(&self.vertices)
    }
}

/// One frame of observations: an unordered cloud of 3D points.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Frame {
    /// Capture time in seconds.
    pub time: Real,
    /// Observed points `O_o^t`, in upload order.
    pub points: Vec<Vec3>,
}

/// An axis-aligned bounding box.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Aabb {
    /// Smallest coordinates.
    pub min: Vec3,
    /// Largest coordinates.
    pub max: Vec3,
}

impl Aabb {
    /// The empty box (min = +∞, max = −∞): the identity of [`Aabb::union`].
    pub fn empty() -> Self {
        Self {
            min: Vec3::repeat(Real::INFINITY),
            max: Vec3::repeat(Real::NEG_INFINITY),
        }
    }

    /// The smallest box holding all `points`; [`Aabb::empty`] if there are none.
    pub fn from_points(points: &[Vec3]) -> Self {
        points.iter().fold(Self::empty(), |b, p| b.including(p))
    }

    /// This box grown to hold `p`.
    pub fn including(self, p: &Vec3) -> Self {
        Self {
            min: self.min.inf(p),
            max: self.max.sup(p),
        }
    }

    /// The smallest box holding both.
    pub fn union(self, other: &Aabb) -> Self {
        Self {
            min: self.min.inf(&other.min),
            max: self.max.sup(&other.max),
        }
    }

    /// Edge lengths (zero for an empty box).
    pub fn extent(&self) -> Vec3 {
        (self.max - self.min).map(|e| e.max(0.0))
    }

    /// Length of the diagonal: the unit in which errors are reported.
    pub fn diagonal(&self) -> Real {
        self.extent().norm()
    }

    /// Volume of the box.
    pub fn volume(&self) -> Real {
        let e = self.extent();
        e.x * e.y * e.z
    }

    /// Centre of the box.
    pub fn center(&self) -> Vec3 {
        (self.min + self.max) * 0.5
    }

    /// The squared distance from `p` to the box (0 inside it): no point in the box is
    /// nearer to `p`.
    pub fn distance2(&self, p: &Vec3) -> Real {
        (self.min - p)
            .sup(&(p - self.max))
            .sup(&Vec3::zeros())
            .norm_squared()
    }

    /// The box grown by `margin` on every side.
    pub fn expanded(&self, margin: Real) -> Self {
        Self {
            min: self.min.add_scalar(-margin),
            max: self.max.add_scalar(margin),
        }
    }
}

/// A rigid transform `x ↦ R x + t` (reference pose → frame pose).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RigidTransform {
    /// The rotation `R`.
    pub rotation: UnitQuaternion<Real>,
    /// The translation `t`.
    pub translation: Vec3,
}

impl Default for RigidTransform {
    fn default() -> Self {
        Self::identity()
    }
}

impl RigidTransform {
    /// The identity transform.
    pub fn identity() -> Self {
        Self {
            rotation: UnitQuaternion::identity(),
            translation: Vec3::zeros(),
        }
    }

    /// A transform from a rotation matrix (assumed orthonormal, det +1) and a translation.
    pub fn from_matrix(rotation: &Mat3, translation: Vec3) -> Self {
        let r = nalgebra::Rotation3::from_matrix_unchecked(*rotation);
        Self {
            rotation: UnitQuaternion::from_rotation_matrix(&r),
            translation,
        }
    }

    /// The rotation as a 3×3 matrix.
    pub fn matrix(&self) -> Mat3 {
        *self.rotation.to_rotation_matrix().matrix()
    }

    /// Applies the transform to a point.
    pub fn apply(&self, p: &Vec3) -> Vec3 {
        self.rotation * p + self.translation
    }

    /// `self ∘ other`: first `other`, then `self`.
    pub fn compose(&self, other: &RigidTransform) -> Self {
        Self {
            rotation: self.rotation * other.rotation,
            translation: self.rotation * other.translation + self.translation,
        }
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Self {
        let r = self.rotation.inverse();
        Self {
            rotation: r,
            translation: -(r * self.translation),
        }
    }

    /// This transform carried on at the speed it came with from `before`, the transform
    /// of the step before: `self · before⁻¹ · self` (constant velocity).
    pub fn extrapolate(&self, before: &RigidTransform) -> Self {
        self.moved_with(before, self)
    }

    /// This transform moved on as another one went from `before` to `now`, its offset to
    /// it kept: `now · before⁻¹ · self`.
    pub fn moved_with(&self, before: &RigidTransform, now: &RigidTransform) -> Self {
        now.compose(&before.inverse()).compose(self)
    }

    /// The transform halfway between this one and `other`: the rotation halfway along the
    /// shorter arc (`other`'s where nalgebra's slerp gives none), and `about` carried to
    /// the midpoint of where the two carry it.
    pub fn halfway(&self, other: &RigidTransform, about: &Vec3) -> Self {
        let rotation = self
            .rotation
            .try_slerp(&other.rotation, 0.5, 1e-12)
            .unwrap_or(other.rotation);
        let at = (self.apply(about) + other.apply(about)) * 0.5;
        Self {
            rotation,
            translation: at - rotation * about,
        }
    }

    /// The rotation as a unit quaternion `[x, y, z, w]` (glTF order).
    pub fn quaternion_xyzw(&self) -> [Real; 4] {
        let q = self.rotation.quaternion();
        [q.i, q.j, q.k, q.w]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn aabb_diagonal_and_volume() {
        let b = Aabb::from_points(&[Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 2.0, 2.0)]);
        assert_eq!(b.diagonal(), 3.0);
        assert_eq!(b.volume(), 4.0);
        assert_eq!(Aabb::empty().diagonal(), 0.0);
    }

    #[test]
    fn transform_inverse_composes_to_identity() {
        let t = RigidTransform {
            rotation: UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1),
            translation: Vec3::new(1.0, -2.0, 0.5),
        };
        let p = Vec3::new(0.2, 0.4, -0.7);
        let back = t.inverse().compose(&t).apply(&p);
        assert!((back - p).norm() < 1e-12);
    }

    #[test]
    fn halfway_turns_half_the_angle_about_the_point_it_carries_to_the_midpoint() {
        let about = Vec3::new(2.0, 0.0, 0.0);
        // A turn about the vertical through `about` that also rises with the angle.
        let turn = |degrees: Real| {
            let rotation = UnitQuaternion::from_axis_angle(&Vec3::z_axis(), degrees.to_radians());
            RigidTransform {
                rotation,
                translation: about - rotation * about + Vec3::new(0.0, 0.0, degrees / 10.0),
            }
        };
        let half = turn(10.0).halfway(&turn(50.0), &about);
        let expected = turn(30.0);
        for p in [about, Vec3::new(0.0, 1.0, -1.0), Vec3::new(-3.0, 2.0, 0.5)] {
            assert!((half.apply(&p) - expected.apply(&p)).norm() < 1e-12);
        }
    }
}
